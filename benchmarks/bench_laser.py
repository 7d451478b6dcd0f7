"""Laser integration: the compiled kernel against the numpy path and the bincount floor, in one run.

Two logs:

* the Intel Research Lab CARMEN log (``intel-corrected.log.gz``, 910 scans of 180 beams, in
  ``../shared/realdata/radish-intel/`` by default), placed as ``bench_octomap.py`` places it:
  5 cm cells, 20 m max range, no-returns cleared to 20 m;
* the synthetic laser log of ``bench_scale.py`` (``--scans`` 181-beam scans down [Ivanjko09]'s
  corridor, 8 m max range, 10 cm cells).

For each, the placed beams are integrated by bayes and by dempster (the calculi that integrate
scans), each with the compiled kernel and with the numpy path (``kernel.numpy_only``), and the
maps compared cell for cell (they must be identical).  The floor is ``np.bincount`` of every
(beam, cell) pair the rays traverse into the padded grid: the least any integration of those
pairs can cost (the pairs themselves computed beforehand, not timed).  Target: the compiled
bayes within 2x of the floor.  Every time is this process's CPU time (``time.process_time``: on a
shared machine, time spent waiting for a core is not counted), the best of ``--repeat``, the runs
interleaved.  Run from the repository root::

    python benchmarks/bench_laser.py [--log PATH] [--scans 2000] [--repeat 5]

Exit status 1 if the compiled kernel is not built, a map differs or the target is missed.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np
from bench_octomap import DEFAULT_LOG, load_rays  # beside this script
from bench_scale import synthetic_laser_log

from certgrid.fusion import METHODS, kernel
from certgrid.fusion.geometry import Frame, ray_cells
from certgrid.fusion.pipeline import GateSpec, GridSpec, _Counts, _Gate, _place, method_params, plan_grid
from certgrid.fusion.types import Beams

METHODS_TIMED = ("bayes", "dempster")


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def synthetic_rays(scans: int):
    """The synthetic log's placed beams, its sensors and its frame (as build_map places them)."""
    log, sensors = synthetic_laser_log(scans)
    grid = plan_grid(log, sensors, GridSpec(0.1))
    frame = Frame.for_reach(grid, 0.0)
    gate, counts = _Gate(sensors, GateSpec(0.0, 0.0), 0.1), _Counts()
    parts = [b for chunk in log.chunks() if (b := _place(log, sensors, chunk, frame, gate, counts)) is not None]
    fields = ("time", "sensor", "x", "y", "yaw", "range", "occupied")
    return sensors, frame, Beams(*(np.concatenate([getattr(p, k) for p in parts]) for k in fields))


def traversed_cells(frame, beams) -> np.ndarray:
    """Every (beam, cell) pair's padded cell index, as the integration walks them."""
    ex = beams.x + beams.range * np.cos(beams.yaw)
    ey = beams.y + beams.range * np.sin(beams.yaw)
    out = []
    with kernel.numpy_only(False):
        for a in range(0, len(beams), 20000):
            sl = slice(a, a + 20000)
            out.append(ray_cells(frame.grid, beams.x[sl], beams.y[sl], ex[sl], ey[sl], frame)[1])
    return np.concatenate(out)


def integrate(method: str, frame, sensors, beams, numpy_path: bool):
    """(seconds, the calculus's result) of integrating the beams with one kernel."""
    calculus = METHODS[method]
    params = method_params(calculus, sensors, {}, "bench")
    with kernel.numpy_only(numpy_path):
        calc = calculus(frame, sensors, params)
        t0 = time.process_time()
        calc.integrate(beams)
        seconds = time.process_time() - t0
    return seconds, calc.result()


def same_map(a, b) -> bool:
    layers = [(a.occupancy, b.occupancy), (a.observed, b.observed)] + [(a.layers[k], b.layers[k]) for k in a.layers]
    return all(np.array_equal(x, y, equal_nan=x.dtype.kind == "f") for x, y in layers)


def bench(title: str, sensors, frame, beams, repeat: int) -> bool:
    cells = traversed_cells(frame, beams)
    size = frame.size
    best = {(m, k): math.inf for m in METHODS_TIMED for k in ("compiled", "numpy")}
    best["floor"] = math.inf
    maps: dict = {}
    for _ in range(repeat):
        t0 = time.process_time()
        np.bincount(cells, minlength=size)
        best["floor"] = min(best["floor"], time.process_time() - t0)
        for m in METHODS_TIMED:
            for k in ("compiled", "numpy"):
                t, result = integrate(m, frame, sensors, beams, numpy_path=k == "numpy")
                best[m, k] = min(best[m, k], t)
                maps[m, k] = result
    floor = best["floor"]
    g = frame.grid
    print(
        f"\n{title}: {len(beams):,} beams, {len(cells):,} (beam, cell) pairs traversed, grid {g.width} x {g.height} "
        f"of {g.resolution * 100:g} cm (padded frame {frame.shape[1]} x {frame.shape[0]})"
    )
    print(f"  floor: np.bincount of every pair {floor:.4f} s ({floor / len(cells) * 1e9:.2f} ns a pair)")
    ok = True
    print("  | method | compiled | numpy | numpy / compiled | compiled / floor | numpy / floor | maps |")
    print("  |---|---|---|---|---|---|---|")
    for m in METHODS_TIMED:
        c, n = best[m, "compiled"], best[m, "numpy"]
        same = same_map(maps[m, "compiled"], maps[m, "numpy"])
        ok &= same
        print(
            f"  | {m} | {c:.4f} s | {n:.4f} s | {n / c:.1f} | {c / floor:.2f} | {n / floor:.1f} | "
            f"{'identical' if same else 'DIFFER'} |"
        )
    ratio = best["bayes", "compiled"] / floor
    met = ratio <= 2.0
    print(f"  target: compiled bayes within 2x of the floor: {ratio:.2f} {'met' if met else 'MISSED'}")
    return ok and met


def arguments(doc: str) -> argparse.Namespace:
    """The laser benchmarks' options: ``--log`` (the Intel log), ``--scans`` (of the synthetic log), ``--repeat``."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--log", default=str(DEFAULT_LOG), help="the Intel Research Lab CARMEN log")
    ap.add_argument("--scans", type=int, default=2000, help="scans of the synthetic log")
    ap.add_argument("--repeat", type=int, default=5)
    return ap.parse_args()


def main() -> None:
    args = arguments(__doc__)
    if not kernel.available():
        raise SystemExit("the compiled kernel is not built here (pip install . with a C compiler; docs/install.md)")
    flags = [f for f in sysconfig.get_config_var("CFLAGS").split() if f.startswith(("-O", "-f", "-m"))]
    print(f"CPU: {cpu_model()}; {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    print(f"Python {platform.python_version()}, numpy {np.__version__}, compiler {sysconfig.get_config_var('CC')}")
    print(f"kernel flags: Python's {' '.join(flags)}, then setup.py's -O3 -ffp-contract=off -fno-trapping-math")
    ok = True
    if Path(args.log).exists():
        _log, sensors, _grid, frame, beams, _counts, _t = load_rays(args.log, 0.05, 20.0)
        ok &= bench(f"Intel Research Lab ({Path(args.log).name}, 5 cm, 20 m)", sensors, frame, beams, args.repeat)
    else:
        print(f"\nIntel Research Lab log not found ({args.log}): skipped")
    sensors, frame, beams = synthetic_rays(args.scans)
    ok &= bench(f"synthetic laser ({args.scans:,} scans x 181 beams, 10 cm, 8 m)", sensors, frame, beams, args.repeat)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()

"""certgrid bayes against OctoMap (``octomap-python``) on the same laser rays.

The log is the Intel Research Lab CARMEN log (Radish, ``intel-corrected.log.gz``:
910 FLASER scans of 180 beams, corrected poses) in ``../shared/realdata/``.
Beams at or beyond ``--max-range`` (20 m) are no-returns: certgrid's laser
default ``no_return = "clear"`` clears them out to 20 m without marking, and
OctoMap's ``insertPointCloud(..., maxrange=20)`` does the same with a point
placed beyond 20 m.  5 cm cells.

The rays come from certgrid itself: the log is opened with
``certgrid.readers.open_log`` and every chunk placed in the map frame with the
pipeline's ``_place`` (sensors from ``resolve_sensors`` with ``--max-range``,
the grid from ``plan_grid``), so both libraries get the same origins and end
points.  OctoMap gets each scan as one ``insertPointCloud`` call: points at
z = 0 from the scan's origin at z = 0.  Both use OctoMap's default sensor
model (hit 0.7, miss 0.4, clamping 0.1192 / 0.971, read from a fresh
``OcTree`` and passed to certgrid explicitly, though its defaults are the same).

Timed, best of ``--repeat`` (the runs interleaved, since the machine is shared):

* certgrid: ``Bayes.integrate`` of the placed beams plus ``result()``
  (integration), and ``build_map`` end to end (read, place, integrate, map);
  and the ``certgrid build`` command in a subprocess (start-up and writing the
  NPZ included);
* OctoMap: the loop of ``insertPointCloud`` calls over the same scans, with its
  defaults (``lazy_eval=False``: inner nodes updated after every scan) and with
  ``lazy_eval=True`` plus one ``updateInnerOccupancy()`` at the end (its faster
  mode).  Its reading time is certgrid's (the rays are certgrid's), reported
  beside it.

OctoMap casts 3-D rays (an octree, a 3-D DDA); certgrid casts 2-D rays into a
flat grid.  The agreement of the two maps is counted over certgrid's grid
cells: OctoMap's class of a cell is that of the leaf holding (x, y, 0.025) at
the cell centre (leaves are iterated, pruned leaves cover several cells; no
leaf: unknown).  Two rules, each applied to both maps:

* OctoMap's ``isNodeOccupied`` (log-odds >= logit(0.5)) against certgrid's
  ``classify`` with both thresholds 0.5 (observed and > 0.5 occupied, < 0.5 free);
* nav2's 0.65 / 0.25 (certgrid's ``classify`` default, OctoMap's
  ``getOccupancy()`` likewise).

Then the whole processes, log by log, over every shared Radish log (``../shared/realdata/radish``)
and the Intel log (``--logs`` picks some, by short name or path): the ``certgrid build``
command (bayes, OctoMap's sensor model, no-returns cleared, NPZ) against OctoMap's whole
process (:data:`OCTOMAP_PROCESS`: read the FLASER lines, insert each scan lazily, write the
``.bt``), interleaved, best of ``--repeat``, after one warm-up run.  Both get the same rays:
CARMEN's beam layout, the laser's mount offset from the log's PARAM lines, every scan at the
pose on its own line in file order (certgrid's repair of unusable stamps), and the benchmark
checks that OctoMap's process inserts as many rays as certgrid places.  Both run with Python's
bytecode cached, as installed packages are.  The targets (the Intel log 5x, the others 4x) are
judged on each process's CPU time (user + system: both run on one thread, and on a shared
machine wall time also counts waiting for other processes); ``--by-wall`` judges wall time.
Exit status 1 when a target is missed.

Run from the repository root (``pip install ".[bench]"`` installs octomap-python)::

    python benchmarks/bench_octomap.py [--log PATH] [--repeat 3] [--profile] [--logs intel orebro ...]
    python benchmarks/bench_octomap.py --table-only      # the per-log table alone

About a minute on the 2-core development machine for the Intel part (``--repeat 3``), five for the
table (freiburg-079: OctoMap takes some 30 s a run).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: ``../shared/realdata`` of the checkout (or of the folder above it: a worktree's).
REALDATA = next(
    (p / "shared" / "realdata" for p in ROOT.parents if (p / "shared" / "realdata").is_dir()),
    ROOT.parent / "shared" / "realdata",
)
DEFAULT_LOG = REALDATA / "radish-intel" / "intel-corrected.log.gz"
#: The whole command against OctoMap's whole process, on the Intel log.
WHOLE_TARGET = 5.0


def load_rays(path: str, resolution: float, max_range: float):
    """certgrid's placed beams of the whole log, the grid, the frame and the time it took."""
    from certgrid.fusion.geometry import Frame
    from certgrid.fusion.pipeline import GateSpec, GridSpec, _Counts, _Gate, _place, plan_grid, resolve_sensors
    from certgrid.fusion.types import Beams
    from certgrid.readers import open_log

    t0 = time.perf_counter()
    log = open_log(path)
    # OctoMap clears a no-return beam to the max range: so do these rays (certgrid's default discards them)
    sensors = [replace(s, no_return="clear") for s in resolve_sensors(log.sensors, [], path, max_range=max_range)]
    grid = plan_grid(log, sensors, GridSpec(resolution))
    frame = Frame.for_reach(grid, 0.0)  # lasers only: build_map's reach is that of cone sensors
    gate, counts = _Gate(sensors, GateSpec(), resolution), _Counts()
    parts = [b for chunk in log.chunks() if (b := _place(log, sensors, chunk, frame, gate, counts)) is not None]
    fields = ("time", "sensor", "x", "y", "yaw", "range", "occupied")
    beams = Beams(*(np.concatenate([getattr(p, k) for p in parts]) for k in fields))
    return log, sensors, grid, frame, beams, counts, time.perf_counter() - t0


def octomap_scans(beams, max_range: float):
    """One (points (n, 3), origin (3,)) per scan; a no-return's point lies beyond max range."""
    new = np.ones(len(beams), bool)
    new[1:] = (beams.time[1:] != beams.time[:-1]) | (beams.sensor[1:] != beams.sensor[:-1])
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(beams)]
    r = np.where(beams.occupied, beams.range.astype(np.float64), 2.0 * max_range)
    pts = np.stack([beams.x + r * np.cos(beams.yaw), beams.y + r * np.sin(beams.yaw), np.zeros(len(r))], axis=1)
    scans = []
    for a, b in zip(starts.tolist(), ends.tolist()):
        if np.ptp(beams.x[a:b]) or np.ptp(beams.y[a:b]):
            raise SystemExit("a scan's beams have different origins; OctoMap's insertPointCloud takes one")
        scans.append((np.ascontiguousarray(pts[a:b]), np.array([beams.x[a], beams.y[a], 0.0])))
    return scans


def octomap_insert(octomap, scans, resolution: float, max_range: float, lazy: bool):
    tree = octomap.OcTree(resolution)
    t0 = time.perf_counter()
    for points, origin in scans:
        tree.insertPointCloud(points, origin, maxrange=max_range, lazy_eval=lazy)
    if lazy:
        tree.updateInnerOccupancy()
    return tree, time.perf_counter() - t0


def octomap_classes(tree, grid):
    """OctoMap's classes on certgrid's cells, by both rules: (isNodeOccupied / 0.5 rule, nav2 rule)."""
    res = grid.resolution
    rows = []
    for leaf in tree.begin_leafs():
        x, y, z = leaf.getCoordinate()
        s = leaf.getSize()
        if not (z - s / 2 <= 0.025 < z + s / 2):
            continue
        rows.append((x, y, s, 1.0 if tree.isNodeOccupied(leaf) else 0.0, leaf.getOccupancy()))
    a = np.array(rows, np.float64).reshape(-1, 5)
    rule05 = np.full(grid.shape, -1, np.int8)
    nav2 = np.full(grid.shape, -1, np.int8)
    for size in np.unique(a[:, 2]):
        sel = a[a[:, 2] == size]
        k = max(1, int(round(size / res)))  # cells along a leaf's side
        j0 = np.floor((sel[:, 0] - size / 2 - grid.origin_x) / res + 0.5).astype(np.int64)
        i0 = np.floor((sel[:, 1] - size / 2 - grid.origin_y) / res + 0.5).astype(np.int64)
        c05 = np.where(sel[:, 3] > 0, 100, 0).astype(np.int8)
        p = sel[:, 4]
        cnav = np.where(p > 0.65, 100, np.where(p < 0.25, 0, -1)).astype(np.int8)
        for di in range(k):
            for dj in range(k):
                i, j = i0 + di, j0 + dj
                ok = (i >= 0) & (i < grid.height) & (j >= 0) & (j < grid.width)
                rule05[i[ok], j[ok]] = c05[ok]
                nav2[i[ok], j[ok]] = cnav[ok]
    return rule05, nav2, len(a), int((rule05 >= 0).sum())


def agreement(a: np.ndarray, b: np.ndarray) -> dict:
    """Fractions of cells both maps call occupied / free / unknown, of all cells and of the cells
    either map knows; and per class, both / either."""
    both = {name: int(((a == v) & (b == v)).sum()) for name, v in (("occupied", 100), ("free", 0), ("unknown", -1))}
    either = {name: int(((a == v) | (b == v)).sum()) for name, v in (("occupied", 100), ("free", 0), ("unknown", -1))}
    known = int(((a != -1) | (b != -1)).sum())
    return {
        "cells": a.size,
        "known": known,
        "both": both,
        "either": either,
        "agree": sum(both.values()),
        "agree_known": both["occupied"] + both["free"],
    }


def print_agreement(title: str, ag: dict) -> None:
    n, k = ag["cells"], ag["known"]
    b, e = ag["both"], ag["either"]
    print(f"  {title}:")
    print(
        f"    of all {n:,} cells: both occupied {b['occupied'] / n:.4f}, both free {b['free'] / n:.4f}, "
        f"both unknown {b['unknown'] / n:.4f}; agree on {ag['agree'] / n:.4f}"
    )
    print(
        f"    of the {k:,} cells either map knows: both occupied {b['occupied'] / k:.4f}, "
        f"both free {b['free'] / k:.4f}; agree on {ag['agree_known'] / k:.4f} (the rest: one map "
        f"knows the cell and the other does not, or they disagree)"
    )
    print(
        f"    per class, both / either: occupied {b['occupied']:,} / {e['occupied']:,} = "
        f"{b['occupied'] / max(1, e['occupied']):.3f}, free {b['free']:,} / {e['free']:,} = "
        f"{b['free'] / max(1, e['free']):.3f}"
    )


def profile_build(build_args: list[str], top: int = 14) -> None:
    """cProfile of ``certgrid build BUILD_ARGS`` run in this process (after one warm-up run)."""
    import cProfile
    import io
    import pstats

    from certgrid.cli.main import cli

    with tempfile.TemporaryDirectory() as tmp:
        args = [a if not a.endswith("/intel") else str(Path(tmp) / "intel") for a in build_args]
        cli.main(["build", *args], standalone_mode=False)
        prof = cProfile.Profile()
        prof.enable()
        cli.main(["build", *args], standalone_mode=False)
        prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    print("\nprofile of the certgrid build command (own time):")
    for line in out.getvalue().splitlines():
        if line.strip() and not line.startswith(("   Ordered", "   List")):
            print("  " + line.replace(str(ROOT) + "/", "").replace(sys.prefix, "<python>"))


#: OctoMap's whole process, as a user of octomap-python would write it: read the CARMEN log's
#: FLASER lines, insert each scan from its laser pose (no-returns cleared to the max range), write
#: the tree (.bt).  The rays are certgrid's: CARMEN's beam layout (180 beams one degree apart from
#: -90 degrees, another count spread over 180 degrees, ends included), the laser mounted ``mount_x``
#: ahead of the line's pose, ranges at or beyond ``max_range`` no-returns, every scan at the pose on
#: its own line in file order (what certgrid does where stamps are unusable; a log whose stamps
#: order the scans has them in file order already).  It prints the number of rays it inserted.
OCTOMAP_PROCESS = """
import gzip, math, sys
import numpy as np
import octomap
log, out, res, max_range, mount_x = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
tree = octomap.OcTree(res)
rays = 0
opener = gzip.open if log.endswith(".gz") else open
with opener(log, "rt") as f:
    for line in f:
        if not line.startswith("FLASER "):
            continue
        t = line.split()
        n = int(t[1])
        r = np.array(t[2 : 2 + n], dtype=np.float64)
        x, y, th = (float(v) for v in t[2 + n : 5 + n])
        x, y = x + mount_x * math.cos(th), y + mount_x * math.sin(th)
        step = math.pi / 180 if n == 180 else math.pi / (n - 1)
        a = th - math.pi / 2 + np.arange(n) * step
        r = np.where(r >= max_range, 2 * max_range, r)
        pts = np.stack([x + r * np.cos(a), y + r * np.sin(a), np.zeros(n)], axis=1)
        tree.insertPointCloud(pts, np.array([x, y, 0.0]), maxrange=max_range, lazy_eval=True)
        rays += n
tree.updateInnerOccupancy()
tree.writeBinary(out.encode())
print(rays)
"""


def child_env() -> dict[str, str]:
    """The environment of the timed processes: Python's bytecode cached (in a folder of its own,
    :data:`PYCACHE`), as for an installed package (pip compiles it), even where the shell says
    ``PYTHONDONTWRITEBYTECODE``; otherwise every certgrid module would be compiled at every start."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(PYCACHE)
    return env


#: Where the timed processes keep their bytecode (see :func:`child_env`).
PYCACHE = Path(tempfile.gettempdir()) / "certgrid-bench-pycache"


def _timed_run(cmd: list[str]) -> tuple[float, int]:
    t0 = time.perf_counter()
    code = subprocess.run(cmd, capture_output=True, env=child_env()).returncode
    return time.perf_counter() - t0, code


#: The whole command against OctoMap's whole process, on the other Radish logs.
WHOLE_TARGET_OTHERS = 4.0
#: The shared Radish logs (beside the Intel log).
RADISH = REALDATA / "radish"


def certgrid_command(log: str, out: str, res: float, max_range: float, given: dict) -> list[str]:
    """The ``certgrid build`` command: bayes with OctoMap's sensor model, no-returns cleared, NPZ."""
    cmd = [sys.executable, "-m", "certgrid.cli.main", "build", log, "--method", "bayes", "-r", str(res)]
    cmd += ["--max-range", str(max_range), "--set", "sensors.flaser.no_return=clear"]
    cmd += ["-f", "npz", "-q", "--overwrite", "-o", out]
    return cmd + [a for k, v in given.items() for a in ("--set", f"method.bayes.{k}={v}")]


def octomap_command(log: str, out: str, res: float, max_range: float, mount_x: float) -> list[str]:
    """OctoMap's whole process (:data:`OCTOMAP_PROCESS`) on ``log``."""
    return [sys.executable, "-c", OCTOMAP_PROCESS, log, out, str(res), str(max_range), repr(float(mount_x))]


def _run(cmd: list[str], what: str) -> tuple[float, float, str]:
    """Wall time, CPU time (user + system of the child) and stdout of one run of ``cmd``."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=child_env())
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        sys.exit(f"bench_octomap: {what} failed: {' '.join(cmd[:5])} ...\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def compare_whole(cmd: list[str], octo_cmd: list[str], repeat: int) -> dict:
    """Both whole processes, interleaved, best of ``repeat``: ``{"certgrid": (wall, cpu),
    "octomap": (wall, cpu), "octomap_rays": n}`` (each best taken on its own)."""
    best = {"certgrid": (math.inf, math.inf), "octomap": (math.inf, math.inf)}
    rays = -1
    _run(cmd, "certgrid build")  # a warm-up: bytecode compiled and cached, the log in the page cache
    for _ in range(repeat):
        for name, c in (("certgrid", cmd), ("octomap", octo_cmd)):
            wall, cpu, out = _run(c, "certgrid build" if name == "certgrid" else "OctoMap's process")
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
            if name == "octomap":
                rays = int(out.split()[-1])
    return {**best, "octomap_rays": rays}


def shared_logs() -> dict[str, Path]:
    """Every shared Radish log by its short name (``intel``, ``freiburg-079``, ...), the Intel log first."""
    logs = {"intel": DEFAULT_LOG}
    for path in sorted(RADISH.glob("*.log.gz")):
        logs[path.name.removesuffix(".log.gz").removesuffix("-corrected")] = path
    return {k: v for k, v in logs.items() if v.exists()}


def pick_logs(wanted: list[str] | None) -> dict[str, Path]:
    """The logs ``--logs`` names (short names or paths); all shared logs without it."""
    logs = shared_logs()
    if not wanted:
        return logs
    out = {}
    for w in wanted:
        if w in logs:
            out[w] = logs[w]
        elif Path(w).exists():
            out[Path(w).name.removesuffix(".gz").removesuffix(".log").removesuffix("-corrected")] = Path(w)
        else:
            sys.exit(f"bench_octomap: --logs {w}: neither a shared log ({', '.join(logs)}) nor a file")
    return out


def certgrid_rays(path: str, res: float, max_range: float) -> tuple[int, float]:
    """certgrid's rays of ``path`` (placed beams) and its laser's forward mount; the log must hold
    one FLASER laser mounted on the robot's axis, as OctoMap's process reads it."""
    log, sensors, _grid, _frame, beams, _counts, _t = load_rays(path, res, max_range)
    (s,) = sensors
    if s.topic != "FLASER" or s.y or s.yaw or s.min_range > 0 or s.gate or s.max_range != max_range:
        sys.exit(f"bench_octomap: {path}: OctoMap's process reads one FLASER laser on the axis; this log has {s}")
    return len(beams), s.x


def whole_table(
    logs: dict[str, Path], repeat: int, res: float, max_range: float, given: dict, by_wall: bool = False
) -> bool:
    """The whole ``certgrid build`` against OctoMap's whole process, log by log: print the table,
    True if every target is met.  Judged on each process's CPU time (user + system; both run on
    one thread, so on an idle machine it is their wall time, while on a shared one wall time also
    counts waiting for the other processes), or with ``by_wall`` on wall time."""
    import os

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in logs.items():
            rays, mount_x = certgrid_rays(str(path), res, max_range)
            cmd = certgrid_command(str(path), str(Path(tmp) / name), res, max_range, given)
            octo_cmd = octomap_command(str(path), str(Path(tmp) / f"{name}.bt"), res, max_range, mount_x)
            got = compare_whole(cmd, octo_cmd, repeat)
            if got["octomap_rays"] != rays:
                sys.exit(
                    f"bench_octomap: {name}: OctoMap's process inserted {got['octomap_rays']:,} rays, "
                    f"certgrid places {rays:,}: not the same rays"
                )
            target = WHOLE_TARGET if name == "intel" else WHOLE_TARGET_OTHERS
            rows.append((name, rays, got["certgrid"], got["octomap"], target))
            print(f"  {name}: done (load average {os.getloadavg()[0]:.2f})", flush=True)
    print(
        f"\nthe whole certgrid build command against OctoMap's whole process, best of {repeat}, interleaved "
        f"(load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}):"
    )
    print(f"(judged on {'wall time' if by_wall else 'CPU time (user + system) of each process'})")
    print(
        "| log | rays (both) | certgrid CPU s (wall) | OctoMap CPU s (wall) | OctoMap / certgrid CPU (wall) | target |"
    )
    print("|---|---|---|---|---|---|")
    ok = True
    for name, rays, (cw, cc), (ow, oc), target in rows:
        met = (ow / cw if by_wall else oc / cc) >= target
        ok &= met
        print(
            f"| {name} | {rays:,} | {cc:.2f} ({cw:.2f}) | {oc:.2f} ({ow:.2f}) | {oc / cc:.2f} ({ow / cw:.2f}) | "
            f">= {target:g}: {'met' if met else '**not met**'} |"
        )
    return ok


def intel_detail(args, octomap, given: dict) -> None:
    """The Intel log: insertion times of the same placed rays, build_map, the whole command, agreement."""
    from certgrid.fusion import METHODS
    from certgrid.fusion.pipeline import GridSpec, build_map, method_params
    from certgrid.writers.mapserver import Thresholds, classify

    res, max_range = args.resolution, args.max_range
    log, sensors, grid, frame, beams, counts, t_read = load_rays(args.log, res, max_range)
    t0 = time.perf_counter()
    scans = octomap_scans(beams, max_range)
    t_points = time.perf_counter() - t0
    n_hit = int(beams.occupied.sum())
    print(f"log: {args.log}")
    print(
        f"  {counts.total:,} beams in {len(scans)} scans, {len(beams):,} used: {n_hit:,} returns, "
        f"{len(beams) - n_hit:,} at or beyond {max_range:g} m (no-return: cleared to {max_range:g} m, not marked)"
    )
    print(
        f"  certgrid grid {grid.width} x {grid.height} = {grid.width * grid.height:,} cells of {res * 100:g} cm "
        f"(the pose track grown by {max_range:g} m)"
    )
    print(
        f"  sensor model (OctoMap's defaults, both): hit {given['p_hit']}, miss {given['p_miss']}, "
        f"clamping {given['clamp_min']} / {given['clamp_max']}"
    )
    with open("/proc/self/maps") as f:
        omp = any("gomp" in line or "libomp" in line for line in f)
    threads = (
        "an OpenMP runtime is loaded: insertPointCloud may use both cores"
        if omp
        else "no OpenMP runtime loaded: one thread, as certgrid"
    )
    print(f"  OctoMap's extension: {threads}")
    print(
        f"  reading and placing the rays (certgrid's reader and _place, shared by both): {t_read:.3f} s; "
        f"turning them into OctoMap point clouds: {t_points:.3f} s"
    )

    Bayes = METHODS["bayes"]
    params = method_params(Bayes, sensors, given, "bench")
    best = {"integrate": math.inf, "octomap": math.inf, "octomap_lazy": math.inf, "build": math.inf}
    result = tree = None
    build_info = None
    for _ in range(args.repeat):
        calc = Bayes(frame, sensors, params)
        t0 = time.perf_counter()
        calc.integrate(beams)
        result = calc.result()
        best["integrate"] = min(best["integrate"], time.perf_counter() - t0)
        del calc
        tree, t = octomap_insert(octomap, scans, res, max_range, lazy=False)
        best["octomap"] = min(best["octomap"], t)
        _tree_lazy, t = octomap_insert(octomap, scans, res, max_range, lazy=True)
        best["octomap_lazy"] = min(best["octomap_lazy"], t)
        del _tree_lazy
        m = build_map(log, sensors, Bayes, given, grid=GridSpec(res))
        if m.info["timings"]["build_s"] < best["build"]:
            best["build"] = m.info["timings"]["build_s"]
            build_info = m.info["timings"]
        del m

    with tempfile.TemporaryDirectory() as tmp:
        cmd = certgrid_command(args.log, str(Path(tmp) / "intel"), res, max_range, given)
        octo_cmd = octomap_command(args.log, str(Path(tmp) / "intel.bt"), res, max_range, sensors[0].x)
        whole = compare_whole(cmd, octo_cmd, args.repeat)
    cli, octo_whole = whole["certgrid"][0], whole["octomap"][0]
    startup, _ = min(_timed_run([sys.executable, "-c", "import certgrid.cli.main"]) for _ in range(3))
    shown = " ".join(a if " " not in a else repr(a) for a in ["certgrid"] + cmd[3:])

    print(
        f"\ntimes, best of {args.repeat} (OctoMap casts 3-D rays through an octree; certgrid 2-D rays "
        f"through a flat grid):"
    )
    print(f"  certgrid bayes integration (Bayes.integrate of the placed rays + result()): {best['integrate']:.3f} s")
    print(
        f"  certgrid build_map of the opened log (read chunks {build_info['read_s']:.3f} s + place and integrate "
        f"{build_info['integrate_s']:.3f} s + map): {best['build']:.3f} s"
    )
    print(
        f"  certgrid build command in a subprocess (start-up, read, integrate, write the NPZ): {cli:.3f} s "
        f"(of which Python start-up and importing certgrid: {startup:.3f} s)"
    )
    print(f"    {shown}")
    print(
        f"  OctoMap insertPointCloud of the same {len(scans)} scans, defaults (lazy_eval=False): "
        f"{best['octomap']:.3f} s"
    )
    print(f"  OctoMap insertPointCloud, lazy_eval=True + one updateInnerOccupancy(): {best['octomap_lazy']:.3f} s")
    print(
        f"  OctoMap's whole process in a subprocess (start-up, read the FLASER lines, insert lazily, write .bt): "
        f"{octo_whole:.3f} s"
    )
    fastest = min(best["octomap"], best["octomap_lazy"])
    ratios = [
        (
            "OctoMap's fastest insertion / certgrid integration (both from the same placed rays)",
            fastest / best["integrate"],
        ),
        ("OctoMap's default insertion / certgrid integration", best["octomap"] / best["integrate"]),
        (
            "(reading + OctoMap's fastest insertion) / certgrid build_map (both read the log)",
            (t_read + t_points + fastest) / best["build"],
        ),
        ("OctoMap's fastest insertion alone / certgrid build_map", fastest / best["build"]),
        (
            "OctoMap's fastest insertion alone / the whole certgrid build command (the command "
            f"also pays {startup:.2f} s of Python start-up and imports, reading and writing)",
            fastest / cli,
        ),
    ]
    for what, ratio in ratios:
        print(
            f"  {what}: {ratio:.2f} (target > 1, certgrid faster; OctoMap casts 3-D rays): "
            f"{'met' if ratio > 1 else 'NOT met'}"
        )
    whole = octo_whole / cli
    print(
        f"  OctoMap's whole process / the whole certgrid build command: {whole:.2f} (target >= {WHOLE_TARGET:g}): "
        f"{'met' if whole >= WHOLE_TARGET else 'NOT met'}"
    )

    rule05, nav2, n_leaves, in_grid = octomap_classes(tree, grid)
    print(
        f"\nagreement over certgrid's {grid.width * grid.height:,} cells (OctoMap: {n_leaves:,} leaves at z = 0, "
        f"{in_grid:,} cells of the grid covered; OctoMap tree of {tree.size():,} nodes):"
    )
    print_agreement(
        "OctoMap's isNodeOccupied (log-odds >= 0, p >= 0.5) vs certgrid classify at 0.5 / 0.5",
        agreement(classify(result, Thresholds(0.5, 0.5)), rule05),
    )
    print_agreement(
        "nav2 thresholds for both (p > 0.65 occupied, p < 0.25 free, else unknown)",
        agreement(classify(result, Thresholds(0.65, 0.25)), nav2),
    )
    if args.profile:
        profile_build(cmd[4:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default=str(DEFAULT_LOG), help="the Intel CARMEN log (default: %(default)s)")
    ap.add_argument("-r", "--resolution", type=float, default=0.05)
    ap.add_argument("--max-range", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    ap.add_argument(
        "--logs",
        nargs="+",
        metavar="LOG",
        help="the logs of the whole-process table: short names (intel, freiburg-079, ...) or paths "
        "(default: every shared Radish log and the Intel log)",
    )
    ap.add_argument(
        "--by-wall",
        action="store_true",
        help="judge the table's targets on wall time (default: each process's CPU time; the machine is shared)",
    )
    ap.add_argument(
        "--table-only",
        action="store_true",
        help="only the whole-process table (not the Intel log's insertion times and agreement)",
    )
    ap.add_argument(
        "--profile",
        action="store_true",
        help="cProfile the certgrid build command (in this process) and print the top functions",
    )
    args = ap.parse_args()
    from certgrid.fusion.parts import keep_freed_memory

    keep_freed_memory()  # as the certgrid command does: the in-process times measure what it runs
    try:
        import octomap
    except ImportError:
        sys.exit(
            'bench_octomap: octomap-python is not installed: pip install octomap-python (or pip install ".[bench]")'
        )
    if not args.table_only and not Path(args.log).exists():
        sys.exit(
            f"bench_octomap: the Intel CARMEN log is not there: {args.log} "
            f"(Radish's intel-corrected.log.gz under ../shared/realdata/radish-intel/; or pass --log)"
        )

    res, max_range = args.resolution, args.max_range
    probe = octomap.OcTree(res)
    octo = {
        "p_hit": probe.getProbHit(),
        "p_miss": probe.getProbMiss(),
        "clamp_min": probe.getClampingThresMin(),
        "clamp_max": probe.getClampingThresMax(),
    }
    given = {k: float(f"{v:.6g}") for k, v in octo.items()}

    if not args.table_only:
        intel_detail(args, octomap, given)
    print()
    if not whole_table(pick_logs(args.logs), args.repeat, res, max_range, given, args.by_wall):
        sys.exit(1)


if __name__ == "__main__":
    main()

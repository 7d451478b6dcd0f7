"""Sonar integration on the numpy path: numpy's float32 ``arctan2`` against the polynomial
arctangent (``certgrid.fusion.geometry.arctan2_f32``), interleaved in one process.

On a machine whose numpy has no vectorised float32 ``arctan2`` (numpy builds one only for Linux on
x86-64 with AVX-512), certgrid uses the polynomial; emulate such a machine on an AVX-512 one with::

    NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR" python benchmarks/bench_sonar_numpy.py

(numpy 2.4's dispatch names; before 2.4: ``"AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL
AVX512_ICL AVX512_SPR"``).  For each calculus, [Ivanjko09]'s corridor of ``certgrid bench``
(``--readings`` sonar readings, quadratic lobe, 10 cm cells, gate off) is built with each arctangent,
best of ``--repeat`` of the build's CPU time (thread time; the log is in memory, so nearly all
of it is integration), the runs alternating; the maps are
compared (largest log-odds or mass difference, and the cells whose class at 0.35 / 0.65 changes).
Run from the repository root::

    python benchmarks/bench_sonar_numpy.py [--readings 100000] [--repeat 5] [--methods bayes,dempster,fuzzy]
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from certgrid.fusion import METHODS, geometry, kernel
from certgrid.fusion.bench import CORRIDOR_BOUNDS, machine, synthetic_sonar_log
from certgrid.fusion.parts import keep_freed_memory
from certgrid.fusion.pipeline import GateSpec, GridSpec, build_map


def build(log, sensors, method: str, arctan: str):
    """(CPU seconds of the build, its integration most of them; map) with ``arctan`` ("numpy" or "polynomial"),
    on the numpy path (the compiled kernel, where built, would take the cones)."""
    before, geometry.ARCTAN = geometry.ARCTAN, arctan
    try:
        calc = METHODS[method]
        with kernel.numpy_only():
            t0 = time.thread_time()
            out = build_map(log, sensors, calc, {}, grid=GridSpec(0.1, CORRIDOR_BOUNDS), gate=GateSpec(0.0, 0.0))
            cpu = time.thread_time() - t0
    finally:
        geometry.ARCTAN = before
    return cpu, out


def classes(occupancy: np.ndarray) -> np.ndarray:
    return np.digitize(np.nan_to_num(occupancy, nan=0.5), [0.35, 0.65])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--readings", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--methods", default="bayes,dempster,fuzzy")
    args = ap.parse_args()
    keep_freed_memory()  # as the certgrid command does: numpy's temporaries reuse freed memory
    m = machine()
    flags = " ".join(m.get("cpu_flags") or [])
    print(f"CPU: {m.get('cpu', '?')}; vector flags {flags}; load average {os.getloadavg()[0]:.2f}")
    print(f"numpy {np.__version__}; its float32 arctan2 vectorised here: {geometry.numpy_arctan2_vectorised()}")
    print(f"NPY_DISABLE_CPU_FEATURES={os.environ.get('NPY_DISABLE_CPU_FEATURES', '')!r}")
    log, sensors = synthetic_sonar_log(args.readings)
    print("| method | numpy arctan2 | polynomial | speed-up | largest map difference | cells changing class |")
    print("|---|---|---|---|---|---|")
    for method in args.methods.split(","):
        best = {"numpy": math.inf, "polynomial": math.inf}
        maps = {}
        for _ in range(args.repeat):
            for arctan in best:
                t, maps[arctan] = build(log, sensors, method, arctan)
                best[arctan] = min(best[arctan], t)
        a, b = maps["numpy"], maps["polynomial"]
        layer = {"bayes": "log_odds", "dempster": "m_occupied", "fuzzy": "mu_occupied"}.get(method)
        x, y = (a.layers[layer], b.layers[layer]) if layer in a.layers else (a.occupancy, b.occupancy)
        diff = float(np.nanmax(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
        changed = int(np.count_nonzero(classes(a.occupancy) != classes(b.occupancy)))
        n, p = best["numpy"], best["polynomial"]
        print(
            f"| {method} | {n:.3f} s | {p:.3f} s | {n / p:.2f} | {layer} {diff:.2e} | {changed} of {a.occupancy.size} |"
        )


if __name__ == "__main__":
    main()

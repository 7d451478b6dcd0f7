"""The evidence calculi's log(1 - m) on their own masses: numpy's float64 ``log1p`` against ``log`` and
Kahan's log1p from ``log`` (Goldberg 1991, Theorem 4), per element, interleaved in one process.

Dempster and fuzzy add w log(1 - m) per (reading, cell) pair ([Ivanjko09] eq 17-20, 23-24); without
AVX-512 numpy's float64 ``log1p`` and ``log`` are both the C library's, element by element.  This
measures whether ``log`` would be a cheaper route there (the arctangent's kind: numpy's operations in
numpy and the same ones in C around numpy's loop), on the masses a corridor build really makes
(``certgrid bench``'s log, numpy path: every array ``weighted_log1m`` is given), in tiles of the
compiled path's size, and prints each way's largest difference from ``log1p`` in ulp.  Emulate an
AVX2 machine on an AVX-512 one with::

    NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR" python benchmarks/bench_log1m.py

Run from the repository root: ``python benchmarks/bench_log1m.py [--readings 20000] [--repeat 7]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from certgrid.fusion import METHODS, dempster, evidence, fuzzy, kernel
from certgrid.fusion.bench import CORRIDOR_BOUNDS, machine, synthetic_sonar_log
from certgrid.fusion.pipeline import GateSpec, GridSpec, build_map

TILE = kernel.TILE_PAIRS

#: log(1 - m) of x = -m and u = 1 + x into out, three ways.
WAYS = {
    "log1p": lambda x, u, out: np.log1p(x, out=out),
    "log": lambda x, u, out: np.log(u, out=out),
    "kahan": lambda x, u, out: kahan(x, u, out),
}


def masses(method: str, readings: int) -> np.ndarray:
    """Every mass ``weighted_log1m`` gets in a corridor build (numpy path), as float64, in order."""
    got = []
    real = evidence.weighted_log1m

    def spy(mass, weight):
        got.append(np.asarray(mass, np.float64).ravel())
        return real(mass, weight)

    mods = (evidence, dempster, fuzzy)
    for mod in mods:
        mod.weighted_log1m = spy
    try:
        log, sensors = synthetic_sonar_log(readings)
        with kernel.numpy_only():
            build_map(log, sensors, METHODS[method], {}, grid=GridSpec(0.1, CORRIDOR_BOUNDS), gate=GateSpec(0.0, 0.0))
    finally:
        for mod in mods:
            mod.weighted_log1m = real
    return np.concatenate(got)


def kahan(x: np.ndarray, u: np.ndarray, out: np.ndarray) -> np.ndarray:
    """log1p(x) as x where u = 1 + x is 1, else log(u) x / (u - 1) (Kahan; Goldberg 1991, Theorem 4)."""
    np.log(u, out=out)
    with np.errstate(divide="ignore", invalid="ignore"):
        out *= x / (u - 1.0)
    np.copyto(out, x, where=u == 1.0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--readings", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    m = machine()
    print(f"CPU: {m['cpu']}; numpy {np.__version__}; load average {os.getloadavg()[0]:.2f}")
    print(f"NPY_DISABLE_CPU_FEATURES={os.environ.get('NPY_DISABLE_CPU_FEATURES', '')!r}")
    print("| method | masses | median | log1p(-m) | log(1 - m) | Kahan (numpy) | log's / Kahan's max ulp from log1p |")
    print("|---|---|---|---|---|---|---|")
    for method in ("dempster", "fuzzy"):
        mass = masses(method, args.readings)
        n = len(mass) // TILE * TILE
        x = -mass[:n]
        u = 1.0 + x
        out = np.empty(TILE)
        best = dict.fromkeys(WAYS, np.inf)
        for _ in range(args.repeat):
            for name, f in WAYS.items():
                t0 = time.perf_counter()
                for k in range(0, n, TILE):
                    f(x[k : k + TILE], u[k : k + TILE], out)
                best[name] = min(best[name], (time.perf_counter() - t0) / n * 1e9)
        with np.errstate(divide="ignore", invalid="ignore"):
            ref = np.log1p(x)
            ulp = np.spacing(np.abs(ref))
            err = [float(np.nanmax(np.abs(v - ref) / ulp)) for v in (np.log(u), kahan(x, u, np.empty(n)))]
        print(
            f"| {method} | {n:,} | {np.median(mass):.3g} | {best['log1p']:.2f} ns | {best['log']:.2f} ns | "
            f"{best['kahan']:.2f} ns | {err[0]:.0f} / {err[1]:.0f} |"
        )


if __name__ == "__main__":
    main()

"""Speed measured as ratios within one run: [Ivanjko09]'s Table 1 for certgrid.

The floor is the scatter (DESIGN.md §5): a bare ``np.bincount`` of float64
(cell, value) pairs into the same grid, as many as the build scattered
(template cells outside every lobe included) and as many as changed a cell
(the footprint: the work any sonar build must do, however tight its
templates).  Timings on shared machines are noisy, so each floor is timed
right after each build, in the same process, and every number is the best
of ``repeat`` such rounds; the rows name the CPU (:func:`machine`), since
the ratios depend on its vector units.  ``certgrid bench`` prints
:func:`bench_methods`.
"""

from __future__ import annotations

import math
import os
import platform
import time

import numpy as np

from certgrid.readers.base import InputError, Log, ParamName, PoseTrack, Readings
from certgrid.readers.presets import pioneer3dx

from . import METHODS
from .pipeline import GateSpec, GridSpec, build_map

__all__ = [
    "CORRIDOR_BOUNDS",
    "synthetic_sonar_log",
    "bench_sonar",
    "bench_methods",
    "machine",
    "targets",
    "TABLE1_MS",
    "TABLE1_KB",
    "TABLE1_CELLS",
]

#: [Ivanjko09]'s corridor: 6 m x 27 m at 10 cm (§4; Table 1's grid).
CORRIDOR_BOUNDS = (0.0, 0.0, 27.0, 6.0)


def synthetic_sonar_log(n_readings: int, seed: int = 0, chunk: int = 65536) -> tuple[Log, list]:
    """A Pioneer 3-DX driving up and down [Ivanjko09]'s 6 m x 27 m corridor (centre line y = 3 m,
    x from 1 to 26 m, 0.1 s per step), 16 sonars per step, ranges uniform in [0.3, 3.2] m
    (some beyond the 3 m cut)."""
    rng = np.random.default_rng(seed)
    sensors = pioneer3dx()
    steps = math.ceil(n_readings / len(sensors))
    t = np.arange(steps, dtype=np.float64) * 0.1
    phase = (t * 0.4) % 50.0  # 0.4 m/s, 25 m each way
    forward = phase < 25.0
    x = np.where(forward, 1.0 + phase, 51.0 - phase)
    y = np.full(steps, 3.0)
    yaw = np.where(forward, 0.0, math.pi) + rng.normal(0.0, 0.05, steps)
    poses = PoseTrack(t, x, y, (yaw + math.pi) % (2 * math.pi) - math.pi)
    times = np.repeat(t, len(sensors))[:n_readings]
    sensor = np.tile(np.arange(len(sensors), dtype=np.int32), steps)[:n_readings]
    ranges = rng.uniform(0.3, 3.2, n_readings).astype(np.float32)

    def chunks():
        for a0 in range(0, n_readings, chunk):
            sl = slice(a0, a0 + chunk)
            yield Readings.of(times[sl], sensor[sl], ranges[sl])

    return Log("synthetic", "synthetic", sensors, poses, chunks, reading_count=n_readings), sensors


#: The CPU flags that decide numpy's vector loops, as /proc/cpuinfo spells them.
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "neon", "asimd", "sve")


def machine(cpuinfo: str = "/proc/cpuinfo") -> dict:
    """The machine a benchmark ran on: CPU model, its vector flags among :data:`VECTOR_FLAGS`
    (``None`` where the system does not say), logical CPUs and numpy's version.

    Parameters
    ----------
    cpuinfo : str
        Linux's CPU description; elsewhere (no such file) the model is ``platform.processor()``.
    """
    model, flags = None, None
    try:
        with open(cpuinfo, encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key in ("model name", "cpu model", "hardware") and model is None:
                    model = value.strip()
                elif key in ("flags", "features") and flags is None:
                    flags = [v for v in VECTOR_FLAGS if v in value.split()]
    except OSError:
        pass
    return {
        "cpu": model or platform.processor() or platform.machine() or "unknown",
        "cpu_flags": flags,
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
    }


def _seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def bench_sonar(n_readings: int, method: str, repeat: int) -> dict:
    """One calculus on :func:`synthetic_sonar_log`: its integration time (best of ``repeat``) and,
    timed in the same rounds, the bincount floors of its scattered and of its footprint pairs."""
    log, sensors = synthetic_sonar_log(n_readings)
    calc = METHODS[method]
    gate = GateSpec(0.0, 0.0)  # every reading integrated: measure the calculus, not the gate

    def run():
        return build_map(log, sensors, calc, {}, grid=GridSpec(0.1, CORRIDOR_BOUNDS), gate=gate)

    r = run()  # warm-up (templates, caches); the pair counts are the same every run
    pairs = r.info["cell_updates"]
    touched = r.info["footprint_cells"]
    cells = r.grid.width * r.grid.height
    rng = np.random.default_rng(1)
    idx = rng.integers(0, cells, pairs)
    val = rng.standard_normal(pairs)  # float64, as the accumulators
    integrate = floor = floor_touched = math.inf
    for _ in range(repeat):
        r = run()
        integrate = min(integrate, r.info["timings"]["integrate_s"])
        floor = min(floor, _seconds(lambda: np.bincount(idx, weights=val, minlength=cells)))
        floor_touched = min(
            floor_touched, _seconds(lambda: np.bincount(idx[:touched], weights=val[:touched], minlength=cells))
        )
    used = r.info["readings"]["used"]
    return {
        "method": method,
        "readings": n_readings,
        "readings_used": used,
        "cell_updates": pairs,
        "ms_per_16_readings": 1e3 * integrate / used * 16,
        "us_per_reading": 1e6 * integrate / used,
        "bytes_per_cell": r.info["bytes_per_cell"],
        "grid_cells": cells,
        "integrate_s": integrate,
        "bincount_s": floor,
        "readings_per_s": used / integrate,
        "cell_updates_per_s": pairs / integrate,
        "ratio_to_bincount": integrate / floor,
        "footprint_cells": touched,
        "bincount_of_footprint_s": floor_touched,
        "ratio_to_bincount_of_footprint": integrate / floor_touched,
        **machine(),
    }


#: [Ivanjko09] Table 1 (measured by its authors on a 2.4 GHz Pentium IV, 512 MB, RedHat):
#: update time per new set of 16 sonar readings (ms) and map memory (kB) of its corridor.
TABLE1_MS = {"bayes": 0.43, "dempster": 0.6, "fuzzy": 0.65, "borenstein": 0.04, "muriel": 1.0, "tbf": 0.6}
TABLE1_KB = {"bayes": 63.3, "dempster": 126.6, "fuzzy": 189.9, "borenstein": 63.3, "muriel": 24000, "tbf": 82.6}
TABLE1_CELLS = 60 * 270


#: Each calculus's target time, as a ratio to bayes's: (as written, test).
TARGETS = {
    "dempster": ("<= 2", lambda x: x <= 2),
    "fuzzy": ("<= 2", lambda x: x <= 2),
    "borenstein": ("< 1", lambda x: x < 1),
    "muriel": ("<= 10", lambda x: x <= 10),
    "tbf": ("<= 5", lambda x: x <= 5),
}


def bench_methods(readings: int = 100_000, methods=tuple(METHODS), repeat: int = 3) -> list[dict]:
    """:func:`bench_sonar` of each of ``methods`` (bayes first if not among them: the reference
    of every ratio) on a log of ``readings`` sonar readings (at least 16), best of ``repeat``;
    each row also holds its time as a ratio to bayes's and [Ivanjko09] Table 1's figures."""
    names = list(dict.fromkeys(methods))
    bad = [m for m in names if m not in METHODS]
    if bad:
        raise InputError(ParamName("methods"), f"{', '.join(bad)}: choose from {', '.join(METHODS)}")
    if repeat < 1:
        raise InputError(ParamName("repeat"), f"{repeat} must be at least 1")
    if "bayes" not in names:
        names.insert(0, "bayes")
    rows = [bench_sonar(max(16, readings), m, repeat) for m in names]
    bayes = next(r for r in rows if r["method"] == "bayes")
    for r in rows:
        r["ratio_to_bayes"] = r["integrate_s"] / bayes["integrate_s"]
        r["table1_kb"] = TABLE1_KB.get(r["method"])
        r["table1_ms_per_16_readings"] = TABLE1_MS.get(r["method"])
        r["kb_for_table1_grid"] = r["bytes_per_cell"] * TABLE1_CELLS / 1024
    return rows


def targets(rows: list[dict]) -> list[dict]:
    """Whether each calculus with a target met it: ``{"method", "ratio_to_bayes", "target", "met"}``."""
    out = []
    for name, (text, ok) in TARGETS.items():
        r = next((r for r in rows if r["method"] == name), None)
        if r is not None:
            out.append(
                {"method": name, "ratio_to_bayes": r["ratio_to_bayes"], "target": text, "met": ok(r["ratio_to_bayes"])}
            )
    return out

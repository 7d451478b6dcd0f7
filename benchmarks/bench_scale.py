"""Fast and big: certgrid's speed and size measured as ratios in one run.

Parts (``--parts a,b,c,d,e``, all by default):

a. **Linear in readings.**  Per-reading integration time of bayes, dempster and
   fuzzy on the synthetic Pioneer 3-DX sonar log of ``certgrid bench``
   (``certgrid.fusion.bench.synthetic_sonar_log``: [Ivanjko09]'s 6 m x 27 m corridor
   at 10 cm, gate off so every reading is integrated) at 1x (``--sonar``
   readings) and 10x its length.  Target: 10x / 1x within 1.2.
b. **Reading, not only integrating.**  An MCAP file of 1,000,000
   ``sensor_msgs/Range`` readings (16 sonars fired one after the other, one
   ``nav_msgs/Odometry`` per ring, ROS 2 CDR, zstd chunks; written with the
   ``mcap`` writer, each message a ``rosbags`` CDR serialisation of its
   sensor's Range with the stamp and range patched in) built end to end with
   ``certgrid build run.mcap --robot pioneer3dx`` (in this process, every
   output format), against only reading and decoding it
   (``open_log`` and iterating ``Log.chunks()``).  Target: reading <= half
   of the build.  Judged on the default build (the sonar pose-change gate
   on, as a user runs it); ``--gate-off`` also builds it with the gate off.
c. **A big grid.**  ``certgrid build sample_logs/corridor.csv --bounds
   0,0,200,200 -r 0.05`` (4000 x 4000 cells at 5 cm) with the default
   ``--max-cells``, for bayes and dempster (the largest cells), in a fresh
   subprocess each; peak RSS is the child's ``ru_maxrss`` from ``os.wait4``
   in a small launcher (a child forked from this process would inherit its
   peak).  Target: it builds.
d. **Two cores.**  ``certgrid build`` of 4 MCAP sonar logs with ``--jobs 2``
   against ``--jobs 1`` (subprocesses, wall time).  2.0 is the ceiling on
   2 cores; 1.6 is the bar here (both cores used).  The
   serial part (Python start-up and imports) is measured too, and the best
   speed-up it allows on two idle cores printed beside the measured one.
   Each log holds ``--jobs-readings`` (400,000) readings: with 100,000 a
   log builds in about 0.3 s, so start-up alone would cap the speed-up
   near 1.7.
e. **Against the floor.**  On the 10x sonar log of (a) (1,000,000 readings):
   each calculus's integration time against a bare ``np.bincount`` of as many
   (cell, value) pairs as its lobe templates hold, into the same grid (target
   <= 3; bayes scatters all of them, zeros included, dempster and fuzzy only
   those with evidence; the ratio against only the pairs with a nonzero update
   is printed beside it), and borenstein's time against bayes's (target <= 3).
   Likewise on a synthetic
   laser log of ``--laser-scans`` 181-beam scans (a robot driving the same
   corridor, ranges cast to its walls, 8 m max range, 10 cm cells).  The full
   size is 100,000 scans; certgrid integrates laser scans one at a time
   (each cell once per scan), 0.6-1.5 ms a scan here, so 100,000 scans
   take one to two and a half minutes per calculus and the default is
   2,000 (``--parts e --laser-scans 100000`` runs the full size, 5 to 10
   minutes).

Every time is the best of ``--repeat`` runs.  Run from the repository root::

    python benchmarks/bench_scale.py [--parts a,b,c,d,e] [--repeat 2] [--sonar 100000]
                                     [--laser-scans 2000] [--mcap-readings 1000000] [--jobs-readings 400000]
                                     [--gate-off] [--profile]

About 3 minutes on the 2-core development machine.  ``--profile`` adds a
cProfile of the parts whose target is missed (top functions by own time).
Exit status 1 if a target is missed.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_streaming import LAUNCHER, write_range_mcap  # beside this script

from certgrid.fusion import METHODS
from certgrid.fusion.bench import CORRIDOR_BOUNDS, synthetic_sonar_log
from certgrid.fusion.calculus import Calculus
from certgrid.fusion.parts import keep_freed_memory
from certgrid.fusion.pipeline import GateSpec, GridSpec, build_map, resolve_sensors
from certgrid.readers import open_log
from certgrid.readers.base import Log, PoseTrack, Readings, Sensor
from certgrid.readers.presets import pioneer3dx

ROOT = Path(__file__).resolve().parents[1]
SONAR_METHODS = ("bayes", "dempster", "fuzzy")
FIRING = 0.1 / 16  # a ring of 16 sonars fires one sonar after the other within its 0.1 s step

MISSED: list[str] = []
PROFILE = False  # --profile: cProfile the missed targets of a part at the end of the part
PENDING: list[tuple[str, object]] = []


def verdict(ok: bool, what: str) -> str:
    if not ok:
        MISSED.append(what)
    return "met" if ok else "NOT met"


def best_of(fn, repeat: int):
    """(best wall time, the last run's result)."""
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


# ---------------------------------------------------------------------------
# Integration against the floor


class TraversalOnly(METHODS["bayes"]):
    """Bayes with its per-scan reduction and update taken out: what placing the beams and
    walking their rays costs by itself, the part no per-scan work can make cheaper."""

    add_rays = Calculus.add_rays  # scan by scan, not bayes's fused integration

    def once_per_scan(self, cells, hit):
        return cells[:0], cells[:0]

    def add_scan(self, p, hit, free, weight=None, strength=None) -> None:
        pass


def integration(log, sensors, method, bounds, resolution: float, repeat: int, gate=GateSpec(0.0, 0.0)):
    """Best integration time (build_map's ``integrate_s``: placing and integrating) and the report;
    ``method`` is a name in METHODS or a calculus class."""
    calculus = METHODS[method] if isinstance(method, str) else method
    best, info = math.inf, None
    for _ in range(repeat):
        r = build_map(log, sensors, calculus, {}, grid=GridSpec(resolution, bounds), gate=gate)
        if r.info["timings"]["integrate_s"] < best:
            best, info = r.info["timings"]["integrate_s"], r.info
        cells = r.grid.width * r.grid.height
        del r
    info["grid_cells"] = cells
    return best, info


def bincount_floor(pairs: int, cells: int, repeat: int, batch: int = 1 << 24) -> float:
    """Best time of a bare np.bincount of ``pairs`` random (cell, float32 value) pairs into ``cells``,
    in batches of ``batch`` pairs summed into the grid (the same pairs reused: memory stays small)."""
    rng = np.random.default_rng(1)
    n = min(pairs, batch)
    idx = rng.integers(0, cells, n)
    val = rng.standard_normal(n).astype(np.float32)
    full, rest = divmod(pairs, n)

    def run():
        grid = np.zeros(cells)
        for _ in range(full):
            grid += np.bincount(idx, weights=val, minlength=cells)
        if rest:
            grid += np.bincount(idx[:rest], weights=val[:rest], minlength=cells)
        return grid

    return best_of(run, repeat)[0]


def synthetic_laser_log(
    n_scans: int, beams: int = 181, max_range: float = 8.0, seed: int = 0, chunk: int = 65536
) -> tuple[Log, list[Sensor]]:
    """A laser (``beams`` beams over 180 degrees) on a robot driving [Ivanjko09]'s corridor up and down
    (0.4 m/s, 10 scans a second, weaving 0.5 m about the centre line); ranges cast to the
    corridor's walls (x 0..27 m, y 0..6 m) with 1 % noise, no return (inf) beyond ``max_range``."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_scans, dtype=np.float64) * 0.1
    phase = (t * 0.4) % 50.0
    forward = phase < 25.0
    x = np.where(forward, 1.0 + phase, 51.0 - phase)
    y = 3.0 + 0.5 * np.sin(t * 0.3)
    yaw = np.where(forward, 0.0, math.pi) + rng.normal(0.0, 0.05, n_scans)
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    bearing = np.linspace(-math.pi / 2, math.pi / 2, beams).astype(np.float32)
    found = [Sensor("laser", "laser", 0.0, 0.0, 0.0, 0.0, 0.05, max_range)]
    sensors = resolve_sensors(found, [], "synthetic laser")  # defaults: no_return "clear", no gate
    per = max(1, chunk // beams)
    x0, y0, x1, y1 = CORRIDOR_BOUNDS

    def chunks():
        noise = np.random.default_rng(seed + 1)
        for a in range(0, n_scans, per):
            b = min(n_scans, a + per)
            ang = yaw[a:b, None] + bearing[None, :].astype(np.float64)
            c, s = np.cos(ang), np.sin(ang)
            px, py = x[a:b, None], y[a:b, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                tx = np.where(c > 0, (x1 - px) / c, np.where(c < 0, (x0 - px) / c, np.inf))
                ty = np.where(s > 0, (y1 - py) / s, np.where(s < 0, (y0 - py) / s, np.inf))
            r = np.minimum(tx, ty) * (1.0 + noise.normal(0.0, 0.01, tx.shape))
            r = np.where(r >= max_range, np.inf, r).astype(np.float32)
            yield Readings.of(
                np.repeat(t[a:b], beams), np.zeros((b - a) * beams, np.int32), r.ravel(), np.tile(bearing, b - a)
            )

    poses = PoseTrack(t, x, y, yaw)
    return Log("synthetic-laser", "synthetic", found, poses, chunks, reading_count=n_scans * beams), sensors


def part_a_e_sonar(args, parts: str) -> None:
    n1, n10 = args.sonar, 10 * args.sonar
    warm_log, warm_sensors = synthetic_sonar_log(20_000)
    for m in SONAR_METHODS + ("borenstein",):  # templates and caches
        build_map(warm_log, warm_sensors, METHODS[m], {}, grid=GridSpec(0.1, CORRIDOR_BOUNDS), gate=GateSpec(0, 0))
    log1, sensors1 = synthetic_sonar_log(n1)
    log10, sensors10 = synthetic_sonar_log(n10)
    rows = {}
    methods = SONAR_METHODS + (("borenstein",) if "e" in parts else ())
    for m in methods:
        t1, info1 = (
            integration(log1, sensors1, m, CORRIDOR_BOUNDS, 0.1, max(args.repeat, 3)) if "a" in parts else (None, None)
        )
        t10, info10 = integration(log10, sensors10, m, CORRIDOR_BOUNDS, 0.1, args.repeat)
        rows[m] = (t1, info1, t10, info10)
    if "a" in parts:
        print(
            f"\n(a) time against log length: synthetic Pioneer 3-DX sonar log (16 sonars, [Ivanjko09]'s 6 m x 27 m "
            f"corridor at 10 cm, gate off), {n1:,} and {n10:,} readings; integration, best of "
            f"{max(args.repeat, 3)} / {args.repeat}"
        )
        for m in SONAR_METHODS:
            t1, info1, t10, info10 = rows[m]
            u1 = t1 / info1["readings"]["used"] * 1e6
            u10 = t10 / info10["readings"]["used"] * 1e6
            ratio = u10 / u1
            print(
                f"  {m:9s} 1x {t1:6.3f} s = {u1:.3f} us/reading; 10x {t10:6.3f} s = {u10:.3f} us/reading; "
                f"per-reading time 10x / 1x = {ratio:.3f} (target <= 1.2): {verdict(ratio <= 1.2, f'(a) {m}')}"
            )
        print(
            "  (peak memory against log length: benchmarks/bench_streaming.py, a real reader and a "
            "fresh process per build)"
        )
    if "e" in parts:
        print(
            f"\n(e) against the floor, sonar: the {n10:,}-reading log of (a); a bare np.bincount of as many "
            f"(cell, value) pairs into the same {rows['bayes'][3]['grid_cells']:,}-cell grid, every pair of the "
            f"lobe templates counted (cells just outside a lobe get a zero update); best of {args.repeat}"
        )
        floors = {}
        for m in methods:
            _t1, _i1, t10, info = rows[m]
            pairs = info["cell_updates"]
            if pairs not in floors:
                floors[pairs] = bincount_floor(pairs, info["grid_cells"], args.repeat)
            floor = floors[pairs]
            ratio = t10 / floor
            line = (
                f"  {m:10s} integrate {t10:6.3f} s, {pairs:,} pairs ({pairs / info['readings']['used']:.0f} a "
                f"reading), bincount {floor:.3f} s: ratio {ratio:.2f}"
            )
            if m in SONAR_METHODS:
                ok = verdict(ratio <= 3, f"(e) sonar {m} / bincount")
                line += f" (target <= 3): {ok}"
                touched = info["footprint_cells"]  # the pairs a template holds inside the lobe
                if touched not in floors:
                    floors[touched] = bincount_floor(touched, info["grid_cells"], args.repeat)
                line += (
                    f"; against only the {touched:,} pairs with a nonzero update "
                    f"({touched / pairs:.0%}), ratio {t10 / floors[touched]:.2f}"
                )
                if ok != "met":
                    profile_missed(
                        (
                            f"(e) sonar {m} integration, {n10:,} readings",
                            lambda m=m: build_map(
                                log10,
                                sensors10,
                                METHODS[m],
                                {},
                                grid=GridSpec(0.1, CORRIDOR_BOUNDS),
                                gate=GateSpec(0, 0),
                            ),
                        )
                    )
            print(line)
        ratio = rows["borenstein"][2] / rows["bayes"][2]
        print(
            f"  borenstein / bayes integration time = {rows['borenstein'][2]:.3f} / {rows['bayes'][2]:.3f} s = "
            f"{ratio:.2f} (target <= 3): {verdict(ratio <= 3, '(e) sonar borenstein / bayes')}"
        )
    flush_profiles()


def part_e_laser(args) -> None:
    n = args.laser_scans
    log, sensors = synthetic_laser_log(n)
    times, infos = {}, {}
    for m in SONAR_METHODS + ("borenstein",):
        times[m], infos[m] = integration(log, sensors, m, CORRIDOR_BOUNDS, 0.1, args.repeat, gate=GateSpec())
    used = infos["bayes"]["readings"]["used"]
    cells = infos["bayes"]["grid_cells"]
    traversed = infos["borenstein"]["cell_updates"]  # every cell of every ray, as borenstein scatters them
    per_scan = times["bayes"] / n
    size = (
        "the full 100,000 scans"
        if n >= 100_000
        else (
            f"not the full 100,000: at {per_scan * 1e3:.2f} ms a scan 100,000 would take "
            f"{per_scan * 1e5:.0f} s per calculus; --laser-scans 100000 runs them"
        )
    )
    print(
        f"\n(e) against the floor, laser: synthetic log of {n:,} scans x 181 beams ({size}), {used:,} beams "
        f"used, the corridor at 10 cm ({cells:,} cells); best of {args.repeat}"
    )
    floors = {}
    for m in SONAR_METHODS:
        pairs = infos[m]["cell_updates"]
        if pairs not in floors:
            floors[pairs] = bincount_floor(pairs, cells, args.repeat)
        ratio = times[m] / floors[pairs]
        ok = verdict(ratio <= 3, f"(e) laser {m} / bincount")
        print(
            f"  {m:9s} integrate {times[m]:6.3f} s ({times[m] / n * 1e3:.3f} ms a scan), {pairs:,} pairs "
            f"(each cell once per scan), bincount {floors[pairs]:.3f} s: ratio {ratio:.1f} (target <= 3): {ok}"
        )
        if ok != "met":
            profile_missed(
                (
                    f"(e) laser {m} integration, {n:,} scans",
                    lambda m=m: build_map(log, sensors, METHODS[m], {}, grid=GridSpec(0.1, CORRIDOR_BOUNDS)),
                )
            )
    floor_all = bincount_floor(traversed, cells, args.repeat)
    print(
        f"  against a bincount of every traversed (ray, cell) pair ({traversed:,}, before the once-per-scan "
        f"reduction), {floor_all:.3f} s: bayes {times['bayes'] / floor_all:.1f}, dempster "
        f"{times['dempster'] / floor_all:.1f}, fuzzy {times['fuzzy'] / floor_all:.1f}"
    )
    walk, _ = integration(log, sensors, TraversalOnly, CORRIDOR_BOUNDS, 0.1, args.repeat, gate=GateSpec())
    floor = bincount_floor(infos["bayes"]["cell_updates"], cells, args.repeat)
    print(
        f"  the exact traversal alone (placing the beams and walking their rays, batched as the calculi do; "
        f"no per-scan reduction, nothing added to a grid): {walk:.3f} s = {walk / floor:.1f} x the bincount of "
        f"the pairs scattered, {walk / floor_all:.1f} x that of every traversed pair"
    )
    ratio = times["borenstein"] / times["bayes"]
    print(
        f"  borenstein / bayes integration time = {times['borenstein']:.3f} / {times['bayes']:.3f} s = {ratio:.2f} "
        f"(target <= 3): {verdict(ratio <= 3, '(e) laser borenstein / bayes')}"
    )
    flush_profiles()


# ---------------------------------------------------------------------------
# MCAP logs of Range readings


def write_sonar_mcap(path: Path, n_readings: int, seed: int = 0) -> int:
    """A Pioneer 3-DX driving the corridor (as the synthetic sonar log), as ROS 2 MCAP: per 0.1 s
    step one Odometry on /odom, then the 16 sonars' Range messages on /sonar (frame_id the
    sonar's name, stamped FIRING apart; bench_streaming's writer).  Ranges uniform in [0.3, 3.2] m."""
    S = len(pioneer3dx())
    steps = math.ceil(n_readings / S)
    rng = np.random.default_rng(seed)
    t = 1000.0 + np.arange(steps) * 0.1
    phase = ((t - 1000.0) * 0.4) % 50.0
    forward = phase < 25.0
    x = np.where(forward, 1.0 + phase, 51.0 - phase)
    yaw = np.where(forward, 0.0, math.pi) + rng.normal(0.0, 0.05, steps)
    ranges = rng.uniform(0.3, 3.2, (steps, S)).astype(np.float32)
    return write_range_mcap(
        path,
        PoseTrack(t, x, np.full(steps, 3.0), yaw),
        ranges,
        FIRING,
        count=n_readings,
        library="certgrid benchmarks/bench_scale.py",
    )


def read_only(path: Path) -> int:
    log = open_log(str(path))
    return sum(len(chunk) for chunk in log.chunks())


def cli_build(args: list[str], out: Path) -> dict:
    from certgrid.cli.main import cli

    cli.main(["build", *args, "-o", str(out), "--overwrite", "-q"], standalone_mode=False)
    return json.loads(out.with_suffix(".json").read_text())


def part_b_mcap(tmp: Path, args) -> None:
    path = tmp / "range.mcap"
    t_write, n = best_of(lambda: write_sonar_mcap(path, args.mcap_readings), 1)
    nogate = tmp / "nogate.toml"  # --gate-off
    nogate.write_text('[robot]\npreset = "pioneer3dx"\nmin_translation = 0.0\nmin_rotation_deg = 0.0\n')
    print(
        f"\n(b) reading against building: {path.name}, {n:,} sensor_msgs/Range + {math.ceil(n / 16):,} "
        f"nav_msgs/Odometry messages, {path.stat().st_size / 1e6:.1f} MB (ROS 2 CDR, zstd chunks), "
        f"written in {t_write:.1f} s; best of {args.repeat}"
    )
    t_read = t_build = t_nogate = math.inf
    report = report_nogate = None
    for _ in range(args.repeat):
        t, count = best_of(lambda: read_only(path), 1)
        t_read = min(t_read, t)
        assert count == n, (count, n)
        t, r = best_of(lambda: cli_build([str(path), "--robot", "pioneer3dx"], tmp / "range"), 1)
        if t < t_build:
            t_build, report = t, r
    runs = [("certgrid build range.mcap --robot pioneer3dx (default: sonar gate on)", t_build, report)]
    if args.gate_off:
        t_nogate, report_nogate = best_of(lambda: cli_build([str(path), "-c", str(nogate)], tmp / "range-nogate"), 1)
        runs.append(
            (
                "the same with the gate off (-c nogate.toml: min_translation = 0, min_rotation_deg = 0; one run)",
                t_nogate,
                report_nogate,
            )
        )
    for label, tb, r in runs:
        tm = r["timings"]
        print(
            f"  {label}: {tb:.2f} s end to end ({r['readings']['used']:,} of {r['readings']['total']:,} readings "
            f"integrated; its report: reading chunks {tm['read_s']:.2f} s, placing and integrating "
            f"{tm['integrate_s']:.2f} s)"
        )
    print(f"  only reading and decoding (open_log, its first pass included, + every Log.chunks()): {t_read:.2f} s")
    share = t_read / t_build
    ok = verdict(share <= 0.5, "(b) reading share of the MCAP build")
    print(f"  reading / whole build = {t_read:.2f} / {t_build:.2f} = {share:.2f} (target <= 0.5): {ok}")
    if args.gate_off:
        print(f"  with the gate off: {t_read:.2f} / {t_nogate:.2f} = {t_read / t_nogate:.2f}")
    if ok != "met":
        profile_missed((f"(b) reading the {n:,}-Range MCAP (open_log + chunks)", lambda: read_only(path)))
        profile_missed(
            (
                f"(b) certgrid build of the {n:,}-Range MCAP",
                lambda: cli_build([str(path), "--robot", "pioneer3dx"], tmp / "range-profile"),
            )
        )
    flush_profiles()
    path.unlink()


def busy_seconds() -> float:
    """CPU seconds all processes on the machine have used so far (/proc/stat: all but idle and iowait)."""
    with open("/proc/stat") as f:
        ticks = [int(v) for v in f.readline().split()[1:9]]
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def launched(args: list[str]) -> tuple[float, float, float, float]:
    """Wall time, peak RSS (MiB), CPU seconds (the child's and its waited-for workers') of
    ``python ARGS`` in a fresh process, and the CPU seconds other processes used meanwhile."""
    b0, t0 = busy_seconds(), time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", LAUNCHER, *args], capture_output=True, text=True)
    wall, busy = time.perf_counter() - t0, busy_seconds() - b0
    maxrss, code, cpu = proc.stdout.split()
    if int(code):
        raise SystemExit(f"failed ({code}): python {' '.join(args)}\n{proc.stderr}")
    return wall, int(maxrss) / 1024, float(cpu), max(0.0, busy - float(cpu))


def part_c_big(tmp: Path, args) -> None:
    log = ROOT / "sample_logs" / "corridor.csv"
    print(
        f"\n(c) a 4000 x 4000 grid at 5 cm, default --max-cells (100,000,000): {log.relative_to(ROOT)}, "
        f"every output format, a fresh process each (peak RSS: the child's ru_maxrss)"
    )
    for m in ("bayes", "dempster"):
        out = tmp / f"big-{m}"
        cmd = [
            "-m",
            "certgrid.cli.main",
            "build",
            str(log),
            "--bounds",
            "0,0,200,200",
            "-r",
            "0.05",
            "-m",
            m,
            "-o",
            str(out),
            "--overwrite",
            "-q",
        ]
        wall, rss, _cpu, _others = launched(cmd)
        r = json.loads(out.with_suffix(".json").read_text())
        g = r["grid"]
        state = r.get("memory", {}).get("grid_bytes")
        built = g["width"] == 4000 and g["height"] == 4000
        print(
            f"  certgrid build corridor.csv --bounds 0,0,200,200 -r 0.05 -m {m}: {g['width']} x {g['height']} = "
            f"{g['width'] * g['height']:,} cells in {wall:.1f} s, peak RSS {rss:,.0f} MB"
            + (
                f" ({rss * 2**20 / state:.1f} x the {state / 2**20:,.0f} MB of map state its report counts)"
                if state
                else ""
            )
            + f"; builds within the default --max-cells (target): {verdict(built, f'(c) {m} 4000 x 4000')}"
        )
        for f in out.parent.glob(out.name + ".*"):
            f.unlink()


def part_d_jobs(tmp: Path, args) -> None:
    n = args.jobs_readings
    logs = []
    for k in range(4):
        p = tmp / f"run{k}.mcap"
        write_sonar_mcap(p, n, seed=k)
        logs.append(str(p))
    print(
        f"\n(d) two cores: certgrid build of 4 MCAP sonar logs ({n:,} Range readings each), --jobs 2 against "
        f"--jobs 1, subprocesses, best of {args.repeat}"
    )
    t = {1: math.inf, 2: math.inf}
    use = {}
    for _ in range(args.repeat):
        for jobs in (1, 2):
            cmd = [
                "-m",
                "certgrid.cli.main",
                "build",
                *logs,
                "--robot",
                "pioneer3dx",
                "--jobs",
                str(jobs),
                "-o",
                str(tmp / f"jobs{jobs}") + "/",
                "--overwrite",
                "-q",
            ]
            wall, _rss, cpu, others = launched(cmd)
            if wall < t[jobs]:
                t[jobs], use[jobs] = wall, (cpu / wall, others / wall)
    speedup = t[1] / t[2]
    startup = min(launched(["-c", "import certgrid.cli.main"])[0] for _ in range(args.repeat))
    amdahl = t[1] / (startup + (t[1] - startup) / 2)
    print(
        f"  certgrid build run0.mcap run1.mcap run2.mcap run3.mcap --robot pioneer3dx --jobs N -o maps/: "
        f"--jobs 1 {t[1]:.2f} s, --jobs 2 {t[2]:.2f} s"
    )
    for jobs in (1, 2):
        print(
            f"  --jobs {jobs}: certgrid kept {use[jobs][0]:.2f} cores busy (its CPU time / wall time); other "
            f"processes on the machine used {use[jobs][1]:.2f} cores meanwhile"
        )
    print(
        f"  Python start-up and importing certgrid {startup:.2f} s (serial), so two idle cores could give about "
        f"{amdahl:.2f} (Amdahl)"
    )
    print(f"  speed-up {speedup:.2f} (ceiling 2.0 on 2 cores; bar >= 1.6): {verdict(speedup >= 1.6, '(d) --jobs 2')}")
    for p in logs:
        Path(p).unlink()


def profile_missed(target) -> None:
    """With --profile, remember (label, fn) of a missed target for :func:`flush_profiles`."""
    if PROFILE:
        PENDING.append(target)


def flush_profiles() -> None:
    while PENDING:
        profile(*PENDING.pop(0))


def profile(label: str, fn, top: int = 12) -> None:
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    s = io.StringIO()
    stats = pstats.Stats(prof, stream=s)
    stats.sort_stats("tottime").print_stats(top)
    lines = [ln for ln in s.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    total = next((ln for ln in lines if "function calls" in ln), "")
    print(f"\nprofile: {label} ({total.strip()})")
    for ln in lines[start : start + top + 1]:
        print("  " + ln.replace(str(ROOT) + "/", "").replace(sys.prefix, "<python>"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="a,b,c,d,e")
    ap.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    ap.add_argument("--sonar", type=int, default=100_000, help="readings of the 1x sonar log (10x: ten times)")
    ap.add_argument("--laser-scans", type=int, default=2_000)
    ap.add_argument("--mcap-readings", type=int, default=1_000_000)
    ap.add_argument("--jobs-readings", type=int, default=400_000, help="Range readings in each of the 4 logs of (d)")
    ap.add_argument("--gate-off", action="store_true", help="(b): also build the MCAP with the sonar gate off")
    ap.add_argument("--profile", action="store_true", help="cProfile the parts whose target is missed")
    args = ap.parse_args()
    global PROFILE
    PROFILE = args.profile
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    keep_freed_memory()  # as the certgrid command does: its in-process parts measure what it runs
    t0 = time.perf_counter()
    print(
        f"certgrid benchmarks/bench_scale.py: parts {','.join(sorted(parts))}, best of {args.repeat}; "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (other work on the machine slows "
        f"every number, most of all --jobs 2's)"
    )
    if parts & {"a", "e"}:
        part_a_e_sonar(args, "".join(sorted(parts)))
    if "e" in parts:
        part_e_laser(args)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "b" in parts:
            part_b_mcap(tmp, args)
        if "c" in parts:
            part_c_big(tmp, args)
        if "d" in parts:
            part_d_jobs(tmp, args)
        print(
            f"\n{len(MISSED)} target(s) missed"
            + (f": {'; '.join(MISSED)}" if MISSED else "")
            + f" (total {time.perf_counter() - t0:.0f} s, load average now {os.getloadavg()[0]:.2f})"
        )
    sys.exit(1 if MISSED else 0)


if __name__ == "__main__":
    main()

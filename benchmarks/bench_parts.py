"""One big log built in parts on two cores: ``--parts 2 --jobs 2`` against one process, in one run.

Two long laser logs, written into ``--work`` (kept between runs):

* the Intel Research Lab CARMEN log (``../shared/realdata/radish-intel/intel-corrected.log.gz``)
  driven ``--repeat-log`` times (16) one after the other, each copy's time stamps shifted past the
  last (a 30 MB text log of 14,560 scans);
* a simulated MCAP laser log: a 181-beam laser driving [Ivanjko09]'s corridor
  (``sample_logs/corridor_world.yaml``) there and back ``--trips`` times (``certgrid simulate``).

Each is built with ``certgrid build LOG -f npz`` (bayes) in a fresh process, and with ``--parts 2
--jobs 2``; the wall times are the best of ``--repeat`` runs, interleaved, and the merged map is
compared with the one-process map cell for cell.  Target: 1.6x on two free cores.  Run from the
repository root::

    python benchmarks/bench_parts.py [--work /tmp/certgrid-parts] [--repeat 3]

Exit status 1 if a merged map differs or the target is missed.
"""

from __future__ import annotations

import argparse
import gzip
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from bench_laser import cpu_model  # beside this script
from bench_octomap import child_env

ROOT = Path(__file__).resolve().parents[1]
#: The real logs beside the checkout (``../shared``), or beside a worktree's parent.
INTEL = next(
    (
        p
        for p in (r / "shared" / "realdata" / "radish-intel" / "intel-corrected.log.gz" for r in ROOT.parents[:2])
        if p.exists()
    ),
    ROOT.parent / "shared" / "realdata" / "radish-intel" / "intel-corrected.log.gz",
)
TARGET = 1.6
#: The command, run by this Python (no launcher in between; its bytecode cached: ``child_env``).
CERTGRID = [sys.executable, "-m", "certgrid.cli.main"]
LASER = '[grid]\nresolution = 0.05\n[sensors.front]\nkind = "laser"\nx = 0.1\ny = 0.0\nyaw_deg = 0.0\nmax_range = 8.0\n'


def repeated_carmen(src: Path, out: Path, copies: int) -> Path:
    """``src`` driven ``copies`` times: ODOM and laser lines again with their two time stamps
    shifted by the log's span (rounded up to 100 s) each time; other lines once."""
    lines = gzip.open(src, "rt").read().splitlines() if src.suffix == ".gz" else src.read_text().splitlines()
    stamped = [ln for ln in lines if ln.split(" ", 1)[0] in ("ODOM", "FLASER", "RLASER")]
    span = max(float(ln.split()[-1]) for ln in stamped)
    step = 100.0 * (int(span // 100) + 1)
    with open(out, "w") as f:
        for ln in lines:
            if ln.split(" ", 1)[0] not in ("ODOM", "FLASER", "RLASER"):
                f.write(ln + "\n")
        for k in range(copies):
            for ln in stamped:
                t = ln.split()
                t[-1], t[-3] = f"{float(t[-1]) + k * step:.6f}", f"{float(t[-3]) + k * step:.6f}"
                f.write(" ".join(t) + "\n")
    return out


def simulated_mcap(work: Path, trips: int) -> Path:
    out = work / "laser.mcap"
    path = work / "trips.csv"
    path.write_text("x,y\n" + "1,3\n26,3\n" * trips)
    (work / "laser.toml").write_text(LASER)
    world = ROOT / "sample_logs" / "corridor_world.yaml"
    cmd = [*CERTGRID, "simulate", str(world), "--config", str(work / "laser.toml"), "--path", str(path)]
    subprocess.run([*cmd, "--rate", "10", "--speed", "0.8", "--seed", "0", "-q", "-o", str(out)], check=True)
    return out


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and the CPU seconds of the whole process tree (the command and its workers)."""
    before = os.times()
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=child_env())
    wall = time.perf_counter() - t
    after = os.times()
    return wall, after.children_user + after.children_system - before.children_user - before.children_system


def bench(log: Path, out: Path, repeat: int, extra: list[str]) -> tuple[tuple, tuple, float]:
    """((one process s, its CPU s), (parts s, their CPU s), max |occupancy difference|), each the
    run of least wall time."""
    base = [*CERTGRID, "build", str(log), "-f", "npz", "--overwrite", "-q", *extra]
    one = [*base, "-o", str(out / "one") + "/"]
    parts = [*base, "--parts", "2", "--jobs", "2", "-o", str(out / "parts") + "/"]
    t_one = t_parts = (float("inf"), 0.0)
    for _ in range(repeat):
        t_one = min(t_one, timed(one))
        t_parts = min(t_parts, timed(parts))
    stem = log.name.split(".")[0]
    a = np.load(out / "one" / f"{stem}.npz")["occupancy"]
    b = np.load(out / "parts" / f"{stem}.npz")["occupancy"]
    return t_one, t_parts, float(np.abs(a.astype(np.float64) - b).max()) if a.shape == b.shape else float("inf")


def _scatter(cells: int, seconds) -> None:
    """``np.add.at`` of 20 M ones at random cells of a float64 grid of ``cells``; its CPU seconds into ``seconds``."""
    grid = np.zeros(cells)
    index = np.random.default_rng(0).integers(0, cells, 20_000_000)
    t = time.process_time()
    np.add.at(grid, index, 1.0)
    seconds.put(time.process_time() - t)


def two_at_once(cells: int, repeat: int = 3) -> tuple[float, float]:
    """CPU seconds of one :func:`_scatter` alone and, the least of two run at once, best of ``repeat``:
    how much two processes whose arrays do not fit the caches together slow each other here."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    alone = both = float("inf")
    for _ in range(repeat):
        for n in (1, 2):
            procs = [ctx.Process(target=_scatter, args=(cells, queue)) for _ in range(n)]
            for p in procs:
                p.start()
            times = [queue.get() for _ in procs]
            for p in procs:
                p.join()
            if n == 1:
                alone = min(alone, times[0])
            else:
                both = min(both, max(times))
    return alone, both


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/certgrid-parts"))
    ap.add_argument("--log", type=Path, default=INTEL)
    ap.add_argument("--repeat-log", type=int, default=16)
    ap.add_argument("--trips", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores; certgrid build (bayes) wall time, best of {args.repeat}")
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    logs = []
    if args.log.exists():
        carmen = args.work / f"intel-x{args.repeat_log}.log"
        if not carmen.exists():
            repeated_carmen(args.log, carmen, args.repeat_log)
        logs.append((carmen, ["-r", "0.05", "--max-range", "20"]))
    else:
        print(f"skipping the CARMEN log: {args.log} is absent")
    mcap = args.work / "laser.mcap"
    if not mcap.exists():
        simulated_mcap(args.work, args.trips)
    logs.append((mcap, []))
    ok = True
    print("| log | size | one process (CPU) | --parts 2 --jobs 2 (CPU) | ratio | target | max map difference |")
    print("|---|---|---|---|---|---|---|")
    for log, extra in logs:
        one, parts, diff = bench(log, args.work / "maps", args.repeat, extra)
        ratio = one[0] / parts[0]
        met = ratio >= TARGET and diff <= 1e-6
        ok &= met
        size = f"{log.stat().st_size / 1e6:.1f} MB"
        verdict = "met" if met else "**not met**"
        print(
            f"| {log.name} | {size} | {one[0]:.2f} s ({one[1]:.2f}) | {parts[0]:.2f} s ({parts[1]:.2f}) | {ratio:.2f} "
            f"| {TARGET} ({verdict}) | {diff:.2g} |"
        )
    # the grid of the Intel log at 5 cm (1.5 M cells, 12 MB a layer): what two parts' integrations meet
    for cells, what in ((100_000, "0.8 MB grid"), (1_500_000, "12 MB grid")):
        alone, both = two_at_once(cells)
        print(
            f"this machine: a scatter into a {what} takes {alone:.2f} s alone, "
            f"{both:.2f} s with another at once ({both / alone:.2f}x)"
        )
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()

"""Where numpy's laser integration spends its time: CPU ns per (beam, cell) pair, stage by stage.

The logs of ``bench_laser.py`` (the Intel Research Lab CARMEN log at 5 cm, the synthetic one), their
placed beams integrated by the numpy path (``kernel.numpy_only``) with the work cut after each stage;
a stage's time is the difference of two cuts (each the best of ``--repeat``, the cuts interleaved):

* ends: each beam's end point (cos, sin) and the scans (:meth:`Calculus.scans`);
* batches: the rays' lengths and the batches of :data:`Calculus.RAY_PAIRS` (:meth:`Calculus.scan_batches`);
* walk: the walks set up and walked into slots, two a column (``walk_setup``, ``walk_slots``);
* once per scan: the rule read on the slots and each scan's cells cut out (:meth:`Calculus.slots_each_scan`);
* bayes update: the clamped log-odds update of each scan's cells and the loop over scans;
* dempster's once per scan, a batch at a time (:meth:`Calculus.slots_once_per_scan`), and its
  terms and ``np.add.at`` sums.

Run from the repository root::

    python benchmarks/bench_laser_stages.py [--log PATH] [--scans 2000] [--repeat 5]
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from bench_laser import arguments, cpu_model, load_rays, synthetic_rays, traversed_cells  # beside this script

from certgrid.fusion import METHODS, kernel
from certgrid.fusion.pipeline import method_params


def stage_runs(frame, sensors, beams) -> dict:
    """Each cut of the numpy path: a function integrating the beams up to its stage."""

    def calc(method: str):
        return METHODS[method](frame, sensors, method_params(METHODS[method], sensors, {}, "bench"))

    def ends():
        calc("bayes").scans(beams)

    def batches():
        c = calc("bayes")
        starts, _ends, ex, ey = c.scans(beams)
        c.scan_batches(beams, starts, ex, ey, c.RAY_PAIRS)

    def walk():
        for _ in calc("bayes").ray_batches(beams):
            pass

    def once():
        c = calc("bayes")
        for _sensor, _w, slots, _groups in c.ray_batches(beams):
            for _ in c.slots_each_scan(*slots):
                pass

    def once_batch():
        for _ in calc("dempster").scan_groups(beams):
            pass

    return {
        "ends": ends,
        "batches": batches,
        "walk": walk,
        "once": once,
        "bayes": lambda: calc("bayes").integrate(beams),
        "once_batch": once_batch,
        "dempster": lambda: calc("dempster").integrate(beams),
    }


def stages(title: str, sensors, frame, beams, repeat: int) -> None:
    pairs = len(traversed_cells(frame, beams))
    runs = stage_runs(frame, sensors, beams)
    best = dict.fromkeys(runs, float("inf"))
    with kernel.numpy_only(True):
        for _ in range(repeat):
            for k, run in runs.items():
                t0 = time.process_time()
                run()
                best[k] = min(best[k], time.process_time() - t0)
    ns = {k: v / pairs * 1e9 for k, v in best.items()}
    print(f"\n{title}: {len(beams):,} beams, {pairs:,} (beam, cell) pairs")
    b, d = best["bayes"], best["dempster"]
    print(f"  bayes {b:.4f} s ({ns['bayes']:.2f} ns a pair), dempster {d:.4f} s ({ns['dempster']:.2f})")
    print("  | stage | ns a pair |")
    print("  |---|---|")
    rows = [
        ("beam ends and scans", ns["ends"]),
        ("batches (ray lengths)", ns["batches"] - ns["ends"]),
        ("walk: set-up and slots", ns["walk"] - ns["batches"]),
        ("once per scan, scan by scan (bayes)", ns["once"] - ns["walk"]),
        ("bayes clamped update and loop", ns["bayes"] - ns["once"]),
        ("once per scan, a batch at a time (dempster)", ns["once_batch"] - ns["walk"]),
        ("dempster terms and np.add.at", ns["dempster"] - ns["once_batch"]),
    ]
    for name, v in rows:
        print(f"  | {name} | {v:.2f} |")


def main() -> None:
    args = arguments(__doc__)
    print(f"CPU: {cpu_model()}; {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    if Path(args.log).exists():
        _log, sensors, _grid, frame, beams, _counts, _t = load_rays(args.log, 0.05, 20.0)
        stages(f"Intel Research Lab ({Path(args.log).name}, 5 cm, 20 m)", sensors, frame, beams, args.repeat)
    else:
        print(f"\nIntel Research Lab log not found ({args.log}): skipped")
    sensors, frame, beams = synthetic_rays(args.scans)
    stages(f"synthetic laser ({args.scans:,} scans x 181 beams, 10 cm, 8 m)", sensors, frame, beams, args.repeat)
    print(f"\nload average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

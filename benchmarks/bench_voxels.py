"""certgrid's 3-D voxel grid against OctoMap (``octomap-python``) on the same simulated point clouds.

The log is certgrid's own simulation of a 3-D world (``certgrid simulate --world3d building
--sensor3d lidar``: the 50 x 50 x 5 m building, a 16-ring lidar of 10 m on the robot's route;
made in a temporary folder unless ``--log`` gives one).  The clouds come from certgrid itself:
the log is opened and its readings placed in 3-D with ``placed_rays``, and each scan goes to
OctoMap as one ``insertPointCloud(points, origin, maxrange)`` call (a no-return as a point beyond
the max range, which OctoMap clears to it).  Both use OctoMap's default sensor model (hit 0.7,
miss 0.4, clamping 0.1192 / 0.971; certgrid's bayes defaults are the same) at the same resolution.

Timed in one run, the two interleaved, best of ``--repeat``, each in its own process (CPU time
and peak RSS from ``wait4``):

* certgrid: the whole ``certgrid build LOG --3d -f npz`` command (start-up, read, place,
  integrate, write the voxel NPZ and the OctoMap ``.bt``);
* OctoMap: the loop of ``insertPointCloud`` calls (``lazy_eval=True``, then one
  ``updateInnerOccupancy()``: its faster mode) over the clouds, loaded before the clock starts.

Agreement: every voxel either map knows (OctoMap's pruned leaves expanded to voxels) is counted;
the two agree on a voxel both know with the same class (OctoMap's ``isNodeOccupied``, log-odds
above 0, against certgrid's occupancy above 0.5).  Targets: agreement >= 99.5 %, OctoMap's
insertion / the whole certgrid command >= 3.

Run from the repository root (``pip install ".[bench]"`` installs octomap-python)::

    python benchmarks/bench_voxels.py [--log sim.mcap] [--resolution 0.05] [--repeat 2]

A few minutes on the 2-core development machine (the simulation alone takes about a minute).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

AGREEMENT_TARGET, SPEED_TARGET = 0.995, 3.0

#: OctoMap's insertion, in a process of its own: the clouds loaded, then only the loop timed;
#: afterwards (not timed) its leaves written for the agreement count.
OCTOMAP_PROCESS = """
import json, sys, time
import numpy as np
import octomap
clouds, out, res, max_range = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
d = np.load(clouds)
points, origins, starts = d["points"], d["origins"], d["starts"]
scans = [(np.ascontiguousarray(points[a:b]), origins[k]) for k, (a, b) in enumerate(zip(starts[:-1], starts[1:]))]
tree = octomap.OcTree(res)
w0, c0 = time.perf_counter(), time.process_time()
for pts, origin in scans:
    tree.insertPointCloud(pts, origin, maxrange=max_range, lazy_eval=True)
tree.updateInnerOccupancy()
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
with open("/proc/self/status") as f:  # the peak so far: the clouds and the tree, before the leaves are listed
    peak = next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))
rows = np.empty((tree.getNumLeafNodes(), 5), np.float64)
n = 0
for leaf in tree.begin_leafs():
    rows[n] = (*leaf.getCoordinate(), leaf.getSize(), tree.isNodeOccupied(leaf))
    n += 1
np.save(out, rows[:n])
info = {"wall": wall, "cpu": cpu, "leaves": n, "tree_bytes": tree.memoryUsage(), "peak": peak}
print(json.dumps(info))
"""


def measured(cmd: list[str]) -> tuple[float, float, int, str]:
    """(wall s, CPU s (user + system), peak RSS bytes, stdout) of ``cmd`` run to its end."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out = proc.stdout.read()
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        sys.exit(f"bench_voxels: {' '.join(cmd[:5])} ... failed:\n{err.decode()}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss * 1024, out.decode()


def clouds_of(log: str, max_range: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The log's scans as OctoMap's point clouds: (points (n, 3), origins (s, 3), starts (s + 1))."""
    from certgrid.fusion.options import BuildOptions
    from certgrid.fusion.pipeline3d import placed_rays
    from certgrid.fusion.prepare import prepare_build

    prepared = prepare_build(log, BuildOptions(max_range=max_range))
    points, origins, starts = [], [], [0]
    for rays in placed_rays(prepared.log, prepared.sensors, max_range=max_range):
        cut = np.flatnonzero(np.diff(rays.scan)) + 1
        for a, b in zip(np.r_[0, cut].tolist(), np.r_[cut, len(rays)].tolist()):
            o = rays.origin[a]
            if np.ptp(rays.origin[a:b], axis=0).max() > 0:
                sys.exit("bench_voxels: a scan's rays have different origins; OctoMap's insertPointCloud takes one")
            p = rays.end[a:b].copy()
            miss = ~rays.hit[a:b]
            p[miss] = o + 2.0 * (p[miss] - o)  # beyond the max range: OctoMap clears out to it
            points.append(p)
            origins.append(o)
            starts.append(starts[-1] + (b - a))
    return np.concatenate(points), np.array(origins), np.array(starts, np.int64)


def octomap_voxels(leaves: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray]:
    """OctoMap's leaves (x, y, z, size, occupied) as voxels: (packed keys, occupied), pruned leaves expanded."""
    from certgrid.fusion.voxels import packed_keys

    keys, occ = [], []
    for size in np.unique(leaves[:, 3]):
        sel = leaves[leaves[:, 3] == size]
        k = max(1, int(round(size / res)))
        lo = np.floor((sel[:, :3] - size / 2) / res + 0.5).astype(np.int64)
        off = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3)
        idx = (lo[:, None, :] + off[None]).reshape(-1, 3)
        keys.append(packed_keys(idx))
        occ.append(np.repeat(sel[:, 4] > 0, len(off)))
    return np.concatenate(keys), np.concatenate(occ)


def agreement(ours_keys, ours_occ, theirs_keys, theirs_occ) -> dict:
    """Voxels either map knows, both know, and the share of the union where the classes agree."""
    order = np.argsort(theirs_keys)
    theirs_keys, theirs_occ = theirs_keys[order], theirs_occ[order]
    pos = np.clip(np.searchsorted(theirs_keys, ours_keys), 0, len(theirs_keys) - 1)
    both = theirs_keys[pos] == ours_keys
    same = int((ours_occ[both] == theirs_occ[pos[both]]).sum())
    union = len(ours_keys) + len(theirs_keys) - int(both.sum())
    return {
        "union": union,
        "both": int(both.sum()),
        "ours_only": len(ours_keys) - int(both.sum()),
        "theirs_only": len(theirs_keys) - int(both.sum()),
        "agree": same,
        "share": same / union if union else 1.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", help="a simulated 3-D log (default: simulate the building with the lidar)")
    ap.add_argument("--world", default="building", help="--world3d of the simulation (default: %(default)s)")
    ap.add_argument("--sensor", default="lidar", help="--sensor3d of the simulation (default: %(default)s)")
    ap.add_argument("-r", "--resolution", type=float, default=0.05)
    ap.add_argument("--max-range", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    args = ap.parse_args()
    try:
        import octomap  # noqa: F401 - the child process imports it; fail here first
    except ImportError:
        sys.exit('bench_voxels: octomap-python is not installed: pip install octomap-python (or ".[bench]")')
    from certgrid.fusion.voxels import packed_keys
    from certgrid.writers.voxels import read_voxel_npz

    res, max_range = args.resolution, args.max_range
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log
        if log is None:
            log = str(Path(tmp) / f"{args.world}.mcap")
            sim = [sys.executable, "-m", "certgrid.cli.main", "simulate", "--world3d", args.world]
            t0 = time.perf_counter()
            subprocess.run([*sim, "--sensor3d", args.sensor, "-q", "-o", log], check=True)
            print(f"simulated {args.world} with {args.sensor} in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        points, origins, starts = clouds_of(log, max_range)
        clouds = str(Path(tmp) / "clouds.npz")
        np.savez(clouds, points=points, origins=origins, starts=starts)
        print(
            f"log: {log}: {len(origins):,} scans, {len(points):,} rays (placed by certgrid in "
            f"{time.perf_counter() - t0:.1f} s); {res * 100:g} cm voxels, max range {max_range:g} m"
        )
        stem = str(Path(tmp) / "certgrid")
        cmd = [sys.executable, "-m", "certgrid.cli.main", "build", log, "--3d", "-r", str(res)]
        cmd += ["--max-range", str(max_range), "-f", "npz", "-q", "--overwrite", "-o", stem]
        leaves_path = str(Path(tmp) / "leaves.npy")
        octo = [sys.executable, "-c", OCTOMAP_PROCESS, clouds, leaves_path, str(res), str(max_range)]
        best = {"certgrid": (math.inf,) * 3, "octomap": (math.inf,) * 3}
        octo_info = {}
        for k in range(args.repeat):  # interleaved: the machine is shared
            load = os.getloadavg()[0]
            wall, cpu, rss, _ = measured(cmd)
            best["certgrid"] = min(best["certgrid"], (cpu, wall, rss))
            print(f"  run {k + 1}: certgrid command {wall:.2f} s wall, {cpu:.2f} s CPU, {rss / 2**20:.0f} MiB peak")
            wall, _, _, out = measured(octo)
            octo_info = json.loads(out)
            rss = octo_info["peak"]
            best["octomap"] = min(best["octomap"], (octo_info["cpu"], octo_info["wall"], rss))
            print(
                f"  run {k + 1}: OctoMap insertion {octo_info['wall']:.2f} s wall, {octo_info['cpu']:.2f} s CPU "
                f"({rss / 2**20:.0f} MiB peak with its clouds; its process {wall:.2f} s); load average {load:.2f}"
            )
        ours = read_voxel_npz(stem + ".npz", max_cells=1 << 40)
        theirs_keys, theirs_occ = octomap_voxels(np.load(leaves_path), res)
    agree = agreement(packed_keys(ours.index), ours.occupancy > 0.5, theirs_keys, theirs_occ)
    (c_cpu, c_wall, c_rss), (o_cpu, o_wall, o_rss) = best["certgrid"], best["octomap"]
    print(f"\nbest of {args.repeat}, load average now {os.getloadavg()[0]:.2f}:")
    print(f"  certgrid build --3d -f npz (whole command): {c_cpu:.2f} s CPU, {c_wall:.2f} s wall")
    print(f"  OctoMap insertPointCloud loop + updateInnerOccupancy: {o_cpu:.2f} s CPU, {o_wall:.2f} s wall")
    speed = o_cpu / c_cpu
    print(
        f"  OctoMap's insertion / certgrid's whole command, CPU: {speed:.2f} (wall {o_wall / c_wall:.2f}; "
        f"target >= {SPEED_TARGET:g}): {'met' if speed >= SPEED_TARGET else 'NOT met'}"
    )
    print(
        f"  voxels: certgrid {len(ours.index):,} observed ({ours.allocated:,} allocated), OctoMap "
        f"{len(theirs_keys):,} ({octo_info.get('leaves', 0):,} leaves, "
        f"tree {octo_info.get('tree_bytes', 0) / 2**20:.0f} MiB)"
    )
    print(
        f"  known to either {agree['union']:,}, to both {agree['both']:,} (certgrid only {agree['ours_only']:,}, "
        f"OctoMap only {agree['theirs_only']:,}); classes agree on {agree['share']:.4%} of them (target >= "
        f"{AGREEMENT_TARGET:.1%}): {'met' if agree['share'] >= AGREEMENT_TARGET else 'NOT met'}"
    )
    print(
        f"  peak memory: certgrid command {c_rss / 2**20:.0f} MiB; OctoMap's process after insertion "
        f"{o_rss / 2**20:.0f} MiB, of which its clouds {(points.nbytes + origins.nbytes) / 2**20:.0f} MiB"
    )


if __name__ == "__main__":
    main()

"""Peak memory of ``certgrid build`` does not grow with the length of the log.

Simulates one loop of a Pioneer 3-DX (16 sonars) driving down the sample
corridor and back (:func:`certgrid.readers.simulate.simulate` on
``sample_logs/corridor_world.yaml``, 5 Hz, about 10,000 readings a loop), then writes a short log of ``--loops``
loops and a log ``--factor`` times longer (the same loop driven again and
again, so the robot stays in the same area and the grid has the same size),
each as

* CSV (``readers/csvlog.py``: one pose row and 16 reading rows per step), and
* MCAP (``readers/mcaplog.py``: ROS 2 CDR, zstd chunks, one
  ``sensor_msgs/Range`` message per reading on ``/sonar`` told apart by
  ``header.frame_id``, stamped one after the other as a ring fires, so every
  message has its own time; ``nav_msgs/Odometry`` poses on ``/odom``).

Each log is built with ``certgrid build LOG --robot pioneer3dx -r 0.1 -f json``
in a fresh Python subprocess; its peak RSS is the ``ru_maxrss`` that
``os.wait4`` reports for that child alone (forked from a small launcher, see
:data:`LAUNCHER`).  Prints both peaks, the ratio
(target <= 1.25) and, for scale, what the long log's readings would take
held in memory as certgrid arrays (20 bytes a reading).  Run from the
repository root::

    python benchmarks/bench_streaming.py [--loops 15] [--factor 10] [--formats csv,csv-jumps,mcap,carmen-jumps]

About 50 s on the 2-core development machine (mostly writing the long MCAP
and parsing the long logs).  Exit status 1 if a ratio misses the target.
``csv-jumps`` is the CSV log with every 50th step stamped 0.3 s early (a clock jump back each
time: readings put back in time order).  With clock jumps (``--formats carmen-jumps``, on by
default where the real log is there): the
Intel Research Lab CARMEN log (``../shared/realdata``), whose clock jumps back four times (720
readings put back in time order), against the same log driven 16 times one after the other
(``bench_parts.repeated_carmen``: 64 jumps, 11,520 readings re-sorted; 30 MB of text), each built
with ``certgrid build LOG -f json`` (its own sensors and poses); the same target.

The long log is long enough to tell: a reader holding its readings as
certgrid arrays would add 29 MB (ratio about 1.3), one holding Python
objects far more.

What it found (20 loops, before the fixes in ``readers/``): MCAP 6.3 times
the peak (1053 MB: mcap 1.6's file-order ``iter_messages`` decompresses every
chunk before yielding a message; the reader now reads chunk by chunk), then
1.63 with every Range stamped apart (the first pass kept each reading time;
it now keeps them only for a ``--start``/``--end`` window); CSV 1.33 (the
poses held as Python tuples, 190 bytes each; now float64 arrays).
"""

from __future__ import annotations

import argparse
import gzip
import json
import struct
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from certgrid.readers.base import PoseTrack
from certgrid.readers.presets import pioneer3dx
from certgrid.readers.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
WORLD = ROOT / "sample_logs" / "corridor_world.yaml"
#: The Intel Research Lab log beside the checkout (``../shared``), or beside a worktree's parent.
INTEL = next(
    (
        p
        for p in (r / "shared" / "realdata" / "radish-intel" / "intel-corrected.log.gz" for r in ROOT.parents[:2])
        if p.exists()
    ),
    ROOT.parent / "shared" / "realdata" / "radish-intel" / "intel-corrected.log.gz",
)
RATE = 5.0  # Hz, every sonar at every step
SENSOR_RANGE = 5.0
FIRING = 1.0 / RATE / 16  # MCAP: sonar j of a step is stamped j * FIRING after the step's pose
TARGET = 1.25
BYTES_PER_READING = 8 + 4 + 4 + 4  # Readings: time float64, sensor int32, range float32, bearing float32


def one_loop() -> tuple[PoseTrack, np.ndarray, float]:
    """Poses, ranges (steps x 16) and the period of one loop down the corridor and back."""
    points = [(1.0, 3.0), (26.0, 3.0), (1.0, 3.0)]
    rec = simulate(WORLD, path=points, robot="pioneer3dx", speed=0.4, rate=RATE, sensor_range=SENSOR_RANGE, seed=0)
    return rec.poses, rec.range, float(rec.time[-1]) + 1.0 / RATE


def tiled(loop, n: int) -> tuple[PoseTrack, np.ndarray]:
    """``n`` loops driven one after the other."""
    traj, ranges, period = loop
    k = np.repeat(np.arange(n), len(traj))
    track = PoseTrack(np.tile(traj.time, n) + k * period, np.tile(traj.x, n), np.tile(traj.y, n), np.tile(traj.yaw, n))
    return track, np.tile(ranges, (n, 1))


def write_csv(path: Path, track: PoseTrack, ranges: np.ndarray, jumps: bool = False) -> None:
    """The CSV layout ``certgrid simulate`` writes: per step one pose row, then one row per sonar.
    With ``jumps``, every 50th step is stamped 0.3 s early (its clock jumped back, then on)."""
    names = [s.name for s in pioneer3dx()]
    time = track.time.copy()
    if jumps:
        time[50::50] -= 0.3
    with open(path, "w") as f:
        f.write("time,x,y,yaw,sensor,range\n")
        for t, x, y, yaw, row in zip(
            time.tolist(), track.x.tolist(), track.y.tolist(), track.yaw.tolist(), ranges.tolist()
        ):
            f.write(f"{t:.4f},{x:.4f},{y:.4f},{yaw:.4f},,\n")
            f.writelines(f"{t:.4f},,,,{name},{r:.4f}\n" for name, r in zip(names, row))


def write_range_mcap(
    path: Path,
    track: PoseTrack,
    ranges: np.ndarray,
    firing: float,
    max_range: float | None = None,
    count: int | None = None,
    library: str = "",
) -> int:
    """A Pioneer 3-DX ring as ROS 2 MCAP (zstd chunks): per pose of ``track`` one Odometry on
    /odom, then its row of ``ranges`` (steps x 16) as Range messages on /sonar (frame_id the sonar's
    name), sonar j stamped ``j * firing`` after the pose; at most ``count`` Range messages.

    Each message type is serialised once with rosbags and copied per message with the stamp and
    the marked fields patched in, in bulk (``bench_scale.py`` writes its logs with this too).
    ``max_range`` None: each sonar's own.  Returns the Range messages written."""
    from mcap.writer import CompressionType, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    sensors = pioneer3dx()
    t = track.time

    def header(frame):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=frame)

    def stamped(raw: bytes, times: np.ndarray) -> np.ndarray:
        """One row of bytes per message: ``raw`` with header.stamp set.

        CDR: a 4-byte encapsulation, then sec and nanosec."""
        a = np.tile(np.frombuffer(raw, np.uint8), (len(times), 1))
        ns = np.round(times * 1e9).astype(np.int64)
        a[:, 4:8] = (ns // 1_000_000_000).astype("<i4").view(np.uint8).reshape(-1, 4)
        a[:, 8:12] = (ns % 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4)
        return a

    def patch(a: np.ndarray, raw: bytes, marker: float, fmt: str, values: np.ndarray) -> None:
        b = struct.pack(fmt, marker)
        assert raw.count(b) == 1, marker
        off = raw.index(b)
        a[:, off : off + len(b)] = values.astype(fmt[0] + fmt[1]).view(np.uint8).reshape(-1, len(b))

    sonar = []
    for j, s in enumerate(sensors):
        msg = T["sensor_msgs/msg/Range"](
            header=header(s.name),
            radiation_type=0,
            field_of_view=2 * s.half_angle,
            min_range=0.0,
            max_range=float(s.max_range if max_range is None else max_range),
            range=1234.5,
        )
        raw = bytes(store.serialize_cdr(msg, msg.__msgtype__))
        a = stamped(raw, t + j * firing)
        patch(a, raw, 1234.5, "<f", ranges[:, j])
        sonar.append(a)
    V = T["geometry_msgs/msg/Vector3"]
    odom_msg = T["nav_msgs/msg/Odometry"](
        header=header("odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=1111.5, y=2222.5, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=3333.5, w=4444.5),
            ),
            covariance=np.zeros(36),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36),
        ),
    )
    raw = bytes(store.serialize_cdr(odom_msg, odom_msg.__msgtype__))
    odom = stamped(raw, t)
    for marker, values in (
        (1111.5, track.x),
        (2222.5, track.y),
        (3333.5, np.sin(track.yaw / 2)),
        (4444.5, np.cos(track.yaw / 2)),
    ):
        patch(odom, raw, marker, "<d", values)
    S = len(sensors)
    left = S * len(t) if count is None else count
    t_ns = np.round(t * 1e9).astype(np.int64).tolist()
    offsets = [round(j * firing * 1e9) for j in range(S)]
    written = 0
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library=library)
        ids = {}
        for topic, msgtype in (("/odom", "nav_msgs/msg/Odometry"), ("/sonar", "sensor_msgs/msg/Range")):
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            ids[topic] = w.register_channel(topic, "cdr", w.register_schema(msgtype, "ros2msg", text.encode()))
        add, c_odom, c_sonar = w.add_message, ids["/odom"], ids["/sonar"]
        for k, tk in enumerate(t_ns):
            add(c_odom, log_time=tk, publish_time=tk, data=odom[k].tobytes())
            for j in range(min(S, left - written)):
                tj = tk + offsets[j]  # the ring fires one sonar after the other
                add(c_sonar, log_time=tj, publish_time=tj, data=sonar[j][k].tobytes())
            written += min(S, left - written)
        w.finish()
    return written


def write_mcap(path: Path, track: PoseTrack, ranges: np.ndarray) -> None:
    write_range_mcap(path, track, ranges, FIRING, SENSOR_RANGE, library="certgrid benchmarks/bench_streaming.py")


#: Runs ``python ARGS`` in a forked child and prints the child's ``ru_maxrss`` (KiB), exit code and
#: CPU seconds (``bench_scale.py`` uses it too).
#: The child is forked from this small launcher, not from the benchmark: on Linux a process's
#: ``ru_maxrss`` keeps the peak of the address space it had before ``exec``, so a child forked
#: straight from the benchmark (over 100 MB after simulating) would report at least that.
LAUNCHER = """
import os, sys
pid = os.fork()
if pid == 0:
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.execv(sys.executable, [sys.executable] + sys.argv[1:])
_pid, status, usage = os.wait4(pid, 0)
print(usage.ru_maxrss, os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime)
"""


#: The build options of the simulated logs (a Pioneer's sonar ring) and of the CARMEN log (its own).
SONAR_OPTIONS = ("--robot", "pioneer3dx", "-r", "0.1")


def build(log: Path, out: Path, options: tuple = SONAR_OPTIONS) -> tuple[float, float, dict]:
    """Peak RSS (MiB) and wall time of ``certgrid build`` in a fresh subprocess, and its report."""
    args = ["-m", "certgrid.cli.main", "build", str(log), *options, "-f", "json", "-q", "--overwrite", "-o", str(out)]
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", LAUNCHER, *args], capture_output=True, text=True)
    wall = time.perf_counter() - t
    maxrss, code, _cpu = proc.stdout.split()
    maxrss_kib, code = int(maxrss), int(code)
    if code != 0:
        raise SystemExit(f"build failed ({code}): python {' '.join(args)}\n{proc.stderr}")
    return maxrss_kib / 1024, wall, json.loads(out.with_suffix(".json").read_text())


def clock_jumps(intel: Path, tmp: Path) -> bool:
    """The Intel log (its clock jumps back 4 times) against it driven 16 times: peak RSS within
    the target?  True (and says so) if the log is absent."""
    if not intel.exists():
        print(f"carmen-jumps: skipped, {intel} is absent")
        return True
    from bench_parts import repeated_carmen  # beside this script

    short = tmp / "intel.log"
    short.write_bytes(gzip.decompress(intel.read_bytes()) if intel.suffix == ".gz" else intel.read_bytes())
    long_ = repeated_carmen(intel, tmp / "intel-x16.log", 16)
    rows = []
    for label, log in (("short", short), ("long", long_)):
        rss, wall, report = build(log, tmp / f"{label}-carmen", ())
        rows.append((rss, report))
        print(
            f"carmen {label:5s}: {report['readings']['total']:>9,} readings, "
            f"{report['inputs'][0]['bytes'] / 1e6:6.1f} MB file, {report['reader']['reordered']:,} readings after "
            "a clock jump back (sorted), grid "
            f"{report['grid']['width']} x {report['grid']['height']}; built in {wall:.1f} s, peak RSS {rss:.1f} MB",
            flush=True,
        )
    (rss_short, short_rep), (rss_long, long_rep) = rows
    assert short_rep["grid"] == long_rep["grid"], "the long log must cover the same area"
    ratio = rss_long / rss_short
    ok = ratio <= TARGET
    print(
        f"carmen (clock jumps) peak RSS long / short = {rss_long:.1f} / {rss_short:.1f} MB = {ratio:.3f} "
        f"(target <= {TARGET}: {'ok' if ok else 'MISSED'})"
    )
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loops", type=int, default=15, help="loops in the short log (about 10,000 readings each)")
    ap.add_argument("--factor", type=int, default=10, help="the long log is this many times longer")
    ap.add_argument("--formats", default="csv,csv-jumps,mcap,carmen-jumps")
    ap.add_argument("--intel", type=Path, default=INTEL, help="the Intel CARMEN log (carmen-jumps)")
    args = ap.parse_args()
    writers = {
        "csv": (".csv", write_csv),
        "csv-jumps": (".csv", partial(write_csv, jumps=True)),
        "mcap": (".mcap", write_mcap),
    }
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    loop = one_loop() if set(formats) & set(writers) else None
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for fmt in formats:
            if fmt == "carmen-jumps":
                failed |= not clock_jumps(args.intel, tmp)
                continue
            suffix, write = writers[fmt]
            rows = []
            for label, n in (("short", args.loops), ("long", args.loops * args.factor)):
                path = tmp / f"{label}{suffix}"
                t = time.perf_counter()
                write(path, *tiled(loop, n))
                t_write = time.perf_counter() - t
                rss, wall, report = build(path, tmp / f"{label}-{fmt}")
                rows.append((label, report, rss, wall))
                path.unlink()
                print(
                    f"{fmt:9s} {label:5s}: {report['readings']['total']:>9,} readings "
                    f"({report['readings']['used']:,} used), {report['inputs'][0]['bytes'] / 1e6:6.1f} MB file, "
                    f"reader {report['inputs'][0]['format']}, grid {report['grid']['width']} x "
                    f"{report['grid']['height']}; written in {t_write:.1f} s, built in {wall:.1f} s, "
                    f"peak RSS {rss:.1f} MB",
                    flush=True,
                )
            (_, short, rss_short, _), (_, long_, rss_long, _) = rows
            assert short["grid"] == long_["grid"], "the long log must cover the same area"
            ratio = rss_long / rss_short
            held = long_["readings"]["total"] * BYTES_PER_READING / 2**20
            ok = ratio <= TARGET
            failed |= not ok
            print(
                f"{fmt:4s} peak RSS long / short = {rss_long:.1f} / {rss_short:.1f} MB = {ratio:.3f} "
                f"(target <= {TARGET}: {'ok' if ok else 'MISSED'}); a reader holding the long log's readings "
                f"as arrays would add {held:.0f} MB, a ratio of at least {(rss_short + held) / rss_short:.2f}"
            )
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()

"""Decoder speed: certgrid's bulk numpy decoder against mcap-ros2-support's.

Writes one MCAP file (ROS 2, CDR, zstd chunks) with ``--ranges`` Range
messages from three sonars and ``--scans`` LaserScans of ``--beams`` beams,
then, in the same run, measures

* decode only: the raw messages already in memory; mcap-ros2-support's
  per-message decoder (``mcap_ros2.decoder.DecoderFactory``) plus collecting
  the fields into arrays, against ``certgrid.readers.rosmsgs.decode_readings``
  (bulk numpy);
* end to end: reading the file; ``iter_decoded_messages`` with the
  mcap-ros2 decoder (file order, as certgrid reads), against ``certgrid.readers.open_log`` and streaming all
  ``Log.chunks()`` (certgrid reads the file twice: a first pass for the
  sensors and counts, then the readings).

and prints messages/s of each and the ratio.  Run from the repository root::

    python benchmarks/bench_readers.py [--ranges 200000] [--scans 2000] [--beams 720]
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from certgrid.readers import ReadOptions, open_log
from certgrid.readers.mcaplog import McapSource
from certgrid.readers.rosmsgs import decode_readings

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types


def _header(t: float, frame: str):
    sec = math.floor(t)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((t - sec) * 1e9)),
                                    frame_id=frame)


def write_file(path: Path, n_ranges: int, n_scans: int, beams: int) -> None:
    rng = np.random.default_rng(0)
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2")
        ids = {}
        for topic, msgtype in (("/sonar", "sensor_msgs/msg/Range"), ("/scan", "sensor_msgs/msg/LaserScan")):
            text, _ = STORE.generate_msgdef(msgtype, ros_version=2)
            ids[topic] = w.register_channel(topic, "cdr", w.register_schema(msgtype, "ros2msg", text.encode()))
        events = [(1000.0 + i * 0.01, "/sonar", i) for i in range(n_ranges)]
        events += [(1000.0 + i * 0.1 + 0.005, "/scan", i) for i in range(n_scans)]
        events.sort()
        for t, topic, i in events:
            if topic == "/sonar":
                msg = T["sensor_msgs/msg/Range"](header=_header(t, f"sonar_{i % 3:02d}_link"), radiation_type=0,
                                                 field_of_view=0.5, min_range=0.02, max_range=3.0,
                                                 range=float(rng.uniform(0.1, 3.0)))
            else:
                msg = T["sensor_msgs/msg/LaserScan"](
                    header=_header(t, "laser"), angle_min=-math.pi / 2, angle_max=math.pi / 2,
                    angle_increment=math.pi / (beams - 1), time_increment=0.0, scan_time=0.1, range_min=0.05,
                    range_max=30.0, ranges=rng.uniform(0.1, 30.0, beams).astype(np.float32),
                    intensities=np.zeros(0, np.float32))
            ns = int(t * 1e9)
            w.add_message(ids[topic], log_time=ns, publish_time=ns,
                          data=bytes(STORE.serialize_cdr(msg, msg.__msgtype__)))
        w.finish()


def raw_messages(path: Path):
    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, (schema, [], []))
            out[channel.topic][1].append(message.data)
            out[channel.topic][2].append(message.log_time)
    return out


def decode_mcap_ros2(raw) -> tuple[int, int]:
    """Per-message decoding with mcap-ros2-support, fields collected into arrays."""
    factory = DecoderFactory()
    n_msgs = n_readings = 0
    for topic, (schema, datas, _log) in raw.items():
        decode = factory.decoder_for("cdr", schema)
        msgs = [decode(d) for d in datas]
        stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec / 1e9 for m in msgs])
        frames = np.unique([m.header.frame_id for m in msgs], return_inverse=True)[1]
        if topic == "/sonar":
            r = np.array([m.range for m in msgs], np.float32)
        else:
            r = np.concatenate([np.asarray(m.ranges, np.float32) for m in msgs])
            _bearing = np.concatenate([m.angle_min + np.arange(len(m.ranges)) * m.angle_increment for m in msgs])
        assert len(stamps) == len(frames) == len(datas)
        n_readings += len(r)
        n_msgs += len(datas)
    return n_msgs, n_readings


def decode_certgrid(path: Path, raw, batch: int = 4096) -> tuple[int, int]:
    topics = {t.name: t for t in McapSource(str(path)).topics}
    n_msgs = n_readings = 0
    for name, (_schema, datas, log) in raw.items():
        log = np.array(log, np.int64)
        for i in range(0, len(datas), batch):
            d = decode_readings(str(path), topics[name], datas[i:i + batch], log[i:i + batch])
            n_readings += len(d.range)
        n_msgs += len(datas)
    return n_msgs, n_readings


def end_to_end_mcap_ros2(path: Path) -> int:
    n = 0
    with open(path, "rb") as f:
        for _s, _c, _m, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                log_time_order=False):
            n += 1
    return n


def end_to_end_certgrid(path: Path) -> int:
    log = open_log(str(path), ReadOptions())
    for _chunk in log.chunks():
        pass
    return sum(t["count"] for t in log.topics)


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranges", type=int, default=200_000)
    ap.add_argument("--scans", type=int, default=2_000)
    ap.add_argument("--beams", type=int, default=720)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        write_file(path, args.ranges, args.scans, args.beams)
        print(f"file: {args.ranges} Range + {args.scans} LaserScan x {args.beams} beams, "
              f"{path.stat().st_size / 1e6:.1f} MB (zstd chunks)")
        raw = raw_messages(path)
        rows = []
        for label, a, b in (
                ("decode only", (decode_mcap_ros2, raw), (decode_certgrid, path, raw)),
                ("end to end ", (end_to_end_mcap_ros2, path), (end_to_end_certgrid, path))):
            ta, out_a = timed(*a)
            tb, out_b = timed(*b)
            n = out_a[0] if isinstance(out_a, tuple) else out_a
            rows.append((label, n, ta, tb))
            if isinstance(out_a, tuple):
                assert out_a == out_b, (out_a, out_b)  # same messages, same readings
        for label, n, ta, tb in rows:
            print(f"{label}: mcap-ros2-support {n / ta:12,.0f} msg/s   certgrid {n / tb:12,.0f} msg/s   "
                  f"ratio {ta / tb:5.1f}x")


if __name__ == "__main__":
    main()

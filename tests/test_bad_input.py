"""The bad-input corpus: every way a log, a config or a map file can
be broken that certgrid knows of, in one table.

Each error case runs the real command line (``certgrid build``, ``info``, ``fuse`` or
``compare``) on a file made here by the formats' own writers and then damaged, and asserts:
exit code 1 (2 for usage errors), stderr exactly one line ``certgrid: FILE: problem`` that names
the input file and the problem (and the line, topic or key where there is one), no traceback,
and no output file afterwards.  Cases that are not errors (:data:`FINE`) assert what certgrid
does instead and that it says so (the JSON report, ``certgrid info``'s ``skipped``).

Older tests of single cases (tests/test_build_inputs.py, test_build_config.py, test_readers_*.py,
test_fusion.py, test_compare.py, test_mapfile.py) stay where they are; this file is the list of
all of them.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import shutil
import sqlite3
import struct
import warnings
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import ros_recording as rr
from click.testing import CliRunner
from conftest import COARSE_SONAR_TOML, files_in
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from certgrid.cli.main import cli
from certgrid.writers.npz import npz_bytes

# ---------------------------------------------------------------------------------------------
# Valid inputs, written by the real writers

SONAR_TOML = COARSE_SONAR_TOML
#: CARMEN SONAR lines carry no max range: the config gives it.
CARMEN_TOML = "[sensors.sonar0]\nmax_range = 3.0\n[sensors.sonar1]\nmax_range = 3.0\n"
HEADER = "time,x,y,yaw,sensor,range"


def csv_rows(n: int = 20) -> list[str]:
    """A robot driving along x, one sonar reading between each two poses."""
    rows = [HEADER]
    for k in range(n):
        rows.append(f"{0.5 * k:.2f},{0.1 * k:.2f},0.00,0.000,,")
        rows.append(f"{0.5 * k + 0.25:.2f},,,,s0,{1.5 + 0.1 * (k % 5):.2f}")
    return rows


def write_csv(folder: Path, rows, name: str = "run.csv") -> Path:
    """A CSV log and its config beside it (``run.toml``)."""
    path = folder / name
    path.write_text("\n".join(rows) + "\n" if isinstance(rows, list) else rows)
    (folder / (Path(name).stem + ".toml")).write_text(SONAR_TOML)
    return path


def write_carmen(folder: Path, *, gz: bool = False, lines=None, name: str | None = None) -> Path:
    path = rr.write_carmen(folder / (name or ("run.log.gz" if gz else "run.log")), gz=gz, lines=lines)
    (folder / "run.toml").write_text(CARMEN_TOML)
    return path


#: The logs of every reader: name -> (writer, the file inside it to damage, or None for itself).
LOGS: dict[str, tuple[Callable[[Path], Path], str | None]] = {
    "csv": (lambda d: write_csv(d, csv_rows()), None),
    "carmen": (lambda d: write_carmen(d), None),
    "carmen-gz": (lambda d: write_carmen(d, gz=True), None),
    "mcap-zstd": (lambda d: rr.write_mcap(d / "run.mcap", compression="zstd"), None),
    "mcap-lz4": (lambda d: rr.write_mcap(d / "run.mcap", compression="lz4"), None),
    "mcap-plain": (lambda d: rr.write_mcap(d / "run.mcap", compression="none"), None),
    "mcap-unindexed": (lambda d: rr.write_mcap(d / "run.mcap", summary=False), None),
    "mcap-ros1": (lambda d: rr.write_mcap(d / "run.mcap", ros1=True), None),
    "bag1": (lambda d: rr.write_bag1(d / "run.bag"), None),
    "bag1-bz2": (lambda d: rr.write_bag1(d / "run.bag", compression="bz2"), None),
    "bag1-lz4": (lambda d: rr.write_bag1(d / "run.bag", compression="lz4"), None),
    "bag2-sqlite3": (lambda d: rr.write_bag2(d / "run"), "run.db3"),
    "bag2-mcap": (lambda d: rr.write_bag2(d / "run", storage="mcap"), "run.mcap"),
}


def write_log(kind: str, folder: Path) -> tuple[Path, Path]:
    """(the log to pass, the file of it to damage)."""
    make, inner = LOGS[kind]
    log = make(folder)
    return log, (log / inner if inner else log)


def write_bag2_zstd(path: Path) -> Path:
    """A ROS 2 bag whose messages are zstd-compressed one by one."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.writer import CompressionFormat, CompressionMode

    w = Writer(path, version=9)
    w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        conns = {}
        for topic, msgtype, log_ns, msg in rr.recording(rr.ROS2):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=rr.ROS2)
            w.write(conns[topic], log_ns, rr.serialize(rr.ROS2, msg, msgtype))
    return path


def good_map(folder: Path, name: str = "map") -> Path:
    """A real certgrid map (``NAME.npz``, ``NAME.yaml``, ``NAME.pgm``) of the CSV run."""
    if (folder / f"{name}.npz").exists():
        return folder / f"{name}.npz"
    log = write_csv(folder, csv_rows(), name="mapsrc.csv")
    res = CliRunner().invoke(
        cli, ["build", str(log), "-o", str(folder / name), "-q", "-f", "npz,pgm"], catch_exceptions=False
    )
    assert res.exit_code == 0, res.output
    return folder / f"{name}.npz"


def map_yaml(folder: Path, image: str, name: str = "m.yaml") -> Path:
    path = folder / name
    path.write_text(
        f"image: {image}\nmode: trinary\nresolution: 0.25\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return path


def png_claiming(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height 1-bit pixels and that holds almost no data."""

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")


def npz_of(path: Path, **arrays) -> Path:
    path.write_bytes(npz_bytes(arrays))
    return path


def map_arrays(npz: Path) -> dict:
    with np.load(npz, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def cut(path: Path, fraction: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


def spoil(path: Path, at: int, length: int = 64, byte: bytes = b"\xff") -> None:
    data = bytearray(path.read_bytes())
    data[at : at + length] = byte * min(length, len(data) - at)
    path.write_bytes(bytes(data))


def first_chunk(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes[0]


# ---------------------------------------------------------------------------------------------
# The corpus: a case makes its inputs in ``tmp`` and says how to run it and what to expect


@dataclass
class Bad:
    """One error case: the command line, the input the message must name, words it must hold."""

    args: list
    file: Path | str
    expect: tuple = ()
    code: int = 1
    stdin: str | None = None


CASES: dict[str, Callable[[Path, Path], Bad]] = {}


def case(name: str):
    def register(fn):
        assert name not in CASES, name
        CASES[name] = fn
        return fn

    return register


def build(log, out: Path, *extra) -> list:
    return ["build", log, "-o", f"{out}/", *extra]


# --- every reader: empty, wrong magic, truncated, corrupt compressed data -----------------------

EMPTY = {"csv": "run.csv", "carmen": "run.log", "mcap": "run.mcap", "bag1": "run.bag"}
for _kind, _name in EMPTY.items():

    @case(f"{_kind}: empty file")
    def _(tmp, out, _name=_name):
        (tmp / _name).write_bytes(b"")
        return Bad(build(tmp / _name, out), tmp / _name, ("file is empty",))


@case("bag2: empty storage file")
def _(tmp, out):
    log, db = write_log("bag2-sqlite3", tmp)
    db.write_bytes(b"")
    return Bad(build(log, out), log, ("not a readable bag",))


@case("bag2: empty metadata.yaml")
def _(tmp, out):
    log, _db = write_log("bag2-sqlite3", tmp)
    (log / "metadata.yaml").write_text("")
    return Bad(build(log, out), log, ("not a readable bag", "metadata"))


@case("bag2: metadata.yaml that is not YAML")
def _(tmp, out):
    log, _db = write_log("bag2-mcap", tmp)
    (log / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    return Bad(build(log, out), log, ("not a readable bag", "YAML"))


@case("mcap: wrong magic")
def _(tmp, out):
    log, _ = write_log("mcap-zstd", tmp)
    spoil(log, 0, 8, b"\x00")
    return Bad(build(log, out), log, ("not a log format certgrid reads",))


@case("mcap: right magic, then garbage")
def _(tmp, out):
    (tmp / "run.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    return Bad(build(tmp / "run.mcap", out), tmp / "run.mcap", ("truncated or corrupt MCAP",))


@case("bag1: wrong magic (a ROS 1.2 bag)")
def _(tmp, out):
    log, _ = write_log("bag1", tmp)
    log.write_bytes(b"#ROSBAG V1.2\n" + log.read_bytes()[13:])
    return Bad(build(log, out), log, ("not a log format certgrid reads",))


@case("bag1: right magic, then garbage")
def _(tmp, out):
    (tmp / "run.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x01" * 200)
    return Bad(build(tmp / "run.bag", out), tmp / "run.bag", ("not a readable bag",))


@case("bag2: storage file that is not sqlite3")
def _(tmp, out):
    log, db = write_log("bag2-sqlite3", tmp)
    db.write_bytes(b"this is not a database\n" * 100)
    return Bad(build(log, out), log, ("not a readable bag",))


@case("carmen: binary file named .log")
def _(tmp, out):
    (tmp / "run.log").write_bytes(bytes(range(256)) * 8)
    return Bad(build(tmp / "run.log", out), tmp / "run.log", ("not a log format certgrid reads",))


@case("csv: binary file named .csv (a PNG)")
def _(tmp, out):
    (tmp / "run.csv").write_bytes(png_claiming(4, 4))
    return Bad(build(tmp / "run.csv", out), tmp / "run.csv", ("line 1: not UTF-8 text",))


@case("csv: gzip-compressed CSV")
def _(tmp, out):
    with gzip.open(tmp / "run.csv.gz", "wt") as f:
        f.write("\n".join(csv_rows()) + "\n")
    return Bad(build(tmp / "run.csv.gz", out), tmp / "run.csv.gz", ("gzip-compressed, but not a log format",))


@case("log: no such file")
def _(tmp, out):
    return Bad(build(tmp / "absent.mcap", out), tmp / "absent.mcap", ("no such file or folder",))


@case("log: a folder that is not a ROS 2 bag")
def _(tmp, out):
    (tmp / "notabag").mkdir()
    return Bad(build(tmp / "notabag", out), tmp / "notabag", ("not a log format certgrid reads",))


#: Truncated containers: what each says (all of them fail; a CSV or CARMEN cut is checked below).
TRUNCATED = {
    "mcap-zstd": "truncated or corrupt MCAP",
    "mcap-lz4": "truncated or corrupt MCAP",
    "mcap-plain": "truncated or corrupt MCAP",
    "mcap-unindexed": "truncated or corrupt MCAP",
    "mcap-ros1": "truncated or corrupt MCAP",
    "bag1": "not a readable bag",
    "bag1-bz2": "not a readable bag",
    "bag1-lz4": "not a readable bag",
    "bag2-sqlite3": ("not a readable bag", "corrupt bag data"),
    "bag2-mcap": "not a readable bag",
    "carmen-gz": ("corrupt or truncated gzip data", "SONAR needs at least"),
}
for _kind, _words in TRUNCATED.items():
    for _fraction in (0.1, 0.5, 0.9):

        @case(f"{_kind}: truncated at {_fraction:.0%}")
        def _(tmp, out, _kind=_kind, _words=_words, _fraction=_fraction):
            log, target = write_log(_kind, tmp)
            cut(target, _fraction)
            return Bad(build(log, out), log, (_words,))


@case("csv: truncated at 10%, inside a pose row")
def _(tmp, out):
    text = "\n".join(csv_rows()) + "\n"
    n = text.index("\n1.00,0.20,0.00") + 10  # "1.00,0.20," of the third pose: y and yaw cut off
    log = write_csv(tmp, text[:n])
    return Bad(build(log, out), log, ("line 6: a pose needs all of x, y, yaw",))


@case("csv: truncated inside the header")
def _(tmp, out):
    log = write_csv(tmp, "time,x,y,ya")
    return Bad(build(log, out), log, ("line 1: pose column 'yaw' missing",))


@case("carmen: truncated at 50%, inside a ROBOTLASER1 line")
def _(tmp, out):
    log = write_carmen(tmp)
    text = log.read_text()
    mid = text.index("ROBOTLASER1", len(text) // 2)
    log.write_text(text[: mid + 40])
    line = text[:mid].count("\n") + 1
    return Bad(build(log, out), log, (f"line {line}: ROBOTLASER1 needs at least",))


@case("carmen: truncated at 90%, inside a SONAR line")
def _(tmp, out):
    log = write_carmen(tmp)
    text = log.read_text()
    mid = text.index("SONAR", int(len(text) * 0.9) - 120)
    log.write_text(text[: mid + 12])
    line = text[:mid].count("\n") + 1
    return Bad(build(log, out), log, (f"line {line}: SONAR",))


for _kind in ("mcap-zstd", "mcap-lz4"):

    @case(f"{_kind}: corrupt compressed chunk")
    def _(tmp, out, _kind=_kind):
        log, _ = write_log(_kind, tmp)
        chunk = first_chunk(log)
        spoil(log, chunk.chunk_start_offset + chunk.chunk_length // 2)
        return Bad(build(log, out), log, ("truncated or corrupt MCAP",))


@case("mcap-plain: chunk whose CRC does not match")
def _(tmp, out):
    log, _ = write_log("mcap-plain", tmp)
    chunk = first_chunk(log)
    spoil(log, chunk.chunk_start_offset + chunk.chunk_length // 2, 4, b"\x00")
    return Bad(build(log, out), log, ("truncated or corrupt MCAP", "crc"))


for _kind in ("bag1-bz2", "bag1-lz4"):

    @case(f"{_kind}: corrupt compressed chunk")
    def _(tmp, out, _kind=_kind):
        log, _ = write_log(_kind, tmp)
        spoil(log, 4096 + 500, 40, b"\x00")
        return Bad(build(log, out), log, ("corrupt bag data",))


@case("bag2: corrupt zstd-compressed message")
def _(tmp, out):
    log = write_bag2_zstd(tmp / "run")
    db = sqlite3.connect(log / "run.db3")
    db.execute("UPDATE messages SET data = X'28B52FFD00FFFFFFFF' WHERE id = 3")
    db.commit()
    db.close()
    return Bad(build(log, out), log, ("corrupt bag data",))


@case("bag2: malformed sqlite3 page")
def _(tmp, out):
    log, db = write_log("bag2-sqlite3", tmp)
    spoil(db, 4096, 8, b"\xff")  # the header of page 2: not a b-tree page type
    return Bad(build(log, out), log, ("bag", "malformed"))


@case("carmen-gz: corrupt deflate data")
def _(tmp, out):
    log, _ = write_log("carmen-gz", tmp)
    spoil(log, log.stat().st_size // 2, 16)  # garbage text, then the decompressor fails
    return Bad(build(log, out), log, (("corrupt or truncated gzip data", "line 6: SONAR"),))


# --- wrong message type on a selected topic, a schema the decoder lacks -------------------------


def _with_chatter(store) -> list:
    return rr.recording(store) + [
        ("/chatter", "std_msgs/msg/String", 10**11, store.types["std_msgs/msg/String"](data="hi"))
    ]


@case("mcap: --topics selects a std_msgs/String topic")
def _(tmp, out):
    log = rr.write_mcap(tmp / "run.mcap", _with_chatter(rr.ROS2))
    return Bad(
        build(log, out, "--topics", "/chatter"), log, ("topic /chatter: message type std_msgs/String is not a range",)
    )


@case("bag1: --topics selects a std_msgs/String topic")
def _(tmp, out):
    log = rr.write_bag1(tmp / "run.bag", _with_chatter(rr.ROS1))
    return Bad(build(log, out, "--topics", "/chatter"), log, ("topic /chatter: message type std_msgs/String",))


@case("bag2: --topics selects a std_msgs/String topic")
def _(tmp, out):
    log = rr.write_bag2(tmp / "run", _with_chatter(rr.ROS2))
    return Bad(build(log, out, "--topics", "/chatter"), log, ("topic /chatter: message type std_msgs/String",))


@case("mcap: --topics names a topic the log lacks")
def _(tmp, out):
    log, _ = write_log("mcap-zstd", tmp)
    return Bad(build(log, out, "--topics", "/nope"), log, ("topic /nope is not in the log",))


@case("carmen: --topics selects PARAM lines")
def _(tmp, out):
    log = write_carmen(tmp)
    return Bad(build(log, out, "--topics", "PARAM"), log, ("line type PARAM carries no readings or poses",))


@case("carmen: --topics names a line type the log lacks")
def _(tmp, out):
    log = write_carmen(tmp)
    return Bad(build(log, out, "--topics", "FLASER"), log, ("line type FLASER is not in the log",))


@case("csv: --topics names a sensor the log lacks")
def _(tmp, out):
    log = write_csv(tmp, csv_rows())
    return Bad(build(log, out, "--topics", "/sonar"), log, ("--topics: sensor /sonar is not in the log", "sensors: s0"))


def _json_channel_mcap(path: Path) -> Path:
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        sid = w.register_schema("Thing", "jsonschema", b"{}")
        cid = w.register_channel("/json", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    return path


@case("mcap: --topics selects a JSON channel (no decoder)")
def _(tmp, out):
    log = _json_channel_mcap(tmp / "run.mcap")
    return Bad(build(log, out, "--topics", "/json"), log, ("topic /json: message type Thing is not a range",))


@case("mcap: --topics selects a topic whose schema does not parse")
def _(tmp, out):
    log = tmp / "run.mcap"
    with open(log, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2")
        sid = w.register_schema("sensor_msgs/msg/Range", "ros2msg", b"this is { not a message definition")
        cid = w.register_channel("/sonar", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00")
        w.finish()
    return Bad(build(log, out, "--topics", "/sonar"), log, ("topic /sonar: cannot parse the ros2msg schema",))


@case("mcap: --topics selects a protobuf channel")
def _(tmp, out):
    log = tmp / "run.mcap"
    with open(log, "wb") as f:
        w = McapWriter(f)
        w.start()
        sid = w.register_schema("pkg.Range", "protobuf", b"\x0a\x00")
        cid = w.register_channel("/range", "protobuf", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x08\x01")
        w.finish()
    return Bad(build(log, out, "--topics", "/range"), log, ("topic /range: message type pkg.Range is not a range",))


@case("mcap: a Range schema without the range field")
def _(tmp, out):
    log = tmp / "run.mcap"
    text = rr.ROS2.generate_msgdef("sensor_msgs/msg/Range", ros_version=2)[0].replace("float32 range\n", "")
    with open(log, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2")
        sid = w.register_schema("sensor_msgs/msg/Range", "ros2msg", text.encode())
        cid = w.register_channel("/sonar", "cdr", sid)
        msg = rr.range_msg(rr.ROS2, 1.0, "sonar0", 1.0)
        raw = rr.serialize(rr.ROS2, msg, "sensor_msgs/msg/Range")[:-4]
        w.add_message(cid, log_time=10**9, publish_time=10**9, data=raw)
        w.finish()
    return Bad(build(log, out), log, ("topic /sonar: sensor_msgs/msg/Range", "has no field 'range'"))


@case("mcap: Range field_of_view 0 and no config")
def _(tmp, out):
    recs = [
        r
        if r[0] != "/sonar"
        else (
            r[0],
            r[1],
            r[2],
            rr.range_msg(
                rr.ROS2,
                r[3].header.stamp.sec + r[3].header.stamp.nanosec / 1e9,
                r[3].header.frame_id,
                r[3].range,
                fov=0.0,
            ),
        )
        for r in rr.recording(rr.ROS2)
    ]
    log = rr.write_mcap(tmp / "run.mcap", recs)
    return Bad(build(log, out), log, ("sensors 'sonar0' and 'sonar1'", "gives their half_angle_deg"))


@case("mcap: Range max_range NaN and no config")
def _(tmp, out):
    recs = [
        r
        if r[0] != "/sonar"
        else (
            r[0],
            r[1],
            r[2],
            rr.range_msg(
                rr.ROS2,
                r[3].header.stamp.sec + r[3].header.stamp.nanosec / 1e9,
                r[3].header.frame_id,
                r[3].range,
                hi=math.nan,
            ),
        )
        for r in rr.recording(rr.ROS2)
    ]
    log = rr.write_mcap(tmp / "run.mcap", recs)
    return Bad(build(log, out), log, ("sensors 'sonar0' and 'sonar1'", "gives their max_range"))


@case("bag2: --topics selects a custom message type (no decoder for it)")
def _(tmp, out):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg("float32 level", "my_msgs/msg/Battery"))
    log = rr.write_bag2(tmp / "run")
    shutil.rmtree(log)
    with Writer(log, version=9) as w:
        conns = {}
        for topic, msgtype, log_ns, msg in rr.recording(rr.ROS2):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=rr.ROS2)
            w.write(conns[topic], log_ns, rr.serialize(rr.ROS2, msg, msgtype))
        c = w.add_connection("/battery", "my_msgs/msg/Battery", typestore=store)
        w.write(
            c, 10**11, bytes(store.serialize_cdr(store.types["my_msgs/msg/Battery"](level=0.5), "my_msgs/msg/Battery"))
        )
    return Bad(
        build(log, out, "--topics", "/battery"),
        log,
        ("topic /battery: message type my_msgs/Battery is not a range, scan, point cloud or pose",),
    )


@case("bag2: metadata.yaml names a storage file outside the folder")
def _(tmp, out):
    log, db = write_log("bag2-sqlite3", tmp)
    shutil.move(db, tmp / "elsewhere.db3")
    meta = log / "metadata.yaml"
    meta.write_text(meta.read_text().replace("- run.db3", "- ../elsewhere.db3"))
    return Bad(build(log, out), log, ("metadata.yaml: storage file '../elsewhere.db3' is outside the bag's folder",))


@case("bag2: metadata.yaml names an absolute storage path")
def _(tmp, out):
    log, db = write_log("bag2-sqlite3", tmp)
    meta = log / "metadata.yaml"
    meta.write_text(meta.read_text().replace("- run.db3", f"- {db}"))
    return Bad(build(log, out), log, ("is outside the bag's folder",))


@case("mcap: a schema with code in a field name")
def _(tmp, out):
    log = tmp / "run.mcap"
    text = f"float32 __import__('pathlib').Path('{tmp / 'UNSAFE'}').touch()\n"
    with open(log, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2")
        sid = w.register_schema("sensor_msgs/msg/Range", "ros2msg", text.encode())
        cid = w.register_channel("/sonar", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00" + b"\x00" * 4)
        w.finish()
    return Bad(build(log, out, "--topics", "/sonar"), log, ("topic /sonar: cannot parse the ros2msg schema",))


# --- CSV --------------------------------------------------------------------------------------

CSV_BAD = {
    "missing header": (csv_rows()[1:], "line 1: no 'time' column in the header"),
    "missing column yaw": (["time,x,y,sensor,range", "0,0,0,s0,1"], "line 1: pose column 'yaw' missing"),
    "missing column range": (["time,x,y,yaw,sensor", "0,0,0,0,s0"], "line 1: reading column 'range' missing"),
    "no pose or reading columns": (["time,speed", "0,1"], "line 1: no pose columns"),
    "text in the range column": (csv_rows()[:3] + ["1,,,,s0,far"], "line 4: column 'range': 'far' is not a number"),
    "text in the time column": (csv_rows()[:3] + ["noon,,,,s0,1"], "line 4: column 'time': 'noon' is not a number"),
    "text in a pose column": (csv_rows()[:3] + ["1,0.5,north,0,,"], "line 4: column 'y': 'north' is not a number"),
    "NaN range": (csv_rows()[:3] + ["1,,,,s0,nan"], "line 4: column 'range': nan is not a valid range"),
    "negative range": (csv_rows()[:3] + ["1,,,,s0,-0.5"], "line 4: column 'range': -0.5 is not a valid range"),
    "-inf range": (csv_rows()[:3] + ["1,,,,s0,-inf"], "line 4: column 'range': -inf is not a valid range"),
    "NaN time": (csv_rows()[:3] + ["nan,,,,s0,1"], "line 4: column 'time': nan is not a finite time"),
    "inf time": (csv_rows()[:3] + ["inf,0,0,0,,"], "line 4: column 'time': inf is not a finite time"),
    "inf pose": (csv_rows()[:3] + ["1,inf,0,0,,"], "line 4: column 'x': 'inf' is not a finite number"),
    "NaN bearing": (
        ["time,x,y,yaw,sensor,range,bearing", "0,0,0,0,,,", "0,,,,s0,1,nan"],
        "line 3: column 'bearing': nan is not finite",
    ),
    "half a pose": (csv_rows()[:3] + ["1,0.5,,0,,"], "line 4: a pose needs all of x, y, yaw"),
    "empty range": (csv_rows()[:3] + ["1,,,,s0,"], "line 4: column 'range' is empty"),
    "row with neither pose nor reading": (csv_rows()[:3] + ["1,,,,,"], "line 4: row holds neither a pose"),
    "no data rows": ([HEADER], "no data rows after the header"),
    "no poses": ([HEADER, "0,,,,s0,1", "1,,,,s0,1"], "holds no robot poses"),
    "no readings": (["time,x,y,yaw", "0,0,0,0", "1,1,0,0"], "the log holds no range readings"),
    "a single pose, readings at other times": (
        [HEADER, "0,0,0,0,,", "1,,,,s0,1"],
        "no reading falls inside the pose track's time span",
    ),
    "every reading outside the pose span": (
        [HEADER, "0,0,0,0,,", "1,1,0,0,,", "5,,,,s0,1", "6,,,,s0,1"],
        "no reading falls inside the pose track's time span",
    ),
    "unconfigured sensor": (csv_rows()[:3] + ["1,,,,s9,1"], "sensor 's9' (line 4) is not configured"),
    "invalid UTF-8 in a row": (csv_rows()[:3] + ["1,,,,s\udcff0,1"], "line 4: not UTF-8 text"),
    "times in nanoseconds": (
        [HEADER, "1700000000000000000,0,0,0,,", "1700000000250000000,,,,s0,1"],
        "line 2: column 'time': 1.7e+18 is beyond 1e+15 s (times are seconds; are these nanoseconds?)",
    ),
    "a pose 1e308 m away": (csv_rows()[:3] + ["1,1e308,0,0,,"], "line 4: column 'x': 1e+308 is beyond 1e+12 m"),
    "sigma that is not positive": (
        ["time,x,y,yaw,sensor,range,bearing,sigma", "0,0,0,0,,,,", "0,,,,s0,1,0,-0.1"],
        "line 3: column 'sigma': -0.1 is not a positive number",
    ),
    "every reading beyond max range": (
        [HEADER, "0,0,0,0,,", "0.5,,,,s0,7", "1,1,0,0,,"],
        "no reading could be used (1 no return (at or beyond max range))",
    ),
}
for _name, (_rows, _words) in CSV_BAD.items():

    @case(f"csv: {_name}")
    def _(tmp, out, _rows=_rows, _words=_words):
        log = tmp / "run.csv"
        log.write_bytes(("\n".join(_rows) + "\n").encode("utf-8", "surrogateescape"))
        (tmp / "run.toml").write_text(SONAR_TOML)
        return Bad(build(log, out), log, (_words,))


@case("csv: bad rows on standard input")
def _(tmp, out):
    (tmp / "c.toml").write_text(SONAR_TOML)
    return Bad(
        ["build", "-", "-c", tmp / "c.toml", "-o", out / "x"],
        "<stdin>",
        ("line 4: column 'range': 'far' is not a number",),
        stdin="\n".join(csv_rows()[:3] + ["1,,,,s0,far"]),
    )


# --- CARMEN -----------------------------------------------------------------------------------


def _carmen_with(extra: str, *, at: int = 5) -> Callable:
    def make(tmp, out):
        lines = rr.carmen_lines()
        lines.insert(at, extra)
        return write_carmen(tmp, lines=lines)

    return make


CARMEN_BAD = {
    "short ODOM line": ("ODOM 1.0 2.0", "line 6: ODOM needs at least 8 fields"),
    "short SONAR line": ("SONAR 0.5 2 1.0", "line 6: SONAR needs at least 12 fields"),
    "short FLASER line": ("FLASER 180 1.0 2.0", "line 6: FLASER needs at least 189 fields"),
    "FLASER count that is not a count": ("FLASER many 1 2 3", "line 6: FLASER num_readings: 'many' is not a count"),
    "negative SONAR count": ("SONAR 0.5 -2 1 1 1 1 1 1 1 1", "line 6: SONAR num_sonars: -2 is negative"),
    "text in an ODOM field": ("ODOM 1.0 two 0.0 0 0 0 100.0 host 100.0", "line 6: ODOM pose: 'two' is not a number"),
    "garbage bytes in a known line": (
        "ODOM 1.0 \u00e9\u00e8 0.0 0 0 0 100.0 host 100.0",
        "line 6: ODOM pose: '\ufffd\ufffd\ufffd\ufffd' is not a number",
    ),
    "short PARAM line": ("PARAM robot_width", "line 6: PARAM needs at least 3 fields"),
    "NaN in a pose": ("ODOM nan 0.0 0.0 0 0 0 100.0 host 100.0", "line 6: ODOM pose: 'nan' is not a finite number"),
    "timestamp in nanoseconds": (
        "ODOM 0 0 0 0 0 0 1.7e18 host 100.0",
        "line 6: ODOM timestamp: '1.7e18' is beyond 1e+15 s",
    ),
    "SONAR cone angle of 0": ("SONAR 0 1 1.0 0 0 0 100.3 host 100.3", "line 6: SONAR cone_angle: '0' must be in"),
    "SONAR cone angle above pi": ("SONAR 4 1 1.0 0 0 0 100.3 host 100.3", "line 6: SONAR cone_angle: '4' must be in"),
    "SONAR offset far away": ("SONAR 0.5 1 1.0 1e20 0 0 100.3 host 100.3", "line 6: SONAR offset:"),
    "ROBOTLASER1 max_range of -1": (
        "ROBOTLASER1 0 -0.5 1.0 0.25 -1 0.01 0 1 1.0 0 0 0 0 0 0 0 0 0 0 0 0 100.0 host 100.0",
        "line 6: ROBOTLASER1 max_range: '-1' must be in (0,",
    ),
    "ROBOTLASER1 angular_resolution of 1e308": (
        "ROBOTLASER1 0 -0.5 1.0 1e308 8 0.01 0 1 1.0 0 0 0 0 0 0 0 0 0 0 0 0 100.0 host 100.0",
        "line 6: ROBOTLASER1 angular_resolution: '1e308' is not an angle",
    ),
}
for _name, (_line, _words) in CARMEN_BAD.items():

    @case(f"carmen: {_name}")
    def _(tmp, out, _line=_line, _words=_words):
        log = _carmen_with(_line)(tmp, out)
        return Bad(build(log, out), log, (_words,))


@case("carmen: garbage bytes where a line's numbers are")
def _(tmp, out):
    log = write_carmen(tmp)
    data = log.read_bytes()
    at = data.index(b"SONAR") + 6
    log.write_bytes(data[:at] + b"\xff\xfe\x00\x01" + data[at + 4 :])
    line = data[:at].count(b"\n") + 1
    return Bad(build(log, out), log, (f"line {line}: SONAR",))


@case("carmen: --pose-source the log lacks")
def _(tmp, out):
    log = write_carmen(tmp)
    return Bad(build(log, out, "--pose-source", "flaser"), log, ("pose source 'flaser': the log has no FLASER lines",))


# --- config -----------------------------------------------------------------------------------

CONFIG_BAD = {
    "bad TOML": ("[grid\nresolution = 1", "bad TOML"),
    "not UTF-8": (b"[grid]\nresolution = \xff\n", "config is not UTF-8 text"),
    "unknown table": ("[grdi]\nresolution = 0.1\n", "line 1: unknown table '[grdi]'"),
    "unknown key": ("[grid]\nresolutoin = 0.1\n", "line 2: unknown key 'grid.resolutoin'"),
    "unknown sensor key": ('[sensors.s0]\nkind = "sonar"\nbeam = 3\n', "line 3: unknown key 'sensors.s0.beam'"),
    "wrong type: resolution a string": ("[grid]\nresolution = 'fine'\n", "line 2: 'grid.resolution' must be a number"),
    "wrong type: resolution true": ("[grid]\nresolution = true\n", "line 2: 'grid.resolution' must be a number"),
    "wrong type: kind a number": ("[sensors.s0]\nkind = 3\n", "line 2: 'sensors.s0.kind' must be a string"),
    "wrong type: gate a string": ('[sensors.s0]\ngate = "yes"\n', "line 2: 'sensors.s0.gate' must be true or false"),
    "wrong type: sensors a value": ("sensors = 3\n", "'sensors' must be a table"),
    "wrong type: grid a value": ("grid = 3\n", "'grid' must be a table"),
    "wrong type: bounds of strings": (
        "[grid]\nbounds = ['a', 'b', 'c', 'd']\n",
        "line 2: 'grid.bounds' must be [xmin, ymin, xmax, ymax]",
    ),
    "bounds the wrong way round": ("[grid]\nbounds = [5, 0, 0, 5]\n", "line 2: 'grid.bounds' must have xmin < xmax"),
    "negative resolution": ("[grid]\nresolution = -0.1\n", "line 2: 'grid.resolution' must be positive"),
    "zero resolution": ("[grid]\nresolution = 0\n", "line 2: 'grid.resolution' must be positive"),
    "infinite resolution": ("[grid]\nresolution = inf\n", "line 2: 'grid.resolution' must be finite"),
    "half-angle of 0": (
        '[sensors.s0]\nkind = "sonar"\nhalf_angle_deg = 0.0\n',
        "line 3: 'sensors.s0.half_angle_deg' = 0.0 must be above 0 and at most 90",
    ),
    "half-angle above 90": (
        '[sensors.s0]\nkind = "sonar"\nhalf_angle_deg = 90.5\n',
        "line 3: 'sensors.s0.half_angle_deg' = 90.5 must be above 0 and at most 90",
    ),
    "negative half-angle": ("[sensors.s0]\nhalf_angle_deg = -10\n", "line 2: 'sensors.s0.half_angle_deg' = -10.0"),
    "negative max_range": ("[sensors.s0]\nmax_range = -1\n", "line 2: 'sensors.s0.max_range' must not be negative"),
    "zero max_range": ("[sensors.s0]\nmax_range = 0\n", "line 2: 'sensors.s0.max_range' must be positive"),
    "unknown sensor kind": ('[sensors.s0]\nkind = "radar"\n', "line 2: 'sensors.s0.kind' = 'radar' is not one of"),
    "unknown no_return": ('[sensors.s0]\nno_return = "maybe"\n', "line 2: 'sensors.s0.no_return' = 'maybe'"),
    "negative min_rotation_deg": ("[robot]\nmin_rotation_deg = -5\n", "line 2: 'robot.min_rotation_deg' must not"),
    "unknown robot preset": ("[robot]\npreset = 'roomba'\n", "line 2: unknown robot preset 'roomba'"),
    "method parameter out of range": ("[method.bayes]\np_o = 2.0\n", "line 2: 'p_o' = 2 must be between 0.5 and 1"),
    "unknown method parameter": ("[method.bayes]\nfoo = 1\n", "line 2: unknown parameter 'foo'"),
    "unknown method table": ("[method.magic]\nfoo = 1\n", "unknown method table '[method.magic]'"),
    "method table a value": ("[method]\nbayes = 3\n", "'method.bayes' must be a table"),
}
for _name, (_text, _words) in CONFIG_BAD.items():

    @case(f"config: {_name}")
    def _(tmp, out, _text=_text, _words=_words):
        log = write_csv(tmp, csv_rows())
        cfg = tmp / "bad.toml"
        cfg.write_bytes(_text if isinstance(_text, bytes) else _text.encode())
        return Bad(build(log, out, "-c", cfg), cfg, (_words,))


@case("config: the one beside the log is broken")
def _(tmp, out):
    log = write_csv(tmp, csv_rows())
    (tmp / "run.toml").write_text("[grid]\nresolution = -1\n")
    return Bad(build(log, out), tmp / "run.toml", ("line 2: 'grid.resolution' must be positive",))


@case("config: no such file")
def _(tmp, out):
    log = write_csv(tmp, csv_rows())
    return Bad(build(log, out, "-c", tmp / "absent.toml"), tmp / "absent.toml", ("cannot read config",))


@case("config: --set of an unknown key")
def _(tmp, out):
    log = write_csv(tmp, csv_rows())
    return Bad(build(log, out, "--set", "grid.cellsize=0.1"), Path("--set"), ("unknown key 'grid.cellsize'",))


# --- fuse and compare: NPZ, map_server YAML, images -------------------------------------------


def fuse(out: Path, *maps) -> list:
    return ["fuse", *maps, "-o", out / "fused"]


def compare(out: Path, *maps, truth) -> list:
    return ["compare", *maps, "--truth", truth, "--picture", out / "side.png"]


class _Payload:
    """Unpickling it would leave a marker file: proof that nothing was unpickled."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _pickled_map(tmp: Path) -> Path:
    good = map_arrays(good_map(tmp))
    path = tmp / "pickled.npz"
    np.savez(path, **{**good, "occupancy": np.array([_Payload(tmp / "UNPICKLED")], dtype=object)})
    return path


@case("fuse: NPZ holding a pickled object array")
def _(tmp, out):
    return Bad(fuse(out, good_map(tmp), _pickled_map(tmp)), tmp / "pickled.npz", ("holds pickled objects",))


@case("compare: map NPZ holding a pickled object array")
def _(tmp, out):
    return Bad(
        compare(out, _pickled_map(tmp), truth=good_map(tmp)),
        tmp / "pickled.npz",
        ("holds pickled objects; certgrid never loads those",),
    )


@case("compare: truth NPZ holding a pickled object array")
def _(tmp, out):
    return Bad(
        compare(out, good_map(tmp), truth=_pickled_map(tmp)),
        tmp / "pickled.npz",
        ("holds pickled objects; certgrid never loads those",),
    )


@case("fuse: NPZ whose observed has another shape")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "observed": a["observed"][:-1]})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("'observed' must be bool of shape",))


@case("fuse: NPZ whose layer has another shape")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "log_odds": a["log_odds"][:, :-1]})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("log_odds",))


@case("compare: NPZ whose observed has another shape")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "observed": a["observed"][:, :-1]})
    return Bad(compare(out, bad, truth=good_map(tmp, "truth")), bad, ("'observed' must be bool of shape",))


@case("fuse: NPZ with a 1-D occupancy")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "occupancy": a["occupancy"].ravel(), "observed": a["observed"].ravel()})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("'occupancy' must be a 2-D grid",))


@case("compare: NPZ with occupancy outside [0, 1]")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "occupancy": a["occupancy"] * 7})
    return Bad(
        compare(out, bad, truth=good_map(tmp, "truth")), bad, ("'occupancy' of observed cells must lie in [0, 1]",)
    )


@case("fuse: NPZ with NaN occupancy")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "occupancy": a["occupancy"] + np.nan})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("'occupancy' of observed cells must lie in [0, 1]",))


@case("fuse: NPZ with a NaN log-odds layer")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "log_odds": a["log_odds"] * np.nan})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("layer 'log_odds' must hold finite numbers",))


@case("fuse: NPZ with a text layer")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "log_odds": np.full(a["log_odds"].shape, "x")})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("layer 'log_odds' must hold numbers, not <U1",))


@case("fuse: NPZ with a NaN resolution")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "resolution": np.array(np.nan)})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("resolution",))


@case("fuse: NPZ with a text origin")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "origin": np.array(["a", "b", "c"])})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("origin",))


@case("fuse: NPZ whose parameters are not JSON")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "parameters": np.array("{prior: 0.5")})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("'parameters' are not JSON",))


@case("fuse: NPZ whose parameters are a JSON list")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "parameters": np.array("[0.5]")})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("parameters",))


@case("fuse: NPZ truncated at 50%")
def _(tmp, out):
    bad = good_map(tmp, "bad")
    cut(bad, 0.5)
    return Bad(fuse(out, good_map(tmp), bad), bad, ("not a readable NPZ archive",))


@case("compare: NPZ truncated at 90%")
def _(tmp, out):
    bad = good_map(tmp, "bad")
    cut(bad, 0.9)
    return Bad(compare(out, bad, truth=good_map(tmp)), bad, ("not a readable NPZ archive",))


def rezip(path: Path, change: Callable[[str, bytes], bytes], compression=zipfile.ZIP_STORED) -> None:
    """Rewrite an NPZ, each member's bytes through ``change(name, data)``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(buf, "w", compression) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, change(info.filename, src.read(info)))
    path.write_bytes(buf.getvalue())


def first_member_data(path: Path) -> int:
    """Offset of the first member's (deflated) data in a zip file."""
    name_len, extra_len = struct.unpack("<HH", path.read_bytes()[26:30])
    return 30 + name_len + extra_len


NPZ_DAMAGE = {
    # the first deflate block's header byte: block type 3, which does not exist (zlib.error)
    "corrupt deflate stream": (
        lambda p: spoil(p, first_member_data(p), 1, b"\xff"),
        "not a readable",
        "not a readable",
    ),
    # deflated garbage that still inflates, to bytes whose CRC is not the one the zip holds
    "member that fails its CRC check": (
        lambda p: spoil(p, first_member_data(p) + 8, 16, b"\xa5"),
        "Bad CRC-32 for file 'occupancy.npy'",
        "Bad CRC-32 for file 'occupancy.npy'",
    ),
    "member holding a .npy of an unknown format version": (
        lambda p: rezip(p, lambda n, d: d[:6] + b"\x09\x00" + d[8:] if n == "occupancy.npy" else d),
        "member 'occupancy' is not a .npy array",
        "member 'occupancy' is not a .npy array",
    ),
    "member that is not .npy data": (
        lambda p: rezip(p, lambda n, d: b"plain bytes" if n == "occupancy.npy" else d),
        "member 'occupancy' is not a .npy array",
        "member 'occupancy' is not a .npy array",
    ),
    "member whose .npy header does not parse": (
        lambda p: rezip(p, lambda n, d: d.replace(b"(8, 19)", b"(8, 19 ") if n == "occupancy.npy" else d),
        "member 'occupancy' is not a .npy array",
        "member 'occupancy' is not a .npy array",
    ),
    # a bare name where the header's dict has a key: numpy's parser quotes an <ast.Name object at 0x...>
    "member whose .npy header has a bare name": (
        lambda p: rezip(p, lambda n, d: d.replace(b"'descr'", b"descr__", 1) if n == "occupancy.npy" else d),
        "is not a .npy array (malformed node or string on line 1)",
        "is not a .npy array (malformed node or string on line 1)",
    ),
    "member whose header claims a huge array": (
        lambda p: rezip(p, lambda n, d: _claim(d, b"(4000, 4800)") if n == "occupancy.npy" else d),
        "member 'occupancy' claims shape (4000, 4800)",
        "member 'occupancy' claims shape (4000, 4800)",
    ),
    "member whose header claims 10^12 cells": (
        lambda p: rezip(p, lambda n, d: _claim(d, b"(1000000, 1000000)") if n == "occupancy.npy" else d),
        "over the limit of 100,000,000 cells",
        "over the limit of 100,000,000 cells",
    ),
    "member of an unknown compression method": (lambda p: _compress_type(p, 99), "not a readable", "not a readable"),
    "encrypted member": (lambda p: _encrypted_flag(p), "not a readable", "not a readable"),
}


def _claim(member: bytes, shape: bytes) -> bytes:
    """A .npy member whose header claims ``shape``, the header's length kept (its padding used)."""
    old = b"(8, 19), }"
    at = member.index(old)
    end = at + len(old) + len(shape)
    assert member[at + len(old) : end].strip() == b"", "the header has padding to spare"
    return member[:at] + (shape + b", }").ljust(end - at) + member[end:]


def _compress_type(path: Path, method: int) -> None:
    data = bytearray(path.read_bytes())
    data[8:10] = struct.pack("<H", method)  # the first local header
    first_cd = data.find(b"PK\x01\x02")
    data[first_cd + 10 : first_cd + 12] = struct.pack("<H", method)
    path.write_bytes(bytes(data))


def _encrypted_flag(path: Path) -> None:
    data = bytearray(path.read_bytes())
    first_cd = data.find(b"PK\x01\x02")
    data[first_cd + 8] |= 1
    data[6] |= 1
    path.write_bytes(bytes(data))


for _name, (_damage, _fuse_words, _compare_words) in NPZ_DAMAGE.items():

    @case(f"fuse: NPZ, {_name}")
    def _(tmp, out, _damage=_damage, _words=_fuse_words):
        bad = good_map(tmp, "bad")
        _damage(bad)
        return Bad(fuse(out, good_map(tmp), bad), bad, (_words,))

    @case(f"compare: NPZ, {_name}")
    def _(tmp, out, _damage=_damage, _words=_compare_words):
        bad = good_map(tmp, "bad")
        _damage(bad)
        return Bad(compare(out, bad, truth=good_map(tmp)), bad, (_words,))


@case("fuse: a text file named .npz")
def _(tmp, out):
    (tmp / "notes.npz").write_text("not a map\n")
    return Bad(fuse(out, good_map(tmp), tmp / "notes.npz"), tmp / "notes.npz", ("not a readable NPZ archive",))


@case("fuse: an NPZ that is not a certgrid map")
def _(tmp, out):
    bad = npz_of(tmp / "other.npz", image=np.zeros((2, 2)))
    return Bad(fuse(out, good_map(tmp), bad), bad, ("is not a certgrid map (no 'occupancy' array)",))


@case("fuse: an NPZ of an unknown method")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "method": np.array("voodoo")})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("unknown method 'voodoo'",))


@case("fuse: an NPZ whose method is a number")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    bad = npz_of(tmp / "bad.npz", **{**a, "method": np.array([1.0, 2.0])})
    return Bad(fuse(out, good_map(tmp, "other"), bad), bad, ("method",))


@case("fuse: no such file")
def _(tmp, out):
    return Bad(fuse(out, good_map(tmp), tmp / "absent.npz"), tmp / "absent.npz", ("cannot read (No such file",))


@case("compare: YAML whose image is outside its folder")
def _(tmp, out):
    good_map(tmp)
    (tmp / "maps").mkdir()
    yml = map_yaml(tmp / "maps", "../map.pgm")
    return Bad(compare(out, yml, truth=tmp / "map.npz"), yml, ("'image' '../map.pgm' is outside the YAML's folder",))


@case("compare: YAML whose image is an absolute path")
def _(tmp, out):
    good_map(tmp)
    yml = map_yaml(tmp, str(tmp / "map.pgm"))
    return Bad(compare(out, yml, truth=tmp / "map.npz"), yml, ("must be a path relative to the YAML's folder",))


@case("compare: YAML whose image is a symlink out of its folder")
def _(tmp, out):
    good_map(tmp)
    (tmp / "maps").mkdir()
    (tmp / "maps" / "m.pgm").symlink_to(tmp / "map.pgm")
    yml = map_yaml(tmp / "maps", "m.pgm")
    return Bad(compare(out, yml, truth=tmp / "map.npz"), yml, ("is outside the YAML's folder",))


@case("compare: YAML whose image is missing")
def _(tmp, out):
    yml = map_yaml(tmp, "gone.pgm")
    return Bad(compare(out, yml, truth=good_map(tmp)), yml, ("image 'gone.pgm' not found",))


@case("compare: truth YAML whose image is missing")
def _(tmp, out):
    yml = map_yaml(tmp, "gone.pgm")
    return Bad(compare(out, good_map(tmp), truth=yml), yml, ("image 'gone.pgm' not found",))


@case("compare: PNG decompression bomb (header claims 12000 x 9000)")
def _(tmp, out):
    (tmp / "bomb.png").write_bytes(png_claiming(12000, 9000))
    yml = map_yaml(tmp, "bomb.png")
    words = ("12000 x 9000 pixels (108,000,000), over the limit of 100,000,000 cells (--max-cells",)
    return Bad(compare(out, yml, truth=good_map(tmp)), yml, words)


@case("compare: PNG decompression bomb (header claims 60000 x 60000)")
def _(tmp, out):
    (tmp / "bomb.png").write_bytes(png_claiming(60000, 60000))
    yml = map_yaml(tmp, "bomb.png")
    return Bad(compare(out, good_map(tmp), truth=yml), yml, ("decompression bomb",))


@case("compare: PGM truncated")
def _(tmp, out):
    good_map(tmp)
    cut(tmp / "map.pgm", 0.5)
    return Bad(compare(out, tmp / "map.yaml", truth=tmp / "map.npz"), tmp / "map.yaml", ("cannot decode image",))


@case("compare: image that is not an image")
def _(tmp, out):
    (tmp / "m.pgm").write_text("P5 but not really\n")
    yml = map_yaml(tmp, "m.pgm")
    return Bad(compare(out, yml, truth=good_map(tmp)), yml, ("cannot decode image 'm.pgm'",))


@case("compare: YAML that is not YAML")
def _(tmp, out):
    (tmp / "m.yaml").write_text("image: [unclosed\n")
    return Bad(compare(out, tmp / "m.yaml", truth=good_map(tmp)), tmp / "m.yaml", ("not valid YAML",))


@case("compare: YAML missing keys")
def _(tmp, out):
    (tmp / "m.yaml").write_text("image: m.pgm\n")
    return Bad(compare(out, tmp / "m.yaml", truth=good_map(tmp)), tmp / "m.yaml", ("missing keys resolution",))


@case("compare: YAML with a negative resolution")
def _(tmp, out):
    good_map(tmp)
    yml = tmp / "map.yaml"
    yml.write_text(yml.read_text().replace("resolution: 0.25", "resolution: -0.25"))
    return Bad(compare(out, yml, truth=tmp / "map.npz"), yml, ("'resolution' must be positive",))


@case("compare: YAML that runs code (a python tag)")
def _(tmp, out):
    (tmp / "m.yaml").write_text("image: !!python/object/apply:os.system ['touch UNSAFE']\n")
    return Bad(compare(out, tmp / "m.yaml", truth=good_map(tmp)), tmp / "m.yaml", ("not valid YAML",))


@case("compare: maps of different resolutions")
def _(tmp, out):
    a = map_arrays(good_map(tmp))
    coarse = npz_of(tmp / "coarse.npz", **{**a, "resolution": np.array(0.5)})
    return Bad(compare(out, coarse, truth=good_map(tmp, "truth")), coarse, ("resolution 0.5 m",))


@case("compare: a text file as the map")
def _(tmp, out):
    (tmp / "notes.txt").write_text("hello\n")
    return Bad(compare(out, tmp / "notes.txt", truth=good_map(tmp)), tmp / "notes.txt", ("not a map",))


# --- certgrid info, and usage errors (exit 2) ---------------------------------------------------


@case("info: truncated MCAP")
def _(tmp, out):
    log, _ = write_log("mcap-zstd", tmp)
    cut(log, 0.5)
    return Bad(["info", log], log, ("truncated or corrupt MCAP",))


@case("info: text in a CSV range column")
def _(tmp, out):
    log = write_csv(tmp, csv_rows()[:3] + ["1,,,,s0,far"])
    return Bad(["info", log, "--json"], log, ("line 4: column 'range': 'far' is not a number",))


@case("info: bad config")
def _(tmp, out):
    log = write_csv(tmp, csv_rows())
    (tmp / "run.toml").write_text("[sensors.s0]\nhalf_angle_deg = 120\n")
    return Bad(["info", log], tmp / "run.toml", ("line 2: 'sensors.s0.half_angle_deg' = 120.0 must be above 0",))


@case("info: corrupt ROS 1 bag chunk")
def _(tmp, out):
    log, _ = write_log("bag1-bz2", tmp)
    spoil(log, 4096 + 500, 40, b"\x00")
    return Bad(["info", log], log, ("corrupt bag data",))


@case("info on a log that does not exist (bad input, as for build)")
def _(tmp, out):
    return Bad(["info", tmp / "absent.mcap"], tmp / "absent.mcap", ("no such file or folder",))


@case("usage: build with a folder as the config")
def _(tmp, out):
    log = write_csv(tmp, csv_rows())
    (tmp / "cfg").mkdir()
    return Bad(build(log, out, "-c", tmp / "cfg"), tmp / "cfg", ("is a directory",), code=2)


@case("usage: fuse of a folder")
def _(tmp, out):
    (tmp / "maps").mkdir()
    return Bad(fuse(out, tmp / "maps"), tmp / "maps", ("is a directory",), code=2)


# --- cases that are not errors: what certgrid does, and that it says so -------------------------


def built(tmp: Path, log, *extra) -> dict:
    """``certgrid build`` of ``log`` (exit 0, no warning): its JSON report, and its map as ``report["npz"]``."""
    out = tmp / "built"
    result = invoke(build(log, out, "-q", *extra))
    assert result.exit_code == 0 and not result.warnings, (result.output, result.warnings)
    stem = out / Path(str(log)).name.split(".")[0]
    report = json.loads(Path(f"{stem}.json").read_text())
    report["npz"] = Path(f"{stem}.npz").read_bytes()
    shutil.rmtree(out)
    return report


def described(log, *extra) -> dict:
    """``certgrid info --json`` of ``log``."""
    result = invoke(["info", log, "--json", *extra])
    assert result.exit_code == 0 and not result.warnings, (result.output, result.warnings)
    return json.loads(result.stdout)


def _rows_with(*more, drop: int | None = None) -> list[str]:
    rows = csv_rows()
    if drop is not None:
        del rows[drop]
    return rows + list(more)


def _sonar_jump_records():
    """The ROS 2 recording with sonar0's fourth message stamped a second back."""
    recs, n = rr.recording(rr.ROS2), 0
    for i, (topic, msgtype, ns, msg) in enumerate(recs):
        if topic == "/sonar" and msg.header.frame_id == "sonar0":
            n += 1
            if n == 4:
                recs[i] = (topic, msgtype, ns, rr.range_msg(rr.ROS2, rr.sonar_time(3) - 1.0, "sonar0", 1.0))
    return recs


def fine_csv_duplicate_rows(tmp):
    rows = csv_rows()
    log = write_csv(tmp, rows + [rows[4]])  # a reading row twice: both integrated
    r = built(tmp, log)["readings"]
    assert r == {"total": 21, "used": 20, "discarded": {"outside pose span": 1}}


def fine_csv_duplicate_pose_times(tmp):
    log = write_csv(tmp, csv_rows() + ["2.00,0.50,0.10,0.000,,"])  # two poses at t = 2: a step
    assert built(tmp, log)["readings"]["used"] == 19
    assert described(log)["poses"] == 21


def fine_csv_unsorted_times_are_sorted(tmp):
    rows = csv_rows()
    (tmp / "sorted").mkdir()
    same = built(tmp, write_csv(tmp / "sorted", rows))["npz"]
    rows[10:20] = rows[15:20] + rows[10:15]  # a clock that jumps back
    log = write_csv(tmp, rows)
    assert built(tmp, log)["npz"] == same  # the same map, byte for byte
    assert described(log)["reordered"] == 3
    assert "reordered: 3 readings after a clock jump back" in invoke(["info", log]).stdout


def fine_csv_clock_jumps_dropped(tmp):
    from certgrid.readers import ReadOptions, open_log

    rows = csv_rows()
    rows[10:20] = rows[15:20] + rows[10:15]
    log = open_log(str(write_csv(tmp, rows)), ReadOptions(extra={"clock_jumps": "drop"}))
    assert log.skipped == {"clock jumped backwards (clock_jumps='drop')": 3} and log.reordered == 0
    assert log.reading_count == sum(len(c) for c in log.chunks()) == 17


def fine_csv_infinite_range_is_no_return(tmp):
    log = write_csv(tmp, _rows_with(drop=2) + ["0.25,,,,s0,inf"])
    assert built(tmp, log)["readings"]["discarded"]["no return (at or beyond max range)"] == 1


def fine_csv_range_beyond_max_range(tmp):
    log = write_csv(tmp, _rows_with(drop=2) + ["0.25,,,,s0,1e300"])  # beyond float32 too: inf
    assert built(tmp, log)["readings"]["discarded"]["no return (at or beyond max range)"] == 1


def fine_csv_readings_outside_the_pose_span(tmp):
    log = write_csv(tmp, csv_rows() + ["-5,,,,s0,1", "50,,,,s0,1"])
    assert built(tmp, log)["readings"]["discarded"] == {"outside pose span": 3}


def fine_csv_single_pose(tmp):
    log = write_csv(tmp, [HEADER, "1,0,0,0,,", "1,,,,s0,1.5", "1,,,,s0,2.5"])
    assert built(tmp, log)["readings"] == {"total": 2, "used": 2, "discarded": {}}


def fine_csv_byte_order_mark_crlf_and_extra_columns(tmp):
    (tmp / "plain").mkdir()
    same = built(tmp, write_csv(tmp / "plain", csv_rows()))["npz"]
    rows = ["time,x,y,yaw,sensor,range,comment"] + [r + ",hello" for r in csv_rows()[1:]]
    text = "\ufeff" + "\r\n".join(rows) + "\r\n"  # Excel's CSV: a byte-order mark, CRLF
    log = tmp / "run.csv"
    log.write_bytes(text.encode())
    (tmp / "run.toml").write_text(SONAR_TOML)
    assert built(tmp, log)["npz"] == same


def fine_csv_topics_and_window_are_counted(tmp):
    log = write_csv(tmp, csv_rows() + ["3.1,,,,s1,1"])
    doc = described(log, "--topics", "s0")
    assert doc["skipped"]["not selected (topics)"] == 1  # the JSON holds the library's words
    from certgrid.readers import ReadOptions, open_log

    opened = open_log(str(log), ReadOptions(start=2.0, end=4.0))
    assert opened.skipped == {"outside the start/end window": 16} and opened.reading_count == 5


def fine_carmen_unknown_keywords_and_garbage_lines(tmp):
    lines = rr.carmen_lines()
    lines[6:6] = ["NEFF 0.5 100.0 host 100.0", "TRUEPOS 0 0 0 100.0 host 100.0", "\x8f\x90 garbage"]
    log = write_carmen(tmp, lines=lines)
    assert built(tmp, log)["readings"]["used"] > 0
    skipped = described(log)["skipped"]
    assert skipped["NEFF lines (not used)"] == 1 and skipped["TRUEPOS lines (not used)"] == 1
    assert sum(n for why, n in skipped.items() if why.startswith("unknown line type \ufffd")) == 1


def fine_carmen_nan_ranges_are_dropped_and_counted(tmp):
    log = write_carmen(tmp)  # the recording's scan 2 has a NaN beam
    assert described(log)["skipped"]["NaN range"] == 1


def fine_carmen_clock_jump_is_sorted(tmp):
    lines = rr.carmen_lines()
    sonar = [i for i, line in enumerate(lines) if line.startswith("SONAR")][3]
    parts = lines[sonar].split()
    parts[-3] = repr(float(parts[-3]) - 1.0)
    lines[sonar] = " ".join(parts)
    log = write_carmen(tmp, lines=lines)
    assert described(log)["reordered"] == 2  # both sonars of the line
    assert built(tmp, log)["readings"]["used"] > 0


def fine_mcap_nan_range_is_dropped_and_counted(tmp):
    log, _ = write_log("mcap-zstd", tmp)
    assert described(log)["skipped"]["NaN range"] == 1
    assert built(tmp, log)["readings"]["total"] == 41


def fine_mcap_unselected_topics_certgrid_cannot_read(tmp):
    log = rr.write_mcap(tmp / "run.mcap", _with_chatter(rr.ROS2))
    doc = described(log)
    chatter = next(t for t in doc["topics"] if t["topic"] == "/chatter")
    assert chatter["used_as"] == "skipped" and "std_msgs/String" in chatter["why"]
    assert doc["skipped"]["messages of unused or undecodable types"] == 1
    assert built(tmp, log)["readings"]["total"] == 41


def fine_mcap_sonar_clock_jump_is_sorted(tmp):
    log = rr.write_mcap(tmp / "run.mcap", _sonar_jump_records())
    assert described(log)["reordered"] == 1
    assert built(tmp, log)["readings"]["total"] == 41


def fine_mcap_pose_with_nan_is_dropped_and_counted(tmp):
    recs = rr.recording(rr.ROS2)
    i = next(i for i, r in enumerate(recs) if r[0] == "/odom")
    topic, msgtype, ns, _ = recs[i]
    recs[i] = (topic, msgtype, ns, rr.odometry_msg(rr.ROS2, rr.scan_time(0), math.nan, 0.0, 0.0))
    log = rr.write_mcap(tmp / "run.mcap", recs)
    doc = described(log)
    assert doc["skipped"]["poses or transforms with a NaN, infinite or far-off value"] == 1 and doc["poses"] == 5
    assert built(tmp, log)["readings"]["used"] > 0


def fine_mcap_scan_with_nan_angle_increment(tmp):
    recs = rr.recording(rr.ROS2)
    i = next(i for i, r in enumerate(recs) if r[0] == "/scan")
    topic, msgtype, ns, _ = recs[i]
    recs[i] = (
        topic,
        msgtype,
        ns,
        rr.scan_msg(rr.ROS2, rr.scan_time(0), "base_link", rr.scan_ranges(0), angle_inc=math.nan),
    )
    log = rr.write_mcap(tmp / "run.mcap", recs)
    assert described(log)["skipped"]["beam angle or time not finite"] == 5  # 0 x NaN is NaN too
    assert built(tmp, log)["readings"]["used"] > 0


FINE: dict[str, Callable[[Path], None]] = {
    name[len("fine_") :].replace("_", " "): fn for name, fn in dict(globals()).items() if name.startswith("fine_")
}


# ---------------------------------------------------------------------------------------------
# Running the corpus


def quiet_like_python() -> None:
    """Warnings as the ``certgrid`` command shows them on stderr: every one, except the
    categories Python hides by default (deprecations, imports, unclosed resources)."""
    warnings.simplefilter("always")
    for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
        warnings.filterwarnings("ignore", category=category)


def invoke(args, stdin=None):
    """Run the command line; the warnings it raised (which it would print on stderr) on the result."""
    with warnings.catch_warnings(record=True) as caught:
        quiet_like_python()
        result = CliRunner().invoke(cli, [str(a) for a in args], input=stdin, catch_exceptions=True)
    result.warnings = [f"{w.category.__name__}: {w.message}" for w in caught]
    return result


def check(bad: Bad, result, out: Path) -> list[str]:
    """What is wrong with ``result`` for ``bad`` (empty: the case passes)."""
    problems = []
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        problems.append(f"raised {type(result.exception).__name__}: {result.exception}")
    if result.exit_code != bad.code:
        problems.append(f"exit code {result.exit_code}, not {bad.code}")
    lines = result.stderr.splitlines()
    if "Traceback" in result.output + result.stderr:
        problems.append("a traceback was printed")
    if result.warnings:
        problems.append(f"warnings printed on stderr: {result.warnings}")
    if bad.code == 1:
        if len(lines) != 1 or not lines[0].startswith("certgrid: "):
            problems.append(f"stderr is not one 'certgrid: ' line: {result.stderr!r}")
        message = "\n".join(lines)
    else:  # click's usage error: the usage, a hint, then one "Error: " line
        message = lines[-1] if lines else ""
        if not message.startswith("Error: "):
            problems.append(f"the last line of stderr is not click's 'Error: ' line: {result.stderr!r}")
    if str(bad.file) not in message:
        problems.append(f"the message does not name {bad.file}: {message!r}")
    for words in bad.expect:  # a tuple: one of these
        if not any(w in message for w in ((words,) if isinstance(words, str) else words)):
            problems.append(f"the message lacks {words!r}: {message!r}")
    if files_in(out):
        problems.append(f"output left behind: {files_in(out)}")
    return problems


def run_case(name: str, tmp: Path):
    out = tmp / "out"
    out.mkdir()
    bad = CASES[name](tmp, out)
    return bad, invoke(bad.args, bad.stdin), out


@pytest.mark.parametrize("name", list(CASES))
def test_corpus(tmp_path, name):
    bad, result, out = run_case(name, tmp_path)
    assert check(bad, result, out) == []
    assert not (tmp_path / "UNPICKLED").exists() and not (tmp_path / "UNSAFE").exists()


def test_every_error_names_its_input_file(tmp_path):
    """Every error message names the input file.  All cases at once, so a failure lists
    every message that does not."""
    unnamed = []
    for k, name in enumerate(CASES):
        tmp = tmp_path / str(k)
        tmp.mkdir()
        bad, result, _out = run_case(name, tmp)
        message = result.stderr.strip().splitlines()[-1:] or [""]
        if str(bad.file) not in message[0]:
            unnamed.append(f"{name}: {message[0]!r}")
    assert unnamed == []


@pytest.mark.parametrize("name", list(FINE))
def test_not_an_error(tmp_path, name):
    FINE[name](tmp_path)


def test_corpus_size():
    """docs/bad-input.md quotes this number; a new case should raise it, never lower it."""
    assert len(CASES) >= 219 and len(FINE) >= 18, (len(CASES), len(FINE))

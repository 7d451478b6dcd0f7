"""Foxglove schemas in MCAP (protobuf and JSON): a robot scanning a square room at known poses.

The files are written with the real writers: ``mcap_protobuf.writer.Writer`` with
``foxglove_schemas_protobuf``'s messages, and ``mcap.writer.Writer`` with JSON messages under
JSON schemas of Foxglove's shape.  The room's walls lie on cell centres of the maps built here,
so a pose, mount or bearing off by a cell or by one degree moves them to other cells.
"""

from __future__ import annotations

import base64
import json
import math
import struct

import numpy as np
import pytest
from click.testing import CliRunner
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from google.protobuf.json_format import MessageToDict
from limited import assert_refused, run_child
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema
from mcap_protobuf.writer import Writer as ProtobufWriter

from certgrid import build_map
from certgrid.cli.main import cli
from certgrid.readers import InputError, ReadOptions, open_log
from certgrid.readers.foxglove import scan_angles
from certgrid.readers.mcaplog import McapSource
from certgrid.readers.rosdecode import decode_readings

#: The room: walls on x = +-HALF and y = +-HALF, cell centres of RESOLUTION cells from 0.
HALF = 2.525
RESOLUTION = 0.05
BEAMS = 181
START, END = -math.pi + 0.1, math.pi - 0.1
#: The laser's mount on the robot's base (tf_static base_link -> laser).
MOUNT = (0.2, -0.1, 0.3)
#: Where odom lies in map (one FrameTransform) and the robot's poses in odom, one a scan.
ODOM = (0.3, -0.2, 0.25)
POSES = [(0.0, 0.0, 0.0), (0.4, 0.1, 0.5), (0.1, -0.5, 1.7), (-0.6, 0.3, -2.2), (-0.2, 0.6, 3.0), (0.5, 0.5, -0.8)]
TOML = f"[grid]\nresolution = {RESOLUTION}\n[robot]\nmin_translation = 0.0\nmin_rotation_deg = 0.0\n"
LASER_TOML = TOML + "[sensors.laser]\nmin_range = 0.05\nmax_range = 8.0\n"


def compose(a, b):
    """SE(2) ``a`` then ``b``."""
    x, y, t = a
    return x + math.cos(t) * b[0] - math.sin(t) * b[1], y + math.sin(t) * b[0] + math.cos(t) * b[1], t + b[2]


def wall_range(x: float, y: float, angle: float) -> float:
    """Distance from (x, y) along ``angle`` to the room's walls."""
    c, s = math.cos(angle), math.sin(angle)
    hits = [(math.copysign(HALF, c) - x) / c if abs(c) > 1e-12 else math.inf]
    hits.append((math.copysign(HALF, s) - y) / s if abs(s) > 1e-12 else math.inf)
    return min(hits)


def map_pose(k: int):
    return compose(ODOM, POSES[k])


def laser_pose(k: int):
    return compose(map_pose(k), MOUNT)


def bearings() -> np.ndarray:
    return np.linspace(START, END, BEAMS)


def scan_ranges(k: int, turn: float = 0.0) -> list[float]:
    """The ranges the laser of pose ``k`` sees, for beams ``turn`` rad from its own axis."""
    x, y, t = laser_pose(k)
    return [wall_range(x, y, t + turn + b) for b in bearings()]


def stamp(k: int) -> float:
    return 10.0 + 0.5 * k


def ns(t: float) -> int:
    return int(round(t * 1e9))


# ---------------------------------------------------------------------------------------------
# Messages as plain dicts of Foxglove's fields (JSON), and as protobuf messages from them


def time_of(t: float) -> dict:
    return {"sec": int(t), "nsec": int(round((t - int(t)) * 1e9))}


def quaternion(yaw: float, roll: float = 0.0) -> dict:
    """Yaw about z after ``roll`` about x."""
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    return {"x": cy * sr, "y": sy * sr, "z": sy * cr, "w": cy * cr}


def pose_of(x: float, y: float, yaw: float, roll: float = 0.0) -> dict:
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": quaternion(yaw, roll)}


def transform(t: float, parent: str, child: str, x: float, y: float, yaw: float) -> dict:
    return {
        "timestamp": time_of(t),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": x, "y": y, "z": 0.0},
        "rotation": quaternion(yaw),
    }


def scan(k: int, frame: str = "laser", pose=None, ranges=None) -> dict:
    return {
        "timestamp": time_of(stamp(k)),
        "frame_id": frame,
        "pose": pose or pose_of(0.0, 0.0, 0.0),
        "start_angle": START,
        "end_angle": END,
        "ranges": scan_ranges(k) if ranges is None else ranges,
        "intensities": [],
    }


def cloud(k: int, pose=(0.0, 0.0, 0.0), float64: bool = False) -> dict:
    """The scan's wall points as a PointCloud of 16-byte (or 32-byte) points ``x, y, z, intensity``,
    placed by ``pose`` (x, y, yaw) in the laser's frame."""
    px, py, pt = pose
    fmt, size, kind = ("<dddd", 8, 8) if float64 else ("<ffff", 4, 7)
    data = b""
    for r, b in zip(scan_ranges(k), bearings()):
        lx, ly = r * math.cos(b) - px, r * math.sin(b) - py  # in the laser frame, less the cloud's origin
        cx, cy = math.cos(pt) * lx + math.sin(pt) * ly, -math.sin(pt) * lx + math.cos(pt) * ly
        data += struct.pack(fmt, cx, cy, 0.1, 1.0)
    fields = [{"name": n, "offset": size * i, "type": kind} for i, n in enumerate(("x", "y", "z", "intensity"))]
    return {
        "timestamp": time_of(stamp(k)),
        "frame_id": "laser",
        "pose": pose_of(*pose),
        "point_stride": 4 * size,
        "fields": fields,
        "data": data,
    }


PROTOBUF = {
    "foxglove.LaserScan": LaserScan,
    "foxglove.PointCloud": PointCloud,
    "foxglove.FrameTransform": FrameTransform,
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.PoseInFrame": PoseInFrame,
    "foxglove.PosesInFrame": PosesInFrame,
    "foxglove.Odometry": Odometry,
}


def protobuf_message(schema: str, fields: dict):
    """The protobuf message of Foxglove's ``schema`` with ``fields`` (times as seconds, nanos)."""

    def convert(value):
        if isinstance(value, dict):
            if set(value) == {"sec", "nsec"}:
                return {"seconds": value["sec"], "nanos": value["nsec"]}
            return {k: convert(v) for k, v in value.items()}
        if isinstance(value, list):
            return [convert(v) for v in value]
        return value

    message = PROTOBUF[schema]()
    _fill(message, convert(fields))
    return message


def _fill(message, fields: dict) -> None:
    for name, value in fields.items():
        if isinstance(value, dict):
            _fill(getattr(message, name), value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for item in value:
                _fill(getattr(message, name).add(), item)
        elif isinstance(value, list):
            getattr(message, name).extend(value)
        else:
            setattr(message, name, value)


def json_schema(schema: str) -> bytes:
    """A JSON schema of Foxglove's shape (title, object of the message's properties) for ``schema``."""
    props = MessageToDict(
        PROTOBUF[schema](), always_print_fields_with_no_presence=True, preserving_proto_field_name=True
    )
    return json.dumps({"title": schema, "type": "object", "properties": {k: {} for k in props}}).encode()


def json_bytes(fields: dict) -> bytes:
    return json.dumps(
        {k: base64.b64encode(v).decode() if isinstance(v, bytes) else v for k, v in fields.items()}
    ).encode()


def write(path, records, encoding: str = "protobuf"):
    """An MCAP file of ``records`` ``(topic, schema, log time s, fields)`` in ``encoding``; its path as str.
    ``fields`` given as bytes are the message as written (a damaged one)."""
    if encoding == "protobuf" and not any(isinstance(r[3], bytes) for r in records):
        with open(path, "wb") as f, ProtobufWriter(f) as w:
            for topic, schema, t, fields in records:
                w.write_message(topic, protobuf_message(schema, fields), log_time=ns(t), publish_time=ns(t))
        return str(path)
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        channels = {}
        for topic, schema, t, fields in records:
            if topic not in channels:
                if encoding == "protobuf":
                    sid = register_schema(w, PROTOBUF[schema])
                else:
                    sid = w.register_schema(schema, "jsonschema", json_schema(schema))
                channels[topic] = w.register_channel(topic, encoding, sid)
            if isinstance(fields, bytes):
                data = fields
            elif encoding == "protobuf":
                data = protobuf_message(schema, fields).SerializeToString()
            else:
                data = json_bytes(fields)
            w.add_message(channels[topic], log_time=ns(t), publish_time=ns(t), data=data)
        w.finish()
    return str(path)


def mount_records() -> list:
    x, y, yaw = MOUNT
    return [
        (
            "/tf_static",
            "foxglove.FrameTransforms",
            1.0,
            {"transforms": [transform(1.0, "base_link", "laser", x, y, yaw)]},
        )
    ]


def tf_records(single: bool = False) -> list:
    """Poses as FrameTransforms on /tf: map -> odom once, odom -> base_link at every scan (or one
    FrameTransform a message with ``single``)."""
    out = []
    for k, (x, y, yaw) in enumerate(POSES):
        links = [transform(stamp(k), "odom", "base_link", x, y, yaw)]
        if k == 0:
            links.append(transform(stamp(k), "map", "odom", *ODOM))
        if single:
            out += [("/tf", "foxglove.FrameTransform", stamp(k), link) for link in links]
        else:
            out.append(("/tf", "foxglove.FrameTransforms", stamp(k), {"transforms": links}))
    return out


def pose_records(kind: str = "foxglove.PoseInFrame") -> list:
    """Poses in map on /pose as PoseInFrame, PosesInFrame of one pose or Odometry of base_link."""
    out = []
    for k in range(len(POSES)):
        fields = {"timestamp": time_of(stamp(k)), "frame_id": "map"}
        pose = pose_of(*map_pose(k))
        if kind == "foxglove.PosesInFrame":
            fields["poses"] = [pose]
        elif kind == "foxglove.Odometry":
            fields.update(body_frame_id="base_link", pose=pose, linear_velocity={"x": 0.5, "y": 0.0, "z": 0.0})
        else:
            fields["pose"] = pose
        out.append(("/pose", kind, stamp(k), fields))
    return out


def scan_records(**kw) -> list:
    return [("/scan", "foxglove.LaserScan", stamp(k) + 0.001, scan(k, **kw)) for k in range(len(POSES))]


def cloud_records(**kw) -> list:
    return [("/points", "foxglove.PointCloud", stamp(k) + 0.001, cloud(k, **kw)) for k in range(len(POSES))]


def sorted_records(*groups) -> list:
    return sorted((r for g in groups for r in g), key=lambda r: r[2])


# ---------------------------------------------------------------------------------------------
# Checks


def readings(log) -> dict:
    chunks = list(log.chunks())
    return {f: np.concatenate([getattr(c, f) for c in chunks]) for f in ("time", "sensor", "range", "bearing")}


def endpoints(log) -> np.ndarray:
    """(n, 2) world points of the log's finite readings: pose at the reading's time, the sensor's
    mount as the log gives it, range along bearing."""
    r = readings(log)
    px, py, pyaw, inside = log.poses.at(r["time"])
    assert inside.all()
    out = []
    for i, s in enumerate(log.sensors):
        mine = (r["sensor"] == i) & np.isfinite(r["range"])
        sx = px[mine] + np.cos(pyaw[mine]) * s.x - np.sin(pyaw[mine]) * s.y
        sy = py[mine] + np.sin(pyaw[mine]) * s.x + np.cos(pyaw[mine]) * s.y
        a = pyaw[mine] + s.yaw + r["bearing"][mine].astype(np.float64)
        rng = r["range"][mine].astype(np.float64)
        out.append(np.stack([sx + rng * np.cos(a), sy + rng * np.sin(a)], axis=1))
    return np.concatenate(out)


def assert_on_walls(points: np.ndarray, tol: float = 1e-4) -> None:
    """Every point lies on a wall of the room (float32 ranges: ~1e-6 m)."""
    off = np.minimum(np.abs(np.abs(points[:, 0]) - HALF), np.abs(np.abs(points[:, 1]) - HALF))
    assert len(points) and off.max() < tol, off.max()


def wall_cells(result) -> tuple[np.ndarray, np.ndarray]:
    """Occupied cells (occupancy over 0.5) and where the walls' cells are, as boolean masks."""
    g = result.grid
    cx = g.origin_x + (np.arange(g.width) + 0.5) * g.resolution
    cy = g.origin_y + (np.arange(g.height) + 0.5) * g.resolution
    x, y = np.meshgrid(cx, cy)
    half = g.resolution / 2
    inside = (np.abs(x) <= HALF + half) & (np.abs(y) <= HALF + half)
    wall = inside & ((np.abs(np.abs(x) - HALF) < half) | (np.abs(np.abs(y) - HALF) < half))
    return result.occupancy > 0.5, wall


def assert_walls_in_cells(path, config: str, tmp_path, **settings) -> None:
    """The map of ``path``: every occupied cell a wall cell, and most wall cells occupied."""
    toml = tmp_path / "room.toml"
    toml.write_text(config)
    result = build_map(path, config_path=str(toml), **settings)
    occupied, wall = wall_cells(result)
    assert occupied.any()
    assert not (occupied & ~wall).any(), "occupied cells off the walls"
    assert (occupied & wall).sum() > 0.5 * wall.sum()


# ---------------------------------------------------------------------------------------------
# Tests


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
@pytest.mark.parametrize("single", [False, True])
def test_scans_with_poses_from_frame_transforms(tmp_path, encoding, single):
    path = write(tmp_path / "room.mcap", sorted_records(mount_records(), tf_records(single), scan_records()), encoding)
    log = open_log(path)
    assert log.pose_source == "/tf (map -> odom -> base_link)" and log.frame == "map"
    np.testing.assert_allclose(
        np.stack([log.poses.x, log.poses.y]), np.array([map_pose(k)[:2] for k in range(len(POSES))]).T, atol=1e-12
    )
    (laser,) = log.sensors
    assert (laser.name, laser.kind, laser.x, laser.y) == ("laser", "laser", pytest.approx(0.2), pytest.approx(-0.1))
    assert laser.yaw == pytest.approx(0.3) and laser.max_range is None  # a Foxglove scan has no range limits
    assert laser.source["x"] == "tf_static base_link -> laser"
    by = {t["topic"]: t for t in log.topics}
    kind = "foxglove.FrameTransform" if single else "foxglove.FrameTransforms"
    assert by["/scan"] == {
        "topic": "/scan",
        "type": "foxglove.LaserScan",
        "count": 6,
        "used_as": "readings",
        "readings": 6 * BEAMS,
    }
    assert by["/tf"]["type"] == kind and by["/tf"]["used_as"] == "poses" and by["/tf_static"]["used_as"] == "mounts"
    assert_on_walls(endpoints(log))
    assert_walls_in_cells(path, LASER_TOML, tmp_path)


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
@pytest.mark.parametrize("kind", ["foxglove.PoseInFrame", "foxglove.PosesInFrame", "foxglove.Odometry"])
def test_scans_with_poses_in_frame(tmp_path, encoding, kind):
    path = write(tmp_path / "pose.mcap", sorted_records(mount_records(), pose_records(kind), scan_records()), encoding)
    log = open_log(path)
    assert log.pose_source == f"/pose ({kind})" and log.frame == "map"
    np.testing.assert_allclose(
        log.poses.yaw, [math.remainder(map_pose(k)[2], math.tau) for k in range(len(POSES))], atol=1e-12
    )
    assert_on_walls(endpoints(log))
    assert_walls_in_cells(path, LASER_TOML, tmp_path)


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
@pytest.mark.parametrize("float64", [False, True])
def test_point_clouds_placed_by_their_pose(tmp_path, encoding, float64):
    records = sorted_records(mount_records(), tf_records(), cloud_records(pose=(0.15, -0.05, 0.6), float64=float64))
    path = write(tmp_path / "cloud.mcap", records, encoding)
    log = open_log(path)
    (points,) = log.sensors
    assert points.kind == "points" and {t["topic"]: t["type"] for t in log.topics}["/points"] == "foxglove.PointCloud"
    assert_on_walls(endpoints(log))
    assert_walls_in_cells(path, TOML + "[sensors.laser]\nmax_range = 8.0\nsigma = 0.01\n", tmp_path)


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_scan_pose_turns_the_bearings(tmp_path, encoding):
    turned = scan_records(pose=pose_of(0.0, 0.0, 0.4))  # beams measured 0.4 rad off the laser frame's axis
    for _t, _s, _time, fields in turned:
        k = int(round((fields["timestamp"]["sec"] + fields["timestamp"]["nsec"] / 1e9 - 10.0) / 0.5))
        fields["ranges"] = scan_ranges(k, turn=0.4)
    path = write(tmp_path / "turned.mcap", sorted_records(mount_records(), tf_records(), turned), encoding)
    assert_on_walls(endpoints(open_log(path)))
    assert_walls_in_cells(path, LASER_TOML, tmp_path)


def test_one_degree_off_misses_the_walls(tmp_path):
    """The checks above see a 1-degree turn and a one-cell shift."""
    off = scan_records(pose=pose_of(0.0, 0.0, math.radians(1.0)))
    path = write(tmp_path / "off.mcap", sorted_records(mount_records(), tf_records(), off))
    with pytest.raises(AssertionError):
        assert_on_walls(endpoints(open_log(path)))
    with pytest.raises(AssertionError, match="off the walls"):
        assert_walls_in_cells(path, LASER_TOML, tmp_path)
    good = write(tmp_path / "good.mcap", sorted_records(mount_records(), tf_records(), scan_records()))
    shifted = LASER_TOML + f"x = {0.2 + RESOLUTION}\ny = -0.1\nyaw_deg = {math.degrees(0.3)}\n"  # one cell along x
    with pytest.raises(AssertionError, match="off the walls"):
        assert_walls_in_cells(good, shifted, tmp_path)


def test_scan_angles_of_a_scanner_upside_down():
    def q(yaw, roll=0.0):
        return tuple(quaternion(yaw, roll)[c] for c in "xyzw")

    assert scan_angles(-1.0, 1.0, 5, (0.0, 0.0, 0.0, 1.0)) == (-1.0, 0.5)
    assert scan_angles(-1.0, 1.0, 5, (0.0, 0.0, 0.0, 0.0)) == (-1.0, 0.5)  # protobuf's absent rotation
    a, step = scan_angles(-1.0, 1.0, 5, q(0.3, roll=math.pi))
    assert a == pytest.approx(1.3) and step == pytest.approx(-0.5)  # mirrored, then turned
    a, step = scan_angles(-1.0, 1.0, 5, q(0.3))
    assert a == pytest.approx(-0.7) and step == pytest.approx(0.5)
    assert scan_angles(0.5, 0.5, 1, (0.0, 0.0, 0.0, 1.0)) == (0.5, 0.0)


def test_protobuf_decoder_only_imported_for_protobuf(tmp_path):
    import subprocess
    import sys

    path = write(tmp_path / "j.mcap", sorted_records(mount_records(), tf_records(), scan_records()), "json")
    code = (
        f"import sys; from certgrid.readers import open_log; open_log({path!r}); print('mcap_protobuf' in sys.modules)"
    )
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
        == "False"
    )


def test_other_foxglove_schemas_are_listed_and_skipped(tmp_path):
    from foxglove_schemas_protobuf.Log_pb2 import Log

    path = tmp_path / "log.mcap"
    with open(path, "wb") as f, ProtobufWriter(f) as w:
        w.write_message("/log", Log(message="hello"), log_time=1, publish_time=1)
    log = open_log(str(path))
    assert log.topics == [
        {
            "topic": "/log",
            "type": "foxglove.Log",
            "count": 1,
            "used_as": "skipped",
            "why": "foxglove.Log is not a message type certgrid reads",
        }
    ]


def test_scan_moved_from_its_frame_is_refused(tmp_path):
    moved = scan_records(pose=pose_of(0.1, 0.0, 0.0))
    path = write(tmp_path / "moved.mcap", sorted_records(mount_records(), tf_records(), moved))
    with pytest.raises(
        InputError, match=r"moved\.mcap: topic /scan: .*foxglove\.LaserScan.*0\.1 m from frame 'laser'.*FrameTransform"
    ):
        list(open_log(path).chunks())


def one_line_error(args) -> str:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    return lines[0]


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
@pytest.mark.parametrize("command", ["info", "build"])
def test_undecodable_message_is_one_line(tmp_path, encoding, command):
    records = sorted_records(mount_records(), tf_records(), scan_records())
    k = next(i for i, r in enumerate(records) if r[0] == "/scan")
    records[k] = records[k][:3] + (b"\xff\xff\xff\x7f" if encoding == "protobuf" else b'{"ranges": [1.0,',)
    path = write(tmp_path / "bad.mcap", records, encoding)
    (tmp_path / "bad.toml").write_text(LASER_TOML)
    line = one_line_error([command, path] + (["-o", str(tmp_path / "out")] if command == "build" else []))
    problem = "Error parsing message" if encoding == "protobuf" else "not JSON"
    assert line.startswith(f"certgrid: {path}: topic /scan: cannot decode foxglove.LaserScan at log time 10.001000 s")
    assert problem in line and "sensor_msgs" not in line
    assert not (tmp_path / "out").exists()


def test_a_json_field_of_the_wrong_kind_is_one_line(tmp_path):
    """(Protobuf has no such case: a field of another wire type is an unknown field.)"""
    bad = {
        "timestamp": time_of(1.0),
        "parent_frame_id": "odom",
        "child_frame_id": "base_link",
        "translation": {"x": "one"},
    }
    records = sorted_records(mount_records(), scan_records()) + [("/tf", "foxglove.FrameTransform", 20.0, bad)]
    path = write(tmp_path / "kind.mcap", records, "json")
    line = one_line_error(["info", path])
    assert f"{path}: topic /tf: cannot decode foxglove.FrameTransform at log time 20.000000 s" in line
    assert "x is str, not a number" in line


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_batch_decoder_agrees_with_one_by_one(tmp_path, encoding):
    flipped = scan_records(pose=pose_of(0.0, 0.0, 0.2, roll=math.pi))
    flipped[3][3]["ranges"][5] = math.nan
    path = write(tmp_path / "f.mcap", sorted_records(tf_records(), flipped), encoding)
    source = McapSource(path)
    (topic,) = [t for t in source.topics if t.name == "/scan"]
    ((block,),) = [[b for b in group if b.topic is topic] for group in source.blocks([topic])]
    fast = decode_readings(path, topic, block.packed, block.log_ns)
    slow = decode_readings(path, topic, block.packed, block.log_ns, bulk=False)
    for f in ("time", "range", "bearing", "offset"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(slow, f), err_msg=f)
    assert fast.dropped == slow.dropped == {"NaN range": 1}
    turned = fast.bearing[:BEAMS].astype(np.float64) - (0.2 - bearings())  # mirrored, then turned
    np.testing.assert_allclose(np.remainder(turned + math.pi, math.tau) - math.pi, 0.0, atol=1e-6)


def test_json_nulls_are_nan_ranges(tmp_path):
    ranges = scan_ranges(0)
    ranges[:3] = [None, None, None]  # JSON writers write NaN and infinity as null
    path = write(
        tmp_path / "n.mcap",
        sorted_records(mount_records(), tf_records(), [scan_records()[0][:3] + (scan(0, ranges=ranges),)]),
        "json",
    )
    log = open_log(path)
    assert log.skipped == {"NaN range": 3} and log.reading_count == BEAMS - 3


def test_unusable_schemas_are_listed_and_refused_when_selected(tmp_path):
    path = tmp_path / "schemas.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        broken = w.register_schema("foxglove.LaserScan", "protobuf", b"\xff\xff not descriptors")
        mismatch = w.register_schema("foxglove.PoseInFrame", "jsonschema", json_schema("foxglove.PoseInFrame"))
        huge = w.register_schema("foxglove.PointCloud", "protobuf", b"\x0a\x00" * (1 << 20))
        w.add_message(w.register_channel("/scan", "protobuf", broken), log_time=1, publish_time=1, data=b"")
        w.add_message(w.register_channel("/pose", "protobuf", mismatch), log_time=2, publish_time=2, data=b"")
        w.add_message(w.register_channel("/points", "protobuf", huge), log_time=3, publish_time=3, data=b"")
        w.finish()
    log = open_log(str(path))
    by = {t["topic"]: t for t in log.topics}
    assert by["/scan"]["type"] == "foxglove.LaserScan" and by["/scan"]["used_as"] == "skipped"
    assert by["/scan"]["why"].startswith("cannot parse the protobuf schema of foxglove.LaserScan (")
    assert by["/pose"]["why"] == "schema encoding 'jsonschema' does not match message encoding 'protobuf'"
    assert by["/points"]["why"].startswith("the protobuf schema of foxglove.PointCloud has 2097152 bytes, more than")
    with pytest.raises(InputError, match=r"schemas\.mcap: topic /scan: cannot parse the protobuf schema"):
        open_log(str(path), ReadOptions(topics=("/scan",)))


@pytest.mark.parametrize("data", [b"[" * 100_000 + b"]" * 100_000, b"[1, 2]", b"\xff\xfe"])
def test_hostile_json_is_one_line(tmp_path, data):
    records = sorted_records(mount_records(), tf_records(), scan_records())
    records.append(("/scan", "foxglove.LaserScan", 30.0, data))
    path = write(tmp_path / "h.mcap", records, "json")
    line = one_line_error(["info", path])
    assert f"{path}: topic /scan: cannot decode foxglove.LaserScan at log time 30.000000 s (json: " in line


def test_poses_in_frame_of_several_poses_are_dropped(tmp_path):
    records = pose_records("foxglove.PosesInFrame")
    records[2][3]["poses"].append(pose_of(9.0, 9.0, 0.0))  # a path, not the robot's pose
    records[4][3]["poses"].clear()
    log = open_log(write(tmp_path / "p.mcap", sorted_records(mount_records(), records, scan_records())))
    assert len(log.poses) == len(POSES) - 2
    assert log.skipped["poses or transforms with a NaN, infinite or far-off value"] == 2


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_a_cloud_of_x_and_y_only(tmp_path, encoding):
    fields = {
        "timestamp": time_of(stamp(0)),
        "frame_id": "laser",
        "point_stride": 16,
        "fields": [{"name": "x", "offset": 4, "type": 7}, {"name": "y", "offset": 8, "type": 8}],
        "data": struct.pack("<ffd", 7.0, 1.0, 2.0) + struct.pack("<ffd", 7.0, -3.0, 0.0),
    }
    path = write(
        tmp_path / "xy.mcap",
        sorted_records(tf_records(), [("/points", "foxglove.PointCloud", stamp(0), fields)]),
        encoding,
    )
    got = readings(open_log(path))
    np.testing.assert_allclose(got["range"], [math.sqrt(5), 3.0], rtol=1e-6)
    np.testing.assert_allclose(got["bearing"], [math.atan2(2, 1), math.pi], rtol=1e-6)


HOSTILE = {
    "timestamp": ({"timestamp": {"sec": float("nan"), "nsec": 0}}, "timestamp is not a finite time"),
    "far future": ({"timestamp": {"sec": 1e300, "nsec": 0}}, "timestamp is beyond 1e+15 s"),
    "angle": ({"start_angle": 1e300}, "start_angle 1e+300 is too large an angle"),
    "orientation": (
        {"pose": {"orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": math.inf}}},
        "orientation is not finite",
    ),
    "position": ({"pose": {"position": {"x": math.nan, "y": 0.0, "z": 0.0}}}, "position is not finite"),
    "frame": ({"frame_id": 5}, "frame_id is int, not a string"),
    "bool": ({"end_angle": True}, "end_angle is bool, not a number"),
    "ranges": ({"ranges": "abc"}, "ranges is str, not an array"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_corrupt_scan_values_are_one_line(tmp_path, case):
    change, problem = HOSTILE[case]
    records = sorted_records(mount_records(), tf_records(), scan_records())
    k = next(i for i, r in enumerate(records) if r[0] == "/scan")
    records[k][3].update(change)
    path = write(tmp_path / "v.mcap", records, "json")
    line = one_line_error(["info", path])
    assert f"{path}: topic /scan: cannot decode foxglove.LaserScan at log time 10.001000 s (json: " in line
    assert problem in line


def test_ranges_beyond_float32_are_no_return(tmp_path, recwarn):
    ranges = scan_ranges(0)
    ranges[0] = 1e300
    records = sorted_records(mount_records(), tf_records(), [scan_records()[0][:3] + (scan(0, ranges=ranges),)])
    got = readings(open_log(write(tmp_path / "inf.mcap", records, "json")))
    assert got["range"][0] == np.inf and not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_everything_on_one_topic_with_a_body_frame(tmp_path):
    """A Foxglove-native robot: every transform on /tf, the mount a link that never changes, the
    base frame named ``body``."""

    def renamed(records):
        out = []
        for _topic, schema, t, fields in records:
            links = [dict(link) for link in fields["transforms"]]
            for link in links:
                link.update({k: "body" for k in ("parent_frame_id", "child_frame_id") if link[k] == "base_link"})
            out.append(("/tf", schema, t, {"transforms": links}))
        return out

    path = write(tmp_path / "one.mcap", sorted_records(renamed(mount_records() + tf_records()), scan_records()))
    log = open_log(path)
    assert log.pose_source == "/tf (map -> odom -> body)"
    (laser,) = log.sensors
    assert (laser.x, laser.y, laser.yaw) == (pytest.approx(0.2), pytest.approx(-0.1), pytest.approx(0.3))
    assert_on_walls(endpoints(log))
    assert_walls_in_cells(path, LASER_TOML, tmp_path)


def bomb_records(data: bytes, schema: str = "foxglove.FrameTransforms", topic: str = "/tf") -> list:
    return sorted_records(mount_records(), tf_records(), scan_records()) + [(topic, schema, 30.0, data)]


#: Messages of a few KB compressed that parse into gigabytes: 20 million empty transforms (protobuf:
#: two bytes each, ~45 times that parsed), 20 million empty JSON objects, 30 million JSON numbers.
BOMBS = {
    "protobuf transforms": ("protobuf", b"\x0a\x00" * 20_000_000, "more than 100000 messages within it"),
    "json transforms": ("json", b'{"transforms": [' + b"{}," * 20_000_000 + b"{}]}", "more arrays, objects and items"),
    "json numbers": ("json", b'{"transforms": [' + b"1," * 30_000_000 + b"1]}", "more arrays, objects and items"),
}


@pytest.mark.parametrize("case", sorted(BOMBS))
def test_message_bombs_are_refused_before_they_are_parsed(tmp_path, case):
    encoding, data, words = BOMBS[case]
    path = write(tmp_path / "bomb.mcap", bomb_records(data), encoding)
    assert len(open(path, "rb").read()) < 1 << 20
    child = run_child("cli", "info", path)
    line = assert_refused(
        child, path, "topic /tf: cannot decode foxglove.FrameTransforms at log time 30.000000 s", words
    )
    assert line.count(str(path)) == 1


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_too_many_transforms_or_fields_are_refused(tmp_path, encoding):
    many = {"transforms": [transform(30.0, "a", f"f{i}", 0.0, 0.0, 0.0) for i in range(10_001)]}
    line = one_line_error(["info", write(tmp_path / "many.mcap", bomb_records(many), encoding)])
    assert "transforms holds 10001 items, more than the 10000 certgrid reads" in line


def test_large_messages_within_the_limits_are_read(tmp_path):
    """A 1.6 MB protobuf cloud and a JSON scan of 20,000 beams pass the checks before parsing."""
    n = 100_000
    pts = np.zeros((n, 4), np.float32)
    pts[:, 0], pts[:, 1] = HALF, np.linspace(-HALF, HALF, n)
    fields = [{"name": c, "offset": 4 * i, "type": 7} for i, c in enumerate("xyz")]
    big = {
        "timestamp": time_of(stamp(0)),
        "frame_id": "laser",
        "point_stride": 16,
        "fields": fields,
        "data": pts.tobytes(),
    }
    path = write(
        tmp_path / "big.mcap", sorted_records(tf_records(), [("/points", "foxglove.PointCloud", stamp(0), big)])
    )
    assert open_log(path).reading_count == n
    wide = scan(0, ranges=[1.0] * 20_000)
    assert len(json_bytes(wide)) > 64 << 10
    path = write(
        tmp_path / "wide.mcap", sorted_records(tf_records(), [("/scan", "foxglove.LaserScan", stamp(0), wide)]), "json"
    )
    assert open_log(path).reading_count == 20_000


def test_a_recording_of_the_foxglove_sdk(tmp_path):
    """The room recorded with Foxglove's own SDK (``foxglove-sdk``: its protobuf channels, and a
    JSON channel): the same walls, poses from /tf or from the JSON poses."""
    pytest.importorskip("foxglove.channels", reason="foxglove-sdk is not installed")
    import foxglove as sdk
    from foxglove import messages as m
    from foxglove.channels import FrameTransformsChannel, LaserScanChannel

    def ts(t):
        return m.Timestamp(sec=int(t), nsec=int(round((t - int(t)) * 1e9)))

    def link(t, parent, child, x, y, yaw):
        q = m.Quaternion(**quaternion(yaw))
        return m.FrameTransform(
            timestamp=ts(t),
            parent_frame_id=parent,
            child_frame_id=child,
            translation=m.Vector3(x=x, y=y, z=0.0),
            rotation=q,
        )

    path = tmp_path / "sdk.mcap"
    with sdk.open_mcap(str(path)):
        tf, scans = FrameTransformsChannel("/tf"), LaserScanChannel("/scan")
        schema = sdk.Schema(
            name="foxglove.PoseInFrame", encoding="jsonschema", data=json_schema("foxglove.PoseInFrame")
        )
        poses = sdk.Channel("/pose", schema=schema, message_encoding="json")
        tf.log(m.FrameTransforms(transforms=[link(1.0, "base_link", "laser", *MOUNT)]), log_time=ns(1.0))
        for k in range(len(POSES)):
            t = stamp(k)
            links = [link(t, "odom", "base_link", *POSES[k])] + ([link(t, "map", "odom", *ODOM)] if k == 0 else [])
            tf.log(m.FrameTransforms(transforms=links), log_time=ns(t))
            poses.log({"timestamp": time_of(t), "frame_id": "map", "pose": pose_of(*map_pose(k))}, log_time=ns(t))
            scan_message = m.LaserScan(
                timestamp=ts(t), frame_id="laser", start_angle=START, end_angle=END, ranges=scan_ranges(k)
            )
            scans.log(scan_message, log_time=ns(t) + 10**6)
    for source, described in ((None, "/tf (map -> odom -> base_link)"), ("/pose", "/pose (foxglove.PoseInFrame)")):
        log = open_log(str(path), ReadOptions(pose_source=source))
        assert log.pose_source == described and log.frame == "map"
        assert_on_walls(endpoints(log))
        assert_walls_in_cells(str(path), LASER_TOML, tmp_path, pose_source=source)

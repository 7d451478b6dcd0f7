"""Foxglove's message schemas in MCAP files, protobuf or JSON: topics the ROS message path reads.

Foxglove-native and non-ROS robots record ``foxglove.*`` messages, encoded as
protobuf (the schema record holds the message's ``FileDescriptorSet``, so the
file describes itself) or as JSON (schema encoding ``jsonschema``).  Each
message is decoded into an object shaped as its ROS counterpart, so sensors,
poses, the transform chain and readings come from the same code as for ROS
(:mod:`certgrid.readers.roslog`):

``foxglove.LaserScan`` -> ``sensor_msgs/LaserScan``
    ``ranges`` at equal steps from ``start_angle`` to ``end_angle``; the
    scan's ``pose`` in its frame turns the bearings (its yaw; a scan plane
    upside down mirrors them).  A pose that moves the scan's origin away from
    its frame's is refused: the offset belongs in a ``FrameTransform``.  The
    message has no range limits: ``min_range``/``max_range`` come from the
    config.
``foxglove.PointCloud`` -> ``sensor_msgs/PointCloud2``
    ``x``, ``y`` (and ``z``, 0 if absent) FLOAT32 or FLOAT64 fields at their
    offsets, ``point_stride`` bytes a point, placed by the cloud's ``pose``
    in its frame.
``foxglove.FrameTransform`` / ``foxglove.FrameTransforms`` -> ``tf2_msgs/TFMessage``
    ``parent_frame_id -> child_frame_id``; on ``/tf_static`` they are mounts,
    on any other topic the chain to the robot's base
    (:func:`~certgrid.readers.rostf.tf_track`), where a link that never
    changes (a Foxglove robot's mounts, on the same topic) is a mount too.
``foxglove.PoseInFrame`` / ``foxglove.PosesInFrame`` -> ``geometry_msgs/PoseStamped``
    The robot's pose in ``frame_id``; a ``PosesInFrame`` message gives one
    when it holds exactly one pose (a path of several poses is not the
    robot's pose at its time stamp: dropped and counted).
``foxglove.Odometry`` -> ``nav_msgs/Odometry``
    The pose of ``body_frame_id`` (the robot's base) in ``frame_id``.

Times are the message's ``timestamp``, or its log time when that is zero.
The protobuf decoder (``mcap_protobuf``, 45 ms to import) is imported only
when a file has a protobuf channel of one of these schemas.  Other
``foxglove.*`` schemas are listed and skipped.  LaserScans are decoded a
batch at a time straight into the scan decoder's columns
(:func:`scan_columns`), other messages one by one.

Limits
------
A parsed message takes more memory than its bytes: protobuf about 45 times
an empty nested message's two bytes, JSON 64 bytes an object or array and 32
an item.  So a message over :data:`CHECK_BYTES` is checked first, without
parsing it: a protobuf message may hold :data:`MAX_SUBMESSAGES` nested
messages (counted by walking its wire format with the file's descriptor,
:func:`submessages`), a JSON message parse into :data:`JSON_BUDGET` bytes
(:func:`json_cost`).  A message holds at most :data:`MAX_ITEMS` transforms or
cloud fields, and a protobuf schema is parsed up to :data:`MAX_SCHEMA_BYTES`.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from types import SimpleNamespace as Msg

import numpy as np

from . import angle_problem
from .base import time_problem
from .rosbulk import ScanColumns
from .rossource import Topic
from .rostypes import CLOUD, ODOMETRY, POSE, SCAN, TF

__all__ = ["SCHEMAS", "ENCODINGS", "is_foxglove", "foxglove_topic", "FoxgloveTopic"]

#: The Foxglove schemas read, and the ROS message type each one is read as.
SCHEMAS = {
    "foxglove.LaserScan": SCAN,
    "foxglove.PointCloud": CLOUD,
    "foxglove.FrameTransform": TF,
    "foxglove.FrameTransforms": TF,
    "foxglove.PoseInFrame": POSE,
    "foxglove.PosesInFrame": POSE,
    "foxglove.Odometry": ODOMETRY,
}
#: Message encodings read, and the schema encoding each one needs.
ENCODINGS = {"protobuf": "protobuf", "json": "jsonschema"}
#: A scan origin this far (m) from its frame's still counts as at it.
ORIGIN_TOLERANCE = 1e-6
#: Messages over this many bytes are checked before they are parsed: for protobuf their count of
#: nested messages (:func:`submessages`, at most :data:`MAX_SUBMESSAGES`), for JSON what they
#: parse into (:func:`json_cost`, at most :data:`JSON_BUDGET` bytes).  Below it a message
#: parses into at most ~3 MB.
CHECK_BYTES = 64 << 10
MAX_SUBMESSAGES = 100_000
MAX_DEPTH = 100
JSON_BUDGET = 64 << 20
#: A protobuf schema (a FileDescriptorSet) is parsed up to this many bytes.
MAX_SCHEMA_BYTES = 1 << 20
#: Transforms in one FrameTransforms message, fields of one PointCloud, at most.
MAX_ITEMS = 10_000
#: PackedElementField.NumericType FLOAT32 and FLOAT64 (the codes of sensor_msgs/PointField).
_FLOAT_TYPES = {7: "<f4", 8: "<f8"}


def is_foxglove(message_encoding: str, schema) -> bool:
    """True for a channel of a ``foxglove.*`` schema in protobuf or JSON."""
    return message_encoding in ENCODINGS and schema is not None and schema.name.startswith("foxglove.")


@dataclass(eq=False)
class FoxgloveTopic(Topic):
    """A topic of Foxglove messages: ``msgtype`` is the ROS type it is read as, ``schema`` its
    Foxglove schema, ``parse`` the raw message to a protobuf message or a JSON object."""

    schema: str = ""
    parse: Callable | None = field(default=None, repr=False)

    def deserialize(self, raw) -> object:
        """The message as an object shaped as its ROS counterpart (:data:`SCHEMAS`)."""
        try:
            message = self.parse(bytes(raw))
            return _CONVERT[self.schema](message)
        except (AttributeError, TypeError, ValueError, KeyError, IndexError, OverflowError, RecursionError) as err:
            raise ValueError(f"{self.encoding}: {_reason(err)}") from None
        except MemoryError:
            raise ValueError(f"{self.encoding}: more than memory holds") from None

    @property
    def bulk_decoder(self) -> Callable | None:
        """LaserScans: a batch decoder into the scan columns (:func:`scan_columns`); other
        types: None (one by one, :meth:`deserialize`)."""
        if self.msgtype == SCAN and self.parse is not None:
            return partial(scan_columns, self.parse)
        return None


def _reason(err: BaseException) -> str:
    if isinstance(err, KeyError):
        return f"no field {err.args[0]!r}"
    return (str(err).strip() or type(err).__name__).splitlines()[0]


def foxglove_topic(name: str, message_encoding: str, schema, count: int | None, parsers: dict) -> Topic:
    """The topic of a Foxglove channel (:func:`is_foxglove`).

    A schema read here gives a :class:`FoxgloveTopic` (with its ``problem`` if
    the schema encoding does not match or the protobuf schema does not parse);
    another ``foxglove.*`` schema a plain topic of that type, which is listed
    and skipped.  ``parsers`` caches the parser of each schema id.
    """
    msgtype = SCHEMAS.get(schema.name)
    if msgtype is None:
        return Topic(name, schema.name, message_encoding, count)
    problem = None
    if schema.encoding != ENCODINGS[message_encoding]:
        problem = f"schema encoding {schema.encoding!r} does not match message encoding {message_encoding!r}"
    elif schema.id not in parsers:
        parsers[schema.id] = _protobuf_parser(schema) if message_encoding == "protobuf" else (_json_object, None)
    parse, problem = parsers.get(schema.id, (None, problem))
    return FoxgloveTopic(name, msgtype, message_encoding, count, problem=problem, schema=schema.name, parse=parse)


def _protobuf_parser(schema) -> tuple[Callable | None, str | None]:
    """A parser of ``schema``'s protobuf messages from the file's own descriptors, or a problem."""
    from google.protobuf.message import DecodeError
    from mcap.exceptions import McapError
    from mcap_protobuf.decoder import DecoderFactory

    if len(schema.data) > MAX_SCHEMA_BYTES:
        return None, (
            f"the protobuf schema of {schema.name} has {len(schema.data)} bytes, more than the "
            f"{MAX_SCHEMA_BYTES} certgrid parses (Foxglove's take a few KB)"
        )
    try:
        decode = DecoderFactory().decoder_for("protobuf", schema)
        descriptor = type(decode(b"")).DESCRIPTOR
    except (McapError, DecodeError, TypeError, ValueError, KeyError) as err:
        return None, f"cannot parse the protobuf schema of {schema.name} ({_reason(err)})"

    def parse(raw: bytes):
        if len(raw) > CHECK_BYTES:
            submessages(raw, 0, len(raw), descriptor, MAX_SUBMESSAGES)
        try:
            return decode(raw)
        except DecodeError as err:
            raise ValueError(_reason(err)) from None

    return parse, None


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    """The protobuf varint at ``buf[pos]`` and where it ends (an IndexError past the end)."""
    value = shift = 0
    while True:
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7
        if shift >= 70:
            raise ValueError("a varint longer than 10 bytes")


def submessages(buf: bytes, start: int, end: int, descriptor, budget: int, depth: int = 0) -> int:
    """How many messages the protobuf message ``buf[start:end]`` of type ``descriptor`` holds,
    walking its wire format (not parsing it); a ``ValueError`` past ``budget`` of them or
    :data:`MAX_DEPTH` levels.

    A parsed protobuf message costs about 45 times the bytes of an empty sub-message (two bytes
    on the wire), so a message's memory is bounded by this count before the parser sees it.
    """
    if depth > MAX_DEPTH:
        raise ValueError(f"messages nested deeper than {MAX_DEPTH} levels")
    fields = descriptor.fields_by_number
    count, pos = 0, start
    while pos < end:
        key, pos = _varint(buf, pos)
        wire = key & 7
        if wire == 0:
            pos = _varint(buf, pos)[1]
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        elif wire == 2:
            length, pos = _varint(buf, pos)
            stop = pos + length
            if stop > end:
                break
            field = fields.get(key >> 3)
            if field is not None and field.message_type is not None:
                count += 1 + submessages(buf, pos, stop, field.message_type, budget - count - 1, depth + 1)
                if count > budget:
                    raise ValueError(
                        f"holds more than {MAX_SUBMESSAGES} messages within it: refused before it is parsed"
                    )
            pos = stop
        else:
            raise ValueError(f"wire type {wire} (protobuf groups) is not read")
    if pos != end:
        raise ValueError("a field runs past the end of the message")
    return count


def json_cost(raw: bytes) -> int:
    """An upper estimate of the bytes of Python objects JSON text parses into beyond its own
    size: 64 an object or array, 32 an item."""
    return 64 * (raw.count(b"{") + raw.count(b"[")) + 32 * raw.count(b",")


def _json_object(raw: bytes) -> dict:
    """A JSON message: one object (a large one within :data:`JSON_BUDGET`, :func:`json_cost`)."""
    if len(raw) > CHECK_BYTES and (cost := json_cost(raw)) > JSON_BUDGET:
        raise ValueError(f"holds more arrays, objects and items than certgrid parses (~{cost >> 20} MiB of them)")
    try:
        value = json.loads(raw)
    except (UnicodeDecodeError, RecursionError) as err:
        raise ValueError(f"not JSON ({_reason(err)})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"not JSON ({err.msg} at byte {err.pos})") from None
    if not isinstance(value, dict):
        raise ValueError(f"a JSON {type(value).__name__}, not an object")
    return value


# ----------------------------------------------------------------------------
# Fields of a protobuf message or a JSON object, as protobuf gives them (absent: zero)


def _get(m, name: str, default=None):
    """Field ``name`` of a protobuf message or JSON object (a JSON object lacking it: ``default``)."""
    if isinstance(m, dict):
        value = m.get(name, default)
        if value is None:
            raise ValueError(f"{name} is null")
        return value
    return getattr(m, name)


def _number(m, name: str) -> float:
    if not isinstance(m, dict):
        return float(getattr(m, name))  # protobuf: typed
    value = _get(m, name, 0.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} is {type(value).__name__}, not a number")
    return float(value)


def _text(m, name: str) -> str:
    if not isinstance(m, dict):
        return getattr(m, name)
    value = _get(m, name, "")
    if not isinstance(value, str):
        raise ValueError(f"{name} is {type(value).__name__}, not a string")
    return value


def _child(m, name: str):
    if not isinstance(m, dict):
        return getattr(m, name)
    value = _get(m, name, {})
    if not isinstance(value, dict):
        raise ValueError(f"{name} is {type(value).__name__}, not an object")
    return value


def _items(m, name: str, limit: int | None = None) -> list:
    value = _get(m, name, [])
    if isinstance(m, dict) and not isinstance(value, list):
        raise ValueError(f"{name} is {type(value).__name__}, not an array")
    if limit is not None and len(value) > limit:
        raise ValueError(f"{name} holds {len(value)} items, more than the {limit} certgrid reads")
    return value


def _header(m, frame_key: str = "frame_id") -> Msg:
    """A ROS header: the message's ``timestamp`` (protobuf: seconds, nanos; JSON: sec, nsec)."""
    stamp = _child(m, "timestamp")
    if isinstance(stamp, dict):
        sec, nsec = _number(stamp, "sec"), _number(stamp, "nsec")
    else:
        sec, nsec = float(stamp.seconds), float(stamp.nanos)
    if why := time_problem(sec + nsec / 1e9):
        raise ValueError(f"timestamp {why}")
    return Msg(stamp=Msg(sec=sec, nanosec=nsec), frame_id=_text(m, frame_key))


def _xyz(m, name: str, w: bool = False) -> Msg:
    v = _child(m, name)
    out = Msg(x=_number(v, "x"), y=_number(v, "y"), z=_number(v, "z"))
    if w:
        out.w = _number(v, "w") if not isinstance(v, dict) or "w" in v else 1.0  # JSON's default: no rotation
    return out


def _pose(m) -> Msg:
    return Msg(position=_xyz(m, "position"), orientation=_xyz(m, "orientation", w=True))


def _rotation(q: Msg) -> np.ndarray:
    """The 3x3 rotation matrix (float64) of a quaternion (normalised; all zero: none)."""
    n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if not math.isfinite(n):
        raise ValueError("the pose's orientation is not finite")
    if n == 0:
        return np.eye(3)  # protobuf's absent quaternion
    x, y, z, w = q.x / n, q.y / n, q.z / n, q.w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        np.float64,
    )


# ----------------------------------------------------------------------------
# Foxglove messages to ROS-shaped objects


def plane_turn(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """``(yaw, turn)`` of a quaternion's scan plane: the angle of its x axis about z, and -1 if
    its z axis points down (the plane seen from below mirrors its angles), else 1."""
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n):
        raise ValueError("the pose's orientation is not finite")
    if n == 0:
        return 0.0, 1.0  # no rotation (protobuf's absent quaternion is all zero)
    yaw = math.atan2(2 * (x * y + w * z), n - 2 * (y * y + z * z))
    return yaw, -1.0 if n - 2 * (x * x + y * y) < 0 else 1.0


def scan_angles(start: float, end: float, n: int, q: tuple) -> tuple[float, float]:
    """``(angle_min, angle_increment)`` in the scan's frame of ``n`` beams from ``start`` to
    ``end`` (radians) in the plane of the scan pose's quaternion ``q`` (x, y, z, w): its yaw
    turns them, a plane upside down (:func:`plane_turn`) mirrors them."""
    step = (end - start) / (n - 1) if n > 1 else 0.0
    yaw, turn = plane_turn(*q)
    return yaw + turn * start, turn * step


def _plane_pose(m) -> tuple[float, float, tuple]:
    """``x``, ``y`` and quaternion ``(x, y, z, w)`` of a message's ``pose`` (protobuf read directly)."""
    if isinstance(m, dict):
        pose = _pose(_child(m, "pose"))
        p, q = pose.position, pose.orientation
    else:
        p, q = m.pose.position, m.pose.orientation
    return p.x, p.y, (q.x, q.y, q.z, q.w)


def scan_fields(m) -> tuple[Msg, float, float, np.ndarray]:
    """A LaserScan's header, ``angle_min`` and ``angle_increment`` in its frame, and its ranges
    (float32); a ``ValueError`` for a pose that moves the scan's origin from its frame's."""
    header = _header(m)
    x, y, q = _plane_pose(m)
    off = math.hypot(x, y)
    if not math.isfinite(off):
        raise ValueError("the pose's position is not finite")
    if off > ORIGIN_TOLERANCE:
        raise ValueError(
            f"its pose puts the scan's origin {off:.6g} m from frame {header.frame_id!r}; certgrid reads a scan "
            "from its frame's origin: record the offset as a FrameTransform to a frame of the scanner's own"
        )
    with np.errstate(over="ignore"):  # beyond float32: inf, no return
        ranges = np.asarray(_items(m, "ranges"), np.float32)
    if ranges.ndim != 1:
        raise ValueError("ranges is not an array of numbers")
    start, end = _number(m, "start_angle"), _number(m, "end_angle")
    for name, value in (("start_angle", start), ("end_angle", end)):
        if why := angle_problem(value):
            raise ValueError(f"{name} {value!r} {why}")
    angle_min, step = scan_angles(start, end, len(ranges), q)
    return header, angle_min, step, ranges


def _laser_scan(m) -> Msg:
    header, angle_min, step, ranges = scan_fields(m)
    return Msg(
        header=header,
        angle_min=angle_min,
        angle_increment=step,
        time_increment=0.0,
        range_min=math.nan,  # not in the message: the config says
        range_max=math.nan,
        ranges=ranges,
    )


def scan_columns(parse: Callable, packed) -> ScanColumns | None:
    """A batch of LaserScan messages (a :class:`~certgrid.readers.rospacked.Packed`) as the
    ROS scan decoder's columns, or None if a message does not decode (the per-message path
    then says which, and why)."""
    n = len(packed)
    stamp, angle_min, step = (np.empty(n, np.float64) for _ in range(3))
    count = np.empty(n, np.int64)
    frame = np.empty(n, np.int32)
    index: dict[str, int] = {}
    ranges = []
    try:
        for i in range(n):
            header, angle_min[i], step[i], r = scan_fields(parse(packed.raw(i)))
            stamp[i] = header.stamp.sec + header.stamp.nanosec / 1e9
            frame[i] = index.setdefault(header.frame_id, len(index))
            count[i] = len(r)
            ranges.append(r)
    except (AttributeError, TypeError, ValueError, KeyError, IndexError, OverflowError):
        return None
    unknown = np.full(n, np.nan, np.float32)  # range limits: not in the message
    return ScanColumns(
        stamp,
        frame,
        list(index),
        angle_min.astype(np.float32),
        step.astype(np.float32),
        unknown,
        unknown,
        count,
        np.concatenate(ranges) if ranges else np.zeros(0, np.float32),
        np.zeros(n, np.float32),
    )


def _cloud_bytes(m) -> bytes:
    data = _get(m, "data", "")
    if isinstance(data, str):  # JSON: base64
        try:
            return base64.b64decode(data, validate=True)
        except (binascii.Error, ValueError) as err:
            raise ValueError(f"data is not base64 ({_reason(err)})") from None
    if not isinstance(data, bytes):
        raise ValueError(f"data is {type(data).__name__}, not bytes")
    return data


def cloud_points(m) -> np.ndarray | None:
    """(n, 3) float64 ``x, y, z`` of a PointCloud's points in its own frame (``z`` 0 where the
    cloud has none), or None if it has no FLOAT32/FLOAT64 ``x`` and ``y`` fields."""
    fields = {}
    for f in _items(m, "fields", MAX_ITEMS):
        fields[_text(f, "name")] = (int(_number(f, "type")), int(_number(f, "offset")))
    if not all(c in fields and fields[c][0] in _FLOAT_TYPES for c in "xy"):
        return None
    stride = int(_number(m, "point_stride"))
    data = _cloud_bytes(m)
    if not data:
        return np.zeros((0, 3), np.float64)
    if stride <= 0 or len(data) % stride:
        raise ValueError(f"data of {len(data)} bytes is no whole number of points of {stride} bytes")
    n = len(data) // stride
    out = np.zeros((n, 3), np.float64)
    for k, c in enumerate("xyz"):
        if c in fields and fields[c][0] in _FLOAT_TYPES:
            kind, offset = fields[c]
            if not 0 <= offset <= stride - int(_FLOAT_TYPES[kind][-1]):
                raise ValueError(f"field {c} at byte {offset} lies outside a point of {stride} bytes")
            out[:, k] = np.ndarray((n,), _FLOAT_TYPES[kind], data, offset, (stride,))
    return out


def _point_cloud(m) -> Msg:
    header = _header(m)
    pts = cloud_points(m)
    if pts is None:  # no float x, y: counted by the cloud decoder
        return Msg(header=header, fields=[], is_bigendian=False, width=0, height=1, point_step=0, data=b"")
    pose = _pose(_child(m, "pose"))
    p = pose.position
    if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
        raise ValueError("the pose's position is not finite")
    rotation, shift = _rotation(pose.orientation), np.array([p.x, p.y, p.z], np.float64)
    placed = pts
    if not np.array_equal(rotation, np.eye(3)):
        placed = placed @ rotation.T
    if shift.any():
        placed += shift
    fields = [Msg(name=c, offset=8 * k, datatype=8) for k, c in enumerate("xyz")]
    return Msg(
        header=header,
        fields=fields,
        is_bigendian=False,
        width=len(placed),
        height=1,
        point_step=24,
        data=np.ascontiguousarray(placed, "<f8").view(np.uint8).ravel(),
    )


def _transform(m) -> Msg:
    return Msg(
        header=_header(m, "parent_frame_id"),
        child_frame_id=_text(m, "child_frame_id"),
        transform=Msg(translation=_xyz(m, "translation"), rotation=_xyz(m, "rotation", w=True)),
    )


def _frame_transforms(m) -> Msg:
    return Msg(transforms=[_transform(t) for t in _items(m, "transforms", MAX_ITEMS)])


def _pose_in_frame(m) -> Msg:
    return Msg(header=_header(m), pose=_pose(_child(m, "pose")))


#: A pose no pose track keeps (a NaN position is dropped and counted).
_NO_POSE = Msg(position=Msg(x=math.nan, y=math.nan, z=0.0), orientation=Msg(x=0.0, y=0.0, z=0.0, w=1.0))


def _poses_in_frame(m) -> Msg:
    poses = _items(m, "poses")
    return Msg(header=_header(m), pose=_pose(poses[0]) if len(poses) == 1 else _NO_POSE)


def _odometry(m) -> Msg:
    return Msg(header=_header(m), child_frame_id=_text(m, "body_frame_id"), pose=Msg(pose=_pose(_child(m, "pose"))))


_CONVERT = {
    "foxglove.LaserScan": _laser_scan,
    "foxglove.PointCloud": _point_cloud,
    "foxglove.FrameTransform": lambda m: Msg(transforms=[_transform(m)]),
    "foxglove.FrameTransforms": _frame_transforms,
    "foxglove.PoseInFrame": _pose_in_frame,
    "foxglove.PosesInFrame": _poses_in_frame,
    "foxglove.Odometry": _odometry,
}

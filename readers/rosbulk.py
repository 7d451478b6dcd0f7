"""Bulk decoding with numpy: whole blocks of messages of the standard layouts, field by field.

Range and LaserScan messages of little-endian CDR or ROS 1 encoding whose
definition has the standard field layout are decoded in bulk with numpy
(DESIGN.md §5): every field is gathered from a block's buffer with vectorised
offsets (:func:`~certgrid.readers.rospacked.gather`), and the frame ids are
told apart with hashed 8-byte words (:func:`_strings`).  So are Odometry,
PoseWithCovarianceStamped and PoseStamped poses of the standard layout (the
message size is checked against it).  This is about 9 times faster than
decoding the messages one by one.

The choice is one factory, as the ``mcap`` library's ``decoder_for(encoding,
schema)``: :func:`bulk_decoder_for` answers a type, encoding and the log's
definition of the type with a decoder, or ``None`` ("not mine") for other
types and unexpected layouts, which go through rosbags' typestore
deserializers message by message (:mod:`certgrid.readers.rosdecode`).  A
decoder may still answer ``None`` for a block it cannot place (big-endian CDR,
a pose message of another size), which then goes the per-message way too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .rospacked import CorruptMessage, Packed, gather
from .rostypes import ODOMETRY, POSE, POSE_COV, RANGE, SCAN

__all__ = ["RangeColumns", "ScanColumns", "bulk_decoder_for"]


def _signature(typestore, typename: str) -> list[tuple[str, str]]:
    """``[(field name, type)]`` of a message type, e.g. ``("ranges", "float32[]")``."""
    out = []
    for name, (node, desc) in typestore.fielddefs[typename][1]:
        kind = getattr(node, "name", str(node))
        if kind == "BASE":
            out.append((name, desc[0]))
        elif kind == "NAME":
            out.append((name, desc))
        elif kind == "SEQUENCE" and getattr(desc[0][0], "name", "") == "BASE":
            out.append((name, desc[0][1][0] + "[]"))
        elif kind == "ARRAY" and getattr(desc[0][0], "name", "") == "BASE":
            out.append((name, f"{desc[0][1][0]}[{desc[1]}]"))
        else:
            out.append((name, "?"))
    return out


_HEADER = [("stamp", "builtin_interfaces/msg/Time"), ("frame_id", "string")]
_LAYOUTS = {
    RANGE: [
        ("header", "std_msgs/msg/Header"),
        ("radiation_type", "uint8"),
        ("field_of_view", "float32"),
        ("min_range", "float32"),
        ("max_range", "float32"),
        ("range", "float32"),
    ],
    SCAN: [("header", "std_msgs/msg/Header")]
    + [
        (n, "float32")
        for n in ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time", "range_min", "range_max")
    ]
    + [("ranges", "float32[]")],
}


_XYZ = [(n, "float64") for n in "xyz"]
#: The geometry types a pose message uses, field by field (all float64: no padding inside).
_GEOMETRY = {
    "geometry_msgs/msg/Point": _XYZ,
    "geometry_msgs/msg/Quaternion": _XYZ + [("w", "float64")],
    "geometry_msgs/msg/Pose": [
        ("position", "geometry_msgs/msg/Point"),
        ("orientation", "geometry_msgs/msg/Quaternion"),
    ],
    "geometry_msgs/msg/PoseWithCovariance": [("pose", "geometry_msgs/msg/Pose"), ("covariance", "float64[36]")],
    "geometry_msgs/msg/Vector3": _XYZ,
    "geometry_msgs/msg/Twist": [("linear", "geometry_msgs/msg/Vector3"), ("angular", "geometry_msgs/msg/Vector3")],
    "geometry_msgs/msg/TwistWithCovariance": [("twist", "geometry_msgs/msg/Twist"), ("covariance", "float64[36]")],
}
#: Pose messages read in bulk: every field (the message's size is checked), the geometry types
#: they use, and the bytes from the pose's position to the message's end.
_POSE_LAYOUTS = {
    ODOMETRY: (
        [
            ("header", "std_msgs/msg/Header"),
            ("child_frame_id", "string"),
            ("pose", "geometry_msgs/msg/PoseWithCovariance"),
            ("twist", "geometry_msgs/msg/TwistWithCovariance"),
        ],
        list(_GEOMETRY),
        8 * (7 + 36 + 6 + 36),
    ),
    POSE_COV: (
        [("header", "std_msgs/msg/Header"), ("pose", "geometry_msgs/msg/PoseWithCovariance")],
        list(_GEOMETRY)[:4],
        8 * (7 + 36),
    ),
    POSE: ([("header", "std_msgs/msg/Header"), ("pose", "geometry_msgs/msg/Pose")], list(_GEOMETRY)[:3], 8 * 7),
}


def _layout_ok(msgtype: str, encoding: str, typestore) -> bool:
    """True if the log defines ``msgtype`` with the field layout the numpy decoders expect."""
    if typestore is None or encoding not in ("cdr", "ros1"):
        return False
    pose = _POSE_LAYOUTS.get(msgtype)
    want = _LAYOUTS.get(msgtype) if pose is None else pose[0]
    if want is None:
        return False
    try:
        fields = _signature(typestore, msgtype)
        header = _signature(typestore, "std_msgs/msg/Header")
        stamp = _signature(typestore, "builtin_interfaces/msg/Time")
        if pose is not None:
            fields = fields if all(_signature(typestore, g) == _GEOMETRY[g] for g in pose[1]) else []
    except (KeyError, TypeError, IndexError):
        return False
    want_header = ([("seq", "uint32")] if encoding == "ros1" else []) + _HEADER
    exact = pose is None or len(fields) == len(want)
    return (
        fields[: len(want)] == want
        and exact
        and header == want_header
        and [t for _n, t in stamp] in (["int32", "uint32"], ["uint32", "uint32"])
    )


# ----------------------------------------------------------------------------
# Decoders


_MIX = np.uint64(0x9E3779B97F4A7C15)  # an odd 64-bit multiplier, to hash strings of several words


def _strings(buf: np.ndarray, start: np.ndarray, length: np.ndarray) -> tuple[list[str], np.ndarray]:
    """Distinct strings at ``buf[start:start+length]`` (sorted by their bytes) and each message's
    index into them.

    Each string is read as 8-byte words (:func:`gather`; the bytes past its end
    masked to 0), hashed into one uint64 key when it is longer than 8 bytes;
    keys that hash different strings alike are caught and the strings compared
    byte by byte instead.
    """
    m = int(length.max()) if len(length) else 0
    if m == 0:
        return [""], np.zeros(len(start), np.int32)
    words = []
    for j in range(0, m, 8):
        left = np.clip(length - j, 0, 8).astype(np.uint64)  # bytes of the string in this word
        mask = np.where(left == 8, ~np.uint64(0), (np.uint64(1) << (np.uint64(8) * left)) - np.uint64(1))
        words.append(gather(buf, np.where(left > 0, start + j, 0), "<u8") & mask)
    key = words[0]
    for w in words[1:]:
        key = key * _MIX + w  # wraps modulo 2**64
    _keys, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if len(words) > 1 and not all(np.array_equal(w, w[first][inverse]) for w in words):
        return _strings_bytewise(buf, start, length)
    raw = [b"".join(int(w[i]).to_bytes(8, "little") for w in words).rstrip(b"\0") for i in first.tolist()]
    order = sorted(range(len(raw)), key=raw.__getitem__)
    rank = np.empty(len(raw), np.int32)
    rank[order] = np.arange(len(raw), dtype=np.int32)
    return [raw[i].decode("utf-8", "replace") for i in order], rank[inverse]


def _strings_bytewise(buf: np.ndarray, start: np.ndarray, length: np.ndarray) -> tuple[list[str], np.ndarray]:
    """:func:`_strings` by comparing the strings' bytes (numpy ``S`` keys)."""
    m = int(length.max())
    cols = np.arange(m, dtype=np.int64)
    valid = cols < length[:, None]
    chars = np.where(valid, buf[np.where(valid, start[:, None] + cols, 0)], 0).astype(np.uint8)
    keys = np.ascontiguousarray(chars).view(f"S{m}")[:, 0]
    uniq, inverse = np.unique(keys, return_inverse=True)
    return [u.decode("utf-8", "replace") for u in uniq], inverse.astype(np.int32).ravel()


def _bulk_header(p: Packed, encoding: str):
    """Stamp (float64 s), frame index, frame names, offset after the header, alignment base."""
    if encoding == "cdr":
        p.need(p.starts, 4, "the CDR header")
        if (gather(p.buf, p.starts, "<u2") != 0x0100).any():  # bytes 0, 1: CDR little-endian
            return None  # big-endian or parameter-list CDR: per-message decoder
        base = p.starts + 4
        p.need(base, 12, "the header")
        time = p.row(base, 2)
        sec, nsec, n = time[:, 0].view("<i4"), time[:, 1], p.u32(base + 8).astype(np.int64)
        text = base + 12
        name_len = np.maximum(n - 1, 0)  # CDR strings count their NUL
    else:
        base = p.starts
        p.need(base, 16, "the header")
        time = p.row(base + 4, 2)  # after seq
        sec, nsec, n = time[:, 0], time[:, 1], p.u32(base + 12).astype(np.int64)
        text = base + 16
        name_len = n
    p.need(text, n, "header.frame_id")
    frames, frame = _strings(p.buf, text, name_len)
    stamp = sec.astype(np.float64) + nsec.astype(np.float64) / 1e9
    return stamp, frame, frames, text + n, base


def _align4(pos: np.ndarray, base: np.ndarray, encoding: str, size: int = 4) -> np.ndarray:
    """``pos`` aligned for a field of ``size`` bytes (CDR aligns to the field size from ``base``)."""
    if encoding != "cdr":
        return pos  # ROS 1 serialisation is packed
    return base + ((pos - base + size - 1) // size) * size


@dataclass
class RangeColumns:
    """A block of Range messages, one value a message (``frame`` indexes ``frames``)."""

    stamp: np.ndarray
    frame: np.ndarray
    frames: list[str]
    radiation: np.ndarray
    fov: np.ndarray
    min_range: np.ndarray
    max_range: np.ndarray
    range: np.ndarray


@dataclass
class ScanColumns:
    """A block of LaserScan messages, one value a message but ``ranges`` (every beam of the block)."""

    stamp: np.ndarray
    frame: np.ndarray
    frames: list[str]
    angle_min: np.ndarray
    angle_increment: np.ndarray
    range_min: np.ndarray
    range_max: np.ndarray
    count: np.ndarray  # int64 beams per message
    ranges: np.ndarray  # float32, all beams of the batch
    time_increment: np.ndarray  # float32 seconds between beams


def header_stamps(p: Packed, encoding: str) -> np.ndarray | None:
    """The ``header.stamp`` (float64 s) of messages that open with a std_msgs/Header (Range,
    LaserScan, PointCloud2), read without decoding the rest; None where the bulk layout does not
    apply (the caller then decodes)."""
    if encoding not in ("cdr", "ros1"):
        return None
    try:
        head = _bulk_header(p, encoding)
    except (CorruptMessage, UnicodeDecodeError):
        return None
    return None if head is None else head[0]


def _bulk_range(p: Packed, encoding: str) -> RangeColumns | None:
    head = _bulk_header(p, encoding)
    if head is None:
        return None
    stamp, frame, frames, after, base = head
    p.need(after, 1, "radiation_type")
    radiation = p.u8(after)
    f = _align4(after + 1, base, encoding)
    p.need(f, 16, "the range fields")
    fov, min_range, max_range, range_ = p.row(f, 4).view("<f4").T
    return RangeColumns(stamp, frame, frames, radiation, fov, min_range, max_range, range_)


def _bulk_scan(p: Packed, encoding: str) -> ScanColumns | None:
    head = _bulk_header(p, encoding)
    if head is None:
        return None
    stamp, frame, frames, after, base = head
    a = _align4(after, base, encoding)
    p.need(a, 32, "the scan fields")
    count = p.u32(a + 28).astype(np.int64)
    p.need(a + 32, 4 * count, "the ranges")
    msg = np.repeat(np.arange(len(p)), count)
    k = np.arange(int(count.sum()), dtype=np.int64) - np.repeat(np.cumsum(count) - count, count)
    ranges = p.f32((a + 32)[msg] + 4 * k)
    # angle_min, angle_max, angle_increment, time_increment, scan_time, range_min, range_max
    f = p.row(a, 8).view("<f4")
    return ScanColumns(stamp, frame, frames, f[:, 0], f[:, 2], f[:, 5], f[:, 6], count, ranges, f[:, 3])


def _bulk_pose(p: Packed, msgtype: str, encoding: str):
    """Stamp, x, y, yaw (float64) of Odometry, PoseWithCovarianceStamped or PoseStamped
    messages, the first one's ``child_frame_id`` (Odometry; else ``""``) and its
    ``header.frame_id`` (the frame the poses are in).

    None where the per-message decoder must read them: big-endian CDR, a message
    whose size is not its layout's, or a child frame id that is not UTF-8 (the
    per-message decoder reports those as it always has).
    """
    try:
        head = _bulk_header(p, encoding)
        if head is None:
            return None
        stamp, frame, frames, pos, base = head
        child = ""
        if msgtype == ODOMETRY:
            pos = _align4(pos, base, encoding)
            p.need(pos, 4, "child_frame_id")
            n = p.u32(pos).astype(np.int64)
            p.need(pos + 4, n, "child_frame_id")
            if len(p):
                first = int(pos[0]) + 4
                child = p.buf[first : first + int(n[0]) - (encoding == "cdr")].tobytes().decode("utf-8")
            pos = pos + 4 + n
    except (CorruptMessage, UnicodeDecodeError):
        return None
    pos = _align4(pos, base, encoding, 8)
    trailing = p.ends - (pos + _POSE_LAYOUTS[msgtype][2])
    if ((trailing < 0) | (trailing > (3 if encoding == "cdr" else 0))).any():
        return None  # rosbags allows CDR's up to 3 padding bytes at the end, ROS 1 none
    x, y = p.f64(pos), p.f64(pos + 8)
    qx, qy, qz, qw = (p.f64(pos + k) for k in (24, 32, 40, 48))
    with np.errstate(over="ignore", invalid="ignore"):  # a corrupt quaternion: a NaN yaw, dropped later
        num, den = 2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)  # yaw_from_quaternion's
    # math.atan2, not np.arctan2: numpy's SIMD arctan2 can differ by an ulp from the per-message decoder
    yaw = np.fromiter(map(math.atan2, num.tolist(), den.tolist()), dtype=np.float64, count=len(num))
    var_xy = var_yaw = None
    if msgtype in (ODOMETRY, POSE_COV):  # the covariance follows the pose: float64[36], row major
        cov = pos + 56
        var_xy, var_yaw = (p.f64(cov) + p.f64(cov + 8 * 7)) / 2, p.f64(cov + 8 * 35)
    return stamp, x, y, yaw, child, frames[frame[0]] if len(frame) else "", var_xy, var_yaw


def bulk_decoder_for(msgtype: str, encoding: str, typestore) -> Callable[[Packed], object | None] | None:
    """The numpy decoder of ``msgtype`` messages, or ``None``: not mine, use the per-message decoder.

    Parameters
    ----------
    msgtype : str
        Normalised message type (``sensor_msgs/msg/Range``).
    encoding : str
        ``cdr`` or ``ros1``.
    typestore : rosbags Typestore or None
        The log's definitions of the types; the decoder is given only for the
        standard field layouts.

    Returns
    -------
    callable or None
        ``decoder(packed)``: a block's :class:`RangeColumns` (Range),
        :class:`ScanColumns` (LaserScan) or ``(stamp, x, y, yaw,
        child_frame_id)`` (poses), or ``None`` where the per-message decoder
        must read the block.  Range and LaserScan decoders raise
        :class:`~certgrid.readers.rospacked.CorruptMessage` for a message too
        short for its fields.
    """
    if not _layout_ok(msgtype, encoding, typestore):
        return None
    if msgtype == RANGE:
        return lambda packed: _bulk_range(packed, encoding)
    if msgtype == SCAN:
        return lambda packed: _bulk_scan(packed, encoding)
    return lambda packed: _bulk_pose(packed, msgtype, encoding)

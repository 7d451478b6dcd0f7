"""Readings from ROS messages: a batch of one topic's Range, LaserScan or PointCloud2 messages at a time.

:func:`decode_readings` asks the topic's bulk decoder first
(:func:`~certgrid.readers.rosbulk.bulk_decoder_for`, numpy, about 9 times
faster); a topic it does not take, or a block it cannot place, goes through
rosbags' typestore deserializers message by message into the same columns
(:class:`~certgrid.readers.rosbulk.RangeColumns`,
:class:`~certgrid.readers.rosbulk.ScanColumns`).  The sensor fields of each
frame's first message are read by :mod:`certgrid.readers.rossensors`.

Message semantics
-----------------
``sensor_msgs/Range``
    One reading per message.  NaN ranges are dropped, ``-inf`` ("object too
    close", per the message definition) and other negative values are dropped
    (the data model forbids negative ranges), each counted in
    ``Log.skipped``; ``+inf`` (no return) and other out-of-band values are
    passed through for the pipeline's own policy.
``sensor_msgs/LaserScan``
    One reading per beam at the scan's stamp, bearing
    ``angle_min + k * angle_increment`` (computed in float64, stored float32).
    Beam ``k`` is measured ``k * time_increment`` after the stamp: that is
    its ``Readings.offset``, so the pipeline places it with the pose at its
    own time while the scan keeps one time stamp (the calculi tell one scan
    from the next by it).
    NaN and negative beams dropped (counted), ``inf`` kept.  A scan with no
    beams is an :class:`InputError`.
``sensor_msgs/PointCloud2``
    Float ``x, y, z`` fields; points become readings ``range = hypot(x, y)``,
    ``bearing = atan2(y, x)`` with their ``z`` kept (``Readings.z``): the
    pipeline places them through the sensor's 3-D mount and keeps those in the
    sensor's ``z_min`` / ``z_max`` band, heights in the robot's base frame.
    Points with a NaN coordinate are dropped and counted here.
``sensor_msgs/Image`` (16UC1, 32FC1 depth, with its ``sensor_msgs/CameraInfo``)
    Each pixel read (every ``stride``-th row and column) is a point of its optical frame,
    then a reading as a PointCloud2 point is (:mod:`certgrid.readers.rosdepth`).
Times
    ``header.stamp``, or the message's log time when the stamp is zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from .base import InputError, after_jump, wrap_angle
from .rosbulk import RangeColumns, ScanColumns
from .rosdepth import depth_points
from .rospacked import CorruptMessage, Packed
from .rossensors import cloud_fields, range_fields, scan_fields
from .rossource import Topic, topic_where
from .rostypes import CLOUD, IMAGE, RANGE, SCAN, ns_to_seconds, stamp_seconds

__all__ = ["Decoded", "decode_readings", "deserialize_all", "unexpected_content"]


# ----------------------------------------------------------------------------
# Per-message decoding (rosbags objects) into the columns


def _frame_index(names: Iterable[str]) -> tuple[list[str], np.ndarray]:
    index: dict[str, int] = {}
    idx = np.array([index.setdefault(n, len(index)) for n in names], dtype=np.int32)
    return list(index), idx


def _objs_range(msgs: list) -> RangeColumns:
    frames, frame = _frame_index(m.header.frame_id for m in msgs)
    return RangeColumns(
        np.array([stamp_seconds(m.header) for m in msgs], np.float64),
        frame,
        frames,
        np.array([m.radiation_type for m in msgs], np.uint8),
        np.array([m.field_of_view for m in msgs], np.float32),
        np.array([m.min_range for m in msgs], np.float32),
        np.array([m.max_range for m in msgs], np.float32),
        np.array([m.range for m in msgs], np.float32),
    )


def _objs_scan(msgs: list) -> ScanColumns:
    frames, frame = _frame_index(m.header.frame_id for m in msgs)
    ranges = [np.asarray(m.ranges, np.float32).ravel() for m in msgs]
    return ScanColumns(
        np.array([stamp_seconds(m.header) for m in msgs], np.float64),
        frame,
        frames,
        np.array([m.angle_min for m in msgs], np.float32),
        np.array([m.angle_increment for m in msgs], np.float32),
        np.array([m.range_min for m in msgs], np.float32),
        np.array([m.range_max for m in msgs], np.float32),
        np.array([len(r) for r in ranges], np.int64),
        np.concatenate(ranges) if ranges else np.zeros(0, np.float32),
        np.array([m.time_increment for m in msgs], np.float32),
    )


# ----------------------------------------------------------------------------
# Columns to readings


def _angle32(a: np.ndarray) -> np.ndarray:
    """float64 angles as float32, wrapped to [-pi, pi) first where they lie outside [-pi, pi]."""
    with np.errstate(invalid="ignore"):
        return np.where(np.abs(a) > math.pi, wrap_angle(a), a).astype(np.float32)


@dataclass
class Decoded:
    """Readings decoded from a batch of messages of one topic.

    ``frame`` indexes ``frames`` per reading; ``first[i]`` holds the sensor
    fields read from the first message of frame ``frames[i]``; ``dropped``
    counts readings left out, by reason.
    """

    frames: list[str]
    first: list[dict]
    time: np.ndarray  # float64
    frame: np.ndarray  # int32
    range: np.ndarray  # float32
    bearing: np.ndarray  # float32
    dropped: dict = field(default_factory=dict)
    stamp_zero: int = 0
    offset: np.ndarray | None = None  # float32 seconds after time (LaserScan beams)
    z: np.ndarray | None = None  # float32 metres, a cloud point's height in its frame

    def take(self, keep: np.ndarray) -> Decoded:
        """The readings where ``keep`` is True."""
        return Decoded(
            self.frames,
            self.first,
            self.time[keep],
            self.frame[keep],
            self.range[keep],
            self.bearing[keep],
            self.dropped,
            self.stamp_zero,
            None if self.offset is None else self.offset[keep],
            None if self.z is None else self.z[keep],
        )

    def after_jump(self, topic: str, latest: dict) -> np.ndarray:
        """Readings earlier than their sensor's (``topic`` and frame) latest reading before
        them in the log: a clock that jumped back.  ``latest`` carries over from batch to batch."""
        back = np.zeros(len(self.time), bool)
        for i, frame in enumerate(self.frames):
            mine = self.frame == i
            if mine.any():
                key = (topic, frame)
                back[mine], latest[key] = after_jump(self.time[mine], latest.get(key, -math.inf))
        return back


def _msg_times(stamp: np.ndarray, log_s: np.ndarray) -> tuple[np.ndarray, int]:
    zero = stamp == 0
    # counted where the log time says otherwise: a recording that starts at 0 has stamp 0 at its start
    return np.where(zero, log_s, stamp), int((zero & (log_s != 0)).sum())


def _first_params(frame: np.ndarray, frames: list[str], params: Callable[[int], dict]) -> list[dict]:
    uniq, first = np.unique(frame, return_index=True)
    by_frame = dict(zip(uniq.tolist(), first.tolist()))
    return [params(by_frame[i]) if i in by_frame else {} for i in range(len(frames))]


def _count_drops(rng: np.ndarray) -> tuple[np.ndarray, dict]:
    nan = np.isnan(rng)
    close = rng == -np.inf
    negative = (rng < 0) & ~close
    dropped = {}
    for reason, mask in (("NaN range", nan), ("range -inf (object too close)", close), ("negative range", negative)):
        if mask.any():
            dropped[reason] = int(mask.sum())
    return ~(nan | close | negative), dropped


def _range_decoded(c: RangeColumns, log_s: np.ndarray) -> Decoded:
    time, zero = _msg_times(c.stamp, log_s)
    keep, dropped = _count_drops(c.range)
    return Decoded(
        c.frames,
        _first_params(
            c.frame, c.frames, lambda j: range_fields(c.radiation[j], c.fov[j], c.min_range[j], c.max_range[j])
        ),
        time[keep],
        c.frame[keep],
        c.range[keep],
        np.zeros(int(keep.sum()), np.float32),
        dropped,
        zero,
    )


def _scan_decoded(c: ScanColumns, log_s: np.ndarray, where: str) -> Decoded:
    empty = c.count == 0
    if empty.any():
        t = float(log_s[int(np.argmax(empty))])
        raise InputError(where, f"LaserScan at log time {t:.6f} s has zero beams (empty ranges)")
    time, zero = _msg_times(c.stamp, log_s)
    msg = np.repeat(np.arange(len(c.count)), c.count)
    k = np.arange(len(msg), dtype=np.float64) - np.repeat(np.cumsum(c.count) - c.count, c.count)
    bearing = c.angle_min.astype(np.float64)[msg] + k * c.angle_increment.astype(np.float64)[msg]

    keep, dropped = _count_drops(c.ranges)
    with np.errstate(over="ignore", invalid="ignore"):
        offset = (k * c.time_increment.astype(np.float64)[msg]).astype(np.float32)
    odd = keep & ~(np.isfinite(bearing) & np.isfinite(offset))  # corrupt angle_min/increment or time_increment
    if odd.any():
        dropped["beam angle or time not finite"] = int(odd.sum())
        keep &= ~odd
    return Decoded(
        c.frames,
        _first_params(c.frame, c.frames, lambda j: scan_fields(c.range_min[j], c.range_max[j])),
        time[msg][keep],
        c.frame[msg][keep],
        c.ranges[keep],
        _angle32(bearing[keep]),
        dropped,
        zero,
        offset[keep],
    )


_POINT_TYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64


def _cloud_points(m) -> np.ndarray | None:
    """(n, 3) float64 x, y, z of a PointCloud2, or None without float x, y, z fields."""
    fields = {f.name: f for f in m.fields}
    if not all(n in fields and fields[n].datatype in _POINT_TYPES for n in "xyz"):
        return None
    order = ">" if m.is_bigendian else "<"
    n = int(m.width) * int(m.height)
    step = int(m.point_step)
    data = np.asarray(m.data, dtype=np.uint8)
    if n == 0 or step == 0:
        return np.zeros((0, 3))
    if len(data) < n * step:
        raise ValueError(f"PointCloud2 data holds {len(data)} bytes, needs {n * step}")
    dtype = np.dtype(
        {
            "names": list("xyz"),
            "formats": [order + _POINT_TYPES[fields[c].datatype] for c in "xyz"],
            "offsets": [int(fields[c].offset) for c in "xyz"],
            "itemsize": step,
        }
    )
    pts = np.frombuffer(data.tobytes()[: n * step], dtype=dtype, count=n)
    return np.stack([pts[c].astype(np.float64) for c in "xyz"], axis=1)


def _cloud_decoded(msgs: list, log_s: np.ndarray, points: Callable | None = None) -> Decoded:
    """Point readings of PointCloud2 messages, or with ``points(m, t, dropped)`` of other
    messages of points (depth images: None for one that holds none, counted in ``dropped``)."""
    frames, frame_of_msg = _frame_index(m.header.frame_id for m in msgs)
    stamp = np.array([stamp_seconds(m.header) for m in msgs], np.float64)
    time_of_msg, zero = _msg_times(stamp, log_s)
    times, frame, rng, bearing, height = [], [], [], [], []
    dropped: dict[str, int] = {}
    kept = np.zeros(len(msgs), bool)
    for j, m in enumerate(msgs):
        pts = _cloud_points(m) if points is None else points(m, float(time_of_msg[j]), dropped)
        if pts is None:
            if points is None:
                dropped["PointCloud2 without float x, y, z fields"] = (
                    dropped.get("PointCloud2 without float x, y, z fields", 0) + 1
                )
            continue
        kept[j] = True
        nan = np.isnan(pts).any(axis=1)
        if nan.any():
            dropped["NaN point"] = dropped.get("NaN point", 0) + int(nan.sum())
        p = pts[~nan]
        times.append(np.full(len(p), time_of_msg[j]))
        frame.append(np.full(len(p), frame_of_msg[j], np.int32))
        with np.errstate(over="ignore"):  # beyond float32: inf, no return
            rng.append(np.hypot(p[:, 0], p[:, 1]).astype(np.float32))
        bearing.append(np.arctan2(p[:, 1], p[:, 0]).astype(np.float32))
        with np.errstate(over="ignore"):
            height.append(p[:, 2].astype(np.float32))

    def cat(parts, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

    first = _first_params(frame_of_msg, frames, lambda j: cloud_fields())
    if points is not None:  # a sensor only where some message held points (a colour camera's images: none)
        first = [f if kept[frame_of_msg == i].any() else {} for i, f in enumerate(first)]
    return Decoded(
        frames,
        first,
        cat(times, np.float64),
        cat(frame, np.int32),
        cat(rng, np.float32),
        cat(bearing, np.float32),
        dropped,
        zero,
        z=cat(height, np.float32),
    )


# ----------------------------------------------------------------------------
# Decoding a batch


def deserialize_all(path: str, topic: Topic, packed: Packed, log_s: np.ndarray) -> list:
    """Every message of ``packed`` as a rosbags object; an :class:`InputError` for one that does not decode."""
    out = []
    for i, t in enumerate(log_s):
        try:
            out.append(topic.deserialize(packed.raw(i)))
        except Exception as err:  # rosbags SerdeError, struct errors, bad lengths: corrupt data
            raise InputError(
                topic_where(path, topic), f"cannot decode {topic.msgtype} at log time {t:.6f} s ({err})"
            ) from None
    return out


def decode_readings(path: str, topic: Topic, raws, log_ns, *, bulk: bool = True) -> Decoded:
    """Decode a batch of Range, LaserScan or PointCloud2 messages of one topic.

    Parameters
    ----------
    path : str
        The log, for error messages.
    topic : Topic
        The topic the messages come from.
    raws : list of bytes, or Packed
        The serialised messages, in log order.
    log_ns : array_like of int, shape (n,)
        Their log times (ns), used where ``header.stamp`` is zero.
    bulk : bool
        Use the numpy decoder where the layout allows (``False`` forces the
        per-message rosbags decoder, for tests and benchmarks).

    Returns
    -------
    Decoded
    """
    packed = raws if isinstance(raws, Packed) else Packed.of(raws)
    log_s = ns_to_seconds(log_ns)
    where = topic_where(path, topic)
    if topic.msgtype in (RANGE, SCAN):
        cols = None
        decoder = topic.bulk_decoder if bulk else None
        if decoder is not None:
            try:
                cols = decoder(packed)
            except CorruptMessage as err:
                raise InputError(
                    where, f"corrupt {topic.msgtype} at log time {log_s[err.index]:.6f} s ({err})"
                ) from None
        if cols is None:
            msgs = deserialize_all(path, topic, packed, log_s)
            try:
                cols = (_objs_range if topic.msgtype == RANGE else _objs_scan)(msgs)
            except (AttributeError, TypeError, ValueError) as err:
                raise InputError(where, unexpected_content(topic, log_s, err)) from None
        return _range_decoded(cols, log_s) if topic.msgtype == RANGE else _scan_decoded(cols, log_s, where)
    if topic.msgtype in (CLOUD, IMAGE):
        msgs = deserialize_all(path, topic, packed, log_s)
        points = None
        if topic.msgtype == IMAGE:
            points = lambda m, t, dropped: depth_points(m, topic.camera, topic.name, where, t, dropped)  # noqa: E731
        try:
            return _cloud_decoded(msgs, log_s, points)
        except ValueError as err:
            raise InputError(where, str(err)) from None
        except (AttributeError, TypeError) as err:
            raise InputError(where, unexpected_content(topic, log_s, err)) from None
    raise InputError(where, f"message type {topic.msgtype} carries no range readings")


def unexpected_content(topic: Topic, log_s, err: Exception) -> str:
    """Why a decoded message lacks what its type should hold: the log's own definition of
    the type (its schema or connection header) is not ROS's."""
    t = (
        ""
        if not len(log_s)
        else (
            f" at log time {float(log_s[0]):.6f} s"
            if len(log_s) == 1
            else f" (messages from log time {float(log_s[0]):.6f} s)"
        )
    )
    if isinstance(err, AttributeError) and getattr(err, "name", None):
        return f"{topic.msgtype}{t} has no field '{err.name}' (the log's definition of the type differs from ROS's)"
    return f"unexpected {topic.msgtype} content{t} ({err})"

"""The first pass over a ROS log: everything but the readings themselves.

One pass over the selected topics (:class:`FirstPass`) counts every topic's
messages, decodes the readings in batches to learn the sensors (the fields
of each one's first message), the reading times and what was dropped, and
keeps the poses of every pose topic, the /tf links and the /tf_static mounts,
so that :func:`~certgrid.readers.roslog.build_log` can choose the pose source
and the sensors before any reading is handed over.  Pose messages are read in
bulk where their layout allows (:func:`~certgrid.readers.rosbulk.bulk_decoder_for`),
else (and transforms) message by message.  A pose's time is its
``header.stamp``, or the message's log time when the stamp is zero.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Iterator

import numpy as np

from .base import MAX_COORD, InputError, PoseTrack, coord_problem
from .mounttrack import MountTrack, quat_yaw
from .rosbulk import header_stamps
from .rosdecode import decode_readings, deserialize_all, unexpected_content
from .rospacked import Packed
from .rosposes import pose_of, pose_variance
from .rossource import Block, Source, Topic, batches, topic_where
from .rostf import STILL, constant_links, frame_name, yaw_from_quaternion
from .rostf import _still as _still_track
from .rostypes import ODOMETRY, RANGE, ns_to_seconds, stamp_seconds

__all__ = ["Series", "FirstPass", "add_counts"]


class Series:
    """Growing float64 columns (time, x, y, yaw, and the pose's variances where a message gives
    them: NaN where not)."""

    def __init__(self):
        self.cols = tuple(array("d") for _ in range(6))

    def add(self, t, x, y, yaw, var_xy=math.nan, var_yaw=math.nan):
        """Append one pose."""
        for col, v in zip(self.cols, (t, x, y, yaw, var_xy, var_yaw)):
            col.append(v)

    def extend(self, t, x, y, yaw, var_xy=None, var_yaw=None):
        """Append arrays."""
        nan = np.full(len(t), math.nan)
        for col, v in zip(
            self.cols, (t, x, y, yaw, nan if var_xy is None else var_xy, nan if var_yaw is None else var_yaw)
        ):
            col.frombytes(np.ascontiguousarray(v, dtype=np.float64).tobytes())

    def __len__(self):
        return len(self.cols[0])

    def track(self) -> PoseTrack:
        """The poses as a :class:`~certgrid.readers.base.PoseTrack`, sorted by time (stable); their
        variances kept where every pose has them and they are not all 0 (an unset covariance)."""
        a = [np.frombuffer(c, dtype=np.float64).copy() if len(c) else np.zeros(0) for c in self.cols]
        order = np.argsort(a[0], kind="stable")
        a = [v[order] for v in a]
        var = a[4:]
        known = len(a[0]) and all(np.isfinite(v).all() and (v >= 0).all() for v in var) and any(v.any() for v in var)
        return PoseTrack(*a[:4], *(var if known else (None, None)))


def add_counts(counts: dict, more: dict) -> None:
    """Add the counts ``more`` into ``counts`` (by reason)."""
    for k, v in more.items():
        counts[k] = counts.get(k, 0) + v


def _estimate(block: Block) -> int:
    """Rough number of readings in a block (for chunk sizes): a Range is one, a message of
    another type about one per 8 bytes."""
    if block.topic.msgtype == RANGE:
        return len(block)
    p = block.packed
    return int(np.maximum(1, (p.ends - p.starts) // 8).sum())


class FirstPass:
    """First pass over the log: everything but the readings themselves."""

    def __init__(
        self,
        source: Source,
        options,
        reading_topics: list[Topic],
        pose_topics: list[Topic],
        tf_topics: list[Topic],
        mount_topics: list[Topic],
    ):
        self.path = source.path
        self.messages: dict[str, int] = {}
        self.readings: dict[str, int] = {}
        self.stamp_zero: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.params: dict[tuple[str, str], dict] = {}
        # Reading times are kept, as (unique time, readings) per batch, only for a start/end
        # window, which needs them to count the readings inside it once the first time is known;
        # without one, the earliest time and the total are enough, so memory stays flat.
        self.window = options.start is not None or options.end is not None
        self.time_counts: list[tuple[np.ndarray, np.ndarray]] = []
        self.first_time = math.inf
        self.total = 0
        self.latest: dict[tuple[str, str], float] = {}  # each sensor's latest reading time so far
        self.back_times = array("d")  # readings after a clock jump back
        #: How far the reading messages' times (header stamps; the log time where 0) lie from
        #: their log times, (least, most) s; None where a block's stamps are not read in bulk.
        self.stamp_skew: tuple[float, float] | None = (math.inf, -math.inf)
        self.pose_series: dict[str, Series] = {}
        self.pose_frame: dict[str, str] = {}  # pose topic -> its poses' base frame
        self.fixed_frame: dict[str, str] = {}  # pose topic -> the frame its poses are in (header.frame_id)
        self.dynamic: dict[str, dict[tuple[str, str], Series]] = {}
        self.static: dict[str, tuple] = {}
        self.solid: dict[tuple[str, str], tuple] = {}  # /tf link -> its first (z, qx, qy, qz, qw)
        #: /tf link -> its (z, qx, qy, qz, qw) columns, in its Series' order: kept only for links
        #: that tilt or rise over the log (a nodding laser's), from the first such message on.
        self.turns: dict[tuple[str, str], tuple] = {}
        by_role = {
            t.name: r
            for r, ts in (
                ("readings", reading_topics),
                ("poses", pose_topics),
                ("tf", tf_topics),
                ("mounts", mount_topics),
            )
            for t in ts
        }
        wanted = reading_topics + pose_topics + tf_topics + mount_topics
        if not wanted:
            return
        stream = self._dispatch(source.blocks(wanted), by_role)
        for batch in batches(stream, options.chunk_size, _estimate):
            for topic, packed, log_ns in batch:
                self._readings(topic, packed, log_ns)

    def _dispatch(self, groups: Iterable[list[Block]], by_role: dict) -> Iterator[list[Block]]:
        """Count every block's messages; handle pose and tf blocks here, pass reading blocks on."""
        for group in groups:
            readings = []
            for block in group:
                topic = block.topic
                self.messages[topic.name] = self.messages.get(topic.name, 0) + len(block)
                role = by_role[topic.name]
                if role == "readings":
                    readings.append(block)
                else:
                    self._poses(block, role)
            if readings:
                yield readings

    def _poses(self, block: Block, role: str) -> None:
        """A block of pose messages in bulk where the layout allows, else (and transforms)
        message by message."""
        topic = block.topic
        log_s = ns_to_seconds(block.log_ns)
        decoder = topic.bulk_decoder if role == "poses" else None
        if decoder is not None:
            got = decoder(block.packed)
            if got is not None:
                self._pose_columns(topic, log_s, *got)
                return
        msgs = deserialize_all(self.path, topic, block.packed, log_s)
        for m, t in zip(msgs, log_s.tolist()):
            try:
                if role == "poses":
                    self._pose(topic, m, t)
                else:
                    self._transforms(topic, m, t, static=role == "mounts")
            except (AttributeError, TypeError, ValueError) as err:
                raise InputError(topic_where(self.path, topic), unexpected_content(topic, np.array([t]), err)) from None

    def _time(self, topic: Topic, header, log_s: float) -> float:
        t = stamp_seconds(header)
        if t == 0:
            if log_s != 0:  # a recording that starts at 0 has stamp 0 at its start
                self.stamp_zero[topic.name] = self.stamp_zero.get(topic.name, 0) + 1
            return log_s
        return t

    def _finite(self, pose: tuple) -> bool:
        """False (and counted) for a pose or transform with a NaN or infinite value, or a
        position beyond :data:`~certgrid.readers.base.MAX_COORD`."""
        if math.isfinite(pose[2]) and not coord_problem(pose[0]) and not coord_problem(pose[1]):
            return True
        add_counts(self.dropped, {"poses or transforms with a NaN, infinite or far-off value": 1})
        return False

    def _pose_columns(
        self,
        topic: Topic,
        log_s: np.ndarray,
        stamp: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        yaw: np.ndarray,
        child: str,
        fixed: str,
        var_xy: np.ndarray | None = None,
        var_yaw: np.ndarray | None = None,
    ) -> None:
        """:meth:`_pose` for a block's columns."""
        zero = stamp == 0
        if (zero & (log_s != 0)).any():  # a recording that starts at 0 has stamp 0 at its start
            self.stamp_zero[topic.name] = self.stamp_zero.get(topic.name, 0) + int((zero & (log_s != 0)).sum())
        t = np.where(zero, log_s, stamp)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(yaw) & (np.abs(x) <= MAX_COORD) & (np.abs(y) <= MAX_COORD)  # False for NaN
        if not ok.all():
            add_counts(self.dropped, {"poses or transforms with a NaN, infinite or far-off value": int((~ok).sum())})
        if ok.any():
            var = [None if v is None else v[ok] for v in (var_xy, var_yaw)]
            self.pose_series.setdefault(topic.name, Series()).extend(t[ok], x[ok], y[ok], yaw[ok], *var)
        if topic.name not in self.pose_frame and len(t):
            self.pose_frame[topic.name] = frame_name(child)
            self.fixed_frame[topic.name] = frame_name(fixed)

    def _pose(self, topic: Topic, m, log_s: float) -> None:
        t = self._time(topic, m.header, log_s)
        pose = pose_of(topic.msgtype, m)
        if self._finite(pose):
            self.pose_series.setdefault(topic.name, Series()).add(t, *pose, *pose_variance(topic.msgtype, m))
        if topic.name not in self.pose_frame:
            child = getattr(m, "child_frame_id", "") if topic.msgtype == ODOMETRY else ""
            self.pose_frame[topic.name] = frame_name(child)
            self.fixed_frame[topic.name] = frame_name(m.header.frame_id)

    def _transforms(self, topic: Topic, m, log_s: float, *, static: bool) -> None:
        edges = self.dynamic.setdefault(topic.name, {})
        for tr in m.transforms:
            parent, child = frame_name(tr.header.frame_id), frame_name(tr.child_frame_id)
            q, p = tr.transform.rotation, tr.transform.translation
            pose = (float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w))
            if not self._finite(pose):
                continue
            solid = (float(p.z), float(q.x), float(q.y), float(q.z), float(q.w))
            if not all(math.isfinite(v) for v in solid) or coord_problem(solid[0]):
                add_counts(self.dropped, {"poses or transforms with a NaN, infinite or far-off value": 1})
                continue
            if static:
                self.static[child] = (parent, *pose, *solid)
            else:
                edge = (parent, child)
                first = self.solid.setdefault(edge, solid)
                series = edges.setdefault(edge, Series())
                if edge in self.turns or _tilts(first, solid):
                    self._turn(edge, len(series), first, solid)
                series.add(self._time(topic, tr.header, log_s), *pose)

    def _turn(self, edge: tuple[str, str], before: int, first: tuple, solid: tuple) -> None:
        """Keep a link's 3-D part: its columns start with ``before`` copies of its first one."""
        if edge not in self.turns:
            self.turns[edge] = tuple(array("d", [v]) * before for v in first)
        for col, v in zip(self.turns[edge], solid):
            col.append(v)

    def _readings(self, topic: Topic, packed: Packed, log_ns: np.ndarray) -> None:
        d = decode_readings(self.path, topic, packed, log_ns)
        self._skew(topic, packed, log_ns)
        for i, frame in enumerate(d.frames):
            if d.first[i]:
                self.params.setdefault((topic.name, frame_name(frame)), d.first[i])
        self.readings[topic.name] = self.readings.get(topic.name, 0) + len(d.time)
        if d.stamp_zero:
            self.stamp_zero[topic.name] = self.stamp_zero.get(topic.name, 0) + d.stamp_zero
        add_counts(self.dropped, d.dropped)
        back = d.after_jump(topic.name, self.latest)
        if back.any():
            self.back_times.extend(d.time[back].tolist())
        if len(d.time):
            if self.window:
                self.time_counts.append(np.unique(d.time, return_counts=True))
            self.first_time = min(self.first_time, float(d.time.min()))
            self.total += len(d.time)

    def _skew(self, topic: Topic, packed: Packed, log_ns: np.ndarray) -> None:
        """Widen :attr:`stamp_skew` by a block's messages (their time as a window reads it)."""
        if self.stamp_skew is None or not len(log_ns):
            return
        stamp = header_stamps(packed, topic.encoding)
        if stamp is None:
            self.stamp_skew = None
            return
        log_s = ns_to_seconds(log_ns)
        skew = np.where(stamp == 0, log_s, stamp) - log_s
        if not np.isfinite(skew).all():
            self.stamp_skew = None
            return
        self.stamp_skew = (min(self.stamp_skew[0], float(skew.min())), max(self.stamp_skew[1], float(skew.max())))

    def reading_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Reading times and the readings at each; without a window, the earliest time and the total."""
        if not self.total:
            return np.zeros(0), np.zeros(0, np.int64)
        if not self.window:
            return np.array([self.first_time]), np.array([self.total], np.int64)
        return (np.concatenate([t for t, _c in self.time_counts]), np.concatenate([c for _t, c in self.time_counts]))

    def pose_tracks(self) -> dict[str, PoseTrack]:
        """``{topic: PoseTrack}`` of the pose topics' messages."""
        return {name: s.track() for name, s in self.pose_series.items()}

    def link_tracks(self) -> dict[str, dict[tuple[str, str], PoseTrack]]:
        """``{tf topic: {(parent, child): PoseTrack}}`` of the /tf links."""
        return {name: {e: s.track() for e, s in edges.items()} for name, edges in self.dynamic.items()}

    def still_links(self) -> dict[str, tuple]:
        """``{child: (parent, x, y, yaw, z, qx, qy, qz, qw)}`` of the /tf links that never change over the log (a
        tf1 static publisher's, many drivers'): mounts, where /tf_static has none."""
        still: dict[str, tuple] = {}
        for edges in self.link_tracks().values():
            still.update(constant_links({e: t for e, t in edges.items() if e not in self.turns}, self.solid))
        return still

    def moving_links(self, frames: set[str], bases: tuple[str, ...]) -> dict[str, tuple]:
        """``{child: (parent, MountTrack)}`` of the /tf links that change over the log (in x, y,
        yaw, or in height, roll or pitch), in 3-D: a moving mount's links.  Only the links on the
        chains from ``frames`` up to one of ``bases`` are made (memory for their messages only)."""
        parents = {child: parent for child, (parent, *_rest) in self.static.items()}
        for edges in self.dynamic.values():
            parents.update({c: p for p, c in edges})
        wanted = set()
        for frame in frames:
            f = frame
            while f in parents and f not in bases and (parents[f], f) not in wanted:
                wanted.add((parents[f], f))
                f = parents[f]
        out = {}
        for edges in self.dynamic.values():
            for edge, series in edges.items():
                if edge not in wanted:
                    continue
                track = series.track()
                if edge not in self.turns and _still_track(track):
                    continue
                order = np.argsort(np.frombuffer(series.cols[0], dtype=np.float64), kind="stable")
                if edge in self.turns:
                    z, *q = (np.frombuffer(c, dtype=np.float64)[order] for c in self.turns[edge])
                    quat = np.stack(q, axis=1)
                elif _level(self.solid[edge]):
                    z, quat = np.full(len(track), self.solid[edge][0]), quat_yaw(track.yaw)
                else:
                    z, quat = np.full(len(track), self.solid[edge][0]), np.tile(self.solid[edge][1:], (len(track), 1))
                xyz = np.stack([track.x, track.y, z], axis=1)
                out[edge[1]] = (edge[0], MountTrack(track.time, xyz, quat, (f"{edge[0]} -> {edge[1]}",), edge[0]))
        return out


def _level(solid: tuple) -> bool:
    """Whether a link's ``(z, qx, qy, qz, qw)`` turns about z only."""
    return abs(solid[1]) <= 1e-12 and abs(solid[2]) <= 1e-12


def _tilts(first: tuple, solid: tuple) -> bool:
    """Whether a /tf link's ``(z, qx, qy, qz, qw)`` differs from its first in a way its planar
    ``(x, y, yaw)`` does not tell: its height, roll or pitch (a level link turning about z only
    does not)."""
    if solid == first:
        return False
    return not (_level(first) and _level(solid) and abs(solid[0] - first[0]) <= STILL)

"""ROS logs to certgrid sensors, poses and readings: :func:`build_log`.

Shared by the MCAP reader (:mod:`certgrid.readers.mcaplog`) and the bag reader
(:mod:`certgrid.readers.rosbag`), which supply a
:class:`~certgrid.readers.rossource.Source` (topics, and their messages in
blocks); :func:`build_log` turns it into a :class:`~certgrid.readers.base.Log`:
a first pass now, the readings on demand.  The work is done by one module a
job:

- :mod:`~certgrid.readers.rostypes`: message type names, time stamps;
- :mod:`~certgrid.readers.rossource`: topics, blocks of messages, batches;
- :mod:`~certgrid.readers.rospacked`: messages in one buffer, vectorised field reads;
- :mod:`~certgrid.readers.rosbulk`: bulk numpy decoders of the standard layouts
  (:func:`~certgrid.readers.rosbulk.bulk_decoder_for`);
- :mod:`~certgrid.readers.rosdecode`: readings of a batch (bulk, else message by message);
- :mod:`~certgrid.readers.rossensors`: sensors (names, kinds, limits, mounts);
- :mod:`~certgrid.readers.rostf`: the tf tree (SE(2) chains, mounts);
- :mod:`~certgrid.readers.rosposes`: pose messages and the pose source;
- :mod:`~certgrid.readers.rosscan`: the first pass over the log.

``ReadOptions``
    ``topics`` selects the reading topics; a selected pose topic restricts the
    pose candidates to the selected ones (if none is selected, every pose topic
    and ``/tf`` stay candidates); ``/tf_static`` is always read for mounts.
    ``start``/``end`` are seconds from the earliest reading or pose time; they
    select readings, and poses in the window plus one pose either side of it
    (for interpolation at the edges).  ``extra["base_frame"]`` and
    ``extra["fixed_frame"]`` (:data:`FRAME_OPTIONS`, with or without a leading
    ``/``) name the robot's base frame and the frame the poses are in
    (:func:`~certgrid.readers.rostf.tf_track`); every ``/tf`` topic is read, as
    ``/tf_static`` is, for the links that never change (mounts).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from .base import (
    JUMP_DROPPED,
    NOT_SELECTED,
    OUTSIDE_WINDOW,
    InputError,
    Log,
    PoseTrack,
    Readings,
    clock_jump_mode,
    scan_cuts,
    sorted_chunks,
)
from .rosbulk import header_stamps
from .rosdecode import Decoded, decode_readings
from .rosdepth import DEPTH_STRIDES, DepthCamera, info_topic_for, read_intrinsics
from .rosposes import choose_pose, pose_candidates
from .rosscan import FirstPass, add_counts
from .rossensors import make_sensors, mount_bases, moving_mounts
from .rossource import Source, Topic, batches, topic_where
from .rostf import constant_links, frame_name
from .rostypes import (
    CAMERA_INFO,
    IMAGE,
    POSE_TYPES,
    READING_TYPES,
    TF_STATIC_TOPICS,
    TF_TYPES,
    ns_to_seconds,
    type_name,
)

__all__ = ["build_log"]


def _role(topic: Topic) -> str:
    """What certgrid reads a topic for: ``readings``, ``poses``, ``tf``, ``mounts`` or ``unused``."""
    if topic.msgtype in READING_TYPES:
        return "readings"
    if topic.msgtype in POSE_TYPES:
        return "poses"
    if topic.msgtype in TF_TYPES:
        return "mounts" if topic.name in TF_STATIC_TOPICS else "tf"
    if topic.msgtype == CAMERA_INFO:
        return "intrinsics"
    return "unused"


#: ``ReadOptions.extra`` keys naming frames: the robot's base frame and the fixed frame of the poses.
FRAME_OPTIONS = ("base_frame", "fixed_frame")


def frame_option(path: str, options, key: str) -> str | None:
    """The frame ``options.extra[key]`` names (without a leading ``/``), or None if not given."""
    value = options.extra.get(key)
    if value is None:
        return None
    if not isinstance(value, str) or not frame_name(value).strip():
        raise InputError(path, f"{key} {value!r} is not a frame name", params=(key,))
    return frame_name(value)


def _empty_track() -> PoseTrack:
    return PoseTrack(*(np.zeros(0, np.float64) for _ in range(4)))


def _select(source: Source, options) -> set[str]:
    """Validate ``options.topics`` against the log; the selected names."""
    names = {t.name for t in source.topics}
    selected = set(options.topics)
    for name in sorted(selected - names):
        raise InputError(source.path, f"topic {name} is not in the log (topics: {', '.join(sorted(names)) or 'none'})")
    for t in source.topics:
        if t.name not in selected:
            continue
        if _role(t) == "unused":
            raise InputError(
                topic_where(source.path, t),
                f"message type {type_name(t.msgtype)} is not a range, scan, point cloud or pose message certgrid reads",
            )
        if t.problem:
            raise InputError(topic_where(source.path, t), t.problem)
    return selected


def _window(t0: float, options) -> tuple[float, float]:
    lo = -math.inf if options.start is None else t0 + float(options.start)
    hi = math.inf if options.end is None else t0 + float(options.end)
    return lo, hi


def _readings_of(d: Decoded, topic: Topic, index: dict, lo: float, hi: float) -> Readings:
    lookup = np.array([index.get((topic.name, frame_name(f)), -1) for f in d.frames], np.int32)
    sensor = lookup[d.frame] if len(d.frame) else np.zeros(0, np.int32)
    keep = (d.time >= lo) & (d.time < hi) & (sensor >= 0)
    return Readings(
        d.time[keep],
        sensor[keep],
        d.range[keep],
        d.bearing[keep],
        None if d.offset is None else d.offset[keep],
        z=None if d.z is None else d.z[keep],
    )


#: A block is skipped only if its readings' times lie this far (s) outside the window: its stamps
#: are read here in bulk, and the decoder's own might round otherwise.
WINDOW_SLACK = 1e-6


def _may_hold(topic: Topic, packed, log_ns, lo: float, hi: float) -> bool:
    """Whether a block of reading messages may hold readings in [lo, hi): False only where their
    header stamps (the log time where a stamp is 0, as the decoder takes it) all lie outside."""
    if lo == -math.inf and hi == math.inf or topic.msgtype not in READING_TYPES:
        return True
    stamp = header_stamps(packed, topic.encoding)
    if stamp is None:
        return True
    t = np.where(stamp == 0, ns_to_seconds(log_ns), stamp)
    return bool(((t >= lo - WINDOW_SLACK) & (t < hi + WINDOW_SLACK)).any())


#: Seconds added on either side of the log-time window a part reads (:func:`_blocks_near`), beyond
#: :data:`WINDOW_SLACK`: float rounding of the skew between log times and stamps.
SKEW_SLACK = 1e-3


def _blocks_near(source: Source, topics: list[Topic], skew, lo: float, hi: float, drop: bool):
    """The blocks of ``topics`` a window [lo, hi) of reading times may draw on: where the source
    can pass over its stored blocks by log time (MCAP's chunk index, ``blocks_near``) and the
    first pass knows how far the readings' stamps lie from their log times (``skew``: least,
    most), only the blocks within [lo - most, hi - least) of log time, slack included (every
    block left out is one :func:`_may_hold` would leave out); else every block.  With
    ``drop`` every block is read: a reading before the window decides what is dropped in it."""
    near = getattr(source, "blocks_near", None)
    if drop or near is None or skew is None or not math.isfinite(skew[0]) or (lo == -math.inf and hi == math.inf):
        return source.blocks(topics)
    margin = WINDOW_SLACK + SKEW_SLACK
    return near(topics, lo - skew[1] - margin, hi - skew[0] + margin)


def _time_sorted(r: Readings) -> Readings:
    """``r`` sorted by time (stable); as it is if it already is (a log in time order: no copy)."""
    if np.all(r.time[1:] >= r.time[:-1]):
        return r
    return r.take(np.argsort(r.time, kind="stable"))


def _cameras(source: Source, readings: list[Topic], infos: list[Topic], options) -> None:
    """Each depth image topic's camera: the intrinsics of its CameraInfo topic's first message
    (:func:`~certgrid.readers.rosdepth.info_topic_for`) and the config's strides."""
    names = [t.name for t in infos]
    strides = tuple(options.extra.get(DEPTH_STRIDES, ()))
    for t in readings:
        if t.msgtype != IMAGE:
            continue
        name = info_topic_for(t.name, names)
        info = next((i for i in infos if i.name == name), None)
        intrinsics = None if info is None else read_intrinsics(source.path, source, info)
        expected = name or f"{t.name.rsplit('/', 1)[0] or ''}/camera_info"
        t.camera = DepthCamera(intrinsics, expected, strides)


def build_log(source: Source, options, *, fmt: str) -> Log:
    """Read a ROS log's topics into a :class:`Log` (first pass now, readings on demand).

    Parameters
    ----------
    source : Source
        The container (MCAP file, ROS 1 bag, ROS 2 bag folder).
    options : ReadOptions
        Topic selection, pose source, time window, chunk size, extras.
    fmt : str
        ``Log.format``, e.g. ``"mcap"``, ``"ros1 bag"``.
    """
    selected = _select(source, options)
    drop = clock_jump_mode(options) == "drop"
    usable = [t for t in source.topics if not t.problem]

    def chosen(role):
        return [t for t in usable if _role(t) == role]

    readings = [t for t in chosen("readings") if not selected or t.name in selected]
    poses_sel = [t for t in chosen("poses") + chosen("tf") if t.name in selected]
    pose_topics = [t for t in chosen("poses") if not poses_sel or t in poses_sel]
    tf_topics = [t for t in chosen("tf") if not poses_sel or t in poses_sel]
    mounts = chosen("mounts")
    _cameras(source, readings, chosen("intrinsics"), options)
    # every /tf topic is read: a link on it that never changes is a mount
    scan = FirstPass(source, options, readings, pose_topics, chosen("tf"), mounts)
    base, fixed = (frame_option(source.path, options, key) for key in FRAME_OPTIONS)
    links = scan.link_tracks()
    candidates, why_not = pose_candidates(
        pose_topics, tf_topics, scan.pose_tracks(), scan.pose_frame, scan.fixed_frame, links, scan.static, base, fixed
    )
    pose_name = choose_pose(source.path, candidates, why_not, options.pose_source)
    chosen_pose = candidates.get(pose_name)
    track, pose_desc, pose_frame = chosen_pose[:3] if chosen_pose else (_empty_track(), None, None)
    still = scan.still_links()
    sensors, index = make_sensors(scan.params, scan.static, pose_frame or base, still)
    unplaced = {s.frame_id for s in sensors if s.x is None and s.frame_id}
    turning = scan.moving_links(unplaced, mount_bases(pose_frame or base)) if unplaced else {}
    sensors, moving = moving_mounts(sensors, scan.static, still, turning, pose_frame or base)

    times, counts = scan.reading_times()
    whole = track

    def windowed(options) -> Log:
        """The log read with ``options`` (another time window): the first pass is not read again."""
        starts = [a.min() for a in (times, whole.time) if len(a)]
        t0 = float(min(starts)) if starts else 0.0
        lo, hi = _window(t0, options)
        inside = (times >= lo) & (times < hi)
        outside = int(counts[~inside].sum())
        skipped = dict(scan.dropped)
        if outside:
            skipped[OUTSIDE_WINDOW] = outside
        back = np.frombuffer(scan.back_times, dtype=np.float64)
        jumped = int(((back >= lo) & (back < hi)).sum())
        if drop and jumped:
            skipped[JUMP_DROPPED] = jumped
        track = whole.window(lo, hi) if (options.start is not None or options.end is not None) else whole

        def still_on(t: Topic) -> bool:
            """Whether /tf topic ``t`` has a link that never changes (a mount)."""
            return bool(constant_links(links.get(t.name, {})))

        topics = []
        for t in source.topics:
            entry = {
                "topic": t.name,
                "type": type_name(t.msgtype),
                "count": scan.messages.get(t.name, t.count if t.count is not None else 0),
            }
            role = _role(t)
            if t.problem:
                entry.update(used_as="skipped", why=t.problem)
            elif role == "readings":
                if t in readings:
                    entry.update(used_as="readings", readings=scan.readings.get(t.name, 0))
                else:
                    entry.update(used_as="skipped", why=NOT_SELECTED)
            elif role in ("poses", "tf"):
                if t.name == pose_name:
                    entry.update(used_as="poses")
                elif role == "tf" and any(s.source.get("x", "").startswith("tf ") for s in sensors) and still_on(t):
                    entry.update(used_as="mounts")  # not the pose source, but its unchanging links place sensors
                elif t not in pose_topics and t not in tf_topics:
                    entry.update(used_as="skipped", why=NOT_SELECTED)
                else:
                    entry.update(used_as="skipped", why=why_not.get(t.name, f"pose source is {pose_name}"))
            elif role == "mounts":
                entry.update(used_as="mounts")
            elif role == "intrinsics":
                entry.update(used_as="intrinsics")
            else:
                entry.update(used_as="skipped", why=f"{type_name(t.msgtype)} is not a message type certgrid reads")
            if scan.stamp_zero.get(t.name):
                entry["stamp_zero"] = scan.stamp_zero[t.name]
            if entry["used_as"] == "skipped" and entry["count"] and (role == "unused" or t.problem):
                add_counts(skipped, {"messages of unused or undecodable types": entry["count"]})
            topics.append(entry)

        chunk_size = max(1, int(options.chunk_size))
        per_msg = {
            t.name: max(1, scan.readings.get(t.name, 0) // max(1, scan.messages.get(t.name, 1))) for t in readings
        }
        path = source.path

        def chunks() -> Iterator[Readings]:
            if not readings or not sensors:
                return
            if jumped and not drop:
                yield from sorted_chunks(log_order, chunk_size)
            else:
                yield from log_order()

        def log_order() -> Iterator[Readings]:
            """Chunks in log order, each sorted by time; after a clock jump back, the readings
            earlier than their sensor's latest dropped if so asked."""
            carry: list[Readings] = []
            held = 0
            latest: dict[tuple[str, str], float] = {}
            stream = _blocks_near(source, readings, scan.stamp_skew, lo, hi, drop)
            for batch in batches(stream, chunk_size, lambda b: per_msg[b.topic.name] * len(b)):
                for topic, packed, log_ns in batch:
                    if not drop and not _may_hold(topic, packed, log_ns, lo, hi):
                        continue  # a window's part of the log: a block wholly outside is not decoded
                    d = decode_readings(path, topic, packed, log_ns)
                    if drop:
                        d = d.take(~d.after_jump(topic.name, latest))
                    r = _readings_of(d, topic, index, lo, hi)
                    if len(r):
                        carry.append(r)
                        held += len(r)
                if held >= chunk_size:
                    merged = _time_sorted(Readings.joined(carry))
                    cuts = scan_cuts(merged.time, chunk_size)
                    for a, b in zip(cuts[:-2], cuts[1:-1]):
                        yield merged.take(slice(a, b))
                    rest = merged.take(slice(cuts[-2], len(merged)))  # the last piece, scans whole, waits
                    carry, held = [rest], len(rest)
            if held:
                yield _time_sorted(Readings.joined(carry))

        return Log(
            path=source.path,
            format=fmt,
            sensors=sensors,
            poses=track,
            chunks=chunks,
            reading_count=int(counts[inside].sum()) - (jumped if drop else 0),
            topics=topics,
            skipped=skipped,
            reordered=0 if drop else jumped,
            pose_source=pose_desc,
            frame=(chosen_pose.fixed or None) if chosen_pose else None,
            reopen=windowed,
            moving_mounts=moving,
        )

    return windowed(options)

"""Sensors from ROS messages: their names, kinds, limits and mounts.

One sensor per (topic, ``header.frame_id``), named after the frame id (after
the topic where the frame id is empty, ``topic:frame`` where two topics share
a frame id).  Its fields come from its first message:

``sensor_msgs/Range``
    ``radiation_type`` ULTRASOUND (0) is kind ``sonar``, INFRARED (1) kind
    ``infrared``; a Range whose field of view is under 5 degrees
    (:data:`NARROW_FOV`) is kind ``infrared`` whatever its radiation type (a
    light beam: infrared, time of flight).  ``field_of_view`` is the full cone angle, so
    ``half_angle = field_of_view / 2``; ``min_range``/``max_range`` are taken
    from the sensor's first message.
``sensor_msgs/LaserScan``
    Kind ``laser``, half-angle 0, limits from ``range_min``/``range_max``.
``sensor_msgs/PointCloud2``
    Kind ``points``, half-angle 0.

A field that is NaN, infinite or out of its range is unknown (``None``): a
corrupt or placeholder value is not geometry, and the config must say.

Mounts
    From ``/tf_static``: the static chain from the pose source's base frame to
    the sensor frame (:func:`~certgrid.readers.rostf.static_mount`), in 3-D: a
    height, roll or pitch that is not 0 is the sensor's ``z``, ``roll``, ``pitch``.  Without
    it the mount is unknown (``None``) and comes from the config, unless the chain has /tf
    links that change over the log: a moving mount (:func:`moving_mounts`), its track in
    ``Log.moving_mounts``.
"""

from __future__ import annotations

import math

import numpy as np

from .base import MAX_COORD, MIN_HALF_ANGLE, Sensor, rpy_of
from .mounttrack import MOVING, MountTrack, moving_mount, quat_matrices
from .rostf import BASE_FRAMES, static_mount

__all__ = [
    "RADIATION_KINDS",
    "NARROW_FOV",
    "range_fields",
    "scan_fields",
    "cloud_fields",
    "sensor_names",
    "make_sensors",
    "moving_mounts",
    "moving_label",
    "mount_bases",
]

RADIATION_KINDS = {0: "sonar", 1: "infrared"}
#: A Range whose full cone is narrower than this (rad) is a light beam (infrared, time of flight),
#: whatever its ``radiation_type`` says: no ultrasound transducer is that narrow.
NARROW_FOV = math.radians(5.0)


def _f32_value(v) -> float:
    """A float32 field as the Python float of its shortest repr (0.02, not 0.0199999995)."""
    return float(str(np.float32(v)))


def _limit(v, low: float, high: float = math.inf, *, open_low: bool = False) -> float | None:
    """A sensor field of the log, or None (unknown: the config must say) if it is NaN,
    infinite or out of its range -- a corrupt or placeholder value is not geometry."""
    x = _f32_value(v)
    if not math.isfinite(x) or x > high or x < low or (open_low and x == low):
        return None
    return x


def range_fields(radiation, field_of_view, min_range, max_range) -> dict:
    """Sensor fields of a ``sensor_msgs/Range`` message's values (``radiation_type`` kept for the report)."""
    r = int(radiation)
    fov = _limit(field_of_view, 2 * MIN_HALF_ANGLE, math.pi)
    narrow = fov is not None and fov < NARROW_FOV
    return {
        "kind": "infrared" if narrow and r in RADIATION_KINDS else RADIATION_KINDS.get(r),
        "radiation_type": r,
        "narrow": narrow and r != 1,
        "half_angle": None if fov is None else fov / 2,
        "min_range": _limit(min_range, 0.0, MAX_COORD),
        "max_range": _limit(max_range, 0.0, MAX_COORD, open_low=True),
    }


def scan_fields(range_min, range_max) -> dict:
    """Sensor fields of a ``sensor_msgs/LaserScan`` message's values."""
    return {
        "kind": "laser",
        "half_angle": 0.0,
        "min_range": _limit(range_min, 0.0, MAX_COORD),
        "max_range": _limit(range_max, 0.0, MAX_COORD, open_low=True),
    }


def cloud_fields() -> dict:
    """Sensor fields of a ``sensor_msgs/PointCloud2`` (none come from the message)."""
    return {"kind": "points", "half_angle": 0.0}


def sensor_names(keys: list[tuple[str, str]]) -> list[str]:
    """Sensor names of ``(topic, frame_id)`` keys: the frame id, ``topic:frame`` where a frame id
    is on several topics, the topic where it is empty."""
    frames = [f for _t, f in keys]
    names = []
    for topic, frame in keys:
        if not frame:
            names.append(topic)
        elif frames.count(frame) > 1:
            names.append(f"{topic}:{frame}")
        else:
            names.append(frame)
    return names


def _mount(static: dict, still: dict, frame: str, bases: tuple[str, ...]) -> tuple[tuple | None, str]:
    """A sensor frame's mount below ``bases`` and where it came from: /tf_static's links, else
    with the /tf links that never change (``still``); ``(None, "")`` if neither places it."""
    if not frame:
        return None, ""
    mount = static_mount(static, frame, bases)
    if mount is not None:
        return mount, "the pose frame" if frame == mount[3] else f"tf_static {mount[3]} -> {frame}"
    mount = static_mount({**still, **static}, frame, bases)
    if mount is not None:
        return mount, f"tf {mount[3]} -> {frame} (a transform that never changes)"
    return None, ""


def make_sensors(
    params: dict, static: dict, pose_frame: str | None, still: dict | None = None
) -> tuple[list[Sensor], dict]:
    """The sensors of a log and each one's index, ``{(topic, frame): index}``.

    Parameters
    ----------
    params : dict
        ``{(topic, frame_id): fields}`` from each sensor's first message
        (:func:`range_fields`, :func:`scan_fields`, :func:`cloud_fields`).
    static : dict
        ``{child: (parent, x, y, yaw, z, qx, qy, qz, qw)}`` of the /tf_static links, for mounts.
    pose_frame : str or None
        The pose source's base frame (else any of :data:`~certgrid.readers.rostf.BASE_FRAMES`).
    still : dict, optional
        ``{child: (parent, x, y, yaw, z, qx, qy, qz, qw)}`` of the /tf links that never change: mounts where
        /tf_static has none.
    """
    keys = sorted(params)
    bases = (pose_frame,) if pose_frame else BASE_FRAMES
    sensors = []
    for (topic, frame), name in zip(keys, sensor_names(keys)):
        p = params[(topic, frame)]
        log = f"log {topic}"
        source = {"name": f"{log} header.frame_id" if frame else log}
        fields = {}
        for key in ("kind", "half_angle", "min_range", "max_range"):
            if p.get(key) is not None:
                fields[key] = p[key]
                source[key] = log
        if "radiation_type" in p:
            narrow = ", field_of_view under 5 deg: a light beam" if p.get("narrow") else ""
            source["kind"] = f"{log} (radiation_type {p['radiation_type']}{narrow})"
            source["half_angle"] = f"{log} (field_of_view / 2)"
        mount, via = _mount(static, still or {}, frame, bases)
        if mount is not None:
            fields.update(x=mount[0], y=mount[1], yaw=mount[2])
            source.update(x=via, y=via, yaw=via)
            solid = {k: v for k, v in zip(("z", "roll", "pitch"), mount[4:7]) if v != 0.0}
            fields.update(solid)
            source.update({k: via for k in solid})
        sensors.append(Sensor(name, topic=topic, frame_id=frame or None, source=source, **fields))
    return sensors, {key: i for i, key in enumerate(keys)}


def mount_bases(pose_frame: str | None) -> tuple[str, ...]:
    """The frames a mount's chain ends at: the pose source's base frame, else :data:`BASE_FRAMES`."""
    return (pose_frame,) if pose_frame else BASE_FRAMES


def moving_label(track: MountTrack, frame: str) -> str:
    """Where a moving mount comes from, for ``certgrid info``: its chain, its moving links, its span."""
    t0, t1 = track.span
    links = ", ".join(track.moving)
    return f"tf {track.base} -> {frame}{MOVING}{links}: {len(track)} transforms over {t0:.3f}..{t1:.3f} s)"


def moving_mounts(
    sensors: list[Sensor], static: dict, still: dict, moving: dict, pose_frame: str | None
) -> tuple[list[Sensor], dict[str, MountTrack]]:
    """The sensors with moving mounts placed, and their mount tracks by sensor name.

    A sensor that no static chain places (``x`` unknown) but whose frame hangs below the base
    frame by a chain with a /tf link that changes (``moving``: ``{child: (parent,
    MountTrack)}``) gets a :class:`~certgrid.readers.mounttrack.MountTrack`
    (:func:`~certgrid.readers.mounttrack.moving_mount`); its ``x, y, yaw, z, roll, pitch`` are
    the mount at the track's first time (what a report shows), labelled as moving.
    """
    bases = mount_bases(pose_frame)
    fixed = {**still, **static}
    out, tracks = [], {}
    for s in sensors:
        track = (
            None if s.x is not None or not s.frame_id or not moving else moving_mount(fixed, moving, s.frame_id, bases)
        )
        if track is None or not len(track):
            out.append(s)
            continue
        roll, pitch, yaw = rpy_of(quat_matrices(track.quat[:1])[0])
        x, y, z = (float(v) for v in track.xyz[0])
        values = {"x": x, "y": y, "yaw": yaw, "z": z, "roll": roll, "pitch": pitch}
        out.append(s.merged(values, moving_label(track, s.frame_id)))
        tracks[s.name] = track
    return out, tracks

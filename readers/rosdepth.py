"""Depth images (``sensor_msgs/Image`` with its ``sensor_msgs/CameraInfo``) as point readings.

A depth image's pixel ``(u, v)`` (column, row; ``(0, 0)`` the top-left pixel's centre, as
``image_geometry`` and ``depth_image_proc`` take it) of depth ``d`` is the point

    X = (u - cx) d / fx,   Y = (v - cy) d / fy,   Z = d

in the image's optical frame (``header.frame_id``: x right, y down, z forward), with ``fx, fy,
cx, cy`` from the camera's ``K`` (``[fx 0 cx; 0 fy cy; 0 0 1]``).  It becomes a reading as a
PointCloud2 point does (:mod:`certgrid.readers.rosdecode`): ``range = hypot(X, Y)``,
``bearing = atan2(Y, X)``, ``z = Z``, so the frame's 3-D mount (from tf: an optical frame's
roll -90 deg, yaw -90 deg) places it; a pixel at ``(cx, cy)`` is straight ahead at ``d``.

Encodings: ``16UC1`` (and ``mono16``) are millimetres, ``32FC1`` metres.  A pixel of 0 or
NaN has no data; so has ``32FC1``'s +-inf (REP 118: out of range, which gives no direction a
reading could clear along): such pixels are skipped and counted.  Only every ``stride``-th
row and column is read (rows and columns ``0, stride, 2 stride, ...``; the sensor's ``stride``
in the config, default :data:`DEFAULT_STRIDE`).

The CameraInfo of ``/ns/image_raw`` is the first message on ``/ns/camera_info`` (ROS's
convention: one namespace a camera), else on the log's only CameraInfo topic.  An image of
another encoding (a colour camera's ``rgb8``) is skipped and counted: it is not a depth image.
A depth image without a CameraInfo, with a CameraInfo whose size or ``K`` does not fit it, or
whose ``data`` is not ``step x height`` bytes with ``step`` at least a row, is an
:class:`~certgrid.readers.base.InputError` naming the file and the topic.
"""

from __future__ import annotations

import math
import posixpath
from dataclasses import dataclass

import numpy as np

from .base import InputError
from .rostypes import CAMERA_INFO, IMAGE

__all__ = [
    "DEFAULT_STRIDE",
    "MAX_STRIDE",
    "DEPTH_STRIDES",
    "ENCODINGS",
    "Intrinsics",
    "DepthCamera",
    "info_topic_for",
    "read_intrinsics",
    "stride_for",
    "depth_points",
    "stride_problem",
]

#: Every 4th row and column by default: a 640 x 480 image gives 160 x 120 = 19,200 points, a
#: pixel 2.3 cm wide at 3 m for a 525 px focal length, still under a 5 cm voxel out to 6 m.
DEFAULT_STRIDE = 4
MAX_STRIDE = 1024
#: ``ReadOptions.extra`` key: ``((name, topic, frame_id, stride), ...)`` of the config's sensor tables.
DEPTH_STRIDES = "depth_strides"
#: Depth encodings and the metres of one unit: 16-bit millimetres, 32-bit float metres.
ENCODINGS = {"16UC1": ("u2", 1e-3), "mono16": ("u2", 1e-3), "32FC1": ("f4", 1.0)}
#: How pixels without a depth are counted (``Log.skipped``).
NO_DATA = "depth pixel without data (0, NaN or inf)"


@dataclass(frozen=True)
class Intrinsics:
    """A camera's pinhole intrinsics (pixels) and image size (0: not given), from its CameraInfo."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    topic: str  # the CameraInfo topic


@dataclass(frozen=True)
class DepthCamera:
    """What decoding an Image topic needs: its intrinsics (None: the log has no CameraInfo for it),
    the CameraInfo topic expected, and the config's strides."""

    intrinsics: Intrinsics | None
    expected: str
    strides: tuple = ()


def info_topic_for(image_topic: str, info_topics: list[str]) -> str | None:
    """The CameraInfo topic of an image topic: its namespace's ``camera_info``, else the only one."""
    sibling = posixpath.join(posixpath.dirname(image_topic) or "/", "camera_info")
    if sibling in info_topics:
        return sibling
    return info_topics[0] if len(info_topics) == 1 else None


def read_intrinsics(path: str, source, info) -> Intrinsics | None:
    """The intrinsics of the first message on CameraInfo topic ``info`` (None if it has none)."""
    for group in source.blocks([info]):
        for block in group:
            if not len(block):
                continue
            where = f"{path}: topic {info.name}"
            try:
                m = info.deserialize(block.packed.raw(0))
                k = np.asarray(m.k if hasattr(m, "k") else m.K, np.float64).ravel()
                width, height = int(m.width), int(m.height)
            except Exception as err:  # a corrupt or foreign CameraInfo
                raise InputError(where, f"cannot decode {CAMERA_INFO} ({err})") from None
            if len(k) != 9 or not np.isfinite(k).all() or not (k[0] > 0 and k[4] > 0):
                raise InputError(where, f"CameraInfo K {k.tolist()[:9]} has no positive finite fx, fy")
            return Intrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]), width, height, info.name)
    return None


def stride_for(strides, topic: str, frame: str) -> int:
    """The stride the config gives the sensor of ``(topic, frame)`` (by its name, ``topic:frame``,
    or the table's ``topic`` / ``frame_id``), else :data:`DEFAULT_STRIDE`."""
    bare = frame.lstrip("/")
    for name, t, f, stride in strides:
        if name.lstrip("/") in (bare, f"{topic}:{frame}", topic) and name:
            return int(stride)
        if (t is not None or f is not None) and t in (None, topic) and (f is None or f.lstrip("/") == bare):
            return int(stride)
    return DEFAULT_STRIDE


def _pixels(m, where: str, t: float) -> tuple[np.ndarray, float] | None:
    """The image's raw depths (rows, cols; a view of its data) and the metres of one unit, or
    None for a non-depth encoding."""
    enc = str(m.encoding)
    if enc not in ENCODINGS:
        return None
    kind, unit = ENCODINGS[enc]
    h, w, step = int(m.height), int(m.width), int(m.step)
    size = np.dtype(kind).itemsize
    data = np.asarray(m.data, np.uint8).ravel()
    if step < w * size or len(data) != step * h:
        raise InputError(
            where,
            f"{IMAGE.replace('/msg/', '/')} at {t:.6f} s ({enc}, {w} x {h}, step {step}) holds {len(data):,} bytes; "
            f"it needs step at least {w * size} and step x height = {step * h:,} bytes",
        )
    dtype = np.dtype(kind).newbyteorder(">" if m.is_bigendian else "<")
    rows = data.reshape(h, step)[:, : w * size]
    return np.ascontiguousarray(rows).view(dtype), unit


def depth_points(m, camera: DepthCamera, topic: str, where: str, t: float, dropped: dict) -> np.ndarray | None:
    """One depth image's points, float64 (n, 3) in its optical frame (see the module docstring);
    None for an image that is not a depth image (counted in ``dropped``)."""
    raw = _pixels(m, where, t)
    if raw is None:
        reason = f"{IMAGE.replace('/msg/', '/')} of encoding {str(m.encoding)[:20]!r} (not a depth image)"
        dropped[reason] = dropped.get(reason, 0) + 1
        return None
    k = None if camera is None else camera.intrinsics
    if k is None:
        expected = camera.expected if camera else "camera_info"
        raise InputError(where, f"depth image ({m.encoding}) has no sensor_msgs/CameraInfo (expected on {expected})")
    h, w = raw[0].shape
    if (k.width and k.width != w) or (k.height and k.height != h):
        raise InputError(where, f"depth image is {w} x {h} but its CameraInfo on {k.topic} is {k.width} x {k.height}")
    s = stride_for(camera.strides, topic, str(m.header.frame_id))
    v, u = np.mgrid[0:h:s, 0:w:s]
    d = raw[0][::s, ::s].astype(np.float64) * raw[1]  # only the pixels read are converted
    ok = np.isfinite(d) & (d > 0)
    if (~ok).any():
        dropped[NO_DATA] = dropped.get(NO_DATA, 0) + int((~ok).sum())
    d, u, v = d[ok], u[ok].astype(np.float64), v[ok].astype(np.float64)
    return np.stack([(u - k.cx) * d / k.fx, (v - k.cy) * d / k.fy, d], axis=1)


def stride_problem(value) -> str | None:
    """Why a config ``stride`` is not a whole number from 1 to :data:`MAX_STRIDE`, or None."""
    if not (math.isfinite(value) and value == int(value) and 1 <= value <= MAX_STRIDE):
        return f"must be a whole number from 1 to {MAX_STRIDE}"
    return None

"""The tf tree: robot poses from chains of /tf links, sensor mounts from /tf_static (or /tf).

A ``tf2_msgs/TFMessage`` (or ROS 1's ``tf/tfMessage``) on ``/tf`` gives a pose
track: the chain from the fixed frame (the tree's root, e.g. ``map -> odom ->
base_footprint``, or the ``fixed_frame`` asked for) to the base frame,
composed in SE(2) (:func:`~certgrid.readers.base.compose_se2`); upper links of
the chain are interpolated at the times of its densest moving link, and times
outside a moving link's span are dropped, never extrapolated
(:func:`tf_track`).

The base frame is the ``base_frame`` asked for, else found from the tree
(:func:`find_base`): the first of :data:`BASE_NAMES` that hangs below a moving
link, by name or after a namespace (``robot1/base_link``), else the one frame
at the bottom of the moving links (``odom -> body``) that hangs below no such frame (a nodding
laser below ``base_link`` is a part of the robot, never its base).

A sensor's mount is the chain of static links from the pose source's base
frame to the sensor frame (:func:`static_mount`): ``/tf_static`` links, and
the ``/tf`` links that never change over the log (:func:`constant_links`: a
tf1 ``static_transform_publisher``, many drivers); without one the mount is
unknown (``None``) and comes from the config.  Mounts are 3-D: a link is
``(parent, x, y, yaw, z, qx, qy, qz, qw)`` (its translation and quaternion), and
a chain whose upper links are level is composed in SE(2) as the poses are (its
height summed, the last link's roll and pitch kept), any other chain with
rotation matrices; the mount then keeps its height, roll and pitch.
A chain with a /tf link that changes is a moving mount
(:func:`~certgrid.readers.mounttrack.moving_mount`): its transforms over time.

Yaw is the rotation about z of the links' quaternions
(:func:`yaw_from_quaternion`); frame names are compared without a leading
``/`` (:func:`frame_name`), so ROS 1's ``/base_link`` is ``base_link``.
"""

from __future__ import annotations

import math

import numpy as np

from .base import PoseTrack, compose_se2, rpy_of

__all__ = [
    "BASE_FRAMES",
    "BASE_NAMES",
    "yaw_from_quaternion",
    "frame_name",
    "constant_links",
    "find_base",
    "tf_track",
    "static_mount",
    "quaternion_matrix",
    "LEVEL_LINK",
]

#: Robot base frames, in order of preference (mounts are found below these when nothing else says).
BASE_FRAMES = ("base_footprint", "base_link")
#: Names of a base frame, in order of preference, alone or after a namespace (``robot1/base_link``).
BASE_NAMES = (*BASE_FRAMES, "body")
#: A /tf link whose values spread less than this (m, rad) over the log never changes: a mount.
STILL = 1e-9


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a unit quaternion, radians in [-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


#: The 3-D part ``(z, qx, qy, qz, qw)`` of a link that is level at height 0.
LEVEL_LINK = (0.0, 0.0, 0.0, 0.0, 1.0)


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The float64 3 x 3 rotation of a quaternion (normalised first; a zero one is the identity)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        return np.eye(3)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def _link_level(link: tuple) -> bool:
    """Whether a link ``(parent, x, y, yaw, z, qx, qy, qz, qw)`` turns about z only."""
    if len(link) < 9:
        return True
    qx, qy = link[5], link[6]
    return abs(qx) <= 1e-12 and abs(qy) <= 1e-12


def frame_name(name: str) -> str:
    """A tf frame id without its leading ``/`` (ROS 1 logs may write ``/base_link``)."""
    return name.lstrip("/")


def _still(track: PoseTrack) -> bool:
    """Whether a link's values never change (one message, or all equal)."""
    if len(track) < 2:
        return True
    return all(float(np.ptp(v)) <= STILL for v in (track.x, track.y, np.cos(track.yaw), np.sin(track.yaw)))


def constant_links(dynamic: dict, solid: dict | None = None) -> dict:
    """``{child: (parent, x, y, yaw, z, qx, qy, qz, qw)}`` of the /tf links ``{(parent, child):
    PoseTrack}`` that never change; ``solid`` holds each link's first ``(z, qx, qy, qz, qw)``
    (missing: level at height 0)."""
    solid = solid or {}
    return {
        child: (parent, float(t.x[0]), float(t.y[0]), float(t.yaw[0]), *solid.get((parent, child), LEVEL_LINK))
        for (parent, child), t in dynamic.items()
        if len(t) and _still(t)
    }


def _chain(parents: dict, base: str, fixed: str | None = None) -> list[tuple[str, str]]:
    """Edges ``(parent, child)`` from ``base`` up to the root (or up to ``fixed``)."""
    edges, frame, seen = [], base, {base}
    while frame in parents and frame != fixed:
        parent = parents[frame]
        if parent in seen:
            break  # a loop in a broken tree
        edges.append((parent, frame))
        seen.add(parent)
        frame = parent
    return edges


def _named(frames: list[str], name: str) -> list[str]:
    return [f for f in frames if f == name or f.endswith("/" + name)]


def _below_base(parents: dict, frame: str) -> bool:
    """Whether ``frame`` hangs below a frame named as a base (:data:`BASE_NAMES`): a part of the
    robot on a moving mount (a nodding laser), never the robot's own base."""
    return any(_named([p], name) for p, _c in _chain(parents, frame) for name in BASE_NAMES)


def find_base(parents: dict, moving: set) -> tuple[str | None, str]:
    """The base frame of a tree (``{child: parent}``) whose ``moving`` edges move: the first of
    :data:`BASE_NAMES` below a moving edge (alone or namespaced), else the one frame at the
    bottom of the moving edges below none of those.  ``(frame, "")``, or ``(None, why)``."""
    below = sorted(f for f in parents if any(e in moving for e in _chain(parents, f)))
    for name in BASE_NAMES:
        found = _named(below, name)
        if len(found) == 1:
            return found[0], ""
        if found:
            return None, f"several base frames ({', '.join(found)}): base_frame chooses one"
    tops = {p for p, _c in moving}
    bottoms = sorted({c for _p, c in moving if c not in tops and not _below_base(parents, c)})
    if len(bottoms) == 1:
        return bottoms[0], ""
    if bottoms:
        return (
            None,
            f"no {' or '.join(BASE_NAMES)} frame, and moving frames {', '.join(bottoms)}: base_frame chooses one",
        )
    return None, f"no moving transform chain to {' or '.join(BASE_FRAMES)}"


def _link(track: PoseTrack, times: np.ndarray, still: bool) -> tuple[tuple, np.ndarray | None]:
    """A link's pose at ``times`` and which times lie in its span (None: all, a constant link)."""
    if still:
        n = len(times)
        return (np.full(n, track.x[0]), np.full(n, track.y[0]), np.full(n, track.yaw[0])), None
    x, y, yaw, inside = track.at(times)
    return (x, y, yaw), inside


def tf_track(
    dynamic: dict, static: dict, base: str | None = None, fixed: str | None = None
) -> tuple[PoseTrack, list[str]] | str:
    """Base-frame poses in the fixed frame from /tf (moving) and /tf_static links.

    Parameters
    ----------
    dynamic : dict
        ``{(parent, child): PoseTrack}`` of /tf links.
    static : dict
        ``{child: (parent, x, y, yaw)}`` of /tf_static links.
    base, fixed : str, optional
        The base frame (default: :func:`find_base`) and the frame the poses are in (default: the root).

    Returns
    -------
    (PoseTrack, frames) or str
        The track and the chain's frames from the fixed frame to the base, or why there is none.
    """
    parents = {child: parent for child, (parent, *_xyz) in static.items()}
    parents.update({child: parent for parent, child in dynamic})
    still = {e for e, t in dynamic.items() if _still(t)}
    if base is None:
        base, why = find_base(parents, (set(dynamic) - still) or set(dynamic))
        if base is None:
            return why
    edges = _chain(parents, base, fixed)
    chain = " -> ".join([edges[-1][0], *(c for _p, c in reversed(edges))]) if edges else base
    if not edges:
        return f"no transform to the base frame {base}"
    if fixed is not None and edges[-1][0] != fixed:
        return f"the fixed frame {fixed} is not above {base} (chain {chain})"
    links = [e for e in edges if e in dynamic]
    if not links:
        return f"no moving transform in the chain {chain}"
    moving = [e for e in links if e not in still] or links
    times = dynamic[max(moving, key=lambda e: len(dynamic[e]))].time
    keep = np.ones(len(times), bool)
    pose = (np.zeros(len(times)), np.zeros(len(times)), np.zeros(len(times)))
    for edge in reversed(edges):  # from the fixed frame down
        if edge in dynamic:
            link, inside = _link(dynamic[edge], times, edge in still)
            if inside is not None:
                keep &= inside
        else:
            link = tuple(static[edge[1]][1:4])
        pose = compose_se2(pose, link)
    frames = [edges[-1][0]] + [child for _parent, child in reversed(edges)]
    x, y, yaw = (np.asarray(v, np.float64)[keep] for v in pose)
    return PoseTrack(times[keep].copy(), x, y, yaw), frames


def static_mount(static: dict, frame: str, bases: tuple[str, ...]):
    """Mount ``(x, y, yaw, base, z, roll, pitch)`` of ``frame`` below one of ``bases`` via
    static links ``{child: (parent, x, y, yaw, z, qx, qy, qz, qw)}``, or None."""
    if frame in bases:
        return 0.0, 0.0, 0.0, frame, 0.0, 0.0, 0.0
    chain, f = [], frame
    seen = {frame}
    while f in static:
        link = static[f]
        chain.append(link)
        if link[0] in bases:
            m = _composed(list(reversed(chain)))
            return (*m[:3], link[0], *m[3:])
        if link[0] in seen:
            break
        seen.add(link[0])
        f = link[0]
    return None


def _composed(links: list[tuple]) -> tuple[float, ...]:
    """``(x, y, yaw, z, roll, pitch)`` of a chain of links from the base down.

    Where every link but the last is level the chain is composed in SE(2), as the poses are
    (so that a planar mount is what it always was), its height summed and the last link's
    roll and pitch kept; otherwise in 3-D."""
    if all(_link_level(k) for k in links[:-1]):
        pose = (0.0, 0.0, 0.0)
        for k in links:
            pose = compose_se2(pose, tuple(k[1:4]))
        z = sum(float(k[4]) for k in links if len(k) >= 9)
        last = links[-1]
        roll, pitch = (0.0, 0.0) if _link_level(last) else rpy_of(quaternion_matrix(*last[5:9]))[:2]
        return float(pose[0]), float(pose[1]), float(pose[2]), z, _clean(roll), _clean(pitch)
    rot, t = np.eye(3), np.zeros(3)
    for k in links:
        t = t + rot @ np.array([k[1], k[2], k[4]], np.float64)
        rot = rot @ quaternion_matrix(*k[5:9])
    roll, pitch, yaw = rpy_of(rot)
    return float(t[0]), float(t[1]), yaw, float(t[2]), _clean(roll), _clean(pitch)


def _clean(angle: float) -> float:
    """An angle of a composed mount with float rounding (1e-15 rad) taken as the 0 it stands for."""
    return 0.0 if abs(angle) < 1e-12 else angle

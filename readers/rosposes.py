"""The robot's poses: which messages give them, and which one source the log's track comes from.

Poses
    ``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``,
    ``geometry_msgs/PoseWithCovarianceStamped`` (yaw from the quaternion,
    :func:`pose_of`) and ``tf2_msgs/TFMessage`` or tf1's ``tf/tfMessage`` on
    ``/tf`` (the chain from the fixed frame to the base frame,
    :func:`~certgrid.readers.rostf.tf_track`).  With a ``fixed`` frame asked
    for, a pose topic whose ``header.frame_id`` is another frame is no candidate.
Pose source
    ``ReadOptions.pose_source`` names one candidate (``/tf`` or a pose topic).
    By default: the ``/tf`` chain if there is one, else odometry, else
    ``PoseWithCovarianceStamped``, else ``PoseStamped`` (odometry before the
    localisation topics because it is dense and continuous; a sparse
    ``/amcl_pose`` is a poor track to interpolate), the most messages first
    among topics of one type (:func:`choose_pose`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .base import InputError, PoseTrack
from .rossource import Topic
from .rostf import tf_track, yaw_from_quaternion
from .rostypes import ODOMETRY, POSE_COV, POSE_TYPES, type_name

__all__ = ["pose_of", "pose_variance", "Candidate", "pose_candidates", "choose_pose"]


def pose_of(msgtype: str, m) -> tuple[float, float, float]:
    """``(x, y, yaw)`` of a decoded Odometry, PoseWithCovarianceStamped or PoseStamped message."""
    pose = m.pose.pose if msgtype in (ODOMETRY, POSE_COV) else m.pose
    p, q = pose.position, pose.orientation
    return float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w)


def pose_variance(msgtype: str, m) -> tuple[float, float]:
    """``(var_xy, var_yaw)`` of an Odometry or PoseWithCovarianceStamped message's covariance (row
    major x, y, z, roll, pitch, yaw: the mean of entries 0 and 7, and entry 35); NaN for a
    message without one."""
    c = getattr(m.pose, "covariance", None) if msgtype in (ODOMETRY, POSE_COV) else None
    if c is None or len(c) != 36:  # a Foxglove Odometry read as ROS's has none
        return math.nan, math.nan
    return (float(c[0]) + float(c[7])) / 2, float(c[35])


class Candidate(NamedTuple):
    """A usable pose source: its track, how the report names it, its base frame, its rank (lowest first),
    and the fixed frame its poses are in (the tf tree's root, or a pose topic's ``header.frame_id``)."""

    track: PoseTrack
    description: str
    frame: str
    rank: tuple[int, int]
    fixed: str = ""


def pose_candidates(
    pose_topics: list[Topic],
    tf_topics: list[Topic],
    tracks: dict[str, PoseTrack],
    frames: dict[str, str],
    fixed_frames: dict[str, str],
    dynamic: dict[str, dict],
    static: dict,
    base: str | None = None,
    fixed: str | None = None,
) -> tuple[dict[str, Candidate], dict[str, str]]:
    """Every usable pose source, and why each other one is not.

    Parameters
    ----------
    pose_topics, tf_topics : list of Topic
        The candidate pose topics and /tf topics.
    tracks : dict
        ``{topic: PoseTrack}`` of the pose topics' messages.
    frames : dict
        ``{topic: base frame}`` of the pose topics (Odometry's ``child_frame_id``, else ``""``).
    fixed_frames : dict
        ``{topic: frame}`` the pose topics' poses are in (their ``header.frame_id``).
    dynamic : dict
        ``{tf topic: {(parent, child): PoseTrack}}`` of the /tf links.
    static : dict
        ``{child: (parent, x, y, yaw)}`` of the /tf_static links.
    base, fixed : str, optional
        The base frame of a /tf chain (default: found from the tree) and the frame every pose
        source's poses must be in (default: the tree's root, or any).

    Returns
    -------
    candidates : dict
        ``{topic: Candidate}``.
    why_not : dict
        ``{topic: reason}`` of the topics that are no candidate.
    """
    out, why_not = {}, {}
    for t in tf_topics:
        found = tf_track(dynamic.get(t.name, {}), static, base, fixed)
        if isinstance(found, str):
            why_not[t.name] = found
            continue
        track, chain = found
        out[t.name] = Candidate(track, f"{t.name} ({' -> '.join(chain)})", chain[-1], (0, -len(track)), chain[0])
    for t in pose_topics:
        track = tracks.get(t.name)
        if track is None or not len(track):
            why_not[t.name] = "no messages"
            continue
        in_frame = fixed_frames.get(t.name, "")
        if fixed is not None and in_frame != fixed:
            why_not[t.name] = f"its poses are in {in_frame or 'no named frame'}, not the fixed frame {fixed}"
            continue
        rank = (1 + POSE_TYPES.index(t.msgtype), -len(track))
        description = f"{t.name} ({type_name(t.msgtype)})"
        out[t.name] = Candidate(track, description, frames.get(t.name, ""), rank, in_frame)
    return out, why_not


def choose_pose(path: str, candidates: dict[str, Candidate], why_not: dict[str, str], wanted: str | None) -> str | None:
    """The pose source's topic: ``wanted`` if given (an :class:`InputError` if it is no candidate),
    else the best-ranked candidate; None if there is none."""
    if wanted is not None:
        if wanted in candidates:
            return wanted
        if wanted in why_not:
            raise InputError(path, f"pose source {wanted}: {why_not[wanted]}")
        raise InputError(
            path,
            f"pose source {wanted} is not a pose topic of the log "
            f"(candidates: {', '.join(sorted(candidates)) or 'none'})",
        )
    if not candidates:
        return None
    return min(candidates, key=lambda name: (candidates[name].rank, name))

"""What makes a map suspect: one line each, for the report's ``warnings`` and the command line.

A map can come out of a build without an error and still be wrong: every scan at one pose or one
time, most readings no-returns, almost nothing occupied, poses that jump farther than a robot
moves between scans, parts of a log whose pose-change gates each start afresh.
:func:`track_warnings` looks at a pose track (``certgrid info`` needs no map for it),
:func:`map_warnings` at a built map and its counts.  ``strict=True`` turns them into
an error (:class:`SuspectMap`).
"""

from __future__ import annotations

import numpy as np

from certgrid.readers.base import InputError, PoseTrack

__all__ = [
    "SuspectMap",
    "track_warnings",
    "map_warnings",
    "MANY",
    "JUMP_M",
    "JUMP_FACTOR",
    "NO_RETURN_SHARE",
    "SPREAD_SHARE",
    "OCCUPIED_SHARE",
    "OCCUPIED",
]

#: So many poses (or scans) at one pose or one time is no accident.
MANY = 10
#: A step between consecutive poses is a jump when over JUMP_M metres and JUMP_FACTOR times the
#: median step (a robot moves a few centimetres between scans; a corrected track does not jump).
JUMP_M = 1.0
JUMP_FACTOR = 20.0
#: Warn when over this share of the readings are no-returns.
NO_RETURN_SHARE = 0.5
#: Warn when over this share of a sensor's readings are no-returns spread over many ranges.
SPREAD_SHARE = 0.05
#: Warn when under this share of the observed cells (or under MANY cells) are occupied.
OCCUPIED_SHARE = 0.001
#: The occupancy from which a cell counts as occupied (the PGM's occupied threshold).
OCCUPIED = 0.65
NO_RETURN = "no return (at or beyond max range)"
GATE = "pose-change gate"


class SuspectMap(InputError):
    """A build with ``strict=True`` whose map has warnings; ``warnings`` lists them."""

    def __init__(self, where: str, warnings: list[str]):
        super().__init__(where, f"suspect map (strict): {'; '.join(warnings)}", params=("strict",))
        self.warnings = list(warnings)

    def __reduce__(self):
        return type(self), (self.where, self.warnings), {"param": self.param}


def _median(a: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D float array, the same value (the two middle values' mean
    for an even count), without the import of numpy.ma its first call makes."""
    n, k = len(a), len(a) // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    part = np.partition(a, [k - 1, k])
    return float((part[k - 1] + part[k]) / 2)


def track_warnings(poses: PoseTrack) -> list[str]:
    """Warnings about a pose track: one distinct pose or one time stamp for many poses, jumps.

    Parameters
    ----------
    poses : PoseTrack
        The robot poses, time-ordered.

    Returns
    -------
    list of str
        One line each; empty for a plausible track.
    """
    n = len(poses)
    out = []
    if n < 2:
        return out
    # counted without np.unique, whose first call imports numpy.ma (some 12 ms of a build's start)
    one_pose = all(bool((v == v[0]).all()) for v in (poses.x, poses.y, poses.yaw))
    if n >= MANY and one_pose:
        out.append(f"one distinct pose for {n:,} poses: the map is seen from one place")
    ordered = np.sort(poses.time)
    times = 1 + int(np.count_nonzero(ordered[1:] != ordered[:-1]))
    if n >= MANY and times <= 2:
        out.append(
            f"{times} distinct time stamp{'s' if times != 1 else ''} for {n:,} poses: "
            "readings are placed at one or two poses"
        )
    step = np.hypot(np.diff(poses.x), np.diff(poses.y))
    moving = step[step > 0]
    if len(moving):
        limit = max(JUMP_M, JUMP_FACTOR * _median(moving))
        jumps = np.flatnonzero(step > limit)
        if len(jumps):
            k = int(jumps[np.argmax(step[jumps])])
            out.append(
                f"poses jump farther than the robot could move: {len(jumps):,} step{'s' if len(jumps) != 1 else ''} "
                f"over {limit:.2f} m (the largest {step[k]:.2f} m, after pose {k:,} at {poses.time[k]:.3f} s)"
            )
    return out


def map_warnings(info: dict, occupancy: np.ndarray, observed: np.ndarray) -> list[str]:
    """Warnings about a built map: most readings no-returns, almost no occupied cells.

    Parameters
    ----------
    info : dict
        The map's report (``readings``; ``no_returns`` when the pipeline counted them).
    occupancy, observed : ndarray
        The map's occupancy probabilities and observed mask.
    """
    out = []
    r = info.get("readings") or {}
    total = int(r.get("total") or 0)
    no_returns = info.get("no_returns")
    if no_returns is None:
        no_returns = int((r.get("discarded") or {}).get(NO_RETURN, 0))
    if total and no_returns > NO_RETURN_SHARE * total:
        out.append(f"most readings are no-returns ({no_returns:,} of {total:,}): check max_range")
    spread = {n: b for n, b in (info.get("beyond_max_range") or {}).items() if b["readings"] > SPREAD_SHARE * b["of"]}
    if len(spread) == 1:
        ((name, b),) = spread.items()
        code = b.get("code_m")
        keeps = f"sensors.{name}.max_range = {b['to_m']:g}, or --max-range {b['to_m']:g}, keeps them"
        if code is not None and code >= b["to_m"]:  # the spread lies below the no-return value
            keeps += f" and leaves out the no-return value near {code:g} m"
        out.append(
            f"{b['readings']:,} readings of {name} at or beyond its max range ({b['max_range_m']:g} m) lie "
            f"from {b['from_m']:g} to {b['to_m']:g} m, not at one no-return value: real returns? ({keeps})"
        )
    elif spread:
        names = ", ".join(list(spread)[:3]) + (", ..." if len(spread) > 3 else "")
        b = list(spread.values())
        out.append(
            f"{sum(x['readings'] for x in b):,} readings of {len(spread)} sensors ({names}) at or beyond their max "
            f"range lie from {min(x['from_m'] for x in b):g} to {max(x['to_m'] for x in b):g} m, not at one "
            f"no-return value: real returns? (max_range {max(x['to_m'] for x in b):g}, or --max-range "
            f"{max(x['to_m'] for x in b):g}, keeps them)"
        )
    gated = int((r.get("discarded") or {}).get(GATE, 0))
    parts = int((info.get("engine") or {}).get("parts_with_readings") or 1)
    if gated and parts > 1:  # a part does not inherit the gate's last pose from the part before
        out.append(
            f"built in {parts} parts with the pose-change gate on ({gated:,} readings skipped): each part's "
            "gate starts afresh at its cut, so the map can differ from one build's (set robot.min_translation "
            "and robot.min_rotation_deg to 0, or build in one part)"
        )
    seen = int(np.count_nonzero(observed))  # count_nonzero: several times quicker than a bool sum
    occupied = int(np.count_nonzero(observed & (occupancy >= OCCUPIED)))
    if seen and (occupied < MANY or occupied < OCCUPIED_SHARE * seen):
        out.append(f"almost no occupied cells ({occupied:,} of {seen:,} observed)")
    return out

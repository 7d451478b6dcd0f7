"""From a Log to placed 3-D rays: every reading as a ray in the map frame, for a voxel grid.

    readers -> Log -> [this module] -> Rays3D -> voxel grid (fusion/voxels.py)

The robot pose is planar (x, y, yaw at the reading's measured time, z = 0: the pose track's
own, linear in x, y and shortest arc in yaw, never extrapolated); the sensor's mount is 3-D
(x, y, z, roll, pitch, yaw, :func:`~certgrid.readers.base.rotation_rpy`); a reading's end point
is ``(r cos b, r sin b, z)`` in the sensor frame (:class:`~certgrid.readers.base.Readings`), so a
planar scanner on a tilted mount gives 3-D rays and a cloud's points keep their height.  The
pose and range checks and their counters are the 2-D pipeline's (:func:`fusion.pipeline._checked`),
with the range taken as the point's 3-D distance ``hypot(r, z)``.  A sensor on a moving mount
(``Log.moving_mounts``: a nodding laser) is placed by its mount at each reading's measured time
(:func:`_moved`); readings outside its mount track's span are dropped, never extrapolated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from certgrid.readers.base import CONE_KINDS, Log, Sensor, rotation_rpy
from certgrid.readers.mounttrack import MOUNT_SPAN, moving_track

from .pipeline import _checked, _Counts
from .types import Rays3D

__all__ = ["RayCounts", "CONE_DROPPED", "placed_rays", "readings_report"]

#: The counters :func:`placed_rays` fills in (total, used, dropped by reason, first and last
#: time, no-returns): the 2-D pipeline's.
RayCounts = _Counts
#: What readings of cone sensors (sonar, infrared) are counted as: a lobe is no ray.
CONE_DROPPED = "cone sensor (sonar, infrared): not a ray"


def readings_report(counts: RayCounts) -> dict:
    """The report's ``readings`` of these counts: ``{"total", "used", "discarded": {reason: n}}``."""
    return {"total": counts.total, "used": counts.used, "discarded": dict(counts.dropped)}


def mounts(sensors: list[Sensor]) -> tuple[np.ndarray, np.ndarray]:
    """Every sensor's mount in the robot frame: float64 translations (s, 3) and rotations
    ``Rz(yaw) Ry(pitch) Rx(roll)`` (s, 3, 3); unknown fields (None) are 0."""
    t = np.array([[s.x or 0.0, s.y or 0.0, s.z or 0.0] for s in sensors], np.float64).reshape(-1, 3)
    rot = np.array([rotation_rpy(s.roll or 0.0, s.pitch or 0.0, s.yaw or 0.0) for s in sensors], np.float64)
    return t, rot.reshape(-1, 3, 3)


def scan_ids(time: np.ndarray, sensor: np.ndarray, first: int) -> np.ndarray:
    """int64 scan numbers of time-ordered readings, from ``first`` on: a new scan wherever the
    (sensor, message time) pair changes (a chunk's readings are sorted by it first)."""
    if not len(time):
        return np.zeros(0, np.int64)
    new = np.ones(len(time), bool)
    new[1:] = (time[1:] != time[:-1]) | (sensor[1:] != sensor[:-1])
    return first - 1 + np.cumsum(new, dtype=np.int64)


def sensor_points(r: np.ndarray, b: np.ndarray, z: np.ndarray, reach: np.ndarray, beyond: np.ndarray) -> np.ndarray:
    """float64 (n, 3) end points in the sensor frame: ``(r cos b, r sin b, z)``, a no-return's
    (``beyond``) cut to ``reach`` along its direction (an infinite range: the level direction
    ``(cos b, sin b, 0)``)."""
    r = r.astype(np.float64)
    with np.errstate(invalid="ignore"):  # inf * 0: a no-return's, replaced below
        p = np.stack([r * np.cos(b), r * np.sin(b), z], axis=1)
    if beyond.any():
        finite = np.isfinite(r)
        level = np.stack([np.cos(b), np.sin(b), np.zeros(len(b))], axis=1)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            dist = np.linalg.norm(np.where(finite[:, None], p, 0.0), axis=1)
            unit = np.where(finite[:, None] & (dist[:, None] > 0), p / dist[:, None], level)
        p = np.where(beyond[:, None], unit * reach[:, None], p)
    return p


def placed_rays(
    log: Log,
    sensors: list[Sensor],
    *,
    max_range: float | None = None,
    max_pose_gap: float | None = None,
    counts: RayCounts | None = None,
) -> Iterator[Rays3D]:
    """Every ray reading of ``log`` placed in 3-D, chunk by chunk (time order).

    Parameters
    ----------
    log : Log
        The opened log (its poses and readings).
    sensors : list of Sensor
        The resolved sensors (:func:`~certgrid.fusion.pipeline.resolve_sensors`), by index.
    max_range : float, optional
        Caps every sensor's max range (m): readings at or beyond it are no-returns, as if it were
        the sensor's own (OctoMap's ``maxrange`` of ``insertPointCloud``).
    max_pose_gap : float, optional
        Readings between poses further apart than this (s) are dropped.
    counts : RayCounts, optional
        Filled with the counts (total, used, dropped by reason, no-returns) as the rays are read.

    Yields
    ------
    Rays3D
        Per chunk: origin ``p_r + Rz(yaw_r) t_m``, end ``p_r + Rz(yaw_r) (t_m + R_m q)`` with
        ``q = (r cos b, r sin b, z)`` ([OccGridSlides]: a ray from the sensor to the return);
        a no-return (range infinite or its 3-D distance at or beyond max range; kept by
        ``no_return = "clear"``, else dropped and counted) ends at max range, ``hit`` False.
        Scans are numbered per (sensor, message time), across chunks.  No pose-change gate and
        no height band (the band is the 2-D projection's); cone sensors are dropped, counted
        under :data:`CONE_DROPPED`.
    """
    if max_range is not None:
        sensors = [
            dataclasses.replace(s, max_range=min(s.max_range, max_range)) if s.max_range is not None else s
            for s in sensors
        ]
    counts = RayCounts() if counts is None else counts
    t_m, r_m = mounts(sensors)
    cone = np.array([s.kind in CONE_KINDS for s in sensors], bool)
    tracks = {i: t for i, s in enumerate(sensors) if (t := moving_track(log, s)) is not None}
    next_scan = 0
    for chunk in log.chunks():
        if not len(chunk):
            continue
        order = np.lexsort((chunk.sensor, chunk.time))  # stable: a message's points keep their order
        if (np.diff(order) != 1).any():
            chunk = chunk.take(order)
        scan = scan_ids(chunk.time, chunk.sensor, next_scan)
        next_scan = int(scan[-1]) + 1
        z = np.zeros(len(chunk)) if chunk.z is None else chunk.z.astype(np.float64)
        with np.errstate(over="ignore", invalid="ignore"):
            dist = np.hypot(chunk.range.astype(np.float64), z)
        checked = _checked(log, sensors, chunk, dist, counts, max_pose_gap)
        if checked is None:
            continue
        rx, ry, ryaw, rmax, beyond, keep = checked
        is_cone = cone[chunk.sensor]
        counts.drop(CONE_DROPPED, int((keep & is_cone).sum()))
        idx = np.flatnonzero(keep & ~is_cone)
        if not len(idx):
            continue
        k = chunk.sensor[idx]
        tk, rk = t_m[k], r_m[k]
        if tracks:
            idx, k, tk, rk = _moved(tracks, chunk.measured[idx], idx, k, tk, rk, counts)
            if not len(idx):
                continue
        counts.used += len(idx)
        q = sensor_points(chunk.range[idx], chunk.bearing[idx].astype(np.float64), z[idx], rmax[idx], beyond[idx])
        local_end = tk + np.einsum("nij,nj->ni", rk, q)
        c, s = np.cos(ryaw[idx]), np.sin(ryaw[idx])
        base = np.stack([rx[idx], ry[idx], np.zeros(len(idx))], axis=1)
        yield Rays3D(
            chunk.time[idx],
            k,
            scan[idx],
            base + _turned(c, s, tk),
            base + _turned(c, s, local_end),
            ~beyond[idx],
        )


def _moved(tracks: dict, measured: np.ndarray, idx, k, tk, rk, counts: RayCounts):
    """The readings ``idx`` (sensors ``k``, mounts ``tk``, ``rk``) with each moving-mount
    sensor's mount at its measured time (:meth:`~certgrid.readers.mounttrack.MountTrack.at`:
    linear in translation, slerp in rotation); those outside its track's span dropped, counted
    under :data:`~certgrid.readers.mounttrack.MOUNT_SPAN`."""
    tk, rk = tk.copy(), rk.copy()
    keep = np.ones(len(idx), bool)
    for i, track in tracks.items():
        mine = np.flatnonzero(k == i)
        if not len(mine):
            continue
        when, back = np.unique(measured[mine], return_inverse=True)  # a scan's beams share a time
        xyz, rot, inside = track.at(when)
        tk[mine], rk[mine] = xyz[back], rot[back]
        keep[mine[~inside[back]]] = False
    counts.drop(MOUNT_SPAN, int((~keep).sum()))
    return idx[keep], k[keep], tk[keep], rk[keep]


def _turned(c: np.ndarray, s: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points ``p`` (n, 3) turned about z by the angles whose cosines and sines are ``c, s``."""
    return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)

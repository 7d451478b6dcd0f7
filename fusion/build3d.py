"""A log's 3-D certainty grid: the log opened and its sensors resolved as a 2-D build does, every
ray reading placed in 3-D (:func:`~certgrid.fusion.pipeline3d.placed_rays`) and integrated into
a voxel grid (:func:`~certgrid.fusion.voxels.integrate_rays`), with its report.

    BuildOptions + log path -> prepare_build -> placed_rays -> integrate_rays -> VoxelMap
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

from certgrid.readers.base import certgrid_version, file_digest

from . import METHODS
from .build import peak_rss_bytes
from .options import BuildOptions, check_3d
from .pipeline import NoReadings, method_params, why_no_map
from .pipeline3d import RayCounts, placed_rays, readings_report
from .prepare import prepare_build
from .suspect import SuspectMap, track_warnings
from .types import Rays3D, VoxelMap
from .voxels import integrate_rays

__all__ = ["build_log_3d"]


def height_band(sensors) -> tuple[float | None, float | None]:
    """The heights a 2-D projection of the grid keeps: from the lowest ``z_min`` to the highest
    ``z_max`` the sensors have (``--z-min`` / ``--z-max`` or the config's; None: unbounded)."""
    lows = [s.z_min for s in sensors]
    highs = [s.z_max for s in sensors]
    low = None if not lows or None in lows else min(lows)
    high = None if not highs or None in highs else max(highs)
    return low, high


def _timed(rays: Iterator[Rays3D], clock: list[float]) -> Iterator[Rays3D]:
    """``rays``, the time spent making each chunk (reading and placing) added to ``clock[0]``."""
    while True:
        t0 = time.perf_counter()
        try:
            chunk = next(rays)
        except StopIteration:
            clock[0] += time.perf_counter() - t0
            return
        clock[0] += time.perf_counter() - t0
        yield chunk


def build_log_3d(log_path: str, options: BuildOptions = BuildOptions()) -> VoxelMap:
    """The voxel grid of one log, with its report in ``vmap.info``.

    Parameters
    ----------
    log_path : str
        A log certgrid reads (as for :func:`~certgrid.fusion.build.build_log`).
    options : BuildOptions
        ``method`` (bayes, dempster or fuzzy), config, ``resolution`` (the voxel edge), reading
        window, ``max_range``, ``max_pose_gap``, ``max_cells`` (voxels allocated), ``strict``.

    Returns
    -------
    VoxelMap
        Its ``info``: ``inputs``, ``method``, ``parameters``, ``sensors``, ``readings`` (total,
        used, discarded by reason), ``counts`` (rays, hits, scans, voxel updates, voxels,
        allocated), ``timings`` (read and place, integrate, build), ``memory``, ``allocated``,
        ``kernel`` (the voxel kernel that ran) and ``warnings``.

    Raises
    ------
    InputError
        Bad input as for a 2-D build; a calculus or option a 3-D grid does not take; over
        ``max_cells``.  With ``strict``, a map with warnings (:class:`SuspectMap`).
    """
    t_start = time.perf_counter()
    check_3d(options)
    prepared = prepare_build(log_path, options, planar=False)
    log, cfg = prepared.log, prepared.config
    where = prepared.config_path or "config"
    params = method_params(METHODS[options.method], prepared.sensors, prepared.given, where)
    resolution = float(options.resolution or cfg.resolution)
    counts = RayCounts()
    clock = [0.0]
    rays = placed_rays(
        log, prepared.sensors, max_range=options.max_range, max_pose_gap=options.max_pose_gap, counts=counts
    )
    vmap = integrate_rays(_timed(rays, clock), options.method, params or [{}], resolution, options.max_cells)
    readings = readings_report(counts)
    problem = why_no_map(readings, (counts.first, counts.last), log.poses, log.skipped)
    if problem:
        raise NoReadings(log.path, problem, readings, (counts.first, counts.last))
    t = vmap.info["timings"]
    warnings = [*log.warnings, *track_warnings(log.poses)]
    digest = file_digest(log_path) if log_path != "-" and os.path.exists(log_path) else {}
    vmap.info.update(
        {
            "version": certgrid_version(),
            "inputs": [{"path": log.path, "format": log.format, **digest}],
            "config": None if prepared.config_path is None else {"path": prepared.config_path},
            "parameters": params[0]
            if len(params) <= 1 or all(p == params[0] for p in params)
            else {s.name: p for s, p in zip(prepared.sensors, params)},
            "sensors": [{k: v for k, v in s.__dict__.items() if v is not None} for s in prepared.sensors],
            "readings": readings,
            "no_returns": counts.no_returns,
            "timings": {
                "read_s": clock[0],
                "integrate_s": t["integrate_s"] - clock[0],
                "finish_s": t["finish_s"],
                "build_s": time.perf_counter() - t_start,
            },
            "memory": {"peak_rss_bytes": peak_rss_bytes()},
            "frame": log.frame,
            "pose_source": log.pose_source,
            "band": height_band(prepared.sensors),
            "warnings": warnings,
        }
    )
    if options.strict and warnings:
        raise SuspectMap(log.path, warnings)
    return vmap

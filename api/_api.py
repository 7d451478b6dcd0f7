"""The functions of the public API that are more than a name for a library function."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable, Sequence

from certgrid.analysis.fuse import fuse_files
from certgrid.fusion.build import build_from_arrays, build_log
from certgrid.fusion.options import BuildOptions
from certgrid.fusion.types import MapResult, VoxelMap
from certgrid.readers.base import Sensor
from certgrid.readers.mapfile import Map

__all__ = ["build_map", "build_map_from_arrays", "fuse_maps"]


def _options(options: BuildOptions | None, settings: dict) -> BuildOptions:
    return BuildOptions(**settings) if options is None else dataclasses.replace(options, **settings)


def build_map(
    log: str | os.PathLike,
    *,
    options: BuildOptions | None = None,
    progress: Callable[[int], object] | None = None,
    **settings,
) -> MapResult:
    """The map of one log, as ``certgrid build LOG`` makes it.

    Parameters
    ----------
    log : str or path
        A CSV log, an MCAP file, a ROS 1 bag, a ROS 2 bag folder or a CARMEN log (plain or
        ``.gz``); the format is found by sniffing the file. A config beside the log
        (``LOG``'s stem + ``.toml``) is used unless ``config_path`` says otherwise.
    options : BuildOptions, optional
        Every build setting at once; ``settings`` given beside it override its fields.
    progress : callable, optional
        Called with the number of readings integrated since its last call.
    **settings
        Fields of :class:`BuildOptions`: ``method="dempster"``, ``resolution=0.05``,
        ``fusion="sensor"``, ``max_range=20.0``, ``start=10.0``, ``end=20.0`` ...

    Returns
    -------
    MapResult
        ``occupancy`` (float32 [row, col], row 0 at the lowest y), ``observed``, the
        calculus's ``layers``, the cell lattice ``grid`` and the report in ``info``.

    Raises
    ------
    InputError
        The log, its config or a setting is unusable; the message names the file (and the
        line or key) and the problem.
    """
    return build_log(os.fspath(log), _options(options, settings), progress=progress)


def build_map_from_arrays(
    poses,
    readings,
    sensors: Sequence[Sensor] | None = None,
    *,
    options: BuildOptions | None = None,
    progress: Callable[[int], object] | None = None,
    **settings,
) -> MapResult:
    """The map of a pose track and range readings held in numpy arrays.

    Parameters
    ----------
    poses : mapping of str to array_like
        ``time`` (s), ``x``, ``y`` (m) and ``yaw`` (rad) of the robot, one value per pose.
    readings : mapping of str to array_like
        ``time`` (s), ``sensor`` (a name in ``sensors``, or an index into it), ``range`` (m)
        and optionally ``bearing`` (rad, from the sensor's axis: one beam of a scanner).
    sensors : sequence of Sensor, optional
        Each sensor's kind, mount and limits; without them a ``config_path`` setting must
        give them.
    options, progress, **settings
        As for :func:`build_map`.

    Returns
    -------
    MapResult
        The map the same readings give from a log file.
    """
    return build_from_arrays(poses, readings, sensors, _options(options, settings), progress=progress)


def fuse_maps(maps: Iterable[Map | MapResult | str | os.PathLike], **rule) -> MapResult:
    """One map from several maps of one calculus, by the calculus's map-combining rule.

    Parameters
    ----------
    maps : iterable of Map or str or path
        certgrid NPZ maps (paths, or maps from :func:`certgrid.load_map`) on one cell lattice;
        their extents may differ.
    **rule
        ``method``, ``prior``, ``rule`` (``"independent"`` or ``"reinforce"``), ``threshold``,
        ``band``, ``max_cells``, as for ``certgrid fuse``.

    Returns
    -------
    MapResult
        The fused map, on the grid covering every input.
    """
    return fuse_files(maps, **rule)


def build_voxels(log: str | os.PathLike, *, options: BuildOptions | None = None, **settings) -> VoxelMap:
    """The 3-D voxel grid of one log, as ``certgrid build LOG --3d`` makes it (bayes, dempster or
    fuzzy; ``settings`` as for :func:`build_map`, ``resolution`` the voxel edge).  Its ``info``
    is the report; an :class:`~certgrid.readers.base.InputError` for a log, setting or calculus a
    voxel grid cannot use."""
    from certgrid.fusion.build3d import build_log_3d

    return build_log_3d(os.fspath(log), _options(options, settings))


def save_voxels(
    vmap: VoxelMap, stem: str | os.PathLike, formats: Sequence[str] = ("npz", "pgm", "png", "json"), *, overwrite=False
) -> list[str]:
    """Write a voxel grid's files at ``stem`` as ``certgrid build --3d`` does (``STEM.npz`` and
    ``STEM.bt`` with npz, the 2-D projection over the report's height band with pgm, the
    height map and slices with png, the report with json), all or none; the paths written."""
    from certgrid.readers import atomic
    from certgrid.writers.render3d import render_3d

    stem = os.fspath(stem)
    files = render_3d(vmap, stem, list(formats), z_band=tuple(vmap.info.get("band", (None, None))))
    atomic.write_outputs(files, overwrite=overwrite)
    return list(files)

"""A simulated 3-D run written as a log, with its ground truth beside it.

:func:`simulate3d_log` is ``certgrid simulate --world3d``:
:func:`~certgrid.readers.world3d.simulate3d` drives the sensor through the world,
:func:`~certgrid.readers.recording.write_log` writes the clouds (MCAP, ROS 1 or ROS 2 bag),
the world's :func:`~certgrid.analysis.compare3d.truth_voxels` go to ``STEM-truth.npz``
(a voxel NPZ, :mod:`certgrid.writers.voxels`) and the sensor's max range and 2-D height band to
``STEM.toml`` (:func:`~certgrid.readers.world3d.sensor_config`, the config ``certgrid build``
reads beside a log), all or none.
"""

from __future__ import annotations

import os

from certgrid.fusion.types import VoxelMap
from certgrid.readers import atomic
from certgrid.readers.base import InputError
from certgrid.readers.recording import NO_HEIGHTS, Recording, check_log, log_format, log_target, write_log
from certgrid.readers.world3d import World3D, named_world, sensor_config, simulate3d

from .compare3d import truth_voxels

__all__ = ["TRUTH_RESOLUTION", "truth_file", "config_file", "simulate3d_log"]

#: Voxel edge (m) of the truth written beside a log: the build's default resolution.
TRUTH_RESOLUTION = 0.1


def _stem(path: str, fmt: str) -> str:
    base = log_target(path, fmt)
    return base if fmt == "ros2" else os.path.splitext(base)[0]


def truth_file(path: str, fmt: str) -> str:
    """``run-truth.npz`` beside ``run.mcap``, ``run.bag`` or the ROS 2 bag folder ``run/``."""
    return _stem(path, fmt) + "-truth.npz"


def config_file(path: str, fmt: str) -> str:
    """``run.toml`` beside the log: the config ``certgrid build`` reads by itself."""
    return _stem(path, fmt) + ".toml"


def simulate3d_log(
    world: World3D | str,
    output: str,
    fmt: str | None = None,
    *,
    sensor: str = "depth",
    storage: str = "sqlite3",
    compress: bool = False,
    overwrite: bool = False,
    truth_resolution: float = TRUTH_RESOLUTION,
    **run,
) -> tuple[Recording, VoxelMap, list[str]]:
    """Simulate ``sensor`` in ``world`` and write the log and its truth (``run``: the keyword
    arguments of :func:`~certgrid.readers.world3d.simulate3d`: path, loop, speed, rate, noise, seed).

    Returns
    -------
    (Recording, VoxelMap, list of str)
        The run, its truth (:func:`truth_voxels` over the world's bounds at
        ``truth_resolution``), and the files written: the log, the truth, the config.
    """
    from certgrid.writers.npz import npz_bytes
    from certgrid.writers.voxels import voxel_arrays

    fmt = fmt if fmt is not None else log_format(output)
    world = named_world(world) if isinstance(world, str) else world
    truth_path, config_path = truth_file(output, fmt or ""), config_file(output, fmt or "")
    if fmt == "csv":
        raise InputError(output, NO_HEIGHTS)
    if fmt is not None:
        check_log(output, fmt, overwrite=overwrite)
        for target in (truth_path, config_path):
            atomic.check_target(target, overwrite=overwrite)
    rec = simulate3d(world, sensor, **run)
    truth = truth_voxels(world, truth_resolution)
    also = [(truth_path, npz_bytes(voxel_arrays(truth))), (config_path, sensor_config(rec.sensors[0]).encode())]
    written = write_log(rec, output, fmt, storage=storage, compress=compress, overwrite=overwrite, also=also)
    return rec, truth, written

"""A build made ready: the config read, the log opened, the sensors resolved, every check that
needs no map work done.  Then :func:`build_prepared` integrates the log (or the time window
``BuildOptions.start``/``end`` asks for) into one map in this process.

    BuildOptions + log path -> prepare_build -> PreparedBuild -> build_prepared -> MapResult

``certgrid.fusion.build`` runs a prepared build whole or in parts and completes its report.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

from certgrid.readers import ReadOptions, open_log
from certgrid.readers.base import InputError, Log, ParamName, Sensor
from certgrid.readers.config import Config, config_beside, load_config
from certgrid.readers.mounttrack import moving_track

from . import METHODS
from .footprint import Footprint
from .options import MAX_SNAPSHOTS, BuildOptions
from .pipeline import GateSpec, GridSpec, build_map, check_poses, resolve_sensors, sensor_groups, table_warnings
from .types import MapResult, resolve_params

__all__ = [
    "PreparedBuild",
    "prepare_build",
    "prepare_log",
    "build_prepared",
    "open_inputs",
    "check_snapshots",
    "load_build_config",
    "method_parameters",
    "robot_footprint",
]


@dataclass(frozen=True)
class PreparedBuild:
    """A build ready to run: its log opened (readings not read yet), config and sensors resolved.

    ``log_path`` is the path as given (``"-"`` for standard input), ``config_path`` the config
    used (``None``: the defaults), ``given`` the config's parameter values for the calculus.
    """

    log_path: str
    options: BuildOptions
    log: Log
    config: Config
    config_path: str | None
    sensors: list[Sensor]
    given: dict
    #: Seconds the config and the log took to open (the reader's first pass), before any map work.
    open_s: float = 0.0

    @property
    def reading_count(self) -> int | None:
        """The readings the log holds in the window, if the reader knows."""
        return self.log.reading_count


def method_parameters(method: str, cfg: Config, calculus, preset: str | None = None) -> dict:
    """The config's ``[method.NAME]`` values for ``method``, over the values of ``preset`` (if the
    calculus has that preset).  Every ``[method.X]`` table is checked key by key against its own
    calculus's parameters, whichever method is built (the built method's first)."""
    for name, table in sorted(cfg.methods.items(), key=lambda item: item[0] != method):
        if name not in METHODS:
            raise InputError(
                cfg.method_where[name], f"unknown method table '[method.{name}]' (methods: {', '.join(METHODS)})"
            )
        for key, value in table.items():
            resolve_params(METHODS[name].params, {key: value}, cfg.method_lines[name][key])
    return {**calculus.presets.get(preset, {}), **cfg.methods.get(method, {})}


def open_inputs(log_path: str, options: BuildOptions) -> Log:
    """The log, with the poses of ``options.poses_from`` if given (``pose_source`` then picks
    that log's pose topic)."""
    read = options.read_options()
    if not options.poses_from:
        return open_log(log_path, read)
    log = open_log(log_path, dataclasses.replace(read, pose_source=None))
    track = open_log(options.poses_from, ReadOptions(pose_source=options.pose_source))
    if not len(track.poses):
        raise InputError(options.poses_from, "holds no poses to take (poses_from)", params=("poses_from",))
    return dataclasses.replace(
        log, poses=track.poses, pose_source=f"{track.pose_source} of {options.poses_from}", frame=track.frame
    )


def check_snapshots(log: Log, options: BuildOptions) -> None:
    """Refuse, before any work, more than MAX_SNAPSHOTS snapshots.  Readings lie within the pose
    track, which the readers cut to the start/end window (keeping the nearest pose outside it on
    either side), and within the window; a ``poses_from`` track is not cut, so there only a
    window given at both ends bounds the count."""
    if not options.snapshot_every or not len(log.poses):
        return
    t0, t1 = log.poses.span
    span = float(t1 - t0)
    if options.start is not None and options.end is not None:
        span = min(span, options.end - options.start)
    count = span / options.snapshot_every + 1  # a float: a tiny interval must not overflow an int conversion
    if count >= MAX_SNAPSHOTS + 1:
        raise InputError(
            log.path,
            f"snapshot_every {options.snapshot_every:g} would keep up to {count:,.0f} snapshots "
            f"over the pose track's {span:.3f} s (at most {MAX_SNAPSHOTS:,}); give a longer interval",
            params=("snapshot_every",),
        )


def load_build_config(log_path: str, options: BuildOptions) -> tuple[Config, str | None]:
    """The config a build of ``log_path`` uses (``options.config_path``, else the one beside the
    log, else the defaults) with ``options.sets`` and ``options.robot`` applied, and its path."""
    path = options.config_path or config_beside(log_path)
    return load_config(path, list(options.sets), options.robot), path


def prepare_log(
    log: Log,
    log_path: str,
    options: BuildOptions,
    cfg: Config,
    cfg_path: str | None,
    given: dict | None = None,
    planar: bool = True,
) -> PreparedBuild:
    """An opened ``log`` made ready with the config ``cfg`` (read from ``cfg_path``; ``given``:
    its values for the calculus, :func:`method_parameters`, worked out here if not given;
    ``planar``: for a map in the plane, see :func:`~certgrid.fusion.pipeline.resolve_sensors`)."""
    if given is None:
        given = method_parameters(options.method, cfg, METHODS[options.method], options.preset)
    check_snapshots(log, options)
    check_poses(log)  # before the sensors' mounts: without poses no config would make a map
    sensors = resolve_sensors(
        log.sensors,
        cfg.sensors,
        log.path,
        options.max_range,
        config_name=cfg_path,
        shared=cfg.shared,
        band=(options.z_min, options.z_max),
        planar=planar,
    )
    if planar:
        refuse_moving(log, sensors)
    if cfg.shared and (unmatched := table_warnings(log.sensors, cfg.sensors)):
        # the log's warnings reach the report's (and strict's) with the other warnings
        log = dataclasses.replace(log, warnings=[*log.warnings, *unmatched])
    return PreparedBuild(log_path, options, log, cfg, cfg_path, sensors, given)


def refuse_moving(log: Log, sensors: list[Sensor]) -> None:
    """Refuse a map in the plane of a sensor on a moving mount (``Log.moving_mounts``): a 2-D
    map takes one mount a sensor; its 3-D grid places each reading by the mount at its time.  A
    config that sets the sensor's mount fixes it (:func:`~certgrid.readers.mounttrack.moving_track`)."""
    for s in sensors:
        if (track := moving_track(log, s)) is not None:
            links = ", ".join(track.moving)
            raise InputError(
                log.path,
                f"sensor '{s.name}' is on a moving mount (tf {links} changes over the log): a 2-D map "
                f"takes fixed mounts; build a 3-D grid of it, or leave its topic {s.topic} out with topics",
                params=("topics",),
            )


def prepare_build(log_path: str, options: BuildOptions = BuildOptions(), planar: bool = True) -> PreparedBuild:
    """Read the config, open the log and resolve its sensors: every check before map work
    (``planar``: for a map in the plane; False for a 3-D grid).

    Bad input (an unreadable log or config, a sensor nothing places, too many snapshots) is an
    :class:`~certgrid.readers.base.InputError`.
    """
    t0 = time.perf_counter()
    cfg, cfg_path = load_build_config(log_path, options)
    calculus = METHODS[options.method]
    given = method_parameters(options.method, cfg, calculus, options.preset)  # before the log is opened
    if options.in_parts and calculus.combining is None and not hasattr(calculus, "compose"):
        raise InputError(log_path, f"{calculus.name} maps cannot be built in parts: {calculus.no_combining}")
    log = open_inputs(log_path, options.with_config(cfg))
    prepared = prepare_log(log, log_path, options, cfg, cfg_path, given, planar)
    return dataclasses.replace(prepared, open_s=time.perf_counter() - t0)


def robot_footprint(options: BuildOptions, cfg: Config) -> Footprint | None:
    """The robot's outline a build uses: ``options.footprint_radius``, else the config's ``[robot]
    footprint_radius`` or ``footprint`` polygon, else None (no footprint)."""
    if options.footprint_radius is not None:
        return Footprint(radius=float(options.footprint_radius), source=ParamName("footprint_radius"))
    if cfg.footprint_radius is not None:
        return Footprint(radius=cfg.footprint_radius, source=cfg.footprint_where)
    if cfg.footprint is not None:
        return Footprint(polygon=cfg.footprint, source=cfg.footprint_where)
    return None


def build_prepared(prepared: PreparedBuild, progress=None, seen: tuple | None = None) -> MapResult:
    """The map of a prepared build, integrated here in one pass (``progress(n)`` after each
    chunk of ``n`` readings; ``seen``: what its readings saw, when known, see
    :class:`~certgrid.fusion.pipeline.GridSpec`).  Its ``info`` holds what
    :func:`~certgrid.fusion.pipeline.build_map` reports; :func:`certgrid.fusion.build.report_info`
    completes it."""
    o, cfg = prepared.options, prepared.config
    groups = sensor_groups(prepared.sensors, o.groups) if o.fusion == "sensor" else None
    return build_map(
        prepared.log,
        prepared.sensors,
        METHODS[o.method],
        prepared.given,
        grid=GridSpec(o.resolution or cfg.resolution, o.bounds or cfg.bounds, seen),
        gate=GateSpec(cfg.min_translation, cfg.min_rotation_deg, o.max_pose_gap),
        where=prepared.config_path or "config",
        groups=groups,
        max_cells=o.max_cells,
        decay=o.decay,
        snapshot_every=o.snapshot_every,
        progress=progress,
        footprint=robot_footprint(o, cfg),
    )

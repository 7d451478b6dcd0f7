"""Build a map from a log, or from numpy arrays: the library call behind ``certgrid build``.

    >>> from certgrid.fusion.build import BuildOptions, build_log
    >>> result = build_log("sample_logs/corridor.csv", BuildOptions(method="dempster"))
    >>> result.occupancy.shape, result.info["readings"]["used"]

``build_log`` reads the config (``options.config_path``, else the log's stem + ``.toml``
beside it), opens the log, builds the map (whole, or in parts merged) and returns a
:class:`~certgrid.fusion.types.MapResult` whose ``info`` is the complete report (inputs with
SHA-256, config, parameters, sensors, reading counts, timings, memory, frame, pose source):
``certgrid.writers.render`` turns it into files.  ``build_from_arrays`` builds from a pose
track and readings held in arrays, through the same pipeline.
"""

from __future__ import annotations

import math
import os
import resource
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from certgrid.readers.base import (
    CLOCK_JUMPS,
    CONE_KINDS,
    JUMP_DROPPED,
    MAX_COORD,
    MAX_TIME,
    InputError,
    Log,
    ParamName,
    PoseTrack,
    Readings,
    Sensor,
    after_jump,
    certgrid_version,
    coord_problem,
    file_digest,
    scan_cuts,
    time_problem,
    wrap_angle,
)
from certgrid.readers.config import load_config

from . import METHODS, kernel
from .calculus import Calculus, lobe_model
from .options import BuildOptions
from .parts import build_in_parts
from .prepare import PreparedBuild, build_prepared, method_parameters, prepare_build, prepare_log
from .robotframe import BEFORE_WINDOW, build_robot_map
from .suspect import SuspectMap, map_warnings, track_warnings
from .types import MapResult

__all__ = [
    "BuildOptions",
    "build_log",
    "build_from_arrays",
    "prepare_build",
    "run_build",
    "report_info",
    "report_summary",
    "peak_rss_bytes",
    "arrays_log",
]


def build_log(log_path: str, options: BuildOptions = BuildOptions(), *, progress=None) -> MapResult:
    """The map of one log, with its complete report in ``result.info``.

    Parameters
    ----------
    log_path : str
        A log certgrid reads (CSV, MCAP, ROS 1 bag, ROS 2 bag folder, CARMEN); ``"-"``: standard
        input (any of these but a ROS 2 bag folder, found by its bytes).
    options : BuildOptions
        The calculus, config, grid, reading window and engine.
    progress : callable, optional
        Called as ``progress(n)`` after each chunk of ``n`` readings (a one-process build).

    Returns
    -------
    MapResult
        Occupancy and layers; ``info`` is the report (see :func:`report_info`).

    Raises
    ------
    InputError
        Bad input: an unreadable log or config, a sensor nothing places, no usable reading, a
        grid over ``options.max_cells``.  The message names the input and the parameter.
    SuspectMap
        With ``options.strict``, a map with warnings (an InputError listing them).
    """
    return run_build(prepare_build(log_path, options), progress=progress)


def run_build(prepared: PreparedBuild, *, progress=None) -> MapResult:
    """Build a prepared build (whole, or in parts when ``options.parts > 1`` or on a Dask
    cluster) and complete its report; ``progress`` as for :func:`build_log`."""
    if prepared.options.in_parts:
        result = build_in_parts(prepared)
    elif prepared.options.frame == "robot":
        result = build_robot_map(prepared, progress)
    else:
        result = build_prepared(prepared, progress)
    result.info.update(report_info(result, prepared))
    result.info["timings"] = {"open_s": prepared.open_s, **result.info.get("timings", {})}
    if before := result.info.get("robot_frame", {}).get("before_window"):
        result.info["reader"]["skipped"][BEFORE_WINDOW] = before
    if prepared.options.strict and result.info["warnings"]:
        raise SuspectMap(prepared.log.path, result.info["warnings"])
    return result


def peak_rss_bytes() -> int:
    """This process's own peak RSS (VmHWM; ru_maxrss can report a large parent's after fork)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _digest(path: str | None) -> dict:
    """A file's (or bag folder's) SHA-256 and size; nothing for standard input or arrays."""
    return file_digest(path) if path and path != "-" and os.path.exists(path) else {}


def report_info(result: MapResult, prepared: PreparedBuild) -> dict:
    """What the report adds to ``build_map``'s ``info``: what the reader left out (or put back in
    time order), the version, the inputs with their SHA-256, the config, the presets, decay,
    snapshot times, the resolved sensors, memory, the map's frame, the pose source and the ray
    kernel that ran (``"compiled"`` or ``"numpy"``; None for a map of cone sensors only).
    ``grid_bytes`` and ``bytes_per_cell`` move from ``result.info`` into ``memory``."""
    log, o = prepared.log, prepared.options
    return {
        "reader": {"skipped": dict(log.skipped), "reordered": int(log.reordered)},
        "version": certgrid_version(),
        "inputs": [{"path": log.path, "format": log.format, **_digest(prepared.log_path)}],
        "config": None
        if prepared.config_path is None
        else {"path": prepared.config_path, **_digest(prepared.config_path)},
        "robot_preset": prepared.config.preset,
        "preset": o.preset,
        "decay": o.decay,
        "snapshots": [t for t, _ in result.snapshots] or None,
        "sensors": [{k: v for k, v in s.__dict__.items() if v is not None} for s in prepared.sensors],
        "memory": {
            "peak_rss_bytes": peak_rss_bytes(),
            "grid_bytes": result.info.pop("grid_bytes", None),
            "bytes_per_cell": result.info.pop("bytes_per_cell", None),
        },
        "frame": log.frame,
        "pose_source": log.pose_source,
        "time_stamps": log.time_stamps,
        # the kernel that ran: "compiled" or "numpy" (docs/install.md); None where none serves the build
        "kernel": kernel.name() if _kernel_serves(prepared, result.info.get("parameters") or {}) else None,
        "warnings": [
            *log.warnings,
            *track_warnings(log.poses),
            *map_warnings(result.info, result.occupancy, result.observed),
        ],
    }


def _kernel_serves(prepared: PreparedBuild, parameters: dict) -> bool:
    """Whether the compiled kernel has work in this build, where it runs: rays (laser, points), or
    cones of the quadratic lobe in a calculus that integrates them compiled (bayes, dempster, fuzzy)."""
    if any(s.kind not in CONE_KINDS for s in prepared.sensors):
        return True
    calculus = METHODS[prepared.options.method]
    if calculus.add_cone_classes is Calculus.add_cone_classes:
        return False
    by_sensor = isinstance(next(iter(parameters.values()), None), dict)
    return any(
        lobe_model(s, parameters.get(s.name, {}) if by_sensor else parameters) == "quadratic" for s in prepared.sensors
    )


def report_summary(info: dict, method: str, *, reason: Callable[[str], str] = str) -> str:
    """A map's report (``MapResult.info``) as one line: the log, the calculus, readings used and
    dropped (which add up to the total), what the reader left out, readings reordered, the
    time-stamp repair, the config.  ``reason`` says a count's reason the caller's way (the
    command line: parameters as its options); default as the library says it."""
    r, reader = info["readings"], info["reader"]
    dropped = ", ".join(f"{n} {reason(why)}" for why, n in r["discarded"].items())
    skipped = ", ".join(f"{n} {reason(why)}" for why, n in reader["skipped"].items())
    reordered = reader["reordered"]
    stamps = info.get("time_stamps")
    config = info["config"]["path"] if info["config"] else "none"
    engine = info.get("engine") or {}
    parts = f" in {engine['parts']} parts" if engine.get("parts", 1) > 1 else ""
    return (
        f"{info['inputs'][0]['path']}: {method}{parts}, {r['used']} of {r['total']} readings used"
        + (f" (dropped: {dropped})" if dropped else "")
        + (f"; not read: {skipped}" if skipped else "")
        + (
            f"; {reordered} reading{'s' * (reordered != 1)} put back in time order after clock jumps"
            if reordered
            else ""
        )
        + (f"; time stamps unusable ({stamps['problem']}): {stamps['repair']}" if stamps else "")
        + f"; config {config}"
    )


# ----------------------------------------------------------------------------
# From arrays

#: Options that pick what to read from a log: arrays are taken as given (slice them instead).
LOG_ONLY = ("topics", "pose_source", "start", "end", "poses_from")


def _columns(name: str, value, count: int, names: tuple[str, ...]) -> list[np.ndarray]:
    """``value`` as at least ``count`` 1-D columns: an (N, k) array, a sequence of k arrays, or a
    mapping of column ``names`` to arrays (the first ``count`` required, in that order)."""
    if isinstance(value, Mapping):
        missing = [n for n in names[:count] if n not in value]
        if missing:
            raise InputError(ParamName(name), f"has no column {missing[0]!r} (columns: {', '.join(names)})")
        value = [value[n] for n in names if n in value]
    if isinstance(value, np.ndarray) and value.dtype != object:
        if value.ndim != 2 or value.shape[1] < count:
            raise InputError(ParamName(name), f"expected an (N, {count}) array, got shape {value.shape}")
        return [value[:, k] for k in range(value.shape[1])]
    cols = [np.asarray(c) for c in value]
    if len(cols) < count or any(c.ndim != 1 or len(c) != len(cols[0]) for c in cols):
        raise InputError(ParamName(name), f"expected {count} 1-D arrays of one length")
    return cols


def _finite(value: float) -> str | None:
    return None if math.isfinite(value) else "is not a finite number"


def _checked(name: str, column: str, values, problem, limit: float = math.inf) -> np.ndarray:
    """``values`` as float64; the first that is not finite or beyond ``limit`` is an error, said
    by ``problem`` (:func:`coord_problem`, :func:`time_problem`)."""
    try:
        values = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(ParamName(name), f"{column}: not numbers") from None
    bad = np.flatnonzero(~np.isfinite(values) | (np.abs(values) > limit))
    if len(bad):
        k = int(bad[0])
        raise InputError(ParamName(name), f"{column} [{k}]: {values[k]} {problem(float(values[k]))}")
    return values


def _sensor_names(sensor: np.ndarray, sensors: Sequence[Sensor] | None) -> tuple[list[Sensor], np.ndarray]:
    """The log's sensors and each reading's index into them.  With ``sensors``, readings name them
    by index or by name; without, by name, and the sensors are those names in order of first use
    (as a CSV log's are; the config places them)."""
    if sensor.dtype.kind in "iu":
        if sensors is None:
            raise InputError(ParamName("readings"), "name sensors by index only with a list of sensors")
        bad = np.flatnonzero((sensor < 0) | (sensor >= len(sensors)))
        if len(bad):
            raise InputError(
                ParamName("readings"),
                f"sensor [{bad[0]}]: {sensor[bad[0]]} is not an index of the {len(sensors)} sensors",
            )
        return list(sensors), sensor.astype(np.int32)
    names, index = np.unique(sensor.astype(str), return_inverse=True)
    if sensors is None:
        first = np.full(len(names), len(sensor), np.int64)
        np.minimum.at(first, index, np.arange(len(sensor)))
        found = [Sensor(str(names[k]), source={"name": "readings"}) for k in np.argsort(first, kind="stable")]
    else:
        found = list(sensors)
    position = {s.name: i for i, s in enumerate(found)}
    unknown = [str(n) for n in names if str(n) not in position]
    if unknown:
        raise InputError(
            ParamName("readings"), f"sensor {unknown[0]!r} is not one of the sensors ({', '.join(position) or 'none'})"
        )
    return found, np.array([position[str(n)] for n in names], np.int32)[index]


def arrays_log(
    poses,
    readings,
    sensors: Sequence[Sensor] | None = None,
    *,
    clock_jumps: str = "sort",
    name: str = "arrays",
    chunk_size: int = 65536,
) -> Log:
    """A :class:`~certgrid.readers.base.Log` of a pose track and readings held in arrays.

    Parameters
    ----------
    poses : (N, 4) array, a sequence of four 1-D arrays, or a mapping of ``time``, ``x``, ``y``, ``yaw``
        Time (s), x, y (m), yaw (rad) of the robot in the map frame, in any order.
    readings : (M, 3 or 4) array, a sequence of 1-D arrays, or a mapping of those columns
        ``time`` (s), ``sensor`` (an index into ``sensors``, or a sensor name), range (m; ``inf``: no
        return) and, optionally, ``bearing`` (rad from the sensor axis: one beam of a scanner).
    sensors : sequence of Sensor, optional
        The sensors, in index order; default the names the readings give, in order of first use.
    clock_jumps : {"sort", "drop"}
        Readings earlier than one of their sensor's before them: sorted into time order
        (counted in ``Log.reordered``), or dropped (counted in ``Log.skipped``).
    name : str
        What the log is called in errors and the report.
    chunk_size : int
        Readings per chunk (about: a chunk never ends inside a scan).
    """
    if clock_jumps not in CLOCK_JUMPS:
        raise InputError(ParamName("clock_jumps"), f"{clock_jumps!r} is not one of {', '.join(CLOCK_JUMPS)}")
    pcols = _columns("poses", poses, 4, ("time", "x", "y", "yaw"))
    checks = ((time_problem, MAX_TIME), (coord_problem, MAX_COORD), (coord_problem, MAX_COORD), (_finite, math.inf))
    pt, px, py, pyaw = (
        _checked("poses", c, v, *check) for c, v, check in zip(("time", "x", "y", "yaw"), pcols, checks)
    )
    order = np.argsort(pt, kind="stable")
    track = PoseTrack(pt[order], px[order], py[order], pyaw[order])
    rcols = _columns("readings", readings, 3, ("time", "sensor", "range", "bearing"))
    t = _checked("readings", "time", rcols[0], time_problem, MAX_TIME)
    found, sensor = _sensor_names(np.asarray(rcols[1]), sensors)
    rng = np.asarray(rcols[2], dtype=np.float64)
    if (bad := np.flatnonzero(np.isnan(rng) | (rng < 0))).size:
        raise InputError(
            ParamName("readings"), f"range [{bad[0]}]: {rng[bad[0]]} is not a valid range (NaN or negative)"
        )
    bearing = _checked("readings", "bearing", rcols[3], _finite) if len(rcols) > 3 else None
    back = np.zeros(len(t), bool)
    for i in np.unique(sensor):
        mine = sensor == i
        back[mine] = after_jump(t[mine])[0]
    skipped, reordered = {}, int(back.sum())
    if clock_jumps == "drop" and reordered:
        skipped, reordered = {JUMP_DROPPED: reordered}, 0
        t, sensor, rng = t[~back], sensor[~back], rng[~back]
        bearing = None if bearing is None else bearing[~back]
    if bearing is not None:  # within float32 (as the CSV reader has it)
        bearing = np.where(np.abs(bearing) > math.pi, wrap_angle(bearing), bearing)
    whole = Readings.of(t, sensor, rng, bearing)
    whole = whole.take(np.argsort(whole.time, kind="stable"))
    cuts = scan_cuts(whole.time, chunk_size)

    def chunks():
        for a, b in zip(cuts[:-1], cuts[1:]):
            yield whole.take(slice(a, b))

    return Log(
        path=name,
        format="arrays",
        sensors=found,
        poses=track,
        chunks=chunks,
        reading_count=len(whole),
        skipped=skipped,
        reordered=reordered,
        pose_source="poses array",
    )


def build_from_arrays(
    poses,
    readings,
    sensors: Sequence[Sensor] | None = None,
    options: BuildOptions = BuildOptions(),
    *,
    name: str = "arrays",
    progress=None,
) -> MapResult:
    """The map of a pose track and readings held in numpy arrays, through the pipeline a log goes
    through (sensor mounts, range limits, the pose-change gate, the calculus).

    Parameters
    ----------
    poses, readings, sensors
        As for :func:`arrays_log`.  Sensors' geometry the list does not give comes from the
        config (``options.config_path``, ``options.robot``, ``options.sets``), which also sets the
        grid, the gate and the calculus's parameters.
    options : BuildOptions
        As for :func:`build_log`; the options that pick what to read from a log (``topics``,
        ``pose_source``, ``start``, ``end``, ``poses_from``) do not apply (slice the arrays), nor
        do ``parts`` (the arrays are in this process).
    name : str
        What the input is called in errors and the report.
    progress : callable, optional
        Called as ``progress(n)`` after each chunk of ``n`` readings.

    Returns
    -------
    MapResult
        As :func:`build_log` returns it; the report's ``inputs`` names ``name``, format ``arrays``.

    Examples
    --------
    >>> t = np.arange(50) * 0.1
    >>> poses = np.column_stack([t, 1.0 + 0.2 * t, np.full(50, 3.0), np.zeros(50)])
    >>> readings = (t, np.array(["sonar0"] * 50), np.full(50, 1.5))
    >>> result = build_from_arrays(poses, readings, options=BuildOptions(robot="pioneer3dx"))
    """
    given = [n for n in LOG_ONLY if getattr(options, n)]
    if given:
        raise InputError(ParamName(given[0]), "picks what to read from a log; with arrays, slice the arrays")
    if options.in_parts:
        raise InputError(ParamName("parts"), "builds a log in parts; arrays are built in one process")
    cfg = load_config(options.config_path, list(options.sets), options.robot)
    given_params = method_parameters(options.method, cfg, METHODS[options.method], options.preset)
    log = arrays_log(poses, readings, sensors, clock_jumps=options.clock_jumps, name=name)
    prepared = prepare_log(log, None, options, cfg, options.config_path, given_params)
    return run_build(prepared, progress=progress)

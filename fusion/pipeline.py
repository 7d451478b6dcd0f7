"""From a Log to a MapResult: place readings in the map frame and feed a calculus.

    readers -> Log -> [this module] -> calculus -> MapResult -> writers

For each chunk of readings, in time order: the robot pose at the reading
time (linear in x, y; shortest arc in yaw), readings outside the pose
track's span dropped (never extrapolated), the sensor mount composed, range
validity applied (below ``min_range`` dropped; at or beyond ``max_range`` or
infinite: ``no_return = "discard"`` drops the reading, ``"clear"`` clears
free space out to max range without marking), and the pose-change gate of
[Ivanjko09] §3.1 / §4.1: a gated sensor's reading is integrated only once the
robot has moved at least ``min_translation`` (default one cell diagonal) or
turned at least ``min_rotation_deg`` (default 10) since that sensor's last
integrated reading.  Every dropped reading is counted by reason.
"""

from __future__ import annotations

import difflib
import fnmatch
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from certgrid.readers.base import (
    CONE_KINDS,
    MAX_CELLS,
    OUTSIDE_WINDOW,
    InputError,
    Log,
    ParamName,
    Sensor,
    equal_runs,
    is_level,
    rotation_rpy,
    wrap_angle,
)
from certgrid.readers.config import MAX_RESOLUTION, TABLE, toml_key
from certgrid.readers.presets import ROBOTS

from . import kernel
from .footprint import Footprint, FootprintGate, cells_under
from .geometry import Frame, Grid
from .stereo import DEFAULT_BASELINE, DEFAULT_FOCAL_PX, DEFAULT_PIXEL_SIGMA
from .types import Beams, MapResult, resolve_params

__all__ = [
    "NoReadings",
    "why_no_map",
    "GridSpec",
    "GateSpec",
    "resolve_sensors",
    "unmatched_tables",
    "table_warnings",
    "seen_box",
    "plan_grid",
    "sensor_groups",
    "build_map",
    "placed_readings",
]

#: Sensor fields a config table may set, overriding what the log says.
CONFIGURABLE = (
    "kind",
    "x",
    "y",
    "yaw",
    "half_angle",
    "min_range",
    "max_range",
    "model",
    "no_return",
    "gate",
    "sigma",
    "z",
    "roll",
    "pitch",
    "z_min",
    "z_max",
    "covariance",
    "baseline",
    "focal_px",
    "pixel_sigma",
    "stride",
)
#: What readings whose end point lies below ``z_min`` or above ``z_max`` (robot frame) are counted as.
OUTSIDE_BAND = "end point outside the height band (z_min/z_max)"
#: A scan plane (or beam fan) whose normal is further than this from vertical (deg) cannot be
#: projected into the map plane: its beams would run up and down, not across the room.
MAX_TILT_DEG = 60.0
#: Default position uncertainty of a stereo / depth point (m): half a 10 cm cell.
DEFAULT_POINT_SIGMA = 0.05
#: What a reading at or beyond max range does by default, by sensor kind.  A laser's no-return
#: (SICK's 80-81.91 m codes) is discarded: through glass, open doors and at grazing angles it clears
#: walls and paints free space outside the building (measured on the Radish logs: with ``clear``,
#: Freiburg 079 keeps 41 % of its occupied wall cells and 97 % of its free cells lie outside the
#: walls' bounding box; see docs/realdata.md).  ``no_return = "clear"`` keeps the old behaviour.
DEFAULT_NO_RETURN = {"sonar": "discard", "infrared": "discard", "laser": "discard", "points": "clear"}
#: Where a sensor's max range given to :func:`resolve_sensors` (over every sensor's own) is said to come from.
MAX_RANGE = ParamName("max_range")
#: Where a height band given to :func:`resolve_sensors` (over every sensor's own) is said to come from.
Z_MIN, Z_MAX = ParamName("z_min"), ParamName("z_max")
#: How a config shared by logs whose sensors differ says so (then an unmatched table is a warning).
SHARED_HINT = "a config shared by several logs says so with [robot] shared = true"
#: What readings dropped for ``GateSpec.max_pose_gap`` are counted as.
POSE_GAP = "pose gap over max_pose_gap"


class NoReadings(InputError):
    """The log (or the part of it asked for) gave no reading to integrate; ``readings`` holds
    the counts of what it did give (total, used, discarded by reason), as a map's report would."""

    def __init__(
        self, where: str, problem: str, readings: dict | None = None, span: tuple[float, float] = (math.inf, -math.inf)
    ):
        super().__init__(where, problem, params=NO_MAP_PARAMS)
        self.readings = readings or {"total": 0, "used": 0, "discarded": {}}
        self.span = span  # the first and last reading's time

    def __reduce__(self):
        return type(self), (self.where, self.problem, self.readings, self.span), {"param": self.param}


#: The parameters :func:`why_no_map`'s reasons may name.
NO_MAP_PARAMS = ("start/end", "poses_from=LOG")


#: Where a log of each format keeps its poses (what :func:`check_poses` says a log without them lacks).
POSES_IN = {
    "csv": "a CSV log keeps them in rows of time, x, y, yaw",
    "carmen": "a CARMEN log keeps them in ODOM lines and its laser lines",
}


def check_poses(log: Log) -> None:
    """An InputError for a log without robot poses: nothing places its readings."""
    if not len(log.poses):
        where = POSES_IN.get(log.format, "a bag or MCAP keeps them in an odometry or pose topic, or /tf")
        raise InputError(
            log.path,
            f"holds no robot poses ({where}); take them from another log with poses_from=LOG",
            params=("poses_from",),
        )


def why_no_map(readings: dict, span: tuple[float, float], poses, skipped: dict) -> str | None:
    """Why readings with these counts (``readings``: total, used, discarded by reason; ``span``: the
    first and last one's time) give no map, or None if they give one; ``skipped`` is the reader's.
    The reason may name the parameters of :data:`NO_MAP_PARAMS`."""
    if readings["total"] == 0:
        outside = skipped.get(OUTSIDE_WINDOW, 0)
        return (
            f"no reading falls inside the start/end window ({outside:,} readings outside it)"
            if outside
            else "the log holds no range readings"
            + (" (its poses can place another log's: poses_from=LOG)" if len(poses) else "")
        )
    if readings["discarded"].get("outside pose span", 0) == readings["total"]:
        p0, p1 = poses.span
        return (
            f"no reading falls inside the pose track's time span "
            f"(poses {p0:.3f} to {p1:.3f} s, readings {span[0]:.3f} to {span[1]:.3f} s)"
        )
    if readings["used"] == 0:
        return f"no reading could be used ({', '.join(f'{n} {k}' for k, n in readings['discarded'].items())})"
    return None


@dataclass(frozen=True)
class GridSpec:
    resolution: float = 0.1
    bounds: tuple[float, float, float, float] | None = None
    #: What the readings saw (:func:`seen_box`), when it is known already (the parts of a log:
    #: the union of theirs), so that the grid is the one a single build plans.
    seen: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class GateSpec:
    min_translation: float | None = None  # None: one cell diagonal
    min_rotation_deg: float = 10.0
    max_pose_gap: float | None = None  # readings between poses further apart (s) are dropped


def _frame(name: str | None) -> str | None:
    """A tf frame id as tf2 spells it: ROS 1's leading ``/`` dropped (``/laser`` is ``laser``)."""
    return None if name is None else name.lstrip("/")


def _matches(configured: Sensor, found: Sensor) -> bool:
    """Whether a config table is about a sensor of the log: by name (a frame id's name with or
    without its leading ``/``), or by the topic and frame id the table gives."""
    if _frame(configured.name) == _frame(found.name):
        return True
    if configured.topic is not None or configured.frame_id is not None:
        topic_ok = configured.topic is None or configured.topic == found.topic
        frame_ok = configured.frame_id is None or _frame(configured.frame_id) == _frame(found.frame_id)
        return topic_ok and frame_ok
    return False


def resolve_sensors(
    found: list[Sensor],
    configured: list[Sensor],
    where: str,
    max_range: float | None = None,
    require: bool = True,
    config_name: str | None = None,
    shared: bool = False,
    band: tuple[float | None, float | None] = (None, None),
    planar: bool = True,
) -> list[Sensor]:
    """The log's sensors completed from the config, which wins where it says something.

    ``max_range`` and ``band`` (``z_min``, ``z_max``: heights in the robot frame; None: the
    sensor's own) are every sensor's, over the log's and the config's.

    With ``require`` a sensor the log names but neither the log nor the
    config locates is an :class:`InputError` naming it, and so is a table of
    the user's config that matches no sensor of the log, unless the config is
    ``shared`` across logs (then :func:`table_warnings` says so); without
    ``require`` (for ``certgrid info``) such sensors are returned incomplete.  ``planar``: the
    readings go into the map plane, so a scan plane too steep to project is refused (a 3-D grid
    takes any mount).
    """
    out, unplaced = [], []
    for s in found:
        conf = next((c for c in configured if _matches(c, s)), None)
        merged = s
        if conf is not None:
            merged = merged.merged({k: getattr(conf, k) for k in CONFIGURABLE}, conf.source)
        merged = merged.merged({"max_range": max_range}, MAX_RANGE)
        merged = merged.merged({"z_min": band[0], "z_max": band[1]}, {"z_min": Z_MIN, "z_max": Z_MAX})
        kind = merged.kind
        fill = {
            "min_range": 0.0,
            "no_return": DEFAULT_NO_RETURN.get(kind),
            "gate": kind == "sonar",
            "sigma": DEFAULT_POINT_SIGMA if kind == "points" else None,
        }
        if kind == "points" and merged.covariance == "stereo":
            fill.update(baseline=DEFAULT_BASELINE, focal_px=DEFAULT_FOCAL_PX, pixel_sigma=DEFAULT_PIXEL_SIGMA)
        if kind is not None and kind not in CONE_KINDS:
            fill["half_angle"] = 0.0
        merged = merged.merged({k: v for k, v in fill.items() if getattr(merged, k) is None}, "default")
        if require:
            if planar and (why := steep_mount(merged)):
                raise InputError(where, why)
            if merged.covariance == "stereo" and kind is not None and kind != "points":
                raise InputError(
                    where, f"sensor '{merged.name}' is a {kind} sensor: 'covariance' is for kind \"points\""
                )
            missing = [k for k in ("kind", "x", "y", "yaw", "max_range") if getattr(merged, k) is None]
            if kind in CONE_KINDS and merged.half_angle is None:
                missing.append("half_angle")
            if missing:
                unplaced.append((s, missing))
        out.append(merged)
    if unplaced:
        raise unconfigured(unplaced, where, config_name)
    if require and found and not shared:  # a log without sensors is refused for that, by the caller
        if unmatched := unmatched_tables(found, configured):
            c = unmatched[0]
            raise InputError(c.source[TABLE], f"{_unmatched(c, found, where)}; {SHARED_HINT}")
    return out


def steep_mount(sensor: Sensor) -> str | None:
    """Why a sensor's mount cannot be projected into the map plane (its scan plane tilted more
    than :data:`MAX_TILT_DEG` from level), or None.  A cloud's points are 3-D: any mount works."""
    if sensor.kind == "points" or is_level(sensor.roll, sensor.pitch):
        return None
    normal_z = math.cos(sensor.roll or 0.0) * math.cos(sensor.pitch or 0.0)
    if abs(normal_z) >= math.cos(math.radians(MAX_TILT_DEG)):
        return None
    tilt = math.degrees(math.acos(min(1.0, abs(normal_z))))
    via = sorted({sensor.source[k] for k in ("roll", "pitch") if k in sensor.source})
    return (
        f"sensor '{sensor.name}' has its scan plane {tilt:.0f} deg from level "
        f"(roll {_degrees(sensor.roll)} deg, pitch {_degrees(sensor.pitch)} deg"
        + (f", from {' and '.join(via)}" if via else "")
        + f"): a plane that steep cannot be projected into the map plane (at most {MAX_TILT_DEG:g} deg)"
    )


def _degrees(angle: float | None) -> str:
    """An angle (rad; None: 0) in degrees, to a millionth of one (no float dust such as 1e-15)."""
    return f"{round(math.degrees(angle or 0.0), 6) + 0.0:g}"


def unmatched_tables(found: list[Sensor], configured: list[Sensor]) -> list[Sensor]:
    """The sensors of the user's ``[sensors.NAME]`` tables (config or ``sets``; not those only a
    robot preset defines: a preset lists every sensor of its robot) that match no sensor found."""
    return [c for c in configured if TABLE in c.source and not any(_matches(c, s) for s in found)]


def table_warnings(found: list[Sensor], configured: list[Sensor]) -> list[str]:
    """One line for each table of the user's config that matches no sensor of the log: the
    report's warnings (which name the log) of a build whose config is shared across logs
    (``[robot] shared``)."""
    return [f"{c.source[TABLE]}: {_unmatched(c, found)}" for c in unmatched_tables(found, configured)]


def _unmatched(c: Sensor, found: list[Sensor], where: str | None = None) -> str:
    """What is wrong with table ``c``, which matches no sensor of the log (``where``, if said):
    the log's sensors, and the closest name if one is close (a misspelling: ``sonr0`` for ``sonar0``)."""
    names = [s.name for s in found]
    close = difflib.get_close_matches(c.name, names, n=1, cutoff=0.8)
    by = f" (topic {c.topic})" if c.topic else f" (frame_id {c.frame_id})" if c.frame_id else ""
    hint = f"; did you mean {close[0]}?" if close else ""
    log = f"the log {where}" if where else "the log"
    return f"[sensors.{toml_key(c.name)}]{by} matches no sensor of {log} (its sensors: {', '.join(names)}){hint}"


def _presets_placing(names: list[str]) -> list[str]:
    """The built-in robot presets that have a sensor of one of these names."""
    return [robot for robot, make in ROBOTS.items() if any(p.name in names for p in make())]


def _listed(words: list[str], most: int = 4) -> str:
    """``a``, ``a and b``, ``a, b and c``; more than ``most``: ``a, b, ... and z (26 in all)``."""
    if len(words) > most:
        return f"{words[0]}, {words[1]}, ... and {words[-1]} ({len(words)} in all)"
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def unconfigured(unplaced: list[tuple[Sensor, list[str]]], where: str, config_name: str | None) -> InputError:
    """The error for the sensors the log names but nothing places (each with the fields it lacks):
    one line naming them all, the config keys (and the parameters) that would place them, and
    ``robot=NAME`` only where a preset has a sensor of that name."""
    s, missing = unplaced[0]
    names = ", ".join({"yaw": "yaw_deg", "half_angle": "half_angle_deg"}.get(k, k) for k in missing)
    alike = [u for u, m in unplaced if m == missing]  # the sensors that lack the same fields
    tables = _listed([f"[sensors.{toml_key(u.name)}]" for u in alike])
    add = names + (
        ", and half_angle_deg for a sonar or infrared," if "kind" in missing and "half_angle" not in missing else ""
    )
    fixes = [f"add {add} to a {tables} table" if len(alike) == 1 else f"add {add} to {tables} tables"]
    params = []
    if missing == ["max_range"]:
        fixes.append("give max_range=M for every sensor")
        params.append("max_range=M")
    if presets := _presets_placing([u.name for u in alike]):
        fixes.append(f"use robot=NAME ({', '.join(presets)} has such sensors)")
        params.append("robot")
    seen = f" ({s.source['name']})" if "name" in s.source else ""
    who = f"sensor '{s.name}'{seen} is" if len(alike) == 1 else f"sensors {_listed([repr(u.name) for u in alike])} are"
    more = len(unplaced) - len(alike)
    others = f"; {more} more sensor{'s' if more > 1 else ''} lack other fields (certgrid info)" if more else ""
    return InputError(
        where,
        f"{who} not configured: neither the log nor {config_name or 'a config'} "
        f"gives {'its' if len(alike) == 1 else 'their'} {names} ({', or '.join(fixes)}){others}",
        params=tuple(params),
    )


def seen_box(log: Log, sensors: list[Sensor], margins: list[float] | None = None) -> tuple[float, float, float, float]:
    """The box of what the log saw: its pose track and the end points of its returns (readings
    from ``min_range`` to under ``max_range``, inside the pose track's span; a no-return of a sensor
    whose ``no_return`` is ``"clear"`` reaches to ``max_range``), each grown by the
    lateral spread of its cone (``range * sin(half_angle)``) and by the calculus's ``margins``
    (by sensor, m: how far beyond a range a reading updates cells).  One pass over the readings."""
    p = log.poses
    box = [float(p.x.min()), float(p.y.min()), float(p.x.max()), float(p.y.max())]
    mx, my, myaw = (np.array([getattr(s, k) for s in sensors], np.float64) for k in ("x", "y", "yaw"))
    with np.errstate(over="ignore"):  # a range beyond float32 is inf
        rmin = np.array([s.min_range for s in sensors], np.float32)
        rmax = np.array([s.max_range for s in sensors], np.float32)
    spread = np.sin(np.array([s.half_angle or 0.0 for s in sensors], np.float64))
    margin = np.zeros(len(sensors)) if margins is None else np.asarray(margins, np.float64)
    clears = np.array([s.no_return == "clear" for s in sensors])  # a no-return that clears sees to max_range
    # rays of finite reach and no spread or margin (lasers): the end points themselves, exactly
    bare = not spread.any() and not margin.any() and bool(np.isfinite(rmax).all())
    for chunk in log.chunks():
        if not len(chunk):
            continue
        rx, ry, ryaw, inside = p.at(chunk.measured)
        k, r = chunk.sensor, chunk.range
        ok = inside & (r >= rmin[k]) & ((r < rmax[k]) | clears[k])
        planar = _projected(sensors, chunk, np.minimum(r, rmax[k]), r >= rmax[k])  # 3-D mounts: in the plane
        if planar is not None:
            ok &= ~planar[2]
        idx = np.flatnonzero(ok)
        if not len(idx):
            continue
        if len(idx) == len(ok):
            idx = slice(None)  # every reading: views, not gathers
        k, rx, ry, ryaw = k[idx], rx[idx], ry[idx], ryaw[idx]
        if planar is None:
            rng, bearing = np.minimum(r[idx], rmax[k]).astype(np.float64), chunk.bearing[idx].astype(np.float64)
        else:
            rng, bearing = planar[0][idx].astype(np.float64), planar[1][idx]
        c, sn = cos_sin(ryaw)
        sx, sy = rx + c * mx[k] - sn * my[k], ry + sn * mx[k] + c * my[k]
        yaw = ryaw + myaw[k] + bearing
        ex, ey = kernel.ends(sx, sy, rng, yaw)  # sx + rng cos(yaw), sy + rng sin(yaw)
        if bare:  # grow would be 0 everywhere (a finite range times 0, plus 0): x -/+ 0 is x
            lo_x, lo_y, hi_x, hi_y = ex, ey, ex, ey
        else:
            grow = rng * spread[k] + margin[k]
            lo_x, lo_y, hi_x, hi_y = ex - grow, ey - grow, ex + grow, ey + grow
        box[0] = min(box[0], float(lo_x.min()), float(sx.min()))
        box[1] = min(box[1], float(lo_y.min()), float(sy.min()))
        box[2] = max(box[2], float(hi_x.max()), float(sx.max()))
        box[3] = max(box[3], float(hi_y.max()), float(sy.max()))
    return box[0], box[1], box[2], box[3]


def cos_sin(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cos(a), sin(a)``, once for each run of equal values (a scan's beams share the robot's yaw)."""
    runs = equal_runs(a)
    if runs is None:
        return np.cos(a), np.sin(a)
    first, length = runs
    return np.repeat(np.cos(a[first]), length), np.repeat(np.sin(a[first]), length)


def log_seen_box(log: Log, sensors: list[Sensor], calculus, given: dict, where: str = "config"):
    """:func:`seen_box` with the margins ``calculus`` gives these sensors (None: no poses)."""
    if not len(log.poses):
        return None
    params = method_params(calculus, sensors, given, where)
    return seen_box(log, sensors, [calculus.margin(s, p) for s, p in zip(sensors, params)])


def plan_grid(
    log: Log,
    sensors: list[Sensor],
    spec: GridSpec,
    max_cells: int = MAX_CELLS,
    bytes_per_cell: int = 8,
    margins: list[float] | None = None,
) -> Grid:
    """The user's bounds, or what the log saw (:func:`seen_box`: the pose track and the end
    points of its returns) grown by one cell.

    A grid of more than ``max_cells`` cells (however large, even infinite:
    a sensor 1e308 m away) is an InputError before anything is allocated;
    so is a cell wider than :data:`MAX_RESOLUTION` (footprint offsets are
    float32 metres).
    """
    if spec.resolution > MAX_RESOLUTION:
        raise InputError(
            ParamName("resolution"),
            f"{spec.resolution:g} m cells are wider than {MAX_RESOLUTION:g} m (footprint offsets are float32 metres)",
        )
    if spec.bounds is not None:
        box = spec.bounds
    else:
        seen = spec.seen if spec.seen is not None else seen_box(log, sensors, margins)
        r = spec.resolution
        box = (seen[0] - r, seen[1] - r, seen[2] + r, seen[3] + r)
    with np.errstate(over="ignore", invalid="ignore"):
        bounded = math.isfinite((box[2] - box[0]) / spec.resolution * (box[3] - box[1]) / spec.resolution)
    grid = Grid.covering(*box, spec.resolution, snap=spec.bounds is None) if bounded else None
    if grid is None or grid.width * grid.height > max_cells:  # the grid as built: whole cells, snapped
        raise too_many_cells(log.path, None if grid is None else (grid.width, grid.height), max_cells, bytes_per_cell)
    return grid


def too_many_cells(where: str, shape: tuple[int, int] | None, max_cells: int, bytes_per_cell: int) -> InputError:
    """The error for a map of ``shape`` (width, height; None: unbounded) over ``max_cells``."""
    size = "unbounded"
    if shape is not None:
        n = shape[0] * shape[1]
        gb = float(n) * bytes_per_cell / 1e9 if n < 1e300 else math.inf  # n * bytes may be past float64's range
        memory = f"about {gb:.3g} GB" if math.isfinite(gb) else "beyond any memory"
        size = f"{shape[0]:,} x {shape[1]:,} = {n:,} cells ({memory})"
    return InputError(
        where,
        f"the map would be {size}, over max_cells {max_cells:,}; bound it with bounds or a coarser resolution",
        params=("max_cells", "bounds", "resolution"),
    )


#: Decimetre bins of the no-returns counted by sensor (200 m; one more for all beyond).
BEYOND_BINS = 2000


@dataclass
class _Counts:
    total: int = 0
    used: int = 0
    dropped: dict = field(default_factory=dict)
    first: float = math.inf
    last: float = -math.inf
    no_returns: int = 0  # readings at or beyond max range, discarded or clearing
    beyond: dict = field(default_factory=dict)  # by sensor: its finite no-returns by decimetre
    of_sensor: np.ndarray | int = 0  # by sensor: its readings

    def drop(self, reason: str, n: int) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + int(n)

    def beyond_max_range(self, sensor: np.ndarray, r: np.ndarray) -> None:
        """Count finite readings at or beyond their sensor's max range by decimetre (to 200 m; one
        bin past it), to tell a no-return code (one value) from real returns (spread out)."""
        finite = np.isfinite(r)
        sensor, r = sensor[finite].astype(np.int64), r[finite]  # (each sensor's readings counted by the caller)
        bins = (np.minimum(r, BEYOND_BINS / 10) * 10).astype(np.int64)  # past 200 m: the last
        width = BEYOND_BINS + 1
        rows = int(sensor.max()) + 1 if len(sensor) else 0
        by_sensor = np.bincount(sensor * width + bins, minlength=rows * width).reshape(rows, width)  # all sensors
        for s in np.flatnonzero(by_sensor.any(axis=1)).tolist():
            counted = by_sensor[s]
            self.beyond[s] = counted if s not in self.beyond else self.beyond[s] + counted

    def spread_beyond(self, sensors: list[Sensor]) -> dict:
        """By sensor name, for scanners and point sensors: its finite no-returns that are not one
        no-return code (the two fullest neighbouring decimetres, and those past 200 m, left out), and
        the span they lie in (m).  Not for sonar and infrared cones: their long readings are mostly
        specular, and a max range below the sensor's reach is a choice of the model."""
        out = {}
        for s, bins in self.beyond.items():
            if sensors[s].kind in CONE_KINDS:
                continue
            spike = int(np.argmax(bins[:-1] + np.r_[bins[1:-1], 0]))  # the fullest two decimetres
            rest = bins[:-1].copy()
            rest[spike : spike + 2] = 0
            if rest.any():
                at = np.flatnonzero(rest)
                code = spike + int(bins[spike + 1] > bins[spike])  # the fuller of the two: a no-return code's
                out[sensors[s].name] = {
                    "readings": int(rest.sum()),
                    "of": int(np.asarray(self.of_sensor)[s]),
                    "from_m": at[0] / 10,
                    "to_m": (at[-1] + 1) / 10,
                    "max_range_m": float(sensors[s].max_range),
                    "code_m": code / 10 if bins[code] else None,  # its decimetre's start
                }
        return out


class _Gate:
    """[Ivanjko09]'s pose-change gate, per sensor, carried across chunks."""

    def __init__(self, sensors: list[Sensor], spec: GateSpec, resolution: float):
        self.on = np.array([bool(s.gate) for s in sensors])
        self.dmin = resolution * math.sqrt(2) if spec.min_translation is None else spec.min_translation
        self.amin = math.radians(spec.min_rotation_deg)
        self.last: dict[int, tuple[float, float, float]] = {}

    def passes_all(self) -> bool:
        """Whether the gate keeps every reading (no sensor gated, or no least pose change)."""
        return not self.on.any() or (self.dmin <= 0 and self.amin <= 0)

    def __call__(self, sensor: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        keep = np.ones(len(sensor), bool)
        gated = np.flatnonzero(self.on[sensor])
        if not len(gated) or (self.dmin <= 0 and self.amin <= 0):
            return keep
        d2, amin, last = self.dmin * self.dmin, self.amin, self.last
        for k, s, px, py, pa in zip(
            gated.tolist(), sensor[gated].tolist(), x[gated].tolist(), y[gated].tolist(), yaw[gated].tolist()
        ):
            prev = last.get(s)
            if prev is not None:
                dx, dy = px - prev[0], py - prev[1]
                turn = abs((pa - prev[2] + math.pi) % (2 * math.pi) - math.pi)
                if dx * dx + dy * dy < d2 and turn < amin:
                    keep[k] = False
                    continue
            last[s] = (px, py, pa)
        return keep


def _checked(log: Log, sensors: list[Sensor], chunk, r: np.ndarray, counts: _Counts, max_pose_gap: float | None):
    """The robot pose at each reading's measured time and which readings of a chunk pass the
    pose and range checks (``r``: the range each is checked by), with the drops counted: returns
    ``(rx, ry, ryaw, rmax, beyond, keep)`` (``rmax`` float32, ``beyond`` the no-returns, at or
    beyond max range) or None for an empty chunk.  The 2-D and the 3-D placement share it."""
    n = len(chunk)
    counts.total += n
    if not n:
        return None
    counts.first = min(counts.first, float(chunk.time.min()))
    counts.last = max(counts.last, float(chunk.time.max()))
    measured = chunk.measured  # the pose at each reading's own time (a scan's beam k: stamp + k dt)
    rx, ry, ryaw, inside = log.poses.at(measured)
    counts.drop("outside pose span", n - int(inside.sum()))
    if max_pose_gap is not None:
        across = inside & (log.poses.gap(measured) > max_pose_gap)
        counts.drop(POSE_GAP, int(across.sum()))
        inside &= ~across
    tables = (
        np.array([s.min_range for s in sensors], np.float32),
        np.array([s.max_range for s in sensors], np.float32),
        np.array([s.no_return == "clear" for s in sensors]),
    )
    flags = kernel.range_flags(r, inside, chunk.sensor, *tables)  # compiled: the same booleans in one pass
    if flags is not None:
        rmax, beyond, keep, of_sensor, below, n_beyond, dropped = flags
        counts.drop("below min range", below)
        counts.no_returns += n_beyond
        counts.of_sensor = counts.of_sensor + of_sensor
        if n_beyond:
            counts.beyond_max_range(chunk.sensor[beyond], r[beyond])
        counts.drop("no return (at or beyond max range)", dropped)
        return rx, ry, ryaw, rmax, beyond, keep
    rmin, rmax, clear = (t[chunk.sensor] for t in tables)
    below = inside & (r < rmin)
    counts.drop("below min range", int(below.sum()))
    beyond = inside & ~below & (r >= rmax)
    counts.no_returns += int(beyond.sum())
    counts.of_sensor = counts.of_sensor + np.bincount(chunk.sensor, minlength=len(sensors))
    if beyond.any():
        counts.beyond_max_range(chunk.sensor[beyond], r[beyond])
    counts.drop("no return (at or beyond max range)", int((beyond & ~clear).sum()))
    keep = inside & ~below & ~(beyond & ~clear)
    return rx, ry, ryaw, rmax, beyond, keep


def _place(
    log: Log,
    sensors: list[Sensor],
    chunk,
    frame: Frame | None,
    gate: _Gate,
    counts: _Counts,
    max_pose_gap: float | None = None,
) -> Beams | None:
    """One chunk of readings as map-frame beams, with the drops counted (``frame``: the grid a
    sensor must be near to touch, None for no such limit)."""
    checked = _checked(log, sensors, chunk, chunk.range, counts, max_pose_gap)
    if checked is None:
        return None
    rx, ry, ryaw, rmax, beyond, keep = checked
    mounts = tuple(np.array([getattr(s, k) for s in sensors], np.float64) for k in ("x", "y", "yaw"))
    r = chunk.range
    planar = _projected(sensors, chunk, np.where(beyond, rmax, r), beyond)
    if planar is not None:
        reach, bearing, outside = planar
        counts.drop(OUTSIDE_BAND, int((keep & outside).sum()))
        keep &= ~outside
    # compiled: the same floats in one pass, no per-reading mount arrays (planar readings: numpy's)
    origins = None if planar is not None else kernel.sensor_origins(rx, ry, ryaw, chunk.sensor, *mounts[:2])
    if origins is None:
        mx, my = mounts[0][chunk.sensor], mounts[1][chunk.sensor]
        c, s = cos_sin(ryaw)
        sx = rx + c * mx - s * my
        sy = ry + s * mx + c * my
    else:
        sx, sy = origins
    if frame is not None:  # sensors too far outside the grid to touch it
        g = frame.grid
        k = frame.reach_cells() * g.resolution
        x0, y0, x1, y1 = g.bounds
        near = (sx > x0 - k) & (sx < x1 + k) & (sy > y0 - k) & (sy < y1 + k)
        counts.drop("sensor outside the grid", int((keep & ~near).sum()))
        keep &= near
    idx = np.flatnonzero(keep)
    if not gate.passes_all():  # (no gathers for a gate that drops nothing)
        passed = gate(chunk.sensor[idx], rx[idx], ry[idx], ryaw[idx])
        counts.drop("pose-change gate", int((~passed).sum()))
        idx = idx[passed]
    if not len(idx):
        return None
    counts.used += len(idx)
    occupied = ~beyond[idx]
    rng = np.where(occupied, r[idx], rmax[idx]).astype(np.float32) if planar is None else reach[idx]
    if origins is None:
        bearing = chunk.bearing.astype(np.float64) if planar is None else bearing
        yaw = wrap_angle(ryaw[idx] + mounts[2][chunk.sensor[idx]] + bearing[idx])
    else:  # the same floats, one compiled pass
        yaw = kernel.headings(idx, ryaw, chunk.sensor, mounts[2], chunk.bearing)
    return Beams(
        chunk.time[idx],
        chunk.sensor[idx],
        sx[idx],
        sy[idx],
        yaw,
        rng,
        occupied,
        None if chunk.sigma is None else chunk.sigma[idx],
        wrap_angle(ryaw[idx] + mounts[2][chunk.sensor[idx]])
        if any(s.covariance == "stereo" for s in sensors)
        else None,
    )


def placed_readings(log: Log, sensors: list[Sensor], max_pose_gap: float | None = None) -> Iterator[Beams]:
    """Every reading of ``log`` a build would use, as world-frame beams chunk by chunk, with no
    pose-change gate and no grid: what a sensor model is fitted to."""
    gate = _Gate(sensors, GateSpec(0.0, 0.0), 1.0)
    counts = _Counts()
    for chunk in log.chunks():
        beams = _place(log, sensors, chunk, None, gate, counts, max_pose_gap)
        if beams is not None:
            yield beams


def _solid(s: Sensor) -> bool:
    """Whether a sensor's readings need the 3-D projection: a tilted mount or a height band."""
    return not is_level(s.roll, s.pitch) or s.z_min is not None or s.z_max is not None


def _projected(sensors: list[Sensor], chunk, reach: np.ndarray, beyond: np.ndarray):
    """Readings of 3-D mounts projected into the map plane, or None if no sensor needs it.

    A reading's end point in the sensor frame, ``(r cos b, r sin b, z)`` (``z``: a cloud
    point's own height, else 0; ``r``: ``reach``, the range or, for a no-return, the max
    range), is turned by the mount's roll and pitch (its yaw is added later, with the pose's)
    and raised by its height.  Returns float32 planar reaches (``reach`` projected), float64 bearings from the
    sensor's projected origin, and which readings' end points (returns only: a no-return has
    none) lie outside their sensor's ``z_min`` / ``z_max`` band.  An upside-down mount (roll
    pi, pitch 0) mirrors the bearings exactly."""
    solid = [i for i, s in enumerate(sensors) if _solid(s)]
    if not solid or not np.isin(chunk.sensor, solid).any():
        return None
    out = reach.astype(np.float32)
    bearing = chunk.bearing.astype(np.float64)
    outside = np.zeros(len(chunk), bool)
    for i in solid:
        rows = np.flatnonzero(chunk.sensor == i)
        if len(rows):
            z = None if chunk.z is None else chunk.z[rows]
            r, bearing[rows], height = _lift(sensors[i], reach[rows], bearing[rows], z)
            with np.errstate(over="ignore"):
                out[rows] = r.astype(np.float32)
            s = sensors[i]
            lo = -np.inf if s.z_min is None else s.z_min
            hi = np.inf if s.z_max is None else s.z_max
            outside[rows] = ~beyond[rows] & ((height < lo) | (height > hi))
    return out, bearing, outside


def _lift(s: Sensor, r: np.ndarray, b: np.ndarray, z: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """One sensor's end points ``(r cos b, r sin b, z)`` (its frame; ``z`` None: 0) through its
    mount: float64 planar ranges, bearings from the mount's yaw and heights in the robot frame."""
    pz = np.zeros(len(r)) if z is None else z.astype(np.float64)
    lift = s.z or 0.0
    if is_level(s.roll, s.pitch):  # in the plane already
        return r.astype(np.float64), b, lift + pz
    if _flipped(s):  # upside down: the bearings mirrored exactly
        return r.astype(np.float64), -b, lift - pz
    rot = rotation_rpy(s.roll or 0.0, s.pitch or 0.0, 0.0)
    px, py = r * np.cos(b), r * np.sin(b)
    qx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz
    qy = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz
    qz = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz
    return np.hypot(qx, qy), np.arctan2(qy, qx), lift + qz


def _flipped(s: Sensor) -> bool:
    """Whether a mount is upside down and otherwise level: roll pi, pitch 0."""
    return abs(s.pitch or 0.0) <= 1e-12 and abs(abs(s.roll or 0.0) - math.pi) <= 1e-12


def method_params(calculus, sensors: list[Sensor], given: dict, where: str) -> list[dict]:
    """Resolved parameters for each sensor (defaults depend on its model)."""
    for s in sensors:
        if s.model is not None and calculus.models and s.model not in calculus.models:
            raise InputError(
                where,
                f"sensor '{s.name}' asks for model '{s.model}', which {calculus.name} "
                f"does not have (models: {', '.join(calculus.models)})",
            )
    base = resolve_params(calculus.params, given, where)
    params = [resolve_params(calculus.params, given, where, model=s.model or base.get("model")) for s in sensors]
    for s, p in zip(sensors, params):
        if s.kind == "infrared" and "rho_v" in p and "rho_v" not in given and s.max_range:
            p["rho_v"] = s.max_range  # an infrared beam does not fade as a sonar's echo does
    return params


def sensor_groups(sensors: list[Sensor], patterns: dict[str, list[str]] | None = None) -> dict[str, list[int]]:
    """Sensor indices of each group: by shell-style ``patterns`` over sensor names
    and topics (``{"sonar": ["/sonar/*"]}``), or one group per sensor kind."""
    if not patterns:
        groups: dict[str, list[int]] = {}
        for i, s in enumerate(sensors):
            groups.setdefault(s.kind, []).append(i)
        return groups
    groups = {name: [] for name in patterns}
    for i, s in enumerate(sensors):
        names = [
            n
            for n, pats in patterns.items()
            if any(fnmatch.fnmatchcase(s.name, p) or (s.topic and fnmatch.fnmatchcase(s.topic, p)) for p in pats)
        ]
        if len(names) != 1:
            where = "no groups" if not names else f"groups {' and '.join(names)}"
            raise InputError(
                ParamName("groups"),
                f"sensor '{s.name}'{f' (topic {s.topic})' if s.topic else ''} is in {where}; "
                f"each sensor must be in exactly one group",
                params=("groups",),
            )
        groups[names[0]].append(i)
    empty = [n for n, members in groups.items() if not members]
    if empty:
        raise InputError(
            ParamName("groups"),
            f"group '{empty[0]}' matches no sensor of the log (sensors: {', '.join(s.name for s in sensors)})",
        )
    return groups


def _feed(calcs, route: np.ndarray, beams: Beams) -> None:
    """A time-ordered run of beams to the calculus of its group (one calculus: all of them)."""
    if not len(beams):
        return
    if len(calcs) == 1:
        calcs[0].integrate(beams)
        return
    group = route[beams.sensor]
    for k, calc in enumerate(calcs):
        if (group == k).any():
            calc.integrate(beams.take(group == k))


class _Footprints:
    """The robot footprint's evidence, fed in time order with the readings.  Its poses: the pose
    track's own poses and the poses at the readings' distinct times, from the first reading read
    to the last, thinned by :class:`~certgrid.fusion.footprint.FootprintGate`; each goes to the
    calculus after the readings up to its time."""

    def __init__(self, footprint: Footprint, gate: FootprintGate, log: Log, grid: Grid):
        self.footprint, self.gate, self.poses, self.grid = footprint, gate, log.poses, grid
        self.pending: list[tuple[float, float, float, np.ndarray]] = []  # (t, x, y, cells), time order
        self.done: float | None = None  # the last time whose poses were taken
        self.count = {"poses": 0, "cells": 0}

    def add(self, chunk) -> None:
        """The footprint poses of a chunk of readings' time span (after the last chunk's)."""
        if not len(chunk):
            return
        t1 = float(chunk.time.max())
        track = self.poses.time
        lo = 0 if self.done is None else int(np.searchsorted(track, self.done, side="right"))
        first = float(chunk.time.min()) if self.done is None else self.done
        lo = max(lo, int(np.searchsorted(track, first, side="left")))
        hi = int(np.searchsorted(track, t1, side="right"))
        t = np.unique(np.concatenate([track[lo:hi], chunk.time.astype(np.float64)]))
        if self.done is not None:
            t = t[t > self.done]
        self.done = t1 if self.done is None else max(self.done, t1)
        x, y, yaw, inside = self.poses.at(t)
        t, x, y, yaw = t[inside], x[inside], y[inside], yaw[inside]
        for k in np.flatnonzero(self.gate(x, y, yaw)).tolist():
            cells = cells_under(self.grid, self.footprint, float(x[k]), float(y[k]), float(yaw[k]))
            self.count["poses"] += 1
            self.count["cells"] += len(cells)
            if len(cells):
                self.pending.append((float(t[k]), float(x[k]), float(y[k]), cells))

    def feed(self, calcs, route: np.ndarray, beams: Beams) -> None:
        """``beams`` to the calculus, each pending footprint up to their last time after the readings up to its own."""
        lo, done = 0, 0
        last = float(beams.time[-1]) if len(beams) else -math.inf
        if all(calc.footprint_commutes() for calc in calcs):  # an order-free sum: the readings first, in one run
            _feed(calcs, route, beams)
            lo = len(beams)
        for t, x, y, cells in self.pending:
            if t > last:
                break
            if lo < len(beams):
                hi = int(np.searchsorted(beams.time, t, side="right"))
                _feed(calcs, route, beams.take(slice(lo, hi)))
                lo = hi
            for calc in calcs:
                calc.add_footprint(cells, t, x, y)
            done += 1
        del self.pending[:done]
        _feed(calcs, route, beams.take(slice(lo, None)))

    def flush(self, calcs) -> None:
        """Every pending footprint to the calculus (the log's end)."""
        for t, x, y, cells in self.pending:
            for calc in calcs:
                calc.add_footprint(cells, t, x, y)
        self.pending.clear()


def _combined(calculus, calcs, names, params, at: float | None = None) -> MapResult:
    """The map now (evidence decayed to ``at`` if given): one grid's, or the groups' combined."""
    if at is not None:
        for calc in calcs:
            if calc.decay:
                calc.evaporate(at)
    if names == [None]:
        return calcs[0].result()
    parts = {name: calc.result() for name, calc in zip(names, calcs)}
    result = calculus.combine(list(parts.values()), params[0])
    result.groups = parts
    return result


def build_map(
    log: Log,
    sensors: list[Sensor],
    calculus,
    given_params: dict,
    *,
    grid: GridSpec = GridSpec(),
    gate: GateSpec = GateSpec(),
    where: str = "config",
    groups: dict[str, list[int]] | None = None,
    max_cells: int = MAX_CELLS,
    decay: float | None = None,
    snapshot_every: float | None = None,
    progress=None,
    footprint: Footprint | None = None,
) -> MapResult:
    """Integrate every reading of ``log`` with ``calculus`` (a class from METHODS).

    Without ``groups`` every reading goes into one grid, in time order
    (fusion order ``reading``).  With ``groups`` (sensor indices by group
    name) each group's readings build a grid of their own, in the same pass
    over the log, and the grids are combined by the calculus's rule
    (fusion order ``sensor``); the result keeps each group's map.

    ``decay`` (1/s) lets evidence evaporate toward "no information" as
    exp(-decay * age) (calculi whose evidence is a sum); ``snapshot_every``
    (s) keeps the map as it stood every so many seconds after the first
    reading, and at the last ([Moravec88]: maps "extended in the time dimension").

    ``footprint`` (the robot's outline, :mod:`~certgrid.fusion.footprint`): the cells under the
    robot at its poses from the first reading to the last (the pose track's and those at the
    readings' times), once it has moved or turned as far as the pose-change gate asks (``gate``),
    get the calculus's free-space evidence (:meth:`~certgrid.fusion.calculus.Calculus.add_footprint`),
    in time order with the readings ([Moravec88] Inserting Measurements; after a chunk's readings
    where they commute, :meth:`~certgrid.fusion.calculus.Calculus.footprint_commutes`).  Not with ``groups``.
    """
    t_start = time.perf_counter()
    check_poses(log)
    params = method_params(calculus, sensors, given_params, where)
    if decay and not calculus.decays:
        raise InputError(
            ParamName("decay"),
            f"{calculus.name} has no evidence sum to decay (decay works for bayes, dempster and fuzzy)",
        )
    if footprint is not None and groups is not None:
        raise InputError(
            footprint.source,
            "the robot footprint goes into one grid: not with fusion='sensor'",
            params=("fusion",),
        )
    if groups is not None and calculus.combining is None:
        raise InputError(
            ParamName("fusion='sensor'"), f"{calculus.name} maps cannot be combined: {calculus.no_combining}"
        )
    per_cell = calculus(Frame(Grid(0.0, 0.0, 1.0, 1, 1), 0), sensors, params).bytes_per_cell()
    cones = [(s, p) for s, p in zip(sensors, params) if s.kind in CONE_KINDS]
    margins = [calculus.margin(s, p) for s, p in zip(sensors, params)]
    g = plan_grid(log, sensors, grid, max_cells, per_cell * (len(groups) if groups else 1), margins)
    reach = max((s.max_range + calculus.margin(s, p) for s, p in cones), default=0.0)
    pad = reach / g.resolution  # the frame's margin holds a cone's footprint: as wide as its range
    if not math.isfinite(pad) or (g.width + 2 * pad) * (g.height + 2 * pad) > max_cells:
        shape = (int(g.width + 2 * pad), int(g.height + 2 * pad)) if math.isfinite(pad) else None
        raise too_many_cells(log.path, shape, max_cells, per_cell)
    frame = Frame.for_reach(g, reach)
    names = list(groups) if groups is not None else [None]
    calcs = [calculus(frame, sensors, params) for _ in names]
    for calc in calcs:
        calc.decay = float(decay or 0.0)
    route = np.zeros(len(sensors), np.int64)
    for k, name in enumerate(names):
        if name is not None:
            route[groups[name]] = k
    counts = _Counts()
    gates = _Gate(sensors, gate, g.resolution)
    steps = (
        None if footprint is None else _Footprints(footprint, FootprintGate(gates.dmin, gate.min_rotation_deg), log, g)
    )
    feed = _feed if steps is None else steps.feed
    snapshots: list = []
    next_snapshot = None
    t_read = t_integrate = 0.0
    t0 = time.perf_counter()
    owned = getattr(calcs[0], "owned_readings", None)  # a moravec part: the readings of its own batches
    for chunk in log.chunks():
        if owned is not None and not len(chunk := owned(chunk)):
            continue
        t1 = time.perf_counter()
        t_read += t1 - t0
        beams = _place(log, sensors, chunk, frame, gates, counts, gate.max_pose_gap)
        if steps is not None:
            steps.add(chunk)
        while beams is not None and snapshot_every and len(beams):
            if next_snapshot is None:
                next_snapshot = float(beams.time[0]) + snapshot_every
            cut = int(np.searchsorted(beams.time, next_snapshot, side="left"))
            if cut == len(beams):
                break
            feed(calcs, route, beams.take(slice(0, cut)))
            now = _combined(calculus, calcs, names, params, next_snapshot)
            snapshots.append((next_snapshot, MapResult(now.grid, now.method, now.occupancy, now.observed)))
            beams = beams.take(slice(cut, None))
            next_snapshot += snapshot_every
        if beams is not None:
            feed(calcs, route, beams)
        t0 = time.perf_counter()
        t_integrate += t0 - t1
        if progress is not None:
            progress(len(chunk))
    readings = {"total": counts.total, "used": counts.used, "discarded": dict(counts.dropped)}
    problem = why_no_map(readings, (counts.first, counts.last), log.poses, log.skipped)
    if problem:
        raise NoReadings(log.path, problem, readings, (counts.first, counts.last))
    if steps is not None:
        steps.flush(calcs)
    result = _combined(calculus, calcs, names, params)
    if snapshot_every:
        snapshots.append((counts.last, MapResult(result.grid, result.method, result.occupancy, result.observed)))
        result.snapshots = snapshots
    result.info.update(
        {
            "parameters": params[0]
            if len(params) == 1 or all(p == params[0] for p in params)
            else {s.name: p for s, p in zip(sensors, params)},
            "readings": readings,
            "no_returns": counts.no_returns,
            "beyond_max_range": counts.spread_beyond(sensors),
            "cell_updates": int(sum(c.cell_updates for c in calcs)),
            "footprint_cells": int(sum(c.footprint_cells for c in calcs)),
            "timings": {"read_s": t_read, "integrate_s": t_integrate, "build_s": time.perf_counter() - t_start},
            "order_dependent": bool(calcs[0].order_dependent),  # an instance's: bayes's wedge model is
            "fusion": "reading" if groups is None else "sensor",
            "robot_footprint": None if steps is None else {**footprint.describe(), **steps.count},
            "groups": None if groups is None else {n: [sensors[i].name for i in groups[n]] for n in names},
            "grid_bytes": int(
                sum(
                    a.nbytes
                    for c in calcs
                    for k, a in vars(c).items()
                    if isinstance(a, np.ndarray) and not k.startswith("_")
                )
            ),
            "bytes_per_cell": sum(c.bytes_per_cell() for c in calcs),
        }
    )
    return result

"""Sensor models learned from logs: ``certgrid calibrate``.

[Moravec88] ("Measurement Errors") learns a sensor's error rates from the maps its readings
build: "each time a map is constructed from many sensor readings, the correlation of each cell
in each individual sensor profile with the area of the total map it overlays is recorded".
certgrid does this reading by reading.  Against a reference occupancy (a truth map, or the map
the readings themselves build), each reading's *expected* range is the distance to the nearest
occupied reference cell inside its lobe; comparing it with the measured range gives

- the lobe half-angle: the one under which the most readings are explained (their range within
  the noise of the expected one), tried in steps of :data:`ANGLE_STEP_DEG`;
- the range noise: sigma / distance, from the median absolute deviation of the explained ones;
- ``e_hit``, the phantom rate: readings shorter than the nearest wall (an empty cell that acted
  as occupied), or an echo where no wall is in reach;
- ``e_miss``, the miss rate: readings past the nearest wall, or no echo where one is in reach;
- the outlier rate: phantoms and misses over the chance that a uniformly random range would be
  one (a random range can land on the wall);
- for lasers, OctoMap's inverse model: ``p_hit``, how often a beam's end cell is occupied, and
  ``p_miss``, how often a cell it crosses is.

With a truth map, the values of ``bayes`` are then chosen by the maps they build: the
quadratic model's ``p_o``, ``p_e``, ``rho_v``, ``delta_r`` and the sonars' half-angle ([Ivanjko09]
eq 1, 2, 7-10), the wedge's ``e_hit``/``e_miss`` ([Moravec88] eq 26-28), the lasers' ``p_hit``/
``p_miss``: coordinate ascent on the AUC against the truth from the given values, over grids that
hold the fitted and the given values, among values whose F1 is no lower than the given values'.
The written config never scores lower than the given one.  The fitted rates are measurements;
as log-odds evidence they would count each cell once per reading crossing it, which is why the
maps choose.  Without a truth, Moravec's iteration: build with the wedge model, fit ``e_hit`` and
``e_miss`` to the map, rebuild, until they stop changing; a map cannot say how wide the lobe or
how strong the evidence that drew it was, so nothing else is learnt.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from certgrid.fusion.build import build_log
from certgrid.fusion.options import BuildOptions
from certgrid.fusion.pipeline import placed_readings
from certgrid.fusion.prepare import prepare_build
from certgrid.fusion.types import Beams
from certgrid.readers.base import CONE_KINDS, InputError, Sensor
from certgrid.readers.config import dump_config, toml_key
from certgrid.readers.mapfile import Map, as_map
from certgrid.readers.raycast import cast_rays

from .compare import compare_maps
from .fuse import map_of_result

__all__ = ["SensorFit", "Calibration", "calibrate", "fit_sensor", "nearest_walls", "MODELS"]

#: The sonar models ``calibrate`` writes parameters for.
MODELS = ("quadratic", "wedge")
#: Lobe half-angles are tried in steps of this many degrees, up to :data:`MAX_HALF_ANGLE_DEG`.
ANGLE_STEP_DEG = 0.5
MAX_HALF_ANGLE_DEG = 30.0
#: Readings fitted per sensor kind at most (evenly spread over the logs): enough for rates of 1e-4.
MAX_FIT_READINGS = 50_000
#: Rays cast in one call at most (their marching arrays grow with this times the steps of the reach).
CAST_RAYS = 20_000
#: An explained reading lies within this many sigmas of its expected range (and within a cell).
TOLERANCE_SIGMAS = 3.0
#: The quadratic model's values tried against a truth map.
P_O_GRID = tuple(round(0.55 + 0.05 * k, 2) for k in range(9))  # 0.55 .. 0.95
P_E_GRID = tuple(round(0.05 + 0.05 * k, 2) for k in range(9))  # 0.05 .. 0.45
#: Self-consistent iteration: at most this many iterations, stopping when values move less than this.
MAX_ITERATIONS = 6
STEADY = {"half_angle_deg": 0.5, "noise": 0.002, "e_hit": 0.005, "e_miss": 0.005}
#: The self-consistent reference: cells the map holds more likely occupied than not are walls (a
#: wedge map's walls are faint: each reading adds little to a wide range arc).
SELF_OCCUPIED = 0.5
#: Fitted rates are kept inside these bounds: bayes needs 0 < e < 1/2, 1/2 < p_hit < 1, 0 < p_miss < 1/2.
RATE_BOUNDS = (0.005, 0.45)
P_HIT_BOUNDS = (0.55, 0.99)
P_MISS_BOUNDS = (0.01, 0.45)


@dataclass(frozen=True)
class SensorFit:
    """What the readings of one kind of sensor say about it (see the module docstring).

    ``explained`` is the fraction of readings within the noise of their expected range under the
    fitted half-angle, ``explained_before`` under the sensors' given one.
    """

    kind: str
    sensors: tuple[str, ...]
    readings: int
    half_angle_deg: float | None
    given_half_angle_deg: float | None
    noise: float
    e_hit: float
    e_miss: float
    outlier_rate: float
    rho_v: float | None
    median_range: float
    explained: float
    explained_before: float
    p_hit: float | None = None
    p_miss: float | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"sensors": list(self.sensors)}


@dataclass(frozen=True)
class Calibration:
    """The fit and the config it makes: ``config_text`` is TOML that ``certgrid build`` reads."""

    reference: str  # "truth" or "self"
    truth: str | None
    logs: tuple[str, ...]
    model: str
    fits: tuple[SensorFit, ...]
    sensor_values: dict  # sensor name -> {key: value} written to [sensors.NAME]
    method_values: dict  # key -> value written to [method.bayes]
    given: dict  # key -> the value before calibration (half_angle_deg: every sonar's)
    auc_before: float | None
    auc_after: float | None
    f1_before: float | None
    f1_after: float | None
    iterations: tuple[dict, ...]
    config_text: str

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["fits"] = [f.to_dict() for f in self.fits]
        out["logs"] = list(self.logs)
        out["iterations"] = list(self.iterations)
        del out["config_text"]
        return out


# --- expected ranges --------------------------------------------------------------------------


def nearest_walls(reference: Map, beams: Beams, reach: np.ndarray, max_steps: int) -> np.ndarray:
    """``(n, max_steps + 1)`` float64: for each beam, the distance to the nearest occupied
    reference cell within half-angle ``j * ANGLE_STEP_DEG`` of its axis (column ``j``; column 0
    the axis alone), ``inf`` where none lies within the beam's ``reach``.

    Rays are cast every :data:`ANGLE_STEP_DEG` across the widest lobe and the nearest hit kept
    outward from the axis, so every half-angle costs one pass."""
    n = len(beams)
    offsets = np.radians(np.arange(-max_steps, max_steps + 1) * ANGLE_STEP_DEG)
    fan = len(offsets)
    dist = np.empty((n, fan))
    block = max(1, CAST_RAYS // fan)  # the rays cast together: bounded memory, whatever the log
    for a in range(0, n, block):
        b = min(n, a + block)
        angle = (beams.yaw[a:b, None] + offsets[None, :]).ravel()
        x, y = np.repeat(beams.x[a:b], fan), np.repeat(beams.y[a:b], fan)
        dist[a:b] = cast_rays(reference, x, y, angle, float(reach[a:b].max(initial=0.0))).reshape(b - a, fan)
    dist[dist > reach[:, None]] = np.inf
    out = np.empty((n, max_steps + 1))
    out[:, 0] = dist[:, max_steps]
    for j in range(1, max_steps + 1):
        out[:, j] = np.minimum(out[:, j - 1], np.minimum(dist[:, max_steps - j], dist[:, max_steps + j]))
    return out


@dataclass(frozen=True)
class _Outcome:
    explained: np.ndarray
    short: np.ndarray
    long: np.ndarray
    tolerance: np.ndarray


def _outcome(expected, measured, echo, noise: float, cell: float) -> _Outcome:
    """Each reading explained, short (a phantom) or long (a miss) against its expected range."""
    wall = np.isfinite(expected)
    tol = np.maximum(TOLERANCE_SIGMAS * noise * np.where(wall, expected, 0.0), cell)
    near = np.abs(measured - np.where(wall, expected, 0.0)) <= tol
    explained = np.where(wall, echo & near, ~echo)
    short = echo & (~wall | (measured < expected - tol))
    long = wall & (~echo | (measured > expected + tol))
    return _Outcome(explained, short, long, tol)


def _noise(expected, measured, echo, cell: float, guess: float) -> float:
    """sigma / distance of the readings near their expected range (1.4826 x the median absolute
    deviation of the relative error, a robust standard deviation)."""
    wall = np.isfinite(expected) & echo & (expected > 0)
    e = expected[wall]
    rel = (measured[wall] - e) / e
    near = np.abs(measured[wall] - e) <= np.maximum(6 * guess * e, 2 * cell)
    if near.sum() < 10:
        return guess
    r = rel[near]
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _visibility(expected, explained, reach: float) -> float:
    """[Ivanjko09]'s visibility radius rho_v read from the readings: the distance beyond which
    readings are explained half as often as those within 1 m (``reach`` where they never are)."""
    wall = np.isfinite(expected)
    near = explained[wall & (expected < 1.0)]
    if len(near) < 10:
        return reach
    level = 0.5 * near.mean()
    edges = np.arange(1.0, reach, 0.25)
    for lo in edges:
        band = wall & (expected >= lo) & (expected < lo + 0.25)
        if band.sum() >= 10 and explained[band].mean() < level:
            return float(lo)
    return reach


def _laser_rates(reference: Map, beams: Beams, measured: np.ndarray, echo: np.ndarray) -> tuple[float, float]:
    """(p_hit, p_miss): how often a beam's end cell, and a cell it crosses, is occupied in the reference."""
    walls = reference.occupied
    half = 0.5 * reference.resolution
    c, s = np.cos(beams.yaw), np.sin(beams.yaw)
    end = measured[echo] + half  # just past the edge the range reaches
    ex, ey = beams.x[echo] + c[echo] * end, beams.y[echo] + s[echo] * end
    hits = _occupied_at(reference, walls, ex, ey)
    steps = np.maximum((measured - reference.resolution) / half, 0).astype(np.int64)
    crossed = samples = 0
    block = max(1, CAST_RAYS * 8 // max(1, int(steps.max(initial=1))))  # bounded memory
    for a in range(0, len(steps), block):
        n = steps[a : a + block]
        k = np.arange(int(n.max(initial=0)))
        along = k[None, :] < n[:, None]
        t = (k[None, :] + 0.5) * half
        x = beams.x[a : a + block, None] + c[a : a + block, None] * t
        y = beams.y[a : a + block, None] + s[a : a + block, None] * t
        crossed += int(_occupied_at(reference, walls, x[along], y[along]).sum())
        samples += int(along.sum())
    p_hit = float(hits.mean()) if len(hits) else P_HIT_BOUNDS[1]
    p_miss = crossed / samples if samples else P_MISS_BOUNDS[0]
    return float(np.clip(p_hit, *P_HIT_BOUNDS)), float(np.clip(p_miss, *P_MISS_BOUNDS))


def _occupied_at(reference: Map, walls: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    r, c = reference.local(x, y)
    r, c = np.floor(r).astype(np.int64), np.floor(c).astype(np.int64)
    h, w = reference.shape
    inside = (r >= 0) & (c >= 0) & (r < h) & (c < w)
    out = np.zeros(len(x), bool)
    out[inside] = walls[r[inside], c[inside]]
    return out


def fit_sensor(
    reference: Map, beams: Beams, sensors: list[Sensor], kind: str, *, noise_guess: float = 0.02, lobe: bool = True
) -> SensorFit:
    """Fit one kind of sensor (its ``beams``, world frame) to the ``reference`` occupancy
    (``lobe=False``: keep the sensors' given half-angle)."""
    max_range = np.array([s.max_range for s in sensors])[beams.sensor]
    measured = beams.range.astype(np.float64)
    echo = np.asarray(beams.occupied, bool)
    cone = kind in CONE_KINDS
    steps = int(round(MAX_HALF_ANGLE_DEG / ANGLE_STEP_DEG)) if cone else 0
    walls = nearest_walls(reference, beams, max_range, steps)
    cell = reference.resolution
    given = np.degrees([s.half_angle for s in sensors if s.kind == kind]) if cone else np.zeros(1)
    given_step = int(round(float(np.median(given)) / ANGLE_STEP_DEG)) if cone else 0  # the nearest tried
    noise = _noise(walls[:, min(given_step, steps)], measured, echo, cell, noise_guess)
    best = given_step
    for _ in range(3):  # half-angle and noise, each given the other
        counts = [_outcome(walls[:, j], measured, echo, noise, cell).explained.sum() for j in range(steps + 1)]
        best = (max(1, int(np.argmax(counts))) if lobe else min(given_step, steps)) if cone else 0
        noise = _noise(walls[:, best], measured, echo, cell, noise)
    expected = walls[:, best]
    out = _outcome(expected, measured, echo, noise, cell)
    before = _outcome(walls[:, min(given_step, steps)], measured, echo, noise, cell)
    # a uniformly random range in [0, max_range) falls short of the wall with chance (E - tol) / max
    # range; the short side alone, as a reading past the wall may also be a lobe edge not heard
    has_wall = np.isfinite(expected)
    q = np.where(has_wall, np.maximum(expected - out.tolerance, 0.0) / max_range, 1.0)
    p_hit = p_miss = None
    if not cone:
        p_hit, p_miss = _laser_rates(reference, beams, measured, echo)
    reach = float(max_range.max(initial=0.0))
    return SensorFit(
        kind=kind,
        sensors=tuple(sorted({sensors[i].name for i in np.unique(beams.sensor).tolist()})),
        readings=len(beams),
        half_angle_deg=best * ANGLE_STEP_DEG if cone else None,
        given_half_angle_deg=round(float(np.median(given)), 3) if cone else None,
        noise=noise,
        e_hit=float(np.clip(out.short.mean(), *RATE_BOUNDS)),
        e_miss=float(np.clip(out.long[has_wall].mean() if has_wall.any() else 0.0, *RATE_BOUNDS)),
        outlier_rate=float(min(1.0, out.short.sum() / max(q.sum(), 1e-12))),
        rho_v=_visibility(expected, out.explained, reach) if cone else None,
        median_range=float(np.median(measured[echo])) if echo.any() else reach,
        explained=float(out.explained.mean()),
        explained_before=float(before.explained.mean()),
        p_hit=p_hit,
        p_miss=p_miss,
    )


# --- the readings -----------------------------------------------------------------------------


def _readings(logs: Sequence[str], options: BuildOptions) -> tuple[list[Sensor], dict[str, Beams], object]:
    """Every log's placed readings pooled per sensor kind (sensors of the first log's names),
    thinned evenly to :data:`MAX_FIT_READINGS`; and the first log's config."""
    chunks: dict[str, list[Beams]] = {}
    names: list[Sensor] = []
    config = None
    for path in logs:
        prepared = prepare_build(path, options)
        config = config or prepared.config
        index = {}
        for s in prepared.sensors:
            if s.name not in {t.name for t in names}:
                names.append(s)
            index[len(index)] = [t.name for t in names].index(s.name)
        remap = np.array([index[k] for k in range(len(prepared.sensors))], np.int32)
        # no-return readings are kept (as clearing readings): a miss is a reading past a wall
        hearing = [dataclasses.replace(s, no_return="clear") for s in prepared.sensors]
        for beams in placed_readings(prepared.log, hearing):
            beams = dataclasses.replace(beams, sensor=remap[beams.sensor])
            kinds = np.array([names[i].kind for i in range(len(names))])[beams.sensor]
            for kind in np.unique(kinds).tolist():
                chunks.setdefault(kind, []).append(beams.take(kinds == kind))
    pooled = {}
    for kind, parts in chunks.items():
        beams = Beams.joined(parts)
        if len(beams) > MAX_FIT_READINGS:
            beams = beams.take(np.linspace(0, len(beams) - 1, MAX_FIT_READINGS).astype(np.int64))
        pooled[kind] = beams
    return names, pooled, config


# --- model parameters -------------------------------------------------------------------------

#: The laser values tried against a truth map (OctoMap's inverse model).
P_HIT_GRID = tuple(round(0.55 + 0.05 * k, 2) for k in range(9))  # 0.55 .. 0.95
P_MISS_GRID = tuple(round(0.05 + 0.05 * k, 2) for k in range(8))  # 0.05 .. 0.40
#: The wedge's rates tried against a truth map, beside the fitted ones.
RATE_GRID = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3)
#: Against a truth, fewer readings than this within the noise of its walls: not a map of the place.
MIN_EXPLAINED = 0.5
#: Keys that set every sonar's ``[sensors.NAME]`` table rather than ``[method.bayes]``.
LOBE = "half_angle_deg"


def _given(config, model: str) -> dict:
    """The bayes values the config gives, the defaults for ``model`` where it gives none."""
    from certgrid.fusion import METHODS
    from certgrid.fusion.types import resolve_params

    return resolve_params(METHODS["bayes"].params, config.methods.get("bayes", {}), "config", model=model)


def _choices(fits: list[SensorFit], given: dict, model: str, resolution: float) -> tuple[dict, dict]:
    """(start, choices): the given values of every key a fit can move, and the values tried for
    each against a truth (the fitted and the given among them)."""
    start: dict = {}
    choices: dict = {}
    for f in fits:
        if f.kind == "sonar" and model == "wedge":
            start.update(model="wedge", e_hit=given["e_hit"], e_miss=given["e_miss"])
            choices["e_hit"] = (round(f.e_hit, 4), given["e_hit"], *RATE_GRID)
            choices["e_miss"] = (round(f.e_miss, 4), given["e_miss"], *RATE_GRID)
        elif f.kind == "sonar":
            delta_r = round(max(2 * f.noise * f.median_range, resolution), 4)
            start.update({LOBE: f.given_half_angle_deg}, model="quadratic")
            start.update({k: given[k] for k in ("p_o", "p_e", "rho_v", "delta_r")})
            choices[LOBE] = (f.half_angle_deg, f.given_half_angle_deg)
            choices.update(p_o=P_O_GRID, p_e=P_E_GRID, rho_v=(round(f.rho_v, 3), given["rho_v"]))
            choices["delta_r"] = (delta_r, given["delta_r"])
        elif f.kind not in CONE_KINDS:
            start.update(p_hit=given["p_hit"], p_miss=given["p_miss"])
            choices.update(p_hit=(*P_HIT_GRID, given["p_hit"]), p_miss=(*P_MISS_GRID, given["p_miss"]))
    return start, choices


def _split(values: dict, sensors: list[Sensor]) -> tuple[dict, dict]:
    """``values`` as ``[sensors.NAME]`` tables (the lobe, for every sonar) and ``[method.bayes]`` keys."""
    per_sensor = {s.name: {LOBE: values[LOBE]} for s in sensors if s.kind == "sonar"} if LOBE in values else {}
    return per_sensor, {k: v for k, v in values.items() if k != LOBE}


def _sets(values: dict, sensors: list[Sensor]) -> tuple[str, ...]:
    """The values as ``--set`` assignments."""
    per_sensor, method = _split(values, sensors)
    out = [f"sensors.{toml_key(n)}.{k}={v!r}" for n, kv in per_sensor.items() for k, v in kv.items()]
    out += [f'method.bayes.{k}="{v}"' if isinstance(v, str) else f"method.bayes.{k}={v!r}" for k, v in method.items()]
    return tuple(out)


def _maps(logs: Sequence[str], options: BuildOptions, sets: tuple[str, ...]) -> list[Map]:
    o = dataclasses.replace(options, method="bayes", sets=options.sets + sets, fusion="reading")
    return [map_of_result(build_log(path, o), path) for path in logs]


def _scores(maps: list[Map], truth: Map) -> tuple[float, float]:
    """(AUC, F1) against the truth, averaged over the maps."""
    scores = compare_maps(maps, truth, truth_resample=True)
    auc = [s.auc for s in scores if s.auc is not None]
    f1 = [s.f1 for s in scores if s.f1 is not None]
    return float(np.mean(auc)) if auc else math.nan, float(np.mean(f1)) if f1 else 0.0


def _ascend(score, start: dict, choices: dict) -> dict:
    """Coordinate ascent of ``score(values)`` from ``start`` over ``choices`` (two sweeps at
    most): the best values met, ``start`` if none beats it."""
    best, top = start, score(start)
    for _ in range(2):
        moved = False
        for name, grid in choices.items():
            for value in dict.fromkeys(grid):
                trial = dict(best, **{name: value})
                if trial.get("p_e", 0.0) >= trial.get("p_o", 1.0):
                    continue
                if (s := score(trial)) > top + 1e-9:
                    best, top, moved = trial, s, True
        if not moved:
            break
    return best


def _against_truth(logs, options, truth: Map, start: dict, choices: dict, sensors) -> tuple[dict, tuple, tuple]:
    """The values with the highest AUC against the truth among those whose F1 is no lower than
    the given values' (the AUC ranks cells whatever the threshold, and alone favours weak hits
    that leave almost no cell occupied); their scores and the given values' scores."""
    cache: dict = {}

    def scores(values: dict) -> tuple[float, float]:
        key = tuple(sorted(values.items()))
        if key not in cache:
            cache[key] = _scores(_maps(logs, options, _sets(values, sensors)), truth)
        return cache[key]

    before = scores(start)
    if not math.isfinite(before[0]):
        raise InputError(truth.path, "the maps of the logs share no known cell with it: is it a map of this place?")
    best = _ascend(lambda v: scores(v)[0] if scores(v)[1] >= before[1] - 1e-9 else -math.inf, start, choices)
    return best, scores(best), before


def _check_truth(truth: Map, fits: list[SensorFit], resolution: float) -> None:
    """A truth the readings fit: on the map's lattice (a whole fraction of its cells), and near
    the walls most readings report."""
    ratio = resolution / truth.resolution
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise InputError(
            truth.path,
            f"its {truth.resolution:g} m cells do not divide the map's {resolution:g} m: build at a multiple of "
            f"{truth.resolution:g} m (resolution)",
            params=("resolution",),
        )
    for f in fits:
        if f.explained < MIN_EXPLAINED:
            raise InputError(
                truth.path,
                f"only {100 * f.explained:.0f} % of the {f.kind} readings lie near its walls: "
                "is it a map of this place, in the log's frame?",
            )


def calibrate(
    logs: Sequence[str | os.PathLike],
    *,
    truth: Map | str | os.PathLike | None = None,
    options: BuildOptions = BuildOptions(),
    model: str = "quadratic",
) -> Calibration:
    """Learn the sensor model parameters of ``logs`` (see the module docstring).

    Parameters
    ----------
    logs : sequence of path
        Logs of one robot (the first log's config is the one calibrated).
    truth : Map or path, optional
        A map of the place (map_server or NPZ); without it, Moravec's self-consistent iteration
        of the wedge model's rates (``model="wedge"`` only).
    options : BuildOptions
        How the logs are read and built (config, resolution, max range ...); the method is bayes.
    model : {"quadratic", "wedge"}
        The sonar model whose parameters are written.

    Returns
    -------
    Calibration
        The fits, the values given and written, the AUC and F1 before and after (with a truth)
        and the config text.
    """
    if model not in MODELS:
        raise InputError("model", f"unknown sonar model '{model}' (models: {', '.join(MODELS)})", params=("model",))
    if truth is None and model != "wedge":
        raise InputError(
            "model",
            "without a truth map only the wedge model's error rates are learnt (a map cannot measure "
            "the lobe or the evidence that drew it): give truth=MAP, or model='wedge'",
            params=("truth", "model"),
        )
    logs = [os.fspath(p) for p in logs]
    if not logs:
        raise InputError("logs", "no log to calibrate from", params=("logs",))
    options = dataclasses.replace(options, method="bayes", fusion="reading")
    sensors, pooled, config = _readings(logs, options)
    if not pooled:
        raise InputError(logs[0], "holds no readings a map would use: nothing to calibrate")
    if truth is None and "sonar" not in pooled:
        raise InputError(logs[0], "holds no sonar readings: without a truth map only a sonar wedge is learnt")
    resolution = options.resolution or config.resolution
    given = _given(config, model)
    iterations: list[dict] = []
    scores_before = scores_after = (None, None)
    truth_map = as_map(truth).classified() if truth is not None else None
    if truth_map is not None:
        fits = [fit_sensor(truth_map, beams, sensors, kind) for kind, beams in sorted(pooled.items())]
        _check_truth(truth_map, fits, resolution)
        start, choices = _choices(fits, given, model, resolution)
        values, scores_after, scores_before = _against_truth(logs, options, truth_map, start, choices, sensors)
        iterations.append(_iteration(fits))
    else:
        start = {"model": "wedge", "e_hit": given["e_hit"], "e_miss": given["e_miss"]}
        values, fits = start, []
        for _ in range(MAX_ITERATIONS):
            reference = _merged(_maps(logs, options, _sets(values, sensors)))
            new = [fit_sensor(reference, pooled["sonar"], sensors, "sonar", lobe=False)]
            iterations.append(_iteration(new))
            steady = fits and _steady(fits, new)
            fits = new
            values = {"model": "wedge", "e_hit": round(new[0].e_hit, 4), "e_miss": round(new[0].e_miss, 4)}
            if steady:
                break
    per_sensor, method = _split(values, sensors)
    data = copy.deepcopy(config.data)
    for name, table in per_sensor.items():
        data.setdefault("sensors", {}).setdefault(name, {}).update(table)
    data.setdefault("method", {}).setdefault("bayes", {}).update(method)
    changes = {k: (start.get(k), v) for k, v in values.items()}
    header = _header(logs, truth_map, fits, changes, scores_before, scores_after, len(iterations))
    return Calibration(
        reference="truth" if truth_map is not None else "self",
        truth=None if truth_map is None else truth_map.path,
        logs=tuple(logs),
        model=model,
        fits=tuple(fits),
        sensor_values=per_sensor,
        method_values=method,
        given={k: start.get(k) for k in values},
        auc_before=scores_before[0],
        auc_after=scores_after[0],
        f1_before=scores_before[1],
        f1_after=scores_after[1],
        iterations=tuple(iterations),
        config_text=dump_config(data, header),
    )


def _merged(maps: list[Map]) -> Map:
    """The reference of the self-consistent iteration: the logs' maps (one log: its map)."""
    if len(maps) == 1:
        return maps[0].classified(SELF_OCCUPIED, 0.25)
    from certgrid.analysis.fuse import fuse_files  # several logs of one place: one map of them

    return map_of_result(fuse_files(maps), "fused map").classified(SELF_OCCUPIED, 0.25)


def _iteration(fits: list[SensorFit]) -> dict:
    keys = ("half_angle_deg", "noise", "e_hit", "e_miss", "outlier_rate", "explained")
    return {f.kind: {k: getattr(f, k) for k in keys} for f in fits}


def _steady(old: list[SensorFit], new: list[SensorFit]) -> bool:
    for a, b in zip(old, new):
        for key, step in STEADY.items():
            x, y = getattr(a, key), getattr(b, key)
            if x is not None and y is not None and abs(x - y) > step:
                return False
    return True


def _header(logs, truth, fits, changes: dict, before: tuple, after: tuple, iterations: int) -> str:
    """What the fit found and what it wrote, as the config's first comment lines."""
    lines = [f"certgrid calibrate: {', '.join(os.path.basename(p) for p in logs)}"]
    lines.append(
        f"against {os.path.basename(truth.path)}"
        if truth is not None
        else f"by Moravec's iteration, {iterations} iterations"
    )
    for f in fits:
        sample = "" if f.readings < MAX_FIT_READINGS else " (an even sample)"
        lobe = f", lobe half-angle {f.half_angle_deg:g} deg" if f.half_angle_deg is not None and truth else ""
        lines.append(
            f"{f.kind}: {f.readings} readings{sample}{lobe}, range noise {100 * f.noise:.2f} % of the range, "
            f"{100 * f.explained:.1f} % near a wall, e_hit {f.e_hit:.4f}, e_miss {f.e_miss:.4f}"
        )
    for key, (old, new) in changes.items():
        where = f"sensors.*.{key}" if key == LOBE else f"method.bayes.{key}"
        lines.append(f"{where}: {old!r} -> {new!r}" if old != new else f"{where}: {new!r} (unchanged)")
    if before[0] is not None:
        lines.append(
            "against the truth: AUC {:.4f} -> {:.4f}, F1 {:.4f} -> {:.4f}".format(
                *before[:1], after[0], before[1], after[1]
            )
        )
    return "\n".join(lines)

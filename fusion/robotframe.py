"""Robot-centred maps: the map in the frame of the robot's last pose, old readings blurred by the
uncertainty of the robot's motion since they were taken ([Moravec88], "robot coordinates").

    Log -> poses in the final robot frame (rigid) -> readings in bands of like uncertainty
        -> one grid per band (one pass) -> oldest first: the grid so far blurred toward
        "no information" by the moves since, the next band combined in (the calculus's
        combine) -> MapResult, the robot at (0, 0) heading along +x

[Moravec88]: "If the certainty grid is maintained so it is accurate with respect to the robot's
present position (so-called robot coordinates), then the past positions of the robot will be
uncertain ... blurring the certainty grid accumulated from previous readings ... New readings are
inserted without blur"; old readings "will have their effect gradually diffused by this operation
until they eventually evaporate to the background certainty value".

Certgrid builds such a map in batch, at the time of the window's last reading, from the readings
of the last ``window`` seconds.  The motion between a reading and that time is taken as many
independent small moves whose variances add: after ``d`` metres travelled and ``a`` radians
turned, the past pose is uncertain by

    sigma_xy^2  = drift_per_metre^2 * d                        (m^2)
    sigma_yaw^2 = drift_deg_per_turn^2 * a / (2 pi)            (deg^2)

(``[robot] drift_per_metre``: the position's standard deviation after one metre;
``drift_deg_per_turn``: the heading's after one full turn).  A heading error turns the past about
the robot, so evidence ``r`` metres from the robot moves by ``r * sigma_yaw`` across: a cell's
blur is the isotropic Gaussian of sigma(r) = sqrt(sigma_xy^2 + (r sigma_yaw)^2) (the arc drawn
as a disc, an approximation).  Readings are grouped into bands, each one's blur at the sensors'
farthest reach up to a factor :data:`BAND_RATIO` above the band before; the sharpest band (under
half a cell) is not blurred.
As [Moravec88] keeps the grid, the bands are folded in oldest first, the grid so far blurred by
the variance the moves between two bands add (:func:`accumulate`); a blur is the cell's value
marginalised over the pose error, taken in probability for log-odds layers (:func:`blurred_map`).
Where the log's poses carry their odometry's covariance (nav_msgs/Odometry,
PoseWithCovarianceStamped: dead reckoning's accumulated variance), the uncertainty between two
times is the variance gained between them; else it comes from the config's drift rates (or their
defaults).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from certgrid.readers.base import InputError, Log, ParamName, PoseTrack, wrap_angle

from . import METHODS
from .geometry import Frame, Grid
from .models import P_EPS
from .pipeline import GateSpec, GridSpec, build_map, method_params, plan_grid
from .types import MapResult

__all__ = [
    "FRAMES",
    "DEFAULT_WINDOW",
    "Drift",
    "to_robot_frame",
    "travelled",
    "uncertainty",
    "band_of",
    "gaussian_kernel",
    "blur",
    "blur_varying",
    "blurred_map",
    "accumulate",
    "build_robot_map",
]

#: The frames a map is built in: the log's fixed frame, or the robot's at the map's time.
FRAMES = ("world", "robot")
#: Readings of the last so many seconds go into a robot-frame map by default.
DEFAULT_WINDOW = 60.0
#: Drift rates when the config gives none: 5 cm per sqrt(m) travelled, 2 deg per sqrt(full turn).
DEFAULT_DRIFT_PER_METRE = 0.05
DEFAULT_DRIFT_DEG_PER_TURN = 2.0
#: A band whose blur is under this many cells is not blurred (the newest readings).
SHARP_CELLS = 0.5
#: Bands: each one's sigma at the farthest reach is up to this factor above the band before.
BAND_RATIO = 1.5
#: A blur whose sigma varies across the grid is interpolated between blurs this far apart.
LEVEL_RATIO = math.sqrt(2.0)
#: What readings older than the window are counted as (the report's reader ``skipped``).
BEFORE_WINDOW = "before the robot-frame window"
#: A blur under this many cells is taken as none (its neighbours' weight is under 1e-3).
MIN_SIGMA = 0.25
#: Layers holding log-odds: blurred as probabilities (:func:`blurred_map`).
LOG_ODDS = ("log_odds",)
#: A blurred cell counts as observed when this share of its kernel's weight came from observed cells.
OBSERVED_MIN = 0.05


@dataclass(frozen=True)
class Drift:
    """Odometry drift rates: m of standard deviation per sqrt(m) travelled, deg per sqrt(turn)."""

    per_metre: float = DEFAULT_DRIFT_PER_METRE
    deg_per_turn: float = DEFAULT_DRIFT_DEG_PER_TURN

    @classmethod
    def of(cls, cfg) -> Drift:
        """The config's ``[robot] drift_per_metre`` / ``drift_deg_per_turn``, else the defaults."""
        per_metre = getattr(cfg, "drift_per_metre", None)
        per_turn = getattr(cfg, "drift_deg_per_turn", None)
        return cls(
            DEFAULT_DRIFT_PER_METRE if per_metre is None else float(per_metre),
            DEFAULT_DRIFT_DEG_PER_TURN if per_turn is None else float(per_turn),
        )


def to_robot_frame(track: PoseTrack, x0: float, y0: float, yaw0: float) -> PoseTrack:
    """The pose track seen from the pose ``(x0, y0, yaw0)``: that pose becomes (0, 0, 0).

    A rigid transform, p' = R(-yaw0) (p - p0), yaw' = yaw - yaw0: it commutes with the pipeline's
    interpolation (linear in x, y; shortest arc in yaw) and with the sensor mounts.

    Parameters
    ----------
    track : PoseTrack
        Poses in the map (world) frame.
    x0, y0, yaw0 : float
        The reference pose (m, m, rad) in that frame.

    Returns
    -------
    PoseTrack
        float64 poses in the reference pose's frame.
    """
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = track.x - x0, track.y - y0
    return PoseTrack(
        track.time.copy(),
        (c * dx + s * dy).astype(np.float64),
        (-s * dx + c * dy).astype(np.float64),
        wrap_angle(track.yaw - yaw0).astype(np.float64),
        track.var_xy,  # the variances of an isotropic position error and of the heading: unchanged
        track.var_yaw,
    )


def travelled(track: PoseTrack) -> tuple[np.ndarray, np.ndarray]:
    """Metres driven and radians turned (shortest arcs, absolute) from the first pose to each pose.

    Returns float64 arrays of the track's length, both non-decreasing.
    """
    step = np.hypot(np.diff(track.x), np.diff(track.y))
    turn = np.abs(wrap_angle(np.diff(track.yaw)))
    return np.r_[0.0, np.cumsum(step)], np.r_[0.0, np.cumsum(turn)]


def uncertainty(track: PoseTrack, t: np.ndarray, t_ref: float, drift: Drift) -> tuple[np.ndarray, np.ndarray]:
    """How uncertain the robot's poses at times ``t`` are as seen from its pose at ``t_ref``.

    Independent moves' variances add ([Moravec88]: the map blurred "after each move to reflect the
    uncertainty in this move"): sigma_xy^2 = drift_per_metre^2 d and sigma_yaw^2 =
    drift_deg_per_turn^2 a / 2 pi, ``d`` and ``a`` the metres and radians between ``t`` and
    ``t_ref`` along the track (interpolated between poses).

    Where the track has its odometry's variances (:attr:`PoseTrack.var_xy`), the variance
    gained between ``t`` and ``t_ref`` is taken instead: dead reckoning's covariance only grows,
    and the part of it both poses share moves the map and the robot alike.

    Returns
    -------
    sigma_xy, sigma_yaw : float64 arrays
        Metres and radians, 0 at ``t_ref``.
    """
    t = np.asarray(t, np.float64)
    known = track.variance_at(np.r_[t_ref, t])
    if known is not None:
        gained = [np.sqrt(np.abs(v[1:] - v[0])) for v in known]
        return gained[0], gained[1]
    dist, turn = travelled(track)
    d = np.abs(np.interp(t_ref, track.time, dist) - np.interp(t, track.time, dist))
    a = np.abs(np.interp(t_ref, track.time, turn) - np.interp(t, track.time, turn))
    sigma_yaw = math.radians(drift.deg_per_turn) * np.sqrt(a / (2 * math.pi))
    return drift.per_metre * np.sqrt(d), sigma_yaw


def band_of(sigma_xy: np.ndarray, sigma_yaw: np.ndarray, reach: float, resolution: float) -> np.ndarray:
    """Each reading's band: 0 while its blur at ``reach`` m from the robot is under
    :data:`SHARP_CELLS` cells, then one band per factor :data:`BAND_RATIO` (int64)."""
    q = np.hypot(sigma_xy, reach * sigma_yaw) / resolution
    with np.errstate(divide="ignore"):
        k = np.floor(np.log(np.maximum(q, 1e-300) / SHARP_CELLS) / math.log(BAND_RATIO)) + 1
    return np.where(q < SHARP_CELLS, 0, k).astype(np.int64)


def gaussian_kernel(sigma: float, limit: int | None = None) -> np.ndarray:
    """The normalised 1-D Gaussian of ``sigma`` cells sampled at whole cells to 4 sigma (float64),
    cut at ``limit`` cells each side (what lies further only leaves the grid)."""
    half = max(1, math.ceil(4.0 * sigma))
    k = np.exp(-0.5 * (np.arange(-half, half + 1, dtype=np.float64) / sigma) ** 2)
    k /= k.sum()
    if limit is not None and half > limit:
        k = k[half - limit : half + limit + 1]
    return k


def _convolve_axis(a: np.ndarray, kernel: np.ndarray, axis: int) -> np.ndarray:
    """``a`` convolved with a centred, odd-length ``kernel`` along ``axis`` (zeros beyond the
    edges; the same shape back), by FFT: as fast for a kernel as wide as the grid as for a small one."""
    n, half = a.shape[axis], len(kernel) // 2
    size = n + len(kernel) - 1
    shape = [1] * a.ndim
    shape[axis] = -1
    spectrum = np.fft.rfft(a, size, axis=axis) * np.fft.rfft(kernel, size).reshape(shape)
    full = np.fft.irfft(spectrum, size, axis=axis)
    return np.take(full, np.arange(half, half + n), axis=axis)


def blur(layer: np.ndarray, sigma: float, neutral: float = 0.0) -> np.ndarray:
    """``layer`` blurred by an isotropic Gaussian of ``sigma`` cells toward ``neutral``.

    What a cell holds beyond ``neutral`` (its evidence) is spread by the separable Gaussian;
    beyond the grid lies ``neutral`` (evidence that spreads off the grid evaporates, [Moravec88]).
    A kernel sums to 1, so a convex combination of valid cell values stays valid (masses,
    memberships).  Returns float64.
    """
    excess = np.asarray(layer, np.float64) - neutral
    if sigma <= 0:
        return excess + neutral
    for axis in (0, 1):
        excess = _convolve_axis(excess, gaussian_kernel(sigma, excess.shape[axis]), axis)
    return excess + neutral


def blur_varying(layer: np.ndarray, sigma: np.ndarray, neutral: float = 0.0) -> np.ndarray:
    """``layer`` blurred toward ``neutral`` by a Gaussian whose sigma (cells) varies by cell.

    Blurs at sigmas :data:`LEVEL_RATIO` apart spanning ``sigma``'s range; each cell takes its own
    sigma's value, linear in log sigma between the two levels around it (float64).
    """
    lo, hi = float(sigma.min()), float(sigma.max())
    if hi <= MIN_SIGMA or hi - lo <= 1e-9 * hi:
        return blur(layer, hi if hi > MIN_SIGMA else 0.0, neutral)
    lo = max(lo, MIN_SIGMA)
    count = max(2, math.ceil(math.log(hi / lo) / math.log(LEVEL_RATIO)) + 1)
    levels = np.geomspace(lo, hi, count)
    out = np.empty(layer.shape, np.float64)
    position = np.interp(np.log(np.maximum(sigma, lo)), np.log(levels), np.arange(count, dtype=np.float64))
    below = np.minimum(np.floor(position).astype(np.int64), count - 2)
    w = position - below
    previous = blur(layer, levels[0], neutral)
    for k in range(count - 1):
        following = blur(layer, levels[k + 1], neutral)
        mine = below == k
        out[mine] = (1 - w[mine]) * previous[mine] + w[mine] * following[mine]
        previous = following
    return out


def cell_distance(grid: Grid) -> np.ndarray:
    """Each cell centre's distance (m) from the origin of the frame, where the robot is (float64)."""
    r = grid.resolution
    x = grid.origin_x + (np.arange(grid.width) + 0.5) * r
    y = grid.origin_y + (np.arange(grid.height) + 0.5) * r
    return np.hypot(x[None, :], y[:, None])


def _probability(log_odds: np.ndarray) -> np.ndarray:
    """p = 1 / (1 + exp(-L)) (float64)."""
    return 0.5 + 0.5 * np.tanh(0.5 * np.asarray(log_odds, np.float64))


def _log_odds(p: np.ndarray) -> np.ndarray:
    """L = log(p / (1 - p)), ``p`` kept inside [P_EPS, 1 - P_EPS] as everywhere in certgrid (float64)."""
    p = np.clip(p, P_EPS, 1.0 - P_EPS)
    return np.log(p / (1.0 - p))


def blurred_map(m: MapResult, neutral: dict[str, float], sigma_xy: float, sigma_yaw: float) -> MapResult:
    """A band's map with its evidence blurred by the pose uncertainty ``sigma_xy`` (m) and
    ``sigma_yaw`` (rad): sigma(r) = sqrt(sigma_xy^2 + (r sigma_yaw)^2) at r m from the robot.

    The layers ``neutral`` names (the calculus's ``combine`` inputs) are blurred toward their
    no-information values and keep their dtypes (an integer layer rounded); a cell is observed
    where :data:`OBSERVED_MIN` of its blur's weight came from observed cells.  The blur is the
    cell's value marginalised over the pose error, an expectation: linear in masses, memberships
    and counts, and in the probability of a log-odds layer (:data:`LOG_ODDS`), so that a wall
    blurred into the free space beside it becomes "unknown" (p near 0.5), not "free" (the mean
    of the log-odds, which the many free cells outweigh).
    """
    res = m.grid.resolution
    sigma = np.hypot(sigma_xy, cell_distance(m.grid) * sigma_yaw) / res
    layers = dict(m.layers)
    for name, none in neutral.items():
        if name not in layers:
            continue
        old = layers[name]
        if name in LOG_ODDS:  # marginalised over the pose as a probability, not as log-odds
            p, p0 = _probability(old), float(_probability(np.array(none)))
            new = _log_odds(blur_varying(p, sigma, p0))
        else:
            new = blur_varying(old, sigma, float(none))
        if np.issubdtype(old.dtype, np.integer):
            info = np.iinfo(old.dtype)
            new = np.clip(np.rint(new), info.min, info.max)
        layers[name] = new.astype(old.dtype)
    observed = blur_varying(m.observed.astype(np.float64), sigma, 0.0) >= OBSERVED_MIN
    return MapResult(m.grid, m.method, m.occupancy, observed, layers, dict(m.info), dict(m.ranges))


def accumulate(calculus, params: dict, parts: list[tuple[MapResult, float, float]]) -> MapResult:
    """One map from band maps, oldest first, as [Moravec88] keeps a robot-centred grid: the grid
    of the readings so far is blurred by the uncertainty of the moves since, then the next band's
    readings are combined in (the calculus's ``combine``), down to the newest, "inserted without
    blur".

    ``parts`` holds each band's map with its pose variances ``var_xy`` (m^2) and ``var_yaw``
    (rad^2) as seen from the map's time, non-increasing; each blur step is the difference of two
    bands' variances (independent moves: Gaussian blurs compose by adding variances).  Blurring
    the accumulated grid, not each band on its own, keeps old evidence to what one grid holds: the
    bands share the pose error of the moves after them, and so are not independent evidence.
    """
    neutral = calculus.neutral(params)
    grid, last_xy, last_yaw = parts[0]
    for part, var_xy, var_yaw in parts[1:]:
        step_xy, step_yaw = max(last_xy - var_xy, 0.0), max(last_yaw - var_yaw, 0.0)
        if step_xy or step_yaw:
            grid = blurred_map(grid, neutral, math.sqrt(step_xy), math.sqrt(step_yaw))
        grid = calculus.combine([grid, part], params)
        last_xy, last_yaw = var_xy, var_yaw
    if last_xy or last_yaw:  # the newest band is blurred too (none is sharp)
        grid = blurred_map(grid, neutral, math.sqrt(last_xy), math.sqrt(last_yaw))
    return grid


# ----------------------------------------------------------------------------
# The build


def _last_reading(log: Log) -> float:
    """The time of the log's last reading inside its pose track's span (one pass)."""
    t0, t1 = log.poses.span
    last = -math.inf
    for chunk in log.chunks():
        t = chunk.time[(chunk.time >= t0) & (chunk.time <= t1)]
        if len(t):
            last = max(last, float(t.max()))
    return last if math.isfinite(last) else t1


def build_robot_map(prepared, progress=None) -> MapResult:
    """The map of a prepared build (``frame="robot"``) in the frame of the robot at the window's
    last reading: readings of the last ``options.window`` seconds, each band of like pose
    uncertainty on a grid of its own (one pass), blurred and combined by the calculus's rule.

    The map's origin is the robot: it stands at (0, 0) heading along +x.  ``info["robot_frame"]``
    says the reference time and world pose, the window, the drift rates and each band's time span,
    readings and blur.

    Raises
    ------
    InputError
        A calculus without a rule to combine maps (the bands are combined), no poses, no readings.
    """
    o, cfg, world = prepared.options, prepared.config, prepared.log
    calculus = METHODS[o.method]
    if calculus.combining is None:
        raise InputError(
            ParamName("frame='robot'"),
            f"combines bands of readings, but {calculus.name} maps cannot be combined: {calculus.no_combining}",
            params=("frame",),
        )
    if cfg.footprint_radius is not None or cfg.footprint is not None:
        raise InputError(
            cfg.footprint_where or prepared.config_path or "config",
            "a robot footprint goes into one grid: not with frame='robot', whose bands are grids of their own",
            params=("frame",),
        )
    if not len(world.poses):
        return build_map(world, prepared.sensors, calculus, prepared.given)  # its own error: no poses
    drift = Drift.of(cfg)
    window = DEFAULT_WINDOW if o.window is None else o.window
    t_ref = _last_reading(world)
    t_lo = t_ref - window
    x0, y0, yaw0, _ = world.poses.at(np.array([t_ref]))
    # the window's poses (and the nearest before it): the grid covers what the window saw
    track = to_robot_frame(world.poses.window(t_lo, t_ref), float(x0[0]), float(y0[0]), float(yaw0[0]))
    sensors, n = prepared.sensors, len(prepared.sensors)
    resolution = o.resolution or cfg.resolution
    reach = max([s.max_range for s in sensors if s.max_range and math.isfinite(s.max_range)], default=1.0)
    first = max(t_lo, world.poses.span[0])
    bands = int(band_of(*uncertainty(track, np.array([first]), t_ref, drift), reach, resolution)[0]) + 1
    stats = {"count": np.zeros(bands, np.int64), "var_xy": np.zeros(bands), "var_yaw": np.zeros(bands)}
    span = {"lo": np.full(bands, math.inf), "hi": np.full(bands, -math.inf)}
    before = [0]
    reporting = [False]

    def chunks():
        for v in stats.values():  # each pass counts afresh
            v[:] = 0
        span["lo"][:], span["hi"][:] = math.inf, -math.inf
        before[0] = 0
        for chunk in world.chunks():
            if reporting[0] and progress is not None:
                progress(len(chunk))
            keep = chunk.time >= t_lo  # any later reading lies outside the pose span: the pipeline counts it
            before[0] += int((chunk.time < t_lo).sum())
            part = chunk.take(keep)
            if not len(part):
                continue
            sxy, syaw = uncertainty(track, part.measured, t_ref, drift)
            band = np.minimum(band_of(sxy, syaw, reach, resolution), bands - 1)
            stats["count"] += np.bincount(band, minlength=bands)
            stats["var_xy"] += np.bincount(band, sxy * sxy, minlength=bands)
            stats["var_yaw"] += np.bincount(band, syaw * syaw, minlength=bands)
            np.minimum.at(span["lo"], band, part.time)
            np.maximum.at(span["hi"], band, part.time)
            yield dataclasses.replace(part, sensor=(part.sensor + n * band).astype(np.int32))

    log = dataclasses.replace(world, poses=track, chunks=chunks, frame="robot")
    copies = sensors * bands
    groups = {f"band{k}": list(range(k * n, (k + 1) * n)) for k in range(bands)}
    where = prepared.config_path or "config"
    params = method_params(calculus, copies, prepared.given, where)
    margins = [calculus.margin(s, p) for s, p in zip(copies, params)]
    per_cell = calculus(Frame(Grid(0.0, 0.0, 1.0, 1, 1), 0), copies, params).bytes_per_cell() * bands
    grid = plan_grid(log, copies, GridSpec(resolution, o.bounds or cfg.bounds), o.max_cells, per_cell, margins)
    reporting[0] = True
    result = build_map(
        log,
        copies,
        calculus,
        prepared.given,
        grid=GridSpec(resolution, grid.bounds),
        gate=GateSpec(cfg.min_translation, cfg.min_rotation_deg, o.max_pose_gap),
        where=where,
        groups=groups,
        max_cells=o.max_cells,
        progress=None,
    )
    parts, said = [], []
    for k, name in enumerate(groups):
        count = int(stats["count"][k])
        if not count:
            continue
        var_xy, var_yaw = (0.0, 0.0) if k == 0 else (stats["var_xy"][k] / count, stats["var_yaw"][k] / count)
        parts.append((result.groups[name], float(var_xy), float(var_yaw)))
        said.append(
            {
                "from": float(span["lo"][k]),
                "to": float(span["hi"][k]),
                "readings": count,
                "sigma_m": math.sqrt(var_xy),
                "sigma_deg": math.degrees(math.sqrt(var_yaw)),
                "blurred": k > 0,
            }
        )
    t_blur = time.perf_counter()
    combined = accumulate(calculus, params[0], parts[::-1])
    combined.info.update(result.info)
    blur_s = time.perf_counter() - t_blur
    timings = combined.info["timings"]
    combined.info["timings"] = {**timings, "blur_s": blur_s, "build_s": timings["build_s"] + blur_s}
    combined.info.update(
        {
            "fusion": o.fusion,
            "groups": None,
            "robot_frame": {
                "time": t_ref,
                "world_pose": [float(x0[0]), float(y0[0]), float(yaw0[0])],
                "window_s": window,
                "before_window": before[0],
                "uncertainty": "odometry covariance" if track.var_xy is not None else "drift rates",
                "drift_per_metre": drift.per_metre,
                "drift_deg_per_turn": drift.deg_per_turn,
                "bands": said,
            },
        }
    )
    return combined

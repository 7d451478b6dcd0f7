"""Bayesian occupancy grid in log-odds ([Ivanjko09] §3.1, [RiboPinz01] §2.1, [OccGridSlides]).

Each cell holds L = log(p / (1 - p)), starting at logit(prior) ([Ivanjko09] eq 5:
prior 0.5).  Eq 6, p := P p / (P p + (1 - P)(1 - p)), is L := L + logit(P)
with P = P(R | S = O) from the sensor model, so a chunk of readings is one
scatter-add of logit(P) over every footprint cell, in any order.

Sensor models (``model`` in ``[method.bayes]`` or per sensor):
``quadratic`` ([Ivanjko09] eq 7-10, the default), ``ribo-pinz`` ([RiboPinz01] eq 4-6),
``murphy`` ([OccGridSlides], regions I and II), ``chavez-bendtsen`` ([ChavezBendtsen]
eq 1-3, :func:`~certgrid.fusion.models.p_chavez`) and ``wedge`` ([Moravec88] eq 18-28), which
reads the map: its readings are taken one by one in time order (:meth:`Bayes.add_wedges`), the
map then depends on their order, and parts of a log are refused (their merge would not be its
map).  Laser and point sensors use a ray
model as OctoMap does: the end cell is a hit, the cells before it misses,
each cell updated once per scan (a hit wins), and the log-odds clamped to
[logit(clamp_min), logit(clamp_max)] after each scan — the clamp makes
laser updates order-dependent; sonar updates are never clamped.

The accumulator is float64 (8 bytes a cell, where [Ivanjko09]'s Table 1
counts 4): the sum then does not depend on the order of its terms beyond
1e-15, so building per sensor and fusing, or building parts of a log and
merging them, gives the map of one build to 1e-9 (not with ``wedge``, whose updates read the map).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from certgrid.readers.base import CONE_KINDS, InputError, ParamName, Sensor

from . import kernel, models
from .calculus import Calculus, lobe_model
from .evidence import CHAVEZ, chavez_lobe
from .geometry import Frame, cone_blocks
from .types import MapResult, Param

try:  # np.clip's ufunc, without np.clip's Python wrapper (its cost, once a scan, shows in the numpy path)
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip

F32 = np.float32

MODELS = ("quadratic", "ribo-pinz", "murphy", CHAVEZ, "wedge")

#: Readings of wedge sensors taken in time order this many at a time: their footprints in one
#: broadcast pass, then the updates one reading after another (each reads the map).
WEDGE_BATCH = 256

PARAMS = (
    Param(
        "model",
        "quadratic",
        "[Ivanjko09] §3.1; [RiboPinz01] §2.1; [OccGridSlides]; [ChavezBendtsen] §3.2; [Moravec88] eq 18-28",
        "sonar/infrared sensor model for every sensor without its own `model`",
        str,
        MODELS,
    ),
    Param("prior", 0.5, "[Ivanjko09] eq 5", "initial occupancy probability of every cell", low=1e-6, high=1 - 1e-6),
    Param(
        "p_e", 0.3, "[Ivanjko09] §3.1", "quadratic, chavez-bendtsen: lower bound of P(R|O) (empty)", low=0.0, high=0.5
    ),
    Param(
        "p_o",
        {"quadratic": 0.7, "ribo-pinz": 0.6, None: 0.7},
        "[Ivanjko09] §3.1; [RiboPinz01] §3",
        "upper bound of P(R|O) (occupied); ribo-pinz uses p_E = 1 - p_O",
        low=0.5,
        high=1.0,
    ),
    Param(
        "delta_r",
        {"quadratic": 0.1, "ribo-pinz": 0.15, None: 0.1},
        "[Ivanjko09] §3.1; [RiboPinz01] §3",
        "half width (m) of the band around the range considered proximal (chavez-bendtsen: eps)",
        low=1e-6,
    ),
    Param(
        "rho_v", 1.2, "[Ivanjko09] §2 eq 2; [RiboPinz01] §3", "visibility radius (m) of the radial modulation", low=0.0
    ),
    Param(
        "tolerance", 0.5, "[OccGridSlides] example", "murphy: tolerance band epsilon (m) around the reading", low=1e-6
    ),
    Param(
        "max_occupied", 0.98, "[OccGridSlides] example", "murphy: maximum certainty of an obstacle", low=0.5, high=1.0
    ),
    Param(
        "e_hit",
        0.05,
        "[Moravec88] Measurement Errors (learnt there; an initial value)",
        "wedge: chance that an empty cell acts as occupied, on the beam's axis",
        low=1e-6,
        high=0.5,
    ),
    Param(
        "e_miss",
        0.05,
        "[Moravec88] Measurement Errors (learnt there; an initial value)",
        "wedge: chance that an occupied cell is not detected, on the beam's axis",
        low=1e-6,
        high=0.5,
    ),
    Param(
        "p_hit", 0.7, "OctoMap default (prob_hit)", "laser/points: P(occupied) at the end of a ray", low=0.5, high=1.0
    ),
    Param("p_miss", 0.4, "OctoMap default (prob_miss)", "laser/points: P(occupied) along a ray", low=0.0, high=0.5),
    Param(
        "clamp_min",
        0.1192,
        "OctoMap default (clamping_thres_min)",
        "laser/points: lower clamp of the probability",
        low=0.0,
        high=0.5,
    ),
    Param(
        "clamp_max",
        0.971,
        "OctoMap default (clamping_thres_max)",
        "laser/points: upper clamp of the probability",
        low=0.5,
        high=1.0,
    ),
)


def prior_log_odds(prior: float) -> float:
    return float(models.logit(prior))


#: Cells :func:`logistic` computes at a time (its float64 temporary stays in the cache).
LOGISTIC_BLOCK = 1 << 15


def logistic(log_odds: np.ndarray) -> np.ndarray:
    """p = 1 / (1 + exp(-L)), as float32 occupancy: 0.5 + 0.5 tanh(L / 2), in float64 then rounded,
    :data:`LOGISTIC_BLOCK` cells at a time in one small temporary (elementwise: the same values as one
    pass over the whole grid, without a grid-sized float64 temporary)."""
    flat = np.ascontiguousarray(log_odds).reshape(-1)
    out = np.empty(flat.shape, F32)
    tmp = np.empty(min(len(flat), LOGISTIC_BLOCK))
    for a in range(0, len(flat), LOGISTIC_BLOCK):
        p = tmp[: len(flat) - a] if a + LOGISTIC_BLOCK > len(flat) else tmp
        np.multiply(flat[a : a + LOGISTIC_BLOCK], 0.5, out=p)
        np.tanh(p, out=p)
        p *= 0.5
        p += 0.5
        out[a : a + len(p)] = p
    return out.reshape(np.shape(log_odds))


def _p_cone(model: str, p: dict, sensor: Sensor, rho, theta, R, occupied):
    if model == CHAVEZ:
        return models.p_chavez(
            rho,
            theta,
            R,
            **chavez_lobe(sensor, p),
            p_e=p["p_e"],
            p_o=p["p_o"],
            occupied=occupied,
        )
    if model == "quadratic":
        return models.p_quadratic(
            rho,
            theta,
            R,
            theta0=sensor.half_angle,
            p_e=p["p_e"],
            p_o=p["p_o"],
            delta_r=p["delta_r"],
            rho_v=p["rho_v"],
            occupied=occupied,
        )
    if model == "ribo-pinz":
        return models.p_ribo_pinz(
            rho,
            theta,
            R,
            p_o=p["p_o"],
            delta_r=p["delta_r"],
            rho_v=p["rho_v"],
            occupied=occupied,
            theta0=sensor.half_angle,
        )
    return models.p_murphy(
        rho,
        theta,
        R,
        max_range=sensor.max_range,
        beta=sensor.half_angle,
        tolerance=p["tolerance"],
        max_occupied=p["max_occupied"],
        occupied=occupied,
    )


def _inside(model: str, p: dict) -> bool:
    """Whether the model's P stays inside [P_EPS, 1 - P_EPS] with room for float32 rounding:
    the quadratic, ribo-pinz and chavez-bendtsen P lie between p_E and p_O ([Ivanjko09] eq 7-10, [RiboPinz01]
    eq 4-6, :func:`~certgrid.fusion.models.p_chavez`); Murphy's
    region II reaches 1 at the sensor."""
    if model in ("quadratic", CHAVEZ):
        lo, hi = min(p["p_e"], 0.5), max(p["p_o"], 0.5)
    elif model == "ribo-pinz":
        lo, hi = min(p["p_o"], 1.0 - p["p_o"]), max(p["p_o"], 1.0 - p["p_o"])
    else:
        return False
    return lo >= 2 * models.P_EPS and hi <= 1.0 - 2 * models.P_EPS  # float32 rounding: ~6e-8


@lru_cache(maxsize=64)
def scan_log_odds(p_hit: float, p_miss: float, clamp_min: float, clamp_max: float) -> tuple[float, ...]:
    """OctoMap's hit and miss log-odds and its clamping bounds, as float64 (float32 logit, as for cones)."""
    return tuple(float(models.logit(v)) for v in (p_hit, p_miss, clamp_min, clamp_max))


class Bayes(Calculus):
    """Log-odds Bayesian grid; see the module docstring."""

    name = "bayes"
    summary = "Bayesian probabilities accumulated as log-odds"
    references = "[Ivanjko09] §3.1 eq 5-10; [RiboPinz01] §2.1 eq 4-7; [OccGridSlides]; [ChavezBendtsen] eq 1-3, 7"
    layers_doc = {"log_odds": "float64 log(p/(1-p)) per cell"}
    models = MODELS
    params = PARAMS
    presets = {"ribo-pinz": {"model": "ribo-pinz"}}
    order_dependent = False
    order_dependent_models = ("wedge",)
    decays = True
    combining = (
        "[Moravec88] eq 15-17: L(o|A,B) = L(o|A) + L(o|B) - L(o), the prior P(o) stored in the maps; "
        "or rule 'reinforce', [ChavezBendtsen] §4.1.2 eq 8-9"
    )

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        prior = params_by_sensor[0]["prior"] if params_by_sensor else 0.5
        self.l0 = prior_log_odds(prior)
        self.acc = np.full(frame.size, self.l0, np.float64)  # composable: l0 + every update, never clamped
        self.wedge = np.array(
            [s.kind in CONE_KINDS and lobe_model(s, p) == "wedge" for s, p in zip(sensors, params_by_sensor)], bool
        )
        self.order_dependent = bool(self.wedge.any())  # a wedge reading reads the map built so far
        if self.composing and self.order_dependent:
            raise InputError(
                ParamName("parts"),
                "bayes model 'wedge' reads the map built before each reading, so a log built in parts "
                "does not merge into its map: build it in one part",
            )
        if self.composing:  # a part of a log: what its updates do to a cell is clip(x + s, low, high)
            self.low = np.full(frame.size, -np.inf)  # each cell's composed clamp bounds
            self.high = np.full(frame.size, np.inf)

    def evidence(self):
        return [(self.acc, self.l0)]

    @staticmethod
    def margin(sensor: Sensor, params: dict) -> float:
        model = lobe_model(sensor, params)
        # wedge: up to half a cell beyond R (its range arc), which the frame's margin holds
        return params["tolerance"] if model == "murphy" else 0.0 if model == "wedge" else params["delta_r"]

    def add_cones(self, beams, weight=None) -> None:
        """Cone readings in broadcast blocks, but a run of wedge sensors' readings one by one in time order."""
        wedge = self.wedge[beams.sensor]
        if not wedge.any():
            return super().add_cones(beams, weight)
        cut = np.flatnonzero(np.diff(wedge.astype(np.int8))) + 1
        for a, b in zip(np.r_[0, cut].tolist(), np.r_[cut, len(beams)].tolist()):
            w = None if weight is None else weight[a:b]
            (self.add_wedges if wedge[a] else super().add_cones)(beams.take(slice(a, b)), w)

    def add_wedges(self, beams, weight=None) -> None:
        """[Moravec88]'s sonar wedges, one reading after another in time order, each updating
        L += log(p(M|o) / p(M|not o)) (eq 7) from the map before it
        (:func:`~certgrid.fusion.models.wedge_log_ratio`).  With decay, the map a reading reads is
        the grid's evidence scaled back to the reading's time (divided by its ``weight``)."""
        res = self.frame.grid.resolution
        for a in range(0, len(beams), WEDGE_BATCH):
            part = beams.take(slice(a, a + WEDGE_BATCH))
            w = None if weight is None else weight[a : a + WEDGE_BATCH].astype(np.float64)
            for k, (cells, arc, alpha) in enumerate(self.wedge_cones(part)):
                s = int(part.sensor[k])
                wk = 1.0 if w is None else float(w[k])
                if wk == 0.0:  # decayed to nothing
                    continue
                p = self.params[s]
                L = self.acc[cells]
                if w is not None:
                    L = self.l0 + (L - self.l0) / wk
                ratio = models.wedge_log_ratio(
                    0.5 + 0.5 * np.tanh(0.5 * L),
                    arc,
                    alpha,
                    arc_range=int(np.floor(float(part.range[k]) / res + 0.5)),
                    e_hit=p["e_hit"],
                    e_miss=p["e_miss"],
                    occupied=bool(part.occupied[k]),
                )
                self.acc[cells] += ratio * wk if w is not None else ratio  # a cone's cells are distinct
                self.cell_updates += len(cells)
                self.footprint_cells += np.count_nonzero(ratio)

    def wedge_cones(self, beams) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per reading of ``beams`` (in their order): the padded cells inside its cone
        (|theta| <= half-angle) out to its range arc, their range arcs round(rho / cell size) and
        their lobe alpha = 1 - (theta / half-angle)^2 ([Ivanjko09] eq 1; float64)."""
        res = self.frame.grid.resolution
        out: list = [None] * len(beams)
        halves = np.array([s.half_angle for s in self.sensors])[beams.sensor]
        last = np.floor(beams.range.astype(np.float64) / res + 0.5)  # each reading's range arc
        for half in np.unique(halves).tolist():
            index = np.flatnonzero(halves == half)
            part = beams.take(index)
            reach = (last[index] + 0.5) * res  # the range arc's far edge
            for blk in cone_blocks(self.frame, part.x, part.y, part.yaw, reach, half):
                arc = np.floor(blk.rho / F32(res) + F32(0.5)).astype(np.int64)
                inside = (np.abs(blk.theta) <= F32(half)) & (arc <= last[index[blk.reading]][:, None])
                rows, cols = np.nonzero(inside)
                cells = blk.cell[rows, cols]
                bounds = np.searchsorted(rows, np.arange(len(blk.reading) + 1)).tolist()
                theta, arc = blk.theta[rows, cols].astype(np.float64), arc[rows, cols]
                alpha = np.clip(1.0 - (theta / half) ** 2, 0.0, 1.0)
                for r, k in enumerate(index[blk.reading].tolist()):
                    lo, hi = bounds[r], bounds[r + 1]
                    out[k] = (cells[lo:hi], arc[lo:hi], alpha[lo:hi])
        return out

    def add_cone_classes(self, sensor, p, part, weight) -> bool:
        """The quadratic lobe, compiled: a heading class's blocks in one call (:func:`kernel.cone_log_odds`)."""
        model = lobe_model(sensor, p)
        if model != "quadratic" or not kernel.compiled():
            return False
        bounds = (self.low, self.high) if self.composing else None
        clip = not _inside(model, p)
        minus_zero = kernel.negative_zero(self.acc, *(bounds or ()))  # none: the +0.0 adds are left out
        theta0 = sensor.half_angle
        q = {k: p[k] for k in ("p_e", "p_o", "delta_r", "rho_v")}
        self.each_cone_class(
            sensor,
            p,
            part,
            weight,
            lambda cls, R, occupied, w: kernel.cone_log_odds(
                self.acc,
                cls,
                R,
                occupied,
                theta0=theta0,
                **q,
                clip=clip,
                weight=w,
                bounds=bounds,
                minus_zero=minus_zero,
            ),
        )
        return True

    def add_cone(self, sensor, p, blk, R, occupied, weight=None) -> None:
        model = lobe_model(sensor, p)
        P = _p_cone(model, p, sensor, blk.rho, blk.theta, R, occupied)
        L32 = models.logit(P, clip=not _inside(model, p))
        self.footprint_cells += np.count_nonzero(L32 != 0)  # a bool count: 4x faster
        L = L32.astype(np.float64)  # same dtype as the grid: numpy's fast add.at path
        if weight is not None:
            L *= weight
        cells = blk.cell  # after the model (see ConeBlock)
        np.add.at(self.acc, cells.ravel(), L.ravel())
        if self.composing:  # a clamp met before moves with the sum
            np.add.at(self.low, cells.ravel(), L.ravel())
            np.add.at(self.high, cells.ravel(), L.ravel())
        self.cell_updates += cells.size

    def add_scan(self, p, hit, free, weight=None, strength=None) -> None:
        """OctoMap's update: logit(p_hit) / logit(p_miss), clamped after each scan; a point
        sensor's hit is logit(0.5 + (p_hit - 0.5) strength) over its Gaussian."""
        l_hit, l_miss, lo, hi = scan_log_odds(p["p_hit"], p["p_miss"], p["clamp_min"], p["clamp_max"])
        w = 1.0 if weight is None else weight
        if strength is not None:
            l_hit = models.logit(0.5 + (p["p_hit"] - 0.5) * strength).astype(np.float64)
        for cells, value in ((hit, l_hit), (free, l_miss)):
            if self.composing:  # clip(clip(x + s, a, b) + v, lo, hi) = clip(x + s + v, clip(a + v), clip(b + v))
                self.acc[cells] += w * value
                self.low[cells] = np.clip(self.low[cells] + w * value, lo, hi)
                self.high[cells] = np.clip(self.high[cells] + w * value, lo, hi)
            else:
                self.acc[cells] = np.clip(self.acc[cells] + w * value, lo, hi)
        self.cell_updates += len(hit) + len(free)
        self.footprint_cells += len(hit) + len(free)

    def footprint_commutes(self) -> bool:
        """A laser scan's clamp does not commute; sonar and infrared updates are an unclamped sum."""
        return all(s.kind in CONE_KINDS for s in self.sensors)

    def add_footprint(self, cells, t, x, y) -> None:
        """A ray's miss, logit(p_miss), on every cell under the robot: clamped as a laser scan's
        (:meth:`add_scan`) when the log has ray sensors; in a map of cone sensors only, unclamped
        as their updates are (a clamp would lift the cells sonars made surer than ``clamp_min``)."""
        if any(s.kind not in CONE_KINDS for s in self.sensors):
            return super().add_footprint(cells, t, x, y)
        w = 1.0
        if self.decay:
            self.evaporate(t)
            w = float(np.exp(-self.decay * (self.t_decay - t)))
        padded = self.frame.padded(cells)
        miss = w * float(models.logit(self.ray_params()["p_miss"]))
        self.acc[padded] += miss
        if self.composing:  # a clamp met before moves with the sum
            self.low[padded] += miss
            self.high[padded] += miss
        self.cell_updates += len(cells)
        self.footprint_cells += len(cells)

    def scan_table(self) -> np.ndarray:
        """Per sensor, :func:`scan_log_odds`: (hit, miss, clamp_min, clamp_max) log-odds, (n_sensors, 4)."""
        return np.array(
            [scan_log_odds(p["p_hit"], p["p_miss"], p["clamp_min"], p["clamp_max"]) for p in self.params], np.float64
        ).reshape(-1, 4)

    def add_groups(self, beams, weight=None) -> None:
        """Numpy's path: :meth:`add_scan`'s clamped update scan by scan (:meth:`~Calculus.scan_updates`:
        each scan's cells as its batch's once-per-scan rule keeps them), each scan's log-odds
        looked up once (:meth:`scan_table`)."""
        table, acc = self.scan_table().tolist(), self.acc
        for s, hit, free, strength, w in self.scan_updates(beams, weight):
            if strength is not None:  # a point sensor's spread hit
                self.add_scan(self.params[s], hit, free, w, strength)
                continue
            l_hit, l_miss, lo, hi = table[s]
            if w is not None:
                l_hit, l_miss = w * l_hit, w * l_miss
            for cells, value in ((hit, l_hit), (free, l_miss)):
                x = acc.take(cells, mode="wrap")  # faster than "raise"; the assignment checks the cells
                x += value
                acc[cells] = _clip(x, lo, hi, out=x)
            self.cell_updates += len(hit) + len(free)
            self.footprint_cells += len(hit) + len(free)

    def add_rays(self, beams, weight=None) -> None:
        """With the compiled kernel, the whole run in one call: each scan's rays walked, its cells
        kept once (a hit winning) and updated as :meth:`add_scan` does, in one pass (a part of a
        log: its sum unclamped and its clamp bounds clamped as the map would be); else (numpy, or a
        point sensor that spreads its hit) :meth:`add_groups`, and scan by scan within a part of a log."""
        starts, _ends, ex, ey = self.scans(beams)
        sensor = beams.sensor[starts]
        if not kernel.compiled() or self.spreads(sensor).any():
            return super().add_rays(beams, weight) if self.composing else self.add_groups(beams, weight)
        table = self.scan_table()[sensor]
        w = np.ones(len(starts)) if weight is None else weight[starts].astype(np.float64)
        rays = (beams.x, beams.y, ex, ey, beams.occupied, np.r_[starts, len(beams)])
        values = (w * table[:, 0], w * table[:, 1])
        lo, hi = table[:, 2], table[:, 3]
        # a part: clip(clip(x + s, a, b) + v, lo, hi) = clip(x + s + v, clip(a + v), clip(b + v))
        bounds = (self.low, self.high) if self.composing else None
        pairs = kernel.bayes_scans(self.frame, self.stamps(), self.acc, *rays, *values, lo, hi, bounds)
        self.cell_updates += pairs
        self.footprint_cells += pairs

    def result(self) -> MapResult:
        crop = lambda a: np.ascontiguousarray(self.frame.crop(a))  # noqa: E731
        if not self.composing:
            log_odds = crop(self.acc)
            return self._map(self.frame.grid, log_odds, log_odds != self.l0)
        unclamped, low, high = crop(self.acc), crop(self.low), crop(self.high)
        log_odds = np.clip(unclamped, low, high)  # the part's map, from the prior
        out = self._map(self.frame.grid, log_odds, log_odds != self.l0)
        out.layers.update(unclamped=unclamped, clamp_low=low, clamp_high=high)
        return out

    @classmethod
    def _map(cls, grid, log_odds: np.ndarray, observed: np.ndarray) -> MapResult:
        """A bayes map of these log-odds."""
        shown = float(models.logit(0.99))  # pictures span p = 0.01 .. 0.99
        layers = {"log_odds": log_odds}
        return MapResult(grid, cls.name, logistic(log_odds), observed, layers, ranges={"log_odds": (-shown, shown)})

    @classmethod
    def part_neutral(cls, params: dict) -> dict[str, float]:
        """The layers :meth:`compose` reads, each with its value where a part holds no information."""
        l0 = prior_log_odds(params["prior"])
        return {"log_odds": l0, "unclamped": l0, "clamp_low": -np.inf, "clamp_high": np.inf}

    @classmethod
    def compose(cls, maps: list[MapResult], params: dict) -> MapResult:
        """Consecutive parts of one log (built in
        :func:`~certgrid.fusion.calculus.composable_parts`, on one grid), in time order, merged
        exactly: a part's updates of a cell are one clamped add, applied in turn to the prior,
        x := clip(x + unclamped - L(o), clamp_low, clamp_high): the one-process map to rounding,
        laser scans (clamped after each scan) included; never of ``wedge`` sensors, whose parts are
        refused (each reading reads the map built before it)."""
        l0 = prior_log_odds(params["prior"])
        x = np.full(maps[0].occupancy.shape, l0)
        for m in maps:
            x = np.clip(x + (m.layers["unclamped"] - l0), m.layers["clamp_low"], m.layers["clamp_high"])
        return cls._map(maps[0].grid, x, np.logical_or.reduce([m.observed for m in maps]))

    @classmethod
    def neutral(cls, params: dict) -> dict[str, float]:
        return {"log_odds": prior_log_odds(params["prior"])}

    @classmethod
    def combine(
        cls,
        maps: list[MapResult],
        params: dict,
        rule: str = "independent",
        threshold: float = 0.7,
        band: tuple[float, float] = (0.3, 0.7),
    ) -> MapResult:
        """[Moravec88] eq 17 (log-odds form of eq 15-16): L = sum of L_i - (n - 1) L(o).

        ``rule="reinforce"`` is [ChavezBendtsen] §4.1.2: each map's probabilities are
        first set to 1 above ``threshold`` and to 0.5 inside ``band`` (eq 8;
        the band's bounds are garbled in print, "[.3, .7]" is the reading
        certgrid takes), then fused by eq 9, P = P1 P2 / (P1 P2 + (1 - P1)(1 - P2)),
        i.e. eq 17 with a prior of 0.5; probabilities are kept inside
        [1e-6, 1 - 1e-6] so a 1 stays finite, as everywhere in certgrid.
        References: [Moravec88] eq 15-17; [ChavezBendtsen] eq 8-9.
        """
        l0 = prior_log_odds(params["prior"])
        if rule == "reinforce":
            total = np.zeros(maps[0].occupancy.shape)
            for m in maps:
                p = logistic(m.layers["log_odds"]).astype(np.float64)
                p = np.where(p > threshold, 1.0, np.where((p >= band[0]) & (p <= band[1]), 0.5, p))
                total += models.logit(p).astype(np.float64)
            log_odds = np.where(np.logical_or.reduce([m.observed for m in maps]), total, l0)
        else:
            log_odds = sum(m.layers["log_odds"] for m in maps) - (len(maps) - 1) * l0
        return cls._map(maps[0].grid, log_odds, np.logical_or.reduce([m.observed for m in maps]))

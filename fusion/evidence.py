"""What dempster and fuzzy share: a reading gives each cell an (occupied, empty) evidence pair.

[Ivanjko09] uses the same evidence functions for the Dempster–Shafer masses
(eq 17-20) and the fuzzy memberships (§3.3, "the same equations are used"),
[RiboPinz01] likewise (eq 9-11, 13); moravec takes their shapes too.  The
:class:`Evidence` base computes the pairs for cone and ray readings; a
subclass says how a batch of pairs accumulates (:meth:`Evidence.accumulate`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from certgrid.readers.base import Sensor

from . import kernel, models
from .calculus import Calculus, lobe_model
from .types import Param

MODELS = ("quadratic", "ribo-pinz")

#: Parameters shared by the evidence calculi (dempster, fuzzy, moravec):
#: the lobe model of [Ivanjko09] eq 17-20 / [RiboPinz01] eq 9-11.
LOBE_PARAMS = (
    Param(
        "model",
        "quadratic",
        "[Ivanjko09] eq 1, 17-20; [RiboPinz01] eq 2, 9-11",
        "lobe: quadratic ([Ivanjko09]: alpha(theta), eq 1) or ribo-pinz ([RiboPinz01]: Gamma(theta), eq 2)",
        str,
        MODELS,
    ),
    Param(
        "delta_r",
        {"ribo-pinz": 0.15, None: 0.1},
        "[Ivanjko09] §3.1; [RiboPinz01] §3",
        "half width (m) of the band around the range considered proximal",
        low=1e-6,
    ),
    Param("rho_v", 1.2, "[Ivanjko09] eq 2; [RiboPinz01] §3", "visibility radius (m) of the radial modulation", low=0.0),
)


#: [ChavezBendtsen]'s sonar model (eq 1-3), which the paper uses with Bayes and Dempster-Shafer.
CHAVEZ = "chavez-bendtsen"

#: The angular Gaussian's standard deviation of the chavez-bendtsen model, as a fraction of the cone's
#: top angle omega.  The paper gives no value; omega / 4 puts the cone's edge at 2 sigma (A_n = exp(-2)),
#: 6.25 deg for the Pioneer sonar's 12.5 deg half angle.  Not a parameter: a calculus's parameters are
#: recorded in every map it writes, and the maps of the other models stay as they were.
SIGMA_PER_OMEGA = 0.25


def with_chavez(params: tuple[Param, ...]) -> tuple[Param, ...]:
    """``params`` (from :data:`LOBE_PARAMS`) with ``chavez-bendtsen`` among the models: for a
    calculus the paper uses it with ([ChavezBendtsen] §4)."""
    out = []
    for q in params:
        if q.name == "model":
            q = dataclasses.replace(
                q,
                reference=f"{q.reference}; [ChavezBendtsen] eq 1-3",
                doc=f"{q.doc}, or chavez-bendtsen ([ChavezBendtsen] eq 1-3: Gaussian A_n(theta))",
                choices=(*q.choices, CHAVEZ),
            )
        out.append(q)
    return tuple(out)


def chavez_sigma(sensor: Sensor) -> float:
    """A_n's standard deviation (rad) for this sensor: :data:`SIGMA_PER_OMEGA` of its top angle."""
    return SIGMA_PER_OMEGA * 2.0 * sensor.half_angle


def chavez_lobe(sensor: Sensor, p: dict) -> dict:
    """The chavez-bendtsen lobe of a sensor: the minimal measurement u (its min range), eps
    (``delta_r``), A_n's sigma and the cone's half-angle ([ChavezBendtsen] eq 1-3)."""
    return {
        "u": sensor.min_range or 0.0,
        "eps": p["delta_r"],
        "sigma": chavez_sigma(sensor),
        "half_angle": sensor.half_angle,
    }


def cone_evidence(sensor: Sensor, p: dict, blk, R, occupied):
    """(occupied, empty) evidence of a block of cone readings ([Ivanjko09] eq 17-20; chavez-bendtsen:
    m(O) = k_O P_O, m(E) = k_E P_E, [ChavezBendtsen] eq 1-3)."""
    if lobe_model(sensor, p) == CHAVEZ:
        return models.chavez_evidence(
            blk.rho,
            blk.theta,
            R,
            **chavez_lobe(sensor, p),
            k_o=p["k_o"],
            k_e=p["k_e"],
            occupied=occupied,
        )
    return models.evidence(
        blk.rho,
        blk.theta,
        R,
        model=lobe_model(sensor, p),
        theta0=sensor.half_angle,
        k_o=p["k_o"],
        k_e=p["k_e"],
        delta_r=p["delta_r"],
        rho_v=p["rho_v"],
        occupied=occupied,
    )


def weighted_log1m(mass: np.ndarray, weight) -> np.ndarray:
    """weight * log(1 - mass) as a new float64 array, in place after its first pass (weight 1: no pass)."""
    out = np.negative(mass, dtype=np.float64)
    np.log1p(out, out=out)
    if not (np.isscalar(weight) and weight == 1.0):
        out *= weight
    return out


def picked(where: np.ndarray, cells: np.ndarray, weight, *values: np.ndarray):
    """``cells``, ``weight`` (a scalar stays one) and ``values`` of the pairs ``where`` is set:
    a bool mask's indices, then one ``take`` per array (far faster than boolean indexing)."""
    i = np.flatnonzero(where)
    return (cells.take(i), weight if np.isscalar(weight) else weight.take(i), *(v.take(i) for v in values))


class Evidence(Calculus):
    """A calculus fed (occupied, empty) evidence pairs: cones by [Ivanjko09] eq 17-20, rays by k_O / k_E."""

    def accumulate(self, cells: np.ndarray, occupied: np.ndarray, empty: np.ndarray, weight) -> None:
        """Add a block's evidence pairs at ``cells`` (float32 or float64, no pair with both zero), scaled
        by ``weight`` (1.0 or one per pair); a layer may pick the pairs that change it (:func:`picked`)."""
        raise NotImplementedError  # pragma: no cover

    def _scatter(self, cells: np.ndarray, occupied: np.ndarray, empty: np.ndarray, weight=None) -> None:
        self.cell_updates += cells.size
        w = 1.0 if weight is None else np.broadcast_to(weight, cells.shape).ravel()
        occupied, empty = occupied.ravel(), empty.ravel()
        cells, w, occupied, empty = picked((occupied + empty) > 0, cells.ravel(), w, occupied, empty)
        self.footprint_cells += len(cells)  # template cells outside the lobe carry no evidence
        self.accumulate(cells, occupied, empty, w)

    def cone_sums(self) -> tuple[str, tuple] | None:
        """``(calculus, sums)`` for :func:`kernel.cone_sums` (its :meth:`accumulate` in C); None: none."""
        return None

    def add_cone_classes(self, sensor, p, part, weight) -> bool:
        """The quadratic lobe, compiled: a heading class's blocks scattered in one call (:func:`kernel.cone_sums`)."""
        layers = self.cone_sums()
        if layers is None or lobe_model(sensor, p) != "quadratic" or not kernel.compiled():
            return False
        q = {k: p[k] for k in ("k_o", "k_e", "delta_r", "rho_v")}
        self.each_cone_class(
            sensor,
            p,
            part,
            weight,
            lambda cls, R, occupied, w: kernel.cone_sums(
                *layers, cls, R, occupied, theta0=sensor.half_angle, **q, weight=w
            ),
        )
        return True

    def add_cone(self, sensor, p, blk, R, occupied, weight=None) -> None:
        m_o, m_e = cone_evidence(sensor, p, blk, R, occupied)
        self._scatter(blk.cell, m_o, m_e, weight)  # the cells after the model (see ConeBlock)

    def ray_sums(self) -> tuple | None:
        """``(free sum, hit sums)``: the float64 layers a ray's free cells (one) and its hit (one or two)
        add their w log(1 - k) to, for the compiled kernel (:meth:`add_group`'s layers); None: none."""
        return None

    def add_rays(self, beams, weight=None) -> None:
        """Ray readings a group of scans at a time (:meth:`~Calculus.scan_groups`): every scan's hits
        and free cells in one :meth:`_scatter`.  Each layer gains, per cell, the same terms in the same
        (scan) order as scan by scan: a cell is once in a scan, and ``np.add.at`` adds in order.  With
        the compiled kernel, each scan's terms are added as its rays are walked (:meth:`ray_sums`)."""
        k_o = np.array([p["k_o"] for p in self.params], np.float64)
        k_e = np.array([p["k_e"] for p in self.params], np.float64)
        if self.compiled_rays(beams, k_o, k_e, weight):
            return
        for group in self.scan_groups(beams, weight):
            if group.strength is not None:  # a point sensor's spread hit: its own scan
                w = None if group.weight is None else float(group.weight[0])
                self.add_scan(self.params[int(group.sensor[0])], group.hit, group.free, w, group.strength)
                continue
            self.add_group(group, k_o, k_e)

    def compiled_rays(self, beams, k_o: np.ndarray, k_e: np.ndarray, weight) -> bool:
        """The run's scans through the compiled kernel (:func:`~certgrid.fusion.kernel.sum_scans`), if it
        runs, the calculus names its :meth:`ray_sums` and no point sensor spreads its hit; whether it ran.
        Each scan's terms w log(1 - k) are computed once a scan, as :meth:`group_terms` does."""
        layers = self.ray_sums()
        starts, _ends, ex, ey = self.scans(beams)
        sensor = beams.sensor[starts].astype(np.int64)
        if layers is None or not kernel.compiled() or self.spreads(sensor).any():
            return False
        w = 1.0 if weight is None else weight[starts].astype(np.float64)
        ko, ke = k_o[sensor], k_e[sensor]
        l_hit = np.where(ko > 0, weighted_log1m(ko, w), 0.0)  # a mass of 0: no term (numpy leaves it out)
        l_free = np.where(ke > 0, weighted_log1m(ke, w), 0.0)
        rays = (beams.x, beams.y, ex, ey, beams.occupied, np.r_[starts, len(beams)])
        free, hits = layers
        n_hit, n_free = kernel.sum_scans(self.frame, self.stamps(), free, hits, *rays, l_free, l_hit)
        self.cell_updates += int(n_hit.sum() + n_free.sum())
        self.footprint_cells += int(n_hit[ko > 0].sum() + n_free[ke > 0].sum())
        return True

    def add_group(self, group, k_o: np.ndarray, k_e: np.ndarray) -> None:
        """A group of scans' hits at their sensor's ``k_o`` and free cells at its ``k_e`` (one a
        sensor), in one :meth:`_scatter`; a calculus may add the group's :meth:`group_terms` itself."""
        n_hit, n_free = np.diff(group.hoff), np.diff(group.foff)
        cells = np.concatenate([group.hit, group.free])
        occupied = np.zeros(len(cells))
        occupied[: len(group.hit)] = np.repeat(k_o[group.sensor], n_hit)
        empty = np.zeros(len(cells))
        empty[len(group.hit) :] = np.repeat(k_e[group.sensor], n_free)
        w = None if group.weight is None else np.r_[np.repeat(group.weight, n_hit), np.repeat(group.weight, n_free)]
        self._scatter(cells, occupied, empty, w)

    def group_terms(self, group, k_o: np.ndarray, k_e: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(hit cells, w log(1 - k_O) a hit, free cells, w log(1 - k_E) a free cell)`` of a group of
        scans, the pairs without evidence (a mass of 0) left out, as :meth:`_scatter` leaves them; the
        terms are computed once a scan (``log1p`` gives an element the same value wherever it lies in
        its array), one value for all the cells where every scan's is the same (one sensor, no
        decay: ``np.add.at`` adds the same floats), and the update counts added.  A hit's empty mass
        and a free cell's occupied mass are 0, so their terms, log(1 - 0) = -0.0, change no sum and
        are not returned."""
        w = 1.0 if group.weight is None else group.weight
        ko, ke = k_o[group.sensor], k_e[group.sensor]
        out = []
        for cells, starts, mass in ((group.hit, group.hoff, ko), (group.free, group.foff, ke)):
            n = np.diff(starts)
            value = weighted_log1m(mass, w)
            bits = value.view(np.int64)
            if (mass > 0).all() and (bits == bits[0]).all():  # one term for all: no array a pair to add
                terms = value[0]
            else:
                terms = np.repeat(value, n)
            if not (mass > 0).all():
                keep = np.repeat(mass > 0, n)
                cells, terms = cells.compress(keep), terms.compress(keep)
            out += [cells, terms]
        self.cell_updates += len(group.hit) + len(group.free)
        self.footprint_cells += len(out[0]) + len(out[2])
        return tuple(out)

    def add_scan(self, p, hit, free, weight=None, strength=None) -> None:
        """The end cell gets the peak k_O (times a point's Gaussian ``strength``), the cells crossed k_E."""
        cells = np.concatenate([hit, free])
        peak = np.full(len(hit), p["k_o"]) if strength is None else p["k_o"] * strength
        self._scatter(
            cells, np.r_[peak, np.zeros(len(free))], np.r_[np.zeros(len(hit)), np.full(len(free), p["k_e"])], weight
        )

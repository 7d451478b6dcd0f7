"""Moravec's certainty grid ([Moravec88], "The Representation" and "Inserting Measurements").

One grid of occupancy certainties C starts at the background value C_b
(1/8 in [Moravec88]: values near C_b mean unknown).  A sonar reading is a
no-hit over its empty cone, C := C (1 - E), and a hit over its range
surface, C := C + P - C P, with the range-surface values P normalised to
sum to 1 (``hit_sum``; less for an unreliable sensor).  The two-stage
refinement: the empty certainties of a batch of readings are accumulated
first and condense the range surfaces of the same readings, R := R (1 - E),
before they are normalised.  Infrared/proximity sensors use the same
formulas over their envelope.  For laser and point beams ([Moravec88]'s stereo
paragraph) the range surface is certain: the end cell gets the hit formula
with P = ``ray_hit``, not normalised, the cells before it E = ``k_e``.

Choices the paper leaves open (documented in docs/calculi.md):

- the shapes: E = k_E alpha Delta over the cone interior tapering to 0 at
  the range, and R proportional to alpha Delta (1 - ((R - rho)/dr)^2) on
  the band within dr of the range — [Ivanjko09]'s evidence functions (eq 17-20),
  whose profiles are the "high on the axis, tapering to the edges"
  envelope of [Moravec88];
- a batch is the readings of one ``window`` of seconds (bins counted from
  the log's first reading; 0: one time stamp, e.g. one firing of a ring);
- within a batch the accumulated no-hits are applied before the hits.

Exact and in bulk: within a batch every update of a cell commutes, so a
(cell, batch) pair is one affine map C := a C + c with a = prod(1 - E)
prod(1 - P), c = 1 - prod(1 - P); batches are folded per cell in time
order (:mod:`certgrid.fusion.folds`).
"""

from __future__ import annotations

import numpy as np

from certgrid.readers.base import CONE_KINDS, Sensor

from . import models
from .calculus import Calculus, lobe_model
from .evidence import LOBE_PARAMS, MODELS
from .folds import compose_affine, fold_runs, stable_order
from .geometry import Frame, ray_cells
from .types import Beams, MapResult, Param

F32 = np.float32

PARAMS = LOBE_PARAMS + (
    Param(
        "background",
        0.125,
        "[Moravec88] The Representation",
        "background certainty C_b of every cell",
        low=0.0,
        high=1.0,
    ),
    Param(
        "k_e",
        0.25,
        "[Moravec88] Inserting Measurements; shape of [Ivanjko09] eq 20",
        "peak empty certainty E of a no-hit",
        low=0.0,
        high=1.0,
    ),
    Param(
        "hit_sum",
        1.0,
        "[Moravec88] Inserting Measurements",
        "sum of a range surface's P after normalisation (below 1: unreliable sensor)",
        low=0.0,
        high=1.0,
    ),
    Param(
        "window",
        0.2,
        "[Moravec88] Inserting Measurements (readings of one stop)",
        "seconds of readings accumulated as one batch (0: one time stamp)",
        low=0.0,
    ),
    Param(
        "ray_hit",
        0.7,
        "[Moravec88] Inserting Measurements (stereo)",
        "laser/points: P of the hit formula at a beam's end cell (not normalised)",
        low=0.0,
        high=1.0,
    ),
)


class Moravec(Calculus):
    """Single certainty grid with Moravec's hit / no-hit formulas; see the module docstring."""

    name = "moravec"
    summary = "one certainty grid: no-hit C(1-E), hit C+P-CP over range surfaces condensed by batch"
    references = "[Moravec88] The Representation; Inserting Measurements"
    layers_doc = {"certainty": "float32 occupancy certainty C (background C_b: unknown)"}
    models = MODELS
    params = PARAMS
    presets = {"ribo-pinz": {"model": "ribo-pinz"}}
    order_dependent = True
    no_combining = (
        "[Moravec88] combines maps only in its Bayesian formulation (eq 15-17, method bayes); "
        "its hit / no-hit certainty grids have no combining rule"
    )

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        p = params_by_sensor[0] if params_by_sensor else {"background": 0.125, "window": 0.2}
        self.background = F32(p["background"])
        self.window = float(p["window"])
        self.certainty = np.full(frame.size, self.background, F32)
        self.touched = np.zeros(frame.size, bool)
        self.pending: Beams | None = None
        self.t0: float | None = None

    def batches(self, time: np.ndarray) -> np.ndarray:
        """Batch number of each reading: window bins from the first reading, or time stamps."""
        if self.window > 0:
            return np.floor((time - self.t0) / self.window).astype(np.int64)
        return np.unique(time, return_inverse=True)[1].astype(np.int64)

    def integrate(self, beams: Beams) -> None:
        """Apply every complete batch; the last one waits for the next chunk."""
        if self.t0 is None and len(beams):
            self.t0 = float(beams.time[0])
        beams = Beams.joined(self.pending, beams)
        batch = self.batches(beams.time)
        done = batch < batch[-1]
        self.pending = beams.take(~done)
        if done.any():
            self._apply(beams.take(done), batch[done])

    def _pairs(self, beams: Beams):
        """(reading, padded cell, E, R shape, direct P) of every footprint cell with evidence."""
        parts = []
        is_cone = np.array([s.kind in CONE_KINDS for s in self.sensors])[beams.sensor]
        cone = np.flatnonzero(is_cone)
        if len(cone):
            sub = beams.take(cone)
            for sensor, p, blk, R, occupied in self.cone_footprints(sub):
                m = lobe_model(sensor, p)
                surface, empty = models.evidence(
                    blk.rho,
                    blk.theta,
                    R,
                    model=m,
                    theta0=sensor.half_angle,
                    k_o=1.0,
                    k_e=p["k_e"],
                    delta_r=p["delta_r"],
                    rho_v=p["rho_v"],
                    occupied=occupied,
                )
                keep = (surface > 0) | (empty > 0)
                reading = np.broadcast_to(cone[blk.reading][:, None], keep.shape)[keep]
                parts.append((reading, blk.cell[keep], empty[keep], surface[keep], np.zeros(keep.sum(), F32)))
        ray = np.flatnonzero(~is_cone)
        if len(ray):
            b = beams.take(ray)
            ex = b.x + b.range * np.cos(b.yaw)
            ey = b.y + b.range * np.sin(b.yaw)
            k, cell, last = ray_cells(self.frame.grid, b.x, b.y, ex, ey)
            hit = last & b.occupied[k]
            k_e = np.array([p["k_e"] for p in self.params], F32)[b.sensor[k]]
            ray_hit = np.array([p["ray_hit"] for p in self.params], F32)[b.sensor[k]]
            parts.append(
                (
                    ray[k],
                    self.frame.padded(cell),
                    np.where(hit, F32(0), k_e),
                    np.zeros(len(k), F32),
                    np.where(hit, ray_hit, F32(0)),
                )
            )
        return [np.concatenate(c) for c in zip(*parts)]

    def _apply(self, beams: Beams, batch: np.ndarray) -> None:
        reading, cell, empty, surface, direct = self._pairs(beams)
        if not len(cell):
            return
        hit_sum = np.array([p["hit_sum"] for p in self.params])[beams.sensor]
        b = batch - batch[0]
        key = cell.astype(np.int64) * (int(b[-1]) + 1) + b[reading]
        order = stable_order(key)
        key, reading, empty, surface, direct = key[order], reading[order], empty[order], surface[order], direct[order]
        start = np.ones(len(key), bool)
        start[1:] = key[1:] != key[:-1]
        seg = np.cumsum(start) - 1
        not_empty = np.bincount(seg, np.log1p(-empty.astype(np.float64)))  # per (cell, batch)
        condensed = surface * np.exp(not_empty[seg])  # R := R (1 - E)
        total = np.bincount(reading, condensed, minlength=len(beams))
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(total > 0, hit_sum / total, 0.0)
        P = np.where(surface > 0, condensed * scale[reading], direct)
        with np.errstate(divide="ignore"):  # P = 1: a certain hit, C := 1
            not_hit = np.bincount(seg, np.log1p(-np.minimum(P, 1.0)))
        a = np.exp(not_empty + not_hit)  # C := C (1 - E), then C := C + P - C P
        c = -np.expm1(not_hit)
        seg_cell = key[start] // (int(b[-1]) + 1)
        cells, a, c = fold_runs(seg_cell, (a, c), compose_affine)
        self.certainty[cells] = (a * self.certainty[cells] + c).astype(F32)
        self.touched[cells] = True
        self.cell_updates += len(cell)
        self.footprint_cells += len(cell)

    def add_footprint(self, cells: np.ndarray, t: float, x: float, y: float) -> None:
        """The no-hit formula C := C (1 - E) with E = ``k_e`` (a ray's, :meth:`ray_params`) on every
        cell under the robot: [Moravec88]'s "confident sharp-edged distribution in the shape of the
        robot".  Applied at once: the batch its time falls in is still pending, so the footprint's
        no-hit comes before that batch's hits, as the batch's own no-hits do."""
        padded = self.frame.padded(cells)
        self.certainty[padded] = (self.certainty[padded] * (F32(1) - F32(self.ray_params()["k_e"]))).astype(F32)
        self.touched[padded] = True
        self.cell_updates += len(cells)
        self.footprint_cells += len(cells)

    def result(self) -> MapResult:
        if self.pending is not None and len(self.pending):
            self._apply(self.pending, self.batches(self.pending.time))
            self.pending = None
        certainty = np.ascontiguousarray(self.frame.crop(self.certainty))
        return MapResult(
            self.frame.grid,
            self.name,
            certainty.copy(),
            np.ascontiguousarray(self.frame.crop(self.touched)),
            {"certainty": certainty},
        )

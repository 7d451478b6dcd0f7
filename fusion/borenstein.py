"""Borenstein's histogramic grid ([Ivanjko09] §3.4, eq 28-29).

Integer cells in [0, 15] start at 5 (eq 28).  A reading updates only the
cells on its beam axis L, from the sensor to the range: the cell holding
the point at the measured range on the axis (the cell nearest the midpoint
of the range arc) gains 3, capped at 15; every other cell of L loses 1,
floored at 0 (eq 29).  A no-return reading only lowers its axis out to
max range.  Laser and point beams are their own axis.

The clamps make the grid order-dependent, so readings are applied in time
order — yet in bulk: each update is the map x -> clip(x + d, lo, hi), and
such maps compose into one of the same form,

    clip(clip(x + d1, l1, h1) + d2, l2, h2) = clip(x + d1 + d2, clip(l1 + d2, l2, h2), clip(h1 + d2, l2, h2)),

so a chunk's updates of each cell, sorted by cell and kept in time order,
are folded into one clamped add per cell (:mod:`certgrid.fusion.folds`):
exactly the sequential result, with no Python loop over readings.  Equal
steps in a row fold first, in one pass: k misses are clip(x - k, 0, 15).  Storage is uint8 (plus the observed mask).
"""

from __future__ import annotations

import numpy as np

from certgrid.readers.base import Sensor

from .calculus import Calculus
from .folds import compose_clamped_add, fold_runs, stable_order
from .geometry import Frame, batches, ray_hits, ray_lengths
from .types import Beams, MapResult

START, HIT, MISS, CAP = 5, 3, -1, 15  # [Ivanjko09] eq 28-29


class Borenstein(Calculus):
    """Integer histogram grid updated on the beam axis; see the module docstring."""

    name = "borenstein"
    summary = "integer certainty 0..15 on the beam axis: +3 at the range, -1 before it"
    references = "[Ivanjko09] §3.4 eq 28-29"
    layers_doc = {"certainty": "uint8 0..15 (start 5); occupancy = certainty / 15"}
    models = ()
    params = ()
    order_dependent = True
    combining = (
        "the histogram counts add: each map's change from the start value 5 summed, then clamped "
        "to [0, 15] (not in the paper; differs from reading order wherever a clamp was hit)"
    )

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        size = frame.grid.width * frame.grid.height
        self.certainty = np.full(size, START, np.uint8)
        self.touched = np.zeros(size, bool)
        if self.composing:  # a part of a log: what its readings do to a cell is clip(x + shift, low, high)
            self.shift = np.zeros(size, np.int32)
            self.low = np.zeros(size, np.int32)  # the identity on 0..15
            self.high = np.full(size, CAP, np.int32)

    @staticmethod
    def margin(sensor: Sensor, params: dict) -> float:
        return 0.0

    def integrate(self, beams: Beams) -> None:
        """The beams in time-ordered batches of about :data:`RAY_PAIRS` (beam, cell) pairs, so each
        batch's traversal and sort stay in the cache; each batch's updates are folded per cell and
        applied before the next batch's, which is time order."""
        ex = beams.x + beams.range * np.cos(beams.yaw)
        ey = beams.y + beams.range * np.sin(beams.yaw)
        for a, b in batches(ray_lengths(self.frame.grid, beams.x, beams.y, ex, ey), self.RAY_PAIRS):
            self._add_rays(beams.x[a:b], beams.y[a:b], ex[a:b], ey[a:b], beams.occupied[a:b])

    def _add_rays(self, x0, y0, x1, y1, occupied) -> None:
        cell, hit = ray_hits(self.frame.grid, x0, y0, x1, y1, occupied)
        order = stable_order(cell)  # by cell, time order kept within a cell
        cell_sorted = cell[order]
        step = np.full(len(cell), MISS, np.int32)
        step[hit] = HIT
        step = step[order]
        # k equal steps in a row are one clamped add of k times the step
        same = np.ones(len(step), bool)
        same[1:] = (cell_sorted[1:] != cell_sorted[:-1]) | (step[1:] != step[:-1])
        starts = np.flatnonzero(same)
        d = np.add.reduceat(step, starts) if len(starts) else step
        n = len(starts)
        cells, d, low, high = fold_runs(
            cell_sorted[starts], (d, np.zeros(n, np.int32), np.full(n, CAP, np.int32)), compose_clamped_add
        )
        self.certainty[cells] = np.clip(self.certainty[cells].astype(np.int32) + d, low, high).astype(np.uint8)
        if self.composing:
            before = (self.shift[cells], self.low[cells], self.high[cells])
            self.shift[cells], self.low[cells], self.high[cells] = compose_clamped_add(before, (d, low, high))
        self.touched[cells] = True
        self.cell_updates += len(cell)
        self.footprint_cells += len(cell)

    def add_footprint(self, cells: np.ndarray, t: float, x: float, y: float) -> None:
        """Cells under the robot's body lose 1, floored at 0: eq 29's step for a cell of the beam
        axis short of the range, once per footprint pose."""
        d = np.full(len(cells), MISS, np.int32)
        low, high = np.zeros(len(cells), np.int32), np.full(len(cells), CAP, np.int32)
        self.certainty[cells] = np.clip(self.certainty[cells].astype(np.int32) + d, low, high).astype(np.uint8)
        if self.composing:
            before = (self.shift[cells], self.low[cells], self.high[cells])
            self.shift[cells], self.low[cells], self.high[cells] = compose_clamped_add(before, (d, low, high))
        self.touched[cells] = True
        self.cell_updates += len(cells)
        self.footprint_cells += len(cells)

    def result(self) -> MapResult:
        shape = self.frame.grid.shape
        out = self._map(self.frame.grid, self.certainty.reshape(shape).copy(), self.touched.reshape(shape).copy())
        if self.composing:
            out.layers.update(
                shift=self.shift.reshape(shape).copy(),
                clamp_low=self.low.reshape(shape).copy(),
                clamp_high=self.high.reshape(shape).copy(),
            )
        return out

    @classmethod
    def _map(cls, grid, certainty: np.ndarray, observed: np.ndarray) -> MapResult:
        """A Borenstein map of these counts (uint8 0..15)."""
        occupancy = (certainty.astype(np.float32) / np.float32(CAP)).astype(np.float32)
        return MapResult(grid, cls.name, occupancy, observed, {"certainty": certainty}, ranges={"certainty": (0, CAP)})

    @classmethod
    def part_neutral(cls, params: dict) -> dict[str, float]:
        """The layers :meth:`compose` reads, each with its value where a part holds no information."""
        return {"certainty": START, "shift": 0, "clamp_low": 0, "clamp_high": CAP}

    @classmethod
    def compose(cls, maps: list[MapResult], params: dict) -> MapResult:
        """Consecutive parts of one log, in time order, merged exactly: each part's readings of a cell
        are one clamped add, applied in turn to the start value 5, x := clip(x + shift, low, high):
        the map of one pass over the log."""
        x = np.full(maps[0].occupancy.shape, START, np.int32)
        for m in maps:
            x = np.clip(x + m.layers["shift"], m.layers["clamp_low"], m.layers["clamp_high"])
        return cls._map(maps[0].grid, x.astype(np.uint8), np.logical_or.reduce([m.observed for m in maps]))

    @classmethod
    def neutral(cls, params: dict) -> dict[str, float]:
        return {"certainty": START}

    @classmethod
    def combine(cls, maps: list[MapResult], params: dict, **rule) -> MapResult:
        """certainty = clip(5 + sum of (g_i - 5), 0, 15): the counts of every map added.

        [Ivanjko09] gives no rule for Borenstein maps; this one is exact where no
        map clamped a cell, and differs from time-order integration where one
        did (a cell at 15 in one map has lost the hits beyond 15).
        """
        change = sum(m.layers["certainty"].astype(np.int32) - START for m in maps)
        certainty = np.clip(START + change, 0, CAP).astype(np.uint8)
        return cls._map(maps[0].grid, certainty, np.logical_or.reduce([m.observed for m in maps]))

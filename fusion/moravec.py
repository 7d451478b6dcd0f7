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

In parts of one log (``parts``): affine maps compose, so a part keeps, per cell, its updates
composed into one, C_after = A C_before + B (layers ``affine_scale``, ``affine_shift``), and the
parts merge in time order (:meth:`Moravec.compose`).  A cut must not split a batch: the parts
count bins from the whole build's first reading, each reads a little past its cuts
(:func:`part_windows`) and keeps only the batches it owns.
"""

from __future__ import annotations

import contextlib
import contextvars
import math

import numpy as np

from certgrid.readers.base import CONE_KINDS, Sensor

from . import models
from .calculus import Calculus, lobe_model
from .evidence import LOBE_PARAMS, MODELS
from .folds import compose_affine, fold_runs, stable_order
from .geometry import Frame, ray_cells
from .types import Beams, MapResult, Param

F32 = np.float32

#: While one part of a log is built: (first reading's time of the whole build, first batch owned,
#: batch after the last owned; None: open), so that its batches are the one-process build's.
_OWNED: contextvars.ContextVar = contextvars.ContextVar("certgrid_moravec_owned", default=None)

#: Seconds a part reads past each of its cuts, so that it reads all of its batches though
#: start/end count from a time a little off the readings' (:func:`parts_complete` checks).
CUT_MARGIN = 1.0


@contextlib.contextmanager
def owned_batches(owned: tuple | None):
    """Within this block a Moravec part counts bins from ``owned[0]`` and keeps batches
    ``owned[1] <= b < owned[2]`` only (None: the whole window, bins from its first reading)."""
    token = _OWNED.set(owned)
    try:
        yield
    finally:
        _OWNED.reset(token)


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
        # float64 while built (a part's merge then equals one pass to 1e-9), float32 in the map
        self.certainty = np.full(frame.size, float(p["background"]), np.float64)
        self.touched = np.zeros(frame.size, bool)
        self.pending: Beams | None = None
        self.t0: float | None = None
        self.owned: tuple | None = None
        self.read: dict | None = None  # what a part read past its cuts (:meth:`_note_read`)
        if self.composing:  # a part of a log: what its updates do to a cell is C := scale C + shift
            self.scale = np.ones(frame.size, np.float64)
            self.shift = np.zeros(frame.size, np.float64)
            owned = _OWNED.get()
            if owned is not None and self.window > 0:
                self.t0, self.owned = owned[0], owned[1:]

    def batches(self, time: np.ndarray) -> np.ndarray:
        """Batch number of each reading: window bins from the first reading, or time stamps."""
        if self.window > 0:
            return np.floor((time - self.t0) / self.window).astype(np.int64)
        return np.unique(time, return_inverse=True)[1].astype(np.int64)

    def integrate(self, beams: Beams) -> None:
        """Apply every complete batch; the last one waits for the next chunk."""
        if self.t0 is None and len(beams):
            self.t0 = float(beams.time[0])
        if self.read is not None and self.read["fed"] is None and len(beams):
            self.read["fed"] = float(beams.time[0])  # the bins' origin, if this part has the first reading
        beams = Beams.joined([self.pending, beams])
        batch = self.batches(beams.time)
        done = batch < batch[-1]
        self.pending = beams.take(~done)
        if done.any():
            self._apply(beams.take(done), batch[done])

    def owned_readings(self, chunk):
        """The readings of a chunk (a Readings or Beams) in the batches this part owns: all of
        them outside a build in parts (:func:`owned_batches`)."""
        if self.owned is None or not len(chunk):
            return chunk
        batch = self.batches(chunk.time)
        keep = self._owns(batch)
        self._note_read(chunk.time, batch)
        return chunk if keep.all() else chunk.take(keep)

    def _note_read(self, time: np.ndarray, batch: np.ndarray) -> None:
        """Keep the first and last time read, the last read before the first batch owned
        (``below``), the first read from the batch after the last owned (``above``); ``fed``:
        the first reading integrated (:meth:`integrate`)."""
        lo, hi = self.owned
        r = self.read or {"first": math.inf, "last": -math.inf, "below": None, "above": None, "fed": None}
        r["first"], r["last"] = min(r["first"], float(time.min())), max(r["last"], float(time.max()))
        if lo is not None and (batch < lo).any():
            below = float(time[batch < lo].max())
            r["below"] = below if r["below"] is None else max(r["below"], below)
        if hi is not None and (batch >= hi).any():
            above = float(time[batch >= hi].min())
            r["above"] = above if r["above"] is None else min(r["above"], above)
        self.read = r

    def _owns(self, batch: np.ndarray) -> np.ndarray:
        """Which of these batches this part owns (:func:`owned_batches`)."""
        lo, hi = self.owned
        return (batch >= (-math.inf if lo is None else lo)) & (batch < (math.inf if hi is None else hi))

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

    #: Readings whose (reading, cell) pairs :meth:`_apply` holds at once (a group of whole batches).
    APPLY_READINGS = 4096

    def _apply(self, beams: Beams, batch: np.ndarray) -> None:
        """Apply these readings' batches, a group of whole batches at a time (:func:`batch_groups`: the
        pairs held are bounded): each cell's (cell, batch) updates composed in batch order into one affine
        map (:func:`~certgrid.fusion.folds.fold_runs`), then applied."""
        cuts = batch_groups(batch, self.APPLY_READINGS)
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            seg_cell, a, c = self._updates(beams.take(slice(lo, hi)), batch[lo:hi])
            if not len(seg_cell):
                continue
            cells, a, c = fold_runs(seg_cell, (a, c), compose_affine)
            self.certainty[cells] = a * self.certainty[cells] + c
            if self.composing:  # a (S C + T) + c
                self.scale[cells] *= a
                self.shift[cells] = a * self.shift[cells] + c
            self.touched[cells] = True

    def _updates(self, beams: Beams, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(cell, a, c)`` of each (cell, batch) these readings touch, in cell then batch order: the batch's
        update of the cell, C := a C + c ([Moravec88] the no-hit then the hit formula, as the paper orders them)."""
        reading, cell, empty, surface, direct = self._pairs(beams)
        if not len(cell):
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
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
        self.cell_updates += len(cell)
        self.footprint_cells += len(cell)
        return key[start] // (int(b[-1]) + 1), a, c

    def add_footprint(self, cells: np.ndarray, t: float, x: float, y: float) -> None:
        """The no-hit formula C := C (1 - E) with E = ``k_e`` (a ray's, :meth:`ray_params`) on every
        cell under the robot: [Moravec88]'s "confident sharp-edged distribution in the shape of the
        robot".  Applied at once: the batch its time falls in is still pending, so the footprint's
        no-hit comes before that batch's hits, as the batch's own no-hits do."""
        if self.owned is not None and not self._owns(self.batches(np.array([t]))).all():
            return  # a pose read past a cut: the neighbouring part's
        padded = self.frame.padded(cells)
        keep = F32(1) - F32(self.ray_params()["k_e"])
        self.certainty[padded] = self.certainty[padded] * keep
        if self.composing:
            self.scale[padded] *= keep
            self.shift[padded] *= keep
        self.touched[padded] = True
        self.cell_updates += len(cells)
        self.footprint_cells += len(cells)

    def result(self) -> MapResult:
        if self.pending is not None and len(self.pending):
            self._apply(self.pending, self.batches(self.pending.time))
            self.pending = None
        crop = lambda a: np.ascontiguousarray(self.frame.crop(a))  # noqa: E731
        out = self._map(self.frame.grid, crop(self.certainty).astype(F32), crop(self.touched))
        if self.composing:
            out.layers.update(affine_scale=crop(self.scale), affine_shift=crop(self.shift))
            out.info["read_past_cuts"] = self.read
        return out

    @classmethod
    def _map(cls, grid, certainty: np.ndarray, observed: np.ndarray) -> MapResult:
        """A Moravec map of these certainties (float32; occupancy is the certainty)."""
        return MapResult(grid, cls.name, certainty.copy(), observed, {"certainty": certainty})

    @staticmethod
    def part_windows(prepared, spans: list[tuple]) -> list[tuple]:
        """Each part's window and owned batches: :func:`part_windows`."""
        return part_windows(prepared, spans)

    @staticmethod
    def parts_complete(results: list, reads: list[tuple]) -> bool:
        """Whether each part read all of its batches: :func:`parts_complete`."""
        return parts_complete(results, reads)

    @classmethod
    def part_neutral(cls, params: dict) -> dict[str, float]:
        """The layers :meth:`compose` reads, each with its value where a part holds no information."""
        return {"certainty": params["background"], "affine_scale": 1.0, "affine_shift": 0.0}

    @classmethod
    def compose(cls, maps: list[MapResult], params: dict) -> MapResult:
        """Consecutive parts of one log, in time order, merged exactly: each part's updates of a cell
        are one affine map ([Moravec88]'s no-hit C (1 - E) and hit C + P - C P, folded), applied
        in turn to the background C_b, C := A C + B: the map of one pass over the log."""
        c = np.full(maps[0].occupancy.shape, float(params["background"]), np.float64)
        for m in maps:
            c = m.layers["affine_scale"] * c + m.layers["affine_shift"]
        observed = np.logical_or.reduce([m.observed for m in maps])
        return cls._map(maps[0].grid, c.astype(F32), observed)


def batch_groups(batch: np.ndarray, size: int) -> np.ndarray:
    """Cuts ``[0, ..., len(batch)]`` into runs of whole batches of about ``size`` readings each (a batch
    is never cut; one longer than ``size`` is a run of its own); one run where ``batch`` is not in order."""
    n = len(batch)
    if n <= size or (batch[1:] < batch[:-1]).any():
        return np.array([0, n])
    starts = np.flatnonzero(batch[1:] != batch[:-1]) + 1  # where a batch begins
    if not len(starts):
        return np.array([0, n])
    at = np.searchsorted(starts, np.arange(size, n, size))  # the first batch begun at or past each mark
    cuts = np.where(at < len(starts), starts[np.minimum(at, len(starts) - 1)], n)
    return np.unique(np.r_[0, cuts, n])


def part_windows(prepared, spans: list[tuple]) -> list[tuple]:
    """The window each part of a build in parts reads, and the batches it owns (for
    :func:`owned_batches`), for ``spans`` (:func:`~certgrid.fusion.parts.windows`).

    A batch is one ``window`` of seconds counted from the build's first reading, so every
    inner cut moves to the batch boundary nearest it, and each part keeps only the batches
    between its cuts: no cut splits a batch.  The reader counts start/end from the log's start,
    which the build does not know exactly: here the pose track's first time (less ``start``
    where the reader cut the track to it, as :func:`~certgrid.fusion.parts.log_end` counts; the
    cut track keeps the pose before ``start``, one pose interval less sure), or with a
    ``poses_from`` track the log's first reading.  So each part reads :data:`CUT_MARGIN` (and
    that interval) past its cuts; the readings read past a cut are dropped before they are
    counted (:meth:`Moravec.owned_readings`), and :func:`parts_complete` tells whether every
    part read all of its own.  ``window`` 0 (one time stamp a batch) needs nothing: a reader's
    window never splits a time stamp.
    """
    from .pipeline import method_params, placed_readings

    o, log = prepared.options, prepared.log
    w = method_params(Moravec, prepared.sensors, prepared.given, prepared.config_path or "config")[0]["window"]
    first = None
    if w > 0 and len(spans) > 1 and len(log.poses):
        readings = placed_readings(log, prepared.sensors, o.max_pose_gap)
        first = next((b for b in readings if len(b)), None)
        readings.close()
    if first is None:
        return [(s, None) for s in spans]
    t0 = float(first.time[0])
    base, unsure = _log_start(log, o)
    bins = np.maximum.accumulate([round((base + s[1] - t0) / w) for s in spans[:-1]]).tolist()
    edges = [t0 + b * w - base for b in bins]
    margin = CUT_MARGIN + unsure
    last = len(spans) - 1
    return [
        (
            (lo if k == 0 else edges[k - 1] - margin, hi if k == last else edges[k] + margin),
            (t0, None if k == 0 else bins[k - 1], None if k == last else bins[k]),
        )
        for k, (lo, hi) in enumerate(spans)
    ]


def _log_start(log, options) -> tuple[float, float]:
    """The time start/end count from, as far as the build knows it, and how much later it may be."""
    track = log.poses.time
    if options.poses_from:  # the track is another log's: the log's own first reading
        chunks = log.chunks()
        first = next((c for c in chunks if len(c)), None)
        chunks.close()
        t = float(track[0]) if first is None else float(first.time[0])
        return t - max(options.start or 0.0, 0.0), 0.0
    if options.start is None:
        return float(track[0]), 0.0
    return float(track[0]) - max(options.start, 0.0), float(track[1] - track[0]) if len(track) > 1 else 0.0


def parts_complete(results: list, reads: list[tuple]) -> bool:
    """Whether each part of :func:`part_windows` read all of its batches.  Two neighbours read
    one unbroken stretch of the log between them, overlapping at their cut, so a reading its
    owner missed was read by the other part only, past the owner's last (or before its first)
    reading.  So every reading the later part read before its first batch must be no later than
    the earlier part's last reading, and every reading the earlier part read from the later
    part's first batch no earlier than the later part's first (``read_past_cuts`` of their
    maps).  False, too, where a part gave no map (what it read is not known), or where the
    first reading integrated is not the one the bins count from (a reading the build drops
    later, e.g. a sensor outside the grid's bounds)."""
    if all(owned is None for _, owned in reads):
        return True
    if not all(isinstance(r, MapResult) and r.info.get("read_past_cuts") for r in results):
        return False
    read = [r.info["read_past_cuts"] for r in results]
    fed = next((r["fed"] for r in read if r["fed"] is not None), None)
    if fed != reads[0][1][0]:
        return False
    for before, after in zip(read, read[1:]):
        if after["below"] is not None and after["below"] > before["last"]:
            return False
        if before["above"] is not None and before["above"] < after["first"]:
            return False
    return True

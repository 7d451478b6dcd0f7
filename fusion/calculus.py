"""What every calculus shares: the interface the pipeline calls and the
two footprint paths.

    pipeline -> Calculus.integrate(beams) -> add_cone / add_scan -> result()

Cone readings (sonar, infrared) are grouped by lobe profile so that every
group is one broadcast pass over :func:`~certgrid.fusion.geometry.cone_blocks`;
a subclass only says what a block of (rho, theta) cells adds to its layers
(``add_cone``).  Ray readings (laser, points) are split into scans and each
scan is reduced, as OctoMap does, to the cells it hits and the cells it
passes through, each once (a hit wins); a subclass says what those add
(``add_scan``).  Runs of consecutive cone or ray readings keep time order.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from certgrid.readers.base import CONE_KINDS, Sensor, wrap_angle

from . import kernel, stereo
from .geometry import (
    ConeBlock,
    Frame,
    batches,
    cone_blocks,
    cone_classes,
    counting,
    ray_cells,
    ray_lengths,
    walk_setup,
    walk_slots,
)
from .types import Beams, MapResult, Param

__all__ = ["Calculus", "lobe_model", "composable_parts"]

#: Set while one part of a log is built (``--parts``): a calculus with a ``compose`` rule then keeps,
#: per cell, what its part's updates do as one function of the cell's value before the part, so
#: that parts merged in time order give the one-process map exactly.
_COMPOSABLE = contextvars.ContextVar("certgrid_composable_parts", default=False)


@contextlib.contextmanager
def composable_parts():
    """Within this block, maps of calculi that ``compose`` carry what composing them needs."""
    token = _COMPOSABLE.set(True)
    try:
        yield
    finally:
        _COMPOSABLE.reset(token)


F32 = np.float32


class ScanGroup(NamedTuple):
    """Consecutive scans' once-per-scan cells: scan ``k`` (of sensor ``sensor[k]``, weighted by
    ``weight[k]``, all 1 if None) hits ``hit[hoff[k]:hoff[k + 1]]`` and passes through
    ``free[foff[k]:foff[k + 1]]``; ``strength``, if not None, is the hits' strength (a single scan
    of a point sensor that spreads its hit, :meth:`Calculus.point_cells`)."""

    sensor: np.ndarray
    weight: np.ndarray | None
    hit: np.ndarray
    hoff: np.ndarray
    free: np.ndarray
    foff: np.ndarray
    strength: np.ndarray | None = None


def lobe_model(sensor: Sensor, params: dict) -> str | None:
    """The sensor's own ``model`` if it names one, else the method's."""
    return sensor.model or params.get("model")


class Calculus:
    """Base of the calculi; see the module docstring.

    Class attributes describe the calculus for ``certgrid methods`` and the
    report: ``name``, ``summary``, ``references`` (the papers' keys, docs/references.md, and equations),
    ``layers_doc`` (NPZ layer -> meaning), ``models`` (sensor models it
    accepts in ``model``), ``params`` (its :class:`Param` list), ``presets``
    (preset name -> parameter values) and ``order_dependent``.
    """

    name = ""
    summary = ""
    references = ""
    layers_doc: dict[str, str] = {}
    models: tuple[str, ...] = ()
    params: tuple[Param, ...] = ()
    presets: dict[str, dict] = {}
    order_dependent = False
    #: Sensor models with which the map depends on the readings' order (``order_dependent`` of an instance).
    order_dependent_models: tuple[str, ...] = ()
    #: How two maps of this calculus combine (``fusion="sensor"``, parts, ``certgrid fuse``), or None.
    combining = None
    #: Why there is no combining rule, when there is none.
    no_combining = "the papers give no rule to combine its maps"

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        self.frame = frame
        self.sensors = sensors
        self.params = params_by_sensor
        self.cell_updates = 0  # (cell, value) pairs scattered, zeros of the templates included
        self.footprint_cells = 0  # pairs that changed a cell
        self.composing = _COMPOSABLE.get() and hasattr(type(self), "compose")  # a part of a log

    @staticmethod
    def margin(sensor: Sensor, params: dict) -> float:
        """How far beyond the measured range a reading updates cells (m)."""
        return params.get("delta_r", 0.0)

    # -- the pipeline's entry points -------------------------------------------------
    def integrate(self, beams: Beams) -> None:
        """Add a time-ordered chunk: cone readings in bulk, ray readings scan by scan.

        With ``decay`` set, the grid's evidence first evaporates to the
        chunk's last time and each reading's evidence is weighted by
        exp(-decay (t_last - t)): at any time T the map holds every
        reading's evidence times exp(-decay (T - t)), exactly, in bulk.
        """
        weight = None
        if self.decay and len(beams):
            t_last = float(beams.time[-1])
            self.evaporate(t_last)
            weight = np.exp(-self.decay * (t_last - beams.time))
        for is_cone, part, w in self.runs(beams, weight):
            if is_cone:
                self.add_cones(part, w)
            else:
                self.add_rays(part, w)

    def add_cones(self, beams: Beams, weight: np.ndarray | None = None) -> None:
        """Add a time-ordered run of cone readings, in broadcast blocks (:meth:`cone_footprints`, :meth:`add_cone`),
        or a group's heading classes in compiled calls where the calculus has them (:meth:`add_cone_classes`)."""
        for sensor, p, index in self.cone_groups(beams):
            part = beams if len(index) == len(beams) else beams.take(index)  # the group: every reading, in order
            if self.add_cone_classes(sensor, p, part, None if weight is None else weight[index]):
                continue
            for _, _, blk, R, occupied in self.group_footprints(sensor, p, index, part):
                kw = {} if weight is None else {"weight": weight[blk.reading][:, None]}
                self.add_cone(sensor, p, blk, R, occupied, **kw)

    def add_cone_classes(self, sensor: Sensor, p: dict, part: Beams, weight: np.ndarray | None) -> bool:
        """Add a group's cone readings (``part``, of sensors with ``sensor``'s profile; ``weight`` one a
        reading) a heading class at a time (:func:`~certgrid.fusion.geometry.cone_classes`), the same
        floats as :meth:`add_cone` block by block; whether it did (False: no such path here)."""
        return False

    def each_cone_class(self, sensor: Sensor, p: dict, part: Beams, weight: np.ndarray | None, integrate) -> None:
        """``integrate(cls, range, occupied, weight)`` of each heading class of a group's cone readings
        (:func:`~certgrid.fusion.geometry.cone_classes`; ``range``, ``occupied`` and ``weight`` its
        readings'), which returns ``(pairs changing a cell, pairs)``: counted here."""
        reach = self.cone_reach(sensor, p, part)
        occupied = part.occupied.astype(np.float32)
        for cls in cone_classes(self.frame, part.x, part.y, part.yaw, reach, sensor.half_angle):
            r = cls.reading
            changed, pairs = integrate(cls, part.range[r], occupied[r], None if weight is None else weight[r])
            self.footprint_cells += changed
            self.cell_updates += pairs

    def add_rays(self, beams: Beams, weight: np.ndarray | None = None) -> None:
        """Add a time-ordered run of ray readings, scan by scan (:meth:`scan_updates`, :meth:`add_scan`)."""
        for sensor, hit, free, strength, ws in self.scan_updates(beams, weight):
            kw = {} if ws is None else {"weight": ws}
            if strength is not None:
                kw["strength"] = strength
            self.add_scan(self.params[sensor], hit, free, **kw)

    # -- the robot's own footprint ([Moravec88] Inserting Measurements) -------------------
    def ray_params(self) -> dict:
        """The parameters of the first ray sensor (laser, points), else of the first sensor: those
        the robot footprint's free-space evidence is given with."""
        ray = [i for i, s in enumerate(self.sensors) if s.kind not in CONE_KINDS]
        return self.params[ray[0] if ray else 0]

    def footprint_commutes(self) -> bool:
        """Whether the footprint's evidence commutes with the readings' (an order-free sum), so a
        chunk's footprints may follow all its readings instead of being fed between them."""
        return not self.order_dependent

    def add_footprint(self, cells: np.ndarray, t: float, x: float, y: float) -> None:
        """The robot's body, its centre at (``x``, ``y``) at time ``t``, covers these grid cells (flat
        ``row * width + col``, each once): each gets the free-space evidence a ray gives a cell it passes through
        (:meth:`add_scan` with no hit, :meth:`ray_params`); [Moravec88] Inserting Measurements:
        "areas traversed by the robot are almost certainly empty".  With ``decay`` the evidence is
        weighted as a reading's at ``t``.  Calculi without :meth:`add_scan` override this."""
        weight = None
        if self.decay:
            self.evaporate(t)
            weight = float(np.exp(-self.decay * (self.t_decay - t)))
        self.add_scan(self.ray_params(), np.zeros(0, np.int64), self.frame.padded(cells), weight=weight)

    # -- decay ([Moravec88]: maps "extended in the time dimension") ------------------------
    #: Calculi whose evidence is a sum can let it evaporate toward "no information".
    decays = False
    decay = 0.0
    t_decay: float | None = None

    def evidence(self) -> list[tuple[np.ndarray, float]]:
        """(accumulator, its no-information value) pairs that decay scales."""
        raise NotImplementedError  # pragma: no cover

    def evaporate(self, t: float) -> None:
        """Let the evidence in the grid decay from the last reading's time to ``t``."""
        if self.t_decay is not None and t > self.t_decay:
            f = np.exp(-self.decay * (t - self.t_decay))
            for acc, none in self.evidence():
                acc -= none
                acc *= f
                acc += none
        self.t_decay = t if self.t_decay is None else max(t, self.t_decay)

    def bytes_per_cell(self) -> int:
        """Bytes the calculus keeps per grid cell (its state arrays' item sizes; scratch excluded)."""
        return sum(a.itemsize for k, a in vars(self).items() if isinstance(a, np.ndarray) and not k.startswith("_"))

    def result(self) -> MapResult:  # pragma: no cover - every calculus defines it
        raise NotImplementedError

    def add_cone(
        self,
        sensor: Sensor,
        p: dict,
        blk: ConeBlock,
        R: np.ndarray,
        occupied: np.ndarray,
        weight: np.ndarray | None = None,
    ) -> None:
        """Add a block's evidence; ``weight`` (n, 1) scales each reading's (decay)."""
        raise NotImplementedError  # pragma: no cover

    def add_scan(
        self,
        p: dict,
        hit: np.ndarray,
        free: np.ndarray,
        weight: float | None = None,
        strength: np.ndarray | None = None,
    ) -> None:
        """Add a scan's evidence: ``hit`` cells at ``strength`` (1 if None) of the hit evidence."""
        raise NotImplementedError  # pragma: no cover

    # -- map-level fusion -------------------------------------------------------------
    @classmethod
    def neutral(cls, params: dict) -> dict[str, float]:
        """The layers ``combine`` reads, each with its value where a map holds no information."""
        raise NotImplementedError  # pragma: no cover

    @classmethod
    def combine(cls, maps: list[MapResult], params: dict, **rule) -> MapResult:
        """One map from maps of the same grid (see ``combining``)."""
        raise NotImplementedError  # pragma: no cover

    # -- footprints ------------------------------------------------------------------
    def runs(self, beams: Beams, weight: np.ndarray | None = None):
        """Consecutive runs of cone readings and of ray readings, in time order (with their weights)."""
        is_cone = np.array([s.kind in CONE_KINDS for s in self.sensors])[beams.sensor]
        cut = np.flatnonzero(np.diff(is_cone.astype(np.int8))) + 1
        for a, b in zip(np.r_[0, cut].tolist(), np.r_[cut, len(beams)].tolist()):
            yield bool(is_cone[a]), beams.take(slice(a, b)), None if weight is None else weight[a:b]

    def _profile(self, s: int) -> tuple:
        sensor = self.sensors[s]
        return (
            lobe_model(sensor, self.params[s]),
            sensor.half_angle,
            sensor.max_range,
            tuple(sorted(self.params[s].items())),
        )

    def cone_groups(self, beams: Beams) -> Iterator[tuple[Sensor, dict, np.ndarray]]:
        """Indices of the readings of sensors with equal lobe profiles (model, lobe, range, parameters)."""
        groups: dict[tuple, list[int]] = {}
        present = np.bincount(beams.sensor, minlength=len(self.sensors))  # np.unique's sensors, in order
        for s in np.flatnonzero(present).tolist():
            groups.setdefault(self._profile(s), []).append(s)
        for members in groups.values():
            if len(groups) == 1:  # every reading, in order
                yield self.sensors[members[0]], self.params[members[0]], np.arange(len(beams))
                continue
            index = np.flatnonzero(np.isin(beams.sensor, members))
            yield self.sensors[members[0]], self.params[members[0]], index

    def cone_footprints(self, beams: Beams):
        """``(sensor, params, block, R, occupied)`` per broadcast block of cone readings.

        ``block.reading`` indexes ``beams``; ``R`` and ``occupied`` (float32
        0/1) are ``(n, 1)`` columns for the block's readings, ready to
        broadcast against its ``(n, m)`` cells; ``occupied`` is the scalar 1
        when every reading of the block has a return (a scalar factor is one
        cheap pass, a column a broadcast).
        """
        for sensor, p, index in self.cone_groups(beams):
            yield from self.group_footprints(sensor, p, index, beams.take(index))

    def group_footprints(self, sensor: Sensor, p: dict, index: np.ndarray, part: Beams):
        """:meth:`cone_footprints` of one group: ``part`` is ``beams.take(index)``."""
        R = part.range
        occupied = part.occupied.astype(F32)
        reach = self.cone_reach(sensor, p, part)
        for blk in cone_blocks(self.frame, part.x, part.y, part.yaw, reach, sensor.half_angle):
            r = blk.reading
            occ = occupied[r]
            yield (
                sensor,
                p,
                ConeBlock(index[r], blk.base, blk.offset, blk.rho, blk.theta),
                R[r][:, None],
                F32(1) if occ.all() else occ[:, None],
            )

    def cone_reach(self, sensor: Sensor, p: dict, part: Beams) -> np.ndarray:
        """Each reading's reach (m, float64): its range plus :meth:`margin`, as :meth:`cone_footprints` has it."""
        return part.range.astype(np.float64) + self.margin(sensor, p)

    #: Consecutive scans are traversed together, in batches of about this many (beam, cell)
    #: pairs: numpy's per-call cost is shared by the batch, and its arrays stay in cache.
    RAY_PAIRS = 1 << 16
    #: numpy's walks are set up (:func:`~certgrid.fusion.geometry.walk_setup`) for this many rays at a
    #: time: once for several batches, in arrays short enough to stay in cache.
    SETUP_RAYS = 1 << 13

    def scans(self, beams: Beams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The scans of ray readings (the beams of one sensor at one time stamp): ``(starts, ends)``
        beam ranges, and the end points ``(ex, ey)`` of every beam."""
        new_scan = np.ones(len(beams), bool)
        new_scan[1:] = (beams.time[1:] != beams.time[:-1]) | (beams.sensor[1:] != beams.sensor[:-1])
        starts = np.flatnonzero(new_scan)
        ends = np.r_[starts[1:], len(beams)]
        ex, ey = kernel.ends(beams.x, beams.y, beams.range, beams.yaw)  # compiled or numpy: the same floats
        return starts, ends, ex, ey

    def spreads(self, sensor: np.ndarray) -> np.ndarray:
        """Whether each of these sensor indices spreads its hit (a point sensor with ``sigma``)."""
        spread = np.array([s.kind == "points" and bool(s.sigma) for s in self.sensors] + [False])
        return spread[sensor]

    def scan_batches(self, beams: Beams, starts: np.ndarray, ex: np.ndarray, ey: np.ndarray, pairs: float):
        """Consecutive ``(s0, s1)`` scan ranges of about ``pairs`` traversed (beam, cell) pairs each."""
        cells = ray_lengths(self.frame.grid, beams.x, beams.y, ex, ey)
        per_scan = np.add.reduceat(cells, starts) if len(starts) else np.zeros(0)
        return batches(per_scan, pairs)

    def stamps(self) -> kernel.Stamps:
        """The compiled kernel's once-per-scan marks (scratch, not map state)."""
        if not hasattr(self, "_stamps"):
            self._stamps = kernel.Stamps(self.frame.size)
        return self._stamps

    def scan_updates(self, beams: Beams, weight: np.ndarray | None = None):
        """``(sensor, hit, free, strength, weight)`` per scan (the beams of one sensor at one time
        stamp: a laser scan, a point cloud), in time order; a laser hits its end cell, a point
        sensor spreads its hit (:meth:`point_cells`).  The scans of :meth:`scan_groups`, one by one
        (numpy's each as its batch's once-per-scan rule keeps it, :meth:`slots_each_scan`)."""
        for sensor, w, slots, groups in self.ray_batches(beams, weight):
            if slots is not None:
                ws = None if w is None else w.tolist()
                for k, (hit, free) in enumerate(self.slots_each_scan(*slots)):
                    yield int(sensor[k]), hit, free, None, None if ws is None else ws[k]
                continue
            for group in groups:
                sensor, w, hoff, foff = group.sensor.tolist(), group.weight, group.hoff.tolist(), group.foff.tolist()
                for k, s in enumerate(sensor):
                    hit, free = group.hit[hoff[k] : hoff[k + 1]], group.free[foff[k] : foff[k + 1]]
                    yield s, hit, free, group.strength, None if w is None else float(w[k])

    def scan_groups(self, beams: Beams, weight: np.ndarray | None = None) -> Iterator[ScanGroup]:
        """The scans as :class:`ScanGroup` runs of consecutive scans, in time order.

        The rays of consecutive scans are traversed together, a batch at a time (:meth:`ray_batches`),
        then each scan is reduced on its own (:meth:`once_per_scan`'s rule, numpy's on the batch's
        slots: :meth:`slots_once_per_scan`); with the compiled kernel
        (:mod:`~certgrid.fusion.kernel`), a batch without a spreading point sensor is traversed and
        reduced in one call, to the same cells in the same order.  A scan of a point sensor that
        spreads its hit is a group of its own.
        """
        for sensor, w, slots, groups in self.ray_batches(beams, weight):
            if slots is not None:
                yield ScanGroup(sensor, w, *self.slots_once_per_scan(*slots))
            else:
                yield from groups

    def ray_batches(self, beams: Beams, weight: np.ndarray | None = None):
        """``(sensor, weight, slots, groups)`` per batch of consecutive scans (:data:`RAY_PAIRS`):
        the scans' sensors and weights (None: all 1), then either numpy's walk of the batch (``slots``,
        the arguments of :meth:`slots_once_per_scan`; ``groups`` None) or its :class:`ScanGroup`
        runs (``slots`` None): the compiled kernel's, or a batch with a point sensor that spreads
        its hit, walked by :func:`ray_cells`, scan by scan.  numpy's walks are set up
        (:func:`~certgrid.fusion.geometry.walk_setup`) :data:`SETUP_RAYS` rays at a time."""
        starts, ends, ex, ey = self.scans(beams)
        spread = self.spreads(beams.sensor[starts])
        walks, w0 = None, 0  # numpy's walks, set up for rays w0 on, a window of several batches at a time
        for s0, s1 in self.scan_batches(beams, starts, ex, ey, self.RAY_PAIRS):
            a, b = int(starts[s0]), int(ends[s1 - 1])
            first = starts[s0:s1]
            sensor = beams.sensor[first].astype(np.int64)
            w = None if weight is None else weight[first].astype(np.float64)
            bounds = np.append(first, b)  # the scans' beams in the batch
            bounds -= a
            if kernel.compiled() and not spread[s0:s1].any():
                hit, hoff, free, foff = kernel.scans(
                    self.frame, self.stamps(), beams.x[a:b], beams.y[a:b], ex[a:b], ey[a:b], beams.occupied[a:b], bounds
                )
                yield sensor, w, None, (ScanGroup(sensor, w, hit, hoff, free, foff),)
                continue
            if not spread[s0:s1].any():
                if walks is None or b > w0 + len(walks.places):
                    w0, w1 = a, min(len(beams), max(b, a + self.SETUP_RAYS))
                    walks = walk_setup(
                        self.frame.grid, beams.x[w0:w1], beams.y[w0:w1], ex[w0:w1], ey[w0:w1], self.frame
                    )
                part = walks.part(a - w0, b - w0)
                slots = walk_slots(part, self.frame.size)
                yield sensor, w, (*slots, part.end_inside, beams.occupied[a:b], bounds), None
                continue
            yield sensor, w, None, self.spread_groups(beams, weight, starts, ends, ex, ey, s0, s1)

    def spread_groups(self, beams, weight, starts, ends, ex, ey, s0: int, s1: int) -> Iterator[ScanGroup]:
        """A batch's scans ``s0:s1`` (some of a point sensor that spreads its hit), walked by
        :func:`ray_cells`, one :class:`ScanGroup` a scan (:meth:`point_cells` or :meth:`once_per_scan`)."""
        spread = self.spreads(beams.sensor[starts[s0:s1]])
        a, b = int(starts[s0]), int(ends[s1 - 1])
        first = starts[s0:s1]
        sensor = beams.sensor[first].astype(np.int64)
        w = None if weight is None else weight[first].astype(np.float64)
        bounds = np.r_[first, b] - a
        ray, cell, last = ray_cells(self.frame.grid, beams.x[a:b], beams.y[a:b], ex[a:b], ey[a:b], self.frame)
        hit = last & beams.occupied[a:b][ray]
        pairs = np.searchsorted(ray, bounds).tolist()
        for k, s in enumerate(range(s0, s1)):
            lo, hi = pairs[k], pairs[k + 1]  # the scan's pairs
            one, end = int(starts[s]), int(ends[s])  # its beams
            if spread[k]:
                h, f, strength = self.point_cells(
                    beams.take(slice(one, end)),
                    ex[one:end],
                    ey[one:end],
                    ray[lo:hi] - (one - a),
                    cell[lo:hi],
                    hit[lo:hi],
                )
            else:
                (h, f), strength = self.once_per_scan(cell[lo:hi], hit[lo:hi]), None
            yield ScanGroup(
                sensor[k : k + 1],
                None if w is None else w[k : k + 1],
                h,
                np.r_[0, len(h)],
                f,
                np.r_[0, len(f)],
                strength,
            )

    def batch_once_per_scan(
        self, count: np.ndarray, cell: np.ndarray, end_inside: np.ndarray, occupied: np.ndarray, bounds: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`once_per_scan` for every scan of a batch: ``(hit, hit_starts, free, free_starts)``.

        ``(count, cell, end_inside)`` is the batch's walk (:func:`~certgrid.fusion.geometry.walk_counts`),
        ``occupied`` whether each of its beams has a return and ``bounds`` (n_scans + 1) the scans' first
        beams and the number of beams.  Each scan's cells are :meth:`once_per_scan`'s, in its order; what
        does not depend on the scan is done once for the batch: the hits (a walk's end cell, of a beam
        with a return) are found together, a pair's mark is its place in the batch (a hit's a negative
        one) and the kept cells are cut out of the batch's arrays at the end.
        """
        owner = self.owner()
        walked = np.zeros(len(count) + 1, np.int64)
        np.cumsum(count, out=walked[1:])  # each beam's first pair, and the end
        pairs = walked.take(bounds)
        hit = (count > 0) & end_inside & occupied
        ended = walked[1:].compress(hit) - 1  # the hits' pairs, one a beam at most
        at = np.zeros(len(hit) + 1, np.int64)
        np.cumsum(hit, out=at[1:])
        at = at.take(bounds)  # each scan's first hit
        hit_cell = cell.take(ended)
        order = np.arange(len(cell), dtype=np.int32)
        mark = -1 - np.arange(len(ended), dtype=np.int32)  # negative: no free pair matches a hit cell's mark
        keep_hit = np.empty(len(ended), bool)
        keep_free = np.empty(len(cell), bool)
        n_hit = np.zeros(len(bounds), np.int64)  # each scan's kept cells, counted as found (no pass over the batch)
        n_free = np.zeros(len(bounds), np.int64)
        runs = zip(pairs[:-1].tolist(), pairs[1:].tolist(), at[:-1].tolist(), at[1:].tolist())
        for k, (lo, hi, h_lo, h_hi) in enumerate(runs, 1):
            cells, hits = cell[lo:hi], hit_cell[h_lo:h_hi]
            owner[cells] = order[lo:hi]
            owner[hits] = mark[h_lo:h_hi]
            n_hit[k] = np.count_nonzero(np.equal(owner.take(hits), mark[h_lo:h_hi], out=keep_hit[h_lo:h_hi]))
            n_free[k] = np.count_nonzero(np.equal(owner.take(cells), order[lo:hi], out=keep_free[lo:hi]))
        return hit_cell.compress(keep_hit), n_hit.cumsum(), cell.compress(keep_free), n_free.cumsum()

    def slots_once_per_scan(
        self,
        slots: np.ndarray,
        starts: np.ndarray,
        last: np.ndarray,
        end_inside: np.ndarray,
        occupied: np.ndarray,
        bounds: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`batch_once_per_scan` of a batch walked into slots (:func:`~certgrid.fusion.geometry.walk_slots`):
        the same ``(hit, hit_starts, free, free_starts)`` (:meth:`slot_marks`), the kept cells cut out
        of the batch's arrays at the end."""
        hit_cell, keep_hit, keep_free, marked = self.slot_marks(slots, starts, last, end_inside, occupied, bounds)
        n_hit, n_free = [0], [0]  # each scan's kept cells, counted as found (no pass over the batch)
        for lo, hi, h_lo, h_hi, _cells in marked:
            n_hit.append(n_hit[-1] + np.count_nonzero(keep_hit[h_lo:h_hi]))
            n_free.append(n_free[-1] + np.count_nonzero(keep_free[lo:hi]))
        hoff, foff = np.array(n_hit, np.int64), np.array(n_free, np.int64)
        return hit_cell.compress(keep_hit), hoff, slots.compress(keep_free).astype(np.int64, copy=False), foff

    def slots_each_scan(
        self,
        slots: np.ndarray,
        starts: np.ndarray,
        last: np.ndarray,
        end_inside: np.ndarray,
        occupied: np.ndarray,
        bounds: np.ndarray,
    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """:meth:`slots_once_per_scan`'s ``(hit, free)``, scan by scan, each cut out as soon as its
        marks are read (its slots still in cache, and no batch-long copy)."""
        hit_cell, keep_hit, keep_free, marked = self.slot_marks(slots, starts, last, end_inside, occupied, bounds)
        for lo, hi, h_lo, h_hi, cells in marked:
            yield hit_cell[h_lo:h_hi].compress(keep_hit[h_lo:h_hi]), cells.compress(keep_free[lo:hi])

    def slot_marks(
        self,
        slots: np.ndarray,
        starts: np.ndarray,
        last: np.ndarray,
        end_inside: np.ndarray,
        occupied: np.ndarray,
        bounds: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Iterator[tuple[int, int, int, int, np.ndarray]]]:
        """The once-per-scan rule (:meth:`once_per_scan`) on a batch walked into slots:
        ``(hit_cell, keep_hit, keep_free, marked)``.

        ``(slots, starts, last)`` is the batch's walk (:func:`~certgrid.fusion.geometry.walk_slots`,
        its empty slots holding the cell past the frame's, ``frame.size``), ``occupied`` whether each
        beam has a return and ``bounds`` (n_scans + 1) the scans' first beams and the number of beams.
        ``hit_cell`` are the beams' hit cells (a walk's last cell, of a beam with a return).  Iterating
        ``marked`` applies the rule scan by scan, yielding ``(lo, hi, h_lo, h_hi, cells)`` once the
        scan's slots ``lo:hi`` (``cells``, as int64) and hits ``h_lo:h_hi`` are marked in ``keep_free``
        and ``keep_hit``: the ones
        kept, each cell once, a hit winning, each at its last traversal.  The empty slots' mark is
        cleared before a scan's marks are read, so none is kept; a cell the walk holds twice at once (a
        column's entry, no row change) is one traversal: its second slot is the one kept.
        """
        owner = self.owner()
        empty = self.frame.size
        pairs = starts.take(bounds)  # each scan's first slot, and the end
        hit = (last >= 0) & end_inside & occupied
        hit_cell = slots.take(last.compress(hit)).astype(np.int64, copy=False)  # one a beam at most
        at = np.zeros(len(hit) + 1, np.int64)
        np.cumsum(hit, out=at[1:])
        at = at.take(bounds)  # each scan's first hit
        order = counting(len(slots))
        mark = -1 - np.arange(len(hit_cell), dtype=np.int32)  # negative: no free slot matches a hit cell's mark
        cleared = -(2**31)  # no slot's order, no hit's mark
        keep_hit = np.empty(len(hit_cell), bool)
        keep_free = np.empty(len(slots), bool)

        def marked() -> Iterator[tuple[int, int, int, int, np.ndarray]]:
            for lo, hi, h_lo, h_hi in zip(pairs[:-1].tolist(), pairs[1:].tolist(), at[:-1].tolist(), at[1:].tolist()):
                cells, hits = slots[lo:hi].astype(np.intp, copy=False), hit_cell[h_lo:h_hi]  # one cast, used twice
                o, m = order[lo:hi], mark[h_lo:h_hi]
                owner[cells] = o
                owner[hits] = m
                owner[empty] = cleared
                np.equal(owner.take(hits, mode="wrap"), m, out=keep_hit[h_lo:h_hi])  # "wrap": no index is
                np.equal(owner.take(cells, mode="wrap"), o, out=keep_free[lo:hi])  # out of range, and it is faster
                yield lo, hi, h_lo, h_hi, cells

        return hit_cell, keep_hit, keep_free, marked()

    def owner(self) -> np.ndarray:
        """The once-per-scan rule's marks, one a frame cell and one past them (scratch, not map state)."""
        if not hasattr(self, "_owner"):
            self._owner = np.zeros(self.frame.size + 1, np.int32)
        return self._owner

    def point_cells(
        self, beams: Beams, ex: np.ndarray, ey: np.ndarray, ray: np.ndarray, cells: np.ndarray, hit: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hit, free, strength) of a point sensor's scan (stereo, depth) from its traversed ``cells``.

        Where a laser's hit is its end cell, a point's is spread as a 2-D Gaussian
        of the sensor's ``sigma`` around the point ([ChavezBendtsen] §3.3: the
        triangulation error as a normal distribution), ``strength`` =
        exp(-d^2 / 2 sigma^2) at each cell centre within 3 sigma (the largest
        over the scan's points); the rays before it are free space ([Moravec88]'s
        stereo reasoning: the volume up to a seen surface is empty).  A sensor with
        ``covariance = "stereo"`` spreads it over the point's triangulation covariance
        plus sigma^2 I (:meth:`stereo_covariance`, :meth:`ellipse_cells`).
        """
        ends = np.unique(ray[hit])
        sensor = self.sensors[int(beams.sensor[0])]
        sigma = np.full(len(ends), float(sensor.sigma))
        if beams.sigma is not None:  # the points' own (a CSV sigma column)
            own = beams.sigma[ends].astype(np.float64)
            sigma = np.where(np.isnan(own), sigma, own)
        if sensor.covariance == "stereo":
            occupied, strength = self.ellipse_cells(
                ex[ends], ey[ends], self.stereo_covariance(sensor, beams, ends, sigma)
            )
        else:
            occupied, strength = self.gaussian_cells(ex[ends], ey[ends], sigma)
        # a point's own cell is never free space, even when its centre lies beyond 3 sigma
        return occupied, np.setdiff1d(cells, np.union1d(occupied, cells[hit])), strength

    def once_per_scan(self, cells: np.ndarray, hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(hit cells, free cells) of one scan's traversed cells, each once, a hit winning.

        No sort of the traversed cells: every pair writes its position into a
        frame-sized scratch array at its cell, the hit cells then write their
        own negative marks, and a pair whose own position (or mark) is there
        afterwards is the one free (or hit) entry of its cell, whichever pair
        won the write.
        """
        owner = self.owner()
        order = np.arange(len(cells), dtype=np.int32)
        hit_cells = cells[hit]  # at most one a beam
        mark = -1 - order[: len(hit_cells)]  # negative: no free pair matches a hit cell's mark
        owner[cells] = order
        owner[hit_cells] = mark
        hits = hit_cells[owner.take(hit_cells) == mark]  # each hit cell once
        return hits, cells.take(np.flatnonzero(owner.take(cells) == order))

    def gaussian_cells(self, px: np.ndarray, py: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unique padded cells within 3 sigma of the points, with the largest exp(-d^2 / 2 sigma^2)."""
        g, f = self.frame.grid, self.frame
        res = g.resolution
        sigma = np.asarray(sigma, np.float64)[:, None]
        k = min(int(np.ceil(3 * float(sigma.max(initial=0.0)) / res)), f.pad - 1)
        off = np.arange(-k, k + 1)
        di, dj = (a.ravel() for a in np.meshgrid(off, off, indexing="ij"))
        ci = np.floor((py - g.origin_y) / res).astype(np.int64)[:, None] + di
        cj = np.floor((px - g.origin_x) / res).astype(np.int64)[:, None] + dj
        d2 = (g.origin_x + (cj + 0.5) * res - px[:, None]) ** 2 + (g.origin_y + (ci + 0.5) * res - py[:, None]) ** 2
        near = d2 <= (3 * sigma) ** 2
        cells = ((ci + f.pad) * f.shape[1] + (cj + f.pad))[near]
        with np.errstate(over="ignore"):  # a sigma so small that sigma^2 underflows: 0, or 1 at d = 0
            strength = np.exp(-(d2 / sigma) / (2 * sigma))[near]
        unique, inverse = np.unique(cells, return_inverse=True)
        best = np.zeros(len(unique))
        np.maximum.at(best, inverse, strength)
        return unique, best

    @staticmethod
    def stereo_covariance(sensor: Sensor, beams: Beams, ends: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """The map-plane covariance (n, 2, 2) of the scan's points ``ends``: the stereo triangulation
        error W ([ChavezBendtsen] eq 4-6, :func:`~certgrid.fusion.stereo.plane_covariance`) of each
        point's range and bearing from the camera, plus ``sigma``^2 I (the error that is not the
        triangulation's: pose, calibration; it also keeps a near point's spread from being narrower
        than a cell)."""
        heading = beams.axis[ends]
        W = stereo.plane_covariance(
            beams.range[ends].astype(np.float64),
            wrap_angle(beams.yaw[ends] - heading),
            heading,
            baseline=sensor.baseline,
            focal_px=sensor.focal_px,
            pixel_sigma=sensor.pixel_sigma,
        )
        W[:, 0, 0] += sigma**2
        W[:, 1, 1] += sigma**2
        return W

    #: :meth:`ellipse_cells` takes the points in batches of about this many (point, cell) pairs: a
    #: far stereo point's window is wide, and a depth camera's cloud holds thousands of points.
    ELLIPSE_PAIRS = 1 << 20

    def ellipse_cells(self, px: np.ndarray, py: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unique padded cells within Mahalanobis distance 3 of the points (covariances ``cov``
        (n, 2, 2), positive definite), with the largest exp(-d^T cov^-1 d / 2)."""
        g, f = self.frame.grid, self.frame
        res = g.resolution
        cov = np.asarray(cov, np.float64)
        reach = 3 * np.sqrt(np.maximum(cov[:, 0, 0], cov[:, 1, 1]).max(initial=0.0))  # the ellipses' boxes
        k = min(int(np.ceil(reach / res)), f.pad - 1)
        off = np.arange(-k, k + 1)
        di, dj = (a.ravel() for a in np.meshgrid(off, off, indexing="ij"))
        inv = np.linalg.inv(cov)
        step = max(1, self.ELLIPSE_PAIRS // len(di))
        cells, strength = [], []
        for a in range(0, len(px), step):
            b = slice(a, a + step)
            ci = np.floor((py[b] - g.origin_y) / res).astype(np.int64)[:, None] + di
            cj = np.floor((px[b] - g.origin_x) / res).astype(np.int64)[:, None] + dj
            dx = g.origin_x + (cj + 0.5) * res - px[b, None]
            dy = g.origin_y + (ci + 0.5) * res - py[b, None]
            q = inv[b, 0, 0, None] * dx * dx + 2 * inv[b, 0, 1, None] * dx * dy + inv[b, 1, 1, None] * dy * dy
            near = q <= 9.0
            cells.append(((ci + f.pad) * f.shape[1] + (cj + f.pad))[near])
            strength.append(np.exp(-0.5 * q[near]))
        unique, inverse = np.unique(np.concatenate(cells or [np.zeros(0, np.int64)]), return_inverse=True)
        best = np.zeros(len(unique))
        np.maximum.at(best, inverse, np.concatenate(strength or [np.zeros(0)]))
        return unique, best

"""Numpy's laser path a batch of scans at a time gives what it gives scan by scan, exactly.

The rays of a batch are walked once (:func:`walk_counts`, :func:`ray_hits`), its scans are reduced
to their once-per-scan cells together (:meth:`Calculus.batch_once_per_scan`), dempster and fuzzy
scatter a whole group of scans at once and bayes looks each scan's log-odds up once a group; each
is compared with the scan-by-scan rule on crafted scans whose cells repeat within and across scans.
"""

from __future__ import annotations

import numpy as np
import pytest

from certgrid.fusion import METHODS, kernel
from certgrid.fusion.calculus import Calculus
from certgrid.fusion.folds import stable_order
from certgrid.fusion.geometry import Frame, Grid, ray_cells, ray_hits, walk_counts
from certgrid.fusion.pipeline import method_params
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor

GRID = Grid(-1.0, -0.5, 0.1, 40, 30)  # x in [-1, 3], y in [-0.5, 2.5]
FRAME = Frame(GRID, 3)
SENSORS = [Sensor(name="front", kind="laser", max_range=4.0)]


def crafted_scans(n_scans: int = 7, seed: int = 0) -> Beams:
    """Laser scans from close origins (their cells repeat across scans), each with two beams along the
    same ray (one hit cell twice), a no-return beam ending where a beam with a return ends (the hit
    wins), beams that leave the grid and a zero-length one."""
    rng = np.random.default_rng(seed)
    parts = []
    for s in range(n_scans):
        x0, y0 = 0.5 + 0.03 * s, 1.0 + 0.02 * s
        yaw = np.r_[np.linspace(-np.pi, np.pi, 24, endpoint=False), 0.3, 0.3, 1.1, 1.1, 2.0]
        rng_m = np.r_[rng.uniform(0.05, 3.5, 24), 1.2, 1.2, 0.8, 0.8, 0.0]
        occupied = np.r_[rng.random(24) < 0.7, True, True, False, True, True]
        n = len(yaw)
        parts.append((np.full(n, float(s)), np.full(n, x0), np.full(n, y0), yaw, rng_m, occupied))
    t, x, y, yaw, r, occ = (np.concatenate(c) for c in zip(*parts))
    return Beams(t, np.zeros(len(t), np.int32), x, y, yaw, r.astype(np.float32), occ)


def ends(beams: Beams) -> tuple[np.ndarray, np.ndarray]:
    return beams.x + beams.range * np.cos(beams.yaw), beams.y + beams.range * np.sin(beams.yaw)


def test_walk_counts_and_ray_hits_are_ray_cells():
    beams = crafted_scans()
    ex, ey = ends(beams)
    with kernel.numpy_only(True):
        ray, cell, last = ray_cells(GRID, beams.x, beams.y, ex, ey, FRAME)
        count, cell2, end_inside = walk_counts(GRID, beams.x, beams.y, ex, ey, FRAME)
        cell3, hit = ray_hits(GRID, beams.x, beams.y, ex, ey, beams.occupied, FRAME)
    assert np.array_equal(np.repeat(np.arange(len(beams)), count), ray)
    assert np.array_equal(cell2, cell) and np.array_equal(cell3, cell) and cell.dtype == np.int64
    assert np.array_equal(hit, np.flatnonzero(last & beams.occupied[ray]))
    walked = count > 0
    assert np.array_equal(last[np.cumsum(count)[walked] - 1], end_inside[walked])
    assert (~end_inside).any() and hit.size < walked.sum()  # some ends outside, some without a return


def test_batch_once_per_scan_is_once_per_scan_scan_by_scan():
    beams = crafted_scans()
    ex, ey = ends(beams)
    calc = Calculus(FRAME, SENSORS, [{}])
    bounds = np.r_[np.flatnonzero(np.r_[True, beams.time[1:] != beams.time[:-1]]), len(beams)]
    with kernel.numpy_only(True):
        ray, cell, last = ray_cells(GRID, beams.x, beams.y, ex, ey, FRAME)
        count, _, end_inside = walk_counts(GRID, beams.x, beams.y, ex, ey, FRAME)
    hit = last & beams.occupied[ray]
    pairs = np.searchsorted(ray, bounds)
    got_hit, hoff, got_free, foff = calc.batch_once_per_scan(count, cell, end_inside, beams.occupied, bounds)
    assert len(hoff) == len(foff) == len(bounds)
    repeats = 0
    for k in range(len(bounds) - 1):
        lo, hi = pairs[k], pairs[k + 1]
        want_hit, want_free = calc.once_per_scan(cell[lo:hi], hit[lo:hi])
        assert np.array_equal(got_hit[hoff[k] : hoff[k + 1]], want_hit), k
        assert np.array_equal(got_free[foff[k] : foff[k + 1]], want_free), k
        repeats += (hi - lo) - len(want_hit) - len(want_free)
        assert len(np.unique(np.r_[want_hit, want_free])) == len(want_hit) + len(want_free)
    assert repeats > 0  # cells repeat within scans: the rule had something to do
    assert len(np.intersect1d(got_free[foff[0] : foff[1]], got_free[foff[1] : foff[2]])) > 0  # and across them


@pytest.mark.parametrize("top", [0, 1000, 65535, 65536, 2**32 + 5, 2**40])
def test_stable_order_is_a_stable_argsort(top):
    rng = np.random.default_rng(top % 97)
    key = rng.integers(0, top + 1, 5000) if top else np.zeros(5000, np.int64)
    key[::7] = key[0]  # ties keep their order
    assert np.array_equal(stable_order(key), np.argsort(key, kind="stable"))


@pytest.mark.parametrize(
    "method, given",
    [("bayes", {}), ("dempster", {}), ("fuzzy", {}), ("dempster", {"k_o": 0.0}), ("fuzzy", {"k_e": 0.0})],
)
@pytest.mark.parametrize("decay", [False, True])
def test_groups_of_scans_give_the_scan_by_scan_map(method, given, decay):
    """The calculus's own add_rays (groups of scans) against the base's scan-by-scan add_scan; a
    mass of 0 (k_o or k_e) gives its cells no evidence and no count."""
    beams = crafted_scans(12)
    weight = np.exp(-0.3 * (beams.time[-1] - beams.time)) if decay else None
    cls = METHODS[method]
    params = method_params(cls, SENSORS, given, "test")
    maps = []
    with kernel.numpy_only(True):
        for add_rays in (cls.add_rays, Calculus.add_rays):
            calc = cls(FRAME, SENSORS, params)
            calc.RAY_PAIRS = 3000  # several groups of several scans
            sizes = [len(g.sensor) for g in calc.scan_groups(beams)]
            assert len(sizes) > 1 and max(sizes) > 1 and sum(sizes) == 12
            add_rays(calc, beams, weight)
            maps.append((calc.result(), calc.cell_updates, calc.footprint_cells))
    (a, ua, fa), (b, ub, fb) = maps
    assert (ua, fa) == (ub, fb) and ua > 0 and (fa < ua) == bool(given)
    for k in a.layers:
        assert np.array_equal(a.layers[k], b.layers[k], equal_nan=True), k
    assert np.array_equal(a.occupancy, b.occupancy) and np.array_equal(a.observed, b.observed)

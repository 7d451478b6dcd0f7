"""Numpy's laser path gives the compiled kernel's cells and maps, exactly, on the cases it could get wrong.

Numpy walks a batch of rays into two slots a column (:func:`walk_slots`: a column's entry cell, then
its row change's or the entry again; a segment's end place empty), reads the once-per-scan rule on
those slots (:meth:`Calculus.slot_marks`) and sets the walks up a window of rays at a time
(:data:`Calculus.SETUP_RAYS`), the windows and batches cutting scans anywhere.  Each is compared
with the compiled kernel (``kernel.scans``, the maps of ``integrate``) on rays from and to grid
corners, along grid lines (every slot pair one cell), through another beam's hit cell, leaving the
grid, of zero length, and on scans of two sensors split over batches and windows.
"""

from __future__ import annotations

import numpy as np
import pytest

from certgrid.fusion import METHODS, kernel
from certgrid.fusion.calculus import Calculus
from certgrid.fusion.geometry import COUNTING_CACHE, Frame, Grid, counting, walk_setup, walk_slots
from certgrid.fusion.pipeline import method_params
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor

needs_compiled = pytest.mark.skipif(not kernel.available(), reason="the compiled kernel is not built here")

GRID = Grid(-1.0, -0.5, 0.25, 12, 8)  # x in [-1, 2], y in [-0.5, 1.5]
FRAME = Frame(GRID, 3)
SENSORS = [Sensor(name="front", kind="laser", max_range=4.0), Sensor(name="back", kind="laser", max_range=4.0)]
C = [-1.0 + 0.25 * k for k in range(13)]  # the grid lines in x
R = [-0.5 + 0.25 * k for k in range(9)]  # in y


def corner_scans() -> tuple[np.ndarray, ...]:
    """``(x0, y0, x1, y1, occupied, bounds)`` of four scans of segments given by their end points:
    from a grid corner to corners (diagonals, along grid lines), one beam's end cell passed through
    by beams before and after it in the scan (the hit wins), two beams to one end, a no-return
    beam ending in a hit cell, beams leaving the grid and one of zero length."""
    scans = [
        # from the corner (C[4], R[4]): diagonals through corners, along both grid lines, both ways
        [(C[8], R[8], 1), (C[0], R[0], 1), (C[8], R[4], 1), (C[4], R[8], 0), (C[0], R[4], 1), (C[4], R[0], 1)],
        # a beam ends in cell (row 4, col 6); the beams before and after it pass through that cell
        [(C[9], R[4] + 0.1, 1), (C[6] + 0.1, R[4] + 0.1, 1), (C[9], R[4] + 0.12, 1), (C[6] + 0.1, R[4] + 0.1, 1)],
        # a no-return beam to a hit cell, beams out of the grid, a zero-length one on a corner
        [(C[7] + 0.05, R[6], 1), (C[7] + 0.05, R[6], 0), (5.0, 0.3, 1), (C[4], -3.0, 0), (C[4], R[4], 1)],
        # a scan like the first, again: its cells repeat across scans of the batch
        [(C[8], R[8], 1), (C[8], R[4], 0), (C[4] + 0.01, R[8], 1)],
    ]
    x1, y1, occ = (
        np.array([b[i] for s in scans for b in s], dtype) for i, dtype in ((0, float), (1, float), (2, bool))
    )
    x0, y0 = np.full(len(x1), C[4]), np.full(len(x1), R[4])
    return x0, y0, x1, y1, occ, np.r_[0, np.cumsum([len(s) for s in scans])]


def numpy_slots(calc, x0, y0, x1, y1, occ, bounds):
    walks = walk_setup(GRID, x0, y0, x1, y1, FRAME)
    return (*walk_slots(walks, FRAME.size), walks.end_inside, occ, bounds)


@needs_compiled
def test_slots_keep_the_kernel_s_cells_in_its_order():
    calc = Calculus(FRAME, SENSORS, [{}, {}])
    x0, y0, x1, y1, occ, bounds = corner_scans()
    want = kernel.scans(FRAME, calc.stamps(), x0, y0, x1, y1, occ, bounds)
    args = numpy_slots(calc, x0, y0, x1, y1, occ, bounds)
    got = calc.slots_once_per_scan(*args)
    for name, a, b in zip(("hit", "hit_starts", "free", "free_starts"), got, want):
        assert a.dtype == b.dtype == np.int64 and np.array_equal(a, b), name
    hit, hoff, free, foff = want
    each = list(calc.slots_each_scan(*args))
    assert len(each) == len(bounds) - 1
    for s, (h, f) in enumerate(each):
        assert np.array_equal(h, hit[hoff[s] : hoff[s + 1]]) and np.array_equal(f, free[foff[s] : foff[s + 1]]), s
    slots = args[0]
    assert (slots == FRAME.size).any() and FRAME.size not in free  # the empty slots' cell is never kept
    # what the cases are there for: the axis-parallel rays hold cells twice (no row change) ...
    assert len(slots) - (slots == FRAME.size).sum() > len(free) + len(hit)
    # ... and scan 1's hit cell, passed through before and after, is its hit, not free
    h1, f1 = hit[hoff[1] : hoff[2]], free[foff[1] : foff[2]]
    row, col = GRID.cell_of(C[6] + 0.1, R[4] + 0.1)
    end = (row + FRAME.pad) * FRAME.shape[1] + col + FRAME.pad
    assert end in h1 and end not in f1 and len(h1) == 2  # two beams to each end: one hit cell each
    assert len(np.unique(f1)) == len(f1)


def two_sensor_scans(n_scans: int = 9, seed: int = 3) -> Beams:
    """Scans of two sensors, their readings interleaved at shared time stamps (a scan a sensor at each),
    beams from a grid corner ending on grid lines or anywhere, some without a return."""
    rng = np.random.default_rng(seed)
    parts = []
    for s in range(n_scans):
        for sensor in (0, 1):
            n = 9 + 4 * sensor
            x0, y0 = (C[4], R[4]) if s % 2 else (C[3] + 0.13 * sensor, R[5] + 0.02 * s)
            yaw = np.r_[0.0, np.pi, np.pi / 2, rng.uniform(-np.pi, np.pi, n - 3)]
            r = np.r_[0.75, 0.5, 0.5, rng.uniform(0.0, 2.5, n - 3)].astype(np.float32)  # 0.75, 0.5: corners
            occupied = rng.random(n) < 0.75
            parts.append((np.full(n, float(s)), np.full(n, sensor), np.full(n, x0), np.full(n, y0), yaw, r, occupied))
    t, sensor, x, y, yaw, r, occ = (np.concatenate(c) for c in zip(*parts))
    return Beams(t, sensor.astype(np.int32), x, y, yaw, r, occ)


def integrated(method: str, beams: Beams, numpy_path: bool, weight=None, ray_pairs=None, setup_rays=None):
    cls = METHODS[method]
    params = [method_params(cls, [s], {}, "test")[0] for s in SENSORS]
    params[1] = {**params[1], **({"p_hit": 0.8} if method == "bayes" else {"k_o": 0.6, "k_e": 0.3})}
    calc = cls(FRAME, SENSORS, params)
    if ray_pairs:
        calc.RAY_PAIRS = ray_pairs
    if setup_rays:
        calc.SETUP_RAYS = setup_rays
    with kernel.numpy_only(numpy_path):
        calc.add_rays(beams, weight)
    return calc


@needs_compiled
@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
@pytest.mark.parametrize("decay", [False, True])
@pytest.mark.parametrize("ray_pairs, setup_rays", [(None, None), (60, 7), (400, 25)])
def test_numpy_maps_are_the_kernel_s_over_any_batches_and_windows(method, decay, ray_pairs, setup_rays):
    """Batches of a scan or two and set-up windows shorter than a scan, cutting scans and batches
    anywhere: the same map and counts as the compiled kernel's, value for value."""
    beams = two_sensor_scans()
    weight = np.exp(-0.2 * (beams.time[-1] - beams.time)) if decay else None
    want = integrated(method, beams, False, weight)
    got = integrated(method, beams, True, weight, ray_pairs, setup_rays)
    assert (got.cell_updates, got.footprint_cells) == (want.cell_updates, want.footprint_cells) > (0, 0)
    a, b = got.result(), want.result()
    for k in a.layers:
        assert np.array_equal(a.layers[k], b.layers[k], equal_nan=True), k
    assert np.array_equal(a.occupancy, b.occupancy, equal_nan=True) and np.array_equal(a.observed, b.observed)
    if ray_pairs:
        with kernel.numpy_only(True):
            assert len(list(got.ray_batches(beams, weight))) >= 4  # the scans cut into several batches


def test_group_terms_are_one_value_where_every_scan_s_is_the_same():
    """dempster adds one term for all of a group's free cells when its scans share the value (one
    sensor, no decay), an array a cell when they do not; the sums are the same either way."""
    beams = two_sensor_scans()
    one = beams.take(beams.sensor == 0)
    calc = integrated("dempster", one, True)
    k_o = np.array([p["k_o"] for p in calc.params])
    k_e = np.array([p["k_e"] for p in calc.params])
    with kernel.numpy_only(True):
        groups = list(calc.scan_groups(one))
        _, l_hit, _, l_free = calc.group_terms(groups[0], k_o, k_e)
        assert np.ndim(l_hit) == np.ndim(l_free) == 0 and l_free == np.log1p(-k_e[0])
        both = list(calc.scan_groups(beams))
        _, _, free, l_free = calc.group_terms(both[0], k_o, k_e)
        assert np.ndim(l_free) == 1 and len(l_free) == len(free) and len(np.unique(l_free)) == 2
    # the one-value sums against adding each cell's term in turn, scan by scan
    q_o = np.zeros(FRAME.size)
    with kernel.numpy_only(True):
        for s, _hit, free, _strength, _w in calc.scan_updates(one):
            for c in free.tolist():
                q_o[c] += np.log1p(-k_e[s])
    assert np.array_equal(calc.q_o, q_o)


def test_counting_is_a_cached_read_only_count():
    a = counting(10)
    assert a.dtype == np.int32 and a.tolist() == list(range(10)) and not a.flags.writeable
    b = counting(5000)
    assert np.array_equal(b, np.arange(5000)) and counting(3).base is counting(7).base
    c = counting(4, np.int64)
    assert c.dtype == np.int64 and c.flags.writeable and c.tolist() == [0, 1, 2, 3]
    long = counting(COUNTING_CACHE + 3)  # past the cache: made anew, the cache not grown
    assert long[-1] == COUNTING_CACHE + 2 and long.flags.writeable and len(counting(5).base) <= COUNTING_CACHE

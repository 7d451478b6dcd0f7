"""The fused compiled cone update: a heading class's blocks in tiles (kernel.cone_log_odds, kernel.cone_sums)
give the numpy path's sums, float for float.

Readings share one heading class, so a class holds blocks of many tiles and a ragged last tile; a tile
small enough to cut rows is tried too.  Every calculus with the fused path (bayes, dempster, fuzzy), with
decay weights, with a part's clamp bounds (bayes) and with P clipped (bayes); numpy's ``arctan2`` and the
polynomial arctangents (the lobe's and, for a wide lobe, the general one).
"""

from __future__ import annotations

import math
from contextlib import nullcontext

import numpy as np
import pytest

from certgrid.fusion import METHODS, geometry, kernel
from certgrid.fusion.calculus import composable_parts
from certgrid.fusion.geometry import Frame, Grid, cone_classes
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor

pytestmark = pytest.mark.skipif(not kernel.available(), reason="the compiled kernel is not built here")


def readings(n: int = 900, seed: int = 7) -> Beams:
    """Sonar readings from random poses in a 4 m box, all heading about +x (one heading class)."""
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0.5, 3.5, n), rng.uniform(0.5, 3.5, n)
    yaw = rng.uniform(0.001, 0.09, n)  # inside the class [0, 5.625 deg)
    r = rng.uniform(0.2, 3.1, n).astype(np.float32)
    return Beams(np.arange(n, dtype=np.float64), np.zeros(n, np.int32), x, y, yaw, r, rng.random(n) > 0.15)


def make(method: str, half_deg: float, **given):
    from certgrid.fusion.pipeline import method_params

    sensor = Sensor("s0", kind="sonar", half_angle=math.radians(half_deg), min_range=0.0, max_range=3.0)
    params = method_params(METHODS[method], [sensor], given, "test")
    frame = Frame.for_reach(Grid.covering(0, 0, 4, 4, 0.1), 3.3)
    return METHODS[method](frame, [sensor], params)


def sums(calc) -> dict[str, np.ndarray]:
    return {k: v for k, v in vars(calc).items() if isinstance(v, np.ndarray) and v.dtype == np.float64}


def build(method, beams, weight, numpy_path, half_deg=12.5, composing=False, **given):
    with composable_parts() if composing else nullcontext():
        calc = make(method, half_deg, **given)
    with kernel.numpy_only(numpy_path):
        calc.add_cones(beams, weight)
    return calc


def assert_same(a, b) -> None:
    sa, sb = sums(a), sums(b)
    assert sa.keys() == sb.keys() and sa
    for k in sa:
        differ = sa[k].view(np.uint64) != sb[k].view(np.uint64)
        assert not differ.any(), f"{k}: {int(differ.sum())} cells differ"
        assert np.count_nonzero(sa[k]) > 100, k  # the readings did reach the sums
    assert (a.cell_updates, a.footprint_cells) == (b.cell_updates, b.footprint_cells)


def test_readings_make_blocks_of_many_tiles_and_a_ragged_tail():
    beams, calc = readings(), make("bayes", 12.5)
    reach = calc.cone_reach(calc.sensors[0], calc.params[0], beams)
    classes = list(cone_classes(calc.frame, beams.x, beams.y, beams.yaw, reach, math.radians(12.5)))
    assert len(classes) == 1
    (cls,) = classes
    assert max((hi - lo) * m for lo, hi, m in cls.blocks) > 2 * kernel.TILE_PAIRS
    assert len(cls.blocks) > 3 and cls.pairs > 8 * kernel.TILE_PAIRS
    assert cls.pairs % kernel.TILE_PAIRS != 0 and cls.pairs % 777 != 0


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
@pytest.mark.parametrize("simd", [True, False], ids=["simd", "portable"])
@pytest.mark.parametrize("tile", [777, kernel.TILE_PAIRS])
@pytest.mark.parametrize("weighted", [False, True], ids=["plain", "weighted"])
@pytest.mark.parametrize(
    "arctan,half_deg", [("numpy", 12.5), ("polynomial", 12.5), ("polynomial", 22.0), ("polynomial", 35.0)]
)
def test_tiles_give_the_numpy_path_s_sums(monkeypatch, method, simd, tile, weighted, arctan, half_deg):
    """Tiles of 777 pairs cut rows (templates of a few hundred cells) and blocks; 12.5 and 22 deg take
    cone_arctan_f32's two limits, 35 deg the general arctan2_f32 (called from C on each tile); the
    AVX-512 loops (where the CPU has them) and the portable ones."""
    monkeypatch.setattr(geometry, "ARCTAN", arctan)
    monkeypatch.setattr(kernel, "SIMD", simd)
    monkeypatch.setattr(kernel, "TILE_PAIRS", tile)
    calls = []
    cones = kernel._raykernel.cones
    monkeypatch.setattr(kernel, "_raykernel", _Spy(kernel._raykernel, lambda *a: calls.append(a[1]) or cones(*a)))
    beams = readings()
    w = np.exp(-0.05 * (beams.time[-1] - beams.time)) if weighted else None
    ref = build(method, beams, w, True, half_deg)
    got = build(method, beams, w, False, half_deg)
    assert calls and set(calls) == {0 if arctan == "numpy" else 1 if half_deg < 30 else 2}
    assert_same(ref, got)


@pytest.mark.parametrize("simd", [True, False], ids=["simd", "portable"])
@pytest.mark.parametrize("tile", [777, kernel.TILE_PAIRS])
@pytest.mark.parametrize("weighted", [False, True], ids=["plain", "weighted"])
@pytest.mark.parametrize("given", [{}, {"p_o": 0.9999999}], ids=["inside", "clipped"])
def test_bayes_tiles_with_a_part_s_bounds(monkeypatch, simd, tile, weighted, given):
    """A part of a log: its clamp bounds gain the same values; P clipped to [1e-6, 1 - 1e-6] too."""
    monkeypatch.setattr(kernel, "TILE_PAIRS", tile)
    monkeypatch.setattr(kernel, "SIMD", simd)
    beams = readings(seed=11)
    w = np.exp(-0.05 * (beams.time[-1] - beams.time)) if weighted else None
    ref = build("bayes", beams, w, True, composing=True, **given)
    got = build("bayes", beams, w, False, composing=True, **given)
    assert {"low", "high"} <= sums(got).keys()
    assert_same(ref, got)


@pytest.mark.parametrize("simd", [True, False], ids=["simd", "portable"])
def test_bayes_adds_every_pair_where_a_sum_holds_minus_zero(monkeypatch, simd):
    """The +0.0 a pair outside the lobe adds turns a -0.0 into +0.0, as np.add.at does: where the log-odds
    hold a -0.0 the compiled path adds every pair (elsewhere it leaves those adds out)."""
    monkeypatch.setattr(kernel, "SIMD", simd)
    beams, out = readings(seed=5), []
    for numpy_path in (True, False):
        calc = make("bayes", 12.5)
        calc.acc[:] = -0.0
        assert kernel.negative_zero(calc.acc)
        with kernel.numpy_only(numpy_path):
            calc.add_cones(beams)
        out.append(calc)
    ref, got = out
    zero = ref.acc[ref.acc == 0]
    assert np.signbit(zero).any() and not np.signbit(zero).all()  # some cells untouched, some touched by a 0
    assert_same(ref, got)


def test_negative_zero():
    a = np.zeros(1000)
    assert not kernel.negative_zero(a, a.copy())
    a[999] = -0.0
    assert kernel.negative_zero(np.ones(3), a) and not kernel.negative_zero(np.abs(a))


class _Spy:
    """The compiled module with its ``cones`` replaced."""

    def __init__(self, module, cones):
        self._module, self.cones = module, cones

    def __getattr__(self, name):
        return getattr(self._module, name)

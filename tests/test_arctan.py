"""The polynomial arctangents the sonar footprints use where numpy has no vectorised float32 arctan2.

``arctan2_f32`` is a quadrant-correct arctan2; ``cone_arctan_f32`` resolves angles within atan(1/2)
of a heading class's axis, which is all a lobe cut at a smaller half angle reads.  Both are checked
against float64's arctan2, and maps built with them against maps built with numpy's arctan2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import CORRIDOR

from certgrid.fusion import geometry
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.geometry import (
    Frame,
    Grid,
    arctan2_f32,
    cone_arctan_covers,
    cone_arctan_f32,
    cone_arctan_limit,
    cone_blocks,
)

F32 = np.float32


@pytest.fixture
def arctan():
    """Run the block with geometry.ARCTAN set to the given value."""
    before = geometry.ARCTAN

    def set_to(value: str) -> None:
        geometry.ARCTAN = value

    yield set_to
    geometry.ARCTAN = before


def test_arctan2_f32_is_arctan2_in_every_quadrant():
    rng = np.random.default_rng(0)
    y, x = rng.normal(0, 1, (2, 200_000)).astype(F32)
    got = arctan2_f32(y, x)
    assert got.dtype == F32
    assert np.abs(got - np.arctan2(y.astype(np.float64), x.astype(np.float64))).max() < 3.5e-7  # about 1 ulp of pi
    # the axes, the diagonals and the origin, as np.arctan2 gives them
    y = np.array([0, 0, -0.0, 1, -1, 0, 1, 3, -3, 2], F32)
    x = np.array([0, -1, -1, 0, 0, 1, 1, -3, -3, 0.5], F32)
    want = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert np.allclose(arctan2_f32(y, x), want, rtol=0, atol=3e-7)
    assert np.signbit(arctan2_f32(y, x)).tolist() == np.signbit(want).tolist()


@pytest.mark.parametrize("limit", [0.36, 0.5])
def test_cone_arctan_is_exact_within_its_limit_and_large_outside(limit):
    rng = np.random.default_rng(1)
    angle = rng.uniform(-math.pi, math.pi, 200_000)
    radius = rng.uniform(0.05, 5.0, angle.size)
    x, y = (radius * np.cos(angle)).astype(F32), (radius * np.sin(angle)).astype(F32)
    true = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    got = cone_arctan_f32(y, x, F32(limit))
    near = np.abs(true) <= math.atan(limit)
    assert np.abs(got[near] - true[near]).max() < 1.5e-7  # [Ivanjko09] eq 1 reads theta there
    # beyond the limit (behind the sensor too): at least the limit, with y's sign
    assert (np.abs(got[~near]) >= math.atan(limit) - 1e-6).all()
    assert (np.sign(got[~near & (y != 0)]) == np.sign(y[~near & (y != 0)])).all()
    assert cone_arctan_f32(np.zeros(1, F32), np.zeros(1, F32))[0] == 0  # the origin, as arctan2(0, 0)


def test_cone_arctan_covers_sonar_lobes_only():
    assert cone_arctan_limit(math.radians(15)) == F32(0.36)  # 15 + 2.8 deg of heading class < 19.8
    assert cone_arctan_limit(math.radians(22)) == F32(0.5)
    assert cone_arctan_covers(math.radians(22)) and not cone_arctan_covers(math.radians(25))


@pytest.mark.parametrize("half_deg", [15.0, 20.0, 30.0])
def test_cone_blocks_angles_agree_with_numpy_s_inside_the_lobe(arctan, half_deg):
    """The footprint angles with the polynomial are
    numpy's arctan2 where a lobe reads them, and beyond the half angle where it does not (the cone
    polynomials at 15 and 20 deg, the full one at 30)."""
    frame = Frame(Grid(0.0, 0.0, 0.1, 60, 40), 30)
    rng = np.random.default_rng(2)
    n = 200
    sx, sy, yaw = rng.uniform(1, 5, n), rng.uniform(1, 3, n), rng.uniform(-4, 4, n)
    reach = rng.uniform(0.5, 3.0, n)
    half = math.radians(half_deg)
    blocks = {}
    for value in ("numpy", "polynomial"):
        arctan(value)
        blocks[value] = list(cone_blocks(frame, sx, sy, yaw, reach, half))
    assert len(blocks["numpy"]) == len(blocks["polynomial"])
    for a, b in zip(blocks["numpy"], blocks["polynomial"]):
        assert np.array_equal(a.reading, b.reading) and np.array_equal(a.rho, b.rho)
        inside = np.abs(a.theta) <= half
        assert np.abs(a.theta[inside] - b.theta[inside]).max() < 4e-7
        assert (np.abs(b.theta[~inside]) > half - 4e-7).all()


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy", "moravec", "muriel"])
def test_maps_with_the_polynomial_are_numpy_s_to_float32_rounding(arctan, method):
    maps = {}
    for value in ("numpy", "polynomial"):
        arctan(value)
        maps[value] = build_log(str(CORRIDOR), BuildOptions(method=method))
    a, b = maps["numpy"], maps["polynomial"]
    assert np.array_equal(a.observed, b.observed)
    assert np.nanmax(np.abs(a.occupancy.astype(np.float64) - b.occupancy)) < 1e-4
    assert not np.array_equal(a.occupancy, b.occupancy) or method in ("moravec", "muriel")


def test_auto_takes_numpy_s_where_it_is_vectorised(arctan):
    arctan("auto")
    assert geometry.use_polynomial_arctan() is (not geometry.numpy_arctan2_vectorised())
    arctan("polynomial")
    assert geometry.use_polynomial_arctan()
    arctan("numpy")
    assert not geometry.use_polynomial_arctan()

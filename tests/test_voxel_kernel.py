"""The compiled voxel kernel and the numpy path give the same voxel maps, voxel for voxel (exact).

Random rays (many of them ending on voxel faces, edges and corners, where the traversal's ties
are decided), no-returns, several scans, several sensors with their own parameters and chunks
that cut scans, built both ways in one process (``kernel.numpy_only``) for every 3-D calculus.
"""

from __future__ import annotations

import numpy as np
import pytest

from certgrid.fusion import kernel, voxels
from certgrid.fusion.types import Rays3D
from certgrid.fusion.voxels import integrate_rays, voxel_walk
from certgrid.readers.base import InputError

pytestmark = pytest.mark.skipif(voxels._voxelkernel is None, reason="the compiled voxel kernel is not built here")


def random_rays(seed: int, n: int = 6000, scans: int = 12, res: float = 0.1) -> Rays3D:
    rng = np.random.default_rng(seed)
    scan = np.sort(rng.integers(0, scans, n))
    origin = rng.normal(0, 1.0, (scans, 3))[scan]
    end = origin + rng.normal(0, 1.5, (n, 3))
    snap = rng.random(n) < 0.3  # on the lattice's planes, edges and corners
    end[snap] = np.round(end[snap] / res) * res
    origin[::5] = np.round(origin[::5] / res) * res
    end[::11] = origin[::11] + [3 * res, 3 * res, 3 * res]  # exact diagonals through corners
    return Rays3D(np.zeros(n), (scan % 2).astype(np.int32), scan.astype(np.int64), origin, end, rng.random(n) < 0.85)


def test_walks_are_identical():
    r = random_rays(1)
    ray, index, last = voxel_walk(r.origin, r.end, 0.1)
    rb, ib, lb = voxels._voxelkernel.walk(len(r), r.origin, r.end, 0.1)
    assert np.array_equal(ray, np.frombuffer(rb, np.int64))
    assert np.array_equal(index.ravel(), np.frombuffer(ib, np.int64))
    assert np.array_equal(last, np.frombuffer(lb, np.uint8).astype(bool))


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_maps_are_identical_both_ways(method):
    r = random_rays(2)
    chunks = [r.take(slice(a, a + 1700)) for a in range(0, len(r), 1700)]  # chunks cut scans
    params = [{}, {"p_hit": 0.8, "p_miss": 0.3}] if method == "bayes" else [{}, {"k_o": 0.6, "k_e": 0.1}]
    maps = {}
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            maps[numpy_path] = integrate_rays(chunks, method, params, resolution=0.1)
    a, b = maps[True], maps[False]
    assert a.info["kernel"] == "numpy" and b.info["kernel"] == "compiled"
    assert len(a.index) > 1000
    assert np.array_equal(a.index, b.index) and np.array_equal(a.occupancy, b.occupancy)
    assert a.layers.keys() == b.layers.keys()
    for name in a.layers:
        assert np.array_equal(a.layers[name], b.layers[name]), name
    assert a.allocated == b.allocated and a.info["counts"] == b.info["counts"]


def test_the_environment_turns_the_kernel_off(monkeypatch):
    r = random_rays(3, n=200)
    assert integrate_rays([r], resolution=0.1).info["kernel"] == "compiled"
    monkeypatch.setenv(kernel.ENV, "1")
    assert integrate_rays([r], resolution=0.1).info["kernel"] == "numpy"


def test_max_cells_both_ways():
    r = random_rays(4, n=500)
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path), pytest.raises(InputError, match="max_cells"):
            integrate_rays([r], resolution=0.1, max_cells=10 * 512)

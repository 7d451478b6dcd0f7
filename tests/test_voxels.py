"""Voxel grids: the exact 3-D traversal, the once-per-scan rule and the per-scan updates, by hand.

Hand-computed values: OctoMap's defaults (logit(0.7) = 0.8473, logit(0.4) = -0.4055, clamped to
[logit(0.1192), logit(0.971)] = [-2.0000, 3.5110] after each scan), [Ivanjko09] eq 15-16
(Dempster's rule on {O, E}) and eq 23-25 (algebraic sums, the conservative safe set).  The
traversal cases use a 1 m lattice, so every coordinate is exact in binary.
"""

from __future__ import annotations

import numpy as np
import pytest

from certgrid.fusion import kernel, voxels
from certgrid.fusion.types import Rays3D
from certgrid.fusion.voxels import integrate_rays, voxel_walk
from certgrid.readers.base import InputError

L_HIT, L_MISS, L_LO, L_HI = 0.8472977876663208, -0.40546518564224243, -2.000027894973755, 3.511031150817871


@pytest.fixture(params=["numpy", "compiled"])
def way(request):
    """Each test runs on the numpy path and, where built, on the compiled kernel."""
    if request.param == "compiled" and voxels._voxelkernel is None:
        pytest.skip("the compiled voxel kernel is not built here")
    with kernel.numpy_only(request.param == "numpy"):
        yield request.param


def rays(origins, ends, hit=None, scan=None, sensor=None) -> Rays3D:
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    e = np.asarray(ends, np.float64).reshape(-1, 3)
    if len(o) == 1 and len(e) > 1:
        o = np.repeat(o, len(e), axis=0)
    n = len(e)
    return Rays3D(
        np.zeros(n),
        np.zeros(n, np.int32) if sensor is None else np.asarray(sensor, np.int32),
        np.zeros(n, np.int64) if scan is None else np.asarray(scan, np.int64),
        o,
        e,
        np.ones(n, bool) if hit is None else np.asarray(hit, bool),
    )


def voxel_values(vmap, layer="log_odds") -> dict:
    return {tuple(i): v for i, v in zip(vmap.index.tolist(), vmap.layers[layer].tolist())}


# -- traversal -----------------------------------------------------------------------------------
def walked(o, e, res=1.0):
    ray, index, last = voxel_walk(np.array([o], float), np.array([e], float), res)
    return [tuple(v) for v in index.tolist()], last.tolist()


def test_a_ray_along_an_axis_visits_each_voxel_once_and_ends_in_the_end_voxel():
    cells, last = walked((0.5, 0.5, 0.5), (3.5, 0.5, 0.5))
    assert cells == [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)]
    assert last == [False, False, False, True]
    cells, _ = walked((0.5, 0.5, -0.5), (0.5, 0.5, -3.25))  # down z, below the origin
    assert cells == [(0, 0, -1), (0, 0, -2), (0, 0, -3), (0, 0, -4)]


def test_a_ray_starting_on_a_voxel_face_leaves_the_voxel_it_starts_in():
    cells, _ = walked((2.0, 0.5, 0.5), (0.5, 0.5, 0.5))  # floor(2.0) = 2, then 1, then 0
    assert cells == [(2, 0, 0), (1, 0, 0), (0, 0, 0)]


def test_a_diagonal_through_an_edge_steps_y_before_x_and_through_a_corner_z_y_x():
    cells, _ = walked((0.5, 0.5, 0.5), (2.5, 2.5, 0.5))  # through the edges at (1, 1) and (2, 2)
    assert cells == [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 2, 0), (2, 2, 0)]
    cells, _ = walked((0.5, 0.5, 0.5), (1.5, 1.5, 1.5))  # through the corner (1, 1, 1)
    assert cells == [(0, 0, 0), (0, 0, 1), (0, 1, 1), (1, 1, 1)]


def test_a_general_ray_hand_computed():
    # (0.2, 0.1, 0) -> (2.2, 1.1, 0): x planes 1, 2 at t = 0.4, 0.9; y plane 1 at t = 0.9 (a tie: y first)
    cells, _ = walked((0.2, 0.1, 0.0), (2.2, 1.1, 0.0), res=1.0)
    assert cells == [(0, 0, 0), (1, 0, 0), (1, 1, 0), (2, 1, 0)]


def test_random_walks_are_connected_and_exactly_manhattan_long():
    rng = np.random.default_rng(3)
    o = rng.normal(0, 3, (300, 3))
    e = o + rng.normal(0, 4, (300, 3))
    ray, index, last = voxel_walk(o, e, 0.3)
    k0, k1 = np.floor(o / 0.3).astype(int), np.floor(e / 0.3).astype(int)
    assert np.array_equal(np.bincount(ray, minlength=300), np.abs(k1 - k0).sum(axis=1) + 1)
    same = ray[1:] == ray[:-1]
    assert (np.abs(np.diff(index, axis=0))[same].sum(axis=1) == 1).all()  # one unit step at a time
    assert np.array_equal(index[last], k1) and np.array_equal(index[np.r_[True, ~same]], k0)


# -- once per scan, a hit wins -------------------------------------------------------------------
def test_each_voxel_once_per_scan_and_a_hit_wins(way):
    # three rays of one scan from (0.5, 0.5, 0.5): two pass voxel (1, 0, 0), one ends there
    r = rays((0.5, 0.5, 0.5), [(3.5, 0.5, 0.5), (2.5, 0.5, 0.5), (1.5, 0.5, 0.5)])
    v = voxel_values(integrate_rays([r], resolution=1.0))
    assert v == pytest.approx({(0, 0, 0): L_MISS, (1, 0, 0): L_HIT, (2, 0, 0): L_HIT, (3, 0, 0): L_HIT})
    # as two scans: (1, 0, 0) passed and then hit; (2, 0, 0) hit then... hit
    two = rays((0.5, 0.5, 0.5), [(3.5, 0.5, 0.5), (1.5, 0.5, 0.5)], scan=[0, 1])
    v = voxel_values(integrate_rays([two], resolution=1.0))
    assert v[(0, 0, 0)] == pytest.approx(2 * L_MISS)
    assert v[(1, 0, 0)] == pytest.approx(L_MISS + L_HIT)
    assert v[(3, 0, 0)] == pytest.approx(L_HIT)


def test_a_no_return_clears_out_to_its_end_and_marks_nothing(way):
    r = rays((0.5, 0.5, 0.5), [(2.5, 0.5, 0.5)], hit=[False])
    assert voxel_values(integrate_rays([r], resolution=1.0)) == pytest.approx(
        {(0, 0, 0): L_MISS, (1, 0, 0): L_MISS, (2, 0, 0): L_MISS}
    )


def test_a_ray_inside_one_voxel_is_its_hit_only(way):
    r = rays((0.2, 0.2, 0.2), [(0.7, 0.7, 0.7)])
    assert voxel_values(integrate_rays([r], resolution=1.0)) == pytest.approx({(0, 0, 0): L_HIT})


# -- bayes: OctoMap's clamped log-odds -----------------------------------------------------------
def test_log_odds_after_one_and_two_scans_and_the_clamp(way):
    hit = rays((0.5, 0.5, 0.5), [(1.5, 0.5, 0.5)] * 6, scan=range(6))
    v = voxel_values(integrate_rays([hit.take(slice(0, 1))], resolution=1.0))
    assert v[(1, 0, 0)] == pytest.approx(0.8473, abs=1e-4) and v[(0, 0, 0)] == pytest.approx(-0.4055, abs=1e-4)
    v = voxel_values(integrate_rays([hit.take(slice(0, 2))], resolution=1.0))
    assert v[(1, 0, 0)] == pytest.approx(1.6946, abs=1e-4) and v[(0, 0, 0)] == pytest.approx(-0.8109, abs=1e-4)
    v = voxel_values(integrate_rays([hit], resolution=1.0))
    assert v[(1, 0, 0)] == pytest.approx(3.5110, abs=1e-4)  # 6 x 0.8473 = 5.08, clamped at logit(0.971)
    assert v[(0, 0, 0)] == pytest.approx(-2.0000, abs=1e-4)  # 6 x -0.4055 = -2.43, clamped at logit(0.1192)
    # the clamp is applied after each scan: five passes then a hit is -2.0000 + 0.8473, not -2.0273 + 0.8473
    mixed = rays((0.5, 0.5, 0.5), [(2.5, 0.5, 0.5)] * 5 + [(1.5, 0.5, 0.5)], scan=range(6))
    v = voxel_values(integrate_rays([mixed], resolution=1.0))
    assert v[(1, 0, 0)] == pytest.approx(L_LO + L_HIT, abs=1e-12)


def test_bayes_occupancy_and_parameters(way):
    r = rays((0.5, 0.5, 0.5), [(1.5, 0.5, 0.5)])
    m = integrate_rays([r], "bayes", {"p_hit": 0.9, "p_miss": 0.2}, resolution=1.0)
    assert voxel_values(m) == pytest.approx({(0, 0, 0): np.log(0.2 / 0.8), (1, 0, 0): np.log(9.0)}, abs=1e-6)
    assert m.occupancy.tolist() == pytest.approx([0.2, 0.9], abs=1e-6)
    # two sensors, their own parameters
    two = rays((0.5, 0.5, 0.5), [(1.5, 0.5, 0.5), (0.5, 1.5, 0.5)], scan=[0, 1], sensor=[0, 1])
    m = integrate_rays([two], "bayes", [{"p_hit": 0.9}, {"p_hit": 0.6}], resolution=1.0)
    v = voxel_values(m)
    assert v[(1, 0, 0)] == pytest.approx(np.log(9.0), abs=1e-6) and v[(0, 1, 0)] == pytest.approx(np.log(1.5), abs=1e-6)


# -- dempster and fuzzy --------------------------------------------------------------------------
def test_dempster_masses_hand_computed(way):
    # voxel (1,0,0) hit in scan 0 (m(O) = k_O = 0.45), passed in scan 1 (m(E) = k_E = 0.25)
    r = rays((0.5, 0.5, 0.5), [(1.5, 0.5, 0.5), (2.5, 0.5, 0.5)], scan=[0, 1])
    m = integrate_rays([r], "dempster", resolution=1.0)
    k = 1 - 0.45 * 0.25  # eq 15-16: the conflict normalised away
    mo, me, mu = (voxel_values(m, name)[(1, 0, 0)] for name in ("m_occupied", "m_empty", "m_unknown"))
    assert (mo, me, mu) == pytest.approx((0.45 * 0.75 / k, 0.55 * 0.25 / k, 0.55 * 0.75 / k), abs=1e-12)
    # voxel (0,0,0) passed twice: m(E) = 1 - 0.75^2
    assert voxel_values(m, "m_empty")[(0, 0, 0)] == pytest.approx(0.4375, abs=1e-12)
    assert voxel_values(m, "m_occupied")[(2, 0, 0)] == pytest.approx(0.45, abs=1e-12)


def test_fuzzy_memberships_hand_computed(way):
    r = rays((0.5, 0.5, 0.5), [(1.5, 0.5, 0.5), (2.5, 0.5, 0.5)], scan=[0, 1])
    m = integrate_rays([r], "fuzzy", resolution=1.0)
    mu_o, mu_e = voxel_values(m, "mu_occupied"), voxel_values(m, "mu_empty")
    assert mu_o[(1, 0, 0)] == pytest.approx(0.55) and mu_e[(1, 0, 0)] == pytest.approx(0.55)
    assert mu_e[(0, 0, 0)] == pytest.approx(1 - 0.45**2)  # the algebraic sum, eq 24
    occ = {tuple(i): o for i, o in zip(m.index.tolist(), m.occupancy.tolist())}
    # (2, 0, 0): mu_O = 0.55, mu_E = 0: nothing safe; (0, 0, 0): eq 25 with mu_O = 0
    e = 1 - 0.45**2
    assert occ[(2, 0, 0)] == pytest.approx(1.0)
    assert occ[(0, 0, 0)] == pytest.approx(1 - e * e * (1 - (1 - e)), abs=1e-6)


# -- the store and its limits --------------------------------------------------------------------
def test_index_order_and_allocated_blocks(way):
    r = rays((0.5, 0.5, 0.5), [(-8.5, 0.5, 0.5), (0.5, 0.5, 9.5), (0.5, -3.5, 0.5)])
    m = integrate_rays([r], resolution=1.0)
    k, j, i = m.index[:, 2], m.index[:, 1], m.index[:, 0]
    key = (k.astype(np.int64) * 1000 + j) * 1000 + i
    assert (np.diff(key) > 0).all()  # C order of (k, j, i), each voxel once
    assert m.index.dtype == np.int32 and m.occupancy.dtype == np.float32
    # blocks of 8^3: x from -9 to 0 spans blocks -2..0, z 0..9 blocks 0..1, y -4..0 blocks -1..0
    assert m.allocated == (3 + 1 + 1) * 512
    assert m.info["allocated"] == m.allocated and m.info["counts"]["voxels"] == len(m.index)


def test_max_cells_is_a_one_line_error_naming_it(way):
    r = rays((0.5, 0.5, 0.5), [(40.5, 0.5, 0.5)])  # 6 blocks of 512
    assert integrate_rays([r], resolution=1.0, max_cells=6 * 512).allocated == 6 * 512
    with pytest.raises(InputError) as err:
        integrate_rays([r], resolution=1.0, max_cells=5 * 512)
    assert "max_cells" in str(err.value) and "\n" not in str(err.value)
    assert err.value.param == "max_cells"


def test_methods_that_do_not_commute_are_refused():
    for method in ("moravec", "borenstein", "muriel", "tbf"):
        with pytest.raises(InputError, match="method") as err:
            integrate_rays([], method)
        assert method in str(err.value)


def test_a_scan_split_across_chunks_is_one_scan(way):
    r = rays((0.5, 0.5, 0.5), [(3.5, 0.5, 0.5), (2.5, 0.5, 0.5), (3.5, 0.5, 0.5)], scan=[0, 0, 1])
    whole = integrate_rays([r], resolution=1.0)
    split = integrate_rays([r.take(slice(0, 1)), r.take(slice(1, 3))], resolution=1.0)
    assert voxel_values(whole) == voxel_values(split)
    assert voxel_values(split)[(1, 0, 0)] == pytest.approx(2 * L_MISS)  # once in scan 0, once in scan 1


def test_non_finite_rays_are_refused(way):
    r = rays((0.5, 0.5, 0.5), [(np.nan, 0.5, 0.5)])
    with pytest.raises(InputError, match="finite"):
        integrate_rays([r], resolution=1.0)


# -- against OctoMap ----------------------------------------------------------------------------
def octomap_voxels(tree, res: float) -> dict:
    """Every voxel OctoMap's tree knows (pruned leaves expanded) -> (occupied, log-odds)."""
    out = {}
    for leaf in tree.begin_leafs():
        c, s = np.array(leaf.getCoordinate(), np.float64), leaf.getSize()
        k = max(1, int(round(s / res)))
        lo = np.floor((c - s / 2) / res + 0.5).astype(np.int64)
        occ, lod = bool(tree.isNodeOccupied(leaf)), float(leaf.getValue())  # the log-odds
        for v in np.stack(np.meshgrid(*[np.arange(a, a + k) for a in lo], indexing="ij"), -1).reshape(-1, 3):
            out[tuple(v.tolist())] = (occ, lod)
    return out


def test_agrees_with_octomap_on_a_small_cloud(way):
    octomap = pytest.importorskip("octomap", reason="octomap-python is not installed (the test extra)")
    rng = np.random.default_rng(0)
    res, tree, parts = 0.1, octomap.OcTree(0.1), []
    for s in range(4):
        o = np.array([0.123, -0.05, 0.31]) + rng.normal(0, 0.5, 3)
        pts = o + rng.normal(0, 1.5, (800, 3))
        tree.insertPointCloud(pts, o, maxrange=-1.0, lazy_eval=False)
        parts.append(rays(o, pts, scan=np.full(800, s)))
    theirs = octomap_voxels(tree, res)
    m = integrate_rays(parts, resolution=res)
    ours = {k: (o > 0.5, lod) for k, o, lod in zip(map(tuple, m.index.tolist()), m.occupancy, m.layers["log_odds"])}
    both = set(ours) | set(theirs)
    agree = sum(1 for k in both if k in ours and k in theirs and ours[k][0] == theirs[k][0])
    assert agree / len(both) >= 0.995
    common = [k for k in ours if k in theirs]
    assert np.allclose([ours[k][1] for k in common], [theirs[k][1] for k in common], atol=1e-5)

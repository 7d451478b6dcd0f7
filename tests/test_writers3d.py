"""3-D map writers: the voxel NPZ read back, the 2-D projection, PNG slices and heights, and
OctoMap's .bt as octomap itself reads it."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from PIL import Image

from certgrid.fusion.types import VoxelMap
from certgrid.readers.base import InputError
from certgrid.writers import mapserver
from certgrid.writers.octomap import bt_bytes, write_bt
from certgrid.writers.voxels import (
    FORMAT,
    height_png,
    project_2d,
    read_voxel_npz,
    slices_png,
    voxel_arrays,
    write_height_png,
    write_slices_png,
    write_voxel_npz,
)


def small_map() -> VoxelMap:
    # Two columns at (i, j) = (0, 0) and (2, 1); heights k = 0..2 at 0.1 m.
    index = np.array([[0, 0, 0], [2, 1, 0], [0, 0, 1], [2, 1, 1], [0, 0, 2]], np.int32)
    occupancy = np.array([0.1, 0.2, 0.9, 0.3, 0.5], np.float32)
    layers = {"log_odds": np.log(occupancy / (1 - occupancy)).astype(np.float32)}
    return VoxelMap(0.1, "bayes", index, occupancy, layers, {"parameters": {"p_hit": 0.7}}, allocated=512)


def test_voxel_npz_round_trip_and_contract(tmp_path):
    vmap = small_map()
    path = str(tmp_path / "m.npz")
    write_voxel_npz(vmap, path)
    with np.load(path, allow_pickle=False) as z:
        assert str(z["format"]) == FORMAT == "certgrid-voxels-1"
        assert z["index"].dtype == np.int32 and z["index"].shape == (5, 3)
        assert z["occupancy"].dtype == np.float32 and float(z["resolution"]) == 0.1
        assert "layer_log_odds" in z.files and str(z["method"]) == "bayes"
    back = read_voxel_npz(path)
    assert np.array_equal(back.index, vmap.index) and np.array_equal(back.occupancy, vmap.occupancy)
    assert np.array_equal(back.layers["log_odds"], vmap.layers["log_odds"])
    assert (back.resolution, back.method, back.allocated) == (0.1, "bayes", 512)
    assert back.info["parameters"] == {"p_hit": 0.7}
    # the same map, the same bytes; an existing file is replaced only when asked
    first = (tmp_path / "m.npz").read_bytes()
    with pytest.raises(InputError, match="already exists"):
        write_voxel_npz(vmap, path)
    write_voxel_npz(vmap, path, overwrite=True)
    assert (tmp_path / "m.npz").read_bytes() == first


def _npz(tmp_path, **members) -> str:
    path = str(tmp_path / "bad.npz")
    np.savez(path, **members)
    return path


def test_bad_voxel_npz_is_one_line_naming_the_file(tmp_path):
    good = voxel_arrays(small_map())
    for change, message in [
        ({"format": np.array("certgrid-voxels-9")}, "format is"),
        ({"index": good["index"].astype(np.int64)}, "'index' must be int32"),
        ({"occupancy": good["occupancy"][:3]}, "'occupancy' must be float32"),
        ({"occupancy": np.full(5, 1.5, np.float32)}, r"outside \[0, 1\]"),
        ({"resolution": np.array(-1.0)}, "positive"),
    ]:
        path = _npz(tmp_path, **{**good, **change})
        with pytest.raises(InputError, match=message) as err:
            read_voxel_npz(path)
        assert str(err.value).startswith(path) and "\n" not in str(err.value)
    without = {k: v for k, v in good.items() if k != "index"}
    with pytest.raises(InputError, match="no 'index' array"):
        read_voxel_npz(_npz(tmp_path, **without))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable NPZ"):
        read_voxel_npz(str(tmp_path / "junk.npz"))
    with pytest.raises(InputError, match="max_cells"):
        read_voxel_npz(_npz(tmp_path, **good), max_cells=10)


def test_project_2d_takes_the_highest_voxel_in_the_band():
    vmap = small_map()
    whole = project_2d(vmap, None, None)
    g = whole.grid
    assert (g.origin_x, g.origin_y, g.width, g.height) == (0.0, 0.0, 3, 2)
    # column (0, 0): max(0.1, 0.9, 0.5); column (2, 1): max(0.2, 0.3); others unobserved
    assert whole.occupancy[0, 0] == pytest.approx(0.9) and whole.occupancy[1, 2] == pytest.approx(0.3)
    assert whole.observed.sum() == 2
    cls = mapserver.classify(whole, mapserver.Thresholds())
    assert cls[0, 0] == 100 and cls[1, 2] == -1 and cls[0, 1] == -1  # 0.3: between the thresholds
    # the band of k = 0 only (centre 0.05 m): both columns free
    low = project_2d(vmap, 0.0, 0.1)
    assert mapserver.classify(low, mapserver.Thresholds())[[0, 1], [0, 2]].tolist() == [0, 0]
    # a band above every voxel: nothing observed
    assert not project_2d(vmap, 1.0, 2.0).observed.any()


def test_slices_and_height_pictures(tmp_path):
    vmap = small_map()
    slices = np.asarray(Image.open(io.BytesIO(slices_png(vmap, columns=3))))
    # three 3 x 2 slices in a row with one-pixel lines between: 2 rows, 3 * 4 - 1 columns
    assert slices.shape == (2, 11)
    # slice k = 1, north up: voxel (0, 0) is at the bottom-left, 255 (1 - 0.9) = 26
    assert slices[1, 4] == 26 and slices[0, 4 + 2] == round(255 * 0.7)
    assert slices[0, 4] == 128 and slices[0, 3] == 64
    heights = np.asarray(Image.open(io.BytesIO(height_png(vmap))))
    # column (0, 0): occupied voxels at k = 1 and 2 (0.5 counts): its top is the map's highest layer
    assert heights[1, 0] == 255 and heights[0, 2] == 32 and heights[0, 0] == 0
    # occupied at k = 1 only: halfway up the map's three layers, 64 + 191 / 2
    one = VoxelMap(0.1, "bayes", vmap.index, np.array([0.1, 0.2, 0.9, 0.3, 0.2], np.float32))
    assert np.asarray(Image.open(io.BytesIO(height_png(one))))[1, 0] == 160
    write_slices_png(vmap, str(tmp_path / "s.png"))
    write_height_png(vmap, str(tmp_path / "h.png"))
    with Image.open(tmp_path / "h.png") as im:
        assert im.size == (3, 2)


def _leaf_voxels(tree, resolution: float) -> dict[tuple[int, int, int], bool]:
    """Every voxel of an OctoMap tree's leaves (pruned leaves expanded) and its class."""
    out = {}
    for leaf in tree.begin_leafs():
        n = 2 ** (16 - leaf.getDepth())
        lo = np.rint(np.asarray(leaf.getCoordinate()) / resolution - n / 2).astype(int)
        occupied = bool(tree.isNodeOccupied(leaf))
        for i in range(lo[0], lo[0] + n):
            for j in range(lo[1], lo[1] + n):
                for k in range(lo[2], lo[2] + n):
                    out[(i, j, k)] = occupied
    return out


def test_bt_reads_back_in_octomap_with_every_voxels_class(tmp_path):
    octomap = pytest.importorskip("octomap", reason="octomap-python (the test extra) is not installed")
    rng = np.random.default_rng(7)
    index = np.unique(rng.integers(-40, 40, (4000, 3)), axis=0).astype(np.int32)
    block = np.array([[i, j, k] for i in (60, 61) for j in (2, 3) for k in (-2, -1)], np.int32)  # prunable
    index = np.concatenate([index, block])
    occupancy = rng.random(len(index)).astype(np.float32)
    occupancy[-8:] = 0.9
    vmap = VoxelMap(0.05, "bayes", index, occupancy)
    path = tmp_path / "m.bt"
    write_bt(vmap, str(path), occupied=0.6)
    assert path.read_bytes().startswith(b"# Octomap OcTree binary file\n")
    tree = octomap.OcTree(str(path).encode())
    assert tree.getResolution() == pytest.approx(0.05)
    got = _leaf_voxels(tree, 0.05)
    want = {tuple(int(v) for v in ijk): bool(p >= 0.6) for ijk, p in zip(index, occupancy)}
    assert got == want
    assert tree.getNumLeafNodes() == len(index) - 7  # the block of eight: one leaf
    assert np.asarray(tree.getMetricMin()) == pytest.approx(index.min(axis=0) * 0.05)
    assert np.asarray(tree.getMetricMax()) == pytest.approx((index.max(axis=0) + 1) * 0.05)


def test_bt_of_an_empty_map_and_out_of_range_keys(tmp_path):
    empty = VoxelMap(0.1, "bayes", np.zeros((0, 3), np.int32), np.zeros(0, np.float32))
    assert bt_bytes(empty).endswith(b"size 0\nres 0.1\ndata\n")
    far = VoxelMap(0.1, "bayes", np.array([[40000, 0, 0]], np.int32), np.ones(1, np.float32))
    with pytest.raises(InputError, match="beyond OctoMap"):
        write_bt(far, str(tmp_path / "far.bt"))
    assert not (tmp_path / "far.bt").exists()


def test_npz_members_are_deflated_with_fixed_times(tmp_path):
    path = str(tmp_path / "m.npz")
    write_voxel_npz(small_map(), path)
    with zipfile.ZipFile(path) as zf:
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        assert zf.namelist()[:3] == ["format.npy", "index.npy", "occupancy.npy"]

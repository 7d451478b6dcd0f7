"""Voxel maps scored against a voxel truth: hand-made maps, files, the command line."""

import json

import numpy as np
import pytest
from conftest import one_line_error

from certgrid.analysis.compare3d import compare3d, compare3d_paths, is_voxel_npz, truth_voxels
from certgrid.fusion.types import VoxelMap
from certgrid.readers.base import InputError
from certgrid.readers.world3d import box_world
from certgrid.writers.voxels import write_voxel_npz


def vmap(voxels: dict, resolution: float = 0.1, method: str = "bayes") -> VoxelMap:
    index = np.array(list(voxels), np.int32).reshape(-1, 3)
    return VoxelMap(resolution, method, index, np.array(list(voxels.values()), np.float32))


# truth: A, B occupied; C, D free
TRUTH = vmap({(0, 0, 0): 1.0, (1, 0, 0): 1.0, (2, 0, 0): 0.0, (3, 0, 0): 0.0}, method="truth")
# map: A occupied (TP), B not listed, C occupied (FP), D free (TN), E occupied where the truth has no voxel
MAP = {(0, 0, 0): 0.9, (2, 0, 0): 0.95, (3, 0, 0): 0.1, (5, 0, 0): 0.9}


def test_hand_made_map():
    s = compare3d(vmap(MAP), TRUTH)
    assert s["accuracy"] == pytest.approx(2 / 3)  # A and D right of the three both know (A, C, D)
    assert s["coverage"] == pytest.approx(3 / 4)
    assert s["precision"] == pytest.approx(1 / 2) and s["recall"] == pytest.approx(1 / 2)
    assert s["f1"] == pytest.approx(2 * 1 / (2 * 1 + 1 + 1))
    assert s["free_coverage"] == pytest.approx(1 / 2)
    # AUC over A (0.9, occupied), C (0.95, free), D (0.1, free): A outranks D, not C: U = 1 of 1 x 2
    assert s["auc"] == pytest.approx(0.5)
    assert (s["false_occupied_free"], s["false_occupied_beyond"]) == (1, 1)
    assert s["confusion"] == {
        "occupied": {"occupied": 1, "free": 0, "unknown": 1},
        "free": {"occupied": 1, "free": 1, "unknown": 0},
        "unknown": {"occupied": 1, "free": 0, "unknown": 0},
    }
    v = s["voxels"]
    assert (v["truth_occupied"], v["truth_free"], v["both_known"], v["missed_occupied"], v["auc_voxels"]) == (
        2,
        2,
        3,
        1,
        3,
    )


def test_voxel_order_does_not_matter():
    shuffled = dict(reversed(list(MAP.items())))
    assert compare3d(vmap(shuffled), TRUTH) == compare3d(vmap(MAP), TRUTH)


def test_perfect_and_inverted_maps():
    truth = truth_voxels(box_world([[0, 0, 0, 0.5, 0.3, 0.2], [-1, -1, -1, 1, 1, -0.5]]), 0.1)
    perfect = compare3d(truth, truth)
    assert (perfect["auc"], perfect["accuracy"], perfect["coverage"], perfect["f1"]) == (1.0, 1.0, 1.0, 1.0)
    inverted = VoxelMap(0.1, "bayes", truth.index, 1 - truth.occupancy)
    s = compare3d(inverted, truth)
    assert (s["auc"], s["accuracy"], s["recall"]) == (0.0, 0.0, 0.0)


def test_undefined_scores_are_none():
    s = compare3d(vmap({(9, 9, 9): 0.5}), TRUTH)  # nothing in common
    assert s["accuracy"] is None and s["auc"] is None and s["precision"] is None and s["coverage"] == 0.0


def test_another_lattice_is_refused():
    for off in (0.15, 0.03):
        with pytest.raises(InputError, match="resolution"):
            compare3d(vmap(MAP, resolution=off), TRUTH)


def test_a_coarser_map_meets_the_truth_merged():
    # at 0.2 m, TRUTH's A (0,0,0) and B (1,0,0) are one occupied voxel (0,0,0), C and D one free (1,0,0)
    s = compare3d(vmap({(0, 0, 0): 0.9, (1, 0, 0): 0.9}, resolution=0.2), TRUTH)
    assert s["truth_merged"] == 2 and s["voxels"]["truth_occupied"] == 1 and s["voxels"]["truth_free"] == 1
    assert s["voxels"]["true_occupied"] == 1
    assert s["false_occupied_free"] == 1 and s["accuracy"] == pytest.approx(1 / 2)
    # one occupied fine voxel of eight makes its coarse voxel occupied, as a return anywhere in it would
    truth = vmap({(i, j, k): float((i, j, k) == (1, 1, 1)) for i in range(2) for j in range(2) for k in range(2)})
    assert compare3d(vmap({(0, 0, 0): 0.9}, resolution=0.2), truth)["accuracy"] == 1.0


def test_a_finer_map_meets_the_truth_split():
    world = box_world([[0, 0, 0, 0.3, 0.2, 0.1]])  # faces on the 0.1 m voxel edges
    box = ([-0.1, -0.1, -0.1], [0.4, 0.3, 0.2])
    truth, fine = truth_voxels(world, 0.1, box), truth_voxels(world, 0.05, box)
    s = compare3d(fine, truth)
    assert s["truth_split"] == 2 and (s["accuracy"], s["coverage"], s["auc"]) == (1.0, 1.0, 1.0)
    assert (s["voxels"]["truth_occupied"], s["voxels"]["truth_free"]) == (6 * 8, 54 * 8)
    half = VoxelMap(0.05, "bayes", fine.index[fine.index[:, 0] < 3], fine.occupancy[fine.index[:, 0] < 3])
    assert compare3d(half, truth)["coverage"] == pytest.approx(len(half.index) / 480)


def test_files_and_the_command_line(tmp_path, run):
    truth, good, flat = tmp_path / "truth.npz", tmp_path / "map.npz", tmp_path / "flat.npz"
    write_voxel_npz(TRUTH, str(truth))
    write_voxel_npz(vmap(MAP), str(good))
    np.savez(flat, occupancy=np.zeros((2, 2)), observed=np.ones((2, 2), bool), resolution=0.1, origin=[0, 0, 0])
    assert is_voxel_npz(truth) and not is_voxel_npz(flat) and not is_voxel_npz(tmp_path / "none.npz")
    (row,) = compare3d_paths([str(good)], str(truth))
    assert row["map"] == str(good) and row["accuracy"] == pytest.approx(2 / 3)
    with pytest.raises(InputError, match="is not a 3-D voxel map"):
        compare3d_paths([str(flat)], str(truth))
    result = run("compare", good, "--truth", truth)
    assert result.exit_code == 0, result.stderr
    assert "0.667" in result.stdout and "0.750" in result.stdout  # accuracy, coverage
    doc = json.loads(run("compare", good, "--truth", truth, "--json").stdout)
    assert doc["maps"][0]["auc"] == pytest.approx(0.5)
    one_line_error(run("compare", good, "--truth", truth, "--max-cells", 5), "truth.npz", "--max-cells")
    one_line_error(run("compare", flat, "--truth", truth), str(flat), "3-D")
    one_line_error(run("compare", good, "--truth", flat), str(flat), "3-D")

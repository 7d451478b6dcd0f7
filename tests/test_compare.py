"""Scores against a ground truth (certgrid.analysis.compare, and certgrid compare): metrics by hand on
6 x 6 maps, alignment, refusals, the sample corridor."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from certgrid.analysis.compare import coarsen_truth, compare_maps, mahalanobis_figures, roc_auc
from certgrid.analysis.grid import distance_at as wall_distances
from certgrid.cli.compare import compare
from certgrid.readers.mapfile import Map

ROOT = Path(__file__).resolve().parents[1]
RES = 0.1

# The truth, row 0 = lowest y: a 4 x 4 ring of walls (W, 12 cells) round 4 free cells (F),
# unknown (U) outside.
#   row 5  U U U U U U
#   row 4  U W W W W U
#   row 3  U W F F W U
#   row 2  U W F F W U
#   row 1  U W W W W U
#   row 0  U U U U U U
WALLS = np.zeros((6, 6), bool)
WALLS[1, 1:5] = WALLS[4, 1:5] = WALLS[1:5, 1] = WALLS[1:5, 4] = True
FREE = np.zeros((6, 6), bool)
FREE[2:4, 2:4] = True

# The map under test (occupancy; NaN = unobserved), row 0 = lowest y:
#   walls (1, 1..4) 0.9, (4, 1..4) 0.8, (2, 1) and (3, 1) 0.7: occupied;
#   wall (2, 4) 0.1: free (missed); wall (3, 4) unobserved (missed);
#   free (2, 2) 0.0 and (2, 3) 0.2: free; (3, 2) 0.9: occupied (false); (3, 3) 0.5: unknown;
#   behind the walls (0, 0) 0.95 and (5, 5) 0.7: occupied; (0, 3) 0.1 free; the rest unobserved.
MAP = np.full((6, 6), np.nan)
MAP[1, 1:5] = 0.9
MAP[4, 1:5] = 0.8
MAP[2, 1] = MAP[3, 1] = 0.7
MAP[2, 4] = 0.1
MAP[2, 2], MAP[2, 3], MAP[3, 2], MAP[3, 3] = 0.0, 0.2, 0.9, 0.5
MAP[0, 0], MAP[5, 5], MAP[0, 3] = 0.95, 0.7, 0.1


def truth_occupancy() -> np.ndarray:
    occ = np.full((6, 6), np.nan)
    occ[WALLS], occ[FREE] = 1.0, 0.0
    return occ


def write_npz(path: Path, occupancy: np.ndarray, origin=(0.0, 0.0), resolution=RES, method="bayes") -> str:
    """A certgrid NPZ; NaN cells are unobserved (their occupancy the prior 0.5)."""
    observed = ~np.isnan(occupancy)
    np.savez(
        path,
        occupancy=np.where(observed, occupancy, 0.5).astype(np.float32),
        observed=observed,
        resolution=np.float64(resolution),
        origin=np.array([origin[0], origin[1], 0.0], np.float64),
        method=np.array(method),
    )
    return str(path)


def write_mapserver(folder: Path, name: str, occupancy: np.ndarray, origin=(0.0, 0.0), resolution=RES) -> str:
    """A trinary map_server PGM + YAML: occupancy > 0.65 black, < 0.25 white, else (and NaN) grey 205."""
    pixels = np.full(occupancy.shape, 205, np.uint8)
    pixels[occupancy > 0.65] = 0
    pixels[occupancy < 0.25] = 254
    Image.fromarray(np.ascontiguousarray(pixels[::-1]), mode="L").save(folder / f"{name}.pgm")
    (folder / f"{name}.yaml").write_text(
        f"image: {name}.pgm\nmode: trinary\nresolution: {resolution}\norigin: [{origin[0]}, {origin[1]}, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return str(folder / f"{name}.yaml")


def run(*args):
    return CliRunner().invoke(compare, [str(a) for a in args], catch_exceptions=False)


def scores(*maps, truth, **options) -> list[dict]:
    """The library's scores, as the JSON of ``certgrid compare`` lists them."""
    return [s.to_dict() for s in compare_maps(maps, truth, **options)]


@pytest.fixture
def truth(tmp_path):
    return write_npz(tmp_path / "truth.npz", truth_occupancy(), method="truth")


# --- metrics by hand ------------------------------------------------------------------------------


def test_hand_made_npz_map(tmp_path, truth):
    [s] = scores(write_npz(tmp_path / "map.npz", MAP), truth=truth)
    # |W| = 12, |F| = 4.  TP = 4 + 4 + 2 = 10 walls called occupied; FN = 2 ((2,4) free, (3,4) unobserved);
    # FP = 1 ((3,2)); TN = 2 ((2,2), (2,3)); (3,3) at 0.5 is unknown (between the thresholds).
    assert s["cells"] == {
        "truth_occupied": 12,
        "truth_free": 4,
        "map_occupied": 13,
        "true_occupied": 10,
        "true_free": 2,
        "false_occupied": 1,
        "missed_occupied": 2,
        "auc_cells": 15,
    }
    assert s["accuracy"] == pytest.approx(12 / 16)  # (TP + TN) / |known| = 0.75
    assert s["precision"] == pytest.approx(10 / 11)  # TP / (TP + FP)
    assert s["recall"] == pytest.approx(10 / 12)  # TP / |W|
    assert s["f1"] == pytest.approx(20 / 23)  # 2TP / (2TP + FP + FN)
    # AUC over the 15 observed known cells: positives 0.9 x4, 0.8 x4, 0.7 x2, 0.1; negatives 0.0, 0.2, 0.9, 0.5.
    # Positives above each negative (ties 1/2): 0.0 -> 11, 0.2 -> 10, 0.9 -> 4 ties = 2, 0.5 -> 10; 33 of 44.
    assert s["auc"] == pytest.approx(33 / 44)
    assert s["free_coverage"] == pytest.approx(2 / 4)
    assert s["false_occupied_free"] == 1
    assert s["false_occupied_beyond"] == 2  # (0, 0) and (5, 5), behind the walls
    # Distances: 10 occupied cells on walls (0), (3, 2) one cell from (3, 1), (0, 0) and (5, 5) sqrt 2 from
    # the corners (1, 1) and (4, 4): max sqrt 2, mean (1 + 2 sqrt 2) / 13.
    assert s["wall_distance_max"] == pytest.approx(math.sqrt(2))
    assert s["wall_distance_mean"] == pytest.approx((1 + 2 * math.sqrt(2)) / 13)
    # Mahalanobis ([ChavezBendtsen] eq 24-26): reference = the 12 wall cells, centroid (2.5, 2.5); deviations per
    # axis -1.5 (4 cells), 1.5 (4), -0.5 (2), 0.5 (2): variance (8 * 2.25 + 4 * 0.25) / 12 = 19/12, the
    # covariance 0 by symmetry, so d^2 = (dr^2 + dc^2) * 12/19.  The map's 13 occupied cells have
    # dr^2 + dc^2 = 4.5 (4 corners), 2.5 (6 wall cells), 0.5 ((3, 2)), 12.5 ((0, 0), (5, 5)):
    # sum 58.5, mean 4.5; sum of squares 431.25, variance 431.25/13 - 4.5^2 = 168/13.
    assert s["mahalanobis_cells"] == 13
    assert s["mahalanobis_mean"] == pytest.approx(4.5 * 12 / 19)  # 54/19 = 2.8421
    assert s["mahalanobis_variance"] == pytest.approx(168 / 13 * (12 / 19) ** 2)  # 5.1549
    assert s["method"] == "bayes" and s["offset_cells"] == [0, 0] and s["truth_resample"] == 1


def test_hand_made_mapserver_map_and_truth(tmp_path):
    """The same map and truth as map_server PGM + YAML: same classes; the AUC sees only 0 / 100."""
    truth = write_mapserver(tmp_path, "truth", truth_occupancy())
    [s] = scores(write_mapserver(tmp_path, "map", MAP), truth=truth)
    assert s["method"] == "map_server"
    assert (s["accuracy"], s["precision"], s["recall"], s["f1"]) == pytest.approx((0.75, 10 / 11, 10 / 12, 20 / 23))
    assert s["free_coverage"] == pytest.approx(0.5)
    assert (s["false_occupied_free"], s["false_occupied_beyond"]) == (1, 2)
    # AUC cells: (3, 3) is unknown now, so 11 positives (1 x10, 0 for (2, 4)) and 3 negatives (0, 0, 1):
    # each 0 negative: 10 above + 1 tie / 2 = 10.5; the 1 negative: 10 ties / 2 = 5.  (21 + 5) / 33.
    assert s["cells"]["auc_cells"] == 14
    assert s["auc"] == pytest.approx(26 / 33)
    assert s["wall_distance_max"] == pytest.approx(math.sqrt(2))
    assert s["mahalanobis_mean"] == pytest.approx(54 / 19)


def test_perfect_map_scores_perfectly(tmp_path, truth):
    [s] = scores(write_npz(tmp_path / "perfect.npz", truth_occupancy()), truth=truth)
    assert (s["accuracy"], s["precision"], s["recall"], s["f1"], s["auc"], s["free_coverage"]) == (1, 1, 1, 1, 1, 1)
    assert (s["false_occupied_free"], s["false_occupied_beyond"]) == (0, 0)
    assert (s["wall_distance_max"], s["wall_distance_mean"]) == (0.0, 0.0)
    # A map equal to its reference: mean d^2 = trace(C^-1 C) = 2 (the dimension).  d^2 = s * 12/19 with
    # s = 4.5 for the 4 corners and 2.5 for the other 8: mean of d^4 = (144/361) * (4 * 20.25 + 8 * 6.25) / 12
    # = (144/361) * 131/12 = 1572/361, variance 1572/361 - 4 = 128/361.
    assert s["mahalanobis_cells"] == 12
    assert s["mahalanobis_mean"] == pytest.approx(2.0)
    assert s["mahalanobis_variance"] == pytest.approx(128 / 361)


def test_origin_offset_by_whole_cells_is_aligned(tmp_path, truth):
    """The map with 2 more rows below and 1 more column left, origin moved by (-0.1, -0.2): same scores."""
    padded = np.full((8, 7), np.nan)
    padded[2:, 1:] = MAP
    [base] = scores(write_npz(tmp_path / "map.npz", MAP), truth=truth)
    [moved] = scores(write_npz(tmp_path / "moved.npz", padded, origin=(-0.1, -0.2)), truth=truth)
    assert moved["offset_cells"] == [-2, -1]
    for key in (
        "accuracy",
        "precision",
        "recall",
        "f1",
        "auc",
        "free_coverage",
        "false_occupied_free",
        "false_occupied_beyond",
        "wall_distance_max",
        "wall_distance_mean",
        "mahalanobis_cells",
        "mahalanobis_mean",
        "mahalanobis_variance",
        "cells",
    ):
        assert moved[key] == pytest.approx(base[key]), key


def test_cells_outside_the_map_are_unknown(tmp_path, truth):
    """A perfect map of the truth's columns 3..5 only (origin x 0.3): walls at columns 3, 4 found."""
    part = truth_occupancy()[:, 3:]
    [s] = scores(write_npz(tmp_path / "part.npz", part, origin=(0.3, 0.0)), truth=truth)
    # TP: (1, 3), (1, 4), (4, 3), (4, 4), (2, 4), (3, 4) = 6 of 12; TN: (2, 3), (3, 3) = 2 of 4.
    assert s["offset_cells"] == [0, 3]
    assert s["recall"] == pytest.approx(0.5) and s["precision"] == 1.0
    assert s["accuracy"] == pytest.approx(8 / 16) and s["free_coverage"] == pytest.approx(0.5)
    assert s["f1"] == pytest.approx(12 / 18)  # 2 * 6 / (12 + 0 + 6)


def test_occupied_cells_outside_the_truth_count_beyond_the_walls(tmp_path, truth):
    """An 8 x 8 map one cell larger all round, occupied on its outer ring only: 28 cells outside the truth."""
    big = np.full((8, 8), 0.0)
    big[0, :] = big[-1, :] = big[:, 0] = big[:, -1] = 1.0
    [s] = scores(write_npz(tmp_path / "big.npz", big, origin=(-0.1, -0.1)), truth=truth)
    assert s["cells"]["map_occupied"] == 28
    assert s["false_occupied_beyond"] == 28 and s["false_occupied_free"] == 0
    assert s["recall"] == 0.0 and s["precision"] is None
    # The ring lies at truth rows/cols -1 and 6: two cells beyond the truth's ring at 1 and 4 on each axis;
    # the corners (-1, -1) are 2 sqrt 2 from (1, 1).
    assert s["wall_distance_max"] == pytest.approx(2 * math.sqrt(2))


def test_table_json_and_thresholds(tmp_path, truth):
    """The command: the terminal table labels rows by path and method; --json holds the schema, the
    truth and the library's scores; thresholds decide the NPZ classes."""
    path = write_npz(tmp_path / "map.npz", MAP)
    out = run(path, "--truth", truth)
    assert out.exit_code == 0
    line = [row for row in out.stdout.splitlines() if row.startswith(path)][0]
    assert "bayes" in line and "0.750" in line and "0.870" in line  # accuracy, F1 = 20/23
    assert out.stdout.startswith(f"truth: {truth} (6 x 6 cells of 0.1 m; 12 occupied, 4 free)")
    # --occupied-thresh 0.85: the 0.8 and 0.7 walls and (5, 5) are no longer occupied: TP = 4.
    [s] = scores(path, truth=truth, occupied_thresh=0.85)
    assert s["cells"]["true_occupied"] == 4 and s["false_occupied_beyond"] == 1
    doc = json.loads(run(path, "--truth", truth, "--json", "--occupied-thresh", "0.85").stdout)
    assert doc["schema"] == 1 and doc["truth"] == truth and doc["maps"] == [s]
    assert doc["thresholds"] == {"occupied": 0.85, "free": 0.25}
    assert doc["truth_cells"] == {"occupied": 12, "free": 4}
    assert run(path, "--truth", truth, "--free-thresh", "0.7").exit_code == 2


# --- pure functions -------------------------------------------------------------------------------


def test_roc_auc_ties_and_degenerate():
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == pytest.approx(0.75)
    assert roc_auc([0.5, 0.5], [True, False]) == pytest.approx(0.5)
    assert roc_auc([0.2, 0.3], [True, True]) is None


def test_wall_distances_match_brute_force():
    rng = np.random.default_rng(7)
    walls = rng.random((23, 31)) < 0.03
    rows = rng.integers(-10, 35, 500)
    cols = rng.integers(-10, 40, 500)
    wr, wc = np.nonzero(walls)
    brute = np.sqrt(((rows[:, None] - wr) ** 2 + (cols[:, None] - wc) ** 2).min(axis=1))
    np.testing.assert_allclose(wall_distances(walls, rows, cols), brute)
    assert np.isinf(wall_distances(np.zeros((3, 3), bool), [1], [1])).all()


def test_mahalanobis_degenerate_reference():
    line = np.array([[0, 0], [0, 1], [0, 2]])
    assert mahalanobis_figures(line, np.array([[1, 1]])) == {
        "mahalanobis_cells": 1,
        "mahalanobis_mean": None,
        "mahalanobis_variance": None,
    }
    # Reference (0,0), (0,2), (2,0), (2,2): centroid (1, 1), covariance I; cell (1, 3): d^2 = 4.
    square = np.array([[0, 0], [0, 2], [2, 0], [2, 2]])
    assert mahalanobis_figures(square, np.array([[1, 3], [1, 1]])) == {
        "mahalanobis_cells": 2,
        "mahalanobis_mean": 2.0,
        "mahalanobis_variance": 4.0,
    }


def _grid(occupied, free, resolution, origin):
    """A classified map (values 100 / 0 / -1) of these occupied and free cells."""
    occupied, free = np.asarray(occupied, bool), np.asarray(free, bool)
    values = np.where(occupied, 100, np.where(free, 0, -1)).astype(np.int8)
    occupancy = np.where(occupied, 1.0, np.where(free, 0.0, 0.5))
    return Map(
        "g", "map_server", "t", occupancy, occupied | free, resolution, (origin[0], origin[1], 0.0), values=values
    )


def test_coarsen_truth_blocks():
    # Fine truth, row 0 = lowest y:  row 3: F U U F / row 2: U U U U / row 1: F W U U / row 0: F F U U
    occ = np.zeros((4, 4), bool)
    occ[1, 1] = True
    free = np.zeros((4, 4), bool)
    free[0, 0] = free[0, 1] = free[1, 0] = free[3, 0] = free[3, 3] = True
    truth = _grid(occ, free, 0.05, (0.0, 0.0))
    probe = _grid(np.zeros((1, 1)), np.zeros((1, 1)), 0.1, (0.0, 0.0))
    coarse, k, pad = coarsen_truth(truth, probe)
    assert (k, pad, coarse.resolution, coarse.origin) == (2, (0, 0), 0.1, (0.0, 0.0, 0.0))
    # Blocks: (0,0) holds W -> occupied; (0,1) all unknown; (1,0) holds (3,0) F -> free; (1,1) (3,3) -> free.
    assert coarse.occupied.tolist() == [[True, False], [False, False]]
    assert coarse.free.tolist() == [[False, False], [True, True]]
    # A map lattice shifted by one fine cell (origin -0.05, -0.05): blocks of fine rows/cols -1..0, 1..2, 3..4.
    shifted = _grid(np.zeros((1, 1)), np.zeros((1, 1)), 0.1, (-0.05, -0.05))
    coarse, k, pad = coarsen_truth(truth, shifted)
    assert pad == (1, 1) and coarse.shape == (3, 3)
    assert coarse.origin[:2] == pytest.approx((-0.05, -0.05))
    assert coarse.occupied.tolist() == [[False, False, False], [False, True, False], [False, False, False]]
    # (0,0): fine (0,0) F; (0,1): (0,1) F; (1,0): (1,0) F; (2,0): (3,0) F; (2,2): (3,3) F.
    assert coarse.free.tolist() == [[True, True, False], [True, False, False], [True, False, True]]


# --- errors -----------------------------------------------------------------------------------------


def one_line_error(result, *words):
    assert result.exit_code == 1, result.output
    err = result.stderr.strip()
    assert "\n" not in err and "Traceback" not in err and err.startswith("certgrid: "), err
    for w in words:
        assert w in err, err
    return err


def test_different_resolution_is_a_clear_error(tmp_path):
    truth = write_npz(tmp_path / "fine.npz", truth_occupancy(), resolution=0.05)
    path = write_npz(tmp_path / "map.npz", MAP)
    one_line_error(run(path, "--truth", truth), path, "resolution 0.1 m", "0.05 m", "--truth-resample")
    third = write_npz(tmp_path / "odd.npz", MAP, resolution=0.125)
    one_line_error(run(third, "--truth", truth, "--truth-resample"), third, "not a whole multiple")


def test_origin_not_on_whole_cells_is_an_error(tmp_path, truth):
    path = write_npz(tmp_path / "half.npz", MAP, origin=(0.05, 0.0))
    one_line_error(run(path, "--truth", truth), path, "not a whole number of cells")


def test_pickled_npz_is_refused_and_not_unpickled(tmp_path, truth):
    marker = tmp_path / "unpickled"

    class Payload:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    bad = tmp_path / "pickled.npz"
    np.savez(
        bad,
        occupancy=np.array([Payload()], dtype=object),
        observed=np.ones((1, 1), bool),
        resolution=np.float64(RES),
        origin=np.zeros(3),
        method=np.array("bayes"),
    )
    one_line_error(run(bad, "--truth", truth), str(bad), "holds pickled objects; certgrid never loads those")
    one_line_error(run(write_npz(tmp_path / "ok.npz", MAP), "--truth", bad), str(bad), "refused")
    assert not marker.exists()


def test_files_that_are_not_maps(tmp_path, truth):
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    one_line_error(run(text, "--truth", truth), str(text), "not a map")
    keys = tmp_path / "other.npz"
    np.savez(keys, a=np.zeros(3))
    one_line_error(run(keys, "--truth", truth), str(keys), "is not a certgrid map (no 'occupancy' array)")
    yml = tmp_path / "x.yaml"
    yml.write_text("- just a list\n")
    one_line_error(run(yml, "--truth", truth), str(yml), "not a map_server YAML")
    one_line_error(run(tmp_path / "absent.npz", "--truth", truth), "absent.npz", "cannot read")


# --- picture ----------------------------------------------------------------------------------------


def test_picture_is_written_once(tmp_path, truth):
    pic = tmp_path / "side.png"
    maps = [write_npz(tmp_path / "map.npz", MAP), write_mapserver(tmp_path, "map", MAP)]
    assert run(*maps, "--truth", truth, "--picture", pic).exit_code == 0
    with Image.open(pic) as im:
        # 6 x 6 cells drawn 40 px each, three panels side by side (truth, two maps), each framed.
        assert im.mode == "L" and im.width >= 3 * 242 and im.height > 242
        pixels = np.asarray(im)
    assert (pixels == 0).any() and (pixels == 255).any() and (pixels == 128).any()
    before = pic.read_bytes()
    one_line_error(run(*maps, "--truth", truth, "--picture", pic), str(pic), "--overwrite")
    assert pic.read_bytes() == before
    assert run(*maps, "--truth", truth, "--picture", pic, "--overwrite").exit_code == 0


# --- the sample corridor ------------------------------------------------------------------------------


def test_sample_corridor_bayes_against_its_world(tmp_path):
    """bayes on sample_logs/corridor.csv (10 cm) against corridor_world.yaml (5 cm, coarsened x2).

    Measured (certgrid 0.1.0): accuracy 0.711, precision 0.448, recall 0.388, F1 0.416, AUC 0.899,
    free coverage 0.784, 588 false occupied in free space, 0 beyond the walls, wall distance max 2
    cells / mean 0.593, 1066 occupied cells with mean d^2 1.707 and variance 0.626.  The walls come out
    about one cell thick off the true wall line, hence the modest F1 at a high AUC.  The bounds below
    leave room for changes to the calculus, but catch a broken alignment or resampling (F1 and AUC
    would fall to chance, distances grow).
    """
    from certgrid.cli.main import cli

    out = tmp_path / "out"
    built = CliRunner().invoke(
        cli, ["build", str(ROOT / "sample_logs" / "corridor.csv"), "-o", f"{out}/", "-q"], catch_exceptions=False
    )
    assert built.exit_code == 0, built.output
    world = str(ROOT / "sample_logs" / "corridor_world.yaml")
    one_line_error(run(out / "corridor.npz", "--truth", world), "corridor.npz", "--truth-resample")
    npz, pgm = scores(out / "corridor.npz", out / "corridor.yaml", truth=world, truth_resample=True)
    assert npz["method"] == "bayes" and npz["truth_resample"] == 2
    assert npz["f1"] > 0.35 and npz["auc"] > 0.85 and npz["accuracy"] > 0.65
    assert npz["free_coverage"] > 0.7
    assert npz["wall_distance_max"] <= 3.0  # [RiboPinz01]: at most 3 cells for Bayes
    assert npz["wall_distance_mean"] < 1.0
    assert npz["false_occupied_beyond"] <= 10
    assert 1.0 < npz["mahalanobis_mean"] < 3.0
    # The PGM written beside the NPZ classifies the same cells the same way.
    for key in (
        "accuracy",
        "precision",
        "recall",
        "f1",
        "free_coverage",
        "false_occupied_free",
        "false_occupied_beyond",
        "wall_distance_max",
        "mahalanobis_mean",
    ):
        assert pgm[key] == pytest.approx(npz[key]), key


def test_a_map_equal_to_its_truth_has_no_mahalanobis_gap():
    """[ChavezBendtsen]'s mean is 2 for a map identical to its reference, so its gap from 2 is 0."""
    world = str(Path(__file__).resolve().parents[1] / "sample_logs" / "corridor_world.yaml")
    [same] = compare_maps([world], truth=world)
    assert same.mahalanobis_mean == pytest.approx(2.0) and same.mahalanobis_gap == pytest.approx(0.0, abs=1e-9)
    assert same.to_dict()["mahalanobis_gap"] == same.mahalanobis_gap

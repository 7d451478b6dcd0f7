"""Moravec's certainty grid built in parts: each part's updates of a cell are one affine map
C := A C + B ([Moravec88] no-hit C (1 - E), hit C + P - C P, folded), the parts compose in time
order, and no cut splits a batch (a ``window`` of seconds counted from the build's first reading).

The one-process map keeps C as float32, rounded after each chunk's batches; the merged parts
round once.  So the maps agree to a float32 rounding (one unit in the last place), and, with the
grid kept in float64 (``moravec.F32`` patched), to 1e-9: what the parts compose is exact."""

from pathlib import Path

import numpy as np
import pytest
from conftest import CORRIDOR, REALDATA, one_line_error

from certgrid.fusion import moravec
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.geometry import Grid
from certgrid.fusion.types import MapResult

GATE_OFF = ("robot.min_translation=0", "robot.min_rotation_deg=0")
INTEL_LOG = Path("radish-intel", "intel-corrected.log.gz")
#: The Intel Research Lab log, beside the checkout or in the shared real-data folder.
INTEL = REALDATA / INTEL_LOG


def whole_and_parts(log, parts: int, jobs: int = 1, sets: tuple = (), **options):
    sets = GATE_OFF + sets
    whole = build_log(str(log), BuildOptions(method="moravec", sets=sets, **options))
    split = build_log(str(log), BuildOptions(method="moravec", sets=sets, parts=parts, jobs=jobs, **options))
    return whole, split


def assert_same(whole, split, atol: float) -> None:
    assert sorted(split.layers) == sorted(whole.layers) == ["certainty"]  # A, B stay inside the merge
    assert split.grid == whole.grid
    np.testing.assert_array_equal(split.observed, whole.observed)
    for a, b in ((split.occupancy, whole.occupancy), (split.layers["certainty"], whole.layers["certainty"])):
        np.testing.assert_allclose(a.astype(np.float64), b.astype(np.float64), atol=atol, rtol=0)
    assert split.info["readings"] == whole.info["readings"]  # a reading read past a cut counted once


def float32_rounding(whole) -> float:
    """One unit in the last place of the largest certainty: the one-process map's rounding."""
    return float(np.spacing(whole.layers["certainty"].max()))


def test_compose_applies_each_parts_affine_map_in_time_order():
    """Background 1/8, part 1 C := 0.5 C + 0.3, part 2 C := 0.8 C + 0.1: 0.8 (0.0625 + 0.3) + 0.1."""
    grid = Grid(0.0, 0.0, 1.0, 2, 1)
    part = lambda a, c: MapResult(  # noqa: E731
        grid,
        "moravec",
        np.zeros((1, 2), np.float32),
        np.array([[True, False]]),
        {"affine_scale": np.array([[a, 1.0]]), "affine_shift": np.array([[c, 0.0]])},
    )
    merged = moravec.Moravec.compose([part(0.5, 0.3), part(0.8, 0.1)], {"background": 0.125})
    np.testing.assert_allclose(merged.layers["certainty"], [[0.39, 0.125]], rtol=1e-6)
    np.testing.assert_array_equal(merged.observed, [[True, False]])


@pytest.mark.parametrize("jobs", [1, 2])
def test_sonar_parts_equal_one_build(jobs):
    whole, split = whole_and_parts(CORRIDOR, 3, jobs)
    assert split.info["engine"]["parts"] == 3 and split.info["engine"]["parts_with_readings"] == 3
    assert_same(whole, split, atol=float32_rounding(whole))


@pytest.mark.parametrize("jobs", [1, 2])
def test_parts_compose_exactly_in_float64(monkeypatch, jobs):
    """The grid in float64: no rounding between batches, and the merged map is the one-process map
    to 1e-9 (the workers fork with the patch)."""
    monkeypatch.setattr(moravec, "F32", np.float64)
    whole, split = whole_and_parts(CORRIDOR, 3, jobs)
    assert whole.layers["certainty"].dtype == np.float64
    assert_same(whole, split, atol=1e-9)


def test_laser_parts_equal_one_build(laser_log):
    """Rays (the hit formula with P = ray_hit at the end cell).  One grid for every part: this
    simulated corridor's rays run along cell edges, where a part's own grid would walk them
    through other cells."""
    bounds = (0.5, 1.0, 27.0, 5.0)
    whole, split = whole_and_parts(laser_log, 3, 2, bounds=bounds)
    assert split.info["engine"]["parts"] == 3
    assert_same(whole, split, atol=float32_rounding(whole))


@pytest.mark.skipif(not INTEL.exists(), reason=f"the Intel Research Lab log is not in {REALDATA}")
def test_intel_laser_log_in_parts_equals_one_build():
    whole, split = whole_and_parts(INTEL, 4, 2)
    assert split.info["engine"]["parts"] == 4  # its scans 3 s apart: no cut is taken for a missed batch
    assert_same(whole, split, atol=float32_rounding(whole))


def test_a_cut_inside_a_batch_moves_to_its_boundary(monkeypatch):
    """Batches of 1 s from the first reading (t = 0): the cut at 20.8 s would split the batch
    [20, 21); it moves to 21 s, each part reading 1 s past its cuts.  Cut at 20.8
    with the same bins (only the batch split), the map differs by 0.03."""
    sets = ("method.moravec.window=1.0",)
    whole, split = whole_and_parts(CORRIDOR, 3, sets=sets)
    windows = split.info["engine"]["windows"]
    assert split.info["engine"]["parts"] == 3
    assert windows[0][1] == pytest.approx(21 + 1) and windows[1][0] == pytest.approx(21 - 1)
    assert_same(whole, split, atol=float32_rounding(whole))

    plan = moravec.part_windows

    def cut_anywhere(prepared, spans):
        t0 = plan(prepared, spans)[0][1][0]
        return [(span, (t0, None, None)) for span in spans]

    monkeypatch.setattr(moravec.Moravec, "part_windows", staticmethod(cut_anywhere))
    _, split = whole_and_parts(CORRIDOR, 3, sets=sets)
    assert split.info["engine"]["windows"][0][1] == pytest.approx(20.8)
    assert np.abs(split.layers["certainty"] - whole.layers["certainty"]).max() > 1e-2


def test_window_zero_cuts_stay_where_they_are():
    """``window`` 0: a batch is one time stamp, which no cut splits."""
    whole, split = whole_and_parts(CORRIDOR, 4, sets=("method.moravec.window=0",))
    assert split.info["engine"]["windows"][0][1] == pytest.approx(62.4 / 4, abs=0.1)
    assert_same(whole, split, atol=float32_rounding(whole))


@pytest.mark.parametrize("method", ["muriel", "tbf"])
def test_calculi_without_a_composing_rule_are_refused(tmp_path, run, method):
    res = run("build", CORRIDOR, "-m", method, "--parts", "2", "-o", f"{tmp_path}/")
    one_line_error(res, f"{method} maps cannot be built in parts")
    assert list(tmp_path.iterdir()) == []


def test_parts_of_a_start_end_window_read_past_the_kept_pose():
    """With --start the reader keeps the pose before the window, so the log's start (which start
    and end count from) is known to within one pose interval: the parts read that much past each
    cut, and no batch is lost."""
    whole, split = whole_and_parts(CORRIDOR, 3, start=5.3, end=50.1)
    assert split.info["engine"]["parts"] == 3
    assert_same(whole, split, atol=float32_rounding(whole))


def test_parts_that_missed_batches_give_way_to_one_build(monkeypatch):
    """A log start 5 s off what start/end count from: the parts read 1 s past their cuts and miss
    batches, which the later part of a cut read after the earlier part's last reading, so the
    build runs in one process."""
    start = moravec._log_start
    monkeypatch.setattr(moravec, "_log_start", lambda log, options: (start(log, options)[0] - 5.0, 0.0))
    whole, split = whole_and_parts(CORRIDOR, 3)
    assert split.info["engine"]["parts"] == 1
    np.testing.assert_array_equal(split.layers["certainty"], whole.layers["certainty"])
    assert split.info["readings"] == whole.info["readings"]


def test_a_gap_of_readings_at_a_cut_is_no_missed_batch(tmp_path):
    """No reading from 17 s to 25 s, about the first cut (21 s): neither part reads a batch of
    the other's there, and none is missed (a sparse log, as the Intel log's scans 3 s apart)."""
    lines = CORRIDOR.read_text().splitlines()
    kept = [row for row in lines[1:] if not (row.split(",")[4] and 17.0 <= float(row.split(",")[0]) < 25.0)]
    log = tmp_path / "gap.csv"
    log.write_text("\n".join([lines[0], *kept]) + "\n")
    (tmp_path / "gap.toml").write_text(CORRIDOR.with_suffix(".toml").read_text())
    whole, split = whole_and_parts(log, 3)
    assert split.info["engine"]["parts"] == 3
    assert_same(whole, split, atol=float32_rounding(whole))


def test_moravec_parts_on_a_local_dask_cluster_equal_one_build():
    """The owned batches travel to the Dask workers with each part."""
    pytest.importorskip("dask.distributed", reason="the dask extra is not installed")
    whole, _ = whole_and_parts(CORRIDOR, 1)
    split = build_log(str(CORRIDOR), BuildOptions(method="moravec", sets=GATE_OFF, parts=4, jobs=2, engine="dask"))
    assert split.info["engine"]["name"] == "dask" and split.info["engine"]["parts"] == 4
    assert_same(whole, split, atol=float32_rounding(whole))


def test_bins_counted_from_a_reading_the_build_drops_give_way_to_one_build():
    """Bounds leaving out the run's start: its first readings come from sensors outside the grid
    and are dropped, so the bins count from a later reading than the one the parts were given
    (the parts differed by 0.012); the build runs in one process."""
    whole, split = whole_and_parts(CORRIDOR, 3, bounds=(12.0, 1.0, 30.0, 6.0))
    assert whole.info["readings"]["discarded"]["sensor outside the grid"] > 0
    assert split.info["engine"]["parts"] == 1
    np.testing.assert_array_equal(split.layers["certainty"], whole.layers["certainty"])


def test_moravec_maps_built_apart_are_still_not_combined(tmp_path, run):
    """Parts compose only while they are built (the affine layers stay inside the merge): maps
    built apart, or by sensor group, have no combining rule in [Moravec88]."""
    res = run("build", CORRIDOR, "-m", "moravec", "--fusion", "sensor", "-o", f"{tmp_path}/s/")
    one_line_error(res, "moravec maps cannot be combined")
    res = run("build", CORRIDOR, "-m", "moravec", "-f", "npz", "-q", "-o", f"{tmp_path}/a")
    assert res.exit_code == 0 and sorted(np.load(tmp_path / "a.npz")) == sorted(
        ["certainty", "method", "observed", "occupancy", "origin", "parameters", "resolution"]
    )
    res = run("fuse", tmp_path / "a.npz", tmp_path / "a.npz", "-o", tmp_path / "b")
    one_line_error(res, "moravec maps cannot be combined")


def test_batch_groups_cut_only_between_batches():
    batch = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2, 2, 3, 4, 4], np.int64)
    cuts = moravec.batch_groups(batch, 4)
    assert cuts.tolist() == [0, 5, 10, 13]  # past 4 readings: at the next batch's start, each time
    assert all(batch[c - 1] != batch[c] for c in cuts[1:-1])  # no batch is cut
    assert moravec.batch_groups(batch, 100).tolist() == [0, 13]
    assert moravec.batch_groups(np.array([0, 0, 0, 0, 0, 0]), 2).tolist() == [0, 6]  # one batch: whole
    assert moravec.batch_groups(np.array([0, 2, 1, 3, 4, 5]), 2).tolist() == [0, 6]  # out of order: one run


def test_batches_applied_in_small_groups_give_the_same_map(monkeypatch):
    """The batches of a chunk are applied a bounded group at a time (the pairs held stay small): the
    map is the one that applying a whole chunk's batches at once gives, to float32."""
    whole = build_log(str(CORRIDOR), BuildOptions(method="moravec"))
    monkeypatch.setattr(moravec.Moravec, "APPLY_READINGS", 7)
    grouped = build_log(str(CORRIDOR), BuildOptions(method="moravec"))
    assert whole.info["cell_updates"] == grouped.info["cell_updates"] > 0
    np.testing.assert_allclose(grouped.layers["certainty"], whole.layers["certainty"], rtol=0, atol=2e-7)
    np.testing.assert_array_equal(grouped.observed, whole.observed)

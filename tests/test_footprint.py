"""The robot footprint: the cells under the robot along its path are known empty ([Moravec88]
Inserting Measurements: "areas traversed by the robot are almost certainly empty")."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from certgrid import writers
from certgrid.analysis.compare import compare_maps
from certgrid.fusion import METHODS
from certgrid.fusion.build import BuildOptions, build_from_arrays, build_log
from certgrid.fusion.footprint import Footprint, FootprintGate, cells_under
from certgrid.fusion.geometry import Grid
from certgrid.readers import ReadOptions, open_log
from certgrid.readers.base import InputError, Sensor
from certgrid.readers.config import load_config

ROOT = Path(__file__).resolve().parents[1]
CORRIDOR = str(ROOT / "sample_logs" / "corridor.csv")
TRUTH = str(ROOT / "sample_logs" / "corridor_world.yaml")
CALCULI = ("bayes", "dempster", "fuzzy", "borenstein", "moravec", "muriel", "tbf")
#: 1 m cells, 5 x 5: cell (row i, col j) is i * 5 + j, its centre (j + 0.5, i + 0.5).
GRID = Grid(0.0, 0.0, 1.0, 5, 5)


# -- the cells under an outline -----------------------------------------------------------


def test_disc_covers_the_cells_whose_centre_is_within_its_radius():
    # centre (2.5, 2.5): its own cell and the four at distance 1 (the edge counts); diagonals at 1.41 do not
    assert cells_under(GRID, Footprint(radius=1.0), 2.5, 2.5, 0.0).tolist() == [7, 11, 12, 13, 17]
    assert cells_under(GRID, Footprint(radius=1.5), 2.5, 2.5, 0.0).tolist() == [6, 7, 8, 11, 12, 13, 16, 17, 18]
    assert cells_under(GRID, Footprint(radius=0.4), 2.5, 2.5, 0.0).tolist() == [12]


def test_disc_at_the_grid_edge_keeps_only_the_grid_cells():
    # centre (0.2, 0.2): cell 0's centre is 0.42 away, cells 1 and 5 are 1.33 away
    assert cells_under(GRID, Footprint(radius=1.0), 0.2, 0.2, 0.0).tolist() == [0]
    assert cells_under(GRID, Footprint(radius=1.0), -5.0, -5.0, 0.0).tolist() == []


BAR = Footprint(polygon=((-1.5, -0.3), (1.5, -0.3), (1.5, 0.3), (-1.5, 0.3)))  # 3 m long, 0.6 m wide


@pytest.mark.parametrize(
    "yaw_deg, cells",
    [
        (0, [11, 12, 13]),  # along x: row 2
        (90, [7, 12, 17]),  # along y: column 2
        (45, [6, 12, 18]),  # the diagonal: (1, 1), (2, 2), (3, 3) at u = 1.41 < 1.5, v = 0
        (135, [8, 12, 16]),  # the other diagonal
        (180, [11, 12, 13]),  # symmetric: as at 0
    ],
)
def test_polygon_turns_with_the_robot(yaw_deg, cells):
    assert cells_under(GRID, BAR, 2.5, 2.5, math.radians(yaw_deg)).tolist() == cells


def test_polygon_ahead_of_the_base_frame_follows_the_heading():
    nose = Footprint(polygon=((-0.2, -0.3), (1.5, -0.3), (1.5, 0.3), (-0.2, 0.3)))  # reaches forward only
    assert cells_under(GRID, nose, 2.5, 2.5, 0.0).tolist() == [12, 13]  # ahead: +x
    assert cells_under(GRID, nose, 2.5, 2.5, math.pi / 2).tolist() == [12, 17]  # ahead: +y
    assert cells_under(GRID, nose, 2.5, 2.5, math.pi).tolist() == [11, 12]  # ahead: -x
    assert cells_under(GRID, nose, 2.5, 2.5, -math.pi / 2).tolist() == [7, 12]  # ahead: -y


def test_gate_takes_a_pose_once_the_robot_has_moved_or_turned_enough():
    gate = FootprintGate(0.5, 10.0)
    x = np.array([0.0, 0.2, 0.4, 0.6, 0.6, 0.6])
    yaw = np.radians([0.0, 0.0, 0.0, 0.0, 5.0, 12.0])
    # 0 (first), 0.6 (moved 0.6 from 0), 12 deg (turned 12 from 0 at 0.6); not 0.2, 0.4 nor 5 deg
    assert gate(x, np.zeros(6), yaw).tolist() == [True, False, False, True, False, True]
    assert gate(np.array([0.7]), np.zeros(1), np.radians([12.0])).tolist() == [False]  # carried across calls


# -- each calculus's free-space evidence, hand-computed --------------------------------------

#: A sonar 1 m behind the robot's centre facing back: its cone never reaches the cells under the robot.
BACK_SONAR = Sensor("s0", kind="sonar", x=-1.0, y=0.0, yaw=math.pi, half_angle=math.radians(12.5), max_range=5.0)


def _stand(method, radius=0.12):
    """A robot at (3.05, 1.05) at t = 0 and 1 (standing: one footprint pose), at (3.55, 1.05) at t = 2."""
    poses = np.array([[0.0, 3.05, 1.05, 0.0], [1.0, 3.05, 1.05, 0.0], [2.0, 3.55, 1.05, 0.0]])
    readings = (np.array([0.0, 1.0, 2.0]), np.array(["s0"] * 3), np.array([1.0, 1.0, 1.0]))
    options = BuildOptions(method=method, bounds=(0.0, 0.0, 5.0, 2.0), footprint_radius=radius)
    return build_from_arrays(poses, readings, [BACK_SONAR], options)


def _at(result, x, y):
    g = result.grid
    return int((y - g.origin_y) // g.resolution), int((x - g.origin_x) // g.resolution)


@pytest.mark.parametrize(
    "method, layer, expected",
    [
        ("bayes", "log_odds", math.log(0.4 / 0.6)),  # one ray miss, logit(p_miss), unclamped (sonars only)
        ("dempster", "m_empty", 0.25),  # one empty mass k_E
        ("fuzzy", "mu_empty", 0.55),  # one membership to Empty k_E
        ("borenstein", "certainty", 4),  # 5 - 1 (eq 29)
        ("moravec", "certainty", 0.125 * (1 - 0.25)),  # no-hit C (1 - E), E = k_e
        ("muriel", "freespace_llr", math.log(1 - 0.6)),  # ln(1 - alpha(0)), eq 31, 33
        ("tbf", "certainty", 0.0),  # g halved from 0: observed, still 0
    ],
)
def test_each_calculus_gives_its_free_space_evidence_once_per_pose(method, layer, expected):
    result = _stand(method)
    centre = _at(result, 3.05, 1.05)  # under the first pose only (the second is 0.5 m on)
    assert result.layers[layer][centre] == pytest.approx(expected, abs=1e-6)
    assert result.observed[centre]
    assert result.info["robot_footprint"]["poses"] == 2  # standing at t = 1: no second pose there
    assert result.info["robot_footprint"]["cells"] == 10  # 5 cells (centre and 4 at 0.1 m) at each pose
    beside = _at(result, 3.05 + 0.2, 1.05)  # 0.2 m off: outside a 0.12 m disc
    assert not result.observed[beside]


def test_muriel_cell_off_centre_takes_alpha_at_its_distance():
    result = _stand("muriel")
    assert result.layers["freespace_llr"][_at(result, 3.15, 1.05)] == pytest.approx(
        math.log(1 - 0.6 * (1 - 0.25 * 0.1)), abs=1e-6
    )


def test_without_the_footprint_the_cells_under_the_robot_are_unknown():
    poses = np.array([[0.0, 3.05, 1.05, 0.0], [2.0, 3.55, 1.05, 0.0]])
    readings = (np.array([0.0, 2.0]), np.array(["s0"] * 2), np.array([1.0, 1.0]))
    result = build_from_arrays(poses, readings, [BACK_SONAR], BuildOptions(bounds=(0.0, 0.0, 5.0, 2.0)))
    assert not result.observed[_at(result, 3.05, 1.05)]
    assert result.info["robot_footprint"] is None


def test_every_calculus_has_footprint_evidence():
    # the base class's add_footprint needs add_scan; every other calculus has its own
    for name, calculus in METHODS.items():
        own = "add_footprint" in vars(calculus) or any("add_scan" in vars(c) for c in calculus.__mro__[:-2])
        assert own, name


# -- the sample corridor --------------------------------------------------------------------


def _path_cells(result):
    """The map cells the robot's centre passed through (its pose track)."""
    p = open_log(CORRIDOR, ReadOptions()).poses
    g = result.grid
    i = np.floor((p.y - g.origin_y) / g.resolution).astype(int)
    j = np.floor((p.x - g.origin_x) / g.resolution).astype(int)
    return np.unique(i * g.width + j)


@pytest.mark.parametrize("method", CALCULI)
def test_corridor_path_is_free_with_the_footprint_only(method):
    # sonars limited to 0.6 m: their readings say almost nothing of the cells the robot drove over
    off = build_log(CORRIDOR, BuildOptions(method=method, max_range=0.6))
    on = build_log(CORRIDOR, BuildOptions(method=method, max_range=0.6, footprint_radius=0.25))
    assert on.occupancy.shape == off.occupancy.shape
    cells = _path_cells(on)

    def free(r):
        return (r.observed.ravel()[cells] & (r.occupancy.ravel()[cells] < 0.25)).mean()

    assert free(on) >= 0.99
    assert free(off) < 0.05
    assert on.info["robot_footprint"] == {
        "shape": "disc",
        "radius": 0.25,
        "source": "footprint_radius",
        "poses": on.info["robot_footprint"]["poses"],
        "cells": on.info["robot_footprint"]["cells"],
    }
    assert on.info["robot_footprint"]["poses"] > 100


def test_corridor_free_coverage_rises_with_the_footprint(tmp_path):
    scores = {}
    for max_range in (None, 0.6):
        for radius in (None, 0.25):
            r = build_log(CORRIDOR, BuildOptions(method="bayes", max_range=max_range, footprint_radius=radius))
            stem = str(tmp_path / f"{max_range}-{radius}")
            files = writers.render(r, stem, ["npz"], thresholds=writers.Thresholds(0.65, 0.25))
            for path, data in files.items():
                Path(path).write_bytes(data)
            (score,) = compare_maps([stem + ".npz"], TRUTH, truth_resample=True)
            scores[max_range, radius] = score.free_coverage
    assert scores[0.6, 0.25] > scores[0.6, None] + 0.1  # 0.001 -> 0.139 measured
    assert scores[None, 0.25] >= scores[None, None]  # the sonars' own free space is there already
    assert scores[None, None] > 0.7


def test_polygon_from_the_config_and_the_report_names_it(tmp_path):
    square = "[[-0.25, -0.2], [0.25, -0.2], [0.25, 0.2], [-0.25, 0.2]]"
    options = BuildOptions(max_range=0.6, sets=("robot.preset=pioneer3dx", f"robot.footprint={square}"))
    result = build_log(CORRIDOR, options)
    fp = result.info["robot_footprint"]
    assert fp["shape"] == "polygon" and fp["vertices"] == [[-0.25, -0.2], [0.25, -0.2], [0.25, 0.2], [-0.25, 0.2]]
    assert fp["source"] == "sets"
    cells = _path_cells(result)
    assert (result.observed.ravel()[cells] & (result.occupancy.ravel()[cells] < 0.25)).mean() >= 0.99


def test_option_overrides_the_config_outline():
    options = BuildOptions(sets=("robot.footprint_radius=0.4",), footprint_radius=0.25, end=5.0)
    assert build_log(CORRIDOR, options).info["robot_footprint"]["radius"] == 0.25


def test_parts_carry_the_footprint():
    one = build_log(CORRIDOR, BuildOptions(max_range=0.6, footprint_radius=0.25))
    two = build_log(CORRIDOR, BuildOptions(max_range=0.6, footprint_radius=0.25, parts=2))
    cells = _path_cells(one)
    assert (two.observed.ravel()[cells]).all()
    assert two.info["robot_footprint"]["shape"] == "disc"
    # the gate starts again in the second part: at most a pose or so more than one pass
    assert np.abs(two.occupancy - one.occupancy).max() < 0.2


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "sets, words",
    [
        (["robot.footprint_radius=-0.25"], "'robot.footprint_radius' = -0.25 must be positive"),
        (["robot.footprint_radius=0"], "'robot.footprint_radius' = 0 must be positive"),
        (["robot.footprint_radius=1e300"], "'robot.footprint_radius' = 1e+300 is beyond"),
        (["robot.footprint_radius=150"], "'robot.footprint_radius' = 150 is over 100 m"),
        (["robot.footprint=[[0, 0], [1, 0], [0, 200]]"], "'robot.footprint' vertex 2 is over 100 m from the base"),
        (["robot.footprint_radius=true"], "'robot.footprint_radius' must be a number"),
        (["robot.footprint=0.3"], "'robot.footprint' must be a list"),
        (["robot.footprint=[[0, 0], [1, 1]]"], "'robot.footprint' must list 3 to 256 [x, y] vertices, not 2"),
        (["robot.footprint=[[0, 0], [1, 1], [2, 2]]"], "'robot.footprint' encloses no area"),
        (["robot.footprint=[[0, 0], [1, 0], [1]]"], "'robot.footprint' vertex 2 is [1], not [x, y] (metres)"),
        (["robot.footprint=[[0, 0], [1, 0], ['a', 1]]"], "vertex 2 is ['a', 1], not [x, y]"),
        (["robot.footprint=[[0, 0], [1, 0], [1, inf]]"], "'robot.footprint' vertex 2 is not a finite number"),
        (
            ["robot.footprint_radius=0.3", "robot.footprint=[[0, 0], [1, 0], [1, 1]]"],
            "give 'robot.footprint_radius' or 'robot.footprint' (a polygon), not both",
        ),
    ],
)
def test_bad_footprint_keys_are_one_line_errors(sets, words):
    with pytest.raises(InputError) as err:
        load_config(None, sets)
    assert words in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("sets: ")


def test_bad_footprint_key_in_a_file_names_its_line(tmp_path):
    config = tmp_path / "robot.toml"
    config.write_text("[robot]\npreset = 'pioneer3dx'\nfootprint_radius = -1\n")
    with pytest.raises(InputError, match=r"robot.toml line 3: 'robot.footprint_radius' = -1 must be positive"):
        load_config(str(config))


def test_footprint_with_fusion_by_sensor_is_refused():
    with pytest.raises(InputError, match="footprint_radius: goes into one grid: not with fusion='sensor'"):
        BuildOptions(fusion="sensor", footprint_radius=0.25)
    with pytest.raises(InputError, match="footprint_radius: 101 m is over 100 m"):
        BuildOptions(footprint_radius=101.0)
    options = BuildOptions(fusion="sensor", sets=("robot.footprint_radius=0.25",))
    with pytest.raises(InputError, match="sets: the robot footprint goes into one grid"):
        build_log(CORRIDOR, options)


def _certgrid(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "certgrid.cli.main", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_command_line_bad_key_exits_1_with_one_line(tmp_path):
    done = _certgrid("build", CORRIDOR, "--set", "robot.footprint_radius=-1", "-o", str(tmp_path) + "/", cwd=tmp_path)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "'robot.footprint_radius' = -1 must be positive" in lines[0]
    assert "Traceback" not in done.stderr


def test_command_line_footprint_radius(tmp_path):
    done = _certgrid(
        "build", CORRIDOR, "--footprint-radius", "0.25", "-f", "json", "-o", str(tmp_path) + "/", cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    report = (tmp_path / "corridor.json").read_text()
    assert '"robot_footprint"' in report and '"radius": 0.25' in report
    bad = _certgrid("build", CORRIDOR, "--footprint-radius", "0", "-o", str(tmp_path) + "/", cwd=tmp_path)
    assert bad.returncode == 2 and "--footprint-radius" in bad.stderr


#: A laser 1 m behind the robot's centre facing back: its rays never reach the cells under the robot there.
BACK_LASER = Sensor("l0", kind="laser", x=-1.0, y=0.0, yaw=math.pi, max_range=5.0)


def _spin_then_look(method):
    """The robot turns in place at (1.05, 1.05), 20 degrees a step, t = 0..5 (six footprint poses: each
    turn passes the 10 degree gate), then at t = 10 stands at (4.05, 1.05) and its laser hits (1.05, 1.05)."""
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 10.0])
    x = np.array([1.05] * 6 + [4.05])
    yaw = np.radians([0, 20, 40, 60, 80, 100, 0])
    poses = np.column_stack([t, x, np.full(7, 1.05), yaw])
    readings = (t, np.array(["l0"] * 7), np.array([0.5] * 6 + [2.0]))
    options = BuildOptions(method=method, bounds=(0.0, 0.0, 5.0, 2.0), footprint_radius=0.12)
    return build_from_arrays(poses, readings, [BACK_LASER], options)


def test_footprints_go_in_time_order_with_the_readings():
    result = _spin_then_look("borenstein")
    assert result.info["robot_footprint"]["poses"] == 7
    # six misses first: 5 -> 0 (floored at 0), then the laser's hit: +3.  Footprints applied after
    # the readings would give 5 + 3 = 8, then 8 - 6 = 2.
    assert result.layers["certainty"][_at(result, 1.05, 1.05)] == 3


def test_bayes_with_a_laser_clamps_the_footprint_as_a_scan():
    poses = np.array([[0.0, 3.05, 1.05, 0.0], [2.0, 3.55, 1.05, 0.0]])
    readings = (np.array([0.0, 2.0]), np.array(["l0"] * 2), np.array([1.0, 1.0]))
    options = BuildOptions(bounds=(0.0, 0.0, 5.0, 2.0), footprint_radius=0.12)
    result = build_from_arrays(poses, readings, [BACK_LASER], options)
    assert result.layers["log_odds"][_at(result, 3.05, 1.05)] == pytest.approx(math.log(0.4 / 0.6), abs=1e-6)
    # six footprint poses on one cell: six misses, held at logit(clamp_min) as a laser scan's are
    spun = _spin_then_look("bayes")
    lo = math.log(0.1192 / (1 - 0.1192))
    assert spun.layers["log_odds"][_at(spun, 1.05, 1.05 + 0.1)] == pytest.approx(lo, abs=1e-4)


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_order_free_calculi_take_a_chunks_footprints_after_its_readings(method, monkeypatch):
    options = BuildOptions(method=method, max_range=0.6, footprint_radius=0.25, decay=0.01)
    bulk = build_log(CORRIDOR, options)
    monkeypatch.setattr(METHODS[method], "footprint_commutes", lambda self: False)
    between = build_log(CORRIDOR, options)  # each footprint between the readings, in time order
    assert np.abs(bulk.occupancy - between.occupancy).max() < 1e-9
    assert bulk.info["robot_footprint"] == between.info["robot_footprint"]


def test_command_line_says_fusion_as_its_option(tmp_path):
    done = _certgrid("build", CORRIDOR, "--footprint-radius", "0.25", "--fusion", "sensor", cwd=tmp_path)
    assert done.returncode == 2 and "--footprint-radius goes into one grid: not with --fusion sensor" in done.stderr
    sets = ("--set", "robot.footprint_radius=0.25", "--fusion", "sensor", "-o", str(tmp_path) + "/")
    done = _certgrid("build", CORRIDOR, *sets, cwd=tmp_path)
    assert done.returncode == 1
    assert done.stderr.strip() == "certgrid: --set: the robot footprint goes into one grid: not with --fusion sensor"

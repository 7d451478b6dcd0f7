"""Robot-centred maps (``--frame robot``): the map in the frame of the robot at its last reading,
older readings blurred by the odometry drift since ([Moravec88]: "New readings are inserted
without blur"; old ones "gradually diffused ... until they eventually evaporate")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error

from certgrid.fusion.bayes import Bayes
from certgrid.fusion.build import BuildOptions, build_from_arrays, build_log
from certgrid.fusion.dempster import Dempster, dempster_map
from certgrid.fusion.geometry import Grid
from certgrid.fusion.robotframe import (
    Drift,
    accumulate,
    band_of,
    blur,
    blur_varying,
    blurred_map,
    gaussian_kernel,
    to_robot_frame,
    uncertainty,
)
from certgrid.fusion.types import MapResult
from certgrid.readers.base import InputError, PoseTrack, Sensor

ROOT = Path(__file__).resolve().parent.parent
CORRIDOR = ROOT / "sample_logs" / "corridor.csv"
LASER = [Sensor("laser", kind="laser", x=0.0, y=0.0, yaw=0.0, max_range=12.0)]
NO_DRIFT = ("robot.drift_per_metre=0", "robot.drift_deg_per_turn=0")


def cell_centres(grid) -> tuple[np.ndarray, np.ndarray]:
    r = grid.resolution
    return grid.origin_x + (np.arange(grid.width) + 0.5) * r, grid.origin_y + (np.arange(grid.height) + 0.5) * r


def box_ranges(px, py, yaw, box=(0.0, 0.0, 8.0, 6.0)) -> np.ndarray:
    """Exact ranges from (px, py) along headings ``yaw`` to the walls of an axis-aligned room."""
    c, s = np.cos(yaw), np.sin(yaw)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (box[2] - px) / c, np.where(c < 0, (box[0] - px) / c, np.inf))
        ty = np.where(s > 0, (box[3] - py) / s, np.where(s < 0, (box[1] - py) / s, np.inf))
    return np.minimum(tx, ty)


def scans(poses: np.ndarray, bearings: np.ndarray, ranges_of) -> tuple[np.ndarray, ...]:
    """One laser scan at every pose: (time, sensor, range, bearing) columns."""
    t, rng, b = [], [], []
    for time, x, y, yaw in poses:
        t.append(np.full(len(bearings), time))
        rng.append(ranges_of(x, y, yaw + bearings))
        b.append(bearings)
    t = np.concatenate(t)
    return t, np.zeros(len(t), np.int64), np.concatenate(rng), np.concatenate(b)


# ---------------------------------------------------------------------------------------------
# The rigid transform


@pytest.mark.parametrize("heading", [0.0, 0.6, math.pi / 2, 2.4, -2.0, math.pi])
def test_a_wall_two_metres_ahead_is_at_x_plus_two_whatever_the_heading(heading):
    x0, y0 = 3.0, -1.0
    ahead = PoseTrack(
        np.array([0.0, 1.0]),
        np.array([x0, x0 + 2 * math.cos(heading)]),
        np.array([y0, y0 + 2 * math.sin(heading)]),
        np.array([heading, heading + 0.3]),
    )
    seen = to_robot_frame(ahead, x0, y0, heading)
    np.testing.assert_allclose([seen.x[0], seen.y[0], seen.yaw[0]], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose([seen.x[1], seen.y[1], seen.yaw[1]], [2.0, 0.0, 0.3], atol=1e-12)
    # and through the whole build: a robot standing still, scanning a wall 2 m ahead
    poses = np.array([[0.0, x0, y0, heading], [1.0, x0, y0, heading]])
    bearings = np.linspace(-0.3, 0.3, 13)
    t = np.repeat([0.0, 0.5, 1.0], len(bearings))
    b = np.tile(bearings, 3)
    result = build_from_arrays(
        poses, (t, np.zeros(len(t), np.int64), 2.0 / np.cos(b), b), LASER, BuildOptions(frame="robot")
    )
    xs, ys = cell_centres(result.grid)
    rows, cols = np.nonzero(result.occupancy > 0.65)
    assert len(rows) >= 5
    assert np.all(np.abs(xs[cols] - 2.0) <= 0.1) and np.all(np.abs(ys[rows]) <= 0.7)
    wx, wy, wyaw = result.info["robot_frame"]["world_pose"]
    assert (wx, wy, math.remainder(wyaw - heading, 2 * math.pi)) == pytest.approx((x0, y0, 0.0))
    free = result.occupancy[(np.abs(ys) < 0.05)[:, None] & ((xs > 0.2) & (xs < 1.8))[None, :]]
    assert free.size and np.all(free < 0.35)  # between the robot and the wall, ahead along +x


# ---------------------------------------------------------------------------------------------
# The uncertainty and the blur


def test_pose_uncertainty_grows_as_independent_moves_add_their_variances():
    track = PoseTrack(np.array([0.0, 5.0, 9.0, 10.0]), np.array([0.0, 5.0, 9.0, 9.0]), np.zeros(4), np.zeros(4))
    drift = Drift(per_metre=0.1, deg_per_turn=6.0)
    sxy, syaw = uncertainty(track, np.array([10.0, 9.0, 5.0, 0.0]), 10.0, drift)
    # sigma^2 = 0.1^2 * d: d = 0, 0, 4, 9 m
    np.testing.assert_allclose(sxy, [0.0, 0.0, 0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(syaw, 0.0)
    # a quarter turn in place: sigma_yaw^2 = 6^2 deg^2 * (pi/2) / (2 pi), i.e. 3 deg
    turn = PoseTrack(np.array([0.0, 1.0]), np.zeros(2), np.zeros(2), np.array([0.0, math.pi / 2]))
    _, syaw = uncertainty(turn, np.array([0.0]), 1.0, drift)
    assert syaw[0] == pytest.approx(math.radians(3.0))
    # the bands: under half a cell sharp (band 0), then one band per factor 1.5
    sigma = np.array([0.0, 0.04, 0.051, 0.074, 0.076, 0.2])
    assert band_of(sigma, np.zeros(6), 5.0, 0.1).tolist() == [0, 0, 1, 1, 2, 4]
    # a heading error counts at the sensor's reach: 0.1 m of blur at 5 m is 0.02 rad
    assert band_of(np.zeros(1), np.array([0.02]), 5.0, 0.1).tolist() == [2]


def test_the_blur_kernel_is_a_gaussian_of_its_sigma():
    for sigma, rel in ((0.7, 0.01), (2.0, 1e-3), (5.5, 1e-3)):
        k = gaussian_kernel(sigma)
        x = np.arange(len(k)) - len(k) // 2
        assert k.sum() == pytest.approx(1.0)
        assert float((k * x * x).sum()) == pytest.approx(sigma**2, rel=rel)  # cut at 4 sigma
    wider = [float(gaussian_kernel(s).max()) for s in (1.0, 2.0, 4.0)]
    assert wider[0] > wider[1] > wider[2]


def test_an_old_reading_is_spread_toward_no_information():
    layer = np.zeros((41, 41))
    layer[20, 20] = 1.0
    spread = blur(layer, 2.0)
    k = 1.0 / np.exp(-0.5 * (np.arange(-8, 9) / 2.0) ** 2).sum()  # the kernel's centre weight
    assert spread[20, 20] == pytest.approx(k * k)  # the peak lower: about 1 / (2 pi sigma^2)
    assert spread.sum() == pytest.approx(1.0)  # the evidence kept, spread over more cells
    assert (spread > 1e-3).sum() > 50
    # toward the calculus's no-information value: a prior of log-odds -0.4 stays where it is
    prior = np.full((30, 30), -0.4)
    np.testing.assert_allclose(blur(prior, 3.0, -0.4), prior, atol=1e-12)
    # a sigma that varies by cell: one sigma everywhere is the plain blur
    np.testing.assert_allclose(blur_varying(layer, np.full(layer.shape, 2.0)), spread, atol=1e-12)
    varying = blur_varying(layer, np.where(np.arange(41)[None, :] < 20, 1.0, 4.0) * np.ones((41, 1)))
    assert varying[20, 19] > varying[20, 21]  # sharper on the left


def test_new_readings_sharp_old_ones_diffused():
    """A robot drives 20 m along a wall 1 m to its left: the wall beside it is sharp, 18 m back spread."""
    t = np.arange(0.0, 40.01, 0.5)
    poses = np.column_stack([t, 0.5 * t, np.zeros(len(t)), np.zeros(len(t))])
    bearings = np.linspace(math.pi / 2 - 0.4, math.pi / 2 + 0.4, 9)
    readings = scans(poses, bearings, lambda x, y, yaw: 1.0 / np.sin(yaw))
    robot = build_from_arrays(poses, readings, LASER, BuildOptions(frame="robot"))
    bands = robot.info["robot_frame"]["bands"]
    assert bands[0]["to"] == 40.0 and not bands[0]["blurred"] and bands[0]["sigma_m"] < 0.05
    assert bands[-1]["blurred"] and bands[-1]["sigma_m"] > 0.15
    xs, ys = cell_centres(robot.grid)
    wall = (ys > 0.5) & (ys < 1.8)

    def profile(x0, x1):
        """The wall's peak occupancy across it, and how many rows its evidence spans (the
        participation ratio of its positive log-odds), averaged over the columns ``x0``..``x1``."""
        cols = (xs >= x0) & (xs < x1)
        evidence = np.maximum(robot.layers["log_odds"][wall][:, cols], 0.0)
        rows = evidence.sum(axis=0) ** 2 / (evidence**2).sum(axis=0)
        return robot.occupancy[wall][:, cols].max(axis=0).mean(), rows.mean()

    near_peak, near_rows = profile(-1.0, 0.0)
    far_peak, far_rows = profile(-19.0, -17.0)
    # measured: peak 0.88 over 1.24 rows beside the robot, 0.53 over 1.99 rows 18 m back
    assert near_peak > 0.85 and far_peak < near_peak - 0.2
    assert near_rows < 1.4 and far_rows > 1.5 * near_rows


def test_without_drift_the_robot_map_is_the_world_map_moved():
    """Drift 0: the robot map is the world map turned and shifted, cell for cell (a quarter turn,
    the robot on cell corners: no resampling)."""
    leg = np.linspace(2.0, 5.0, 31)
    rise = np.linspace(2.0, 3.0, 11)[1:]
    x = np.r_[leg, np.full(5, 5.0), np.full(len(rise), 5.0)]
    y = np.r_[np.full(len(leg), 2.0), np.full(5, 2.0), rise]
    yaw = np.r_[np.zeros(len(leg)), np.linspace(0.0, math.pi / 2, 6)[1:], np.full(len(rise), math.pi / 2)]
    poses = np.column_stack([0.2 * np.arange(len(x)), x, y, yaw])
    readings = scans(poses, np.linspace(-math.pi, math.pi, 72, endpoint=False), box_ranges)
    world = build_from_arrays(poses, readings, LASER, BuildOptions())
    robot = build_from_arrays(poses, readings, LASER, BuildOptions(frame="robot", window=1e6, sets=NO_DRIFT))
    assert len(robot.info["robot_frame"]["bands"]) == 1
    assert robot.info["robot_frame"]["world_pose"] == pytest.approx([5.0, 3.0, math.pi / 2])
    xs, ys = cell_centres(robot.grid)
    wx, wy = 5.0 - ys[:, None] + 0 * xs[None, :], 3.0 + xs[None, :] + 0 * ys[:, None]  # R(pi/2) p + p0
    g = world.grid
    i = np.floor((wy - g.origin_y) / g.resolution).astype(int)
    j = np.floor((wx - g.origin_x) / g.resolution).astype(int)
    inside = (i >= 0) & (i < g.height) & (j >= 0) & (j < g.width)
    both = inside & robot.observed
    both[inside] &= world.observed[i[inside], j[inside]]
    assert both.sum() > 0.9 * robot.observed.sum() > 1000
    a = robot.layers["log_odds"][both]
    b = world.layers["log_odds"][i[both], j[both]]
    assert np.mean(np.abs(a - b) < 1e-6) > 0.99
    # with drift, the same readings are blurred: the walls the robot saw first grow softer
    drifting = build_from_arrays(poses, readings, LASER, BuildOptions(frame="robot", window=1e6))
    assert len(drifting.info["robot_frame"]["bands"]) > 1
    assert np.abs(drifting.layers["log_odds"] - robot.layers["log_odds"]).max() > 0.5


def test_the_sample_corridor_near_walls_sharp_far_walls_diffused():
    world = build_log(str(CORRIDOR), BuildOptions())
    robot = build_log(str(CORRIDOR), BuildOptions(frame="robot", window=100.0))
    end = robot.info["robot_frame"]["world_pose"]
    assert end[1:] == pytest.approx([3.0, 0.0]) and end[0] > 25.0

    def wall_peak(result, x0, x1, shift):
        xs, ys = cell_centres(result.grid)
        cols = (xs - shift >= x0) & (xs - shift < x1)
        near_wall = np.abs(np.abs(ys - (3.0 if shift else 0.0)) - 1.1) < 0.3
        return float(result.occupancy[near_wall][:, cols].max(axis=0).mean())

    near, far = (-3.0, -1.0), (-24.0, -20.0)
    # measured: world 0.94 near and far; robot 0.86 near, 0.59 far
    assert wall_peak(world, *near, end[0]) == pytest.approx(wall_peak(world, *far, end[0]), abs=0.03)
    assert wall_peak(robot, *near, 0.0) > 0.8
    assert wall_peak(robot, *far, 0.0) < wall_peak(robot, *near, 0.0) - 0.15
    # the default window (60 s) leaves the first readings out, and the report says so
    default = build_log(str(CORRIDOR), BuildOptions(frame="robot"))
    assert default.info["robot_frame"]["before_window"] > 0


@pytest.mark.parametrize("method", ["dempster", "fuzzy", "borenstein"])
def test_other_calculi_blur_their_own_layers(method):
    result = build_log(str(CORRIDOR), BuildOptions(method=method, frame="robot"))
    assert result.occupancy.shape == result.observed.shape and 0.0 <= result.occupancy.min()
    if method == "dempster":
        total = result.layers["m_occupied"] + result.layers["m_empty"] + result.layers["m_unknown"]
        np.testing.assert_allclose(total, 1.0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Bad values


def test_bad_values_are_one_line_errors(run, tmp_path):
    with pytest.raises(InputError, match="'robot.drift_per_metre' = -0.1 must be from 0 to 10"):
        build_log(str(CORRIDOR), BuildOptions(frame="robot", sets=("robot.drift_per_metre=-0.1",)))
    with pytest.raises(InputError, match="'robot.drift_per_metre' = 1000000000.0 must be from 0 to 10"):
        build_log(str(CORRIDOR), BuildOptions(frame="robot", sets=("robot.drift_per_metre=1e9",)))
    with pytest.raises(InputError, match="not one of world, robot"):
        BuildOptions(frame="robots")
    with pytest.raises(InputError, match="needs frame='robot'"):
        BuildOptions(window=10.0)
    out = tmp_path / "m"
    res = run("build", CORRIDOR, "--frame", "robot", "--set", "robot.drift_deg_per_turn=-1", "-o", out)
    one_line_error(res, "robot.drift_deg_per_turn", "must be from 0 to 360")
    res = run("build", CORRIDOR, "--frame", "robot", "--set", "robot.drift_per_metre='far'", "-o", out)
    one_line_error(res, "robot.drift_per_metre", "must be a number")
    res = run("build", CORRIDOR, "--frame", "robot", "-m", "tbf", "-o", out)
    one_line_error(res, "--frame robot", "tbf maps cannot be combined")
    res = run("build", CORRIDOR, "--window", "5", "-o", out)
    assert res.exit_code == 2 and "--window needs --frame robot" in res.stderr
    res = run("build", CORRIDOR, "--frame", "robot", "--decay", "0.1", "-o", out)
    assert res.exit_code == 2 and "--frame robot builds one map" in res.stderr
    res = run("build", CORRIDOR, "--frame", "robot", "--window", "0", "-o", out)
    assert res.exit_code == 2 and "--window" in res.stderr
    assert not list(tmp_path.iterdir())


def test_the_command_line_writes_a_robot_centred_map(run, tmp_path):
    res = run("build", CORRIDOR, "--frame", "robot", "-o", tmp_path / "robot")
    assert res.exit_code == 0, res.stderr
    assert "before the robot-frame window" in res.stderr
    yaml = (tmp_path / "robot.yaml").read_text()
    origin = [float(v) for v in yaml.split("origin: [")[1].split("]")[0].split(",")]
    assert origin[0] < -20.0 and -2.5 < origin[1] < -1.5 and origin[2] == 0.0  # the robot at (0, 0)
    report = json.loads((tmp_path / "robot.json").read_text())
    frame = report["robot_frame"]
    assert frame["time"] == pytest.approx(62.4) and frame["window_s"] == 60.0
    assert report["reader"]["skipped"]["before the robot-frame window"] == frame["before_window"] > 0
    sigmas = [band["sigma_m"] for band in frame["bands"]]
    assert sigmas[0] == 0.0 and sigmas == sorted(sigmas) and not frame["bands"][0]["blurred"]
    assert report["readings"]["total"] + frame["before_window"] == 5008  # every reading counted once
    assert report["timings"]["blur_s"] >= 0.0


def _dempster_band(grid, m_occupied: np.ndarray):
    m_u = 1.0 - m_occupied
    return dempster_map(grid, m_occupied, np.zeros_like(m_occupied), m_u, m_occupied > 0)


def test_the_grid_so_far_is_blurred_after_each_move_and_blurs_compose_by_variance():
    """[Moravec88]'s process: the accumulated grid blurred by each move's uncertainty, new readings
    inserted without blur.  Gaussian blurs compose by adding variances: evidence of the oldest band
    (variance 4 cells^2), blurred by 3 then by 1, is spread as by one blur of sigma 2."""
    grid = Grid(-3.0, -3.0, 0.1, 61, 61)
    delta = np.zeros(grid.shape)
    delta[30, 30] = 0.9
    vacuous = np.zeros(grid.shape)
    old, mid, new = (_dempster_band(grid, m) for m in (delta, vacuous, vacuous))
    r2 = 0.1**2  # one cell, m^2
    out = accumulate(Dempster, {}, [(old, 4 * r2, 0.0), (mid, 1 * r2, 0.0), (new, 0.0, 0.0)])
    once = blur(delta, 2.0)
    np.testing.assert_allclose(out.layers["m_occupied"], once, atol=2e-4 * once.max())
    np.testing.assert_allclose(out.layers["m_occupied"] + out.layers["m_unknown"], 1.0, atol=1e-9)
    # the newest band is inserted as it is: its own delta stays sharp on top
    out = accumulate(Dempster, {}, [(old, 4 * r2, 0.0), (_dempster_band(grid, delta), 0.0, 0.0)])
    assert out.layers["m_occupied"][30, 30] > 0.9


def test_log_odds_are_blurred_as_probabilities():
    """A wall (p 0.98) with free space (p 0.02) on one side and nothing known on the other, blurred:
    the expectation over the pose error is the mean probability, not the mean log-odds."""
    grid = Grid(0.0, 0.0, 0.1, 40, 40)
    p = np.full(grid.shape, 0.5)
    p[:, :20] = 0.02
    p[:, 20] = 0.98
    log_odds = np.log(p / (1 - p))
    m = MapResult(grid, "bayes", p.astype(np.float32), np.ones(grid.shape, bool), {"log_odds": log_odds})
    out = blurred_map(m, Bayes.neutral({"prior": 0.5}), 0.3, 0.0)  # 3 cells
    expected = blur(p, 3.0, 0.5)
    np.testing.assert_allclose(out.layers["log_odds"], np.log(expected / (1 - expected)), atol=1e-9)
    assert abs(out.layers["log_odds"][20, 20]) < abs(blur(log_odds, 3.0)[20, 20])  # nearer "unknown"


def test_a_robot_footprint_is_refused_not_dropped(run, tmp_path):
    """The bands are grids of their own: a footprint would be counted in each, so it is refused."""
    out = tmp_path / "m/"
    res = run("build", CORRIDOR, "--frame", "robot", "--footprint-radius", "0.25", "-o", out)
    assert res.exit_code == 2 and "--frame robot" in res.output
    res = run("build", CORRIDOR, "--frame", "robot", "--set", "robot.footprint_radius=0.25", "-o", out)
    one_line_error(res, "footprint goes into one grid", "--frame robot")
    assert not out.exists()

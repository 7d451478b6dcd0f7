"""Pose interpolation, range handling and the pose-change gate."""

import math

import numpy as np
import pytest

from certgrid.fusion import METHODS
from certgrid.fusion.pipeline import GateSpec, GridSpec, build_map, resolve_sensors
from certgrid.readers.base import InputError, Log, PoseTrack, Readings, Sensor


def test_pose_interpolation_linear_and_shortest_arc():
    track = PoseTrack(
        np.array([0.0, 2.0]),
        np.array([0.0, 2.0]),
        np.array([1.0, 3.0]),
        np.array([math.radians(170), math.radians(-170)]),
    )
    x, y, yaw, inside = track.at(np.array([1.0, 0.5, 3.0]))
    assert x[:2] == pytest.approx([1.0, 0.5]) and y[:2] == pytest.approx([2.0, 1.5])
    assert abs(yaw[0]) == pytest.approx(math.pi)  # through 180, not through 0
    assert math.degrees(yaw[1]) == pytest.approx(175.0)
    assert inside.tolist() == [True, True, False]


def sonar_log(times, ranges, pose_times=(0.0, 10.0), xs=(0.0, 10.0)):
    poses = PoseTrack(np.array(pose_times), np.array(xs, float), np.zeros(len(xs)), np.zeros(len(xs)))
    chunk = Readings.of(times, np.zeros(len(times)), ranges)
    return Log("t.csv", "csv", [Sensor("s")], poses, lambda: iter([chunk]))


SONAR = Sensor("s", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=math.radians(12.5), max_range=3.0, min_range=0.2)


def build(log, gate=GateSpec(0.0, 0.0), sensors=None):
    sensors = resolve_sensors(log.sensors, sensors or [SONAR], "t.csv")
    return build_map(log, sensors, METHODS["bayes"], {}, grid=GridSpec(0.1), gate=gate)


def test_pose_lookup_of_repeated_times_is_each_times_own():
    """A scan's beams share one time: the track is looked up once a run of equal times and the
    pose repeated, the same floats as looking up every time (outside the span, NaN, -0.0 too)."""
    rng = np.random.default_rng(3)
    track = PoseTrack(
        np.cumsum(rng.uniform(0.05, 0.2, 50)), rng.normal(size=50), rng.normal(size=50), rng.uniform(-3, 3, 50)
    )
    times = np.repeat(np.r_[-1.0, -0.0, 0.0, np.sort(rng.uniform(0, 9, 40)), np.nan, 99.0], rng.integers(1, 200, 45))
    assert len(times) > 2 * 45  # runs: looked up once each
    for got, want in zip(track.at(times), track._at(times)):
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype
    one_each = np.sort(rng.uniform(0, 9, 100))  # no run: looked up one by one
    for got, want in zip(track.at(one_each), track._at(one_each)):
        np.testing.assert_array_equal(got, want)


def test_drops_are_counted_by_reason():
    log = sonar_log([1, 2, 3, 4, 11], [1.0, 0.1, 3.0, np.inf, 1.0])
    r = build(log).info["readings"]
    assert r["used"] == 1
    assert r["discarded"] == {"outside pose span": 1, "below min range": 1, "no return (at or beyond max range)": 2}


def test_pose_change_gate_counts_robot_motion_per_sensor():
    # robot moves 1 m/s; readings every 0.05 s; gate 0.14 m -> every third reading passes
    times = np.arange(0, 1.0, 0.05)
    log = sonar_log(times, np.full(len(times), 1.0))
    r = build(log, gate=GateSpec(0.14, 10.0)).info["readings"]
    passed = [0]
    for k, t in enumerate(times):
        if t - times[passed[-1]] >= 0.14 - 1e-9:
            passed.append(k)
    assert r["used"] == len(passed)
    assert r["discarded"]["pose-change gate"] == len(times) - len(passed)


def test_laser_no_return_clears_without_marking():
    laser = Sensor("s", kind="laser", x=0.0, y=0.0, yaw=0.0, max_range=2.0, no_return="clear")
    log = sonar_log([1.0], [np.inf], pose_times=(0.0, 2.0), xs=(0.0, 0.0))
    res = build(log, sensors=[laser])
    occ, g = res.occupancy, res.grid
    i, j = g.cell_of(1.0, 0.0)
    assert occ[i, j] == pytest.approx(0.4, abs=1e-5)  # one miss: p_miss
    assert occ.max() == pytest.approx(0.5)  # nothing marked occupied
    log = sonar_log([1.0], [1.0], pose_times=(0.0, 2.0), xs=(0.0, 0.0))
    res = build(log, sensors=[laser])
    i, j = res.grid.cell_of(1.0, 0.0)
    assert res.occupancy[i, j] == pytest.approx(0.7, abs=1e-5)  # the end cell: p_hit


def test_reading_outside_pose_span_only_is_an_error():
    log = sonar_log([20.0, 30.0], [1.0, 1.0])
    with pytest.raises(InputError, match=r"t.csv: no reading falls inside the pose track's time span"):
        build(log)


def test_max_cells_counts_the_grid_as_built():
    """The box is grown to whole cells on the resolution's lattice before it is measured: a bound
    of the raw box's 20,790 cells let a 20,856-cell map through, and the error gave the raw size."""
    from certgrid.fusion.pipeline import plan_grid, seen_box

    log = sonar_log([1.0], [1.0], pose_times=(0.0, 10.0), xs=(0.03, 0.47))
    sensors = resolve_sensors(log.sensors, [SONAR], "t.csv")
    grid = plan_grid(log, sensors, GridSpec(0.1))
    cells = grid.width * grid.height
    x0, y0, x1, y1 = seen_box(log, sensors)
    raw = (x1 - x0 + 0.2) * (y1 - y0 + 0.2) / 0.1**2  # what the log saw, grown by one cell on each side
    assert cells > raw  # snapping grows it
    assert plan_grid(log, sensors, GridSpec(0.1), max_cells=cells) == grid
    with pytest.raises(InputError, match=f"{grid.width} x {grid.height} = {cells:,} cells"):
        plan_grid(log, sensors, GridSpec(0.1), max_cells=cells - 1)


def test_a_window_past_the_log_says_so(run, tmp_path):
    """--start after the last reading: the log holds readings, none in the window (it said 'the log
    holds no range readings')."""
    from conftest import ROOT

    log = ROOT / "sample_logs" / "corridor.csv"
    r = run("build", log, "--start", "100", "-o", f"{tmp_path}/")
    assert r.exit_code == 1
    assert (
        r.stderr.strip() == f"certgrid: {log}: no reading falls inside the --start/--end window (5,008 readings "
        f"outside it)"
    )


def test_a_window_gives_the_same_map_from_every_format():
    """The CSV reader now trims its pose track to --start/--end as the MCAP and bag readers do, so
    the map covers the window: it was the whole run's extent (316 x 66 cells, not 188 x 66)."""
    from conftest import CORRIDOR_TOML, SAMPLES, report_of

    from certgrid.fusion.build import BuildOptions, build_log

    grids = []
    for name in ("corridor.csv", "corridor.mcap", "corridor.bag"):
        options = BuildOptions(config_path=str(CORRIDOR_TOML), start=10.0, end=40.0)
        report = report_of(build_log(str(SAMPLES / name), options))
        grids.append((report["grid"], report["cells"]))
    assert grids[0] == grids[1] == grids[2]
    assert grids[0][0]["width"] == 190  # what the window saw (the whole run's is 279 cells wide)

"""A suspect map is said: warnings in the report and on stderr (exit 0), an error with --strict."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import ros_recording as rr
from test_readers_carmen import constant_stamp_lines, flaser_line

from certgrid.fusion.build import BuildOptions, build_from_arrays, build_log
from certgrid.fusion.suspect import SuspectMap, map_warnings, track_warnings
from certgrid.readers.base import PoseTrack, Sensor


def track(t, x, y=None, yaw=None) -> PoseTrack:
    t = np.asarray(t, np.float64)
    zeros = np.zeros(len(t))
    return PoseTrack(t, np.asarray(x, np.float64), zeros if y is None else y, zeros if yaw is None else yaw)


def test_a_plausible_track_has_no_warning():
    t = np.arange(50) * 0.1
    assert track_warnings(track(t, 0.05 * np.arange(50))) == []


def test_one_pose_or_one_time_for_many_poses():
    (one_pose,) = track_warnings(track(np.arange(20.0), np.zeros(20)))
    assert one_pose == "one distinct pose for 20 poses: the map is seen from one place"
    (one_time,) = track_warnings(track(np.zeros(20), 0.05 * np.arange(20)))
    assert one_time.startswith("1 distinct time stamp for 20 poses")


def test_a_pose_jump():
    x = 0.05 * np.arange(40)
    x[25:] += 7.0
    (jump,) = track_warnings(track(np.arange(40.0), x))
    assert jump.startswith("poses jump farther than the robot could move: 1 step over 1.00 m (the largest 7.05 m")


def test_most_no_returns_and_almost_no_occupied_cells():
    occ = np.full((100, 100), 0.2, np.float32)
    observed = np.ones((100, 100), bool)
    info = {"readings": {"total": 100, "used": 100, "discarded": {}}, "no_returns": 80}
    assert map_warnings(info, occ, observed) == [
        "most readings are no-returns (80 of 100): check max_range",
        "almost no occupied cells (0 of 10,000 observed)",
    ]
    occ[:, 50] = 0.9
    info["no_returns"] = 10
    assert map_warnings(info, occ, observed) == []


def test_a_laser_seeing_nothing_warns_and_strict_refuses():
    t = np.arange(30) * 0.1
    poses = np.column_stack([t, 0.05 * np.arange(30), np.zeros(30), np.zeros(30)])
    readings = (np.repeat(t, 5), np.zeros(150, np.int64), np.full(150, np.inf), np.tile(np.linspace(-1, 1, 5), 30))
    laser = Sensor("l", kind="laser", x=0.0, y=0.0, yaw=0.0, max_range=5.0, no_return="clear")
    result = build_from_arrays(poses, readings, [laser], BuildOptions(bounds=(-6, -6, 8, 6)))
    assert result.info["no_returns"] == 150
    assert result.info["warnings"] == [
        "most readings are no-returns (150 of 150): check max_range",
        f"almost no occupied cells (0 of {int(result.observed.sum()):,} observed)",
    ]
    with pytest.raises(SuspectMap, match="suspect map \\(strict\\): most readings are no-returns"):
        build_from_arrays(poses, readings, [laser], BuildOptions(bounds=(-6, -6, 8, 6), strict=True))


def test_command_line_warns_and_strict_exits_1(run, tmp_path):
    log = rr.write_carmen(tmp_path / "one.log", lines=constant_stamp_lines())
    res = run("build", log, "-f", "json", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 0, res.stderr
    warning = "time stamps unusable (1 distinct value for 12 scans): each scan at its own pose, in file order"
    assert f"certgrid: warning: {log}: {warning}" in res.stderr.splitlines()
    assert "readings used" in res.stderr and "time stamps unusable (1 distinct value for 12 scans)" in res.stderr
    report = json.loads((tmp_path / "out" / "one.json").read_text())
    assert report["warnings"] == [warning]
    assert report["time_stamps"]["problem"] == "1 distinct value for 12 scans"
    res = run("build", log, "--strict", "-f", "json", "-o", f"{tmp_path}/strict/")
    assert res.exit_code == 1
    assert f"{log}: suspect map (--strict): {warning}" in res.stderr
    assert not (tmp_path / "strict" / "one.json").exists()


def test_a_plausible_log_has_no_warning(tmp_path):
    lines = []
    for k in range(20):
        pose = (0.05 * k, 0.0, 0.0)
        ranges = [min(3.0 / max(math.cos(-math.pi / 2 + b * math.pi / 180), 1e-3), 7.5) for b in range(180)]
        lines.append(flaser_line(10.0 + 0.2 * k, ranges, pose=pose, odom=pose))
    result = build_log(str(rr.write_carmen(tmp_path / "ok.log", lines=lines)), BuildOptions(strict=True))
    assert result.info["warnings"] == [] and result.info["time_stamps"] is None


@pytest.mark.parametrize("parts, gated, warned", [(2, 5, True), (1, 5, False), (2, 0, False)])
def test_parts_with_the_gate_on_say_their_map_can_differ(parts, gated, warned):
    info = {
        "readings": {"total": 100, "discarded": {"pose-change gate": gated}},
        "engine": {"parts_with_readings": parts},
    }
    occupancy, observed = np.full(100, 0.9, np.float32), np.ones(100, bool)  # enough occupied cells
    said = [w for w in map_warnings(info, occupancy, observed) if "pose-change gate" in w]
    assert bool(said) == warned
    if warned:
        assert said[0].startswith(f"built in {parts} parts with the pose-change gate on ({gated} readings skipped)")


def test_no_returns_spread_over_many_ranges_are_said_to_look_like_returns():
    """A laser whose max range is too short: its no-returns spread from it to 30 m (real walls),
    against one whose no-returns are its code (one value, 81.83 m): only the first warns, its share
    counted against its own readings."""
    from certgrid.fusion.pipeline import _Counts

    sensors = [Sensor("short", "laser", max_range=10.0), Sensor("coded", "laser", max_range=20.0)]
    counts = _Counts(total=1000, of_sensor=np.array([600, 400]))  # each sensor's readings
    rng = np.random.default_rng(0)
    counts.beyond_max_range(np.zeros(300, np.int32), rng.uniform(10.0, 30.0, 300).astype(np.float32))
    counts.beyond_max_range(np.ones(300, np.int32), np.full(300, 81.83, np.float32))
    counts.beyond_max_range(np.ones(2, np.int32), np.array([np.inf, 1e30], np.float32))  # inf, and past 200 m
    spread = counts.spread_beyond(sensors)
    assert list(spread) == ["short"] and 250 < spread["short"]["readings"] <= 300 and spread["short"]["of"] == 600
    assert 10.0 <= spread["short"]["from_m"] < 10.5 and 29.5 < spread["short"]["to_m"] <= 30.0
    info = {"readings": {"total": 1000}, "beyond_max_range": spread}
    said = [w for w in map_warnings(info, np.full(100, 0.9, np.float32), np.ones(100, bool)) if "max range" in w]
    assert (
        len(said) == 1 and said[0].startswith("2") and "readings of short at or beyond its max range (10 m)" in said[0]
    )
    to = spread["short"]["to_m"]  # no one value stands out below it: no code to leave out
    assert said[0].endswith(f"(sensors.short.max_range = {to:g}, or --max-range {to:g}, keeps them)")
    spread["short"]["of"] = 100_000  # a few hundred of the sensor's 100,000: not worth a warning
    assert not [w for w in map_warnings(info, np.full(100, 0.9, np.float32), np.ones(100, bool)) if "max range" in w]


def test_several_sensors_with_spread_no_returns_are_one_warning():
    """Several scanners whose max range is too short: one line for all, each over 5 % of its own
    readings (a sensor of many holds a small share of the log's: against all readings none would count)."""
    spread = {
        f"laser{k}": {"readings": 40, "of": 400, "from_m": 3.0, "to_m": 11.5 + k / 10, "max_range_m": 3.0}
        for k in range(16)
    }
    info = {"readings": {"total": 6400}, "beyond_max_range": spread}
    said = [w for w in map_warnings(info, np.full(100, 0.9, np.float32), np.ones(100, bool)) if "max range" in w]
    assert said == [
        "640 readings of 16 sensors (laser0, laser1, laser2, ...) at or beyond their max range lie from 3 to 13 m, "
        "not at one no-return value: real returns? (max_range 13, or --max-range 13, keeps them)"
    ]


def test_sonar_no_returns_spread_over_ranges_are_not_warned_of():
    """A sonar's long readings are mostly specular and its short max range the model's choice."""
    from certgrid.fusion.pipeline import _Counts

    counts = _Counts(total=100, of_sensor=np.array([100]))
    counts.beyond_max_range(np.zeros(50, np.int32), np.linspace(3.0, 9.0, 50).astype(np.float32))
    assert counts.spread_beyond([Sensor("sonar0", "sonar", max_range=3.0)]) == {}


def test_the_suggested_max_range_keeps_the_returns_and_leaves_the_no_return_code_out():
    """A laser whose returns reach 50.8 m and whose no-return code is 51.15 m (the Edmonton log's): the
    warning suggests a max range at the returns' top, below the code, and names the code."""
    from certgrid.fusion.pipeline import _Counts

    counts = _Counts(total=2000, of_sensor=np.array([2000]))
    rng = np.random.default_rng(1)
    counts.beyond_max_range(np.zeros(600, np.int32), rng.uniform(10.0, 50.79, 600).astype(np.float32))
    counts.beyond_max_range(np.zeros(300, np.int32), np.full(300, 51.15, np.float32))
    spread = counts.spread_beyond([Sensor("flaser", "laser", max_range=10.0)])
    b = spread["flaser"]
    assert b["readings"] == 600 and b["to_m"] == 50.8 and b["code_m"] == 51.1
    info = {"readings": {"total": 2000}, "beyond_max_range": spread}
    (said,) = [w for w in map_warnings(info, np.full(100, 0.9, np.float32), np.ones(100, bool)) if "max range" in w]
    assert said.endswith(
        "(sensors.flaser.max_range = 50.8, or --max-range 50.8, keeps them "
        "and leaves out the no-return value near 51.1 m)"
    )

"""CARMEN text logs, plain and gzip (written here; the real Intel log when present)."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
import ros_recording as rr
from test_readers_mcap import assert_recording, readings

from certgrid.fusion.build import BuildOptions, build_log
from certgrid.readers import InputError, ReadOptions, open_log, sniff
from certgrid.readers.carmen import accepts, no_return_code, stamp_problem

INTEL = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "radish-intel" / "intel-corrected.log.gz"


def flaser_line(t: float, ranges, pose=(1.0, 2.0, 0.5), odom=(9.0, 9.0, 0.0)) -> str:
    fields = [
        "FLASER",
        str(len(ranges)),
        *map(repr, ranges),
        *map(repr, pose),
        *map(repr, odom),
        repr(t),
        "host",
        repr(t),
    ]
    return " ".join(fields)


@pytest.mark.parametrize("gz", [False, True])
def test_robotlaser_and_sonar_lines_give_the_recording(tmp_path, gz):
    path = rr.write_carmen(tmp_path / ("run.log.gz" if gz else "run.log"), gz=gz)
    assert sniff(str(path)).name == "carmen"
    log = open_log(str(path))
    assert log.format == "carmen"
    assert_recording(log)
    laser, s0, s1 = log.sensors
    assert (laser.name, laser.kind, laser.max_range, laser.x, laser.yaw) == ("robotlaser1", "laser", 8.0, 0.0, 0.0)
    assert laser.source["x"] == "laser pose is the robot pose (CARMEN)"
    assert (s0.name, s0.kind, s0.x, s0.y, s0.yaw, s0.half_angle) == ("sonar0", "sonar", 0.125, 0.0625, 0.5, 0.25)
    assert s1.yaw == -0.5
    assert log.pose_source == "ROBOTLASER1 laser pose fields"
    assert log.skipped == {"NaN range": 1, "comment lines": 2}
    by = {t["topic"]: t for t in log.topics}
    assert by["ROBOTLASER1"]["used_as"] == "readings" and by["ROBOTLASER1"]["count"] == 6
    assert by["ODOM"]["used_as"] == "skipped" and by["PARAM"]["used_as"] == "skipped"


def test_flaser_beams_poses_and_mount(tmp_path):
    ranges = [1.0 + k / 100 for k in range(180)]
    lines = [
        "# a comment",
        flaser_line(5.0, ranges, pose=(1.0, 2.0, 0.5)),
        "NEFF 15",
        flaser_line(6.0, [81.83] * 180, pose=(1.5, 2.0, 0.25)),
    ]
    path = rr.write_carmen(tmp_path / "f.log", lines=lines)
    log = open_log(str(path))
    got = readings(log)
    assert len(got["range"]) == 360 and log.reading_count == 360
    k = np.arange(180)
    np.testing.assert_allclose(got["bearing"][:180], -math.pi / 2 + k * math.pi / 180, atol=1e-6)
    assert got["bearing"][0] == np.float32(-math.pi / 2) and got["bearing"][90] == 0.0
    np.testing.assert_array_equal(got["range"][:180], np.array(ranges, np.float32))
    np.testing.assert_array_equal(got["time"], [5.0] * 180 + [6.0] * 180)
    # the laser pose fields are the robot pose, not the odom fields
    np.testing.assert_array_equal(log.poses.x, [1.0, 1.5])
    np.testing.assert_array_equal(log.poses.yaw, [0.5, 0.25])
    s = log.sensors[0]
    # no PARAM line: the line type's default max range (SICK no-return codes from 80 m)
    assert (s.name, s.kind, s.x, s.y, s.yaw, s.half_angle, s.max_range) == ("flaser", "laser", 0, 0, 0, 0, 80.0)
    assert s.source["max_range"].startswith("default for FLASER lines")
    assert log.skipped == {"comment lines": 1, "NEFF lines (not used)": 1}


def test_robotlaser_without_laser_type_field(tmp_path):
    with_type = [ln for ln in rr.carmen_lines() if ln.startswith("ROBOTLASER1")][0].split()
    without = " ".join([with_type[0]] + with_type[2:])
    log = open_log(str(rr.write_carmen(tmp_path / "r.log", lines=[without])))
    got = readings(log)
    np.testing.assert_array_equal(got["range"], np.array(rr.scan_ranges(0), np.float32))
    np.testing.assert_allclose(got["bearing"], rr.ANGLE_MIN + np.arange(5) * rr.ANGLE_INC)
    assert log.sensors[0].max_range == 8.0 and got["time"][0] == rr.scan_time(0)


def test_line_with_too_few_fields_is_bad_input(tmp_path):
    lines = rr.carmen_lines()[:4] + ["FLASER 180 1.0 2.0 3.0"]
    path = rr.write_carmen(tmp_path / "short.log", lines=lines)
    with pytest.raises(InputError, match=r"short\.log: line 5: FLASER needs at least 189 fields .* found 5"):
        open_log(str(path))
    path = rr.write_carmen(tmp_path / "short2.log", lines=["ODOM 1 2"])
    with pytest.raises(InputError, match=r"short2\.log: line 1: ODOM needs at least 8 fields"):
        open_log(str(path))


def test_field_that_is_not_a_number_is_bad_input(tmp_path):
    bad = flaser_line(1.0, [1.0] * 180).replace(" 1.0 ", " one ", 1)
    path = rr.write_carmen(tmp_path / "word.log", lines=[bad])
    with pytest.raises(InputError, match=r"word\.log: line 1: FLASER range: 'one' is not a number"):
        open_log(str(path))


@pytest.mark.parametrize("cut", [0.5, 0.9])
def test_a_truncated_gzip_log_names_the_line_its_text_ends_at(tmp_path, cut):
    """The text is read in large blocks; the line named is the first one gzip cannot give whole."""
    import gzip

    text = "\n".join(rr.carmen_lines() * 300) + "\n"  # 460 kB: two blocks of text
    data = gzip.compress(text.encode(), compresslevel=0, mtime=0)  # stored: the text's bytes in order
    path = tmp_path / "run.log.gz"
    path.write_bytes(data[: int(len(data) * cut)])
    whole = 0
    try:
        with gzip.open(path, "rt") as f:
            for line in f:
                whole += line.endswith("\n")
    except (OSError, EOFError):
        pass
    assert whole > 100
    with pytest.raises(InputError, match=rf"run\.log\.gz: line {whole + 1}: corrupt or truncated gzip"):
        list(open_log(str(path)).chunks())


def test_corrupt_gzip_is_bad_input(tmp_path):
    path = rr.write_carmen(tmp_path / "run.log.gz", gz=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 30])
    with pytest.raises(InputError, match=r"run\.log\.gz: line \d+: corrupt or truncated gzip"):
        log = open_log(str(path))
        list(log.chunks())


def test_pose_source_and_topics_options(tmp_path):
    path = str(rr.write_carmen(tmp_path / "run.log"))
    log = open_log(path, ReadOptions(pose_source="odom", topics=("sonar",)))
    assert log.pose_source == "ODOM pose fields" and [s.name for s in log.sensors] == ["sonar0", "sonar1"]
    assert len(readings(log)["range"]) == 12
    with pytest.raises(InputError, match=r"run\.log: pose source 'flaser': the log has no FLASER lines"):
        open_log(path, ReadOptions(pose_source="flaser"))
    with pytest.raises(InputError, match=r"run\.log: line type RLASER is not in the log"):
        open_log(path, ReadOptions(topics=("RLASER",)))


def test_sniffing():
    assert accepts("x.log", b"# CARMEN Logfile\nODOM 0 0 0 0 0 0 1 h 1\n")
    assert accepts("x.log", gzip.compress(b"PARAM a 1 h 0\nFLASER 0 0 0 0 0 0 0 1 h 1\n"))
    assert not accepts("x.csv", b"time,x,y,yaw\n0,0,0,0\n")
    assert not accepts("x.bin", b"\x89MCAP0\r\n")


def test_real_intel_log():
    if not INTEL.exists():
        pytest.skip(f"real data {INTEL} not present (../shared/realdata is not part of the repo)")
    log = open_log(str(INTEL))
    assert {t["topic"]: t["count"] for t in log.topics}["FLASER"] == 910
    assert len(log.poses) == 910 and log.reading_count == 910 * 180
    got = readings(log)
    assert len(got["range"]) == 910 * 180
    assert np.all(np.bincount(np.searchsorted(np.unique(got["time"]), got["time"])) == 180)
    assert got["bearing"].min() == pytest.approx(-math.pi / 2) and got["bearing"].max() == pytest.approx(
        math.radians(89)
    )
    assert got["range"].max() == pytest.approx(81.83)  # no return
    # its stamps run back at four scans: clock jumps, sorted back into time order (4 scans of 180 beams)
    assert not log.time_stamps and log.reordered == 4 * 180
    assert np.all(np.diff(log.poses.time) >= 0) and log.poses.time[0] == pytest.approx(32.9068)
    assert (log.poses.x[0], log.poses.y[0], log.poses.yaw[0]) == pytest.approx((0.600266, -0.0320327, -0.354665))
    assert log.skipped == {"comment lines": 2, "NEFF lines (not used)": 910}


def test_param_lines_give_max_range_and_mount(tmp_path):
    ranges = [2.0 + k / 100 for k in range(180)]
    same = (1.0, 2.0, 0.5)
    lines = [
        "PARAM robot_front_laser_max 10 nohost 0",
        "PARAM robot_frontlaser_offset 0.0 nohost 0",
        "PARAM robot_frontlaser_offset -0.04 nohost 0",  # the last one holds
        "PARAM robot_rear_laser_max 90 nohost 0",
        "PARAM robot_rearlaser_offset -0.2 nohost 0",
        flaser_line(1.0, ranges, pose=same, odom=same),
        flaser_line(1.0, ranges, pose=same, odom=same).replace("FLASER", "RLASER"),
        flaser_line(2.0, ranges, pose=(1.5, 2.0, 0.5), odom=(1.5, 2.0, 0.5)),
    ]
    log = open_log(str(rr.write_carmen(tmp_path / "p.log", lines=lines)))
    front, rear = log.sensors
    assert (front.max_range, front.x, front.y, front.yaw) == (10.0, -0.04, 0.0, 0.0)
    assert front.source["max_range"] == "PARAM robot_front_laser_max 10"
    assert front.source["x"].startswith("PARAM robot_frontlaser_offset -0.04")
    # over the SICK no-return codes' 80 m: capped there; the rear laser faces back
    assert (rear.max_range, rear.x, rear.yaw) == (80.0, -0.2, math.pi)
    assert log.params["robot_front_laser_max"] == "10"
    # a PARAM a sensor is built from, given twice with other values, is said; an unused one or a repeat is not
    assert log.warnings == [
        "PARAM robot_frontlaser_offset is given 2 times with different values (0.0 at line 2, -0.04 at line 3): "
        "the last is used"
    ]
    quiet = [lines[0], lines[0], "PARAM robot_width 0.5 nohost 0", "PARAM robot_width 0.6 nohost 0", *lines[3:]]
    assert open_log(str(rr.write_carmen(tmp_path / "q.log", lines=quiet))).warnings == []


def test_param_offset_is_not_applied_where_the_line_gives_the_laser_pose(tmp_path):
    lines = ["PARAM robot_frontlaser_offset 0.3 nohost 0", flaser_line(1.0, [2.0] * 180)]  # odom pose differs
    s = open_log(str(rr.write_carmen(tmp_path / "p.log", lines=lines))).sensors[0]
    assert (s.x, s.y, s.yaw) == (0.0, 0.0, 0.0)


def test_no_return_code_is_the_spike_at_the_top_of_the_ranges():
    bins = np.zeros(1000, np.int64)
    bins[10:300] = 50  # returns up to 30 m
    assert no_return_code(bins) is None
    bins[327] = 900  # 32.767 m, a no-return code
    assert no_return_code(bins) == pytest.approx(32.6)
    bins[818] = 3  # a few stray long readings are no spike
    assert no_return_code(bins) is None
    assert no_return_code(None) is None


def test_stamp_problem():
    assert stamp_problem([1.0, 2.0, 3.0]) is None
    assert stamp_problem([0.0] * 5) == "1 distinct value for 5 scans"
    assert stamp_problem([1e9, 1e9, 1e9 + 10, 1e9 + 10]) == "2 distinct values for 4 scans"
    assert stamp_problem([1.0, 3.0, 2.0]) == "not increasing at 1 of 3 scans"
    assert stamp_problem([5.0]) is None


def constant_stamp_lines(n: int = 12, stamp: float = 0.0) -> list[str]:
    """A robot driving along x in front of a wall 3 m ahead, every FLASER line at one stamp."""
    lines = []
    for k in range(n):
        pose = (0.1 * k, 0.3 * math.sin(k), 0.05 * k)
        lines.append(flaser_line(stamp, [3.0 + 0.01 * b for b in range(180)], pose=pose, odom=pose))
    return lines


def test_unusable_stamps_keep_file_order_and_own_poses(tmp_path):
    broken = constant_stamp_lines()
    log = open_log(str(rr.write_carmen(tmp_path / "b.log", lines=broken)))
    assert log.time_stamps["problem"] == "1 distinct value for 12 scans"
    assert log.warnings == [
        "time stamps unusable (1 distinct value for 12 scans): each scan at its own pose, in file order"
    ]
    np.testing.assert_array_equal(log.poses.x, [0.1 * k for k in range(12)])
    got = readings(log)
    assert len(np.unique(got["time"])) == 12  # one time a scan
    rewritten = [
        flaser_line(100.0 + 0.37 * k, [3.0 + 0.01 * b for b in range(180)], pose=p, odom=p)
        for k, p in enumerate((0.1 * k, 0.3 * math.sin(k), 0.05 * k) for k in range(12))
    ]
    fixed = rr.write_carmen(tmp_path / "f.log", lines=rewritten)
    a = build_log(str(tmp_path / "b.log"), BuildOptions(resolution=0.1))
    b = build_log(str(fixed), BuildOptions(resolution=0.1))
    assert a.info["time_stamps"]["problem"] and b.info["time_stamps"] is None
    assert a.grid == b.grid
    np.testing.assert_array_equal(a.occupancy, b.occupancy)


def test_unplaced_laser_error_names_the_keys_that_fix_it(tmp_path):
    lines = [flaser_line(1.0, [2.0] * 180), flaser_line(2.0, [2.0] * 180).replace("FLASER", "RLASER")]
    path = rr.write_carmen(tmp_path / "r.log", lines=lines)
    with pytest.raises(InputError) as err:
        build_log(str(path))
    text = str(err.value)
    assert "sensor 'rlaser'" in text and "[sensors.rlaser]" in text and "x, y, yaw_deg" in text
    assert "robot" not in err.value.params and "robot=NAME" not in text  # no preset has an rlaser

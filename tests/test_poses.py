"""Poses from another log (--poses): the TIAGo sonar bag has none of its own."""

import numpy as np
import pytest
from conftest import CORRIDOR, CORRIDOR_TOML, SONAR_TOML, TIAGO, TIAGO_SONARS, files_in, write

from certgrid.fusion.build import BuildOptions, build_log


def test_poses_from_another_log_give_the_same_map(tmp_path):
    """corridor.csv split into a readings-only and a poses-only CSV builds the same map."""
    lines = CORRIDOR.read_text().splitlines()
    header, rows = lines[0].split(","), [r.split(",") for r in lines[1:]]
    col = {name: k for k, name in enumerate(header)}
    readings = [r for r in rows if r[col["sensor"]]]
    poses = [r for r in rows if r[col["x"]]]
    write(
        tmp_path / "readings.csv",
        "time,sensor,range\n" + "".join(f"{r[col['time']]},{r[col['sensor']]},{r[col['range']]}\n" for r in readings),
    )
    write(
        tmp_path / "track.csv",
        "time,x,y,yaw\n" + "".join(f"{r[col['time']]},{r[col['x']]},{r[col['y']]},{r[col['yaw']]}\n" for r in poses),
    )
    whole = build_log(str(CORRIDOR))
    split = build_log(
        str(tmp_path / "readings.csv"),
        BuildOptions(config_path=str(CORRIDOR_TOML), poses_from=str(tmp_path / "track.csv")),
    )
    np.testing.assert_array_equal(whole.occupancy, split.occupancy)


def test_a_log_without_poses_says_so(tmp_path, run):
    log = write(tmp_path / "r.csv", "time,sensor,range\n0,s0,1.0\n")
    cfg = write(tmp_path / "r.toml", SONAR_TOML)
    res = run("build", log, "-c", cfg, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and "holds no robot poses" in res.stderr and "--poses" in res.stderr
    assert files_in(tmp_path / "out") == []


@pytest.mark.skipif(not TIAGO.is_dir(), reason="../shared/realdata/tiago-ros1 is not on this machine")
def test_tiago_sonar_with_odometry_fails_cleanly(tmp_path, run):
    """The two TIAGo bags were recorded minutes apart: no sonar reading falls in the odometry's span."""
    cfg = write(tmp_path / "tiago.toml", TIAGO_SONARS)
    res = run("build", TIAGO / "sonar.bag", "-c", cfg, "--poses", TIAGO / "odometry.bag", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and str(TIAGO / "sonar.bag") in err
    assert "no reading falls inside the pose track's time span" in err
    assert files_in(tmp_path / "out") == []


def test_no_poses_is_said_before_the_sensors_a_config_would_place(tmp_path, run):
    """A log without poses and without a config for its sensors: the poses are the blocker (no config
    would make a map of it), so that is the one line, not the config tables to write."""
    log = write(tmp_path / "r.csv", "time,sensor,range\n0,s0,1.0\n1,s1,1.5\n")
    res = run("build", log, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and res.stderr.count("\n") == 1
    assert "holds no robot poses" in res.stderr and "not configured" not in res.stderr
    assert files_in(tmp_path) == [log.name]


def test_a_log_of_poses_alone_points_to_poses_from(tmp_path, run):
    log = write(tmp_path / "track.csv", "time,x,y,yaw\n0,0,0,0\n1,1,0,0\n")
    res = run("build", log, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    assert (
        res.stderr.strip()
        == f"certgrid: {log}: the log holds no range readings (its poses can place another log's: --poses LOG)"
    )


def test_a_pose_source_for_a_csv_log_is_refused(tmp_path, run):
    """A CSV log has one pose source, its columns: --pose-source is not silently ignored."""
    res = run("build", CORRIDOR, "--pose-source", "/odom", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"certgrid: {CORRIDOR}: a CSV log's poses are its x, y, yaw columns: "
        "--pose-source '/odom' has none to choose from"
    )
    assert files_in(tmp_path) == []

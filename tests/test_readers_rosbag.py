"""ROS 1 bags and ROS 2 bag folders (real files from rosbags' writers, and the TIAGo bags)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import ros_recording as rr
from test_readers_mcap import assert_recording, readings

from certgrid.readers import InputError, ReadOptions, open_log, sniff

REALDATA = Path(__file__).parents[1] / ".." / "shared" / "realdata"
TIAGO = REALDATA / "tiago-ros1"


def tiago(name: str) -> str:
    path = TIAGO / name
    if not path.exists():
        pytest.skip(f"real data {path} not present (../shared/realdata is not part of the repo)")
    return str(path)


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_ros1_bag_gives_the_recording(tmp_path, compression):
    path = rr.write_bag1(tmp_path / "run.bag", compression=compression)
    assert sniff(str(path)).name == "rosbag"
    log = open_log(str(path))
    assert log.format == "ros1 bag"
    assert_recording(log)
    s0 = log.sensors[1]
    assert (s0.name, s0.x, s0.y, s0.yaw) == ("sonar0", 0.125, 0.0625, pytest.approx(0.5))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_gives_the_recording(tmp_path, storage):
    folder = rr.write_bag2(tmp_path / "run", storage=storage)
    assert sniff(str(folder)).name == "rosbag"
    log = open_log(str(folder))
    assert log.format == "ros2 bag"
    assert_recording(log)
    assert {t["topic"]: t["used_as"] for t in log.topics} == {
        "/tf_static": "mounts",
        "/odom": "poses",
        "/scan": "readings",
        "/sonar": "readings",
    }


def test_db3_file_stands_for_its_folder(tmp_path):
    folder = rr.write_bag2(tmp_path / "run", storage="sqlite3")
    db3 = next(folder.glob("*.db3"))
    assert sniff(str(db3)).name == "rosbag"
    assert_recording(open_log(str(db3)))


def test_ros1_bag_without_bag_suffix(tmp_path):
    path = rr.write_bag1(tmp_path / "run.bag")
    other = tmp_path / "recording.dat"
    os.rename(path, other)
    assert sniff(str(other)).name == "rosbag"
    assert_recording(open_log(str(other)))


def test_every_format_gives_the_same_arrays(tmp_path):
    """One recording as .mcap, ROS 1 bag, ROS 2 sqlite3, ROS 2 mcap and CARMEN: the same arrays."""
    paths = {
        "mcap": rr.write_mcap(tmp_path / "run.mcap"),
        "ros1": rr.write_bag1(tmp_path / "run.bag"),
        "ros2-sqlite3": rr.write_bag2(tmp_path / "sqlite", storage="sqlite3"),
        "ros2-mcap": rr.write_bag2(tmp_path / "mcapbag", storage="mcap"),
        "carmen": rr.write_carmen(tmp_path / "run.log"),
    }
    logs = {k: open_log(str(p)) for k, p in paths.items()}
    ref = readings(logs["mcap"])
    ref_poses = logs["mcap"].poses
    for name, log in logs.items():
        got = readings(log)
        for f in ("time", "sensor", "range", "bearing"):
            np.testing.assert_array_equal(got[f], ref[f], err_msg=f"{name} {f}")
        np.testing.assert_array_equal(log.poses.time, ref_poses.time, err_msg=name)
        np.testing.assert_array_equal(log.poses.x, ref_poses.x, err_msg=name)
        np.testing.assert_array_equal(log.poses.y, ref_poses.y, err_msg=name)
        # ROS stores a quaternion, CARMEN the angle: yaw agrees to rounding
        np.testing.assert_allclose(log.poses.yaw, ref_poses.yaw, rtol=0, atol=1e-15, err_msg=name)
        mounts = [(s.kind, s.x, s.y, s.yaw, s.half_angle) for s in log.sensors]
        assert mounts == [
            (s.kind, s.x, s.y, pytest.approx(s.yaw, abs=1e-15), s.half_angle) for s in logs["mcap"].sensors
        ], name
        assert log.reading_count == 41 and log.skipped.get("NaN range") == 1


def test_corrupt_chunk_is_bad_input(tmp_path):
    path = rr.write_bag1(tmp_path / "broken.bag", compression="bz2")
    data = bytearray(path.read_bytes())
    data[4096 + 500 : 4096 + 540] = b"\0" * 40  # inside the first (compressed) chunk
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"broken\.bag: corrupt bag data"):
        log = open_log(str(path))
        list(log.chunks())


def test_truncated_bag_is_bad_input(tmp_path):
    path = rr.write_bag1(tmp_path / "cut.bag")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.bag: "):
        log = open_log(str(path))
        list(log.chunks())


def test_unknown_type_on_selected_topic_is_bad_input(tmp_path):
    recs = rr.recording(rr.ROS2) + [
        ("/battery", "std_msgs/msg/Float32", 10**11, rr.ROS2.types["std_msgs/msg/Float32"](data=0.5))
    ]
    folder = str(rr.write_bag2(tmp_path / "bat", recs))
    assert {t["topic"]: t["used_as"] for t in open_log(folder).topics}["/battery"] == "skipped"
    with pytest.raises(InputError, match=r"bat: topic /battery: message type std_msgs/Float32 is not"):
        open_log(folder, ReadOptions(topics=("/battery",)))


def test_zero_beam_scan_in_a_bag_is_bad_input(tmp_path):
    recs = [("/front_scan", "sensor_msgs/msg/LaserScan", 10**9, rr.scan_msg(rr.ROS1, 1.0, "laser", []))]
    path = rr.write_bag1(tmp_path / "zero.bag", recs)
    with pytest.raises(InputError, match=r"zero\.bag: topic /front_scan: .*zero beams"):
        open_log(str(path))


def test_not_a_bag(tmp_path):
    path = tmp_path / "fake.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + b"\x01" * 100)
    with pytest.raises(InputError, match=r"fake\.bag: not a readable bag"):
        open_log(str(path))


# ---------------------------------------------------------------------------
# Real TIAGo bags


def test_tiago_sonar_bag():
    log = open_log(tiago("sonar.bag"))
    assert log.format == "ros1 bag" and log.reading_count == 609
    assert [s.name for s in log.sensors] == ["base_sonar_01_link", "base_sonar_02_link", "base_sonar_03_link"]
    for s in log.sensors:
        assert (s.kind, s.topic, s.frame_id) == ("sonar", "/sonar_base", s.name)
        assert s.half_angle == pytest.approx(0.25)  # field of view 0.5 rad, full cone
        assert (s.min_range, s.max_range) == (0.02, 1.0)
        assert (s.x, s.y, s.yaw) == (None, None, None)  # no /tf in the bag
    got = readings(log)
    assert len(got["range"]) == 609
    assert np.bincount(got["sensor"]).tolist() == [203, 203, 203]
    assert np.mean(got["range"] == np.float32(1.0)) > 0.5  # most readings are 1.0 (no echo)
    assert np.all(np.diff(got["time"]) >= 0)
    assert got["time"][0] == pytest.approx(1744122933.178, abs=1e-3)
    assert len(log.poses) == 0 and log.pose_source is None


def test_tiago_scan_and_odometry_bags():
    scan = open_log(tiago("scan_lidar.bag"))
    assert scan.topics == [
        {
            "topic": "/scan",
            "type": "sensor_msgs/LaserScan",
            "count": 274,
            "used_as": "readings",
            "readings": scan.reading_count,
        }
    ]
    laser = scan.sensors[0]
    assert (laser.name, laser.kind, laser.min_range, laser.max_range) == ("base_laser_link", "laser", 0.05, 10.0)
    got = readings(scan)
    beams = len(got["range"]) + sum(scan.skipped.values())
    assert beams % 274 == 0  # every scan has the same beam count
    assert got["bearing"].min() == pytest.approx(-1.6581335, abs=1e-6)
    assert np.all(np.isfinite(got["range"]) | np.isposinf(got["range"]))
    odom = open_log(tiago("odometry.bag"))
    assert len(odom.poses) == 1301 and odom.pose_source == "/mobile_base_controller/odom (nav_msgs/Odometry)"
    assert odom.poses.x[0] == pytest.approx(-0.008513779239737182)
    assert odom.poses.yaw[0] == pytest.approx(2 * math.atan2(-0.49217862625638675, 0.8704942273538498))
    assert np.all(np.diff(odom.poses.time) >= 0)


def test_rosbags_causes_are_said_as_text_not_as_tuples():
    from rosbags.rosbag1 import ReaderError

    from certgrid.readers.rosbag import _message

    err = ReaderError(f"Bag index looks damaged: {('Header could not be read from file.',)}")  # as rosbags says it
    assert _message(err) == "Bag index looks damaged: Header could not be read from file."

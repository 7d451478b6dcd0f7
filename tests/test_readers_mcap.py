"""The MCAP reader and the shared ROS message semantics (real files from mcap's Writer)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import ros_recording as rr
from mcap.reader import make_reader
from mcap.writer import Writer

from certgrid.readers import InputError, ReadOptions, open_log, sniff
from certgrid.readers.mcaplog import McapSource
from certgrid.readers.rosdecode import decode_readings

ROS2, ROS1 = rr.ROS2, rr.ROS1


def readings(log):
    chunks = list(log.chunks())
    if not chunks:
        return {f: np.zeros(0) for f in ("time", "sensor", "range", "bearing")}
    return {f: np.concatenate([getattr(c, f) for c in chunks]) for f in ("time", "sensor", "range", "bearing")}


def assert_recording(log):
    """The readings and poses of ros_recording's run, exactly."""
    exp = rr.expected()
    got = readings(log)
    for f in ("time", "sensor", "range", "bearing"):
        np.testing.assert_array_equal(got[f], exp[f], err_msg=f)
    assert got["time"].dtype == np.float64 and got["sensor"].dtype == np.int32
    assert got["range"].dtype == np.float32 and got["bearing"].dtype == np.float32
    poses = np.stack([log.poses.time, log.poses.x, log.poses.y, log.poses.yaw], axis=1)
    np.testing.assert_allclose(poses, exp["poses"], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "variant",
    [
        dict(compression="zstd"),
        dict(compression="lz4"),
        dict(compression="none"),
        dict(chunked=False, compression="none"),
        dict(summary=False),
        dict(summary=False, chunked=False),
        dict(ros1=True),
        dict(ros1=True, compression="lz4"),
    ],
)
def test_mcap_variants_give_the_recording(tmp_path, variant):
    path = rr.write_mcap(tmp_path / "run.mcap", **variant)
    assert sniff(str(path)).name == "mcap"
    log = open_log(str(path))
    assert log.format == "mcap"
    assert_recording(log)
    assert log.reading_count == len(rr.expected()["time"]) == 41
    assert log.skipped == {"NaN range": 1}
    assert log.pose_source == "/odom (nav_msgs/Odometry)"


def test_sensors_from_the_log_and_tf_static(tmp_path):
    log = open_log(str(rr.write_mcap(tmp_path / "run.mcap")))
    laser, s0, s1 = log.sensors
    assert (laser.name, laser.kind, laser.half_angle, laser.min_range, laser.max_range) == (
        "base_link",
        "laser",
        0.0,
        0.05,
        8.0,
    )
    assert (laser.x, laser.y, laser.yaw) == (0.0, 0.0, 0.0)  # the scan is in the pose frame
    assert (s0.name, s0.kind, s0.topic, s0.frame_id) == ("sonar0", "sonar", "/sonar", "sonar0")
    assert s0.half_angle == pytest.approx(rr.SONAR_FOV / 2)  # field_of_view is the full cone
    assert (s0.min_range, s0.max_range) == (0.02, 3.0)
    assert (s0.x, s0.y) == pytest.approx(rr.SONARS["sonar0"][:2]) and s0.yaw == pytest.approx(0.5)
    assert s1.yaw == pytest.approx(-0.5) and s1.y == pytest.approx(-0.0625)
    assert s0.source["x"] == "tf_static base_link -> sonar0"
    assert s0.source["half_angle"] == "log /sonar (field_of_view / 2)"
    assert s0.source["kind"] == "log /sonar (radiation_type 0)"


def test_topics_listed_with_their_use(tmp_path):
    log = open_log(str(rr.write_mcap(tmp_path / "run.mcap")))
    by = {t["topic"]: t for t in log.topics}
    assert by["/scan"] == {
        "topic": "/scan",
        "type": "sensor_msgs/LaserScan",
        "count": 6,
        "used_as": "readings",
        "readings": 29,
    }
    assert by["/sonar"]["count"] == 12 and by["/sonar"]["readings"] == 12
    assert by["/odom"]["used_as"] == "poses" and by["/tf_static"]["used_as"] == "mounts"


def test_chunks_are_bounded_and_re_iterable(tmp_path):
    log = open_log(str(rr.write_mcap(tmp_path / "run.mcap")), ReadOptions(chunk_size=5))
    first = list(log.chunks())
    assert len(first) >= 5 and all(len(c) <= 5 + 5 for c in first)  # about chunk_size (a scan has 5 beams)
    again = list(log.chunks())
    assert [len(c) for c in first] == [len(c) for c in again]
    assert_recording(log)
    for c in first:
        assert np.all(np.diff(c.time) >= 0)


def test_time_window_and_topic_selection(tmp_path):
    path = str(rr.write_mcap(tmp_path / "run.mcap"))
    log = open_log(path, ReadOptions(start=0.5, end=1.5, topics=("/sonar",)))
    got = readings(log)
    assert np.all((got["time"] >= rr.T0 + 0.5) & (got["time"] <= rr.T0 + 1.5))
    np.testing.assert_array_equal(got["time"], [100.75, 100.75, 101.25, 101.25])
    assert log.reading_count == 4 and [s.name for s in log.sensors] == ["sonar0", "sonar1"]
    assert log.skipped["outside the start/end window"] == 8
    # poses in the window plus one either side, for interpolation at the edges
    np.testing.assert_array_equal(log.poses.time, [100.0, 100.5, 101.0, 101.5, 102.0])
    by = {t["topic"]: t for t in log.topics}
    assert by["/scan"]["used_as"] == "skipped" and "not selected" in by["/scan"]["why"]


def _one_topic(tmp_path, records, **kw):
    return open_log(str(rr.write_mcap(tmp_path / "t.mcap", records, **kw)))


@pytest.mark.parametrize("ros1", [False, True])
def test_range_semantics(tmp_path, ros1):
    store = ROS1 if ros1 else ROS2
    values = [1.0, math.nan, -math.inf, math.inf, 0.01, 5.0, -1.0]
    recs = [
        (
            "/ir",
            "sensor_msgs/msg/Range",
            10**9 * (i + 1),
            rr.range_msg(store, 50.0 + i, "ir_front" if i % 2 else "ir_back", v, radiation=1, fov=0.1, lo=0.05, hi=2.0),
        )
        for i, v in enumerate(values)
    ]
    recs.append(("/ir", "sensor_msgs/msg/Range", 9 * 10**9, rr.range_msg(store, 0.0, "ir_back", 1.5, radiation=1)))
    log = _one_topic(tmp_path, recs, ros1=ros1)
    got = readings(log)
    # NaN, -inf and negative dropped; +inf and out-of-band values kept
    np.testing.assert_array_equal(got["range"], np.array([1.5, 1.0, np.inf, 0.01, 5.0], np.float32))
    np.testing.assert_array_equal(got["time"], [9.0, 50.0, 53.0, 54.0, 55.0])  # zero stamp: log time
    assert log.skipped == {"NaN range": 1, "range -inf (object too close)": 1, "negative range": 1}
    names = [s.name for s in log.sensors]
    assert names == ["ir_back", "ir_front"]
    assert [names[i] for i in got["sensor"]] == ["ir_back", "ir_back", "ir_front", "ir_back", "ir_front"]
    s = log.sensors[0]
    assert (s.kind, s.half_angle, s.min_range, s.max_range) == ("infrared", 0.05, 0.05, 2.0)
    assert log.topics[0]["stamp_zero"] == 1


@pytest.mark.parametrize("ros1", [False, True])
def test_laserscan_bearings_and_drops(tmp_path, ros1):
    store = ROS1 if ros1 else ROS2
    ranges = [1.0, math.nan, math.inf, -math.inf, 2.5]
    recs = [
        (
            "/scan",
            "sensor_msgs/msg/LaserScan",
            10**9,
            rr.scan_msg(store, 7.5, "laser", ranges, angle_min=-1.0, angle_inc=0.5),
        )
    ]
    log = _one_topic(tmp_path, recs, ros1=ros1)
    got = readings(log)
    np.testing.assert_array_equal(got["range"], np.array([1.0, np.inf, 2.5], np.float32))
    np.testing.assert_allclose(got["bearing"], [-1.0, 0.0, 1.0])
    assert np.all(got["time"] == 7.5)
    assert log.skipped == {"NaN range": 1, "range -inf (object too close)": 1}
    assert log.sensors[0].kind == "laser" and log.sensors[0].half_angle == 0.0


def test_laserscan_with_zero_beams_is_bad_input(tmp_path):
    recs = [("/scan", "sensor_msgs/msg/LaserScan", 10**9, rr.scan_msg(ROS2, 1.0, "laser", []))]
    path = rr.write_mcap(tmp_path / "empty.mcap", recs)
    with pytest.raises(InputError, match=r"empty\.mcap: topic /scan: LaserScan .* zero beams"):
        open_log(str(path))


@pytest.mark.parametrize(
    "msgtype,make",
    [
        ("sensor_msgs/msg/Range", lambda s, i: rr.range_msg(s, 10 + i * 0.25, f"s{i % 3}", 0.5 + i / 64)),
        (
            "sensor_msgs/msg/LaserScan",
            lambda s, i: rr.scan_msg(s, 10 + i * 0.25, f"l{i % 2}", [0.5 + i / 8, math.inf, math.nan, 1.0]),
        ),
    ],
)
@pytest.mark.parametrize("ros1", [False, True])
def test_bulk_decoder_agrees_with_rosbags(tmp_path, msgtype, make, ros1):
    store = ROS1 if ros1 else ROS2
    recs = [("/t", msgtype, 10**9 + i, make(store, i)) for i in range(40)]
    path = rr.write_mcap(tmp_path / "b.mcap", recs, ros1=ros1)
    topic = McapSource(str(path)).topics[0]
    assert topic.bulk
    raws = [rr.serialize(store, m, msgtype) for _t, _m, _ns, m in recs]
    ns = np.array([r[2] for r in recs], np.int64)
    fast = decode_readings(str(path), topic, raws, ns)
    slow = decode_readings(str(path), topic, raws, ns, bulk=False)
    assert sorted(fast.frames) == sorted(slow.frames)
    names_fast = np.array(fast.frames)[fast.frame]
    names_slow = np.array(slow.frames)[slow.frame]
    np.testing.assert_array_equal(names_fast, names_slow)
    for f in ("time", "range", "bearing"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(slow, f))
    assert fast.dropped == slow.dropped
    assert len(fast.time) == (40 if msgtype.endswith("Range") else 120)


def test_pointcloud_points_keep_their_height(tmp_path):
    """Each point becomes a reading (range, bearing) with its sensor-frame z kept; the height band is
    applied after the 3-D mount, in the base frame (tests/test_mounts.py), so the reader drops only NaN."""
    pts = [(1.0, 0.0, 0.1), (0.0, 2.0, 0.2), (3.0, 4.0, 5.0), (math.nan, 0.0, 0.0), (-1.0, -1.0, -0.5)]
    recs = [("/points", "sensor_msgs/msg/PointCloud2", 10**9, rr.cloud_msg(ROS2, 3.0, "lidar", pts))]
    log = open_log(str(rr.write_mcap(tmp_path / "c.mcap", recs)))
    got = readings(log)
    np.testing.assert_allclose(got["range"], [1.0, 2.0, 5.0, math.sqrt(2)], rtol=1e-6)
    np.testing.assert_allclose(got["bearing"], [0.0, math.pi / 2, math.atan2(4.0, 3.0), -3 * math.pi / 4], rtol=1e-6)
    np.testing.assert_allclose(np.concatenate([c.z for c in log.chunks()]), [0.1, 0.2, 5.0, -0.5], rtol=1e-6)
    assert log.sensors[0].kind == "points" and log.skipped == {"NaN point": 1}


def _tf_records(store):
    recs = [
        (
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            10**9,
            rr.tf_msg(
                store,
                [
                    rr.transform(store, 1.0, "base_footprint", "base_link", 0.0, 0.0, 0.0),
                    rr.transform(store, 1.0, "base_link", "laser", 0.25, 0.0, math.pi),
                ],
            ),
        )
    ]
    for k in range(5):
        t = 10.0 + k
        tr = [rr.transform(store, t, "odom", "base_footprint", 1.0 * k, 0.0, 0.0)]
        if k in (0, 4):
            tr.append(rr.transform(store, t, "map", "odom", 0.0, 2.0, math.pi / 2))
        recs.append(("/tf", "tf2_msgs/msg/TFMessage", int(t * 1e9), rr.tf_msg(store, tr)))
        recs.append(("/odom", "nav_msgs/msg/Odometry", int(t * 1e9) + 1, rr.odometry_msg(store, t, 1.0 * k, 0, 0)))
        recs.append(("/scan", "sensor_msgs/msg/LaserScan", int(t * 1e9) + 2, rr.scan_msg(store, t, "laser", [1.0])))
    return recs


def test_tf_chain_is_the_default_pose_source(tmp_path):
    path = str(rr.write_mcap(tmp_path / "tf.mcap", _tf_records(ROS2)))
    log = open_log(path)
    assert log.pose_source == "/tf (map -> odom -> base_footprint)"
    assert log.frame == "map"  # the map is in the tf tree's root frame
    np.testing.assert_allclose(log.poses.time, [10, 11, 12, 13, 14])
    # map -> odom turns by 90 degrees and shifts by 2 m in y: odom x becomes map y
    np.testing.assert_allclose(log.poses.x, [0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(log.poses.y, [2, 3, 4, 5, 6])
    np.testing.assert_allclose(log.poses.yaw, math.pi / 2)
    laser = log.sensors[0]
    assert laser.x == pytest.approx(0.25) and abs(laser.yaw) == pytest.approx(math.pi)
    assert laser.source["x"] == "tf_static base_footprint -> laser"
    by = {t["topic"]: t for t in log.topics}
    assert by["/tf"]["used_as"] == "poses" and by["/odom"]["used_as"] == "skipped"
    assert "pose source is /tf" in by["/odom"]["why"]


def test_pose_source_option(tmp_path):
    path = str(rr.write_mcap(tmp_path / "tf.mcap", _tf_records(ROS2)))
    log = open_log(path, ReadOptions(pose_source="/odom"))
    assert log.pose_source == "/odom (nav_msgs/Odometry)"
    assert log.frame == "odom"  # the odometry messages' header.frame_id
    np.testing.assert_allclose(log.poses.x, [0, 1, 2, 3, 4]) and np.testing.assert_allclose(log.poses.y, 0)
    with pytest.raises(InputError, match=r"tf\.mcap: pose source /nope is not a pose topic .*candidates: /odom, /tf"):
        open_log(path, ReadOptions(pose_source="/nope"))


def test_truncated_mcap_is_bad_input(tmp_path):
    path = rr.write_mcap(tmp_path / "cut.mcap")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.mcap: truncated or corrupt MCAP"):
        log = open_log(str(path))
        list(log.chunks())


def test_corrupt_chunk_is_bad_input(tmp_path):
    path = rr.write_mcap(tmp_path / "bad.mcap", compression="zstd")
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2  # inside the compressed records
    data[mid : mid + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"bad\.mcap: "):
        log = open_log(str(path))
        list(log.chunks())


def test_unknown_type_on_a_selected_topic_is_bad_input(tmp_path):
    recs = rr.recording(ROS2) + [
        ("/chatter", "std_msgs/msg/String", 10**11, ROS2.types["std_msgs/msg/String"](data="hi"))
    ]
    path = str(rr.write_mcap(tmp_path / "chat.mcap", recs))
    log = open_log(path)  # not selected: listed and skipped
    by = {t["topic"]: t for t in log.topics}
    assert by["/chatter"]["used_as"] == "skipped" and "std_msgs/String" in by["/chatter"]["why"]
    assert log.skipped["messages of unused or undecodable types"] == 1
    with pytest.raises(InputError, match=r"chat\.mcap: topic /chatter: message type std_msgs/String is not"):
        open_log(path, ReadOptions(topics=("/chatter",)))
    with pytest.raises(InputError, match=r"chat\.mcap: topic /missing is not in the log"):
        open_log(path, ReadOptions(topics=("/missing",)))


def test_non_ros_channels_are_listed_and_skipped(tmp_path):
    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Thing", "jsonschema", b"{}")
        cid = w.register_channel("/json", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    log = open_log(str(path))
    assert log.topics == [
        {
            "topic": "/json",
            "type": "Thing",
            "count": 1,
            "used_as": "skipped",
            "why": "message encoding 'json' is not read",
        }
    ]
    assert log.sensors == [] and len(log.poses) == 0 and list(log.chunks()) == []

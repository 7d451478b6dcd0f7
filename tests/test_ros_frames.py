"""tf as robots publish it, Range sensors by their field of view, ROS containers.

Each log is written with the ROS writers (rosbags' bag writers, ``mcap_ros1`` /
``mcap_ros2``): a robot scanning a rectangular room at known poses
(:func:`ros_recording.room_recording`).  The map must put the walls in the
right cells: every occupied cell near a wall, and most of the walls seen.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import ros_recording as rr
from limited import assert_refused, run_child

from certgrid import build_map
from certgrid.fusion.describe import describe_log, describe_text
from certgrid.fusion.options import BuildOptions
from certgrid.readers import InputError, ReadOptions, open_log

#: How far (m) an occupied cell's centre may lie from the wall it stands for.
NEAR = 0.16


def wall_cells(result, shift=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Distances to the nearest wall of the occupied cells, and the wall length they cover (m).
    ``shift`` is where the map frame's origin lies in the room's (the map built in odom)."""
    g = result.grid
    rows, cols = np.nonzero(result.occupancy > 0.65)
    x = g.origin_x + (cols + 0.5) * g.resolution + shift[0]
    y = g.origin_y + (rows + 0.5) * g.resolution + shift[1]
    dist = np.minimum(np.abs(np.abs(x) - rr.ROOM_X), np.abs(np.abs(y) - rr.ROOM_Y))
    return dist, len(x) * g.resolution


def assert_walls(result, shift=(0.0, 0.0), *, seen: float = 10.0) -> None:
    """Every occupied cell lies on a wall, and at least ``seen`` metres of wall are occupied."""
    dist, covered = wall_cells(result, shift)
    assert len(dist), "no occupied cells"
    assert dist.max() <= NEAR, f"an occupied cell {dist.max():.2f} m off the walls"
    assert covered >= seen, f"only {covered:.1f} m of wall occupied"


def write(kind: str, path: Path, records) -> Path:
    """The records in one container: ``bag1``, ``bag2``, ``mcap1`` (mcap_ros1), ``mcap2`` (mcap_ros2)."""
    if kind == "bag1":
        return rr.write_bag1(path.with_suffix(".bag"), records)
    if kind == "bag2":
        return rr.write_bag2(path, records)
    if kind == "mcap1":
        return rr.write_mcap_ros1(path.with_suffix(".mcap"), records)
    return rr.write_mcap_ros2(path.with_suffix(".mcap"), records)


def store_of(kind: str):
    return rr.ROS1 if kind in ("bag1", "mcap1") else rr.ROS2


KINDS = ["bag1", "bag2", "mcap1", "mcap2"]


# ---------------------------------------------------------------------------
# tf: mounts on /tf, frame ids with a leading /, base frames


@pytest.mark.parametrize("kind", KINDS)
def test_walls_with_mounts_from_tf_static(tmp_path, kind):
    log = write(kind, tmp_path / "room", rr.room_recording(store_of(kind)))
    result = build_map(log)
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert (s["x"], s["y"], s["yaw"]) == pytest.approx(rr.LASER_MOUNT)
    assert result.info["frame"] == "map"
    assert result.info["pose_source"] == "/tf (map -> odom -> base_link)"


@pytest.mark.parametrize("kind", KINDS)
def test_mounts_published_on_tf_only(tmp_path, kind):
    """A tf1 static_transform_publisher republishes the mount on /tf: a link that never changes."""
    tf_type = rr.TF1 if kind in ("bag1", "mcap1") else "tf2_msgs/msg/TFMessage"
    records = rr.room_recording(store_of(kind), mounts_on="/tf", tf_type=tf_type)
    log = write(kind, tmp_path / "room", records)
    result = build_map(log)
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert (s["x"], s["y"], s["yaw"]) == pytest.approx(rr.LASER_MOUNT)
    assert s["source"]["x"] == "tf base_link -> laser (a transform that never changes)"
    with_odometry = [
        *records,
        *[
            ("/odom", "nav_msgs/msg/Odometry", n + 7, rr.odometry_msg(store_of(kind), n / 1e9, 0, 0, 0))
            for _t, _m, n, _msg in records[:3]
        ],
    ]
    log = write(kind, tmp_path / "odom", with_odometry)
    by = {t["topic"]: t for t in open_log(str(log), ReadOptions(pose_source="/odom")).topics}
    assert by["/tf"]["used_as"] == "mounts" and by["/odom"]["used_as"] == "poses"


@pytest.mark.parametrize("kind", KINDS)
def test_frame_ids_with_a_leading_slash(tmp_path, kind):
    records = rr.room_recording(store_of(kind), prefix="/", mounts_on="/tf" if kind == "bag1" else "/tf_static")
    log = write(kind, tmp_path / "room", records)
    result = build_map(log)
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert (s["name"], s["frame_id"]) == ("laser", "laser")
    assert result.info["pose_source"] == "/tf (map -> odom -> base_link)"


@pytest.mark.parametrize("kind", ["bag1", "mcap2"])
@pytest.mark.parametrize("base", ["body", "robot1/base_link", "robot1/base_footprint"])
def test_base_frame_found_in_the_tree(tmp_path, kind, base):
    log = write(kind, tmp_path / "room", rr.room_recording(store_of(kind), base=base))
    result = build_map(log)
    assert_walls(result)
    assert result.info["pose_source"] == f"/tf (map -> odom -> {base})"


def test_base_frame_chosen_by_option_and_config(tmp_path):
    """Two robots' trees in one log: base_frame chooses one (option, or the config's [robot] key)."""
    one = rr.room_recording(rr.ROS2, base="robot1/base_link")
    two = [r for r in rr.room_recording(rr.ROS2, base="robot2/base_link") if r[0] == "/tf"]
    log = rr.write_mcap_ros2(tmp_path / "room.mcap", sorted(one + two, key=lambda r: r[2]))
    with pytest.raises(InputError, match="several base frames"):
        open_log(str(log), ReadOptions(pose_source="/tf"))
    doc = describe_log(str(log))
    assert doc["pose_source"] is None
    assert_walls(build_map(log, base_frame="robot1/base_link"))
    assert build_map(log, base_frame="/robot1/base_link").info["pose_source"].endswith("robot1/base_link)")
    config = tmp_path / "robot.toml"
    config.write_text('[robot]\nbase_frame = "robot1/base_link"\n')
    doc = describe_log(str(log), BuildOptions(config_path=str(config)))
    assert doc["pose_source"] == "/tf (map -> odom -> robot1/base_link)"
    assert doc["sensors"][0]["missing"] == []


def test_fixed_frame_odom(tmp_path):
    log = write("bag2", tmp_path / "room", rr.room_recording(rr.ROS2))
    result = build_map(log, fixed_frame="odom")
    assert result.info["frame"] == "odom"
    assert result.info["pose_source"] == "/tf (odom -> base_link)"
    assert_walls(result, shift=rr.MAP_ODOM[:2])
    with pytest.raises(InputError, match="the fixed frame world is not above base_link"):
        build_map(log, fixed_frame="world", pose_source="/tf")


def test_unknown_base_frame_says_why(tmp_path):
    log = write("mcap2", tmp_path / "room", rr.room_recording(rr.ROS2))
    with pytest.raises(InputError, match="pose source /tf: no transform to the base frame base_footprint"):
        open_log(str(log), ReadOptions(pose_source="/tf", extra={"base_frame": "base_footprint"}))


def test_frame_options_on_the_command_line(tmp_path, run):
    log = write("bag1", tmp_path / "room", rr.room_recording(rr.ROS1, base="body"))
    out = run("info", log, "--json", "--fixed-frame", "odom", "--base-frame", "body")
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    assert doc["pose_source"] == "/tf (odom -> body)" and doc["frame"] == "odom"


def test_suggested_config_table_is_valid_toml(tmp_path):
    """A sensor no tf places, named after its frame id: the table info suggests parses as TOML and
    places it."""
    records = [r for r in rr.room_recording(rr.ROS2, base="robot1/base_link") if r[0] != "/tf_static"]
    for _t, _m, _n, msg in records:
        if hasattr(msg, "ranges"):
            msg.header.frame_id = "/robot1/laser"
    log = rr.write_mcap_ros2(tmp_path / "room.mcap", records)
    text = describe_text(describe_log(str(log)))
    line = next(x for x in text.splitlines() if "cannot be placed" in x)
    table = line.split("add a ")[1].split(" table")[0]
    assert table == '[sensors."robot1/laser"]'
    x, y, yaw = rr.LASER_MOUNT
    config = tmp_path / "robot.toml"
    config.write_text(f"{table}\nx = {x}\ny = {y}\nyaw_deg = {math.degrees(yaw)}\n")
    assert_walls(build_map(log, config_path=str(config)))


# ---------------------------------------------------------------------------
# Range sensors by their field of view


@pytest.mark.parametrize("radiation", [1, 0])
def test_infrared_or_narrow_range_is_an_infrared_sensor(tmp_path, radiation):
    """radiation_type INFRARED, or a cone under 5 degrees whatever the type: kind infrared,
    half angle from the field of view."""
    log = write("bag2", tmp_path / "room", rr.room_recording(rr.ROS2, sensors="ring", radiation=radiation))
    sensors = open_log(str(log)).sensors
    assert len(sensors) == rr.RING[1]
    for s in sensors:
        assert s.kind == "infrared"
        assert s.half_angle == pytest.approx(rr.RING[2] / 2)
        assert s.max_range == rr.RING[4]
    if radiation == 0:
        assert "field_of_view under 5 deg" in sensors[0].source["kind"]


def test_wide_ultrasound_range_stays_a_sonar(tmp_path):
    records = [(t, m, n, msg) for t, m, n, msg in rr.recording(rr.ROS2)]
    (s0, s1) = [s for s in open_log(str(rr.write_bag2(tmp_path / "b", records))).sensors if s.kind == "sonar"]
    assert s0.half_angle == rr.SONAR_FOV / 2


def test_infrared_ring_reading_past_the_sonar_visibility_draws_the_walls(tmp_path):
    """Most readings lie beyond 1.5 m: with the sonar's 1.2 m visibility they would leave no wall."""
    records = rr.room_recording(rr.ROS2, sensors="ring")
    assert np.mean([m.range > 1.5 for t, _m, _n, m in records if t == "/ir"]) > 0.9
    assert_walls(build_map(write("bag2", tmp_path / "room", records)), seen=3.0)


# ---------------------------------------------------------------------------
# ROS 2 containers: newer metadata, messages compressed one by one, what info shows


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_with_newer_metadata_reads_through_its_storage_files(tmp_path, storage):
    folder = rr.write_bag2(tmp_path / "room", rr.room_recording(rr.ROS2), storage=storage)
    rr.set_bag2_metadata(folder, version=10)
    result = build_map(folder)
    assert_walls(result)
    (warning,) = [w for w in result.info["warnings"] if "metadata version" in w]
    assert warning.startswith("ROS 2 bag metadata version 10 is newer than the reader knows (9)")
    doc = describe_log(str(folder))
    assert doc["container"]["version"] == 10 and doc["container"]["read_through_storage_files"]
    assert "version 10 (newer than the reader knows" in describe_text(doc)


def test_ros2_bag_compressed_message_by_message_reads(tmp_path):
    folder = rr.write_bag2(tmp_path / "room", rr.room_recording(rr.ROS2), per_message=True)
    assert_walls(build_map(folder))
    rr.set_bag2_metadata(folder, version=10)
    assert_walls(build_map(folder))


def test_zstd_message_over_the_limit_is_refused(tmp_path):
    """A scan of 2,000 equal ranges: 8 kB that compress to a few dozen bytes."""
    scan = rr.scan_msg(rr.ROS2, rr.T0, "laser", [2.0] * 2000)
    records = [("/scan", "sensor_msgs/msg/LaserScan", int(rr.T0 * 1e9), scan)]
    folder = rr.write_bag2(tmp_path / "room", records, per_message=True)
    assert len(open_log(str(folder)).sensors) == 1
    with pytest.raises(InputError, match="the limit of 1000 bytes a message may hold") as err:
        list(open_log(str(folder), ReadOptions(extra={"max_chunk_bytes": 1000})).chunks())
    assert err.value.params == ("max_chunk_bytes",)
    assert "topic /scan" in str(err.value)


#: A message bomb expands to this many bytes, twice the child's memory.
BOMB = 3 << 30


@pytest.mark.parametrize("mode", ["cli", "open"])
def test_zstd_message_bomb_is_refused_within_seconds_and_little_memory(tmp_path, mode):
    """A 3 GiB message compressed to ~100 kB, its size unstated: streamed with a cap, never held."""
    folder = rr.write_bag2(tmp_path / "room", rr.room_recording(rr.ROS2), per_message=True)
    rr.plant_message(folder, "/scan", rr.zstd_bomb(BOMB))
    args = ["build", str(folder), "-o", str(tmp_path / "out" / "map")] if mode == "cli" else [str(folder)]
    line = assert_refused(
        run_child(mode, *args), folder, "a message expands past the limit of 1073741824 bytes", seconds=30
    )
    assert ("--max-chunk-bytes" if mode == "cli" else "max_chunk_bytes") in line
    assert not (tmp_path / "out").exists()


def test_info_shows_the_container(tmp_path):
    bag = rr.write_bag1(tmp_path / "a.bag", compression="lz4")
    assert describe_log(str(bag))["container"] == {
        "container": "ros1 bag",
        "version": "2.0",
        "finalised": True,
        "chunks": 1,
        "compression": ["lz4"],
    }
    mcap = rr.write_mcap_ros2(tmp_path / "b.mcap", rr.room_recording(rr.ROS2))
    c = describe_log(str(mcap))["container"]
    assert (c["profile"], c["compression"], c["indexed"], c["finalised"]) == ("ros2", ["zstd"], True, True)
    folder = rr.write_bag2(tmp_path / "c", per_message=True)
    c = describe_log(str(folder))["container"]
    assert (c["version"], c["storage"], c["compression"], c["compression_mode"]) == (9, "sqlite3", "zstd", "message")
    text = describe_text(describe_log(str(folder)))
    assert "container: ros2 bag, version 9, storage sqlite3, compression zstd per message, finalised" in text


def test_info_shows_an_mcap_never_finalised(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "cut.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=256)
        w.start(profile="ros2")
        sid = w.register_schema("sensor_msgs/msg/Range", "ros2msg", rr.ROS2.generate_msgdef(rr.RANGE)[0].encode())
        cid = w.register_channel("/ir", "cdr", sid)
        for t, _m, n, msg in rr.room_recording(rr.ROS2, sensors="ring"):
            if t == "/ir":
                w.add_message(cid, log_time=n, publish_time=n, data=rr.serialize(rr.ROS2, msg, rr.RANGE))
        # never finished: no last chunk, no summary, no footer
    c = describe_log(str(path))["container"]
    assert (c["finalised"], c["indexed"]) == (False, False)
    assert "no summary (read by streaming), never finalised" in describe_text(describe_log(str(path)))


# ---------------------------------------------------------------------------
# What needs the library beyond the readers (the config's matching, the build's config path)


def _slashed_room(tmp_path, table: str):
    """A ROS 1 bag whose frame ids start with ``/``, no /tf_static, and a config placing the laser."""
    records = [r for r in rr.room_recording(rr.ROS1, prefix="/") if r[0] != "/tf_static"]
    log = rr.write_bag1(tmp_path / "room.bag", records)
    x, y, yaw = rr.LASER_MOUNT
    config = tmp_path / "robot.toml"
    config.write_text(f"{table}\nx = {x}\ny = {y}\nyaw_deg = {math.degrees(yaw)}\n")
    return log, config


def test_config_table_names_the_frame_without_its_slash(tmp_path):
    log, config = _slashed_room(tmp_path, "[sensors.laser]")
    assert_walls(build_map(log, config_path=str(config)))


@pytest.mark.parametrize("table", ['[sensors."/laser"]', '[sensors.front]\nframe_id = "/laser"'])
def test_config_table_names_the_frame_with_its_slash(tmp_path, table):
    log, config = _slashed_room(tmp_path, table)
    assert_walls(build_map(log, config_path=str(config)))


def test_build_suggests_a_valid_toml_table(tmp_path):
    records = [r for r in rr.room_recording(rr.ROS2, base="robot1/base_link") if r[0] != "/tf_static"]
    for _t, _m, _n, msg in records:
        if hasattr(msg, "ranges"):
            msg.header.frame_id = "robot1/laser"
    log = rr.write_mcap_ros2(tmp_path / "room.mcap", records)
    with pytest.raises(InputError, match=r'to a \[sensors\."robot1/laser"\] table'):
        build_map(log)


def test_config_base_frame_in_a_build(tmp_path):
    one = rr.room_recording(rr.ROS2, base="robot1/base_link")
    two = [r for r in rr.room_recording(rr.ROS2, base="robot2/base_link") if r[0] == "/tf"]
    log = rr.write_mcap_ros2(tmp_path / "room.mcap", sorted(one + two, key=lambda r: r[2]))
    config = tmp_path / "robot.toml"
    config.write_text('[robot]\nbase_frame = "robot1/base_link"\nfixed_frame = "odom"\n')
    result = build_map(log, config_path=str(config))
    assert result.info["pose_source"] == "/tf (odom -> robot1/base_link)"
    assert_walls(result, shift=rr.MAP_ODOM[:2])


def test_ros1_bag_never_finalised_says_so(tmp_path):
    data = bytearray(rr.write_bag1(tmp_path / "a.bag").read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # the header as a recorder writes it first: no index yet
    (tmp_path / "cut.bag").write_bytes(bytes(data))
    with pytest.raises(InputError, match="never finalised: the bag has no index"):
        open_log(str(tmp_path / "cut.bag"))

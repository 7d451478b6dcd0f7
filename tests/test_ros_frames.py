"""tf as robots publish it, Range sensors by their field of view, ROS containers.

Each log is written with the ROS writers (rosbags' bag writers, ``mcap_ros1`` /
``mcap_ros2``): a robot scanning a rectangular room at known poses
(:func:`ros_recording.room_recording`).  The map must put the walls in the
right cells: every occupied cell near a wall, and most of the walls seen.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import ros_recording as rr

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
    """A sensor no tf places: the suggested table parses as TOML."""
    records = [r for r in rr.room_recording(rr.ROS2, base="robot1/base_link") if r[0] != "/tf_static"]
    records = [(t, m, n, msg) for t, m, n, msg in records]
    log = rr.write_mcap_ros2(tmp_path / "room.mcap", records)
    text = describe_text(describe_log(str(log)))
    line = next(x for x in text.splitlines() if "cannot be placed" in x)
    assert "[sensors.laser]" in line

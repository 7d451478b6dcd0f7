"""Sensors on 3-D mounts: upside down, tilted, a depth camera in its optical frame.

Each log is written with the ROS writers: a robot scanning a rectangular room at known
poses (:func:`ros_recording.room_recording`), its laser mounted in 3-D (``solid``), the
beams ending on a wall or on the floor.  The map must put the walls in the right cells.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import ros_recording as rr
from click.testing import CliRunner
from test_ros_frames import NEAR, assert_walls, store_of, wall_cells, write

from certgrid import build_map
from certgrid.cli.main import cli
from certgrid.fusion.options import BuildOptions
from certgrid.fusion.pipeline import OUTSIDE_BAND
from certgrid.readers import InputError

TILT = math.radians(10.0)


def room(tmp_path, kind: str, solid):
    return write(kind, tmp_path / "room", rr.room_recording(store_of(kind), solid=solid))


@pytest.mark.parametrize("kind", ["bag1", "mcap2"])
def test_a_level_laser_above_the_floor(tmp_path, kind):
    result = build_map(room(tmp_path, kind, (0.3, 0.0, 0.0)))
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert s["z"] == pytest.approx(0.3)
    assert "roll" not in s and "pitch" not in s


@pytest.mark.parametrize("kind", ["bag1", "bag2", "mcap1", "mcap2"])
def test_an_upside_down_laser_is_not_mirrored(tmp_path, kind):
    log = room(tmp_path, kind, (0.3, math.pi, 0.0))
    result = build_map(log)
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert abs(s["roll"]) == pytest.approx(math.pi)
    assert (s["x"], s["y"], s["yaw"]) == pytest.approx(rr.LASER_MOUNT)
    # Taken as upright, the same scans give a mirrored map, off the walls.
    flat = build_map(log, sets=("sensors.laser.roll_deg=0",))
    assert wall_cells(flat)[0].max() > NEAR


def test_a_tilted_laser_drops_its_floor_hits(tmp_path):
    log = room(tmp_path, "mcap2", (0.4, 0.0, TILT))
    result = build_map(log, sets=("sensors.laser.z_min=0.05",))
    assert_walls(result, seen=5.0)
    assert result.info["readings"]["discarded"][OUTSIDE_BAND] > 0
    (s,) = result.info["sensors"]
    assert s["pitch"] == pytest.approx(TILT)
    floor_hits = sum(
        rr.beam_3d(k, (*rr.LASER_MOUNT, 0.4, 0.0, TILT), -math.pi + b * 2 * math.pi / rr.ROOM_BEAMS)[2] < 0.05
        for k in range(rr.ROOM_POSES)
        for b in range(rr.ROOM_BEAMS)
    )
    assert result.info["readings"]["discarded"][OUTSIDE_BAND] == floor_hits
    # Without the band every floor hit is integrated.
    assert OUTSIDE_BAND not in build_map(log).info["readings"]["discarded"]


def test_a_nearly_vertical_scan_plane_is_refused(tmp_path):
    log = room(tmp_path, "bag1", (0.3, math.radians(75.0), 0.0))
    with pytest.raises(InputError, match=r"sensor 'laser' has its scan plane 75 deg from level"):
        build_map(log)


def csv_room(tmp_path, mount: tuple, config: str):
    """The room run as a CSV log (map-frame poses, one laser's beams) and its config beside it."""
    rows = ["time,x,y,yaw,sensor,range,bearing"]
    inc = 2 * math.pi / rr.ROOM_BEAMS
    for k in range(rr.ROOM_POSES):
        t = rr.room_time(k)
        rows.append(f"{t!r},{','.join(repr(v) for v in rr._in_map(k, (0.0, 0.0, 0.0)))},,,")
        for b in range(rr.ROOM_BEAMS):
            a = -math.pi + b * inc
            rows.append(f"{t!r},,,,laser,{rr.beam_3d(k, mount, a)[0]!r},{a!r}")
    log = tmp_path / "room.csv"
    log.write_text("\n".join(rows) + "\n")
    (tmp_path / "room.toml").write_text(config)
    return log


def laser_table(**keys) -> str:
    x, y, yaw = rr.LASER_MOUNT
    lines = [f'kind = "laser"\nx = {x}\ny = {y}\nyaw_deg = {math.degrees(yaw)!r}\nmax_range = 8.0']
    lines += [f"{k} = {v!r}" for k, v in keys.items()]
    return "[sensors.laser]\n" + "\n".join(lines) + "\n"


def test_a_config_placed_sensor_upside_down(tmp_path):
    log = csv_room(tmp_path, (*rr.LASER_MOUNT, 0.3, math.pi, 0.0), laser_table(z=0.3, roll_deg=180.0))
    result = build_map(log)
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert s["roll"] == pytest.approx(math.pi)
    assert wall_cells(build_map(log, sets=("sensors.laser.roll_deg=0",)))[0].max() > NEAR


def test_a_config_placed_sensor_tilted_keeps_its_walls(tmp_path):
    mount = (*rr.LASER_MOUNT, 0.4, 0.0, TILT)
    log = csv_room(tmp_path, mount, laser_table(z=0.4, pitch_deg=10.0, z_min=0.05))
    result = build_map(log)
    assert_walls(result, seen=5.0)
    assert result.info["readings"]["discarded"][OUTSIDE_BAND] > 0


@pytest.mark.parametrize(
    ("keys", "message"),
    [
        ({"roll_deg": 90.0}, r"sensor 'laser' has its scan plane 90 deg from level"),
        ({"pitch_deg": -70.0, "roll_deg": 10.0}, r"sensor 'laser' has its scan plane 70 deg from level"),
        ({"roll_deg": 1e30}, r"'sensors.laser.roll_deg' = 1e\+30"),
        ({"z_min": 1.0, "z_max": 0.5}, r"'sensors.laser.z_min' = 1 must be below its z_max 0.5"),
        ({"z": 1e13}, r"'sensors.laser.z' = 1e\+13 is beyond"),
    ],
)
def test_config_mounts_refused(tmp_path, keys, message):
    log = csv_room(tmp_path, (*rr.LASER_MOUNT, 0.0, 0.0, 0.0), laser_table(**keys))
    with pytest.raises(InputError, match=message):
        build_map(log)


@pytest.mark.parametrize("kind", ["bag1", "mcap2"])
def test_a_depth_camera_in_its_optical_frame_gives_the_walls(tmp_path, kind):
    log = write(kind, tmp_path / "depth", rr.room_recording(store_of(kind), sensors="depth"))
    result = build_map(log, max_range=8.0, sets=("sensors.camera_optical.z_min=0.05",))
    assert_walls(result, seen=3.0)
    assert result.info["readings"]["discarded"][OUTSIDE_BAND] == rr.depth_points_below(0.05)
    (s,) = result.info["sensors"]
    assert s["roll"] == pytest.approx(-math.pi / 2) and s["z"] == pytest.approx(rr.DEPTH_Z)
    # Without the band the floor points stand in the room as obstacles.
    assert wall_cells(build_map(log, max_range=8.0))[0].max() > NEAR


def test_info_prints_the_full_mount_and_band(tmp_path):
    log = room(tmp_path, "mcap2", (0.3, math.pi, 0.1))
    got = CliRunner().invoke(cli, ["info", str(log), "--z-min", "0.05"])
    assert got.exit_code == 0, got.output
    assert (
        "mount: x 0.25 m, y 0.125 m, yaw 28.65 deg (0.5 rad), z 0.3 m, roll 180 deg (3.142 rad), pitch 5.73 deg"
        in got.output
    )
    assert "height band: 0.05 m .. inf (robot frame)  [--z-min]" in got.output
    (tmp_path / "level").mkdir()
    level = CliRunner().invoke(cli, ["info", str(room(tmp_path / "level", "mcap2", (0.0, 0.0, 0.0)))])
    assert "mount: x 0.25 m, y 0.125 m, yaw 28.65 deg (0.5 rad)  [tf_static" in level.output
    assert "height band" not in level.output


def test_z_band_options(tmp_path):
    log = room(tmp_path, "mcap2", (0.4, 0.0, TILT))
    out = tmp_path / "map"
    got = CliRunner().invoke(cli, ["build", str(log), "-o", str(out), "--z-min", "0.05", "--z-max", "2", "-q"])
    assert got.exit_code == 0, got.output
    report = (tmp_path / "map.json").read_text()
    assert OUTSIDE_BAND in report
    bad = CliRunner().invoke(cli, ["build", str(log), "-o", str(out), "--z-min", "1", "--z-max", "0.5"])
    assert bad.exit_code == 2 and "Invalid value for --z-max: 0.5 must be above --z-min 1" in bad.output
    nan = CliRunner().invoke(cli, ["info", str(log), "--z-min", "nan"])
    assert nan.exit_code == 2 and "--z-min" in nan.output
    with pytest.raises(InputError, match=r"z_max: 0.5 must be above z_min 1"):
        BuildOptions(z_min=1.0, z_max=0.5)
    with pytest.raises(InputError, match=r"z_min: inf is not a finite number"):
        BuildOptions(z_min=math.inf)


@pytest.mark.parametrize("kind", ["bag1", "mcap2"])
def test_an_upside_down_mount_on_tf_that_never_changes(tmp_path, kind):
    records = rr.room_recording(store_of(kind), mounts_on="/tf", solid=(0.3, math.pi, 0.0))
    result = build_map(write(kind, tmp_path / "room", records))
    assert_walls(result)
    (s,) = result.info["sensors"]
    assert abs(s["roll"]) == pytest.approx(math.pi) and s["z"] == pytest.approx(0.3)
    assert "never changes" in s["source"]["roll"]


def link(parent, x, y, yaw, z=0.0, roll=0.0, pitch=0.0):
    """A static link as the ROS readers keep it: ``(parent, x, y, yaw, z, qx, qy, qz, qw)``."""
    return (parent, x, y, yaw, z, *rr.quaternion_rpy(roll, pitch, yaw))


def test_a_chain_through_a_tilted_link_is_composed_in_3d():
    from certgrid.readers.base import rotation_rpy
    from certgrid.readers.rostf import static_mount

    a = ((0.1, 0.0, 0.2), (math.pi, 0.0, 0.3))  # base -> bracket: upside down, turned, 0.2 m up
    b = ((0.2, 0.05, 0.1), (0.0, 0.2, 0.4))  # bracket -> laser: pitched, turned
    static = {"bracket": link("base_link", *a[0][:2], a[1][2], a[0][2], *a[1][:2])}
    static["laser"] = link("bracket", *b[0][:2], b[1][2], b[0][2], *b[1][:2])
    x, y, yaw, base, z, roll, pitch = static_mount(static, "laser", ("base_link",))
    ra, rb = rotation_rpy(*a[1]), rotation_rpy(*b[1])
    t = np.array(a[0]) + ra @ np.array(b[0])
    assert base == "base_link"
    assert (x, y, z) == pytest.approx(tuple(t))
    np.testing.assert_allclose(rotation_rpy(roll, pitch, yaw), ra @ rb, atol=1e-12)
    # Level links above the sensor's: composed in SE(2) exactly as the poses are, roll kept.
    static["bracket"] = link("base_link", 0.1, 0.0, 0.3, 0.2)
    x, y, yaw, _base, z, roll, pitch = static_mount(static, "laser", ("base_link",))
    assert (z, roll, pitch) == pytest.approx((0.3, 0.0, 0.2))
    assert yaw == pytest.approx(0.7)


def test_the_grid_covers_what_a_3d_mount_saw(tmp_path):
    """The map's extent comes from the projected end points: an upside-down laser's is the level one's."""
    (tmp_path / "level").mkdir()
    level = build_map(room(tmp_path / "level", "mcap2", (0.3, 0.0, 0.0))).grid
    flipped = build_map(room(tmp_path, "mcap2", (0.3, math.pi, 0.0))).grid
    assert (flipped.origin_x, flipped.origin_y, flipped.width, flipped.height) == (
        level.origin_x,
        level.origin_y,
        level.width,
        level.height,
    )


def test_3d_mounts_in_parts(tmp_path):
    """A build in time windows places the readings as one build does."""
    log = write("mcap2", tmp_path / "depth", rr.room_recording(rr.ROS2, sensors="depth"))
    result = build_map(log, parts=2, max_range=8.0, z_min=0.05)
    assert_walls(result, seen=3.0)
    assert result.info["readings"]["discarded"][OUTSIDE_BAND] == rr.depth_points_below(0.05)

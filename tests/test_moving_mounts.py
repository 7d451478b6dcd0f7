"""Planar scanners on moving mounts: a nodding laser (/tf base_link -> laser, pitch sweeping
-30..+30 deg) in real ROS 2 bags and MCAP files, placed in 3-D by its mount at each reading's time.

ROS's convention (REP 103): the rotation is ``Rz(yaw) Ry(pitch) Rx(roll)``; a positive pitch
turns the x axis toward -z (nose down), so a beam straight ahead of range r from a mount at
height h, pitched p, ends at ``z = h - r sin p``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import ros_recording as rr

from certgrid.fusion.build import build_log
from certgrid.fusion.build3d import build_log_3d
from certgrid.fusion.options import BuildOptions
from certgrid.fusion.pipeline3d import RayCounts, placed_rays, readings_report
from certgrid.fusion.prepare import prepare_build
from certgrid.readers import ReadOptions, open_log
from certgrid.readers.base import InputError, rotation_rpy
from certgrid.readers.mounttrack import MOUNT_SPAN, MountTrack, moving_mount, quat_yaw, slerp

T0 = 100.0
#: The robot stands here all along (odometry): x, y, yaw.
ROBOT = (0.3, -0.2, 0.0)
#: The laser mount's x on base_link; its height alternates 1.00, 1.02 m from one tf stamp to the next.
MOUNT_X = 0.2
#: tf stamps every 0.5 s; pitch steps 15 deg a stamp: -30, -15, 0, 15, 30, 15, 0, -15, -30, ...
TF_STEP = 0.5
N_TF = 17
#: The box room: walls at x, y = +-2.5 m, floor z = 0, ceiling z = 2 m.
ROOM = ((-2.5, 2.5), (-2.5, 2.5), (0.0, 2.0))
BEARINGS = tuple(-0.75 + 0.05 * i for i in range(31))


def tf_pitch(k: int) -> float:
    """Pitch (rad) at tf stamp k: a triangle wave -30..+30 deg, 15 deg a step."""
    phase = k % 8
    return math.radians(-30.0 + 15.0 * (phase if phase <= 4 else 8 - phase))


def tf_height(k: int) -> float:
    return 1.0 + 0.02 * (k % 2)


def mount_at(t: float) -> tuple[float, float]:
    """(height, pitch) at time t, by hand: linear between the tf stamps either side."""
    u = (t - T0) / TF_STEP
    k = min(int(math.floor(u)), N_TF - 2)
    f = u - k
    return (1 - f) * tf_height(k) + f * tf_height(k + 1), (1 - f) * tf_pitch(k) + f * tf_pitch(k + 1)


def box_range(origin: np.ndarray, d: np.ndarray) -> float:
    """Distance from ``origin`` along unit ``d`` to the box room's walls, floor or ceiling."""
    best = math.inf
    for axis, (lo, hi) in enumerate(ROOM):
        if abs(d[axis]) > 1e-12:
            for bound in (lo, hi):
                t = (bound - origin[axis]) / d[axis]
                if t > 1e-9:
                    best = min(best, t)
    return best


def beam(t: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Origin and unit direction of the beam at bearing b at time t, in the map frame."""
    h, p = mount_at(t)
    rot = rotation_rpy(0.0, p, 0.0)
    origin = np.array([ROBOT[0] + MOUNT_X, ROBOT[1], h])
    return origin, rot @ np.array([math.cos(b), math.sin(b), 0.0])


def scan_times() -> list[float]:
    """Scans every 0.25 s: on the tf stamps and half way between, and one before the first stamp."""
    return [T0 - 0.25] + [T0 + 0.25 * m for m in range(2 * (N_TF - 1) + 1)]


def records(store) -> list[tuple]:
    out = []
    for k in range(N_TF):
        t = T0 + TF_STEP * k
        link = rr.transform3d(store, t, "base_link", "laser", MOUNT_X, 0.0, 0.0, z=tf_height(k), pitch=tf_pitch(k))
        out.append(("/tf", "tf2_msgs/msg/TFMessage", int(t * 1e9), rr.tf_msg(store, [link])))
    for m in range(-4, 4 * N_TF):
        t = T0 + 0.125 * m
        out.append(("/odom", "nav_msgs/msg/Odometry", int(t * 1e9) + 10, rr.odometry_msg(store, t, *ROBOT)))
    for t in scan_times():
        ranges = [box_range(*beam(max(t, T0), b)) for b in BEARINGS]
        msg = rr.scan_msg(store, t, "laser", ranges, angle_min=BEARINGS[0], angle_inc=0.05)
        out.append(("/scan", "sensor_msgs/msg/LaserScan", int(t * 1e9) + 20, msg))
    return sorted(out, key=lambda r: r[2])


def write(kind: str, path):
    if kind == "bag2":
        return rr.write_bag2(path, records(rr.ROS2))
    if kind == "bag1":
        return rr.write_bag1(path.with_suffix(".bag"), records(rr.ROS1))
    return rr.write_mcap(path.with_suffix(".mcap"), records(rr.ROS2))


KINDS = ["bag2", "mcap", "bag1"]


def placed(log_path: str, options: BuildOptions = BuildOptions()):
    """The prepared 3-D build, its rays' columns joined, and their counts."""
    prepared = prepare_build(log_path, options, planar=False)
    counts = RayCounts()
    got = list(placed_rays(prepared.log, prepared.sensors, counts=counts))
    cat = {k: np.concatenate([getattr(g, k) for g in got]) for k in ("time", "origin", "end", "hit")}
    return prepared, cat, counts


@pytest.mark.parametrize("kind", KINDS)
def test_the_mount_is_read_as_a_track_and_the_odometry_stays_the_pose_source(tmp_path, kind):
    log = open_log(str(write(kind, tmp_path / "nod")), ReadOptions())
    assert log.pose_source == "/odom (nav_msgs/Odometry)"
    track = log.moving_mounts["laser"]
    assert len(track) == N_TF and track.moving == ("base_link -> laser",) and track.base == "base_link"
    assert track.time.dtype == track.xyz.dtype == track.quat.dtype == np.float64
    assert track.xyz[:3, 2] == pytest.approx([1.0, 1.02, 1.0])
    (s,) = log.sensors
    assert s.pitch == pytest.approx(math.radians(-30.0)) and s.z == pytest.approx(1.0)
    assert s.source["pitch"].startswith("tf base_link -> laser, moving (base_link -> laser: 17 transforms")
    used = {t["topic"]: t["used_as"] for t in log.topics}
    assert used == {"/tf": "mounts", "/odom": "poses", "/scan": "readings"}


@pytest.mark.parametrize("kind", KINDS)
def test_end_points_at_known_mount_angles(tmp_path, kind):
    _prepared, rays, counts = placed(str(write(kind, tmp_path / "nod")))
    ahead = np.isclose(rays["end"][:, 1], ROBOT[1], atol=1e-6)  # bearing 0: the beam straight ahead
    for k in (0, 2, 4):  # pitch -30, 0, +30 deg at tf stamps 0, 2, 4
        t = T0 + TF_STEP * k
        (i,) = np.flatnonzero(ahead & np.isclose(rays["time"], t))
        p, h = tf_pitch(k), tf_height(k)
        r = float(np.float32(box_range(*beam(t, 0.0))))
        assert rays["origin"][i] == pytest.approx([ROBOT[0] + MOUNT_X, ROBOT[1], h])
        # ROS: +pitch is nose down, so the end lies r sin p below the mount
        assert rays["end"][i] == pytest.approx([ROBOT[0] + MOUNT_X + r * math.cos(p), ROBOT[1], h - r * math.sin(p)])
    # +30 deg from 1 m: the floor at 2 m along the beam; -30 deg: the ceiling, 1 m up, also at 2 m
    i_down = np.flatnonzero(ahead & np.isclose(rays["time"], T0 + 2.0))[0]
    assert rays["end"][i_down][2] == pytest.approx(0.0, abs=1e-6)
    i_up = np.flatnonzero(ahead & np.isclose(rays["time"], T0))[0]
    assert rays["end"][i_up][2] == pytest.approx(2.0, abs=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_a_reading_between_two_tf_stamps_is_placed_by_the_interpolated_mount(tmp_path, kind):
    _prepared, rays, counts = placed(str(write(kind, tmp_path / "nod")))
    # Half way between stamp 0 (pitch -30 deg, z 1.00) and stamp 1 (-15 deg, 1.02): -22.5 deg, 1.01 m.
    t = T0 + 0.25
    ahead = np.isclose(rays["end"][:, 1], ROBOT[1], atol=1e-6) & np.isclose(rays["time"], t)
    (i,) = np.flatnonzero(ahead)
    p, h = math.radians(-22.5), 1.01
    r = float(np.float32(box_range(np.array([ROBOT[0] + MOUNT_X, ROBOT[1], h]), rotation_rpy(0, p, 0)[:, 0])))
    assert rays["origin"][i] == pytest.approx([0.5, -0.2, 1.01])
    assert rays["end"][i] == pytest.approx([0.5 + r * math.cos(p), -0.2, 1.01 - r * math.sin(p)])
    # the scan before the first tf stamp is dropped, counted, never extrapolated
    report = readings_report(counts)
    assert report["discarded"] == {MOUNT_SPAN: len(BEARINGS)}
    assert report["used"] == len(BEARINGS) * (len(scan_times()) - 1)
    assert rays["time"].min() == pytest.approx(T0)


def test_slerp_is_linear_in_angle_about_one_axis():
    q0, q1 = quat_yaw(np.array([0.0])), quat_yaw(np.array([1.2]))
    q = slerp(q0, q1, np.array([0.25]))
    assert 2 * math.atan2(q[0, 2], q[0, 3]) == pytest.approx(0.3)
    track = MountTrack(np.array([0.0, 2.0]), np.array([[0.0, 0, 1], [1.0, 0, 3]]), np.vstack([q0, q1]))
    xyz, rot, inside = track.at(np.array([0.5, -0.1, 2.1]))
    assert xyz[0] == pytest.approx([0.25, 0.0, 1.5]) and inside.tolist() == [True, False, False]
    assert math.atan2(rot[0, 1, 0], rot[0, 0, 0]) == pytest.approx(0.3)


@pytest.mark.parametrize("kind", KINDS)
def test_the_3d_grid_of_a_nodding_scanner_sees_floor_and_ceiling(tmp_path, kind):
    vmap = build_log_3d(str(write(kind, tmp_path / "nod")), BuildOptions(resolution=0.1))
    centre = (vmap.index.astype(np.float64) + 0.5) * vmap.resolution
    occupied = centre[vmap.occupancy > 0.6]
    free = centre[vmap.occupancy < 0.4]
    floor = occupied[occupied[:, 2] < 0.1]
    ceiling = occupied[occupied[:, 2] > 1.9]
    assert len(floor) > 20 and len(ceiling) > 20
    assert ((free[:, 2] > 0.1) & (free[:, 2] < 1.9)).sum() > 100  # the air between them is seen free
    assert not (free[:, 2] > 2.0).any() and not (free[:, 2] < 0.0).any()  # nothing seen through them
    assert vmap.info["readings"]["discarded"] == {MOUNT_SPAN: len(BEARINGS)}


@pytest.mark.parametrize("kind", KINDS)
def test_a_2d_map_of_a_moving_mount_is_refused_naming_the_sensor_and_link(tmp_path, kind):
    path = str(write(kind, tmp_path / "nod"))
    with pytest.raises(InputError, match=r"sensor 'laser' is on a moving mount \(tf base_link -> laser changes"):
        build_log(path)


def test_info_shows_the_mount_as_moving(tmp_path):
    import subprocess
    import sys

    path = str(write("mcap", tmp_path / "nod"))
    out = subprocess.run(
        [sys.executable, "-m", "certgrid.cli.main", "info", path], capture_output=True, text=True, check=True
    ).stdout
    assert "moving (base_link -> laser: 17 transforms over 100.000..108.000 s)" in out


def test_a_config_mount_fixes_a_moving_mount(tmp_path):
    """A config that sets the sensor's mount wins: the track is not used, a 2-D map is built."""
    path = str(write("bag2", tmp_path / "nod"))
    options = BuildOptions(sets=("sensors.laser.pitch_deg=0",))
    prepared, rays, counts = placed(path, options)
    assert prepared.sensors[0].pitch == 0.0
    assert np.allclose(rays["end"][:, 2], 1.0)  # every beam level at the first stamp's height
    assert readings_report(counts)["discarded"] == {}  # no track, so no span to fall outside
    result = build_log(path, options)
    assert result.info["readings"]["used"] > 0


def test_a_chain_composes_static_links_with_the_moving_one():
    # base_link -> tilt_base (static: 0.1 ahead, 0.5 up, turned 90 deg), tilt_base -> laser
    # (moving: 0.05 ahead, pitch 0 then 0.4 rad): (0.1, 0, 0.5) + Rz(90) (0.05, 0, 0) = (0.1, 0.05, 0.5),
    # rotation Rz(90) Ry(p).
    q = rr.quaternion_rpy(0.0, 0.0, math.pi / 2)
    fixed = {"tilt_base": ("base_link", 0.1, 0.0, math.pi / 2, 0.5, *q)}
    pitches = np.array([rr.quaternion_rpy(0.0, p, 0.0) for p in (0.0, 0.4)])
    link = MountTrack(np.array([1.0, 2.0]), np.array([[0.05, 0.0, 0.0]] * 2), pitches)
    track = moving_mount(fixed, {"laser": ("tilt_base", link)}, "laser", ("base_link",))
    assert track.moving == ("tilt_base -> laser",) and track.base == "base_link"
    xyz, rot, inside = track.at(np.array([1.5]))
    assert xyz[0] == pytest.approx([0.1, 0.05, 0.5]) and inside.all()
    assert rot[0] == pytest.approx(rotation_rpy(0.0, 0.2, math.pi / 2))
    assert moving_mount(fixed, {"laser": ("tilt_base", link)}, "laser", ("base_footprint",)) is None


def test_with_the_base_on_tf_too_the_pose_source_is_the_base_chain(tmp_path):
    extra = []
    for k in range(N_TF):
        t = T0 + TF_STEP * k
        link = rr.transform(rr.ROS2, t, "odom", "base_link", ROBOT[0], ROBOT[1], 0.1 * k)
        extra.append(("/tf", "tf2_msgs/msg/TFMessage", int(t * 1e9) + 5, rr.tf_msg(rr.ROS2, [link])))
    path = rr.write_mcap(tmp_path / "both.mcap", sorted(records(rr.ROS2) + extra, key=lambda r: r[2]))
    log = open_log(str(path), ReadOptions())
    assert log.pose_source == "/tf (odom -> base_link)"
    assert log.moving_mounts["laser"].moving == ("base_link -> laser",)

"""Readings placed in 3-D: hand-computed rays for tilted scanners, cloud points and no-returns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from certgrid.fusion.pipeline3d import CONE_DROPPED, RayCounts, placed_rays, readings_report, scan_ids
from certgrid.readers.base import Log, PoseTrack, Readings, Sensor


def sensor(name="laser", kind="laser", *, x=0.0, y=0.0, yaw=0.0, z=None, roll=None, pitch=None, **kw):
    base = dict(half_angle=0.0, min_range=0.1, max_range=4.0, no_return="clear")
    base.update(kw)
    return Sensor(name, kind, x=x, y=y, yaw=yaw, z=z, roll=roll, pitch=pitch, **base)


def log_of(sensors, chunks, pose=(0.0, 0.0, 0.0)):
    t = np.array([0.0, 100.0])
    poses = PoseTrack(t, np.full(2, pose[0]), np.full(2, pose[1]), np.full(2, pose[2]))
    return Log("t.mcap", "mcap", sensors, poses, lambda: iter(chunks))


def rays(log, **kw):
    got = list(placed_rays(log, log.sensors, **kw))
    return (
        np.concatenate([g.origin for g in got]),
        np.concatenate([g.end for g in got]),
        np.concatenate([g.hit for g in got]),
        np.concatenate([g.scan for g in got]),
    )


PITCH = math.radians(30.0)


def test_a_pitched_scanner_gives_rays_down_to_the_floor():
    # Mount 0.2 m ahead, 0.5 m up, pitched 30 deg nose down (ROS: +pitch turns x toward -z);
    # the robot at (1, 2) facing +y.  Beam 0 at 2 m: (2 cos 30, 0, -2 sin 30) + (0.2, 0, 0.5)
    # = (1.932, 0, -0.5) in the robot frame, turned 90 deg: (0, 1.932, -0.5), then + (1, 2).
    s = sensor(x=0.2, z=0.5, pitch=PITCH)
    chunk = Readings.of([1.0, 1.0], [0, 0], [2.0, 2.0], [0.0, math.pi / 2])
    origin, end, hit, _ = rays(log_of([s], [chunk], pose=(1.0, 2.0, math.pi / 2)))
    c = math.cos(PITCH)
    assert origin[0] == pytest.approx([1.0, 2.2, 0.5])
    assert end[0] == pytest.approx([1.0, 2.0 + 0.2 + 2 * c, -0.5], abs=1e-6)
    # Beam at +90 deg lies on the pitch axis: (0, 2, 0) stays, + mount (0.2, 2, 0.5), turned: (-2, 0.2).
    assert end[1] == pytest.approx([-1.0, 2.2, 0.5], abs=1e-6)
    assert hit.all()


def test_a_cloud_point_keeps_its_height_through_a_rolled_mount():
    # A level mount 0.3 m up: the point (3, 4, 1) in the sensor frame is (3, 4, 1.3).
    level = sensor("cloud", "points", z=0.3, max_range=20.0)
    # Rolled 90 deg (Rx: y -> z), yawed 90 deg: (0, 1, 0) -> (0, 0, 1) -> stays (0, 0, 1); + z 0.1.
    rolled = sensor("cam", "points", x=1.0, yaw=math.pi / 2, z=0.1, roll=math.pi / 2, max_range=20.0)
    chunk = Readings.of([1.0, 2.0], [0, 1], [5.0, 1.0], [math.atan2(4, 3), math.pi / 2], z=[1.0, 0.0])
    origin, end, hit, _ = rays(log_of([level, rolled], [chunk]))
    assert end[0] == pytest.approx([3.0, 4.0, 1.3], abs=1e-6)
    assert end[1] == pytest.approx([1.0, 0.0, 1.1], abs=1e-6)
    assert origin[1] == pytest.approx([1.0, 0.0, 0.1])
    assert hit.all()


def test_no_returns_end_at_max_range_and_only_clear():
    counts = RayCounts()
    tilted = sensor(pitch=PITCH, max_range=4.0)
    cloud = sensor("cloud", "points", max_range=5.0)
    # An infinite laser range: 4 m along the beam; a cloud point 10 m away (6, 0, 8): cut to 5 m.
    chunk = Readings.of([1.0, 2.0, 2.0], [0, 1, 1], [np.inf, 6.0, 3.0], [0.0, 0.0, 0.0], z=[0.0, 8.0, 0.0])
    _, end, hit, _ = rays(log_of([tilted, cloud], [chunk]), counts=counts)
    assert end[0] == pytest.approx([4 * math.cos(PITCH), 0.0, -4 * math.sin(PITCH)])
    assert end[1] == pytest.approx([3.0, 0.0, 4.0])
    assert end[2] == pytest.approx([3.0, 0.0, 0.0])
    assert hit.tolist() == [False, False, True]
    assert counts.no_returns == 2 and counts.used == 3


def test_max_range_caps_the_sensors_and_discarding_sensors_drop_no_returns():
    counts = RayCounts()
    s = sensor(max_range=10.0, no_return="discard")
    chunk = Readings.of([1.0, 1.0, 1.0], [0, 0, 0], [2.0, 6.0, np.inf], [0.0, 0.0, 0.0])
    origin, end, hit, _ = rays(log_of([s], [chunk]), max_range=5.0, counts=counts)
    assert end == pytest.approx(np.array([[2.0, 0.0, 0.0]]))
    report = readings_report(counts)
    assert report["total"] == 3 and report["used"] == 1
    assert report["discarded"] == {"no return (at or beyond max range)": 2}


def test_drops_are_counted_as_the_2d_pipeline_counts_them():
    counts = RayCounts()
    sonar = Sensor("sonar", "sonar", x=0.0, y=0.0, yaw=0.0, half_angle=0.2, min_range=0.1, max_range=5.0)
    s = sensor()
    chunk = Readings.of([-1.0, 1.0, 1.0, 2.0], [1, 1, 1, 0], [1.0, 0.05, 1.0, 1.0])
    list(placed_rays(log_of([s, sonar], [chunk]), [s, sonar], counts=counts))
    assert readings_report(counts) == {
        "total": 4,
        "used": 1,
        "discarded": {"outside pose span": 1, "below min range": 1, CONE_DROPPED: 1},
    }


def test_scans_are_numbered_per_sensor_and_message_time_across_chunks():
    a, b = sensor("a"), sensor("b", "points", max_range=9.0)
    # One time stamp, two sensors interleaved: two scans; the next chunk starts a new one.
    first = Readings.of([1.0, 1.0, 1.0, 1.0, 2.0], [0, 1, 0, 1, 0], [1.0, 2.0, 1.5, 2.5, 1.0])
    second = Readings.of([3.0, 3.0], [1, 1], [1.0, 2.0])
    got = list(placed_rays(log_of([a, b], [first, second]), [a, b]))
    scan = np.concatenate([g.scan for g in got])
    sensor_ = np.concatenate([g.sensor for g in got])
    assert scan.tolist() == [0, 0, 1, 1, 2, 3, 3]
    assert sensor_.tolist() == [0, 0, 1, 1, 0, 1, 1]
    # Each message's points keep their order (laser 1.0 before 1.5 at t = 1).
    assert np.concatenate([g.end[:, 0] for g in got])[:2] == pytest.approx([1.0, 1.5])
    assert (np.diff(scan) >= 0).all()


def test_scan_ids_change_with_time_or_sensor():
    ids = scan_ids(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0, 0, 1, 1]), 5)
    assert ids.tolist() == [5, 5, 6, 7] and ids.dtype == np.int64

"""Robot-centred maps blurred by the odometry's own covariance, where the log carries it
(nav_msgs/Odometry's pose covariance), instead of the configured drift rates."""

from __future__ import annotations

import numpy as np
import pytest
import ros_recording as rr

from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.robotframe import Drift, uncertainty
from certgrid.readers import open_log, rosbulk


def with_covariance(records, step_xy=0.01, step_yaw=0.002):
    """The recording with each Odometry's covariance growing as dead reckoning's does: pose k's
    x and y variances k * step_xy (m^2), its yaw variance k * step_yaw (rad^2)."""
    k = 0
    for _topic, msgtype, _ns, msg in records:
        if msgtype == "nav_msgs/msg/Odometry":
            cov = np.zeros(36)
            cov[0], cov[7], cov[35] = k * step_xy, k * step_xy, k * step_yaw
            msg.pose.covariance = cov
            k += 1
    return records


@pytest.fixture(params=["ros2", "ros1"])
def bag(request, tmp_path):
    if request.param == "ros2":
        return rr.write_bag2(tmp_path / "run", with_covariance(rr.recording(rr.ROS2)))
    return rr.write_bag1(tmp_path / "run.bag", with_covariance(rr.recording(rr.ROS1)))


@pytest.mark.parametrize("bulk", [True, False], ids=["bulk", "per message"])
def test_the_pose_track_keeps_the_odometry_variances(bag, bulk, monkeypatch):
    if not bulk:
        monkeypatch.setattr(rosbulk, "_bulk_pose", lambda *a: None)
    track = open_log(str(bag)).poses
    k = np.arange(len(track))
    assert np.allclose(track.var_xy, 0.01 * k) and np.allclose(track.var_yaw, 0.002 * k)


def test_an_unset_covariance_is_no_covariance(tmp_path):
    track = open_log(str(rr.write_bag2(tmp_path / "run", rr.recording(rr.ROS2)))).poses  # all zeros
    assert track.var_xy is None and track.var_yaw is None


def test_the_blur_is_the_variance_gained_since_a_reading(bag):
    track = open_log(str(bag)).poses
    t_ref = float(track.time[-1])
    sxy, syaw = uncertainty(track, track.time, t_ref, Drift(per_metre=9.0, deg_per_turn=90.0))
    k = np.arange(len(track))
    gained = len(track) - 1 - k
    assert np.allclose(sxy, np.sqrt(0.01 * gained)) and np.allclose(syaw, np.sqrt(0.002 * gained))
    assert sxy[-1] == 0.0  # a reading at the map's time is sharp, whatever the drift rates say


def test_a_robot_map_says_its_uncertainty_came_from_the_odometry(bag, tmp_path):
    m = build_log(str(bag), BuildOptions(frame="robot", window=1e6, robot="pioneer3dx", max_range=5.0))
    assert m.info["robot_frame"]["uncertainty"] == "odometry covariance"
    plain = rr.write_bag2(tmp_path / "plain", rr.recording(rr.ROS2))
    m = build_log(str(plain), BuildOptions(frame="robot", window=1e6, robot="pioneer3dx", max_range=5.0))
    assert m.info["robot_frame"]["uncertainty"] == "drift rates"

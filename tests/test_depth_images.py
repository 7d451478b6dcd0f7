"""Depth images (sensor_msgs/Image 16UC1 / 32FC1 with their CameraInfo) read as point readings.

Each log is written with the formats' own writers (MCAP through mcap_ros1 / mcap_ros2, ROS 1
and ROS 2 bags through rosbags): a camera in its optical frame (tf_static: roll -90 deg, yaw
-90 deg from the base), a tiny image whose pixels have hand-computed points: a pixel at
(cx, cy) of depth d is the point straight ahead at d.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import ros_recording as rr
from test_ros_frames import KINDS, store_of, write

from certgrid.fusion.options import BuildOptions
from certgrid.fusion.pipeline3d import placed_rays
from certgrid.fusion.prepare import prepare_build
from certgrid.readers import InputError, ReadOptions, open_log
from certgrid.readers.rosdepth import DEFAULT_STRIDE, NO_DATA

W, H = 8, 6
FX, FY, CX, CY = 4.0, 2.0, 4.0, 3.0
#: The camera's optical frame on the base: 0.2 m ahead, 0.5 m up, looking along the base's x.
MOUNT = (0.2, 0.0, -math.pi / 2, 0.5, -math.pi / 2, 0.0)  # x, y, yaw, z, roll, pitch
POSE = (1.0, 2.0, math.pi / 2)  # the robot, facing +y
T = 10.0


def image_msg(store, t, pixels, *, encoding="16UC1", frame="camera_optical", step=None, data=None):
    a = np.asarray(pixels)
    h, w = a.shape
    raw = a.astype("<u2" if encoding == "16UC1" else "<f4").tobytes() if data is None else data
    return store.types["sensor_msgs/msg/Image"](
        header=rr._header(store, t, frame),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=step if step is not None else w * (2 if encoding == "16UC1" else 4),
        data=np.frombuffer(raw, np.uint8),
    )


def info_msg(store, t, frame="camera_optical", width=W, height=H):
    T_ = store.types
    k = np.array([FX, 0, CX, 0, FY, CY, 0, 0, 1], np.float64)
    roi = T_["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    names = ("D", "K", "R", "P") if store is rr.ROS1 else ("d", "k", "r", "p")
    arrays = dict(zip(names, (np.zeros(5), k, np.eye(3).ravel(), np.zeros(12))))
    return T_["sensor_msgs/msg/CameraInfo"](
        header=rr._header(store, t, frame),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=roi,
        **arrays,
    )


def records(store, image, *, info=True, topic="/camera/depth/image_raw", info_topic="/camera/depth/camera_info"):
    tf = "tf2_msgs/msg/TFMessage"
    out = [
        (
            "/tf_static",
            tf,
            int((T - 1) * 1e9),
            rr.tf_msg(store, [rr.transform3d(store, T - 1, "base_link", "camera_optical", *MOUNT)]),
        )
    ]
    for k, t in enumerate((T - 0.5, T, T + 0.5)):
        links = [
            rr.transform(store, t, "map", "odom", 0.0, 0.0, 0.0),
            rr.transform(store, t, "odom", "base_link", *POSE),
        ]
        out.append(("/tf", tf, int(t * 1e9), rr.tf_msg(store, links)))
        if k == 0 and info:
            out.append((info_topic, "sensor_msgs/msg/CameraInfo", int(t * 1e9) + 1, info_msg(store, t)))
    out.insert(4, (topic, "sensor_msgs/msg/Image", int(T * 1e9) + 1000, image(store, T)))
    return out


def depth_mm() -> np.ndarray:
    d = np.zeros((H, W), np.uint16)
    d[3, 4] = 2000  # (cx, cy): straight ahead at 2 m
    d[0, 0] = 1000  # X = (0 - 4) 1 / 4 = -1, Y = (0 - 3) 1 / 2 = -1.5, Z = 1
    d[4, 4] = 3000  # X = 0, Y = (4 - 3) 3 / 2 = 1.5, Z = 3
    return d


def readings(log):
    chunks = [c for c in log.chunks() if len(c)]
    r = chunks[0]
    for c in chunks[1:]:
        r = type(r).joined([r, c])
    return r


@pytest.mark.parametrize("kind", KINDS)
def test_pixels_become_points_of_the_optical_frame(tmp_path, kind):
    store = store_of(kind)
    log_path = write(kind, tmp_path / "depth", records(store, lambda s, t: image_msg(s, t, depth_mm())))
    prepared = prepare_build(str(log_path), BuildOptions(max_range=10.0, sets=("sensors.camera_optical.stride=1",)))
    log = prepared.log
    (s,) = log.sensors
    assert s.kind == "points" and s.topic == "/camera/depth/image_raw"
    r = readings(log)
    assert len(r) == 3 and r.time.tolist() == [T] * 3
    pts = sorted(zip(r.range.tolist(), r.bearing.tolist(), r.z.tolist()), key=lambda p: p[2])
    assert pts[0] == pytest.approx((math.hypot(1.0, 1.5), math.atan2(-1.5, -1.0), 1.0), abs=1e-6)
    assert pts[1] == pytest.approx((0.0, 0.0, 2.0), abs=1e-6)
    assert pts[2] == pytest.approx((1.5, math.pi / 2, 3.0), abs=1e-6)
    assert log.skipped[NO_DATA] == W * H - 3
    # placed in 3-D: (cx, cy) is straight ahead of the camera, 2 m along the base's x (the map's +y)
    rays = next(placed_rays(log, prepared.sensors))
    ahead = rays.end[np.argsort(rays.end[:, 1])][1]
    assert rays.origin[0] == pytest.approx([1.0, 2.2, 0.5], abs=1e-6)
    assert ahead == pytest.approx([1.0, 2.2 + 2.0, 0.5], abs=1e-6)
    # pixel (4, 4), 1.5 m right of the axis in the image, is 1.5 m below it
    low = rays.end[np.argmin(rays.end[:, 2])]
    assert low == pytest.approx([1.0, 2.2 + 3.0, 0.5 - 1.5], abs=1e-6)


def test_default_stride_reads_every_fourth_row_and_column(tmp_path):
    store = rr.ROS2
    full = np.full((H, W), 1500, np.uint16)
    log_path = write("mcap2", tmp_path / "d", records(store, lambda s, t: image_msg(s, t, full)))
    log = open_log(str(log_path), ReadOptions())
    r = readings(log)
    rows, cols = len(range(0, H, DEFAULT_STRIDE)), len(range(0, W, DEFAULT_STRIDE))
    assert len(r) == rows * cols == 4
    assert sorted(np.round(r.z, 6).tolist()) == [1.5] * 4
    # (u, v) = (4, 0): X = 0, Y = -3 * 1.5 / 2 -> range 2.25, bearing -90 deg
    assert np.isclose(r.range, 2.25).sum() == 1


def test_float_depths_in_metres_and_pixels_without_data(tmp_path):
    store = rr.ROS1
    d = np.full((H, W), np.nan, np.float32)
    d[3, 4] = 2.5
    d[0, 1], d[1, 1], d[2, 2] = 0.0, np.inf, -np.inf
    log_path = write("bag1", tmp_path / "f", records(store, lambda s, t: image_msg(s, t, d, encoding="32FC1")))
    log = open_log(str(log_path), ReadOptions(extra={"depth_strides": (("camera_optical", None, None, 1),)}))
    r = readings(log)
    assert len(r) == 1 and r.range[0] == pytest.approx(0.0) and r.z[0] == pytest.approx(2.5)
    assert log.skipped[NO_DATA] == W * H - 1


def test_a_colour_image_is_skipped_and_counted(tmp_path):
    store = rr.ROS2
    rgb = lambda s, t: image_msg(s, t, np.zeros((H, W), np.uint16), encoding="rgb8", data=bytes(3 * W * H), step=3 * W)  # noqa: E731
    log = open_log(str(write("bag2", tmp_path / "c", records(store, rgb))), ReadOptions())
    assert log.sensors == []
    assert log.skipped["sensor_msgs/Image of encoding 'rgb8' (not a depth image)"] == 1
    topics = {t["topic"]: t for t in log.topics}
    assert topics["/camera/depth/camera_info"]["used_as"] == "intrinsics"


@pytest.mark.parametrize("kind", ["mcap1", "bag2"])
def test_bad_depth_images_name_the_file_and_topic(tmp_path, kind):
    store = store_of(kind)
    short = lambda s, t: image_msg(s, t, depth_mm(), data=depth_mm().tobytes()[:-2])  # noqa: E731
    path = str(write(kind, tmp_path / "short", records(store, short)))
    with pytest.raises(
        InputError, match=r"topic /camera/depth/image_raw: .*needs step at least 16 and step x height = 96"
    ) as err:
        open_log(path, ReadOptions())
    assert str(err.value).startswith(path) and "\n" not in str(err.value)
    good = lambda s, t: image_msg(s, t, depth_mm())  # noqa: E731
    path = str(write(kind, tmp_path / "noinfo", records(store, good, info=False)))
    with pytest.raises(
        InputError,
        match="image_raw: depth image .16UC1. has no sensor_msgs/CameraInfo .expected on /camera/depth/camera_info",
    ):
        open_log(path, ReadOptions())


def test_camera_info_of_another_size_is_refused(tmp_path):
    store = rr.ROS2
    small = lambda s, t: image_msg(s, t, depth_mm()[:4, :4])  # noqa: E731
    path = str(write("mcap2", tmp_path / "size", records(store, small)))
    with pytest.raises(
        InputError, match="depth image is 4 x 4 but its CameraInfo on /camera/depth/camera_info is 8 x 6"
    ):
        open_log(path, ReadOptions())


def test_stride_is_checked_in_the_config(tmp_path):
    store = rr.ROS2
    path = str(write("mcap2", tmp_path / "s", records(store, lambda s, t: image_msg(s, t, depth_mm()))))
    with pytest.raises(InputError, match="stride' = 0.5 must be a whole number from 1 to 1024"):
        prepare_build(path, BuildOptions(max_range=10.0, sets=("sensors.camera_optical.stride=0.5",)))

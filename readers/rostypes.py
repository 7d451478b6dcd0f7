"""ROS message type names, and ROS times as certgrid's float64 seconds.

Shared by the modules that turn ROS messages into a certgrid
:class:`~certgrid.readers.base.Log` (see :mod:`certgrid.readers.roslog`).
Type names are kept in the ROS 2 spelling (``sensor_msgs/msg/Range``) whatever
the log's (:func:`normalize_type`), and shown to users in the ROS 1 spelling
(:func:`type_name`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "RANGE",
    "SCAN",
    "CLOUD",
    "IMAGE",
    "CAMERA_INFO",
    "ODOMETRY",
    "POSE",
    "POSE_COV",
    "TF",
    "TF1",
    "TF_TYPES",
    "READING_TYPES",
    "POSE_TYPES",
    "TF_STATIC_TOPICS",
    "normalize_type",
    "type_name",
    "ns_to_seconds",
    "stamp_seconds",
]

RANGE = "sensor_msgs/msg/Range"
SCAN = "sensor_msgs/msg/LaserScan"
CLOUD = "sensor_msgs/msg/PointCloud2"
#: Depth images (16UC1, 32FC1) and the camera intrinsics they need (:mod:`certgrid.readers.rosdepth`).
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF = "tf2_msgs/msg/TFMessage"
#: ROS 1's tf (tf1) message: the same transforms as tf2's.
TF1 = "tf/msg/tfMessage"
#: Transform message types (``/tf``, ``/tf_static``).
TF_TYPES = (TF, TF1)
READING_TYPES = (RANGE, SCAN, CLOUD, IMAGE)
#: Pose message types, in the default order of preference (after /tf).
POSE_TYPES = (ODOMETRY, POSE_COV, POSE)
#: Topics whose transforms are mounts, not poses.
TF_STATIC_TOPICS = ("/tf_static", "tf_static")


def normalize_type(name: str) -> str:
    """``sensor_msgs/Range`` -> ``sensor_msgs/msg/Range`` (ROS 2 spelling)."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Range`` -> ``sensor_msgs/Range`` (as users write it)."""
    return msgtype.replace("/msg/", "/")


def ns_to_seconds(ns) -> np.ndarray:
    """Integer nanoseconds to float64 seconds, without int->float rounding of the whole."""
    ns = np.asarray(ns, dtype=np.int64)
    return (ns // 1_000_000_000).astype(np.float64) + (ns % 1_000_000_000).astype(np.float64) / 1e9


def stamp_seconds(header) -> float:
    """A decoded ``std_msgs/Header``'s stamp in seconds."""
    return float(header.stamp.sec) + float(header.stamp.nanosec) / 1e9

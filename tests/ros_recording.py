"""One small recording, written in every log format certgrid reads.

Used by the reader tests: the same robot run (odometry poses, a 5-beam laser
scan at each pose, two sonars between the scans, static sonar mounts) written
with the formats' own writers -- ``mcap.writer.Writer`` (ROS 2 CDR or ROS 1),
``rosbags.rosbag1.Writer``, ``rosbags.rosbag2.Writer`` (sqlite3, mcap) -- and
as a CARMEN text log (ROBOTLASER1, SONAR, ODOM lines).  Times are multiples of
1/8 s and values float32-exact, so every format stores them exactly.
"""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
# Noetic's store has no tf2_msgs; its definition is one line.
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))

RANGE = "sensor_msgs/msg/Range"
T0 = 100.0
N_SCANS = 6
ANGLE_MIN = float(np.float32(-0.5))
ANGLE_INC = float(np.float32(0.25))
RANGE_MAX = 8.0
SONAR_FOV = 0.5
SONARS = {"sonar0": (0.125, 0.0625, 0.5), "sonar1": (0.125, -0.0625, -0.5)}


def scan_time(k: int) -> float:
    return T0 + 0.5 * k


def sonar_time(k: int) -> float:
    return T0 + 0.5 * k + 0.25


def pose(k: int) -> tuple[float, float, float]:
    return 0.25 * k, 0.125 * k, 0.125 * k


def scan_ranges(k: int) -> list[float]:
    r = [1.0 + 0.125 * k, 2.0, 2.5 + 0.25 * k, 3.0, 4.0]
    if k == 2:
        r[1] = math.nan  # dropped and counted
    if k == 3:
        r[4] = math.inf  # no return: kept
    return r


def sonar_range(k: int, i: int) -> float:
    return 0.5 + 0.125 * k + 0.25 * i


def expected() -> dict:
    """Poses and readings (sensor order: laser, sonar0, sonar1) the readers must give."""
    poses = np.array([(scan_time(k), *pose(k)) for k in range(N_SCANS)])
    rows = []
    for k in range(N_SCANS):
        for b, r in enumerate(scan_ranges(k)):
            if not math.isnan(r):
                rows.append((scan_time(k), 0, r, ANGLE_MIN + b * ANGLE_INC))
        for i in range(2):
            rows.append((sonar_time(k), 1 + i, sonar_range(k, i), 0.0))
    rows.sort(key=lambda row: row[0])
    a = np.array(rows)
    return {
        "poses": poses,
        "time": a[:, 0],
        "sensor": a[:, 1].astype(np.int32),
        "range": a[:, 2].astype(np.float32),
        "bearing": a[:, 3].astype(np.float32),
    }


# ---------------------------------------------------------------------------
# ROS messages


def _stamp(store, t: float):
    sec = math.floor(t)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))


def _header(store, t: float, frame: str):
    H = store.types["std_msgs/msg/Header"]
    if store is ROS1:
        return H(seq=0, stamp=_stamp(store, t), frame_id=frame)
    return H(stamp=_stamp(store, t), frame_id=frame)


def _quaternion(store, yaw: float):
    return store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _vector(store, name, x, y, z=0.0):
    return store.types[name](x=float(x), y=float(y), z=float(z))


def range_msg(store, t: float, frame: str, r: float, *, radiation=0, fov=SONAR_FOV, lo=0.02, hi=3.0):
    return store.types["sensor_msgs/msg/Range"](
        header=_header(store, t, frame),
        radiation_type=radiation,
        field_of_view=fov,
        min_range=lo,
        max_range=hi,
        range=r,
    )


def scan_msg(store, t: float, frame: str, ranges, *, angle_min=ANGLE_MIN, angle_inc=ANGLE_INC):
    n = len(ranges)
    return store.types["sensor_msgs/msg/LaserScan"](
        header=_header(store, t, frame),
        angle_min=angle_min,
        angle_max=angle_min + (n - 1) * angle_inc,
        angle_increment=angle_inc,
        time_increment=0.0,
        scan_time=0.0,
        range_min=0.05,
        range_max=RANGE_MAX,
        ranges=np.array(ranges, np.float32),
        intensities=np.zeros(0, np.float32),
    )


def odometry_msg(store, t: float, x: float, y: float, yaw: float):
    T = store.types
    p = T["geometry_msgs/msg/Pose"](
        position=_vector(store, "geometry_msgs/msg/Point", x, y), orientation=_quaternion(store, yaw)
    )
    tw = T["geometry_msgs/msg/Twist"](
        linear=_vector(store, "geometry_msgs/msg/Vector3", 0, 0),
        angular=_vector(store, "geometry_msgs/msg/Vector3", 0, 0),
    )
    return T["nav_msgs/msg/Odometry"](
        header=_header(store, t, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=np.zeros(36)),
    )


def transform(store, t: float, parent: str, child: str, x: float, y: float, yaw: float):
    T = store.types
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(store, t, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=_vector(store, "geometry_msgs/msg/Vector3", x, y), rotation=_quaternion(store, yaw)
        ),
    )


def quaternion_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the rotation ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def transform3d(store, t: float, parent: str, child: str, x, y, yaw, z=0.0, roll=0.0, pitch=0.0):
    """A 3-D ``TransformStamped``: translation ``(x, y, z)``, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    T = store.types
    qx, qy, qz, qw = quaternion_rpy(roll, pitch, yaw)
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(store, t, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=_vector(store, "geometry_msgs/msg/Vector3", x, y, z),
            rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )


def tf_msg(store, transforms, msgtype: str = "tf2_msgs/msg/TFMessage"):
    return store.types[msgtype](transforms=transforms)


def recording(store) -> list[tuple[str, str, int, object]]:
    """``(topic, msgtype, log_ns, message)`` of the run, in log order."""
    out = [
        (
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            int((T0 - 1) * 1e9),
            tf_msg(store, [transform(store, T0 - 1, "base_link", f, *m) for f, m in SONARS.items()]),
        )
    ]
    for k in range(N_SCANS):
        t = scan_time(k)
        out.append(("/odom", "nav_msgs/msg/Odometry", int(t * 1e9), odometry_msg(store, t, *pose(k))))
        out.append(
            ("/scan", "sensor_msgs/msg/LaserScan", int(t * 1e9) + 1000, scan_msg(store, t, "base_link", scan_ranges(k)))
        )
        ts = sonar_time(k)
        for i, frame in enumerate(SONARS):
            out.append(
                ("/sonar", "sensor_msgs/msg/Range", int(ts * 1e9) + i, range_msg(store, ts, frame, sonar_range(k, i)))
            )
    return out


def serialize(store, msg, msgtype: str) -> bytes:
    if store is ROS1:
        return bytes(store.serialize_ros1(msg, msgtype))
    return bytes(store.serialize_cdr(msg, msgtype))


# ---------------------------------------------------------------------------
# Writers


def write_mcap(
    path: Path,
    records=None,
    *,
    ros1: bool = False,
    compression: str = "zstd",
    chunked: bool = True,
    summary: bool = True,
) -> Path:
    """An MCAP file written with ``mcap.writer.Writer`` (ros2msg/cdr or ros1msg/ros1)."""
    store = ROS1 if ros1 else ROS2
    records = recording(store) if records is None else records
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    options = (
        {}
        if summary
        else dict(
            repeat_channels=False,
            repeat_schemas=False,
            use_statistics=False,
            use_summary_offsets=False,
            index_types=IndexType.NONE,
        )
    )
    with open(path, "wb") as f:
        w = McapWriter(f, compression=kinds[compression], use_chunking=chunked, **options)
        w.start(profile="ros1" if ros1 else "ros2")
        channels = {}
        for topic, msgtype, log_ns, msg in records:
            if topic not in channels:
                name = msgtype.replace("/msg/", "/") if ros1 else msgtype
                text, _md5 = store.generate_msgdef(msgtype, ros_version=1 if ros1 else 2)
                sid = w.register_schema(name, "ros1msg" if ros1 else "ros2msg", text.encode())
                channels[topic] = w.register_channel(topic, "ros1" if ros1 else "cdr", sid)
            w.add_message(channels[topic], log_time=log_ns, publish_time=log_ns, data=serialize(store, msg, msgtype))
        w.finish()
    return path


def write_bag1(path: Path, records=None, *, compression: str | None = None) -> Path:
    """A ROS 1 bag written with ``rosbags.rosbag1.Writer`` (chunks optionally bz2 or lz4)."""
    records = recording(ROS1) if records is None else records
    w = Bag1Writer(path)
    if compression:
        w.set_compression(getattr(Bag1Writer.CompressionFormat, compression.upper()))
    with w:
        conns = {}
        for topic, msgtype, log_ns, msg in records:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS1)
            w.write(conns[topic], log_ns, serialize(ROS1, msg, msgtype))
    return path


def write_bag2(path: Path, records=None, *, storage: str = "sqlite3", per_message: bool = False) -> Path:
    """A ROS 2 bag folder written with ``rosbags.rosbag2.Writer`` (messages zstd-compressed one
    by one with ``per_message``)."""
    records = recording(ROS2) if records is None else records
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    w = Bag2Writer(path, version=9, storage_plugin=plugin)
    if per_message:
        w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        conns = {}
        for topic, msgtype, log_ns, msg in records:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS2)
            w.write(conns[topic], log_ns, serialize(ROS2, msg, msgtype))
    return path


def _num(v: float) -> str:
    return repr(float(v))


def carmen_lines() -> list[str]:
    """The run as CARMEN log lines (ROBOTLASER1 carries the poses, SONAR the sonars)."""
    lines = ["# CARMEN Logfile", "# file format is one message per line", "PARAM robot_frontlaser_offset 0.0 nohost 0"]
    offsets = " ".join(f"{_num(x)} {_num(y)} {_num(th)}" for x, y, th in SONARS.values())
    for k in range(N_SCANS):
        t = scan_time(k)
        x, y, th = pose(k)
        r = scan_ranges(k)
        fov = (len(r) - 1) * ANGLE_INC
        lines.append(f"ODOM {_num(x)} {_num(y)} {_num(th)} 0 0 0 {_num(t)} host {_num(t)}")
        lines.append(
            " ".join(
                [
                    "ROBOTLASER1",
                    "0",
                    _num(ANGLE_MIN),
                    _num(fov),
                    _num(ANGLE_INC),
                    _num(RANGE_MAX),
                    "0.01",
                    "0",
                    str(len(r)),
                    *map(_num, r),
                    "0",
                    _num(x),
                    _num(y),
                    _num(th),
                    _num(x),
                    _num(y),
                    _num(th),
                    "0 0 0 0 0",
                    _num(t),
                    "host",
                    _num(t),
                ]
            )
        )
        ts = sonar_time(k)
        sonar = " ".join(_num(sonar_range(k, i)) for i in range(2))
        lines.append(f"SONAR {_num(SONAR_FOV)} 2 {sonar} {offsets} {_num(ts)} host {_num(ts)}")
    return lines


def write_carmen(path: Path, *, gz: bool = False, lines=None) -> Path:
    text = "\n".join(carmen_lines() if lines is None else lines) + "\n"
    if gz:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


# ---------------------------------------------------------------------------
# A robot scanning a rectangular room at known poses (tf frames, Range rings)

#: The room's walls: x in [-ROOM_X, ROOM_X], y in [-ROOM_Y, ROOM_Y] (map frame).
ROOM_X, ROOM_Y = 3.0, 2.0
#: map -> odom, a constant offset: the odom frame's walls are shifted by it.
MAP_ODOM = (0.5, -0.25, 0.0)
#: base -> laser mount, and the laser's beams.
LASER_MOUNT = (0.25, 0.125, 0.5)
ROOM_BEAMS = 120
#: The infrared ring: radius, count, field of view (rad), range limits (m).
RING = (0.125, 8, 0.05, 0.1, 5.0)
ROOM_POSES = 16
# Noetic's store has no tf1 message either.
TF1 = "tf/msg/tfMessage"
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF1))


def room_pose(k: int) -> tuple[float, float, float]:
    """The robot's pose ``k`` in the odom frame (float32-exact)."""
    return -1.0 + 0.125 * k, -0.5 + 0.0625 * k, 0.375 * k


def room_time(k: int) -> float:
    return T0 + 0.5 * k


def wall_range(x: float, y: float, a: float) -> float:
    """Distance from ``(x, y)`` (map frame, inside the room) along heading ``a`` to the walls."""
    c, s = math.cos(a), math.sin(a)
    hits = []
    if abs(c) > 1e-12:
        hits.append(((ROOM_X if c > 0 else -ROOM_X) - x) / c)
    if abs(s) > 1e-12:
        hits.append(((ROOM_Y if s > 0 else -ROOM_Y) - y) / s)
    return min(h for h in hits if h > 0)


def _in_map(k: int, mount: tuple[float, float, float]) -> tuple[float, float, float]:
    """The map-frame pose of a sensor mounted at ``mount`` on the robot at pose ``k``."""
    ox, oy, oth = MAP_ODOM
    x, y, th = room_pose(k)
    bx, by = ox + math.cos(oth) * x - math.sin(oth) * y, oy + math.sin(oth) * x + math.cos(oth) * y
    mx, my, mth = mount
    return (
        bx + math.cos(th + oth) * mx - math.sin(th + oth) * my,
        by + math.sin(th + oth) * mx + math.cos(th + oth) * my,
        th + oth + mth,
    )


def beam_3d(k: int, mount: tuple, a: float) -> tuple[float, float, float]:
    """Where beam ``a`` (sensor frame, in its scan plane) of a sensor on the 3-D ``mount``
    ``(x, y, yaw, z, roll, pitch)`` meets the room at pose ``k``: ``(range, heading, height)``,
    the nearer of a wall and the floor (height 0 in the base frame).  ``heading`` is the
    beam's map-frame heading (nan for a beam straight down)."""
    x, y, th = _in_map(k, mount[:3])
    z, roll, pitch = mount[3:]
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    ca, sa = math.cos(a), math.sin(a)
    # Ry(pitch) Rx(roll) (cos a, sin a, 0)
    dx, dy, dz = cp * ca + sp * sr * sa, cr * sa, -sp * ca + cp * sr * sa
    h = math.hypot(dx, dy)
    heading = th + math.atan2(dy, dx)
    wall = wall_range(x, y, heading) / h if h > 1e-12 else math.inf
    floor = z / -dz if dz < -1e-12 else math.inf
    r = min(wall, floor)
    return r, heading, z + r * dz


#: The depth camera's rays in its level frame (x forward, y left, z up): azimuths and elevations (rad).
DEPTH_AZIMUTHS = tuple(-0.6 + 0.05 * i for i in range(25))
DEPTH_ELEVATIONS = (-0.3, -0.15, 0.0, 0.15)
#: Height of the depth camera (m) above the floor (the base frame's z = 0).
DEPTH_Z = 0.4


def depth_points(k: int) -> list[tuple[float, float, float]]:
    """The depth camera's points at pose ``k`` in its optical frame (z forward, x right, y down),
    mounted at :data:`LASER_MOUNT`, :data:`DEPTH_Z` high: each ray ends on a wall or the floor."""
    x, y, th = _in_map(k, LASER_MOUNT)
    out = []
    for e in DEPTH_ELEVATIONS:
        for a in DEPTH_AZIMUTHS:
            d = (math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e))
            t = wall_range(x, y, th + a) / math.cos(e)
            if d[2] < 0:
                t = min(t, DEPTH_Z / -d[2])
            out.append((-t * d[1], -t * d[2], t * d[0]))
    return out


def depth_points_below(height: float) -> int:
    """How many of the depth camera's points over the run lie below ``height`` (base frame)."""
    return sum(DEPTH_Z - y < height for k in range(ROOM_POSES) for _x, y, _z in depth_points(k))


def cloud_msg(store, t: float, frame: str, pts):
    """A ``sensor_msgs/PointCloud2`` of float32 ``x, y, z`` points."""
    T = store.types
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    data = np.array(pts, np.float32).tobytes()
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(store, t, frame),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(pts),
        data=np.frombuffer(data, np.uint8),
        is_dense=False,
    )


def ring_mounts() -> dict[str, tuple[float, float, float]]:
    radius, count, *_ = RING
    out = {}
    for i in range(count):
        a = 2 * math.pi * i / count
        out[f"ir{i}"] = (radius * math.cos(a), radius * math.sin(a), a)
    return out


def room_recording(
    store,
    *,
    base: str = "base_link",
    mounts_on: str = "/tf_static",
    prefix: str = "",
    tf_type: str = "tf2_msgs/msg/TFMessage",
    sensors: str = "laser",
    radiation: int = 1,
    solid: tuple[float, float, float] | None = None,
) -> list[tuple[str, str, int, object]]:
    """``(topic, msgtype, log_ns, message)`` of the room run: ``map -> odom`` (constant, on /tf),
    ``odom -> base`` (moving, on /tf), the sensors' mounts on ``mounts_on`` (``/tf_static``, or
    ``/tf`` republished with every pose as tf1's static publisher does), frame ids written
    with ``prefix`` (``"/"``: ROS 1 style), and a laser scan (``sensors="laser"``) or a ring of
    ``sensor_msgs/Range`` (``"ring"``, ``radiation`` 1 infrared) at each pose.  ``solid``
    ``(z, roll, pitch)`` mounts the laser in 3-D: its beams end on a wall or on the floor."""
    f = lambda name: prefix + name  # noqa: E731
    mounts = {"laser": LASER_MOUNT} if sensors == "laser" else ring_mounts()
    mount_tfs = lambda t: [transform(store, t, f(base), f(n), *m) for n, m in mounts.items()]  # noqa: E731
    if solid is not None:
        mount_tfs = lambda t: [transform3d(store, t, f(base), f("laser"), *LASER_MOUNT, *solid)]  # noqa: E731
    if sensors == "depth":
        x, y, yaw = LASER_MOUNT
        optical = (x, y, yaw - math.pi / 2, DEPTH_Z, -math.pi / 2, 0.0)
        mount_tfs = lambda t: [transform3d(store, t, f(base), f("camera_optical"), *optical)]  # noqa: E731
    out = []
    if mounts_on == "/tf_static":
        out.append(("/tf_static", tf_type, int((T0 - 1) * 1e9), tf_msg(store, mount_tfs(T0 - 1), tf_type)))
    radius, count, fov, lo, hi = RING
    for k in range(ROOM_POSES):
        t = room_time(k)
        links = [
            transform(store, t, f("map"), f("odom"), *MAP_ODOM),
            transform(store, t, f("odom"), f(base), *room_pose(k)),
        ]
        if mounts_on == "/tf":
            links += mount_tfs(t)
        out.append(("/tf", tf_type, int(t * 1e9), tf_msg(store, links, tf_type)))
        if sensors == "laser":
            x, y, th = _in_map(k, LASER_MOUNT)
            inc = 2 * math.pi / ROOM_BEAMS
            if solid is None:
                ranges = [wall_range(x, y, th - math.pi + b * inc) for b in range(ROOM_BEAMS)]
            else:
                ranges = [beam_3d(k, (*LASER_MOUNT, *solid), -math.pi + b * inc)[0] for b in range(ROOM_BEAMS)]
            msg = scan_msg(store, t, f("laser"), ranges, angle_min=-math.pi, angle_inc=inc)
            out.append(("/scan", "sensor_msgs/msg/LaserScan", int(t * 1e9) + 1000, msg))
        elif sensors == "depth":
            msg = cloud_msg(store, t, f("camera_optical"), depth_points(k))
            out.append(("/camera/points", "sensor_msgs/msg/PointCloud2", int(t * 1e9) + 1000, msg))
        else:
            for i, (name, mount) in enumerate(mounts.items()):
                x, y, th = _in_map(k, mount)
                r = wall_range(x, y, th)
                msg = range_msg(store, t, f(name), r, radiation=radiation, fov=fov, lo=lo, hi=hi)
                out.append(("/ir", "sensor_msgs/msg/Range", int(t * 1e9) + 1000 + i, msg))
    return out


def write_mcap_ros2(path: Path, records) -> Path:
    """An MCAP file written with ``mcap_ros2.writer.Writer`` (messages given as dicts)."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {}
        for topic, msgtype, log_ns, msg in records:
            if msgtype not in schemas:
                text, _md5 = ROS2.generate_msgdef(msgtype, ros_version=2)
                schemas[msgtype] = w.register_msgdef(msgtype, text)
            w.write_message(topic, schemas[msgtype], _as_dict(msg), log_time=log_ns, publish_time=log_ns)
        w.finish()
    return path


def _as_dict(msg):
    """A rosbags message as the plain values ``mcap_ros2`` serialises."""
    if hasattr(msg, "__dataclass_fields__"):
        return {k: _as_dict(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [_as_dict(m) for m in msg]
    return msg


class _Ros1Message:
    """What ``mcap_ros1.writer.Writer`` asks of a genpy message, for a rosbags message."""

    def __init__(self, msg, msgtype: str):
        self._type = msgtype.replace("/msg/", "/")
        self.__class__ = type("Msg", (_Ros1Message,), {"_full_text": ROS1.generate_msgdef(msgtype)[0]})
        self._data = serialize(ROS1, msg, msgtype)

    def serialize(self, buffer) -> None:
        buffer.write(self._data)


def write_mcap_ros1(path: Path, records) -> Path:
    """An MCAP file written with ``mcap_ros1.writer.Writer``."""
    from mcap_ros1.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        for topic, msgtype, log_ns, msg in records:
            w.write_message(topic, _Ros1Message(msg, msgtype), log_time=log_ns, publish_time=log_ns)
        w.finish()
    return path


def set_bag2_metadata(folder: Path, **values) -> Path:
    """A ROS 2 bag folder with metadata.yaml's ``values`` changed (``version=10``)."""
    import yaml

    meta = folder / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"].update(values)
    meta.write_text(yaml.safe_dump(doc))
    return folder


def zstd_bomb(size: int, piece: int = 1 << 24) -> bytes:
    """``size`` zero bytes zstd-compressed by streaming (never all in memory), content size unstated."""
    import zstandard

    c = zstandard.ZstdCompressor(level=1, write_content_size=False).compressobj()
    zeros = bytes(piece)
    out = [c.compress(zeros) for _ in range(size // piece)]
    return b"".join([*out, c.flush()])


def plant_message(folder: Path, topic: str, data: bytes) -> Path:
    """A sqlite3 ROS 2 bag with the first message of ``topic`` replaced by ``data`` (as stored)."""
    import sqlite3

    (db,) = folder.glob("*.db3")
    with sqlite3.connect(db) as con:
        (tid,) = con.execute("SELECT id FROM topics WHERE name = ?", (topic,)).fetchone()
        (mid,) = con.execute("SELECT min(id) FROM messages WHERE topic_id = ?", (tid,)).fetchone()
        con.execute("UPDATE messages SET data = ? WHERE id = ?", (data, mid))
    return folder

"""A simulated run as a log: the :class:`Recording` and its writers, one per log format.

The simulator (:func:`certgrid.readers.simulate.simulate`) turns a run into a
:class:`Recording` (quantised times, poses and ranges, so that every format
stores the same numbers); :func:`write_log` writes it, with the true path
beside it when the odometry drifts, all or none
(:mod:`certgrid.readers.atomic`), as

* CSV (:func:`format_recording`: the layout :mod:`certgrid.readers.csvlog` reads),
* MCAP with ROS 2 CDR messages (``mcap.writer.Writer``, zstd chunks, the
  ``ros2msg`` schemas rosbags generates),
* a ROS 1 bag (``rosbags.rosbag1.Writer``, uncompressed or lz4 chunks),
* a ROS 2 bag folder (``rosbags.rosbag2.Writer``, sqlite3 or mcap storage).

The readers of the same formats are beside this module, in ``certgrid.readers``,
as rosbags keeps a format's reader and writer together.

Messages (one per sensor and step, all stamped with the step's time):

========================  ==============================  ===========================
sensor kind               message                         topic (unless configured)
========================  ==============================  ===========================
sonar, infrared           ``sensor_msgs/Range``           ``/sonar``, ``/infrared``
laser                     ``sensor_msgs/LaserScan``       ``/scan``
points                    ``sensor_msgs/PointCloud2``     ``/points``
poses (odometry)          ``nav_msgs/Odometry``           ``/odom`` (odom -> base_link)
mounts                    ``tf2_msgs/TFMessage``          ``/tf_static`` (base_link -> frame)
========================  ==============================  ===========================

``header.frame_id`` is the sensor's ``frame_id`` (default: its name), so
certgrid's ROS readers name the sensors as the CSV does.  A Range carries
``radiation_type`` 0 (sonar) or 1 (infrared), ``field_of_view`` = twice the
half-angle and the sensor's ``min_range``/``max_range`` (for the Pioneer
preset the 3 m mapping cutoff, so a bag builds the same map without a
config).  A LaserScan's beam ``k`` is at ``angle_min + k angle_increment``
(float32 fields, the bearings the CSV writes); no return is ``+inf``
(REP 117).  A PointCloud2 holds float64 ``x, y, z`` (z = 0) in the sensor
frame: float64 so that ``hypot(x, y)`` and ``atan2(y, x)`` read back to the
CSV's float32 range and bearing exactly.  A 3-D run's cloud
(:mod:`certgrid.readers.world3d`) holds float32 ``x, y, z`` in the sensor
frame, and ``/tf_static`` carries each mount's height, roll and pitch.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from certgrid.readers import atomic
from certgrid.readers.base import CONE_KINDS, InputError, PoseTrack, Sensor

__all__ = [
    "Recording",
    "LOG_FORMATS",
    "TOPICS",
    "ODOM_TOPIC",
    "TF_STATIC_TOPIC",
    "BASE_FRAME",
    "ODOM_FRAME",
    "DIGITS",
    "NO_HEIGHTS",
    "frame_of",
    "topic_of",
    "to_ns",
    "quantize",
    "ros_records",
    "format_recording",
    "format_poses",
    "write_csv",
    "write_mcap",
    "write_bag1",
    "write_bag2",
    "BAG_FILES",
    "is_bag_folder",
    "bag_folder_problem",
    "log_format",
    "log_target",
    "truth_path",
    "check_log",
    "write_log",
]

#: Log formats and the name suffix that selects each (``""``: a ROS 2 bag folder).
LOG_FORMATS = {"csv": ".csv", "mcap": ".mcap", "ros1": ".bag", "ros2": ""}
#: Digits after the point in the CSV log (0.1 mm, 0.0001 s, 0.0001 rad); every format stores these values.
DIGITS = 4
#: Why a 3-D run (a :class:`Recording` with ``z``) has no CSV log.
NO_HEIGHTS = "a CSV log holds no point heights: write a 3-D run as .mcap, .bag or a ROS 2 bag"
#: Default topic of each sensor kind.
TOPICS = {"sonar": "/sonar", "infrared": "/infrared", "laser": "/scan", "points": "/points"}
ODOM_TOPIC = "/odom"
TF_STATIC_TOPIC = "/tf_static"
BASE_FRAME = "base_link"
ODOM_FRAME = "odom"
RADIATION = {"sonar": 0, "infrared": 1}
RANGE, SCAN, CLOUD = "sensor_msgs/msg/Range", "sensor_msgs/msg/LaserScan", "sensor_msgs/msg/PointCloud2"
ODOMETRY, TF = "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
FLOAT64 = 8  # sensor_msgs/PointField.FLOAT64
FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


@dataclass(frozen=True)
class Recording:
    """A simulated run, quantised as the CSV writes it, ready for any format.

    Attributes
    ----------
    sensors : list of Sensor
        Every sensor, with kind and mount.
    time : ndarray of float64, shape (steps,)
        Step times, seconds.
    pose : ndarray of float64, shape (steps, 3)
        The logged robot pose (x, y, yaw) at each step: the odometry, drifted
        if the run has drift.
    column_sensor : ndarray of int64, shape (columns,)
        The sensor of each reading column (one column per sonar or infrared
        sensor, per laser beam, per stereo ray).
    column_bearing : ndarray of float32, shape (columns,)
        Bearing of each column from its sensor's axis, radians (0 for cones).
    range : ndarray of float64, shape (steps, columns)
        Ranges, metres; ``inf`` is a laser beam without return.
    emit : ndarray of bool, shape (steps, columns)
        Whether the reading is in the log (a stereo ray that found no texture
        gives no point).
    truth : ndarray of float64, shape (steps, 3), or None
        The true pose when the logged one drifts.
    scans : dict
        ``{sensor index: (angle_min, angle_increment)}`` (float32 values) of
        each laser.
    z : ndarray of float64, shape (steps, columns), or None
        A 3-D run's point heights in the sensor frame (the point is
        ``(range cos bearing, range sin bearing, z)``); its clouds are float32
        ``x, y, z``, and it has no CSV form.  None: a planar run.
    """

    sensors: list[Sensor]
    time: np.ndarray
    pose: np.ndarray
    column_sensor: np.ndarray
    column_bearing: np.ndarray
    range: np.ndarray
    emit: np.ndarray
    truth: np.ndarray | None
    scans: dict
    z: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time)

    def columns_of(self, i: int) -> np.ndarray:
        """Column indices of sensor ``i``, in beam order."""
        return np.flatnonzero(self.column_sensor == i)

    @property
    def poses(self) -> PoseTrack:
        """The logged pose track (copies of the arrays)."""
        return PoseTrack(self.time.copy(), *(self.pose[:, j].copy() for j in range(3)))

    @property
    def reading_count(self) -> int:
        """Readings in the log (every emitted column of every step)."""
        return int(np.count_nonzero(self.emit))


def frame_of(sensor: Sensor) -> str:
    return sensor.frame_id or sensor.name


def topic_of(sensor: Sensor) -> str:
    return sensor.topic or TOPICS[sensor.kind]


def to_ns(t: np.ndarray) -> np.ndarray:
    """Seconds to integer nanoseconds (int64)."""
    return np.round(np.asarray(t, np.float64) * 1e9).astype(np.int64)


def _fmt(values: np.ndarray) -> list[str]:
    """Fixed-point text of floats, with no ``-0.0000``."""
    out = [f"{v:.{DIGITS}f}" for v in values.tolist()]
    zero = f"{0:.{DIGITS}f}"
    return [zero if s == "-" + zero else s for s in out]


def quantize(values: np.ndarray) -> np.ndarray:
    """The float64 values the CSV text of ``values`` reads back as (:data:`DIGITS` after the point),
    same shape: what every log format of a :class:`Recording` stores."""
    a = np.asarray(values, np.float64)
    return np.array([float(s) for s in _fmt(a.ravel())], np.float64).reshape(a.shape)


# ---------------------------------------------------------------------------
# Messages


def _typestores():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    if TF not in ros1.types:  # Noetic's store has no tf2_msgs; its definition is one line
        ros1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    return ros1, ros2


class _Messages:
    """Builds rosbags message objects for one typestore (ROS 1 or ROS 2)."""

    def __init__(self, store, ros1: bool):
        self.store, self.ros1, self.T = store, ros1, store.types

    def stamp(self, ns: int):
        return self.T["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))

    def header(self, ns: int, frame: str, seq: int = 0):
        H = self.T["std_msgs/msg/Header"]
        if self.ros1:
            return H(seq=seq, stamp=self.stamp(ns), frame_id=frame)
        return H(stamp=self.stamp(ns), frame_id=frame)

    def vector(self, name: str, x: float, y: float, z: float = 0.0):
        return self.T[name](x=float(x), y=float(y), z=float(z))

    def quaternion(self, yaw: float, roll: float = 0.0, pitch: float = 0.0):
        if roll or pitch:  # a 3-D mount: Rz(yaw) Ry(pitch) Rx(roll) as a quaternion
            cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
            cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
            return self.T["geometry_msgs/msg/Quaternion"](
                x=sr * cp * cy - cr * sp * sy,
                y=cr * sp * cy + sr * cp * sy,
                z=cr * cp * sy - sr * sp * cy,
                w=cr * cp * cy + sr * sp * sy,
            )
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def tf_static(self, ns: int, sensors: Sequence[Sensor]):
        T = self.T
        transforms = [
            T["geometry_msgs/msg/TransformStamped"](
                header=self.header(ns, BASE_FRAME),
                child_frame_id=frame_of(s),
                transform=T["geometry_msgs/msg/Transform"](
                    translation=self.vector("geometry_msgs/msg/Vector3", s.x, s.y, s.z or 0.0),
                    rotation=self.quaternion(s.yaw, s.roll or 0.0, s.pitch or 0.0),
                ),
            )
            for s in sensors
        ]
        return T[TF](transforms=transforms)

    def odometry(self, ns: int, seq: int, x: float, y: float, yaw: float):
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](
            position=self.vector("geometry_msgs/msg/Point", x, y), orientation=self.quaternion(yaw)
        )
        zero = self.vector("geometry_msgs/msg/Vector3", 0, 0)
        return T[ODOMETRY](
            header=self.header(ns, ODOM_FRAME, seq),
            child_frame_id=BASE_FRAME,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
            ),
        )

    def range(self, ns: int, seq: int, s: Sensor, r: float):
        return self.T[RANGE](
            header=self.header(ns, frame_of(s), seq),
            radiation_type=RADIATION[s.kind],
            field_of_view=float(2 * s.half_angle),
            min_range=float(s.min_range or 0.0),
            max_range=float(s.max_range),
            range=float(r),
        )

    def scan(self, ns: int, seq: int, s: Sensor, angle_min: float, increment: float, ranges: np.ndarray):
        n = len(ranges)
        return self.T[SCAN](
            header=self.header(ns, frame_of(s), seq),
            angle_min=angle_min,
            angle_max=float(np.float32(angle_min + (n - 1) * increment)),
            angle_increment=increment,
            time_increment=0.0,
            scan_time=0.0,
            range_min=float(s.min_range or 0.0),
            range_max=float(s.max_range),
            ranges=np.asarray(ranges, np.float32),
            intensities=np.zeros(0, np.float32),
        )

    def cloud(self, ns: int, seq: int, s: Sensor, r: np.ndarray, bearing: np.ndarray, z: np.ndarray | None = None):
        T = self.T
        b = bearing.astype(np.float64)
        height = np.zeros(len(r)) if z is None else z
        dtype, size, kind = ("<f8", 8, FLOAT64) if z is None else ("<f4", 4, FLOAT32)
        xyz = np.stack([r * np.cos(b), r * np.sin(b), height], axis=1).astype(dtype)
        fields = [
            T["sensor_msgs/msg/PointField"](name=c, offset=size * i, datatype=kind, count=1)
            for i, c in enumerate("xyz")
        ]
        return T[CLOUD](
            header=self.header(ns, frame_of(s), seq),
            height=1,
            width=len(r),
            fields=fields,
            is_bigendian=False,
            point_step=3 * size,
            row_step=3 * size * len(r),
            data=np.frombuffer(xyz.tobytes(), np.uint8),
            is_dense=True,
        )


def ros_records(rec: Recording, store, *, ros1: bool) -> Iterator[tuple[str, str, int, object]]:
    """``(topic, msgtype, log_ns, message)`` of the recording, in log order.

    First ``/tf_static`` (at the first step's time), then per step the
    odometry and one message per sensor.
    """
    m = _Messages(store, ros1)
    ns = to_ns(rec.time)
    yield TF_STATIC_TOPIC, TF, int(ns[0]), m.tf_static(int(ns[0]), rec.sensors)
    cols = [rec.columns_of(i) for i in range(len(rec.sensors))]
    for k in range(len(rec)):
        t = int(ns[k])
        x, y, yaw = (float(v) for v in rec.pose[k])
        yield ODOM_TOPIC, ODOMETRY, t, m.odometry(t, k, x, y, yaw)
        for i, s in enumerate(rec.sensors):
            c = cols[i]
            topic = topic_of(s)
            if s.kind in RADIATION:
                yield topic, RANGE, t, m.range(t, k, s, rec.range[k, c[0]])
            elif s.kind == "laser":
                angle_min, inc = rec.scans[i]
                yield topic, SCAN, t, m.scan(t, k, s, angle_min, inc, rec.range[k, c])
            else:
                keep = c[rec.emit[k, c]]
                z = None if rec.z is None else rec.z[k, keep]
                yield topic, CLOUD, t, m.cloud(t, k, s, rec.range[k, keep], rec.column_bearing[keep], z)


def _serialize(store, msg, msgtype: str, ros1: bool) -> bytes:
    return bytes(store.serialize_ros1(msg, msgtype) if ros1 else store.serialize_cdr(msg, msgtype))


# ---------------------------------------------------------------------------
# CSV


def _bearing_text(b: np.float32) -> str:
    """Shortest text that reads back (via float64, as the CSV reader does) as the float32 ``b``."""
    text = str(np.float32(b))
    return text if np.float32(float(text)) == np.float32(b) else repr(float(b))


def format_recording(rec: Recording) -> str:
    """The CSV log of a recording: per step one pose row, then its readings in column order.

    ``time,x,y,yaw,sensor,range``, plus a ``bearing`` column (radians from
    the sensor axis, empty for sonar and infrared rows) when a laser or a
    stereo sensor is in the log.
    """
    kinds = {s.kind for s in rec.sensors}
    with_bearing = bool(kinds & {"laser", "points"})
    t = _fmt(rec.time)
    x, y, yaw = (_fmt(rec.pose[:, j]) for j in range(3))
    n = len(rec.column_sensor)
    r = _fmt(rec.range.ravel())
    names = [rec.sensors[i].name for i in rec.column_sensor.tolist()]
    if with_bearing:
        ray = [rec.sensors[i].kind not in CONE_KINDS for i in rec.column_sensor.tolist()]
        tail = ["," + (_bearing_text(b) if is_ray else "") for b, is_ray in zip(rec.column_bearing, ray)]
        header, pose_tail = "time,x,y,yaw,sensor,range,bearing\n", ",,,\n"
    else:
        tail, header, pose_tail = [""] * n, "time,x,y,yaw,sensor,range\n", ",,\n"
    every = bool(rec.emit.all())
    rows = [header]
    for k in range(len(rec)):
        rows.append(f"{t[k]},{x[k]},{y[k]},{yaw[k]}{pose_tail}")
        cols = range(n) if every else np.flatnonzero(rec.emit[k]).tolist()
        rows.extend(f"{t[k]},,,,{names[j]},{r[k * n + j]}{tail[j]}\n" for j in cols)
    return "".join(rows)


def format_poses(time: np.ndarray, pose: np.ndarray) -> str:
    """``time,x,y,yaw`` rows (the true path written beside a drifting log)."""
    t = _fmt(time)
    x, y, yaw = (_fmt(pose[:, j]) for j in range(3))
    return "time,x,y,yaw\n" + "".join(f"{a},{b},{c},{d}\n" for a, b, c, d in zip(t, x, y, yaw))


# ---------------------------------------------------------------------------
# Writers (to a path that does not exist yet)


def write_csv(rec: Recording, path: str) -> None:
    """The CSV log (:func:`format_recording`), UTF-8, ``\\n`` line ends."""
    with open(path, "x", encoding="utf-8", newline="") as f:
        f.write(format_recording(rec))


def write_mcap(rec: Recording, path: str) -> None:
    """MCAP, profile ``ros2``: ``ros2msg`` schemas, CDR messages, zstd chunks."""
    from mcap.writer import CompressionType, Writer

    _ros1, store = _typestores()
    with open(path, "xb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="certgrid simulate")
        channels, schemas = {}, {}
        for topic, msgtype, ns, msg in ros_records(rec, store, ros1=False):
            if topic not in channels:
                if msgtype not in schemas:
                    text, _digest = store.generate_msgdef(msgtype, ros_version=2)
                    schemas[msgtype] = w.register_schema(msgtype, "ros2msg", text.encode())
                channels[topic] = w.register_channel(topic, "cdr", schemas[msgtype])
            w.add_message(channels[topic], log_time=ns, publish_time=ns, data=_serialize(store, msg, msgtype, False))
        w.finish()


def write_bag1(rec: Recording, path: str, *, compress: bool = False) -> None:
    """A ROS 1 bag (format 2.0; chunks uncompressed, or lz4 with ``compress``); ``/tf_static`` latched."""
    from rosbags.rosbag1 import Writer

    store, _ros2 = _typestores()
    w = Writer(path)
    if compress:
        w.set_compression(Writer.CompressionFormat.LZ4)
    with w:
        conns = {}
        for topic, msgtype, ns, msg in ros_records(rec, store, ros1=True):
            if topic not in conns:
                conns[topic] = w.add_connection(
                    topic, msgtype, typestore=store, latching=1 if topic == TF_STATIC_TOPIC else None
                )
            w.write(conns[topic], ns, _serialize(store, msg, msgtype, True))


def _latched_qos():
    """The QoS tf2 offers on ``/tf_static``: reliable, transient local, keep last 1."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0, nsec=0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


def write_bag2(rec: Recording, path: str, storage: str = "sqlite3", *, compress: bool = False) -> None:
    """A ROS 2 bag folder (metadata version 9), sqlite3 or mcap storage; ``/tf_static``
    offered transient local, as tf2 publishes it, so a replay reaches late subscribers.

    ``compress``: zstd, the way each storage does it in ROS 2: mcap storage
    compresses its chunks (as ``ros2 bag record -s mcap`` with a zstd
    storage preset), sqlite3 storage is compressed as a whole file
    (``compression_mode: file``, ``FOLDER.db3.zstd``).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.writer import CompressionFormat, CompressionMode

    _ros1, store = _typestores()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    w = Writer(path, version=9, storage_plugin=plugin)
    if compress:
        mode = CompressionMode.STORAGE if storage == "mcap" else CompressionMode.FILE
        w.set_compression(mode, CompressionFormat.ZSTD)
    with w:
        conns = {}
        for topic, msgtype, ns, msg in ros_records(rec, store, ros1=False):
            if topic not in conns:
                qos = [_latched_qos()] if topic == TF_STATIC_TOPIC else []
                conns[topic] = w.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=qos)
            w.write(conns[topic], ns, _serialize(store, msg, msgtype, False))


#: The files of a ROS 2 bag folder certgrid writes: its metadata, and its storage files
#: (sqlite3 or mcap; ``.zstd`` when compressed as a whole file).
BAG_FILES = (".db3", ".mcap", ".db3.zstd", ".mcap.zstd")


def is_bag_folder(path: str) -> bool:
    """True if ``path`` is a folder (not a link to one) holding ``metadata.yaml`` and
    otherwise only storage files (:data:`BAG_FILES`): a ROS 2 bag certgrid could have written."""
    if os.path.islink(path) or not os.path.isdir(path):
        return False
    try:
        names = os.listdir(path)
    except OSError:
        return False
    return "metadata.yaml" in names and all(
        (n == "metadata.yaml" or n.endswith(BAG_FILES))
        and os.path.isfile(os.path.join(path, n))
        and not os.path.islink(os.path.join(path, n))
        for n in names
    )


def _write_errors() -> tuple:
    """What a writer raises when it cannot write (a full disk, a vanished folder)."""
    import sqlite3

    from rosbags.rosbag1 import WriterError as Bag1Error
    from rosbags.rosbag2 import WriterError as Bag2Error

    return OSError, sqlite3.Error, Bag1Error, Bag2Error


def bag_folder_problem(path: str) -> str | None:
    """Why the existing ``path`` may not be replaced by a ROS 2 bag folder, or None if it
    may: only a bag certgrid could have written (:func:`is_bag_folder`) is ever replaced,
    so that nothing else is deleted."""
    if is_bag_folder(path):
        return None
    what = "not a ROS 2 bag" if os.path.isdir(path) and not os.path.islink(path) else "a file, not a ROS 2 bag folder"
    return (
        f"exists and is {what} (metadata.yaml and .db3/.mcap files only), and only a bag is ever "
        "replaced: remove it or choose another name"
    )


# ---------------------------------------------------------------------------
# Log files


def log_format(path: str) -> str | None:
    """The format a log's name asks for, or None if it tells none.

    ``.csv`` CSV, ``.mcap`` MCAP, ``.bag`` ROS 1 bag; a name ending in ``/``
    or without a suffix is a ROS 2 bag folder (:data:`LOG_FORMATS`).
    """
    if path.endswith(("/", os.sep)):
        return "ros2"
    ext = os.path.splitext(path)[1].lower()
    return next((name for name, suffix in LOG_FORMATS.items() if ext == suffix), None)


def _check_format(path: str, fmt: str) -> None:
    if fmt not in LOG_FORMATS:
        raise InputError(path, f"unknown log format {fmt!r} (known: {', '.join(LOG_FORMATS)})")


def log_target(path: str, fmt: str) -> str:
    """The file or folder a log of format ``fmt`` named ``path`` is: ``run/`` is the bag folder ``run``."""
    return (path.rstrip("/" + os.sep) or path) if fmt == "ros2" else path


def truth_path(path: str, fmt: str) -> str:
    """``run.truth.csv`` beside ``run.csv``/``run.mcap``/``run.bag``, ``run.truth.csv`` beside folder ``run/``."""
    base = path.rstrip("/" + os.sep) or path
    if fmt != "ros2":
        base = os.path.splitext(base)[0]
    return base + ".truth.csv"


def check_log(path: str, fmt: str, *, overwrite: bool = False, truth: bool = False) -> list[str]:
    """Refuse, before any work, a log (and its truth file) that cannot or may not be written.

    An existing output needs ``overwrite``, and is only ever replaced by the
    same kind of output: a file by a file, a folder (a ROS 2 bag) only if it
    is a bag certgrid could have written (:func:`bag_folder_problem`).

    Parameters
    ----------
    path : str
        The log, as for :func:`write_log`.
    fmt : str
        Its format, a key of :data:`LOG_FORMATS`.
    overwrite : bool
    truth : bool
        The run drifts, so the true path goes beside the log (:func:`truth_path`).

    Returns
    -------
    list of str
        The outputs: the log (a ROS 2 bag without its trailing ``/``), then the truth file.

    Raises
    ------
    InputError
    """
    _check_format(path, fmt)
    target = log_target(path, fmt)
    atomic.check_target(target, overwrite=overwrite, folder=fmt == "ros2", replaceable=bag_folder_problem)
    if not truth:
        return [target]
    atomic.check_target(truth_path(path, fmt), overwrite=overwrite)
    return [target, truth_path(path, fmt)]


def write_log(
    rec: Recording,
    path: str,
    fmt: str | None = None,
    *,
    storage: str = "sqlite3",
    compress: bool = False,
    overwrite: bool = False,
    also: Sequence[tuple[str, atomic.Content]] = (),
) -> list[str]:
    """Write a recording as a log, and its true path beside it if it has one, all or none.

    Parameters
    ----------
    rec : Recording
    path : str
        The log: ``run.csv``, ``run.mcap``, ``run.bag``, or a ROS 2 bag folder
        (``run/`` or a name without a suffix).
    fmt : str, optional
        ``"csv"``, ``"mcap"``, ``"ros1"`` or ``"ros2"``; default: from the name (:func:`log_format`).
    storage : str
        A ROS 2 bag's storage, ``"sqlite3"`` or ``"mcap"``.
    compress : bool
        Compress a bag: ROS 1 lz4 chunks; ROS 2 zstd (mcap storage: its chunks;
        sqlite3: the whole file).  MCAP files always have zstd chunks.
    overwrite : bool
        Replace existing outputs (as :func:`check_log` allows).
    also : sequence of (path, content)
        More files written with the log, all or none (a 3-D run's truth voxels).

    Returns
    -------
    list of str
        The outputs written: the log, then ``STEM.truth.csv`` when ``rec.truth`` is set, then ``also``.

    Raises
    ------
    InputError
        The format is unknown or cannot be told from the name, an output may
        not be written, or writing failed (``PATH: cannot write (reason)``);
        nothing was changed.
    """
    fmt = fmt if fmt is not None else log_format(path)
    if fmt is None:
        raise InputError(
            path, "cannot tell the log format from the name (.csv, .mcap, .bag, or a folder name for a ROS 2 bag)"
        )
    _check_format(path, fmt)
    if fmt == "csv" and rec.z is not None:
        raise InputError(path, NO_HEIGHTS)
    if storage not in ("sqlite3", "mcap"):
        raise InputError(path, f"unknown ROS 2 bag storage {storage!r} (known: sqlite3, mcap)")
    writers = {
        "mcap": lambda p: write_mcap(rec, p),
        "ros1": lambda p: write_bag1(rec, p, compress=compress),
        "ros2": lambda p: write_bag2(rec, p, storage, compress=compress),
    }
    log = format_recording(rec).encode("utf-8") if fmt == "csv" else writers[fmt]
    outputs: list[tuple[str, atomic.Content]] = [(log_target(path, fmt), log)]
    if rec.truth is not None:
        outputs.append((truth_path(path, fmt), format_poses(rec.time, rec.truth).encode("utf-8")))
    check_log(path, fmt, overwrite=overwrite, truth=rec.truth is not None)
    for target, content in also:
        atomic.check_target(target, overwrite=overwrite)
        outputs.append((target, content))
    atomic.write_outputs(outputs, overwrite=overwrite, replaceable=bag_folder_problem, errors=_write_errors())
    return [p for p, _ in outputs]

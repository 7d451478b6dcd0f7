"""The data model every reader produces and the pipeline consumes.

Times are float64 seconds (log time, not wall time); lengths are metres and
angles radians.  A reader yields a :class:`Log`: the sensors it found, the pose
track (small, loaded first) and the range readings as a stream of
:class:`Readings` chunks, so memory is bounded by the chunk, not the log.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ParamName",
    "InputError",
    "file_digest",
    "certgrid_version",
    "one_line",
    "MAX_COORD",
    "MAX_TIME",
    "MIN_HALF_ANGLE",
    "coord_problem",
    "time_problem",
    "CLOCK_JUMPS",
    "JUMP_DROPPED",
    "OUTSIDE_WINDOW",
    "NOT_SELECTED",
    "clock_jump_mode",
    "after_jump",
    "sorted_chunks",
    "Sensor",
    "PoseTrack",
    "Readings",
    "Log",
    "SENSOR_KINDS",
    "CONE_KINDS",
    "wrap_angle",
    "compose_se2",
    "invert_se2",
    "rotation_rpy",
    "rpy_of",
    "is_level",
]

SENSOR_KINDS = ("sonar", "infrared", "laser", "points")
#: Kinds whose reading is a cone (a lobe with a half-angle) rather than a ray.
CONE_KINDS = ("sonar", "infrared")


class ParamName(str):
    """The name of a library parameter (``"resolution"``, ``"max_cells"``, ``"sets"``; or with its
    value, ``"fusion='sensor'"``) used as an error's ``where``: the input at fault is that
    parameter, not a file.  An :class:`InputError` whose ``where`` is one has it as ``param``."""

    __slots__ = ()


class InputError(Exception):
    """Bad input: a file, a value or a parameter the user can fix.

    ``str(err)`` is one line, ``"{where}: {problem}"``, that names the file (and line, key or
    topic) or the parameter.  ``param`` is the parameter at fault when ``where`` is one (a
    :class:`ParamName`), else None; ``params`` the parameters ``problem`` speaks of, as the
    library names them (``max_cells``, ``start/end``).  A caller that calls them otherwise (the
    command line's flags) can so say the message its own way.  The command line prints it and
    exits 1; it is never a traceback.
    """

    def __init__(self, where: str, problem: str, *, params: tuple[str, ...] = ()):
        self.param = str(where).partition("=")[0] if isinstance(where, ParamName) else None
        where, problem = one_line(where), one_line(problem)
        super().__init__(f"{where}: {problem}" if where else problem)
        self.where = where
        self.problem = problem
        self.params = tuple(params)

    def __reduce__(self):
        """Pickled as its parts, so an error raised in a worker process (parallel builds, a Dask
        cluster) reaches the caller's process as the same error (by default an exception is
        rebuilt from its one message)."""
        return type(self), (self.where, self.problem), {"param": self.param, "params": self.params}


def one_line(text) -> str:
    """``text`` with line breaks and other control characters escaped (``\\n``, ``\\x07``).

    Errors quote what a file holds (frame ids, topic names, field text); a
    corrupt file can put anything there, and the message must stay one line.
    """
    text = str(text)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def file_digest(path: str) -> dict:
    """SHA-256 and size of a file, or of a folder's files in name order (a ROS 2 bag):
    ``{"sha256": hex digest, "bytes": size}``."""
    h = hashlib.sha256()
    files = [path] if os.path.isfile(path) else sorted(os.path.join(d, f) for d, _, fs in os.walk(path) for f in fs)
    size = 0
    for name in files:
        with open(name, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
                size += len(block)
    return {"sha256": h.hexdigest(), "bytes": size}


def _metadata_version(entry: str) -> str | None:
    """The version in the metadata of the certgrid distribution in folder ``entry`` of ``sys.path``
    (a ``certgrid-*.dist-info`` before a ``certgrid*.egg-info``, as :mod:`importlib.metadata` looks),
    ``""`` where there is none, None where that cannot be told without :mod:`importlib.metadata`."""
    try:
        names = os.listdir(entry or ".")
    except OSError:
        return None if os.path.isfile(entry) else ""  # a zip archive; or no such folder
    for suffix, meta in ((".dist-info", "METADATA"), (".egg-info", "PKG-INFO")):
        for name in names:
            stem = name[: -len(suffix)] if name.endswith(suffix) else None
            if stem is None or stem.partition("-")[0].lower().replace(".", "_").replace("-", "_") != "certgrid":
                continue
            try:
                with open(os.path.join(entry or ".", name, meta), encoding="utf-8") as f:
                    for line in f:
                        if not line.strip():
                            break
                        if line.startswith("Version:"):
                            return line[len("Version:") :].strip()
            except (OSError, UnicodeDecodeError):
                pass
            return None  # found, but not read here
    return ""


def certgrid_version() -> str:
    """The installed certgrid's version, ``"unknown"`` in a source tree that is not installed.

    Read from the distribution's metadata file on ``sys.path`` (some 20 ms quicker than importing
    :mod:`importlib.metadata`, which is asked where the file cannot be read here)."""
    import sys

    for entry in sys.path:
        found = _metadata_version(entry)
        if found:
            return found
        if found is None:
            break
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("certgrid")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "unknown"


@dataclass(frozen=True)
class Sensor:
    """One range sensor.  Fields a log does not tell are ``None``.

    ``x, y, yaw`` is the mount in the robot frame, ``z, roll, pitch`` the rest of
    a 3-D mount (``None``: 0; the rotation is ``Rz(yaw) Ry(pitch) Rx(roll)``, see
    :func:`rotation_rpy`), ``z_min, z_max`` the band of heights in the robot frame
    whose end points are kept (``None``: unbounded), ``half_angle`` the half
    opening of the lobe (0 for a ray), ``source`` says where each value came
    from (``{"x": "config", "half_angle": "log"}``) for ``certgrid info``.
    """

    name: str
    kind: str | None = None
    x: float | None = None
    y: float | None = None
    yaw: float | None = None
    half_angle: float | None = None
    min_range: float | None = None
    max_range: float | None = None
    topic: str | None = None
    frame_id: str | None = None
    model: str | None = None
    no_return: str | None = None
    gate: bool | None = None
    sigma: float | None = None  # points: std. dev. (m) of a point's position ([ChavezBendtsen] §3.3)
    z: float | None = None
    roll: float | None = None
    pitch: float | None = None
    z_min: float | None = None
    z_max: float | None = None
    # points: "stereo" spreads each point over its triangulation covariance ([ChavezBendtsen] eq 4-6)
    covariance: str | None = None
    baseline: float | None = None  # stereo: distance (m) between the two cameras
    focal_px: float | None = None  # stereo: focal length in pixels
    pixel_sigma: float | None = None  # stereo: std. dev. (px) of an image point
    stride: int | None = None  # depth images: every stride-th row and column is read (readers/rosdepth.py)
    source: dict = field(default_factory=dict, compare=False)

    def merged(self, known: dict, source) -> Sensor:
        """A copy with the fields of ``known`` that are not ``None`` set.

        ``source`` says where they came from: one label for all of them, or a
        dict of labels by field (a missing field gets ``"config"``).  The
        original's ``source`` is never modified.
        """
        values = {k: v for k, v in known.items() if v is not None}
        label = (lambda k: source.get(k, "config")) if isinstance(source, dict) else (lambda k: source)
        return dataclasses.replace(self, **values, source={**self.source, **{k: label(k) for k in values}})


def wrap_angle(a):
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def compose_se2(a: tuple, b: tuple) -> tuple:
    """SE(2) composition ``a ∘ b`` of two poses ``(x, y, yaw)``: ``b`` expressed in ``a``'s parent frame.

    Parameters
    ----------
    a, b : tuple of (x, y, yaw)
        Metres and radians; scalars or float64 arrays of one shape (broadcast).

    Returns
    -------
    tuple of (x, y, yaw)
        float64 values (0-d arrays for scalar input), yaw wrapped to [-pi, pi).
    """
    ax, ay, ath = a
    bx, by, bth = b
    c, s = np.cos(ath), np.sin(ath)
    return ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(ath + bth)


def invert_se2(a: tuple) -> tuple:
    """The inverse of the SE(2) pose ``a = (x, y, yaw)``: ``compose_se2(invert_se2(a), a)`` is the identity.

    The yaw is negated, not wrapped (composing wraps it).
    """
    x, y, yaw = a
    c, s = np.cos(yaw), np.sin(yaw)
    return -c * x - s * y, s * x - c * y, -yaw


#: A mount whose roll and pitch are both within this (rad) of 0 is level (a planar mount).
LEVEL = 1e-12


def is_level(roll: float | None, pitch: float | None) -> bool:
    """Whether a mount's roll and pitch (``None``: 0) are both 0 (within :data:`LEVEL`)."""
    return abs(roll or 0.0) <= LEVEL and abs(pitch or 0.0) <= LEVEL


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` (ROS's fixed-axis roll, pitch, yaw) as a
    float64 3 x 3 matrix."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ],
        dtype=np.float64,
    )


def rpy_of(rot: np.ndarray) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` of a rotation matrix, the inverse of :func:`rotation_rpy`
    (pitch in [-pi/2, pi/2]; at +-pi/2 the roll is taken as 0)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(rot[2, 0]))))
    if abs(float(rot[2, 0])) >= 1.0 - 1e-12:  # gimbal lock: roll and yaw turn about one axis
        return 0.0, pitch, math.atan2(-float(rot[0, 1]), float(rot[1, 1]))
    return math.atan2(float(rot[2, 1]), float(rot[2, 2])), pitch, math.atan2(float(rot[1, 0]), float(rot[0, 0]))


@dataclass(frozen=True)
class PoseTrack:
    """Robot poses in the map frame, sorted by time (float64 arrays)."""

    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    #: The odometry's own uncertainty where the log gives it (nav_msgs/Odometry covariance): the
    #: variance of the position (m^2, the mean of x's and y's) and of the heading (rad^2) at each
    #: pose, as dead reckoning accumulates it; None where the log gives none.
    var_xy: np.ndarray | None = None
    var_yaw: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time)

    def variance_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(var_xy, var_yaw)`` at times ``t``, linear between poses (None: no covariance)."""
        if self.var_xy is None or self.var_yaw is None or not len(self.time):
            return None
        t = np.asarray(t, dtype=np.float64)
        return np.interp(t, self.time, self.var_xy), np.interp(t, self.time, self.var_yaw)

    @property
    def span(self) -> tuple[float, float]:
        return float(self.time[0]), float(self.time[-1])

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pose at times ``t``: linear in x, y, shortest arc in yaw.

        Returns ``(x, y, yaw, inside)``; ``inside`` is False for times outside
        the track's span, whose poses are never extrapolated (they are clamped
        and must be dropped by the caller).
        """
        t = np.asarray(t, dtype=np.float64)
        runs = equal_runs(t)
        if runs is not None:  # a scan's beams share one time: each run's pose once, then repeated
            first, length = runs
            return tuple(np.repeat(a, length) for a in self._at(t[first]))
        return self._at(t)

    def _at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t0, t1 = self.span
        inside = (t >= t0) & (t <= t1)
        if len(self.time) == 1:
            n = len(t)
            return (np.full(n, self.x[0]), np.full(n, self.y[0]), np.full(n, self.yaw[0]), inside)
        k = np.clip(np.searchsorted(self.time, t, side="right") - 1, 0, len(self.time) - 2)
        per_s, turn = self._segments
        w = np.clip((t - self.time[k]) * per_s[k], 0.0, 1.0)
        x = self.x[k] + w * (self.x[k + 1] - self.x[k])
        y = self.y[k] + w * (self.y[k + 1] - self.y[k])
        yaw = wrap_angle(self.yaw[k] + w * turn[k])
        return x, y, yaw, inside

    @functools.cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Per pose interval: 1 / its length (0 for two poses at one time) and its turn along
        the shortest arc (a float modulo, the slow part), worked out once, not once a reading."""
        dt = np.diff(self.time)
        return np.divide(1.0, dt, out=np.zeros_like(dt), where=dt > 0), wrap_angle(np.diff(self.yaw))

    def window(self, lo: float, hi: float) -> PoseTrack:
        """The poses in [lo, hi] and the nearest one outside on either side (to interpolate at the
        window's ends): the track of a start/end window, so that the map covers the window."""
        if not len(self):
            return self
        i = max(int(np.searchsorted(self.time, lo, side="left")) - 1, 0)
        j = min(int(np.searchsorted(self.time, hi, side="right")) + 1, len(self))
        part = [None if a is None else a[i:j].copy() for a in (self.var_xy, self.var_yaw)]
        return PoseTrack(*(a[i:j].copy() for a in (self.time, self.x, self.y, self.yaw)), *part)

    def gap(self, t: np.ndarray) -> np.ndarray:
        """Length (s) of the pose interval each time falls in; 0 at a pose's own time."""
        t = np.asarray(t, dtype=np.float64)
        if len(self.time) < 2:
            return np.zeros(len(t))
        hi = np.clip(np.searchsorted(self.time, t, side="left"), 1, len(self.time) - 1)
        exact = self.time[hi] == t
        exact |= self.time[hi - 1] == t
        return np.where(exact, 0.0, self.time[hi] - self.time[hi - 1])


def equal_runs(t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(first index, length)`` of each run of equal consecutive values of ``t`` (a scan's beams share
    its time and pose), where the runs are fewer than half the values (else None: working on each
    value is as quick as on each run, then repeating)."""
    if len(t) < 2:
        return None
    new = np.empty(len(t), bool)
    new[0] = True
    np.not_equal(t[1:], t[:-1], out=new[1:])  # NaN != NaN: a NaN time is a run of its own
    first = np.flatnonzero(new)
    if 2 * len(first) > len(t):
        return None
    return first, np.diff(np.append(first, len(t)))


@dataclass(frozen=True)
class Readings:
    """A chunk of range readings, in time order.

    ``sensor`` indexes ``Log.sensors``; ``bearing`` is the beam direction
    relative to the sensor axis (0 for a sonar, the beam angle for one
    beam of a scanner or one point of a cloud).  ``range`` may be ``inf``
    (no return) but never NaN or negative: readers drop or reject those.
    ``offset`` is how long after ``time`` the reading was measured (a
    LaserScan's beam k: k * time_increment): the pose is looked up at
    ``time + offset``, while ``time`` still tells one scan from the next.
    ``z`` is a cloud point's height in its sensor's frame (the point is
    ``(range cos bearing, range sin bearing, z)`` there; None: all 0, a scan's
    beams), for the pipeline to place it through the sensor's 3-D mount.
    """

    time: np.ndarray  # float64 seconds
    sensor: np.ndarray  # int32
    range: np.ndarray  # float32 metres
    bearing: np.ndarray  # float32 radians
    offset: np.ndarray | None = None  # float32 seconds after time; None: all 0
    sigma: np.ndarray | None = None  # float32 metres, a point's own position std. dev.; NaN or None: the sensor's
    z: np.ndarray | None = None  # float32 metres, a point's height in the sensor frame; None: all 0

    def __len__(self) -> int:
        return len(self.time)

    @property
    def measured(self) -> np.ndarray:
        """When each reading was measured: ``time + offset``."""
        return self.time if self.offset is None else self.time + self.offset

    @staticmethod
    def of(time, sensor, range_, bearing=None, offset=None, sigma=None, z=None) -> Readings:
        time = np.asarray(time, dtype=np.float64)
        bearing = np.zeros(len(time), np.float32) if bearing is None else bearing
        with np.errstate(over="ignore"):  # a range beyond float32 is inf: no return
            range_ = np.asarray(range_, dtype=np.float32)
        return Readings(
            time,
            np.asarray(sensor, dtype=np.int32),
            range_,
            np.asarray(bearing, dtype=np.float32),
            None if offset is None else np.asarray(offset, dtype=np.float32),
            None if sigma is None else np.asarray(sigma, dtype=np.float32),
            None if z is None else np.asarray(z, dtype=np.float32),
        )

    @staticmethod
    def joined(parts: list[Readings]) -> Readings:
        """``parts`` (at least one) as one chunk, in the order given; an optional column that some
        parts lack is filled (offset and z with 0, sigma with NaN: the sensor's)."""
        parts = [p for p in parts if len(p)] or parts[:1]
        if len(parts) == 1:
            return parts[0]

        def cat(name: str, fill: float):
            got = [getattr(p, name) for p in parts]
            if all(g is None for g in got):
                return None
            return np.concatenate([np.full(len(p), fill, np.float32) if g is None else g for p, g in zip(parts, got)])

        return Readings(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in ("time", "sensor", "range", "bearing")),
            cat("offset", 0.0),
            cat("sigma", np.nan),
            cat("z", 0.0),
        )

    def take(self, keep: np.ndarray) -> Readings:
        return Readings(
            self.time[keep],
            self.sensor[keep],
            self.range[keep],
            self.bearing[keep],
            None if self.offset is None else self.offset[keep],
            None if self.sigma is None else self.sigma[keep],
            None if self.z is None else self.z[keep],
        )


@dataclass
class Log:
    """One opened log.

    ``chunks()`` can be called more than once; each call streams the
    readings again from the start.  A chunk never ends inside a scan: the
    readings of one time stamp are in one chunk (see :func:`scan_cuts`).  ``skipped`` counts what the reader
    left out, by reason (``{"unknown message type": 3}``); ``reordered`` the
    readings it moved into time order after a clock jump back (see
    :func:`clock_jump_mode`).  ``frame`` names the frame the poses (and so a map of them) are
    in, when the log says (a ROS pose topic's header frame, a fixed frame); ``pose_source`` says
    where the poses came from.  ``time_stamps`` says what the reader did about time stamps that
    cannot order the scans, ``warnings`` what makes the map suspect, ``params`` the log's own
    parameters (CARMEN's PARAM lines).
    """

    path: str
    format: str
    sensors: list[Sensor]
    poses: PoseTrack
    chunks: Callable[[], Iterator[Readings]]
    reading_count: int | None = None
    topics: list[dict] = field(default_factory=list)
    skipped: dict = field(default_factory=dict)
    pose_source: str | None = None
    reordered: int = 0
    frame: str | None = None
    #: What the reader did about time stamps that cannot order the scans (``problem``, ``repair``), or None.
    time_stamps: dict | None = None
    #: One line each: what about the log makes its map suspect (the report's ``warnings``).
    warnings: list = field(default_factory=list)
    #: The log's own parameters (CARMEN PARAM lines), by name.
    params: dict = field(default_factory=dict)
    #: ``reopen(options)``: the same log read with another time window (read options that differ in
    #: ``start``/``end`` only), reusing what opening it read (its first pass); None where a reader
    #: has no such shortcut (open it again).
    reopen: Callable[[object], Log] | None = None
    #: Moving mounts (:class:`~certgrid.readers.mounttrack.MountTrack`) by sensor name: a sensor
    #: whose tf chain below the base frame changes over the log (a nodding laser).
    moving_mounts: dict = field(default_factory=dict)


#: Bounds on what a log may say, past which a number is corruption, not a measurement: float64
#: cannot place a point to a millimetre beyond 1e12 m, 1e15 s is 30 million years (a log in
#: nanoseconds, 1.7e18 for today, is in the wrong unit), and a cone narrower than a
#: microradian is a ray (and its lobe arithmetic would overflow float32).
MAX_COORD = 1e12
#: Default ``max_cells`` of a map built or read back: 100 million cells (2.4 GB for dempster's three
#: float64 layers), so that any map certgrid builds by default reads back.
MAX_CELLS = 100_000_000
MAX_TIME = 1e15
MIN_HALF_ANGLE = 1e-6


def coord_problem(value: float) -> str | None:
    """Why ``value`` is not a usable coordinate or length in metres, or None."""
    if not math.isfinite(value):
        return "is not a finite number"
    if abs(value) > MAX_COORD:
        return f"is beyond {MAX_COORD:g} m (float64 cannot place a point to a millimetre there)"
    return None


def time_problem(value: float) -> str | None:
    """Why ``value`` is not a usable time in seconds, or None."""
    if not math.isfinite(value):
        return "is not a finite time"
    if abs(value) > MAX_TIME:
        return f"is beyond {MAX_TIME:g} s (times are seconds; are these nanoseconds?)"
    return None


#: ``ReadOptions.extra["clock_jumps"]``: what a reader does with readings after a sensor's
#: clock jumped back (a reading earlier than one of the same sensor before it in the log):
#: ``sort`` them into time order (``Log.reordered`` counts them) or ``drop`` them (counted in
#: ``Log.skipped`` under :data:`JUMP_DROPPED`).
CLOCK_JUMPS = ("sort", "drop")
JUMP_DROPPED = "clock jumped backwards (clock_jumps='drop')"
#: What readers count the readings before ``ReadOptions.start`` or from its ``end`` on as (``Log.skipped``).
OUTSIDE_WINDOW = "outside the start/end window"
#: What readers count the readings of sensors or topics ``ReadOptions.topics`` leaves out as.
NOT_SELECTED = "not selected (topics)"


def clock_jump_mode(options) -> str:
    """``sort`` (the default) or ``drop``, from ``options.extra["clock_jumps"]``."""
    mode = (getattr(options, "extra", None) or {}).get("clock_jumps", "sort")
    if mode not in CLOCK_JUMPS:
        raise InputError(ParamName("clock_jumps"), f"{mode!r} is not one of {', '.join(CLOCK_JUMPS)}")
    return mode


def sorted_chunks(
    chunks: Callable[[], Iterator[Readings]], chunk_size: int, back: float | None = None
) -> Iterator[Readings]:
    """The readings of ``chunks()`` (a log in file order, whose clock jumped back) in time order
    (stable: equal times keep file order), re-cut between scans into chunks of about ``chunk_size``.

    ``back`` is how far the clock ever jumps back behind the latest time before (s; at least that:
    a reader's first pass may know it), else a first pass over ``chunks()`` finds it; the readings
    are then held only while a later one may still precede them (within ``back`` of the latest time
    read), so memory follows the jumps, not the log.
    """
    if back is None:
        back, latest = 0.0, -math.inf
        for c in chunks():
            if len(c):
                before = np.maximum.accumulate(np.r_[latest, c.time[:-1]])  # the latest time before each
                back, latest = max(back, float((before - c.time).max())), max(latest, float(c.time.max()))
    held: list[Readings] = []  # time-sorted, not yet safe to pass on
    ready: list[Readings] = []  # time-sorted, safe, not yet a whole chunk
    latest = -math.inf
    for c in chunks():
        if not len(c):
            continue
        latest = max(latest, float(c.time.max()))
        pool = Readings.joined([*held, c])
        pool = pool.take(np.argsort(pool.time, kind="stable"))
        # every later reading's time is at least latest - back: what is earlier is in its place
        safe = int(np.searchsorted(pool.time, np.nextafter(latest - back, -math.inf), side="left"))
        held = [pool.take(slice(safe, None))]
        ready.append(pool.take(slice(0, safe)))
        if sum(map(len, ready)) >= chunk_size:
            done = Readings.joined(ready)
            cuts = scan_cuts(done.time, chunk_size)
            yield from (done.take(slice(a, b)) for a, b in zip(cuts[:-2], cuts[1:-1]))
            ready = [done.take(slice(cuts[-2], None))]  # the last piece may grow by the next safe scans
    if ready or held:
        rest = Readings.joined([*ready, *held])
        cuts = scan_cuts(rest.time, chunk_size)
        yield from (rest.take(slice(a, b)) for a, b in zip(cuts[:-1], cuts[1:]))


def scan_cuts(time: np.ndarray, chunk_size: int) -> list[int]:
    """Where to cut time-ordered readings into chunks of about ``chunk_size``: ``[0, ..., len]``,
    each cut moved on to the next change of time, so that no chunk ends inside a scan (a laser
    scan's beams, a cloud's points share its time stamp; the calculi take each chunk's scans
    whole: a scan cut in two would be two scans, each cell updated twice)."""
    n = len(time)
    nominal = np.arange(max(1, chunk_size), n, max(1, chunk_size))
    cuts = np.searchsorted(time, time[nominal - 1], side="right")  # non-decreasing: repeats are neighbours
    cuts = cuts[np.r_[True, cuts[1:] != cuts[:-1]]] if len(cuts) else cuts  # np.unique without numpy.ma
    return [0, *cuts[cuts < n].tolist(), n] if n else [0]


def after_jump(times: np.ndarray, latest: float = -np.inf) -> tuple[np.ndarray, float]:
    """Which of ``times`` (in log order) come after a clock jump back: earlier than the latest
    time before them, ``latest`` included (the stream's latest time so far).

    Returns the mask and the new latest time, to carry over to the stream's next times.
    """
    times = np.asarray(times, dtype=np.float64)
    if not len(times):
        return np.zeros(0, bool), latest
    before = np.maximum.accumulate(np.concatenate([[latest], times[:-1]]))
    return times < before, max(latest, float(times.max()))

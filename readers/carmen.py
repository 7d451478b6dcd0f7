"""CARMEN text logs, plain or gzip-compressed.

One message per line, ``KEYWORD fields... ipc_timestamp hostname logger_timestamp``
(CARMEN's ``writelog.c``).  Lines read:

``FLASER`` / ``RLASER`` (old front / rear laser)
    ``num_readings r1..rn x y theta odom_x odom_y odom_theta timestamp host logger_time``.
``ROBOTLASER1``
    ``laser_type start_angle fov angular_resolution max_range accuracy
    remission_mode num_readings r1..rn num_remissions rem1..remm
    laser_x laser_y laser_theta robot_x robot_y robot_theta
    tv rv forward_safety side_safety turn_axis timestamp host logger_time``.
    CARMEN writes ``laser_type`` first; a line without it (one field fewer
    before ``num_readings``) is recognised too.
``SONAR``
    ``cone_angle num_sonars r1..rn (x y theta)*n timestamp host logger_time``:
    one sensor per sonar, ``sonar0 .. sonar{n-1}`` (the names of the presets),
    mounted at the line's offsets, ``half_angle = cone_angle / 2`` (CARMEN's
    cone angle is the full opening).
``ODOM``
    ``x y theta tv rv accel timestamp host logger_time`` (raw odometry).
``PARAM``
    ``name value ...``: parsed and listed; ``robot_front_laser_max`` / ``robot_rear_laser_max`` give the
    lasers' max range and ``robot_frontlaser_offset`` / ``robot_rearlaser_offset`` their forward mount
    offset (:data:`PARAM_KEYS`).

Comment lines (``#``) and unknown keywords (e.g. ``NEFF``, ``TRUEPOS``) are
skipped and counted in ``Log.skipped``; a known line with too few fields, or a
field that is not a number, is an :class:`InputError` naming file and line.

Poses and mounts
----------------
The laser lines' ``x y theta`` (the *laser pose* fields) is the laser's pose in
the world; corrected logs (e.g. Radish's ``intel-corrected.log``) carry the
corrected pose there.  The pose track is taken from the laser pose fields of
one laser line type -- ``FLASER``, else ``ROBOTLASER1``, else ``RLASER`` -- and
that laser is the robot: its sensor is mounted at (0, 0, 0), or at the PARAM lines' offset
where a line's laser and odometry poses are the same (the pose fields then give the robot).  Without laser
lines the track comes from ``ODOM``.  ``ReadOptions.pose_source`` picks
``flaser``, ``robotlaser1``, ``rlaser`` or ``odom`` explicitly.  A
``ROBOTLASER1`` that is not the pose source is mounted at
``robot_pose^-1 ∘ laser_pose`` of its first line; another FLASER/RLASER has
no known mount (give it in the config).  Sonar offsets are relative to the
robot; when a laser is the pose source they are applied to the laser pose.

Beam angles
-----------
ROBOTLASER1: ``start_angle + k * angular_resolution``.  FLASER/RLASER carry no
angles; CARMEN's convention (its ``log_corrected_laser.c`` projects beam ``i``
at ``-M_PI/2 + M_PI*i/180.0``) is 180 beams, one degree apart, the first at
-90 degrees (right of the heading), counter-clockwise.  Checked on the real
Intel log (``../shared/realdata/radish-intel``): the beam end points of all
910 scans (ranges under 40 m), drawn at the laser poses, give the layout and
orientation of ``intel-corrected.png``; they hit 26 488 distinct 5 cm cells
with this convention, against 99 209 with the beam order reversed (a smeared
mirror image), 28 041 with a half-degree shift and 28 735 with 180 beams
spread over 179 steps (crisp walls hit fewest cells).  A FLASER with another
beam count is spread evenly over 180 degrees, ends included.

Times are the ``ipc_timestamp`` field (seconds).  Sensor names are the line
type in lower case (``flaser``, ``rlaser``, ``robotlaser1``); ``topics`` in
:class:`ReadOptions` selects line types (``FLASER``, ``SONAR``, ...).

Passes
------
Opening reads the whole log once and checks every known line (counts, poses,
sensors, the reading count); the chunks then come from the reading lines that
pass kept, column by column (:class:`_Kept`: float32 ranges end to end, as uint16
centimetres where that gives each back exactly, some 40 bytes a line beside them,
while under :data:`KEEP_BYTES`), or, for a longer log, from a second read that
parses only the line types it streams.  ODOM lines are parsed a batch at a time
(``np.loadtxt``) and their poses let go of when another line type is the pose source.  With
``ReadOptions.extra["scan_jobs"]`` (``--parts N --jobs N``) the first pass is made
by that many processes over stretches of the text and joined
(:func:`scan_in_ranges`).  Well-formed
ODOM lines and pose fields take a quick path (``float()``, which parses text as
numpy does), a line's ranges the compiled reader where it is built
(:func:`~certgrid.readers.compiled.decimals`, the same floats); a field they refuse goes
through the checked path, which names it.
"""

from __future__ import annotations

import gzip
import math
import zlib
from array import array
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from . import CARMEN_KEYWORDS, MAX_ANGLE, ReaderPlugin, ReadOptions, angle_problem, carmen_claims, register
from .base import (
    JUMP_DROPPED,
    MAX_COORD,
    MAX_TIME,
    MIN_HALF_ANGLE,
    NOT_SELECTED,
    OUTSIDE_WINDOW,
    InputError,
    Log,
    PoseTrack,
    Readings,
    Sensor,
    clock_jump_mode,
    compose_se2,
    coord_problem,
    invert_se2,
    sorted_chunks,
    time_problem,
    wrap_angle,
)
from .compiled import columns as compiled_columns
from .compiled import decimals

__all__ = ["accepts", "open_carmen", "parse_line", "flaser_bearings", "LaserLine", "SonarLine", "OdomLine"]

GZIP_MAGIC = b"\x1f\x8b"
LASERS = ("FLASER", "RLASER", "ROBOTLASER1")
READING_LINES = LASERS + ("SONAR",)
KNOWN = READING_LINES + ("ODOM", "PARAM")
#: Keywords that mark a CARMEN log when sniffing (known ones plus common others).
SNIFF_KEYWORDS = CARMEN_KEYWORDS
#: Pose sources, in the default order of preference.
POSE_SOURCES = ("FLASER", "ROBOTLASER1", "RLASER", "ODOM")


# ----------------------------------------------------------------------------
# Sniffing and opening


def accepts(path: str, head: bytes) -> bool:
    """A CARMEN log (plain or gzip) by its content: a known keyword starts a line
    (:func:`certgrid.readers.carmen_claims`, which sniffing asks before importing this module)."""
    return carmen_claims(path, head)


def _open_text(path: str):
    try:
        with open(path, "rb") as f:
            gz = f.read(2) == GZIP_MAGIC
        if gz:
            return gzip.open(path, "rt", encoding="ascii", errors="replace")
        return open(path, encoding="ascii", errors="replace")
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None


#: The longest line read (characters): a 1,000-beam laser line is some 10 kB.
MAX_LINE = 1 << 20
#: Characters of text read at a time.
READ_BLOCK = 1 << 18


def _line_blocks(path: str, most: int = MAX_LINE) -> Iterator[tuple[int, list[str]]]:
    """``(number of its first line, lines)`` of the log's text a block at a time, each line without
    its newline (:func:`_split_lines`); gzip and read errors become InputError, and so does a line
    longer than ``most`` characters, found while reading (never held whole)."""
    f = _open_text(path)
    n = 0
    try:
        with f:
            for lines in _split_lines(path, f, most):
                yield n + 1, lines
                n += len(lines)
    except (OSError, EOFError, zlib.error) as err:  # gzip.BadGzipFile is an OSError
        raise InputError(path, f"line {_readable_lines(path, n) + 1}: corrupt or truncated gzip data ({err})") from None


def _split_lines(path: str, f, most: int, size: int = -1) -> Iterator[list[str]]:
    """The lines of the text file ``f`` from where it stands (``size`` characters; -1: to its end), without
    their newlines, a block of :data:`READ_BLOCK` characters at a time: the lines ``readline`` gives, read
    far quicker (a ``readline`` a line asks a gzip file whether it is closed).  A line longer than ``most``
    characters is an InputError naming it, after the lines before it."""
    rest = ""  # the start of a line the last block ended inside
    n = 0  # the lines given
    while size and (block := f.read(READ_BLOCK if size < 0 else min(READ_BLOCK, size))):
        size -= len(block) if size > 0 else 0
        lines = (rest + block).split("\n")
        rest = lines.pop()
        if lines and max(map(len, lines)) > most:
            long = next(k for k, line in enumerate(lines) if len(line) > most)
            if long:
                yield lines[:long]
            raise InputError(path, f"line {n + long + 1}: longer than {most >> 20} MB (the longest line read)")
        if lines:
            yield lines
            n += len(lines)
        if len(rest) > most:
            raise InputError(path, f"line {n + 1}: longer than {most >> 20} MB (the longest line read)")
    if rest:
        yield [rest]


def _readable_lines(path: str, at_least: int) -> int:
    """The whole lines a damaged gzip log gives before its damage (read again line by line: the
    block that failed held them), ``at_least`` those already read."""
    n = 0
    try:
        with gzip.open(path, "rt", encoding="ascii", errors="replace") as f:
            while f.readline(MAX_LINE + 1).endswith("\n"):
                n += 1
    except (OSError, EOFError, zlib.error):
        pass
    return max(n, at_least)


# ----------------------------------------------------------------------------
# Parsing one line


@dataclass(frozen=True)
class LaserLine:
    """FLASER, RLASER or ROBOTLASER1."""

    kind: str
    time: float
    ranges: np.ndarray  # float64
    start: float
    step: float
    max_range: float | None
    laser_pose: tuple[float, float, float]
    robot_pose: tuple[float, float, float]


@dataclass(frozen=True)
class SonarLine:
    time: float
    cone: float
    ranges: np.ndarray  # float64, one per sonar
    offsets: np.ndarray  # (n, 3) x, y, theta


@dataclass(frozen=True)
class OdomLine:
    time: float
    pose: tuple[float, float, float]


class _Fields:
    """The tokens of one line, with checked access."""

    def __init__(self, where: str, tokens: list[str]):
        self.where = where
        self.tokens = tokens
        self.key = tokens[0]

    def need(self, n: int, layout: str) -> None:
        if len(self.tokens) < n:
            raise InputError(self.where, f"{self.key} needs at least {n} fields ({layout}), found {len(self.tokens)}")

    def floats(self, a: int, b: int, what: str, *, finite: bool = True) -> np.ndarray:
        """Fields ``a:b`` as float64; ``finite`` (all but ranges) refuses NaN and infinities."""
        values = decimals(self.tokens, a, b)  # compiled, where every field is a plain decimal
        if values is not None:
            return values  # finite
        try:
            values = np.array(self.tokens[a:b], dtype=np.float64)
        except ValueError:
            bad = next(t for t in self.tokens[a:b] if not _is_number(t))
            raise InputError(self.where, f"{self.key} {what}: {bad!r} is not a number") from None
        if finite and not np.isfinite(values).all():
            bad = self.tokens[a + int(np.argmin(np.isfinite(values)))]
            raise InputError(self.where, f"{self.key} {what}: {bad!r} is not a finite number")
        return values

    def positive(self, i: int, what: str, most: float = MAX_COORD, least: float = 0.0) -> float:
        v = self.number(i, what)
        if not least < v <= most:
            limit = f"in ({least:g}, {most:.6g}]"
            raise InputError(self.where, f"{self.key} {what}: {self.tokens[i]!r} must be {limit}")
        return v

    def number(self, i: int, what: str) -> float:
        v = self._quick(i, i + 1)
        return v[0] if v else float(self.floats(i, i + 1, what)[0])

    def _quick(self, a: int, b: int) -> list[float] | None:
        """Fields ``a:b`` as Python floats if all are finite numbers, else None (then the checked
        :meth:`floats` names the problem).  ``float()`` parses text exactly as numpy does, and a
        few fields convert faster one by one than through an array."""
        try:
            values = [float(t) for t in self.tokens[a:b]]
        except ValueError:
            return None
        return values if all(map(math.isfinite, values)) else None

    def count(self, i: int, what: str) -> int:
        text = self.tokens[i] if i < len(self.tokens) else ""
        try:
            n = int(text)
        except ValueError:
            raise InputError(self.where, f"{self.key} {what}: {text!r} is not a count") from None
        if n < 0:
            raise InputError(self.where, f"{self.key} {what}: {n} is negative")
        return n

    def pose(self, i: int, what: str) -> tuple[float, float, float]:
        v = self._quick(i, i + 3)
        x, y, th = v if v else self.floats(i, i + 3, what)
        if why := angle_problem(float(th)):
            raise InputError(self.where, f"{self.key} {what}: {self.tokens[i + 2]!r} {why}")
        for j, c in ((i, x), (i + 1, y)):
            if why := coord_problem(float(c)):
                raise InputError(self.where, f"{self.key} {what}: {self.tokens[j]!r} {why}")
        return float(x), float(y), float(th)

    def time(self, i: int) -> float:
        t = self.number(i, "timestamp")
        if why := time_problem(t):
            raise InputError(self.where, f"{self.key} timestamp: {self.tokens[i]!r} {why}")
        return t


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def flaser_bearings(n: int) -> tuple[float, float]:
    """``(start, step)`` of an old-style FLASER/RLASER line of ``n`` beams.

    180 beams: -90 degrees, one degree apart (CARMEN's convention); other
    counts evenly over 180 degrees, both ends included.
    """
    if n == 180 or n < 2:
        return -math.pi / 2, math.pi / 180
    return -math.pi / 2, math.pi / (n - 1)


def _old_laser(f: _Fields) -> LaserLine:
    layout = "num_readings, ranges, x y theta, odom x y theta, timestamp"
    f.need(2, layout)
    n = f.count(1, "num_readings")
    f.need(2 + n + 7, layout)
    if len(f.tokens) > 2 + n + 9:  # the count must match the fields: at most 9 follow the ranges
        raise InputError(
            f.where,
            f"{f.key} num_readings {n} does not match the line: {len(f.tokens) - 2 - n} "
            f"fields follow its {n} ranges, where at most 9 belong "
            "(x y theta, odom x y theta, timestamp, host, logger_time)",
        )
    start, step = flaser_bearings(n)
    return LaserLine(
        f.key.lower(),
        f.time(2 + n + 6),
        f.floats(2, 2 + n, "range", finite=False),
        start,
        step,
        None,
        f.pose(2 + n, "laser pose"),
        f.pose(5 + n, "odom pose"),
    )


def _robotlaser_offset(f: _Fields) -> int:
    """1 if the line has CARMEN's ``laser_type`` field first, 0 if not."""
    for offset in (1, 0):
        i = 7 + offset
        try:
            n = int(f.tokens[i])
            m = int(f.tokens[i + 1 + n])
        except (IndexError, ValueError):
            continue
        if n >= 0 and m >= 0 and len(f.tokens) >= i + 1 + n + 1 + m + 12:
            return offset
    return 1


def _robot_laser(f: _Fields) -> LaserLine:
    layout = (
        "laser_type start_angle fov resolution max_range accuracy remission_mode num_readings ranges "
        "num_remissions remissions laser pose robot pose tv rv forward side turn_axis timestamp"
    )
    f.need(9, layout)
    o = _robotlaser_offset(f)
    start, _fov, step = f.floats(o + 1, o + 4, "header")
    for value, i, what in ((start, o + 1, "start_angle"), (step, o + 3, "angular_resolution")):
        if abs(value) > 2 * math.pi:
            raise InputError(f.where, f"ROBOTLASER1 {what}: {f.tokens[i]!r} is not an angle (radians, at most 2 pi)")
    max_range = f.positive(o + 4, "max_range")
    i = o + 7
    n = f.count(i, "num_readings")
    f.need(i + 1 + n + 1, layout)
    m = f.count(i + 1 + n, "num_remissions")
    p = i + 1 + n + 1 + m
    f.need(p + 12, layout)
    return LaserLine(
        "robotlaser1",
        f.time(p + 11),
        f.floats(i + 1, i + 1 + n, "range", finite=False),
        float(start),
        float(step),
        float(max_range),
        f.pose(p, "laser pose"),
        f.pose(p + 3, "robot pose"),
    )


def _sonar(f: _Fields) -> SonarLine:
    layout = "cone_angle num_sonars ranges (x y theta)*n timestamp"
    f.need(3, layout)
    n = f.count(2, "num_sonars")
    f.need(3 + 4 * n + 1, layout)
    offsets = f.floats(3 + n, 3 + 4 * n, "offset").reshape(n, 3)
    if n and np.abs(offsets[:, :2]).max() > MAX_COORD:
        raise InputError(f.where, f"SONAR offset: {coord_problem(float(np.abs(offsets[:, :2]).max()))}")
    if n and (why := angle_problem(float(np.abs(offsets[:, 2]).max()))):
        raise InputError(f.where, f"SONAR offset theta: {float(np.abs(offsets[:, 2]).max())!r} {why}")
    return SonarLine(
        f.time(3 + 4 * n),
        f.positive(1, "cone_angle", math.pi, 2 * MIN_HALF_ANGLE),
        f.floats(3, 3 + n, "range", finite=False),
        offsets,
    )


def _odom(f: _Fields) -> OdomLine:
    f.need(8, "x y theta tv rv accel timestamp")
    return OdomLine(f.time(7), f.pose(1, "pose"))


def _quick_odom(tokens: list[str]) -> OdomLine | None:
    """A well-formed ODOM line without the checks' overhead (a log holds many), or None: then
    :func:`_odom` names the problem."""
    try:
        x, y, th, t = float(tokens[1]), float(tokens[2]), float(tokens[3]), float(tokens[7])
    except (IndexError, ValueError):
        return None
    if abs(x) <= MAX_COORD and abs(y) <= MAX_COORD and abs(th) < MAX_ANGLE and abs(t) <= MAX_TIME:  # NaN fails
        return OdomLine(t, (x, y, th))
    return None


def parse_line(where: str, tokens: list[str]):
    """A known CARMEN line as a LaserLine, SonarLine, OdomLine or ``("PARAM", name, value)``."""
    f = _Fields(where, tokens)
    if f.key in ("FLASER", "RLASER"):
        return _old_laser(f)
    if f.key == "ROBOTLASER1":
        return _robot_laser(f)
    if f.key == "SONAR":
        return _sonar(f)
    if f.key == "ODOM":
        return _odom(f)
    if f.key == "PARAM":
        f.need(3, "name value")
        return ("PARAM", tokens[1], tokens[2])
    raise ValueError(f.key)


class _OdomLines:
    """ODOM lines held as text and parsed together (a log holds many: 16 for each laser line of
    the Intel log), :data:`BATCH` lines at a time, with the checks :func:`_odom` makes; a batch
    that fails them is kept as text and parsed line by line at the end (:meth:`poses`), for the
    one-line error naming its first bad line.  So the text held is one batch, not the log's."""

    BATCH = 1 << 13  # lines

    def __init__(self, path: str):
        self.path = path
        self.numbers = array("q")
        self.texts: list[str] = []
        self.count = 0
        self.first = 0  # the first line's number
        self.parsed: list[np.ndarray] = []  # (time, x, y, theta) of each batch parsed
        self.failed: list[tuple[array, list[str]]] = []  # a batch the bulk parse refused

    def take(self, first: int, lines: list[str]) -> list[tuple[int, str]]:
        """Hold the ODOM lines of a block of lines (its first numbered ``first``); the others, numbered."""
        odom = [text.startswith("ODOM") and text[4:5].isspace() for text in lines]
        if not any(odom):
            return list(enumerate(lines, first))
        numbered = list(enumerate(lines, first))
        self.extend([n for (n, _), o in zip(numbered, odom) if o], [t for t, o in zip(lines, odom) if o])
        return [nt for nt, o in zip(numbered, odom) if not o]

    def extend(self, numbers: list[int], texts: list[str]) -> None:
        """Hold these ODOM lines (numbered), parsing each whole batch of them."""
        if texts and not self.count:
            self.first = numbers[0]
        self.count += len(texts)
        self.numbers.extend(numbers)
        self.texts.extend(texts)
        while len(self.texts) >= self.BATCH:
            self._batch(self.BATCH)

    def _batch(self, size: int) -> None:
        numbers, texts = self.numbers[:size], self.texts[:size]
        self.numbers, self.texts = self.numbers[size:], self.texts[size:]
        if not texts:
            return
        columns = None if self.failed else _odom_columns(texts)
        if columns is None:  # after a refused batch every later one waits too (errors in file order)
            self.failed.append((numbers, texts))
        else:
            self.parsed.append(columns)

    def poses(self) -> np.ndarray:
        """``(time, x, y, theta)`` of every line, in file order: float64, shape (n, 4)."""
        parts = self.batches()
        if not parts:
            return np.zeros((0, 4))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def batches(self) -> list[np.ndarray]:
        """:meth:`poses` in the batches they were parsed in (none concatenated: no copy)."""
        self._batch(len(self.texts))
        for numbers, texts in self.failed:  # a line the bulk parse could not take: its own error
            out = []
            for n, text in zip(numbers, texts):
                line = parse_line(f"{self.path}: line {n}", text.split())
                out.append((line.time, *line.pose))
            self.parsed.append(np.array(out, np.float64).reshape(-1, 4))
        self.failed = []
        return [p for p in self.parsed if len(p)]


class _PoseBatches:
    """A pose track's ``(time, x, y, theta)`` rows held in the batches they were parsed in: one
    array (``np.asarray``) only when asked for."""

    def __init__(self, parts: list[np.ndarray]):
        self.parts = parts

    def __len__(self) -> int:
        return sum(len(p) for p in self.parts)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        a = np.concatenate(self.parts) if self.parts else np.zeros((0, 4))
        return a if dtype is None else a.astype(dtype, copy=False)

    def joined(self, later) -> _PoseBatches:
        """These rows, then ``later``'s (a :class:`_PoseBatches`, an array or an empty list)."""
        more = later.parts if isinstance(later, _PoseBatches) else [np.asarray(later)] if len(later) else []
        return _PoseBatches([*self.parts, *more])


def _odom_columns(texts: list[str]) -> np.ndarray | None:
    """``(time, x, y, theta)`` of well-formed ODOM lines parsed in bulk (float64, (n, 4)), or
    None if one of them fails :func:`_odom`'s checks.  The compiled reader
    (:func:`~certgrid.readers.compiled.columns`) takes the four fields where they are plain decimals,
    else ``np.loadtxt`` parses them in C, twice as fast as splitting the lines in Python; both take a number only where
    ``float()`` takes it, to its value (a field they refuse, such as ``1_0``, sends the batch to
    :func:`_odom`, which decides)."""
    fields = (7, 1, 2, 3)
    columns = compiled_columns(texts, fields)
    if columns is None:
        try:
            columns = np.loadtxt(texts, dtype=np.float64, comments=None, usecols=fields, ndmin=2)
        except ValueError:  # a line of fewer than 8 fields, or a field that is not a number
            return None
    t, x, y, th = columns.T
    good = (np.abs(x) <= MAX_COORD) & (np.abs(y) <= MAX_COORD) & (np.abs(th) < MAX_ANGLE)
    good &= np.abs(t) <= MAX_TIME  # NaN fails every test
    return columns if len(columns) == len(texts) and good.all() else None


def _parsed(
    path: str, keys: tuple[str, ...] = KNOWN, odom: _OdomLines | None = None, blocks: Iterator | None = None
) -> Iterator[tuple[int, str, object]]:
    """``(line number, keyword, parsed)``; parsed is None for skipped lines and for known
    lines whose keyword is not in ``keys`` (not parsed: the first pass checked them).  With
    ``odom``, the ODOM lines go to it as text, a block at a time, not through here; ``blocks``:
    ``(first line's number, lines)`` to read instead of the file's (:func:`_line_blocks`)."""
    for first, lines in _line_blocks(path) if blocks is None else blocks:
        for n, text in enumerate(lines, first) if odom is None else odom.take(first, lines):
            if text.startswith("#"):  # comments are counted, never split
                yield n, "#", None
                continue
            tokens = text.split()
            if not tokens:
                continue
            key = tokens[0]
            if key.startswith("#"):
                yield n, "#", None
            elif key not in keys:
                yield n, key, None
            elif key == "ODOM" and (odom_line := _quick_odom(tokens)):
                yield n, key, odom_line
            else:
                yield n, key, parse_line(f"{path}: line {n}", tokens)


# ----------------------------------------------------------------------------
# The first pass


def _ranges32(line) -> np.ndarray:
    """A line's ranges as float32; one beyond float32 is inf (no return)."""
    with np.errstate(over="ignore"):
        return line.ranges.astype(np.float32)


def _angle32(a: np.ndarray) -> np.ndarray:
    """Angles as float32, wrapped to [-pi, pi) first where they lie outside [-pi, pi]."""
    outside = np.abs(a) > math.pi
    return (np.where(outside, wrap_angle(a), a) if outside.any() else a).astype(np.float32)


def _reading(key: str, line) -> tuple:
    """What the chunks take from a reading line: ``(keyword, time, float32 ranges, start, step)``;
    ``start`` and ``step`` of a laser's beams, None for a SONAR line (one sonar per range)."""
    if isinstance(line, LaserLine):
        return key, line.time, _ranges32(line), line.start, line.step
    return key, line.time, _ranges32(line), None, None


def _bearings(n: int, start: float, step: float) -> np.ndarray:
    return _angle32(start + np.arange(n, dtype=np.float64) * step)


#: The first pass keeps the reading lines (float32 ranges) while they take at most this many
#: bytes, counting :data:`LINE_BYTES` per line for its time, keyword and beam layout: a log that
#: small is parsed once (the Intel log: 0.7 MB; 64 MB holds 90,000 scans of 180 beams), a longer
#: one read again, chunk by chunk, so memory stays bounded.
KEEP_BYTES = 64 << 20
LINE_BYTES = 40


class _Kept:
    """The reading lines the chunks need (:func:`_reading`), column by column: every line's float32
    ranges end to end, its keyword, time and beam layout in arrays (33 bytes a line, where a tuple
    of Python objects takes some 300).

    The ranges are sealed in blocks of whole lines (:data:`BLOCK` ranges or more); a block whose
    ranges are all whole centimetres under 655.36 m (a log printed to two decimals, as CARMEN
    writes them) is held as uint16 centimetres, half the bytes, and given back as the same float32
    values (``float32(cm / 100)``, checked for every range when sealed)."""

    BLOCK = 1 << 16  # ranges

    def __init__(self):
        self.ranges = array("f")  # the ranges not sealed yet
        self.blocks: list[np.ndarray] = []  # sealed: float32 ranges, or uint16 centimetres
        self.sealed = 0  # the ranges in ``blocks``
        self.ends = array("q")  # where each line's ranges end, counting every kept range
        self.keys = array("b")  # index in READING_LINES
        self.times = array("d")
        self.starts = array("d")  # a laser's first bearing; NaN for a SONAR line
        self.steps = array("d")

    def __len__(self) -> int:
        """The ranges kept."""
        return self.sealed + len(self.ranges)

    def add(self, reading: tuple) -> int:
        """Keep one reading line; the bytes it takes (counting :data:`LINE_BYTES` for its columns,
        and its ranges as float32)."""
        key, t, r, start, step = reading
        self.ranges.frombytes(r.tobytes())
        self.ends.append(len(self))
        self.keys.append(READING_LINES.index(key))
        self.times.append(t)
        self.starts.append(math.nan if start is None else start)
        self.steps.append(math.nan if step is None else step)
        if len(self.ranges) >= self.BLOCK:
            self.seal()
        return r.nbytes + LINE_BYTES

    def seal(self) -> None:
        """Seal the ranges not sealed yet into a block (uint16 centimetres where exact)."""
        if not len(self.ranges):
            return
        r = np.frombuffer(self.ranges, dtype=np.float32)
        self.blocks.append(_centimetres(r))
        self.sealed += len(r)
        self.ranges = array("f")

    def take(self, at: np.ndarray) -> np.ndarray:
        """The kept ranges at positions ``at`` (int64, counting every kept range, nondecreasing)
        as float32."""
        tail = np.frombuffer(self.ranges, dtype=np.float32)
        blocks = [*self.blocks, tail]
        starts = np.cumsum([0] + [len(b) for b in blocks])
        cuts = np.searchsorted(at, starts).tolist()  # ``at``'s rows in each block
        out = np.empty(len(at), np.float32)
        for b, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:])):
            if hi > lo:
                out[lo:hi] = _float32_ranges(blocks[b])[at[lo:hi] - starts[b]]
        return out

    def __iter__(self) -> Iterator[tuple[int, tuple]]:
        """``(k, reading)`` for every kept line, as :func:`_reading` gave it (ranges as views)."""
        tail = np.frombuffer(self.ranges, dtype=np.float32) if len(self.ranges) else np.empty(0, np.float32)
        blocks = iter([*self.blocks, tail])
        ranges, offset = np.empty(0, np.float32), 0  # the block being read, and its first range's index
        begin = 0
        for k, end in enumerate(self.ends):
            while end > offset + len(ranges):  # lines never straddle blocks
                offset += len(ranges)
                ranges = _float32_ranges(next(blocks))
            start = self.starts[k]
            laser = not math.isnan(start)
            key = READING_LINES[self.keys[k]]
            r = ranges[begin - offset : end - offset]
            yield k, (key, self.times[k], r, start if laser else None, self.steps[k] if laser else None)
            begin = end


def _centimetres(r: np.ndarray) -> np.ndarray:
    """float32 ranges as uint16 centimetres where every one is ``float32(cm / 100)`` of a whole
    ``cm`` in [0, 65535]; else a float32 copy."""
    with np.errstate(invalid="ignore"):
        cm = np.rint(r.astype(np.float64) * 100.0)
        ok = bool(np.all((cm >= 0) & (cm <= 65535)))  # False for NaN and inf
    if ok:
        coded = cm.astype(np.uint16)
        if np.array_equal(_float32_ranges(coded), r):
            return coded
    return r.copy()


def _float32_ranges(block: np.ndarray) -> np.ndarray:
    """A sealed block's ranges as float32 (uint16 centimetres decoded: float64 cm / 100, then float32)."""
    if block.dtype == np.uint16:
        return (block / 100.0).astype(np.float32)
    return block


def _drop_mask(r: np.ndarray, skipped: dict) -> np.ndarray:
    nan = np.isnan(r)
    negative = r < 0
    if nan.any():
        skipped["NaN range"] = skipped.get("NaN range", 0) + int(nan.sum())
    if negative.any():
        skipped["negative range"] = skipped.get("negative range", 0) + int(negative.sum())
    return ~(nan | negative)


class _RangeTally:
    """The first pass's range counts, a batch of lines at a time (a numpy call a line would cost
    more than the counting): the lasers' range histograms (:func:`_count_ranges`) and the NaN and
    negative ranges of every reading line (:func:`_drop_mask`)."""

    BATCH = 1 << 16  # ranges: some 2 MB held a batch (float64 with its temporaries), and as few numpy calls

    def __init__(self, histogram: dict, dropped: dict):
        self.histogram, self.dropped = histogram, dropped
        self.pending: dict[tuple[str, bool], list[np.ndarray]] = {}
        self.held = 0

    def add(self, key: str, ranges: np.ndarray, laser: bool) -> None:
        self.pending.setdefault((key, laser), []).append(ranges)
        self.held += len(ranges)
        if self.held >= self.BATCH:
            self.flush()

    def flush(self) -> None:
        for (key, laser), parts in self.pending.items():
            r = np.concatenate(parts)
            _drop_mask(r, self.dropped)
            if laser:
                _count_ranges(self.histogram, key, r)
        self.pending, self.held = {}, 0


class _Rows:
    """Rows of ``width`` float64 values, appended one at a time and held end to end (8 bytes a
    value, where a list of tuples takes some 40): a laser's pose rows ``(time, x, y, theta)``."""

    def __init__(self, width: int = 4):
        self.width = width
        self.values = array("d")

    def append(self, row: tuple) -> None:
        self.values.extend(row)

    def __len__(self) -> int:
        return len(self.values) // self.width

    def __iter__(self) -> Iterator[tuple]:
        w, v = self.width, self.values
        return (tuple(v[i : i + w]) for i in range(0, len(v), w))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        a = np.frombuffer(self.values, np.float64).reshape(-1, self.width).copy()
        return a if dtype is None else a.astype(dtype, copy=False)

    def extend(self, rows) -> None:
        self.values.extend(rows.values if isinstance(rows, _Rows) else [x for row in rows for x in row])


class _LineTimes:
    """The reading lines' ``(time, keyword, valid readings)`` in file order, column by column (17
    bytes a line, where a list of tuples takes some 120)."""

    def __init__(self):
        self.times = array("d")
        self.keys = array("b")  # index in READING_LINES
        self.valid = array("q")

    def append(self, row: tuple) -> None:
        t, key, n = row
        self.times.append(t)
        self.keys.append(READING_LINES.index(key))
        self.valid.append(n)

    def __len__(self) -> int:
        return len(self.times)

    def __iter__(self) -> Iterator[tuple[float, str, int]]:
        return ((t, READING_LINES[k], n) for t, k, n in zip(self.times, self.keys, self.valid))

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def extend(self, rows) -> None:
        if isinstance(rows, _LineTimes):
            self.times.extend(rows.times)
            self.keys.extend(rows.keys)
            self.valid.extend(rows.valid)
        else:
            for row in rows:
                self.append(row)


class _Scan:
    """Counts, poses, sensor geometry and validation, before any reading is streamed."""

    def __init__(self, path: str, blocks: Iterator | None = None):
        self.counts: dict[str, int] = {}
        self.first_line: dict[str, int] = {}
        self.first: dict[str, object] = {}
        self.poses: dict[str, object] = {k: _Rows() for k in LASERS}  # ODOM's: _PoseBatches
        self.poses["ODOM"] = []
        self.pose_lines: dict[str, array] = {k: array("q") for k in LASERS}  # each laser pose's reading-line index
        self.same_poses: dict[str, bool] = {k: True for k in LASERS}  # laser pose == odom pose on every line
        self.histogram: dict[str, np.ndarray] = {}  # a laser's ranges by decimetre, under HISTOGRAM_TOP m
        self.params: dict[str, str] = {}
        self.param_lines: dict[str, int] = {}
        self.param_conflicts: dict[str, list[tuple[int, str]]] = {}  # a PARAM given again, otherwise
        self.reading_times = _LineTimes()  # (time, keyword, valid readings)
        self.dropped: dict[str, int] = {}
        self.repaired: dict | None = None  # the time stamps' repair (:func:`_repair_stamps`), once made
        self.kept: _Kept | None = _Kept()  # the reading lines (_reading), while under KEEP_BYTES
        kept_bytes = 0
        odom = _OdomLines(path)
        tally = _RangeTally(self.histogram, self.dropped)
        for n, key, line in _parsed(path, odom=odom, blocks=blocks):
            self.counts[key] = self.counts.get(key, 0) + 1
            self.first_line.setdefault(key, n)
            if line is None:
                continue
            self.first.setdefault(key, line)
            if isinstance(line, (LaserLine, SonarLine)):
                if isinstance(line, LaserLine):
                    self.poses[key].append((line.time, *line.laser_pose))
                    self.pose_lines[key].append(len(self.reading_times))
                    self.same_poses[key] &= line.laser_pose == line.robot_pose
                tally.add(key, line.ranges, isinstance(line, LaserLine))
                reading = _reading(key, line)
                valid = int(np.count_nonzero(reading[2] >= 0))  # not NaN, not negative (inf: no return)
                self.reading_times.append((line.time, key, valid))
                if self.kept is not None:
                    kept_bytes += self.kept.add(reading)
                    if kept_bytes > KEEP_BYTES:
                        self.kept = None
            else:
                name, value = line[1], line[2]
                if name in self.params and value != self.params[name]:
                    history = self.param_conflicts.setdefault(name, [(self.param_lines[name], self.params[name])])
                    history.append((n, value))
                self.params[name], self.param_lines[name] = value, n
        tally.flush()
        if odom.count:
            self.counts["ODOM"] = odom.count
            self.first_line["ODOM"] = odom.first
            self.poses["ODOM"] = batches = _PoseBatches(odom.batches())
            t, x, y, th = batches.parts[0][0].tolist()
            self.first["ODOM"] = OdomLine(t, (x, y, th))


# ----------------------------------------------------------------------------
# The first pass in parallel

#: A log of less text than this (bytes) has its first pass made in one process (forking and
#: joining would cost more than they save).
SPLIT_BYTES = 4 << 20

#: The decompressed text of a gzip log whose first pass is made in stretches (the forked
#: processes read their stretch from it: the log is decompressed once).
_TEXT: bytes | None = None


def scan_in_ranges(path: str, jobs: int) -> _Scan | None:
    """The first pass of ``path`` made by ``jobs`` processes, each over one stretch of its text
    (cut at line ends), joined in file order: the same :class:`_Scan` one pass makes.

    None where it cannot be made so (the caller then makes one pass): no ``fork`` on this
    system, a log under :data:`SPLIT_BYTES`, a carriage return in the text (line ends the
    stretches would cut differently), a stretch that is bad input (the one pass names the line),
    or PARAM lines that a later stretch gives again with another value.  A gzip log is
    decompressed once, here, and the stretches read from that text.
    """
    global _TEXT
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if jobs < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return None
    try:
        with open(path, "rb") as f:
            gz = f.read(2) == GZIP_MAGIC
            f.seek(0)
            text = gzip.decompress(f.read()) if gz else None
            size = len(text) if gz else f.seek(0, 2)
            if size < SPLIT_BYTES:
                return None
            cuts = _line_cuts(f if text is None else None, text, size, jobs)
    except (OSError, EOFError, zlib.error):  # unreadable or corrupt: the one pass says where
        return None
    ranges = [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    _TEXT = text
    try:
        context = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(len(ranges) - 1, mp_context=context, initializer=_quiet_worker) as pool:
            later = [pool.submit(_range_scan, path, a, b) for a, b in ranges[1:]]
            parts = [_range_scan(path, *ranges[0])] + [f.result() for f in later]
    except Exception:  # a process that could not start or was killed: the one pass instead
        return None
    finally:
        _TEXT = None
    if any(p is None for p in parts):
        return None
    scan, lines = parts[0]
    for part, n in parts[1:]:
        if not _join_scans(scan, part, lines):
            return None
        lines += n
    return scan


def _quiet_worker() -> None:
    """A stretch's process leaves Ctrl-C to the process that started it."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _line_cuts(f, text: bytes | None, size: int, parts: int) -> list[int]:
    """``[0, ..., size]``: ``parts`` stretches of about equal size, each cut just after a line end."""
    cuts = [0]
    for k in range(1, parts):
        at = max(cuts[-1], size * k // parts)
        while at < size:
            if text is not None:
                block = text[at : at + (1 << 16)]
            else:
                f.seek(at)
                block = f.read(1 << 16)
            if not block:
                at = size
                break
            i = block.find(b"\n")
            if i >= 0:
                at += i + 1
                break
            at += len(block)
        cuts.append(min(at, size))
    return [*cuts, size]


def _range_scan(path: str, a: int, b: int) -> tuple[_Scan, int] | None:
    """The first pass over the bytes ``[a, b)`` of the log's text (whole lines), its line numbers
    counted from the stretch's start, and the lines it holds; None if the stretch holds a
    carriage return or is bad input."""
    import io

    try:
        if _TEXT is not None:
            f = io.TextIOWrapper(io.BytesIO(_TEXT[a:b]), encoding="ascii", errors="replace", newline="")
        else:
            f = open(path, encoding="ascii", errors="replace", newline="")
            f.seek(a)  # ascii decodes byte for byte: a text position is the byte offset
        counter = [0]
        with f:
            scan = _Scan(path, _stretch_blocks(path, f, b - a, counter))
        return scan, counter[0]
    except (InputError, OSError, _CarriageReturn):
        return None


class _CarriageReturn(Exception):
    """A line of a stretch ends in a carriage return (its line ends could be cut otherwise)."""


def _stretch_blocks(
    path: str, f, size: int, counter: list[int], most: int = MAX_LINE
) -> Iterator[tuple[int, list[str]]]:
    """``(first line's number, lines)`` of the ``size`` characters of ``f`` from where it stands (an ascii
    text read without newline translation: a character a byte), as :func:`_line_blocks` reads a file;
    ``counter[0]``: the lines read."""
    for lines in _split_lines(path, f, most, size):
        if any("\r" in line for line in lines):
            raise _CarriageReturn
        yield counter[0] + 1, lines
        counter[0] += len(lines)


def _join_scans(scan: _Scan, later: _Scan, lines: int) -> bool:
    """Append the first pass of a later stretch of the log (``lines``: the lines before it) to
    ``scan``, as one pass over both would have made it; False where that cannot be known (a
    PARAM given again with another value)."""
    for name, value in later.params.items():
        if name in later.param_conflicts or scan.params.get(name, value) != value:
            return False
    for name, value in later.params.items():
        scan.params[name], scan.param_lines[name] = value, later.param_lines[name] + lines
    before = len(scan.reading_times)
    counts = {k: n for k, n in scan.counts.items() if k != "ODOM"}
    for k, n in later.counts.items():
        if k != "ODOM":
            counts[k] = counts.get(k, 0) + n
    if odom := scan.counts.get("ODOM", 0) + later.counts.get("ODOM", 0):
        counts["ODOM"] = odom  # one pass counts the ODOM lines last
    scan.counts = counts
    for k, n in later.first_line.items():
        scan.first_line.setdefault(k, n + lines)
    for k, line in later.first.items():
        scan.first.setdefault(k, line)
    for k in LASERS:
        scan.poses[k].extend(later.poses[k])
        scan.pose_lines[k].extend(array("q", (i + before for i in later.pose_lines[k])))
        scan.same_poses[k] &= later.same_poses[k]
    if len(later.poses["ODOM"]):
        scan.poses["ODOM"] = _PoseBatches([]).joined(scan.poses["ODOM"]).joined(later.poses["ODOM"])
    for k, h in later.histogram.items():
        scan.histogram[k] = h if k not in scan.histogram else scan.histogram[k] + h
    for why, n in later.dropped.items():
        scan.dropped[why] = scan.dropped.get(why, 0) + n
    scan.reading_times.extend(later.reading_times)
    scan.kept = _joined_kept(scan.kept, later.kept)
    return True


def _joined_kept(a: _Kept | None, b: _Kept | None) -> _Kept | None:
    """``a``'s kept lines then ``b``'s, None if either was not kept or both take more than
    :data:`KEEP_BYTES` (as one pass keeps them)."""
    if a is None or b is None:
        return None
    if 4 * (len(a) + len(b)) + LINE_BYTES * (len(a.ends) + len(b.ends)) > KEEP_BYTES:
        return None
    base = len(a)
    a.seal()
    b.seal()
    a.blocks.extend(b.blocks)
    a.sealed += b.sealed
    a.ends.frombytes((np.frombuffer(b.ends, np.int64) + base).tobytes() if len(b.ends) else b"")
    for name in ("keys", "times", "starts", "steps"):
        getattr(a, name).extend(getattr(b, name))
    return a


#: Ranges at or beyond this many metres are a SICK scanner's "no return" codes (80, 80.99, 81.83,
#: 81.91 m in real logs): the max range of a FLASER / RLASER never exceeds it.
SICK_NO_RETURN = 80.0
#: A FLASER / RLASER's max range when neither the log's PARAM lines nor a config give one (m).
DEFAULT_MAX_RANGE = {"FLASER": SICK_NO_RETURN, "RLASER": SICK_NO_RETURN}
#: The PARAM lines that give an old-style laser's max range and its forward mount offset.
PARAM_KEYS = {
    "FLASER": ("robot_front_laser_max", "robot_frontlaser_offset"),
    "RLASER": ("robot_rear_laser_max", "robot_rearlaser_offset"),
}
#: The range histogram a laser's no-return code is found in: decimetre bins up to this (m).
HISTOGRAM_TOP = 100.0
#: A no-return code: the log's longest ranges (within two decimetres of the longest) hold at
#: least this share of a laser's readings, and over :data:`CODE_SPIKE` times the next 2 m below.
CODE_SHARE = 0.002
CODE_SPIKE = 5.0
#: Time given to scan k of a log whose time stamps are unusable (s): file order, one scan a step.
FILE_ORDER_STEP = 1.0


def _count_ranges(histogram: dict, key: str, ranges: np.ndarray) -> None:
    """Add a line's finite ranges under :data:`HISTOGRAM_TOP` to ``histogram[key]`` (decimetres)."""
    r = ranges[np.isfinite(ranges) & (ranges >= 0) & (ranges < HISTOGRAM_TOP)]
    bins = np.bincount((r * 10).astype(np.int64), minlength=int(HISTOGRAM_TOP * 10))
    histogram[key] = bins if key not in histogram else histogram[key] + bins


def no_return_code(histogram: np.ndarray | None) -> float | None:
    """The range (m) from which a laser's readings are its no-return code, or None.

    A scanner that saw nothing reports one fixed value (SICK: 81.83 m, 32.767 m, ...): the log's
    longest ranges pile up in a spike; the code starts at the spike's lower decimetre.
    """
    if histogram is None or not histogram.any():
        return None
    top = int(np.flatnonzero(histogram)[-1])
    spike = int(histogram[max(top - 1, 0) : top + 1].sum())
    below = int(histogram[max(top - 21, 0) : max(top - 1, 0)].sum())
    if spike >= max(20, CODE_SHARE * histogram.sum()) and spike > CODE_SPIKE * below:
        return max(top - 1, 1) / 10
    return None


def _param_float(params: dict, name: str) -> float | None:
    try:
        value = float(params[name])
    except (KeyError, ValueError):
        return None
    return value if math.isfinite(value) else None


def laser_max_range(key: str, params: dict, histogram: np.ndarray | None) -> tuple[float | None, str]:
    """An old-style laser's max range and where it comes from: the log's PARAM line, else
    :data:`DEFAULT_MAX_RANGE`; never above :data:`SICK_NO_RETURN`, nor above the range the log's
    no-return code starts at (:func:`no_return_code`)."""
    if key not in PARAM_KEYS:
        return None, ""
    name = PARAM_KEYS[key][0]
    given = _param_float(params, name)
    if given is not None and given > 0:
        value, source = given, f"PARAM {name} {params[name]}"
    else:
        value, source = DEFAULT_MAX_RANGE[key], f"default for {key} lines (SICK no-return codes from 80 m)"
    if value > SICK_NO_RETURN:
        value, source = SICK_NO_RETURN, f"{source}; SICK no-return codes from {SICK_NO_RETURN:g} m"
    code = no_return_code(histogram)
    if code is not None and code < value:
        value, source = code, f"{source}; the log's no-return code from {code:g} m"
    return value, source


#: The share of scans with a repeated or backward stamp that makes a log's stamps unusable.
UNUSABLE_SHARE = 0.1


def stamp_problem(times: list[float]) -> str | None:
    """Why the time stamps of scans that carry their own poses (in file order) cannot order them,
    or None.  They cannot where a tenth of the scans or more share a stamp with another (stamps
    printed rounded, or all 0) or step back from the one before; a few repeats or steps back are
    clock jumps, which ``clock_jumps`` sorts or drops as in every other log."""
    n = len(times)
    if n < 2:
        return None
    t = np.asarray(times, dtype=np.float64)
    ordered = np.sort(t)  # np.unique's count, without the import of numpy.ma its first call makes
    distinct = 1 + int(np.count_nonzero(ordered[1:] != ordered[:-1]))
    if n - distinct >= UNUSABLE_SHARE * n:
        return f"{distinct:,} distinct value{'s' if distinct != 1 else ''} for {n:,} scans"
    back = int((np.diff(t) < 0).sum())
    if back >= UNUSABLE_SHARE * n:
        return f"not increasing at {back:,} of {n:,} scans"
    return None


def _track(rows: list) -> PoseTrack:
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return PoseTrack(*(a[:, i].copy() for i in range(4)))


def _choose_pose(path: str, scan: _Scan, wanted: str | None) -> str | None:
    present = [k for k in POSE_SOURCES if len(scan.poses[k])]
    if wanted is None:
        return present[0] if present else None
    key = wanted.upper()
    if key not in POSE_SOURCES:
        raise InputError(
            path,
            f"pose source {wanted!r}: a CARMEN log's pose sources are {', '.join(k.lower() for k in POSE_SOURCES)}",
        )
    if key not in present:
        raise InputError(
            path,
            f"pose source {wanted!r}: the log has no {key} lines "
            f"(present: {', '.join(k.lower() for k in present) or 'none'})",
        )
    return key


def _laser_sensor(key: str, line: LaserLine, pose_key: str | None, first: int, scan: _Scan) -> Sensor:
    where = f"log line {first} ({key})"
    source = {"name": "line type", "kind": "line type", "half_angle": "line type (a ray)"}
    fields = {}
    offset_name = PARAM_KEYS.get(key, (None, None))[1]
    offset = _param_float(scan.params, offset_name) if offset_name else None
    behind = math.pi if key == "RLASER" else 0.0
    if key == pose_key and (offset is None or not scan.same_poses[key]):
        fields.update(x=0.0, y=0.0, yaw=0.0)
        source.update(dict.fromkeys(("x", "y", "yaw"), "laser pose is the robot pose (CARMEN)"))
    elif offset is not None:
        # the line's pose is the robot's (its laser and odom poses agree): the laser sits at the
        # PARAM line's forward offset, a rear laser facing back
        fields.update(x=offset, y=0.0, yaw=behind)
        said = f"PARAM {offset_name} {scan.params[offset_name]} (forward offset)"
        source.update(x=said, y=said, yaw="front laser faces forward" if key == "FLASER" else "rear laser faces back")
    elif key == "ROBOTLASER1":
        x, y, yaw = (float(v) for v in compose_se2(invert_se2(line.robot_pose), line.laser_pose))
        fields.update(x=x, y=y, yaw=yaw)
        source.update(dict.fromkeys(("x", "y", "yaw"), f"{where}: robot pose^-1 * laser pose"))
    if line.max_range is not None:
        fields["max_range"] = line.max_range
        source["max_range"] = f"{where} max_range"
    else:
        value, said = laser_max_range(key, scan.params, scan.histogram.get(key))
        if value is not None:
            fields["max_range"] = value
            source["max_range"] = said
    return Sensor(key.lower(), kind="laser", half_angle=0.0, topic=key, source=source, **fields)


def _sonar_sensors(line: SonarLine, first: int) -> list[Sensor]:
    where = f"log line {first} (SONAR)"
    out = []
    for i, (x, y, th) in enumerate(line.offsets):
        src = {
            "name": "sonar index",
            "kind": "line type",
            "half_angle": f"{where} cone_angle / 2",
            "x": f"{where} offsets",
            "y": f"{where} offsets",
            "yaw": f"{where} offsets",
        }
        out.append(
            Sensor(
                f"sonar{i}",
                kind="sonar",
                x=float(x),
                y=float(y),
                yaw=float(th),
                half_angle=line.cone / 2,
                topic="SONAR",
                source=src,
            )
        )
    return out


def _select(path: str, scan: _Scan, topics) -> tuple[str, ...]:
    present = [k for k in READING_LINES if scan.counts.get(k)]
    if not topics:
        return tuple(present)
    wanted = tuple(t.upper() for t in topics)
    for t, key in zip(topics, wanted):
        if key not in scan.counts:
            raise InputError(
                path, f"line type {t} is not in the log (present: {', '.join(k for k in scan.counts if k != '#')})"
            )
        if key not in READING_LINES and key not in POSE_SOURCES:
            raise InputError(path, f"line type {t} carries no readings or poses")
    return tuple(k for k in present if k in wanted)


def _topics(scan: _Scan, selected, pose_key) -> list[dict]:
    out = []
    for key, count in scan.counts.items():
        entry = {"topic": key, "type": "comment" if key == "#" else f"CARMEN {key}", "count": count}
        if key in READING_LINES:
            if key in selected:
                entry["used_as"] = "readings"
                if key == pose_key:
                    entry["why"] = "also the pose source (laser pose fields)"
            elif key == pose_key:
                entry["used_as"] = "poses"
            else:
                entry.update(used_as="skipped", why=NOT_SELECTED)
        elif key == pose_key:
            entry["used_as"] = "poses"
        elif key == "ODOM":
            entry.update(used_as="skipped", why=f"raw odometry; pose source is {pose_key} laser pose")
        elif key == "PARAM":
            entry.update(
                used_as="skipped",
                why="read for the lasers' max range and mount (robot_front_laser_max, robot_frontlaser_offset, "
                "rear likewise); the others are not used",
            )
        elif key == "#":
            entry.update(used_as="skipped", why="comment lines")
        else:
            known = key in CARMEN_KEYWORDS  # NEFF, TRUEPOS, ...: CARMEN's, not read by certgrid
            entry.update(used_as="skipped", why="a CARMEN line type not used" if known else "unknown line type")
        out.append(entry)
    return out


def open_carmen(path: str, options: ReadOptions) -> Log:
    """Open a CARMEN log (plain text or gzip); ``options.extra["scan_jobs"]`` > 1: its first pass
    made by that many processes, each over its own stretch of the text (:func:`scan_in_ranges`)."""
    jobs = int((options.extra or {}).get("scan_jobs", 1) or 1)
    try:
        scan = (scan_in_ranges(path, jobs) if jobs > 1 else None) or _Scan(path)
    except InputError as err:  # the text of a damaged gzip stream reads as bad lines
        raise _gzip_damage(path, err) or err from None
    log = _open_scanned(path, scan, options)
    odom = scan.poses["ODOM"]
    if _choose_pose(path, scan, options.pose_source) != "ODOM" and len(odom) and not isinstance(odom, _OdomUnread):
        scan.poses["ODOM"] = _OdomUnread(path, len(scan.poses["ODOM"]))  # memory: not held for nothing
    return log


def _gzip_damage(path: str, err: InputError) -> InputError | None:
    """For a gzip log whose text ``err`` refused: an error saying the gzip data is damaged (its
    check sum or length, read to the end of the stream, fails), else None (``err`` says so already,
    or the stream is whole)."""
    if "gzip data" in err.problem:
        return None
    try:
        with open(path, "rb") as f:
            if f.read(2) != GZIP_MAGIC:
                return None
        with gzip.open(path, "rb") as f:
            while f.read(READ_BLOCK):
                pass
    except (OSError, EOFError, zlib.error) as damage:  # gzip.BadGzipFile is an OSError
        at = err.where.removeprefix(path).lstrip(": ") or "a line"
        return InputError(path, f"corrupt gzip data ({damage}); the text it gives fails at {at}")
    return None


class _OdomUnread:
    """A first pass's ODOM poses let go of, the log's pose source being another (so that its
    memory does not grow by 32 bytes an ODOM line for nothing): read again if a window of the
    log is opened with ODOM as its pose source (:func:`_open_scanned`)."""

    def __init__(self, path: str, count: int):
        self.path, self.count = path, count

    def __len__(self) -> int:
        return self.count

    def read(self) -> np.ndarray:
        """``(time, x, y, theta)`` of the ODOM lines, as the first pass parsed them."""
        odom = _OdomLines(self.path)
        for first, lines in _line_blocks(self.path):
            odom.take(first, lines)
        return odom.poses()


def _open_scanned(path: str, scan: _Scan, options: ReadOptions) -> Log:
    """The log whose first pass is ``scan``, read with ``options``; its ``reopen`` reads another
    window of it from the same first pass (the parts of a log built in parallel)."""
    selected = _select(path, scan, options.topics)
    pose_key = _choose_pose(path, scan, options.pose_source)
    stamps = _repair_stamps(scan, pose_key)
    if isinstance(scan.poses.get(pose_key), _OdomUnread):
        scan.poses[pose_key] = scan.poses[pose_key].read()
    track = _track(scan.poses[pose_key]) if pose_key else _track([])

    sensors: list[Sensor] = []
    index: dict[str, int] = {}
    for key in LASERS:
        if key in selected:
            index[key] = len(sensors)
            sensors.append(_laser_sensor(key, scan.first[key], pose_key, scan.first_line[key], scan))
    if "SONAR" in selected:
        index["SONAR"] = len(sensors)
        sensors.extend(_sonar_sensors(scan.first["SONAR"], scan.first_line["SONAR"]))

    times = list(_line_times(scan)) + list(track.time[:1])
    t0 = min(times) if times else 0.0
    lo = -math.inf if options.start is None else t0 + float(options.start)
    hi = math.inf if options.end is None else t0 + float(options.end)
    drop = clock_jump_mode(options) == "drop"
    count = outside = jumped = 0
    latest: dict[str, float] = {}
    newest, reach_back = -math.inf, 0.0  # how far any reading lies behind the latest before it (s)
    for t, key, n in scan.reading_times:  # in file order
        if key in selected:
            reach_back, newest = max(reach_back, newest - t), max(newest, t)
            back = t < latest.get(key, -math.inf)  # this line type's clock jumped back
            if not back:
                latest[key] = t
            if not lo <= t < hi:
                outside += n
            elif back:
                jumped += n
                count += 0 if drop else n
            else:
                count += n
    skipped = dict(scan.dropped)
    if drop and jumped:
        skipped[JUMP_DROPPED] = jumped
    for key, n in scan.counts.items():
        if key == "#":
            skipped["comment lines"] = n
        elif key in CARMEN_KEYWORDS and key not in KNOWN:  # a CARMEN line certgrid does not read (NEFF, TRUEPOS)
            skipped[f"{key} lines (not used)"] = n
        elif key not in KNOWN:
            skipped[f"unknown line type {key}"] = n
    if outside:
        skipped[OUTSIDE_WINDOW] = outside
    if options.start is not None or options.end is not None:
        track = track.window(lo, hi)

    chunk_size = max(1, int(options.chunk_size))
    kept = scan.kept

    def reading_lines() -> Iterator[tuple]:
        """``(k, reading)``: the reading lines (:func:`_reading`) in file order, ``k`` counting every
        reading line; kept by the first pass, else read again."""
        if kept is not None:
            return iter(kept)
        return reread()

    repaired = stamps is not None
    line_times = _line_times(scan)
    if repaired:
        line_times = np.arange(len(line_times)) * FILE_ORDER_STEP
    line_keys = np.array([k in index for _t, k, _n in scan.reading_times], bool)
    inside = line_keys & (line_times >= lo) & (line_times < hi)
    last_inside = int(np.flatnonzero(inside)[-1]) if inside.any() else -1

    def reread() -> Iterator[tuple]:
        """The reading lines read again (the first pass kept none): only those inside the
        window are parsed (the others pass with their time, for the clock-jump rule), and
        reading stops after the last of them."""
        k = -1
        for first, lines in _line_blocks(path):
            for n, text in enumerate(lines, first):
                if text.startswith("ODOM"):  # most lines of many logs; no reading line
                    continue
                key = (text.split(None, 1) or ("",))[0]
                if key not in READING_LINES:
                    continue
                k += 1
                if k > last_inside:
                    return
                if key not in index:
                    continue
                if not inside[k]:
                    yield k, (key, float(line_times[k]), None, None, None)
                else:
                    yield k, _reading(key, parse_line(f"{path}: line {n}", text.split()))

    def chunks() -> Iterator[Readings]:
        if jumped and not drop:
            yield from sorted_chunks(file_order, chunk_size, back=reach_back)
        else:
            yield from file_order()

    def file_order() -> Iterator[Readings]:
        """Chunks in file order, each sorted by time; without the lines after a clock jump back
        when those are dropped."""
        if kept is not None:
            yield from kept_chunks()
            return
        buf: list[tuple] = []
        held = 0
        latest: dict[str, float] = {}
        beams, bearings = None, None  # the last laser layout (n, start, step) and its bearings
        for k, (key, t, r, start, step) in reading_lines():
            if key not in index:
                continue
            if repaired:
                t = k * FILE_ORDER_STEP
            if drop:
                if t < latest.get(key, -math.inf):
                    continue
                latest[key] = t
            if not lo <= t < hi:
                continue
            if start is not None:
                sensor = np.full(len(r), index[key], np.int32)
                if beams != (len(r), start, step):
                    beams, bearings = (len(r), start, step), _bearings(len(r), start, step)
                bearing = bearings
            else:
                sensor = index[key] + np.arange(len(r), dtype=np.int32)
                bearing = np.zeros(len(r), np.float32)
            keep = _drop_mask(r, {})
            buf.append((np.full(int(keep.sum()), t, np.float64), sensor[keep], r[keep], bearing[keep]))
            held += int(keep.sum())
            if held >= chunk_size:
                yield _merge(buf)
                buf, held = [], 0
        if held:
            yield _merge(buf)

    def kept_chunks() -> Iterator[Readings]:
        """:func:`file_order` of the lines the first pass kept: the same chunks, each made by a few
        whole-chunk numpy passes over the kept columns (no numpy call per line)."""
        lines = _kept_lines(kept, line_times, index, lo, hi, drop)
        counts = [n for _t, _k, n in scan.reading_times]
        held, first = 0, 0
        for j, k in enumerate(lines):
            held += counts[k]
            if held >= chunk_size:
                yield _kept_chunk(kept, lines[first : j + 1], line_times, index)
                held, first = 0, j + 1
        if held:
            yield _kept_chunk(kept, lines[first:], line_times, index)

    return Log(
        path=path,
        format="carmen",
        sensors=sensors,
        poses=track,
        chunks=chunks,
        reading_count=count,
        reordered=0 if drop else jumped,
        topics=_topics(scan, selected, pose_key),
        skipped=skipped,
        pose_source=f"{pose_key} {'pose' if pose_key == 'ODOM' else 'laser pose'} fields" if pose_key else None,
        time_stamps=stamps,
        warnings=([_stamp_warning(stamps)] if stamps else []) + _param_warnings(scan.param_conflicts, sensors),
        params=dict(scan.params),
        reopen=lambda other: _open_scanned(path, scan, other),
    )


def _line_times(scan: _Scan) -> np.ndarray:
    """The reading lines' times (float64), in file order."""
    rows = scan.reading_times
    if isinstance(rows, _LineTimes):
        return np.frombuffer(rows.times, np.float64).copy() if len(rows) else np.zeros(0)
    return np.array([t for t, _k, _n in rows], np.float64)


def _repair_stamps(scan: _Scan, pose_key: str | None) -> dict | None:
    """If the pose source is a laser whose time stamps cannot order its scans, each scan keeps its
    own pose, in file order: reading line k (and the pose it carries) is given time
    ``k * FILE_ORDER_STEP`` in ``scan``.  What was done (``problem``, ``repair``), or None."""
    if scan.repaired is not None:  # a log opened again (Log.reopen): repaired once, when first opened
        return scan.repaired
    if pose_key not in LASERS:
        return None
    problem = stamp_problem([row[0] for row in scan.poses[pose_key]])
    if problem is None:
        return None
    step = FILE_ORDER_STEP
    scan.poses[pose_key] = [(k * step, *row[1:]) for k, row in zip(scan.pose_lines[pose_key], scan.poses[pose_key])]
    scan.reading_times = [(k * step, key, n) for k, (_t, key, n) in enumerate(scan.reading_times)]
    scan.repaired = {
        "usable": False,
        "problem": problem,
        "repair": "each scan at its own pose, in file order (reading line k at time "
        + ("k s)" if step == 1 else f"{step:g} k s)"),
        "scans": len(scan.pose_lines[pose_key]),
    }
    return scan.repaired


def _param_warnings(conflicts: dict[str, list[tuple[int, str]]], sensors) -> list[str]:
    """One line for each PARAM a sensor of the log is built from that the log gives again with
    another value (the last is used, as CARMEN's own tools do)."""
    used = {value.split()[1] for s in sensors for value in s.source.values() if value.startswith("PARAM ")}
    return [
        f"PARAM {name} is given {len(seen)} times with different values ("
        + ", ".join(f"{value} at line {n}" for n, value in seen)
        + "): the last is used"
        for name, seen in conflicts.items()
        if name in used
    ]


def _stamp_warning(stamps: dict) -> str:
    return f"time stamps unusable ({stamps['problem']}): each scan at its own pose, in file order"


def _kept_lines(kept: _Kept, line_times: np.ndarray, index: dict, lo: float, hi: float, drop: bool) -> list[int]:
    """The kept reading lines a chunk stream takes, in file order: of a selected line type, inside
    the window ``[lo, hi)``, and (``drop``) not behind the latest time of its line type."""
    keys = [READING_LINES[k] in index for k in range(len(READING_LINES))]
    latest = [-math.inf] * len(READING_LINES)
    out = []
    for k, (key, t) in enumerate(zip(kept.keys, line_times.tolist())):
        if not keys[key]:
            continue
        if drop:
            if t < latest[key]:
                continue
            latest[key] = t
        if lo <= t < hi:
            out.append(k)
    return out


def _kept_chunk(kept: _Kept, lines: list[int], line_times: np.ndarray, index: dict) -> Readings:
    """The readings of kept reading lines ``lines`` (in file order) as one chunk sorted by time:
    what :func:`_merge` makes of their lines one by one (the same values, in the same order)."""
    ends = np.frombuffer(kept.ends, dtype=np.int64)
    at = np.asarray(lines, dtype=np.int64)
    stop = ends[at]
    begin = np.where(at > 0, ends[np.maximum(at - 1, 0)], 0)
    sizes = stop - begin
    line = np.repeat(np.arange(len(at)), sizes)  # each reading's line, within ``lines``
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)
    beam = np.arange(len(line), dtype=np.int64) - first  # each reading's index within its line
    r = kept.take(np.repeat(begin, sizes) + beam)
    starts = np.frombuffer(kept.starts, dtype=np.float64)[at]
    steps = np.frombuffer(kept.steps, dtype=np.float64)[at]
    base = np.array([index[READING_LINES[k]] for k in np.frombuffer(kept.keys, dtype=np.int8)[at].tolist()], np.int32)
    laser = ~np.isnan(starts)  # a SONAR line: one sensor per range, each at bearing 0
    sensor = base[line] + np.where(laser[line], 0, beam).astype(np.int32)
    starts, steps = np.where(laser, starts, 0.0), np.where(laser, steps, 0.0)
    # a laser's bearings as _bearings computes them: start + k * step in float64, then _angle32
    bearing = _angle32(starts[line] + beam.astype(np.float64) * steps[line])
    keep = _drop_mask(r, {})
    time = np.repeat(line_times[at], sizes)
    r = Readings(time, sensor, r, bearing) if keep.all() else Readings(time[keep], sensor[keep], r[keep], bearing[keep])
    return _time_sorted(r)


def _time_sorted(r: Readings) -> Readings:
    """``r`` in time order (a stable sort: readings of one time keep their order); as it is where it
    is in order already (a log without clock jumps)."""
    t = r.time
    return r if bool(np.all(t[1:] >= t[:-1])) else r.take(np.argsort(t, kind="stable"))


def _merge(buf: list[tuple]) -> Readings:
    return _time_sorted(Readings(*(np.concatenate([b[i] for b in buf]) for i in range(4))))


register(ReaderPlugin("carmen", accepts, open_carmen, "CARMEN logs (FLASER, RLASER, ROBOTLASER1, SONAR, ODOM)"))

"""CSV logs: one header row, then poses and/or readings, one per row.

Columns (DESIGN.md §4): ``time`` (seconds) always; pose columns ``x, y, yaw``
(metres, radians, map frame) and/or reading columns ``sensor, range`` with an
optional ``bearing`` (radians from the sensor axis, for one beam of a
scanner or one point of a stereo camera) and ``sigma`` (metres, a point's own
position uncertainty).  A row may hold a pose, a reading or both; empty cells are absent
values.  Other columns are ignored.  Sensor geometry comes from the config.

The first pass reads the poses, the sensor names and validates every row (so bad input
fails before any map work), keeping the readings' columns as binary records (36 bytes a
reading): in memory up to :attr:`_Kept.BLOCK` readings, the rest spilled to a temporary file a
block at a time.  The chunks then come from those records, so the text is parsed once and
memory stays bounded by a block and the clock's jumps, not by the log's length.
A log on standard input (``-``) is first spooled to a temporary file (``max_stdin_bytes``).
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from array import array
from collections import Counter
from collections.abc import Iterator
from functools import partial

import numpy as np

from . import STDIN_NAME, ReaderPlugin, ReadOptions, _spool_stdin, angle_problem, csv_claims, register, stdin_budget
from .base import (
    JUMP_DROPPED,
    NOT_SELECTED,
    OUTSIDE_WINDOW,
    InputError,
    Log,
    PoseTrack,
    Readings,
    Sensor,
    after_jump,
    clock_jump_mode,
    coord_problem,
    sorted_chunks,
    time_problem,
    wrap_angle,
)

POSE_COLUMNS = ("x", "y", "yaw")
F32_MAX = float(np.finfo(np.float32).max)
READING_COLUMNS = ("sensor", "range")


def accepts(path: str, head: bytes) -> bool:
    """Standard input (``-``), or a CSV log (:func:`certgrid.readers.csv_claims`, which sniffing
    asks before importing this module)."""
    return path == "-" or csv_claims(path, head)


#: UTF-8, with or without the byte-order mark spreadsheets write first.
ENCODING = "utf-8-sig"


def _open_text(path: str, name: str):
    try:
        return open(path, newline="", encoding=ENCODING)
    except OSError as err:
        raise InputError(name, f"cannot read ({err.strerror})") from None


def _not_utf8(f, name: str) -> InputError:
    """The error for a file that is not UTF-8 text, naming its first undecodable line."""
    try:
        raw_file = f.buffer
        raw_file.seek(0)
        for n, raw in enumerate(raw_file, start=1):
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError as err:
                return InputError(
                    name, f"line {n}: not UTF-8 text (byte 0x{raw[err.start]:02x} at column {err.start + 1})"
                )
    except (AttributeError, OSError, ValueError):
        pass
    return InputError(name, "not UTF-8 text")


def _listed(cols: list[str], most: int = 10) -> str:
    """The first ``most`` column names, and how many more there are."""
    more = f", ... ({len(cols) - most} more)" if len(cols) > most else ""
    return (", ".join(cols[:most]) or "nothing") + more


class _Columns:
    def __init__(self, name: str, header: list[str]):
        cols = [c.strip() for c in header]
        if "time" not in cols:
            raise InputError(name, f"line 1: no 'time' column in the header (found: {_listed(cols)})")
        counts = Counter(cols)  # one pass: the header may hold many columns
        twice = sorted(c for c, k in counts.items() if k > 1 and c)
        if twice:
            raise InputError(name, f"line 1: column '{twice[0]}' appears more than once in the header")
        self.index = {c: i for i, c in enumerate(cols)}
        has_pose = [c in self.index for c in POSE_COLUMNS]
        has_reading = [c in self.index for c in READING_COLUMNS]
        if any(has_pose) and not all(has_pose):
            missing = [c for c, h in zip(POSE_COLUMNS, has_pose) if not h]
            raise InputError(name, f"line 1: pose column '{missing[0]}' missing (pose columns are x, y, yaw)")
        if any(has_reading) and not all(has_reading):
            missing = [c for c, h in zip(READING_COLUMNS, has_reading) if not h]
            raise InputError(name, f"line 1: reading column '{missing[0]}' missing (reading columns are sensor, range)")
        if not any(has_pose) and not any(has_reading):
            raise InputError(name, "line 1: no pose columns (x, y, yaw) and no reading columns (sensor, range)")
        self.pose = all(has_pose)
        self.reading = all(has_reading)


def _number(name: str, line: int, column: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(name, f"line {line}: column '{column}': {text!r} is not a number") from None


#: The longest line read (characters): a CSV row is some tens of bytes.
MAX_LINE = 1 << 20


def _bounded(f, name: str, most: int = MAX_LINE):
    """The lines of ``f``, each read with a length limit: a line longer than ``most`` characters
    is an :class:`InputError` naming it, found while reading (never held whole)."""
    for n, line in enumerate(iter(partial(f.readline, most + 1), ""), start=1):
        if len(line) > most and line[-1] not in "\r\n":
            raise InputError(name, f"line {n}: longer than {most >> 20} MB (the longest line read)")
        yield line


def _rows(f, name: str):
    """(line number, cells) for every data row."""
    reader = csv.reader(_bounded(f, name))
    try:
        header = next(reader)
    except StopIteration:
        raise InputError(name, "file is empty") from None
    except csv.Error as err:
        raise InputError(name, f"line 1: {err}") from None
    except UnicodeDecodeError:
        raise _not_utf8(f, name) from None
    cols = _Columns(name, header)
    try:
        for cells in reader:
            if cells and any(c.strip() for c in cells):
                yield cols, reader.line_num, cells
    except csv.Error as err:
        raise InputError(name, f"line {reader.line_num}: {err}") from None
    except UnicodeDecodeError:
        raise _not_utf8(f, name) from None


def _cell(cells, cols, column):
    i = cols.index.get(column)
    return cells[i].strip() if i is not None and i < len(cells) else ""


#: A kept reading's record: time, sensor (the first pass's index), range, bearing, sigma.
RECORD = np.dtype([("time", "<f8"), ("sensor", "<i4"), ("range", "<f8"), ("bearing", "<f8"), ("sigma", "<f8")])


#: Readings a piece of the time-sorted stream holds before it is cut into chunks.
SORT_PIECE = 4096


class _Kept:
    """The readings of the first pass as :data:`RECORD` records, in file order (values as a
    parse of their rows gives them: bearing 0 and sigma NaN where the cell is empty): the
    latest up to :attr:`BLOCK` in memory, every earlier block spilled to a temporary file."""

    BLOCK = 1 << 16  # readings (2.4 MB)

    def __init__(self):
        self._clear()
        self.spill = None  # a temporary file of whole blocks, made when the first one is full
        self.spilled = 0  # readings in it

    def add(self, t: float, sensor: int, r: float, b: float, sg: float) -> None:
        self.time.append(t)
        self.sensor.append(sensor)
        self.range.append(r)
        self.bearing.append(b)
        self.sigma.append(sg)
        if len(self.time) >= self.BLOCK:
            self._spill()

    def __len__(self) -> int:
        return self.spilled + len(self.time)

    def _records(self) -> np.ndarray:
        out = np.empty(len(self.time), RECORD)
        for name in RECORD.names:
            out[name] = np.frombuffer(getattr(self, name), dtype=RECORD[name])
        return out

    def _spill(self) -> None:
        if self.spill is None:
            self.spill = tempfile.TemporaryFile(prefix="certgrid-csv-")
        self.spill.seek(0, os.SEEK_END)
        self.spill.write(self._records().tobytes())
        self.spilled += len(self.time)
        self._clear()

    def _clear(self) -> None:
        self.time, self.sensor = array("d"), array("i")
        self.range, self.bearing, self.sigma = array("d"), array("d"), array("d")

    def blocks(self) -> Iterator[np.ndarray]:
        """The kept records in file order, a block at a time (again from the start at each call)."""
        if self.spill is not None:
            self.spill.seek(0)
            for _ in range(0, self.spilled, self.BLOCK):
                yield np.frombuffer(self.spill.read(self.BLOCK * RECORD.itemsize), dtype=RECORD)
        if len(self.time):
            yield self._records()

    def close(self) -> None:
        if self.spill is not None:
            self.spill.close()


class _Scan:
    """First pass: poses, sensor names (in order of appearance), validation.

    Each sensor's readings are counted, and those after a clock jump back
    (earlier than the sensor's latest reading before them).  The readings
    go to ``kept`` (a :class:`_Kept`; a new one if not given), which the
    caller closes; with ``window`` (start/end, counted from the first time,
    known at the end of the pass) they are counted from it afterwards.
    """

    def __init__(self, f, name: str, window: bool = False, kept: _Kept | None = None):
        pose_cols = tuple(array("d") for _ in range(4))  # time, x, y, yaw: 32 bytes a pose
        sensors, first_line = {}, {}
        n_readings, last_time, sorted_, first_time = 0, -math.inf, True, math.inf
        per_sensor: dict[str, int] = {}
        latest: dict[str, float] = {}  # each sensor's latest reading time so far
        back: dict[str, int] = {}  # readings after a clock jump back, per sensor
        kept = _Kept() if kept is None else kept  # every reading
        cols = None
        for cols, line, cells in _rows(f, name):
            t = _number(name, line, "time", _cell(cells, cols, "time"))
            if why := time_problem(t):
                raise InputError(name, f"line {line}: column 'time': {t} {why}")
            is_pose = cols.pose and all(_cell(cells, cols, c) for c in POSE_COLUMNS)
            is_reading = cols.reading and _cell(cells, cols, "sensor") != ""
            if cols.pose and not is_pose and any(_cell(cells, cols, c) for c in POSE_COLUMNS):
                raise InputError(name, f"line {line}: a pose needs all of x, y, yaw")
            if is_pose:
                p = [_number(name, line, c, _cell(cells, cols, c)) for c in POSE_COLUMNS]
                for c, v in zip(POSE_COLUMNS, p):
                    if not math.isfinite(v):
                        text = _cell(cells, cols, c)
                        raise InputError(name, f"line {line}: column '{c}': {text!r} is not a finite number")
                if why := angle_problem(p[2]):
                    raise InputError(name, f"line {line}: column 'yaw': {_cell(cells, cols, 'yaw')} {why}")
                for c, v in zip(POSE_COLUMNS[:2], p):
                    if why := coord_problem(v):
                        raise InputError(name, f"line {line}: column '{c}': {v} {why}")
                for col, v in zip(pose_cols, (t, *p)):
                    col.append(v)
            if is_reading:
                r = _cell(cells, cols, "range")
                if r == "":
                    raise InputError(name, f"line {line}: column 'range' is empty")
                r = _number(name, line, "range", r)
                if math.isnan(r) or r < 0:
                    raise InputError(name, f"line {line}: column 'range': {r} is not a valid range (NaN or negative)")
                b = _cell(cells, cols, "bearing")
                bv = _number(name, line, "bearing", b) if b else 0.0
                if b and (why := angle_problem(bv)):
                    raise InputError(name, f"line {line}: column 'bearing': {b} {why}")
                sg = _cell(cells, cols, "sigma")
                sv = _number(name, line, "sigma", sg) if sg else math.nan
                if sg and not 0 < sv <= F32_MAX:
                    raise InputError(name, f"line {line}: column 'sigma': {sg} is not a positive number")
                s = _cell(cells, cols, "sensor")
                if s not in sensors:
                    sensors[s] = len(sensors)
                    first_line[s] = line
                kept.add(t, sensors[s], r, bv, sv)
                n_readings += 1
                per_sensor[s] = per_sensor.get(s, 0) + 1
                if t < latest.get(s, -math.inf):
                    back[s] = back.get(s, 0) + 1
                else:
                    latest[s] = t
                first_time = min(first_time, t)
                sorted_ &= t >= last_time
                last_time = t
            if not is_pose and not is_reading:
                raise InputError(
                    name, f"line {line}: row holds neither a pose (x, y, yaw) nor a reading (sensor, range)"
                )
        if cols is None:
            raise InputError(name, "no data rows after the header")
        self.poses = pose_cols
        self.sensors = sensors
        self.first_line = first_line
        self.n_readings = n_readings
        self.per_sensor = per_sensor
        self.back = back
        self.window = window
        self.sorted = sorted_
        self.first_time = first_time
        self.kept = kept
        self.has_sigma = "sigma" in cols.index


def _pose_track(name: str, cols) -> PoseTrack:
    time = np.frombuffer(cols[0], dtype=np.float64)
    order = np.argsort(time, kind="stable")
    return PoseTrack(*(np.frombuffer(c, dtype=np.float64)[order] for c in cols))


def _select(name: str, scan: _Scan, topics) -> tuple[dict[str, int], dict]:
    """The sensors to read (``topics`` names sensors in a CSV log) by index, and what is left out."""
    if not topics:
        return scan.sensors, {}
    for t in topics:
        if t not in scan.sensors:
            raise InputError(
                name,
                f"topics: sensor {t} is not in the log (in a CSV log they name "
                f"sensors; sensors: {', '.join(scan.sensors) or 'none'})",
                params=("topics",),
            )
    index = {s: i for i, s in enumerate(s for s in scan.sensors if s in topics)}
    left = sum(n for s, n in scan.per_sensor.items() if s not in index)
    return index, ({NOT_SELECTED: left} if left else {})


def _counts(
    scan: _Scan, index: dict, t_first: float, options: ReadOptions, drop: bool, skipped: dict
) -> tuple[int, int]:
    """Readings the chunks will hold and readings after a clock jump back; the ones left out
    (outside start/end, or dropped after a jump) added to ``skipped``."""
    if not scan.window:
        kept = sum(scan.per_sensor[s] for s in index)
        jumped = sum(scan.back.get(s, 0) for s in index)
        if drop and jumped:
            skipped[JUMP_DROPPED] = jumped
            return kept - jumped, 0
        return kept, jumped
    latest = {scan.sensors[s]: -math.inf for s in index}  # each chosen sensor's latest time so far
    outside = jumped = kept = 0
    for block in scan.kept.blocks():  # the first pass's records, in file order
        times, ids = block["time"], block["sensor"]
        chosen = np.isin(ids, list(latest))
        rel = times - t_first
        window = np.ones(len(times), bool)
        if options.start is not None:
            window &= rel >= options.start
        if options.end is not None:
            window &= rel < options.end
        back = np.zeros(len(times), bool)
        for i, before in latest.items():
            mine = ids == i
            back[mine], latest[i] = after_jump(times[mine], before)
        outside += int((chosen & ~window).sum())
        jumped += int((chosen & window & back).sum())
        kept += int((chosen & window).sum())
    if outside:
        skipped[OUTSIDE_WINDOW] = outside
    if drop and jumped:
        skipped[JUMP_DROPPED] = jumped
        return kept - jumped, 0
    return kept, jumped


def _chunk_cuts(time: np.ndarray, chunk_size: int) -> list[int]:
    """Where the chunks of time-ordered readings start (and the last ends): a chunk ends at the
    first change of time once it holds ``chunk_size`` readings, never inside a scan."""
    cuts, n, size = [0], len(time), max(1, chunk_size)
    while n - cuts[-1] > size:
        cut = int(np.searchsorted(time, time[cuts[-1] + size - 1], side="right"))
        if cut >= n:
            break
        cuts.append(cut)
    return [*cuts, n] if n else []


def _kept_readings(scan: _Scan, index: dict, t_first: float, options: ReadOptions, drop: bool) -> Iterator[Readings]:
    """The first pass's readings the chunks hold, in file order, a block at a time: those of the
    selected sensors (``index``: first-pass sensor -> chunk sensor), with clock_jumps 'drop' not
    those earlier than their sensor's latest before, within start/end."""
    to_index = np.full(len(scan.sensors), -1, np.int32)
    for s, i in index.items():
        to_index[scan.sensors[s]] = i
    latest = {scan.sensors[s]: -math.inf for s in index}  # each sensor's latest time so far (drop)
    for block in scan.kept.blocks():
        time, sensor = block["time"], block["sensor"]
        keep = to_index[sensor] >= 0
        if drop:
            for s, before in latest.items():
                mine = np.flatnonzero(sensor == s)
                jumped, latest[s] = after_jump(time[mine], before)
                keep[mine[jumped]] = False
        if options.start is not None:
            keep &= ~(time - t_first < options.start)
        if options.end is not None:
            keep &= ~(time - t_first >= options.end)
        rows = block[keep]
        bearing = rows["bearing"]
        bearing = np.where(np.abs(bearing) > math.pi, wrap_angle(bearing), bearing)  # fits float32
        yield Readings.of(
            rows["time"],
            to_index[rows["sensor"]],
            rows["range"],
            bearing,
            sigma=rows["sigma"] if scan.has_sigma else None,
        )


def _kept_chunks(blocks: Iterator[Readings], chunk_size: int) -> Iterator[Readings]:
    """Time-ordered ``blocks`` re-cut into chunks as :func:`_chunk_cuts` cuts the whole stream: a
    chunk ends at the first change of time once it holds ``chunk_size`` readings."""
    pending: list[Readings] = []
    for block in blocks:
        if not len(block):
            continue
        pending.append(block)
        if sum(map(len, pending)) <= chunk_size:
            continue
        done = Readings.joined(pending)
        cuts = _chunk_cuts(done.time, chunk_size)
        yield from (done.take(slice(a, b)) for a, b in zip(cuts[:-2], cuts[1:-1]))
        pending = [done.take(slice(cuts[-2], None))]  # the last piece may grow by the next block
    if pending:
        rest = Readings.joined(pending)
        cuts = _chunk_cuts(rest.time, chunk_size)
        yield from (rest.take(slice(a, b)) for a, b in zip(cuts[:-1], cuts[1:]))


def open_csv(path: str, options: ReadOptions) -> Log:
    name = STDIN_NAME if path == "-" else path
    if options.pose_source:  # nothing to choose among: not silently ignored
        problem = (
            f"a CSV log's poses are its x, y, yaw columns: pose_source {options.pose_source!r} has none to choose from"
        )
        raise InputError(name, problem, params=("pose_source",))
    if path == "-":  # spooled once, within max_stdin_bytes
        path = _spool_stdin(stdin_budget(options.extra))
    f = _open_text(path, name)
    f.seek(0)
    kept = _Kept()
    try:
        scan = _Scan(f, name, window=options.start is not None or options.end is not None, kept=kept)
    except BaseException:  # bad input: the log and any spilled readings closed at once
        f.close()
        kept.close()
        raise
    poses = _pose_track(name, scan.poses)
    scan.poses = None  # the track holds them now
    index, skipped = _select(name, scan, options.topics)
    sensors = [Sensor(s, source={"name": f"line {scan.first_line[s]}"}) for s in index]
    chunk_size = options.chunk_size
    t_first = poses.time[0] if len(poses) else scan.first_time  # start/end count from here
    if options.start is not None or options.end is not None:  # the map covers the window, as for MCAP and bags
        poses = poses.window(
            -math.inf if options.start is None else t_first + options.start,
            math.inf if options.end is None else t_first + options.end,
        )
    drop = clock_jump_mode(options) == "drop"
    n_readings, reordered = _counts(scan, index, t_first, options, drop, skipped)
    f.close()  # parsed once: the chunks come from the first pass's records

    def in_order() -> Iterator[Readings]:
        return _kept_readings(scan, index, t_first, options, drop)

    def chunks():
        if scan.sorted:
            return _kept_chunks(in_order(), chunk_size)
        # a clock that jumps back, or sensors out of step: in time order, held only within the jumps' reach
        # (in small pieces: the stream is the same at any size, and only _kept_chunks holds a chunk)
        return _kept_chunks(sorted_chunks(in_order, SORT_PIECE), chunk_size)

    return Log(
        path=name,
        format="csv",
        sensors=sensors,
        poses=poses,
        chunks=chunks,
        reading_count=n_readings,
        pose_source="x, y, yaw columns" if len(poses) else None,
        skipped=skipped,
        reordered=reordered,
        topics=[
            {"topic": "sensor column", "type": "reading", "count": n_readings, "used_as": "readings"},
            {"topic": "x, y, yaw columns", "type": "pose", "count": len(poses), "used_as": "poses"},
        ],
    )


register(ReaderPlugin("csv", accepts, open_csv, "CSV: time, x, y, yaw and/or sensor, range[, bearing][, sigma]"))

"""Reader plugins: one module per log format, found by sniffing.

A plugin is a name, an ``accepts(path, head)`` sniff over the first bytes of
the file (``head`` is ``b""`` for a folder), an ``open(path, options)``
that returns a :class:`~certgrid.readers.base.Log`, and a ``priority``.
The built-in readers are known here by their signatures (:data:`BUILTINS`:
magic bytes, a ROS 2 bag folder, the text a CSV or CARMEN log starts with),
and a reader's module is imported only when its signature claims a file, so
a CARMEN build never imports the MCAP or bag libraries.  The module then
registers itself (:func:`register`), as Pillow's plugins do, and its own
``accepts`` has the last word.

Third-party packages add readers through the entry-point group
``certgrid.readers`` (docs/plugins.md), whose entries point at a
:class:`ReaderPlugin` (or a callable returning one), loaded the first time a
log is opened.  Readers are asked in order of ``priority``, highest first:
the built-ins have priority 0 and are asked before other readers of the same
priority, so a plugin with a positive priority is asked first and can claim a
file a built-in would read (or decline it, from its ``accepts``).  A plugin
that fails to load is one :class:`ReaderPluginWarning` naming it; the other
readers work on.

Standard input (``-``) is spooled to a temporary file, at most
``max_stdin_bytes`` (:data:`MAX_STDIN_BYTES`) of it, and sniffed like a file:
an MCAP, a ROS 1 bag or a gzip CARMEN log on standard input is read as what it
is; text no reader claims is read as CSV.
"""

from __future__ import annotations

import atexit
import dataclasses
import importlib
import math
import os
import stat
import sys
import tempfile
import warnings
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from .base import InputError, Log, ParamName

__all__ = [
    "ReaderPlugin",
    "ReaderPluginWarning",
    "ReadOptions",
    "BUILTINS",
    "register",
    "plugins",
    "sniff",
    "open_log",
    "not_regular",
    "angle_problem",
    "stdin_budget",
    "MAX_ANGLE",
    "MAX_STDIN_BYTES",
    "InputError",
    "Log",
]

HEAD_BYTES = 4096
#: Angles (radians) at or beyond this size are refused: float64 spacing there exceeds 1e-3 rad,
#: so wrapping them to [-pi, pi) would give an effectively random direction.
MAX_ANGLE = 2.0**43
#: The most bytes read from standard input by default (4 GiB); ``ReadOptions.extra["max_stdin_bytes"]``.
MAX_STDIN_BYTES = 4 << 30
#: What standard input is called in messages and in ``Log.path``.
STDIN_NAME = "<stdin>"


def angle_problem(value: float) -> str | None:
    """Why ``value`` is not a usable angle in radians (not finite, or too large to wrap), or None."""
    if not math.isfinite(value):
        return "is not finite"
    if abs(value) >= MAX_ANGLE:
        return f"is too large an angle (radians; at most {MAX_ANGLE:.3g}, where a float still resolves 1e-3 rad)"
    return None


@dataclass(frozen=True)
class ReadOptions:
    """What to read: topic selection, pose source and a time window.

    ``start`` and ``end`` are seconds from the start of the log: readings with
    ``start <= t < end`` are read, so consecutive windows split a log exactly.
    ``extra`` holds reader options: ``clock_jumps`` (``"sort"``, the default, or
    ``"drop"``: readings earlier than their sensor's latest before them in the
    log are sorted into time order, counted in ``Log.reordered``, or dropped,
    counted in ``Log.skipped``), ``max_chunk_bytes`` (MCAP and bags), ``max_stdin_bytes`` (standard input),
    ``scan_jobs`` (CARMEN: the processes its first pass may be made by; a build in parts sets it).
    """

    topics: tuple[str, ...] = ()
    pose_source: str | None = None
    start: float | None = None
    end: float | None = None
    chunk_size: int = 65536
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ReaderPlugin:
    """A log reader.

    Parameters
    ----------
    name : str
        Its name (``certgrid info`` says it); a later registration under a name replaces the reader.
    accepts : callable
        ``accepts(path, head) -> bool``: whether it reads ``path``, whose first 4,096 bytes are
        ``head`` (``b""`` for a folder).  It should look at bytes, not only at the name.
    open : callable
        ``open(path, options) -> Log``; bad input raises :class:`InputError`.
    description : str
        One line for ``certgrid info``.
    priority : int
        Readers are asked highest first; the built-ins have 0 and go before others of theirs.
    """

    name: str
    accepts: Callable[[str, bytes], bool]
    open: Callable[[str, ReadOptions], Log]
    description: str = ""
    priority: int = 0


class ReaderPluginWarning(UserWarning):
    """A reader plugin that could not be loaded or failed while sniffing (it is left out)."""


# ----------------------------------------------------------------------------
# The built-in readers' signatures: bytes and folders only, no reader module imported


#: First bytes of the binary formats certgrid reads or knows (MCAP, ROS 1 bag, gzip, SQLite).
MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
GZIP_MAGIC = b"\x1f\x8b"
BINARY_MAGIC = (b"\x89MCAP", b"#ROSBAG", GZIP_MAGIC, b"SQLite format 3\x00")
#: Keywords that mark a CARMEN log when sniffing (the line types it reads plus common others).
CARMEN_KEYWORDS = (
    "FLASER",
    "RLASER",
    "ROBOTLASER1",
    "SONAR",
    "ODOM",
    "PARAM",
    "TRUEPOS",
    "SYNC",
    "RAWLASER1",
    "RAWLASER2",
    "ROBOTLASER2",
    "GLOBALPOS",
    "NEFF",
)


def text_head(head: bytes) -> str:
    """The text the first bytes hold: as much as decompresses of a gzip head (a log corrupt
    further on is still recognised, and its reader names the bad line), bytes that are not
    ASCII replaced (garbage in a line is the reader's to report, not a reason to miss the log)."""
    if head.startswith(GZIP_MAGIC):
        d, text = zlib.decompressobj(zlib.MAX_WBITS | 16), []
        try:
            for i in range(0, len(head), 256):
                text.append(d.decompress(head[i : i + 256]))
        except zlib.error:
            pass
        head = b"".join(text)
    return head.decode("ascii", errors="replace")


def csv_claims(path: str, head: bytes) -> bool:
    """A CSV log: named ``.csv`` and not binary, or text whose first row has a ``time`` column."""
    if head.startswith(BINARY_MAGIC):
        return False
    if path.lower().endswith(".csv"):
        return True
    try:
        first = head.decode("utf-8-sig").splitlines()[0]
    except (UnicodeDecodeError, IndexError):
        return False
    return "time" in [c.strip() for c in first.split(",")]


def mcap_claims(path: str, head: bytes) -> bool:
    """An MCAP file, by its magic bytes."""
    return head.startswith(MCAP_MAGIC)


def bag_claims(path: str, head: bytes) -> bool:
    """A ROS 1 bag by its magic, or a ROS 2 bag folder (or a ``.db3`` file inside one)."""
    if head.startswith(ROS1_MAGIC):
        return True
    if os.path.isdir(path):
        return os.path.isfile(os.path.join(path, "metadata.yaml"))
    folder = os.path.dirname(os.path.abspath(path))
    return os.path.splitext(path)[1] == ".db3" and os.path.isfile(os.path.join(folder, "metadata.yaml"))


def carmen_claims(path: str, head: bytes) -> bool:
    """A CARMEN log (plain or gzip) by its content: a known keyword starts a line."""
    text = text_head(head)
    if not text:
        return False
    lines = text.splitlines()[:-1] or text.splitlines()  # the last line may be cut
    for line in lines[:50]:
        if line.startswith("# CARMEN") or line.startswith("# message formats defined"):
            return True
        tokens = line.split()
        if tokens and not line.startswith("#"):
            return tokens[0] in CARMEN_KEYWORDS and "," not in line
    return False


@dataclass(frozen=True)
class Builtin:
    """A built-in reader before its module is imported: ``claims`` is its signature (a
    necessary condition: the module's own ``accepts`` then decides)."""

    name: str
    module: str
    claims: Callable[[str, bytes], bool]
    priority: int = 0


#: The built-in readers, in the order they are asked.
BUILTINS = (
    Builtin("csv", "csvlog", csv_claims),
    Builtin("mcap", "mcaplog", mcap_claims),
    Builtin("rosbag", "rosbag", bag_claims),
    Builtin("carmen", "carmen", carmen_claims),
)
_BUILTIN_NAMES = {b.name for b in BUILTINS}
ENTRY_POINT_GROUP = "certgrid.readers"

_PLUGINS: dict[str, ReaderPlugin] = {}  # registered by users and entry points
_BUILT: dict[str, ReaderPlugin] = {}  # the built-ins, registered by their modules when imported
_entry_points_loaded = False


def register(plugin: ReaderPlugin) -> None:
    """Add a reader; a later registration under the same name replaces it (a built-in's too)."""
    builtin = next((b for b in BUILTINS if b.name == plugin.name), None)
    if builtin is not None and getattr(plugin.open, "__module__", None) == f"{__name__}.{builtin.module}":
        _BUILT[plugin.name] = plugin  # the built-in's own module registering it
    else:
        _PLUGINS[plugin.name] = plugin


def _builtin(b: Builtin) -> ReaderPlugin:
    """The plugin of built-in ``b``, its module imported (and so registered) the first time."""
    if b.name not in _BUILT:
        importlib.import_module(f"{__name__}.{b.module}")
    return _BUILT[b.name]


def _warn(message: str) -> None:
    """One :class:`ReaderPluginWarning` (the command line prints it as one line)."""
    warnings.warn(message, ReaderPluginWarning, stacklevel=3)


def _reason(err: BaseException) -> str:
    """``Type: first line of the message`` of a plugin's error."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


def _declared() -> bool:
    """Whether an installed distribution on ``sys.path`` may declare a reader: some
    ``*.dist-info`` or ``*.egg-info`` folder's ``entry_points.txt`` names the group.  Reading
    those few files is quicker than importing and asking :mod:`importlib.metadata`."""
    for entry in sys.path:
        try:
            folders = [e for e in os.scandir(entry or ".") if e.name.endswith((".dist-info", ".egg-info"))]
        except OSError:  # a zip archive (importlib.metadata looks inside), or no folder
            if os.path.isfile(entry):
                return True
            continue
        for folder in folders:
            try:
                with open(os.path.join(folder.path, "entry_points.txt"), encoding="utf-8", errors="replace") as f:
                    if ENTRY_POINT_GROUP in f.read():
                        return True
            except OSError:
                continue
    return False


def _load_entry_points() -> None:
    """Register the readers of the ``certgrid.readers`` entry points, once; one that fails to
    load is a :class:`ReaderPluginWarning` naming it, and is left out."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    if not _declared():
        return
    from importlib.metadata import entry_points  # some 40 ms, paid only where a plugin is installed

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            plugin = ep.load()
            plugin = plugin if isinstance(plugin, ReaderPlugin) else plugin()
            if not isinstance(plugin, ReaderPlugin):
                raise TypeError(f"gives a {type(plugin).__name__}, not a certgrid.readers.ReaderPlugin")
        except (Exception, SystemExit) as err:  # anything a third-party import can raise; never a traceback
            _warn(f"reader plugin {ep.name} ({ep.value}) not loaded: {_reason(err)}")
            continue
        register(plugin)


if hasattr(os, "register_at_fork"):  # worker processes inherit the plugins: one warning, not one a worker
    os.register_at_fork(before=_load_entry_points)


def _readers() -> list[ReaderPlugin | Builtin]:
    """Every reader in the order they are asked: by priority, highest first; within one, the
    built-ins first, then the others in the order they were registered."""
    _load_entry_points()
    builtins = [_PLUGINS.get(b.name) or _BUILT.get(b.name) or b for b in BUILTINS]
    others = [p for name, p in _PLUGINS.items() if name not in _BUILTIN_NAMES]
    return sorted(builtins + others, key=lambda r: -r.priority)


def plugins() -> dict[str, ReaderPlugin]:
    """The readers by name, in the order they are asked (every built-in module imported)."""
    return {r.name: _builtin(r) if isinstance(r, Builtin) else r for r in _readers()}


def _claim(reader: ReaderPlugin | Builtin, path: str, head: bytes) -> ReaderPlugin | None:
    """``reader`` if it accepts the file, else None; a third-party reader whose sniff raises
    is a warning and declines."""
    if isinstance(reader, Builtin):
        return _builtin(reader) if reader.claims(path, head) and _builtin(reader).accepts(path, head) else None
    try:
        return reader if reader.accepts(path, head) else None
    except Exception as err:
        if reader.name in _BUILTIN_NAMES:  # a built-in's own bug is not to be hidden
            raise
        _warn(f"reader plugin {reader.name} failed to sniff {path}: {_reason(err)}")
        return None


def not_regular(path: str, what: str = "file") -> str | None:
    """Why ``path`` cannot be read as a ``what`` (a FIFO, a device, a socket), or None.

    A FIFO cannot be read twice, a device may never end: both are refused in
    one line.  Folders (a ROS 2 bag) are the readers' to accept or refuse;
    standard input is ``-``.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    kind = (
        "a named pipe (FIFO)"
        if stat.S_ISFIFO(mode)
        else "a device"
        if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "not a regular file"
    )
    hint = " (give '-' to read standard input)" if what == "log file" else ""
    return f"{kind}, not a regular {what}{hint}"


def _head(path: str, name: str) -> bytes:
    """The first :data:`HEAD_BYTES` of a file (``b""`` for a folder); an empty file is an error."""
    if not os.path.isfile(path):
        return b""
    try:
        with open(path, "rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError as err:
        raise InputError(name, f"cannot read ({err.strerror})") from None
    if not head:
        raise InputError(name, "file is empty")
    return head


def sniff(path: str, options: ReadOptions | None = None) -> ReaderPlugin:
    """The reader that accepts ``path`` (``-``: standard input, spooled), or an :class:`InputError`."""
    if path == "-":
        spool = _spool_stdin(stdin_budget((options or ReadOptions()).extra))
        head = _head(spool, STDIN_NAME) if os.path.getsize(spool) else b""
        return _sniff(spool, head, STDIN_NAME)
    if not os.path.exists(path):
        raise InputError(path, "no such file or folder")
    if why := not_regular(path, "log file"):
        raise InputError(path, why)
    return _sniff(path, _head(path, path), path)


def _sniff(path: str, head: bytes, name: str) -> ReaderPlugin:
    readers = _readers()
    for reader in readers:
        if plugin := _claim(reader, path, head):
            return plugin
    if name == STDIN_NAME and not head.startswith(BINARY_MAGIC):  # '-' has always meant CSV
        return _builtin(BUILTINS[0])
    if head.startswith(GZIP_MAGIC) and not _gunzips(head):
        raise InputError(name, "corrupt or truncated gzip data (not one byte of it decompresses)")
    what = (
        "gzip-compressed, but not a log format certgrid reads"
        if head.startswith(GZIP_MAGIC)
        else "not a log format certgrid reads"
    )
    raise InputError(name, f"{what} (readers: {', '.join(r.name for r in readers)})")


def _gunzips(head: bytes) -> bool:
    """True if the first bytes of a gzip file decompress to some text."""
    d = zlib.decompressobj(zlib.MAX_WBITS | 16)
    try:
        return any(d.decompress(head[i : i + 256]) for i in range(0, len(head), 256))
    except zlib.error:
        return False


# ----------------------------------------------------------------------------
# Standard input


def stdin_budget(extra: dict) -> int:
    """``max_stdin_bytes`` from a reader's options (:attr:`ReadOptions.extra`): a positive whole
    number of bytes, :data:`MAX_STDIN_BYTES` if not given."""
    value = extra.get("max_stdin_bytes", MAX_STDIN_BYTES)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(ParamName("max_stdin_bytes"), f"must be a positive whole number of bytes, not {value!r}")
    return value


_spooled: tuple[object, str] | None = None  # (sys.stdin, the temporary file it was read into, once)
SPOOL_BLOCK = 1 << 20


def _too_much(budget: int) -> InputError:
    return InputError(
        STDIN_NAME,
        f"more than {budget:,} bytes on standard input, the most read (max_stdin_bytes raises it)",
        params=("max_stdin_bytes",),
    )


def _spool_stdin(budget: int) -> str:
    """The temporary file holding standard input, which is read once, at most ``budget`` bytes
    of it (more is an :class:`InputError` naming the limit, and nothing is kept)."""
    global _spooled
    if _spooled is None or _spooled[0] is not sys.stdin:  # an embedding program may swap stdin
        if _spooled is not None:
            _remove(_spooled[1])
        _spooled = None
        _spooled = (sys.stdin, _copy_stdin(budget))
    if os.path.getsize(_spooled[1]) > budget:
        raise _too_much(budget)
    return _spooled[1]


def _copy_stdin(budget: int) -> str:
    source = getattr(sys.stdin, "buffer", None) or sys.stdin  # a text-only stdin (an embedding program)
    fd, path = tempfile.mkstemp(prefix="certgrid-stdin-")
    atexit.register(_remove, path)
    total = 0
    with os.fdopen(fd, "wb") as out:
        while block := source.read(SPOOL_BLOCK):
            data = block.encode("utf-8") if isinstance(block, str) else block
            total += len(data)
            if total > budget:
                out.close()
                _remove(path)
                raise _too_much(budget)
            out.write(data)
    return path


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _as_stdin(err: InputError, spool: str) -> InputError:
    """``err`` saying ``<stdin>`` where it names the spooled copy."""
    if err.param is not None or (spool not in err.where and spool not in err.problem):
        return err
    where, problem = err.where.replace(spool, STDIN_NAME), err.problem.replace(spool, STDIN_NAME)
    return InputError(where, problem, params=err.params)


def _stdin_log(log: Log, spool: str) -> Log:
    """``log`` of the spooled standard input, named ``<stdin>``, its chunks' errors too."""

    def chunks() -> Iterator:
        try:
            yield from log.chunks()
        except InputError as err:
            raise _as_stdin(err, spool) from None

    reopen = None if log.reopen is None else (lambda options: _stdin_log(log.reopen(options), spool))
    return dataclasses.replace(log, path=STDIN_NAME, chunks=chunks, reopen=reopen)


def open_log(path: str, options: ReadOptions | None = None) -> Log:
    """Open ``path`` (``-``: standard input) with the reader that recognises it."""
    options = options or ReadOptions()
    plugin = sniff(path, options)
    if path != "-":
        return plugin.open(path, options)
    spool = _spool_stdin(stdin_budget(options.extra))
    try:
        return _stdin_log(plugin.open(spool, options), spool)
    except InputError as err:
        raise _as_stdin(err, spool) from None

"""ROS 1 ``.bag`` files and ROS 2 bag folders, through rosbags' ``AnyReader``.

A ROS 2 bag is a folder holding ``metadata.yaml`` and its storage files
(sqlite3 ``.db3`` or ``.mcap``); pass the folder (or one of its ``.db3``
files, which stands for the folder).  No ROS installation is needed: message
definitions come from the bag (ROS 1 connection headers, ROS 2 type
descriptions), falling back to rosbags' built-in ROS 2 Humble types for bags
that carry none.  Decoding and message semantics are shared with the MCAP
reader, see :mod:`certgrid.readers.roslog`; rosbags hands over one message
at a time, and :func:`~certgrid.readers.rossource.blocks_of` groups its stream
into the blocks the bulk decoders read.

Errors from rosbags (``AnyReaderError``, ``ReaderError``, corrupt or truncated
chunks, decompression errors) become one-line :class:`InputError` s naming the
bag.

Limits
------
A ROS 1 bag's chunk is decompressed only when it holds a message of a selected
topic (rosbags reads the chunks its index lists for the selected
connections).  A chunk read states its uncompressed size in its header
(``size``); a chunk stating more than ``max_chunk_bytes``
(:data:`~certgrid.readers.mcaplog.MAX_CHUNK_BYTES`, 1 GiB, by default; the
``max_chunk_bytes`` entry of :attr:`ReadOptions.extra`) is refused before it
is decompressed, and chunks are decompressed by streaming with a cap at their
stated size, so one that expands past it is corrupt and never held
(:func:`_capped`).  A ROS 2 bag's message over ``max_chunk_bytes`` is
refused, and a ROS 2 bag's MCAP storage files are refused, before rosbags
reads them, if a chunk states more.  A ROS 2 bag compressed message by message
(``compression_mode: message``, zstd) is read through its storage files and
each message decompressed here by streaming with a cap: one that states or
expands to more than ``max_chunk_bytes`` is refused (:func:`_inflate_message`).

Metadata versions
-----------------
rosbags reads ROS 2 bag metadata up to version :data:`KNOWN_VERSION`; a newer
bag (Jazzy's version 10, ...) whose storage files are plain ``.db3`` or
``.mcap`` files is read through them, as rosbags reads a storage file given
alone, with a warning in ``Log.warnings`` (:func:`storage_files`).
"""

from __future__ import annotations

import bz2
import importlib
import os
import re
import sqlite3
import struct
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import lz4.frame
import yaml
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.typesys import Stores, get_typestore

from . import ReaderPlugin, ReadOptions, register
from .base import InputError, Log
from .mcaplog import _MCAP_ERRORS, MAX_CHUNK_BYTES, _check_stated, _inflate, chunk_budget
from .roslog import build_log
from .rossource import Block, Topic, blocks_of
from .rostypes import normalize_type

__all__ = ["accepts", "open_bag", "BagSource"]

ROS1_MAGIC = b"#ROSBAG V2.0\n"
#: The newest ROS 2 bag metadata version rosbags reads; a newer bag is read through its storage files.
KNOWN_VERSION = 9
#: Storage plugins whose files rosbags reads on their own, by the files' suffix.
STORAGE_SUFFIXES = {"sqlite3": ".db3", "mcap": ".mcap"}
#: Bytes decompressed at a time from a compressed message.
_MESSAGE_PIECE = 1 << 24


def _optional_error(module: str, name: str) -> type:
    """An exception class of a library rosbags may use, or a stand-in that is never raised."""
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):  # pragma: no cover - not installed in this environment
        return AnyReaderError


#: Errors a broken bag can raise from rosbags or the libraries under it: bz2 raises OSError,
#: lz4 RuntimeError, sqlite3 its DatabaseError, rosbags' sqlite3 storage apsw.Error (a
#: malformed .db3 page), its zstd compression (compression.zstd on Python 3.14, else
#: backports.zstd) ZstdError, and rosbags' ROS 1 reader an AssertionError when a chunk's
#: index and its messages disagree.
_BAG_ERRORS = (
    AnyReaderError,
    Reader1Error,
    Reader2Error,
    sqlite3.DatabaseError,
    struct.error,
    EOFError,
    ValueError,
    KeyError,
    IndexError,
    OSError,
    RuntimeError,
    UnicodeDecodeError,
    AssertionError,
    OverflowError,
    MemoryError,
    _optional_error("zstandard", "ZstdError"),
    _optional_error("apsw", "Error"),
    _optional_error("compression.zstd", "ZstdError"),
    _optional_error("backports.zstd", "ZstdError"),
    zstandard.ZstdError,
)


def _bag_folder(path: str) -> str | None:
    """The ROS 2 bag folder ``path`` stands for, or None."""
    p = Path(path)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        return str(p)
    if p.is_file() and p.suffix == ".db3" and (p.parent / "metadata.yaml").is_file():
        return str(p.parent)
    return None


def accepts(path: str, head: bytes) -> bool:
    """A ROS 1 bag by its magic, or a ROS 2 bag folder (or ``.db3`` inside one)."""
    if path == "-":
        return False
    if head.startswith(ROS1_MAGIC):
        return True
    return _bag_folder(path) is not None


def _message(err: BaseException) -> str:
    if isinstance(err, AssertionError) and not err.args:
        return "a chunk's index does not match its messages"
    if isinstance(err, MemoryError):
        return "a record claims more bytes than memory holds: a corrupt length field"
    text = " ".join(str(a) for a in err.args) if err.args else type(err).__name__
    if text.startswith("Bag is not indexed"):
        return "never finalised: the bag has no index, as a recording cut off; rosbag reindex writes one"
    text = re.sub(r"""\((['"])(.*?)\1,?\)""", r"\2", text)  # rosbags quotes its causes as tuples: ('why',)
    return text.splitlines()[0] if text.strip() else type(err).__name__


class BagSource:
    """A bag as a :class:`~certgrid.readers.rossource.Source`."""

    def __init__(self, path: str, max_chunk_bytes: int = MAX_CHUNK_BYTES):
        self.path = path
        self.max_chunk_bytes = int(max_chunk_bytes)
        folder = _bag_folder(path)
        self.is2 = folder is not None
        self._target = folder or path
        self.metadata: dict = {}
        self.warnings: list[str] = []
        self._files: list[Path] | None = None  # the storage files, when they are read on their own
        self._per_message = False
        if folder is not None:
            _check_storage_paths(path, Path(folder))
            _check_mcap_storage(Path(folder), self.max_chunk_bytes)
            self.metadata = bag_metadata(Path(folder))
            self._files, self.warnings = storage_files(Path(folder), self.metadata)
            self._per_message = self._files is not None and _per_message(self.metadata)
        self.topics: list[Topic] = []
        self.duration: float | None = None
        with self._open() as reader:
            self.duration = reader.duration / 1e9 if reader.message_count else 0.0
            self.topics = self._topics(reader)

    @contextmanager
    def _open(self) -> Iterator[AnyReader]:
        with _as_bag_path(self._target, self.is2) as target:
            try:
                targets = self._files or [target]
                reader = AnyReader(targets, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
                reader.open()
            except FileNotFoundError as err:
                raise InputError(self.path, f"cannot read ({err})") from None
            except _BAG_ERRORS as err:
                raise InputError(self.path, f"not a readable bag ({_message(err)})") from None
            try:
                if not self.is2:
                    try:
                        for bag in reader.readers:
                            _cap_chunks(bag, self.path, self.max_chunk_bytes)
                    except _BAG_ERRORS as err:
                        raise InputError(self.path, f"not a readable bag ({_message(err)})") from None
                yield reader
            finally:
                try:
                    reader.close()
                except _BAG_ERRORS:
                    pass

    def _topics(self, reader: AnyReader) -> list[Topic]:
        encoding = "cdr" if reader.is2 else "ros1"
        topics: dict[str, Topic] = {}
        for c in reader.connections:
            known = topics.get(c.topic)
            if known is not None:
                known.count = (known.count or 0) + c.msgcount
                continue
            msgtype = normalize_type(c.msgtype)
            problem = None
            if msgtype not in reader.typestore.fielddefs:
                problem = f"no definition of {c.msgtype} in the bag"
            topics[c.topic] = Topic(c.topic, msgtype, encoding, c.msgcount, reader.typestore, problem)
        return list(topics.values())

    def blocks(self, topics: list[Topic]) -> Iterator[list[Block]]:
        """rosbags reads message by message: its stream grouped into blocks."""
        return blocks_of(self.messages(topics))

    def messages(self, topics: list[Topic]) -> Iterator[tuple[Topic, int, bytes]]:
        wanted = {t.name: t for t in topics}
        with self._open() as reader:
            connections = [c for c in reader.connections if c.topic in wanted]
            if not connections:
                return
            try:
                for c, t_ns, raw in reader.messages(connections=connections):
                    if len(raw) > self.max_chunk_bytes:
                        raise InputError(
                            self.path,
                            f"a message of topic {c.topic} holds {len(raw)} bytes, over the limit of "
                            f"{self.max_chunk_bytes} bytes a message may hold (max_chunk_bytes raises it)",
                            params=("max_chunk_bytes",),
                        )
                    if self._per_message:
                        raw = _inflate_message(raw, self.max_chunk_bytes, f"{self.path}: topic {c.topic}")
                    yield wanted[c.topic], t_ns, raw
            except _BAG_ERRORS as err:
                raise InputError(self.path, f"corrupt bag data ({_message(err)})") from None


def bag_metadata(folder: Path) -> dict:
    """A ROS 2 bag's ``rosbag2_bagfile_information`` (metadata.yaml), or ``{}`` if it does not
    parse (rosbags then says why)."""
    try:
        with open(folder / "metadata.yaml", "rb") as f:
            info = yaml.safe_load(f)["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return {}
    return info if isinstance(info, dict) else {}


def _per_message(meta: dict) -> bool:
    """Whether the bag's messages are compressed one by one (``compression_mode: message``)."""
    return str(meta.get("compression_mode") or "").lower() == "message"


def storage_files(folder: Path, meta: dict) -> tuple[list[Path] | None, list[str]]:
    """The storage files to read on their own, and the warnings that says, or ``(None, [])``
    when rosbags reads the bag folder itself.

    A bag is read through its storage files when its metadata version is newer than
    :data:`KNOWN_VERSION`, or when its messages are compressed one by one (so that each is
    decompressed with a cap, :func:`_inflate_message`); only if they are plain files of a
    storage plugin rosbags reads (``.db3``, ``.mcap``; not a file compressed whole), all there.
    """
    version = meta.get("version")
    newer = isinstance(version, int) and not isinstance(version, bool) and version > KNOWN_VERSION
    if not (newer or _per_message(meta)):
        return None, []
    suffix = STORAGE_SUFFIXES.get(meta.get("storage_identifier"))
    names = meta.get("relative_file_paths")
    if suffix is None or not isinstance(names, list) or not names:
        return None, []
    files = [folder / Path(str(n)).name for n in names]
    if any(f.suffix != suffix or not f.is_file() for f in files):
        return None, []
    if not newer:
        return files, []
    said = ", ".join(f.name for f in files)
    return files, [
        f"ROS 2 bag metadata version {version} is newer than the reader knows ({KNOWN_VERSION}): "
        f"read through its storage files ({said})"
    ]


def _inflate_message(data: bytes, budget: int, where: str) -> bytes:
    """A zstd-compressed message, decompressed by streaming, at most ``budget`` bytes: an
    :class:`InputError` naming the limit if its frame states more or it expands further.

    Pieces are kept up to :data:`_MESSAGE_PIECE` bytes; a message that expands further is
    first measured (nothing kept) and decompressed again only if it fits, so a bomb costs a
    piece of memory, not the budget."""
    limit = f"over the limit of {budget} bytes a message may hold (max_chunk_bytes raises it)"
    stated = zstandard.frame_content_size(data)
    if stated > budget:
        raise InputError(where, f"a message states {stated} bytes uncompressed, {limit}", params=("max_chunk_bytes",))
    pieces, total = _expand(data, budget, keep=_MESSAGE_PIECE)
    if total > budget:
        raise InputError(
            where,
            f"a message expands past the limit of {budget} bytes a message may hold (max_chunk_bytes raises it)",
            params=("max_chunk_bytes",),
        )
    if pieces is None:  # larger than a piece, within the budget: now kept whole
        pieces, total = _expand(data, budget, keep=budget)
    return b"".join(pieces)


def _expand(data: bytes, budget: int, keep: int) -> tuple[list[bytes] | None, int]:
    """The pieces of a zstd stream (None once past ``keep`` bytes: only counted) and its size,
    read until it ends or passes ``budget``."""
    pieces: list[bytes] | None = []
    total = 0
    with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as reader:
        while total <= budget and (piece := reader.read(min(_MESSAGE_PIECE, budget + 1 - total))):
            total += len(piece)
            if pieces is not None and total <= keep:
                pieces.append(piece)
            else:
                pieces = None
    return pieces, total


#: The longest ROS 1 record header read here (a chunk header is about 40 bytes).
_HEADER_LIMIT = 1 << 20


def header_fields(header: bytes) -> dict[bytes, bytes]:
    """A ROS 1 record header's ``name=value`` fields (each a u32 length, then the bytes)."""
    fields, at = {}, 0
    while at + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, at)
        name, _, value = header[at + 4 : at + 4 + n].partition(b"=")
        fields[name] = value
        at += 4 + n
    return fields


def _chunk_head(f, pos: int) -> tuple[str, int]:
    """The compression and stated uncompressed size of the ROS 1 chunk record at ``pos``
    (bag format 2.0: header length u32, then fields of u32 length and ``name=value``)."""
    f.seek(pos)
    (length,) = struct.unpack("<I", f.read(4))
    if length > _HEADER_LIMIT:
        raise ValueError(f"the chunk header at byte {pos} claims {length} bytes")
    fields = header_fields(f.read(length))
    size = fields.get(b"size", b"")
    if len(size) != 4:
        raise ValueError(f"the chunk header at byte {pos} has no size")
    return fields.get(b"compression", b"none").decode("ascii", "replace"), struct.unpack("<I", size)[0]


def _cap_chunks(bag, path: str, budget: int) -> None:
    """Have the opened rosbags ROS 1 reader ``bag`` decompress each chunk with a cap
    (:func:`_capped`): its own decompressors (a chunk's, in ``bag.chunks``) expand without one.
    Only chunks read are checked: those holding messages of the selected connections."""
    with open(bag.path, "rb") as f:
        for pos, chunk in list(bag.chunks.items()):
            compression, stated = _chunk_head(f, pos)
            bag.chunks[pos] = chunk._replace(decompressor=_capped(path, pos, compression, stated, budget))


def _capped(path: str, pos: int, compression: str, stated: int, budget: int) -> Callable[[bytes], bytes]:
    """A decompressor for the chunk at byte ``pos`` that states ``stated`` bytes: refuses the
    chunk (:class:`InputError`) if that is over ``budget``, and never expands past it."""
    makers = {"bz2": bz2.BZ2Decompressor, "lz4": lz4.frame.LZ4FrameDecompressor}

    def decompress(data: bytes) -> bytes:
        if stated > budget:
            raise InputError(
                path,
                f"the bag chunk at byte {pos} states {stated} bytes uncompressed, over the limit "
                f"of {budget} bytes a chunk may hold (max_chunk_bytes raises it)",
                params=("max_chunk_bytes",),
            )
        if compression == "none":
            return data
        return _inflate_capped(makers[compression], data, stated)

    return decompress


def _inflate_capped(make, data: bytes, stated: int) -> bytes:
    """``data`` decompressed by streaming decompressors ``make()`` (one a stream, for files of
    several), at most ``stated`` bytes: ``ValueError`` if it expands further."""
    pieces, total, d = [], 0, make()
    while True:
        piece = d.decompress(data, max_length=stated + 1 - total)
        data = b""
        if piece:
            pieces.append(piece)
            total += len(piece)
        if total > stated:
            raise ValueError(f"a chunk expands past the {stated} bytes it states")
        if d.eof:
            data = d.unused_data
            if not data:
                break
            d = make()
        elif d.needs_input:
            raise EOFError("a chunk's compressed data ends before its end marker")
    return pieces[0] if len(pieces) == 1 else b"".join(pieces)


def _check_mcap_storage(folder: Path, budget: int) -> None:
    """Refuse a ROS 2 bag whose MCAP storage files hold a chunk stating more than ``budget``
    uncompressed bytes (from the files' chunk indexes), or expanding past what it states: rosbags
    decompresses without a cap, so each chunk is first streamed through certgrid's capped
    decompression once, nothing kept (one more decompression pass of the bag)."""
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".mcap"):
            continue
        path = str(folder / name)
        try:
            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
                for index in summary.chunk_indexes if summary is not None else ():
                    _check_stated(path, index.uncompressed_size, index.chunk_start_offset, budget)
                    f.seek(index.chunk_start_offset + 1 + 8)  # past the record's opcode and length
                    try:
                        _inflate(Chunk.read(ReadDataStream(f)), path, budget, keep=False)
                    except ValueError as err:  # expands past (or short of) what it states
                        raise InputError(
                            path, f"corrupt MCAP chunk at byte {index.chunk_start_offset} ({err})"
                        ) from None
        except _MCAP_ERRORS:
            continue  # rosbags reports what it cannot read


def _check_storage_paths(path: str, folder: Path) -> None:
    """Refuse a ROS 2 bag whose metadata.yaml names storage files outside the bag's folder.

    rosbags opens the ``relative_file_paths`` the metadata lists; a path there is the
    file's to choose, so, as for a map_server YAML's image, it must stay in the folder.
    Metadata that does not parse is left for rosbags to report.
    """
    try:
        with open(folder / "metadata.yaml", "rb") as f:
            doc = yaml.safe_load(f)
        paths = doc["rosbag2_bagfile_information"]["relative_file_paths"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return
    if not isinstance(paths, list):
        return
    root = os.path.realpath(folder)
    for name in paths:
        if not isinstance(name, str):
            raise InputError(path, f"metadata.yaml: storage file {name!r} is not a file name")
        target = os.path.realpath(os.path.join(root, name))
        if os.path.isabs(name) or os.path.commonpath([root, target]) != root:
            raise InputError(path, f"metadata.yaml: storage file {name!r} is outside the bag's folder")


@contextmanager
def _as_bag_path(target: str, is2: bool) -> Iterator[Path]:
    """``target`` as a path AnyReader reads: a ROS 1 bag must end in ``.bag``."""
    path = Path(target)
    if is2 or path.suffix == ".bag":
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="certgrid-bag-") as tmp:
        link = Path(tmp) / "log.bag"
        os.symlink(path.resolve(), link)
        yield link


def open_bag(path: str, options: ReadOptions) -> Log:
    """Open a ROS 1 bag or a ROS 2 bag folder."""
    source = BagSource(path, chunk_budget(options.extra))
    log = build_log(source, options, fmt="ros2 bag" if source.is2 else "ros1 bag")
    if source.warnings:
        log.warnings = [*source.warnings, *log.warnings]
    return log


register(ReaderPlugin("rosbag", accepts, open_bag, "ROS 1 .bag files and ROS 2 bag folders (sqlite3, mcap)"))

"""Standalone MCAP files (``.mcap``), read with the ``mcap`` library.

Chunked or unchunked, uncompressed, zstd or lz4.  A file with a summary
section is read through its chunk indexes in log-time order; a file without
one (a recording that was not finalised with a summary) is read by streaming
its records, with memory bounded by one chunk.  Messages are read in file
order (log-time order in practice; readings are sorted by time within each
chunk), one chunk in memory at a time, and merged by log time through the
chunk index only when chunks overlap in time.

The messages of each chunk are handed on as blocks, one per topic
(:class:`~certgrid.readers.rossource.Block`), over the decompressed chunk; no
message is copied or looked at one by one.  Where each message record starts
comes from the chunk's message index records, read as numpy arrays and
checked against the chunk in bulk: a message record at every listed offset,
and no message among the few records between them (schemas, channels), which
are walked (:func:`_listed_spans`).  A chunk without message indexes, or whose
indexes disagree with it, is walked whole: one tight Python loop over the
record lengths (:func:`_record_spans`, ~0.2 us a record).  Then numpy gathers
every message's channel id and log time (:func:`_chunk_blocks`).  Messages
outside chunks (an unchunked file) and mcap's log-time merge of overlapping
chunks come one by one and are grouped into blocks
(:func:`~certgrid.readers.rossource.blocks_of`).

ROS 2 channels (schema encoding ``ros2msg`` or ``ros2idl``, message encoding
``cdr``) and ROS 1 channels (``ros1msg`` / ``ros1``) are read; the schema in
the file defines the type (parsed by rosbags' typesys), so no ROS install is
needed.  Range, LaserScan and pose messages are decoded in bulk with numpy
(:mod:`certgrid.readers.rosbulk`), other types by rosbags' deserializers;
how messages become sensors, poses and readings:
:mod:`certgrid.readers.roslog`.  Foxglove channels (``foxglove.LaserScan``,
``PointCloud``, ``FrameTransform(s)``, ``PoseInFrame(s)``, ``Odometry``, in
protobuf or JSON) are read as their ROS counterparts
(:mod:`certgrid.readers.foxglove`), listed under their Foxglove names.
Channels of other encodings are listed and skipped.

Truncated or corrupt files are an :class:`InputError` naming the file.

Limits
------
A chunk states its uncompressed size in its record; a chunk that states more
than ``max_chunk_bytes`` (:data:`MAX_CHUNK_BYTES`, 1 GiB, by default; the
``max_chunk_bytes`` entry of :attr:`ReadOptions.extra`) is refused before it
is decompressed, and a chunk is decompressed by streaming into a buffer of
its stated size, so one that expands past it is refused as corrupt
(:func:`_inflate`) without ever holding more.  A chunk read costs its
uncompressed size once (zstd is decompressed straight into the buffer the
decoders read; lz4 in pieces of :data:`_PIECE` bytes).
"""

from __future__ import annotations

import os
import struct
import zlib
from array import array
from collections.abc import Iterator
from contextlib import contextmanager
from io import BytesIO

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from . import ReaderPlugin, ReadOptions, register
from .base import InputError, Log, ParamName
from .foxglove import FoxgloveTopic, foxglove_topic, is_foxglove
from .roslog import build_log
from .rospacked import PAD, Packed, gather
from .rossource import Block, Topic, blocks_of, messages_of, topic_where
from .rostypes import normalize_type, ns_to_seconds, type_name

__all__ = ["MAGIC", "MAX_CHUNK_BYTES", "chunk_budget", "accepts", "open_mcap", "McapSource", "typestore_for_schema"]

MAGIC = b"\x89MCAP0\r\n"
ENCODINGS = {"cdr": "cdr", "ros1": "ros1"}
SCHEMA_ENCODINGS = {"cdr": ("ros2msg", "ros2idl"), "ros1": ("ros1msg",)}
#: The largest uncompressed chunk read by default (bytes); ``ReadOptions.extra["max_chunk_bytes"]``.
#: Recorders write chunks of about 1 MiB (the mcap writers' and rosbag's defaults: 768 KiB to 1 MiB).
MAX_CHUNK_BYTES = 1 << 30
_ZstdError = zstandard.ZstdError


def chunk_budget(extra: dict) -> int:
    """``max_chunk_bytes`` from a reader's options (:attr:`ReadOptions.extra`): a positive whole
    number of bytes, :data:`MAX_CHUNK_BYTES` if not given."""
    value = extra.get("max_chunk_bytes", MAX_CHUNK_BYTES)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(ParamName("max_chunk_bytes"), f"must be a positive whole number of bytes, not {value!r}")
    return int(value)


#: What mcap and the decompressors raise on a broken file (lz4: RuntimeError; a record length
#: beyond any file: OverflowError from the read it asks for).
_MCAP_ERRORS = (
    McapError,
    _ZstdError,
    struct.error,
    EOFError,
    ValueError,
    KeyError,
    IndexError,
    RuntimeError,
    OSError,
    UnicodeDecodeError,
    OverflowError,
    AssertionError,
    MemoryError,
)


def accepts(path: str, head: bytes) -> bool:
    """An MCAP file, by its magic bytes."""
    return head.startswith(MAGIC)


def _message(err: BaseException) -> str:
    if isinstance(err, MemoryError):
        return "a record claims more bytes than memory holds: a corrupt length field"
    if isinstance(err, EndOfFile):
        return "a record runs past the end of the file"
    text = str(err).strip() or type(err).__name__
    return text.splitlines()[0]


def typestore_for_schema(schema: Schema):
    """A rosbags typestore knowing ``schema``'s type, from the schema's own text.

    Returns
    -------
    (typestore, None) or (None, problem)
    """
    try:
        text = schema.data.decode("utf-8")
        if schema.encoding in ("ros2msg", "ros1msg"):
            types = get_types_from_msg(text, schema.name)
        elif schema.encoding == "ros2idl":
            types = {}
            sep = "=" * 80 + "\n"
            parts = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
            for part in parts:
                types.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
        else:
            return None, f"schema encoding {schema.encoding!r} is not read"
        store = get_typestore(Stores.EMPTY)
        store.register(types)
    except (TypesysError, UnicodeDecodeError, ValueError, KeyError, IndexError) as err:
        return None, f"cannot parse the {schema.encoding} schema of {schema.name} ({_message(err)})"
    missing = _undefined(store, normalize_type(schema.name))
    if missing:
        return None, (
            f"cannot parse the {schema.encoding} schema of {schema.name} "
            f"(it uses type {missing} and does not define it)"
        )
    return store, None


def _undefined(store, name: str) -> str | None:
    """The first type that ``name``'s definition in ``store`` uses and nobody defines, or None."""
    seen, todo = set(), [name]
    while todo:
        typename = todo.pop()
        if typename in seen:
            continue
        seen.add(typename)
        if typename not in store.fielddefs:
            return typename
        for _field, (node, desc) in store.fielddefs[typename][1]:
            while getattr(node, "name", "") in ("ARRAY", "SEQUENCE"):  # desc: ((node, desc), length)
                node, desc = desc[0]
            if getattr(node, "name", "") == "NAME":
                todo.append(desc)
    return None


class McapSource:
    """An MCAP file as a :class:`~certgrid.readers.rossource.Source`."""

    def __init__(self, path: str, max_chunk_bytes: int = MAX_CHUNK_BYTES):
        self.path = path
        self.max_chunk_bytes = int(max_chunk_bytes)
        self.has_summary = False
        self.unfinished: tuple[int, bytes] | None = None  # see _unfinished
        self.overlapping = False
        schemas, self.channels, counts = self._catalogue()
        self.topics = self._topics(schemas, self.channels, counts)

    def _open(self):
        try:
            return open(self.path, "rb")
        except OSError as err:
            raise InputError(self.path, f"cannot read ({err.strerror})") from None

    def _catalogue(self):
        """Schemas, channels and per-channel message counts (None if unknown)."""
        with self._open() as f:
            self.unfinished = _unfinished(f, self.path)
            if self.unfinished is not None:
                return self._stream_catalogue(f)
            try:
                reader = make_reader(f, validate_crcs=True)
                summary = reader.get_summary()
            except _MCAP_ERRORS as err:
                raise InputError(self.path, f"truncated or corrupt MCAP ({_message(err)})") from None
            if summary is not None:
                self.has_summary = True
                for index in summary.chunk_indexes:
                    _check_stated(self.path, index.uncompressed_size, index.chunk_start_offset, self.max_chunk_bytes)
                self.overlapping = _chunks_overlap(summary.chunk_indexes)
                stats = summary.statistics
                counts = dict(stats.channel_message_counts) if stats else None
                return summary.schemas, summary.channels, counts
            return self._stream_catalogue(f)

    def _stream_catalogue(self, f):
        """Without a summary: one streaming pass over the records."""
        schemas, channels, counts = {}, {}, {}
        try:
            for record in StreamReader(self._stream(f), emit_chunks=True, validate_crcs=True).records:
                if isinstance(record, Chunk):
                    _chunk_catalogue(self._inflate(record), schemas, channels, counts)
                elif isinstance(record, Message):
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
        except _MCAP_ERRORS as err:
            raise InputError(self.path, f"truncated or corrupt MCAP ({_message(err)})") from None
        return schemas, channels, counts

    def _stream(self, f):
        """``f`` from its start, for mcap's stream reader; an unfinished file up to its last record."""
        f.seek(0)
        return f if self.unfinished is None else _Finished(f, *self.unfinished)

    def _topics(self, schemas: dict, channels: dict, counts: dict | None) -> list[Topic]:
        topics: dict[str, Topic] = {}
        stores: dict[int, tuple] = {}
        parsers: dict[int, tuple] = {}  # Foxglove schemas
        for cid, channel in sorted(channels.items()):
            count = None if counts is None else counts.get(cid, 0)
            known = topics.get(channel.topic)
            if known is not None:
                if known.count is not None and count is not None:
                    known.count += count
                continue
            schema = schemas.get(channel.schema_id)
            if is_foxglove(channel.message_encoding, schema):
                topics[channel.topic] = foxglove_topic(channel.topic, channel.message_encoding, schema, count, parsers)
                continue
            encoding = ENCODINGS.get(channel.message_encoding, channel.message_encoding)
            msgtype = normalize_type(schema.name) if schema is not None else "(no schema)"
            store, problem = None, None
            if channel.message_encoding not in ENCODINGS:
                problem = f"message encoding {channel.message_encoding!r} is not read"
            elif schema is None:
                problem = "channel has no schema"
            elif schema.encoding not in SCHEMA_ENCODINGS[encoding]:
                problem = f"schema encoding {schema.encoding!r} does not match message encoding {encoding!r}"
            else:
                if schema.id not in stores:
                    stores[schema.id] = typestore_for_schema(schema)
                store, problem = stores[schema.id]
            topics[channel.topic] = Topic(channel.topic, msgtype, encoding, count, store, problem)
        return list(topics.values())

    def blocks_near(self, topics: list[Topic], lo: float, hi: float) -> Iterator[list[Block]]:
        """:meth:`blocks`, but of the chunks whose messages' log times (the chunk index's
        ``message_start_time`` / ``message_end_time``, s) reach into [lo, hi); every chunk where
        the file has no chunk index or its chunks overlap in time."""
        return self.blocks(topics, near=(lo, hi))

    def blocks(self, topics: list[Topic], near: tuple[float, float] | None = None) -> Iterator[list[Block]]:
        wanted = {t.name: t for t in topics}
        by_channel = {cid: wanted[c.topic] for cid, c in self.channels.items() if c.topic in wanted}
        with self._open() as f:
            try:
                reader = make_reader(f, validate_crcs=True)
                summary = reader.get_summary() if self.has_summary else None
                if summary is not None and summary.chunk_indexes and self.overlapping:
                    # mcap's log-time merge (a heap, ~4x slower, holding the chunks that overlap);
                    # mcap decompresses without a cap, so each chunk is first checked to expand
                    # to no more than it states (streaming, nothing kept).
                    for index in _wanted_indexes(summary, by_channel):
                        f.seek(index.chunk_start_offset + 1 + 8)
                        self._inflate(Chunk.read(ReadDataStream(f)), keep=False)
                    yield from blocks_of(
                        (wanted[c.topic], m.log_time, m.data)
                        for _s, c, m in reader.iter_messages(topics=list(wanted), log_time_order=True)
                    )
                elif summary is not None and summary.chunk_indexes:
                    yield from _indexed_blocks(f, summary, by_channel, self._inflate, near)
                else:
                    # No summary or no chunk index: stream the records, never in log-time order
                    # (which would load the whole file).
                    yield from blocks_of(_streamed(self._stream(f), by_channel, self._inflate))
            except _MCAP_ERRORS as err:
                raise InputError(self.path, f"truncated or corrupt MCAP ({_message(err)})") from None

    def _inflate(self, chunk: Chunk, keep: bool = True) -> tuple[np.ndarray, int]:
        """The chunk decompressed within this file's budget (:func:`_inflate`)."""
        return _inflate(chunk, self.path, self.max_chunk_bytes, keep)

    def messages(self, topics: list[Topic]) -> Iterator[tuple[Topic, int, bytes]]:
        """``(topic, log_time_ns, raw)`` one by one (tests and small tools; readers use :meth:`blocks`)."""
        return messages_of(self.blocks(topics))


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
_RECORD_LIMIT = 4 << 30  # the record size mcap's readers accept
#: A Footer record (opcode 2, 20 bytes: summary start, summary offset start, summary CRC: all 0,
#: "no summary") and the closing magic.
_FOOTER = 0x02
_NO_SUMMARY_END = struct.pack("<BQQQI", _FOOTER, 20, 0, 0, 0) + MAGIC


def _unfinished(f, path: str) -> tuple[int, bytes] | None:
    """None if the MCAP file ends with the closing magic; else, for a file that was never
    finished (a recording cut off at a record boundary), its size and what a finished file
    would have after it: a footer without summary and the closing magic (only the magic if
    the last record is a footer).

    The top-level records are walked by their lengths (no body is read): a file that ends
    inside a record is truncated, an :class:`InputError` that says so.
    """
    size = os.fstat(f.fileno()).st_size
    if size >= 2 * len(MAGIC):
        f.seek(size - len(MAGIC))
        if f.read(len(MAGIC)) == MAGIC:
            f.seek(0)
            return None
    pos, opcode = len(MAGIC), None
    while pos < size:
        f.seek(pos)
        head = f.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            raise InputError(
                path,
                f"truncated or corrupt MCAP (the file ends inside a record: the last "
                f"{size - pos} bytes, from byte {pos}, are the start of a record header)",
            )
        opcode, length = _RECORD_HEAD.unpack(head)
        if length > _RECORD_LIMIT:
            raise InputError(
                path,
                f"truncated or corrupt MCAP (the record at byte {pos} claims {length} "
                f"bytes, beyond the {_RECORD_LIMIT >> 30} GiB a record may hold)",
            )
        if pos + _RECORD_HEAD.size + length > size:
            raise InputError(
                path,
                f"truncated or corrupt MCAP (the file ends inside a record: the "
                f"{_opcode_name(opcode)} record at byte {pos} has {length} bytes, "
                f"the file only {size - pos - _RECORD_HEAD.size} of them)",
            )
        pos += _RECORD_HEAD.size + length
    return size, MAGIC if opcode == _FOOTER else _NO_SUMMARY_END


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"opcode 0x{opcode:02x}"


class _Finished:
    """An unfinished MCAP file read as if finished: its bytes up to ``end`` (where its last
    whole record ends), then ``tail`` (:func:`_unfinished`), so that mcap's stream reader
    ends there as it does on a finished file."""

    def __init__(self, f, end: int, tail: bytes):
        self.f, self.end, self.tail, self.pos = f, end, tail, 0

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            n = self.end + len(self.tail) - self.pos
        data = b""
        if self.pos < self.end:
            data = self.f.read(min(n, self.end - self.pos))
        at = self.pos + len(data) - self.end
        if at >= 0 and len(data) < n:
            data += self.tail[at : at + n - len(data)]
        self.pos += len(data)
        return data


def _check_stated(path: str, size: int, offset: int | None, budget: int) -> None:
    """Refuse a chunk (at byte ``offset`` of the file, if known) that states more uncompressed
    bytes than ``budget``."""
    if size > budget:
        at = "" if offset is None else f" at byte {offset}"
        raise InputError(
            path,
            f"the MCAP chunk{at} states {size} bytes uncompressed, over the limit of "
            f"{budget} bytes a chunk may hold (max_chunk_bytes raises it)",
            params=("max_chunk_bytes",),
        )


#: lz4 chunks are decompressed in pieces of this many bytes.
_PIECE = 16 << 20


def _inflate(chunk: Chunk, path: str, budget: int, keep: bool = True) -> tuple[np.ndarray, int]:
    """The chunk's records, decompressed: a uint8 buffer of the stated size and :data:`PAD`
    spare zero bytes, and the stated size.

    Refused (:class:`InputError`) if the stated size is over ``budget``; never
    decompressed past the stated size: a chunk that expands further, or less,
    is corrupt (``ValueError``).  ``keep=False`` checks the chunk in pieces
    and keeps nothing (the buffer returned is then empty).
    """
    size = chunk.uncompressed_size
    _check_stated(path, size, None, budget)
    framed = _framed_size(chunk)
    if framed is not None and framed != size:
        said = f"by its {chunk.compression} frame header" if chunk.compression else "uncompressed"
        raise ValueError(f"chunk of {framed} bytes ({said}) states {size}")
    buf = np.zeros((size if keep else min(size, _PIECE)) + PAD, np.uint8)
    crc = _decompress_into(chunk, memoryview(buf)[: len(buf) - PAD], size, keep)
    if chunk.uncompressed_crc != 0 and crc != chunk.uncompressed_crc:
        raise ValueError(f"chunk crc {crc:08x} does not match the stated {chunk.uncompressed_crc:08x}")
    return (buf, size) if keep else (buf[:PAD], 0)


def _framed_size(chunk: Chunk) -> int | None:
    """The uncompressed size the chunk's data says (its length, or the content size in its zstd
    or lz4 frame header), or None if the frame does not say: checked before any allocation."""
    if chunk.compression == "":
        return len(chunk.data)
    if chunk.compression == "zstd":
        size = zstandard.frame_content_size(chunk.data)
        return None if size < 0 else size
    if chunk.compression == "lz4":
        size = lz4.frame.get_frame_info(chunk.data)["content_size"]
        return size or None
    return None


def _decompress_into(chunk: Chunk, view: memoryview, size: int, keep: bool) -> int:
    """Decompress ``chunk`` into ``view`` (all of it, or in pieces that overwrite each other when
    not ``keep``), exactly ``size`` bytes; the CRC-32 of what came out."""
    if chunk.compression == "":
        if len(chunk.data) != size:
            raise ValueError(f"chunk of {len(chunk.data)} bytes states {size}")
        if keep:
            view[:] = chunk.data
        return zlib.crc32(chunk.data)
    if chunk.compression == "zstd":
        reader = zstandard.ZstdDecompressor().stream_reader(chunk.data)
        read = lambda want: reader.read(want)  # noqa: E731
        fill = reader.readinto
    elif chunk.compression == "lz4":
        lz = lz4.frame.LZ4FrameDecompressor()
        pending = [chunk.data]

        def read(want: int) -> bytes:
            if lz.eof:
                return b""
            data = pending.pop() if pending else b""
            if not data and lz.needs_input:
                return b""
            return lz.decompress(data, max_length=want)

        fill = None
    else:
        raise McapError(f"unsupported chunk compression {chunk.compression!r}")
    crc = pos = 0
    while pos < size:
        want = min(size - pos, _PIECE)
        at = pos if keep else 0
        if fill is not None:
            got = fill(view[at : at + want])
        else:
            piece = read(want)
            got = len(piece)
            view[at : at + got] = piece
        if not got:
            raise ValueError(f"chunk expands to {pos} bytes, fewer than the {size} it states")
        crc = zlib.crc32(view[at : at + got], crc)
        pos += got
    if read(1):
        raise ValueError(f"chunk expands past the {size} bytes it states")
    return crc


def _chunk_catalogue(inflated: tuple[np.ndarray, int], schemas: dict, channels: dict, counts: dict) -> None:
    """Add a decompressed chunk's schemas, channels and message counts per channel."""
    buf, size = inflated
    data = memoryview(buf)[:size]
    at, end = _record_spans(data, size)
    opcode = buf[at]
    message = opcode == _MESSAGE
    ids, n = np.unique(gather(buf, at[message] + 9, "<u2"), return_counts=True)
    for cid, k in zip(ids.tolist(), n.tolist()):
        counts[cid] = counts.get(cid, 0) + k
    for k in np.flatnonzero((opcode == Opcode.SCHEMA) | (opcode == Opcode.CHANNEL)).tolist():
        body = ReadDataStream(BytesIO(data[int(at[k]) + 9 : int(end[k])]))
        if opcode[k] == Opcode.SCHEMA:
            schema = Schema.read(body)
            schemas[schema.id] = schema
        else:
            channel = Channel.read(body)
            channels[channel.id] = channel


def _wanted_indexes(summary, by_channel: dict) -> list:
    """The chunk indexes, in file order, of chunks that may hold a wanted channel."""
    return [
        index
        for index in sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
        if not index.message_index_offsets or by_channel.keys() & index.message_index_offsets.keys()
    ]


def _indexed_blocks(f, summary, by_channel: dict, inflate, near: tuple | None = None) -> Iterator[list[Block]]:
    """The blocks of the wanted channels (``by_channel``: channel id -> topic), one chunk in memory
    at a time, in file order.

    mcap's own file-order read (``iter_messages(log_time_order=False)``, mcap
    1.6) queues every chunk index first and appends each chunk's messages
    behind them, so it decompresses the whole file before yielding its first
    message (about 0.5 GB per million Range messages).  This reads the chunks
    the chunk index lists for the wanted channels, as the library does, but
    hands over each chunk's blocks (:func:`_chunk_blocks`) before reading the
    next, finding its messages through the chunk's message indexes
    (:func:`_listed_offsets`) where they are there; with ``near`` (lo, hi s), only the chunks
    whose messages' log times reach into [lo, hi) (:func:`_reaches`).
    """
    file_size = os.fstat(f.fileno()).st_size
    for index in _wanted_indexes(summary, by_channel):
        if near is not None and not _reaches(index, *near):
            continue
        listed = _listed_offsets(f, index, file_size)
        f.seek(index.chunk_start_offset + 1 + 8)  # opcode and record length
        yield _chunk_blocks(inflate(Chunk.read(ReadDataStream(f))), by_channel, listed)


def _reaches(index, lo: float, hi: float) -> bool:
    """Whether a chunk's messages' log times (its chunk index's, ns) reach into [lo, hi) s."""
    return float(ns_to_seconds(index.message_end_time)) >= lo and float(ns_to_seconds(index.message_start_time)) < hi


def _listed_offsets(f, index, file_size: int) -> np.ndarray | None:
    """Where the chunk's messages start in the decompressed chunk (uint64), from its message
    index records (mcap spec: channel_id u16, then u32 bytes of (log_time u64, offset u64)
    pairs); None if the chunk has none or they do not parse."""
    if not index.message_index_offsets:
        return None
    start = min(index.message_index_offsets.values())
    if not 0 < start <= file_size - index.message_index_length:
        return None
    f.seek(start)
    blob = f.read(index.message_index_length)
    parts, pos = [], 0
    while pos + 15 <= len(blob):
        opcode, length, _channel, size = _INDEX_HEAD.unpack_from(blob, pos)
        end = pos + 9 + length
        if end > len(blob):
            return None
        if opcode == _MESSAGE_INDEX:
            if size % 16 or 6 + size > length:
                return None
            parts.append(np.frombuffer(blob, dtype="<u8", count=size // 8, offset=pos + 15)[1::2])
        pos = end
    return np.concatenate(parts) if parts else None


def _streamed(f, by_channel: dict, inflate) -> Iterator:
    """Each chunk's blocks (a list) and the wanted messages outside chunks, streaming the file's records."""
    for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
        if isinstance(record, Chunk):
            yield _chunk_blocks(inflate(record), by_channel)
        elif isinstance(record, Message):
            topic = by_channel.get(record.channel_id)
            if topic is not None:
                yield topic, record.log_time, record.data


#: MCAP records (mcap spec): opcode u8, body length u64, body.  A Message body is channel_id u16,
#: sequence u32, log_time u64, publish_time u64, then its data.
_MESSAGE = 0x05
_MESSAGE_INDEX = 0x07
_LENGTH = struct.Struct("<Q")
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, then a MessageIndex's channel_id and records' bytes
_MESSAGE_HEAD = 2 + 4 + 8 + 8
_INT64_MAX = np.iinfo(np.int64).max


def _walk(data: bytes, pos: int, stop: int) -> tuple[array, int, bool]:
    """Start offsets of the records from ``pos`` on that start before ``stop``, where the last
    one ends, and whether the walk met a record header cut off by the end of ``data``.

    The only per-record Python: one length read and one append (~0.2 us a record).
    """
    starts = array("q")
    append, length = starts.append, _LENGTH.unpack_from
    try:
        while pos < stop:
            append(pos)
            pos += 9 + length(data, pos + 1)[0]
    except struct.error:
        return starts, pos, True
    return starts, pos, False


def _record_spans(data: bytes, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (int64 byte offsets) of every record in a decompressed chunk, walking it."""
    starts, pos, cut = _walk(data, 0, size)
    if cut:
        raise EOFError(f"chunk record header cut at byte {pos} of {size}")
    at = np.frombuffer(starts, dtype=np.int64)
    if not len(at):
        return at, at
    if pos > size:
        raise EOFError(
            f"chunk record of {pos - int(at[-1]) - 9} bytes at byte {int(at[-1])} runs past the chunk's {size}"
        )
    return at, np.append(at[1:], np.int64(pos))


def _listed_spans(data: bytes, buf: np.ndarray, listed: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Start and end (int64) of every message record of a chunk, from the message indexes'
    offsets (``listed``), checked to be what walking the chunk finds: each listed offset holds a
    message record, and the records between them (walked) are none.  None if not."""
    size = len(data)
    if size < 9 + _MESSAGE_HEAD or (listed > size - 9 - _MESSAGE_HEAD).any():
        return None
    at = np.sort(listed.astype(np.int64), kind="stable")  # per-channel runs, each sorted: a merge
    if len(at) and (buf[at] != _MESSAGE).any():
        return None
    length = gather(buf, at + 1, "<u8")
    if ((length < _MESSAGE_HEAD) | (length > size)).any():
        return None
    end = at + 9 + length.astype(np.int64)
    gap_start = np.concatenate([np.zeros(1, np.int64), end])
    gap_end = np.concatenate([at, np.full(1, size, np.int64)])
    if (gap_start > gap_end).any():
        return None  # overlapping records, or an offset listed twice
    for k in np.flatnonzero(gap_start < gap_end).tolist():  # schemas and channels, in practice
        starts, pos, cut = _walk(data, int(gap_start[k]), int(gap_end[k]))
        if cut or pos != gap_end[k] or any(data[p] == _MESSAGE for p in starts):
            return None
    return at, end


def _chunk_blocks(inflated: tuple[np.ndarray, int], by_channel: dict, listed: np.ndarray | None = None) -> list[Block]:
    """One chunk's messages of the wanted channels, one block per topic over the chunk's buffer.

    ``inflated``: the chunk decompressed and CRC-checked (:func:`_inflate`); the
    record offsets come from the message indexes (``listed``, checked by
    :func:`_listed_spans`) or else from walking the chunk (:func:`_record_spans`),
    then opcodes, channel ids and log times are gathered with numpy, and no
    message is copied.
    """
    buf, size = inflated  # the chunk and the spare bytes gather needs
    data = memoryview(buf)[:size]
    spans = None if listed is None else _listed_spans(data, buf, listed)
    at, end = _record_spans(data, size) if spans is None else spans
    message = buf[at] == _MESSAGE
    at, end = at[message], end[message]
    short = end - at - 9 < _MESSAGE_HEAD
    if short.any():
        k = int(np.argmax(short))
        raise EOFError(f"message record of {int(end[k] - at[k] - 9)} bytes at byte {int(at[k])}")
    channel = gather(buf, at + 9, "<u2")
    topics: dict[str, tuple[object, list[int]]] = {}
    for cid, topic in by_channel.items():
        topics.setdefault(topic.name, (topic, []))[1].append(cid)
    blocks = []
    for topic, cids in topics.values():
        mine = channel == cids[0] if len(cids) == 1 else np.isin(channel, np.array(cids, np.uint16))
        if not mine.any():
            continue
        log_ns = gather(buf, at[mine] + 9 + 6, "<u8")
        if log_ns.max() > _INT64_MAX:
            raise ValueError(f"a message log time of {int(log_ns.max())} ns is beyond 2**63")
        blocks.append(Block(topic, Packed(buf, at[mine] + 9 + _MESSAGE_HEAD, end[mine]), log_ns.astype(np.int64)))
    return blocks


def _chunks_overlap(indexes) -> bool:
    """True if some chunk starts before an earlier chunk (in the file) ends."""
    end = None
    for ci in sorted(indexes, key=lambda c: c.chunk_start_offset):
        if end is not None and ci.message_start_time < end:
            return True
        end = ci.message_end_time if end is None else max(end, ci.message_end_time)
    return False


def open_mcap(path: str, options: ReadOptions) -> Log:
    """Open a standalone ``.mcap`` file."""
    source = McapSource(path, chunk_budget(options.extra))
    foxglove = {t.name: t for t in source.topics if isinstance(t, FoxgloveTopic)}
    if not foxglove:
        return build_log(source, options, fmt="mcap")
    with _foxglove_names(path, foxglove):
        log = build_log(source, options, fmt="mcap")
    for entry in log.topics:
        if entry["topic"] in foxglove:
            entry["type"] = foxglove[entry["topic"]].schema
    if log.pose_source is not None:
        for t in foxglove.values():
            log.pose_source = log.pose_source.replace(f"{t.name} ({type_name(t.msgtype)})", f"{t.name} ({t.schema})")
    chunks = log.chunks

    def named_chunks():
        with _foxglove_names(path, foxglove):
            yield from chunks()

    log.chunks = named_chunks
    return log


@contextmanager
def _foxglove_names(path: str, foxglove: dict):
    """Errors about a Foxglove topic's messages name its Foxglove schema, not the ROS type it is read as."""
    try:
        yield
    except InputError as err:
        for t in foxglove.values():
            if err.where == topic_where(path, t):
                problem = err.problem.replace(t.msgtype, t.schema).replace(type_name(t.msgtype), t.schema)
                raise InputError(err.where, problem, params=err.params) from None
        raise


register(ReaderPlugin("mcap", accepts, open_mcap, "MCAP files with ROS 1, ROS 2 or Foxglove messages"))

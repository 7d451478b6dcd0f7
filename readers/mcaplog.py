"""Standalone MCAP files (``.mcap``), read with the ``mcap`` library.

Chunked or unchunked, uncompressed, zstd or lz4.  A file with a summary
section is read through its chunk indexes in log-time order; a file without
one (a recording that was not finalised with a summary) is read by streaming
its records, with memory bounded by one chunk.  Messages are read in file
order (log-time order in practice; readings are sorted by time within each
chunk), one chunk in memory at a time, and merged by log time through the
chunk index only when chunks overlap in time.

ROS 2 channels (schema encoding ``ros2msg`` or ``ros2idl``, message encoding
``cdr``) and ROS 1 channels (``ros1msg`` / ``ros1``) are read; the schema in
the file defines the type (parsed by rosbags' typesys), so no ROS install is
needed.  Range and LaserScan are decoded in bulk with numpy, other types by
rosbags' deserializers; message semantics are in
:mod:`certgrid.readers.rosmsgs`.  Channels of other encodings (JSON,
protobuf, ...) are listed and skipped.

Truncated or corrupt files are an :class:`InputError` naming the file.
"""
from __future__ import annotations

import struct
from typing import Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from . import ReaderPlugin, ReadOptions, register
from .base import InputError, Log
from .rosmsgs import Topic, build_log, normalize_type

__all__ = ["MAGIC", "accepts", "open_mcap", "McapSource", "typestore_for_schema"]

MAGIC = b"\x89MCAP0\r\n"
ENCODINGS = {"cdr": "cdr", "ros1": "ros1"}
SCHEMA_ENCODINGS = {"cdr": ("ros2msg", "ros2idl"), "ros1": ("ros1msg",)}

try:  # the compressors raise their own error types on corrupt chunks
    from zstandard import ZstdError as _ZstdError
except ImportError:  # pragma: no cover - zstandard is a dependency of mcap's zstd support
    _ZstdError = McapError

#: What mcap and the decompressors raise on a broken file (lz4: RuntimeError; a record length
#: beyond any file: OverflowError from the read it asks for).
_MCAP_ERRORS = (McapError, _ZstdError, struct.error, EOFError, ValueError, KeyError, IndexError,
                RuntimeError, OSError, UnicodeDecodeError, OverflowError, AssertionError,
                MemoryError)


def accepts(path: str, head: bytes) -> bool:
    """An MCAP file, by its magic bytes."""
    return head.startswith(MAGIC)


def _message(err: BaseException) -> str:
    if isinstance(err, MemoryError):
        return "a record claims more bytes than memory holds: a corrupt length field"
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
        return None, (f"cannot parse the {schema.encoding} schema of {schema.name} "
                      f"(it uses type {missing} and does not define it)")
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
    """An MCAP file as a :class:`~certgrid.readers.rosmsgs.Source`."""

    def __init__(self, path: str):
        self.path = path
        self.has_summary = False
        self.overlapping = False
        schemas, channels, counts = self._catalogue()
        self.topics = self._topics(schemas, channels, counts)

    def _open(self):
        try:
            return open(self.path, "rb")
        except OSError as err:
            raise InputError(self.path, f"cannot read ({err.strerror})") from None

    def _catalogue(self):
        """Schemas, channels and per-channel message counts (None if unknown)."""
        with self._open() as f:
            try:
                reader = make_reader(f, validate_crcs=True)
                summary = reader.get_summary()
            except _MCAP_ERRORS as err:
                raise InputError(self.path, f"truncated or corrupt MCAP ({_message(err)})") from None
            if summary is not None:
                self.has_summary = True
                self.overlapping = _chunks_overlap(summary.chunk_indexes)
                stats = summary.statistics
                counts = dict(stats.channel_message_counts) if stats else None
                return summary.schemas, summary.channels, counts
            return self._stream_catalogue(f)

    def _stream_catalogue(self, f):
        """Without a summary: one streaming pass over the records."""
        f.seek(0)
        schemas, channels, counts = {}, {}, {}
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
        except _MCAP_ERRORS as err:
            raise InputError(self.path, f"truncated or corrupt MCAP ({_message(err)})") from None
        return schemas, channels, counts

    def _topics(self, schemas: dict, channels: dict, counts: dict | None) -> list[Topic]:
        topics: dict[str, Topic] = {}
        stores: dict[int, tuple] = {}
        for cid, channel in sorted(channels.items()):
            count = None if counts is None else counts.get(cid, 0)
            known = topics.get(channel.topic)
            if known is not None:
                if known.count is not None and count is not None:
                    known.count += count
                continue
            schema = schemas.get(channel.schema_id)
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

    def messages(self, topics: list[Topic]) -> Iterator[tuple[Topic, int, bytes]]:
        wanted = {t.name: t for t in topics}
        with self._open() as f:
            try:
                reader = make_reader(f, validate_crcs=True)
                summary = reader.get_summary() if self.has_summary else None
                if summary is not None and summary.chunk_indexes and not self.overlapping:
                    records = _chunks_in_file_order(f, summary, wanted)
                else:
                    # Overlapping chunks: mcap's log-time merge (a heap, ~4x slower, holding the
                    # chunks that overlap).  No summary or no chunks: mcap streams the records;
                    # never in log-time order there, which would load the whole file.
                    records = ((c, m.log_time, m.data) for _s, c, m in reader.iter_messages(
                        topics=list(wanted), log_time_order=self.overlapping))
                for channel, log_time, data in records:
                    yield wanted[channel.topic], log_time, data
            except _MCAP_ERRORS as err:
                raise InputError(self.path, f"truncated or corrupt MCAP ({_message(err)})") from None


def _chunks_in_file_order(f, summary, wanted: dict) -> Iterator[tuple[Channel, int, bytes]]:
    """``(channel, log_time, data)`` of the ``wanted`` topics, one chunk in memory at a time, in file order.

    mcap's own file-order read (``iter_messages(log_time_order=False)``, mcap
    1.6) queues every chunk index first and appends each chunk's messages
    behind them, so it decompresses the whole file before yielding its first
    message (about 0.5 GB per million Range messages).  This reads the chunks
    the chunk index lists for the wanted channels, as the library does, but
    yields each chunk's messages before reading the next, walking the
    decompressed records itself (:func:`_chunk_messages`).
    """
    channels = {cid: c for cid, c in summary.channels.items() if c.topic in wanted}
    for index in sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset):
        if index.message_index_offsets and not channels.keys() & index.message_index_offsets.keys():
            continue  # the chunk holds none of the wanted channels
        f.seek(index.chunk_start_offset + 1 + 8)  # opcode and record length
        chunk = Chunk.read(ReadDataStream(f))
        yield from _chunk_messages(chunk, channels)


#: MCAP record opcodes (mcap spec): a Message record is channel_id u16, sequence u32,
#: log_time u64, publish_time u64, then its data.
_MESSAGE = 0x05
_MESSAGE_HEAD = struct.Struct("<HIQQ")


def _chunk_messages(chunk: Chunk, channels: dict) -> Iterator[tuple[Channel, int, bytes]]:
    """The messages of ``channels`` in one chunk: decompressed and CRC-checked as mcap does
    (``get_chunk_data_stream``), then walked record by record with ``struct`` — about five
    times faster than building mcap's record objects, which is most of reading a Range log."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)
    pos, head, unpack = 0, _MESSAGE_HEAD.size, _MESSAGE_HEAD.unpack_from
    while pos < size:
        if pos + 9 > size:
            raise EOFError(f"chunk record header cut at byte {pos} of {size}")
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        body = pos + 9
        end = body + length
        if end > size:
            raise EOFError(f"chunk record of {length} bytes at byte {pos} runs past the chunk's {size}")
        if opcode == _MESSAGE:
            if length < head:
                raise EOFError(f"message record of {length} bytes at byte {pos}")
            channel_id, _seq, log_time, _publish = unpack(data, body)
            channel = channels.get(channel_id)
            if channel is not None:
                yield channel, log_time, data[body + head:end]
        pos = end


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
    return build_log(McapSource(path), options, fmt="mcap")


register(ReaderPlugin("mcap", accepts, open_mcap, "MCAP files with ROS 1 or ROS 2 messages"))

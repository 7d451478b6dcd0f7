"""What a ROS container reader hands over: its topics, and their messages in blocks.

A container reader (:mod:`certgrid.readers.mcaplog`, :mod:`certgrid.readers.rosbag`)
supplies a :class:`Source`: the topics it holds (:class:`Topic`: name,
normalised message type, encoding ``cdr`` or ``ros1``, count, and a rosbags
typestore that knows the type) and a ``blocks(topics)`` iterator of lists of
:class:`Block` s, one list a stretch of the log (an MCAP chunk): the messages
of one topic there in one buffer (:class:`~certgrid.readers.rospacked.Packed`:
a uint8 array and each message's start and end) with their log times.
:func:`~certgrid.readers.roslog.build_log` turns that into a
:class:`~certgrid.readers.base.Log`.

Speed
-----
Messages travel from the container to the decoders in blocks, not one by
one: the MCAP reader hands over each chunk's messages as blocks over the
decompressed chunk (:mod:`certgrid.readers.mcaplog`), and readers that get
messages one by one (rosbags) group them with :func:`blocks_of`.  Blocks are
joined into batches of about ``chunk_size`` readings (:func:`batches`), ending
only between stretches of the log, so one stretch's readings are sorted
together; the bulk decoders (:mod:`certgrid.readers.rosbulk`) read a batch at
a time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .rosbulk import bulk_decoder_for
from .rospacked import Packed

__all__ = [
    "BATCH_MESSAGES",
    "BLOCK_BYTES",
    "Topic",
    "Block",
    "Source",
    "blocks_of",
    "messages_of",
    "batches",
    "topic_where",
]

#: Messages decoded together (bulk decoding works on batches).
BATCH_MESSAGES = 4096
#: :func:`blocks_of` closes a block of separate messages at this many bytes (about an MCAP chunk).
BLOCK_BYTES = 1 << 20


@dataclass(eq=False)
class Topic:
    """One topic of a log: its name, message type and how to decode it.

    ``msgtype`` is normalised (``sensor_msgs/msg/Range``); ``encoding`` is
    ``cdr`` (ROS 2) or ``ros1``; ``typestore`` is a rosbags ``Typestore``
    that knows ``msgtype`` (``None`` if the log carries no definition);
    ``problem`` says why the topic cannot be decoded, if it cannot.
    """

    name: str
    msgtype: str
    encoding: str
    count: int | None = None
    typestore: object | None = None
    problem: str | None = None
    #: A depth image topic's camera (:class:`~certgrid.readers.rosdepth.DepthCamera`), set by the log reader.
    camera: object | None = None
    _decoder: Callable | None = field(default=None, repr=False)
    _asked: bool = field(default=False, repr=False)

    def deserialize(self, raw) -> object:
        """The message as a rosbags object (per-message fallback decoder)."""
        if self.encoding == "cdr":
            return self.typestore.deserialize_cdr(raw, self.msgtype)
        return self.typestore.deserialize_ros1(raw, self.msgtype)

    @property
    def bulk_decoder(self) -> Callable | None:
        """The topic's numpy decoder (:func:`~certgrid.readers.rosbulk.bulk_decoder_for`, asked
        once), or None: its messages go through :meth:`deserialize`."""
        if not self._asked:
            self._decoder = bulk_decoder_for(self.msgtype, self.encoding, self.typestore)
            self._asked = True
        return self._decoder

    @property
    def bulk(self) -> bool:
        """True if the message layout is the one the numpy decoder expects."""
        return self.bulk_decoder is not None


def topic_where(path: str, topic: Topic) -> str:
    """``path: topic name``, where an error about a topic's messages lies."""
    return f"{path}: topic {topic.name}"


@dataclass(eq=False)
class Block:
    """Messages of one topic, in log order, lying in one buffer (``packed``) with their log times."""

    topic: Topic
    packed: Packed
    log_ns: np.ndarray  # int64

    def __len__(self) -> int:
        return len(self.log_ns)


class Source(Protocol):
    """What a container reader hands to :func:`~certgrid.readers.roslog.build_log`."""

    path: str
    topics: list[Topic]

    def blocks(self, topics: list[Topic]) -> Iterator[list[Block]]:
        """The messages of the given topics as lists of :class:`Block` s, one list a stretch of
        the log (an MCAP chunk), at most one block of a topic in it; in log order.

        Opens the container afresh on every call; raises :class:`InputError`
        for corrupt data.  A container read message by message makes its
        blocks with :func:`blocks_of`.
        """


def blocks_of(items: Iterable) -> Iterator[list[Block]]:
    """Lists of blocks from a stream of single messages ``(topic, log_time_ns, raw)`` and of
    lists of blocks.

    Messages are grouped per topic, up to :data:`BATCH_MESSAGES` messages or
    :data:`BLOCK_BYTES` bytes pending; a list of blocks in the stream is passed
    on after the messages before it, so each topic keeps its log order.
    """
    pending: dict[str, tuple[Topic, list, list]] = {}
    count = size = 0

    def flush() -> list[Block]:
        out = [Block(topic, Packed.of(raws), np.array(ns, np.int64)) for topic, raws, ns in pending.values()]
        pending.clear()
        return out

    for item in items:
        if isinstance(item, list):
            if pending:
                yield flush()
            count = size = 0
            yield item
            continue
        topic, log_ns, raw = item
        entry = pending.get(topic.name)
        if entry is None:
            entry = pending[topic.name] = (topic, [], [])
        entry[1].append(raw)
        entry[2].append(log_ns)
        count += 1
        size += len(raw)
        if count >= BATCH_MESSAGES or size >= BLOCK_BYTES:
            yield flush()
            count = size = 0
    if pending:
        yield flush()


def messages_of(groups: Iterable[list[Block]]) -> Iterator[tuple[Topic, int, bytes]]:
    """``(topic, log_time_ns, raw)`` of every message of ``groups`` (tests, small tools)."""
    for group in groups:
        for b in group:
            for i, ns in enumerate(b.log_ns.tolist()):
                yield b.topic, ns, b.packed.raw(i)


def batches(
    groups: Iterable[list[Block]], chunk_size: int, estimate
) -> Iterator[list[tuple[Topic, Packed, np.ndarray]]]:
    """Join reading blocks into per-topic batches ``(topic, packed, log_ns)`` of about
    ``chunk_size`` readings (``estimate(block)`` of a block; or :data:`BATCH_MESSAGES` messages).
    A batch ends only between two groups, so the readings of one stretch of the log are sorted
    together."""
    pending: dict[str, tuple[Topic, list[Block]]] = {}
    est = count = 0

    def joined():
        out = [
            (
                t,
                Packed.joined([b.packed for b in bs]),
                bs[0].log_ns if len(bs) == 1 else np.concatenate([b.log_ns for b in bs]),
            )
            for t, bs in pending.values()
        ]
        pending.clear()
        return out

    for group in groups:
        for block in group:
            if not len(block):
                continue
            entry = pending.get(block.topic.name)
            if entry is None:
                entry = pending[block.topic.name] = (block.topic, [])
            entry[1].append(block)
            est += estimate(block)
            count += len(block)
        if est >= chunk_size or count >= BATCH_MESSAGES:
            yield joined()
            est = count = 0
    if pending:
        yield joined()

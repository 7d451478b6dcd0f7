"""Block reading (readers/mcaplog.py, readers/rossource.py, readers/rosbulk.py) against per-message reading.

The MCAP reader walks a chunk's records with one tight loop and numpy and hands
over one block per topic; these tests hold it to what the ``mcap`` library's
own record parser finds, message by message, on real files written by mcap's
Writer (chunks mixing channels, two channels on one topic, unchunked files,
files without a summary, tiny and overlapping chunks), and check that corrupt
record lengths are one error naming the file.  The bulk pose decoder is held
to rosbags' per-message deserializer.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
import ros_recording as rr
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from certgrid.readers import (
    InputError,
    ReadOptions,
    mcaplog,
    open_log,
    rosbulk,
    rospacked,
    rosscan,
    rossource,
    rostypes,
)
from certgrid.readers.mcaplog import McapSource
from certgrid.readers.rosbag import BagSource
from certgrid.readers.rospacked import Packed
from certgrid.readers.rossource import Block, blocks_of, messages_of

ROS2, ROS1 = rr.ROS2, rr.ROS1
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def mixed_records(n: int = 60) -> list:
    """Range on /sonar from two channels, LaserScan on /scan, Odometry on /odom, interleaved."""
    recs = []
    for k in range(n):
        t = 10.0 + k / 8
        ns = int(t * 1e9)
        recs.append(("/odom", "nav_msgs/msg/Odometry", ns, rr.odometry_msg(ROS2, t, 0.5 * k, 0.25, k / 16)))
        recs.append(("/sonar", "sensor_msgs/msg/Range", ns + 1, rr.range_msg(ROS2, t, f"s{k % 3}", 0.5 + k / 64)))
        if k % 2:
            recs.append(
                (
                    "/scan",
                    "sensor_msgs/msg/LaserScan",
                    ns + 2,
                    rr.scan_msg(ROS2, t, "base_link", [1.0 + k / 32, 2.0, math.inf][: 1 + k % 3]),
                )
            )
    return recs


def write(
    path,
    recs,
    *,
    chunk_size=4096,
    compression="zstd",
    chunked=True,
    summary=True,
    two_channels=True,
    index_types=IndexType.ALL,
):
    """``recs`` with mcap's Writer; with ``two_channels`` every other /sonar message goes to a second
    channel of the same topic."""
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
    if summary:
        options["index_types"] = index_types
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=COMPRESSION[compression], use_chunking=chunked, **options)
        w.start(profile="ros2")
        channels, k = {}, 0
        for topic, msgtype, log_ns, msg in recs:
            if topic not in channels:
                text, _ = ROS2.generate_msgdef(msgtype, ros_version=2)
                sid = w.register_schema(msgtype, "ros2msg", text.encode())
                channels[topic] = [w.register_channel(topic, "cdr", sid)]
                if two_channels and topic == "/sonar":
                    channels[topic].append(w.register_channel(topic, "cdr", sid))
            ids = channels[topic]
            k += 1
            w.add_message(
                ids[k % len(ids)], log_time=log_ns, publish_time=log_ns, data=rr.serialize(ROS2, msg, msgtype)
            )
        w.finish()
    return path


def reference(path) -> dict:
    """``{topic: [(log_time, data), ...]}`` in file order, from mcap's own record parser."""
    out: dict[str, list] = {}
    channels = {}
    with open(path, "rb") as f:
        for record in StreamReader(f).records:
            if type(record).__name__ == "Channel":
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                out.setdefault(channels[record.channel_id], []).append((record.log_time, bytes(record.data)))
    return out


def by_topic(stream) -> dict:
    out: dict[str, list] = {}
    for topic, ns, raw in stream:
        assert isinstance(ns, int) and isinstance(raw, bytes)
        out.setdefault(topic.name, []).append((ns, raw))
    return out


VARIANTS = {
    "zstd, mixed chunks": dict(),
    "lz4": dict(compression="lz4"),
    "uncompressed": dict(compression="none"),
    "one message a chunk": dict(chunk_size=1),
    "small chunks": dict(chunk_size=300),
    "unchunked": dict(chunked=False, compression="none"),
    "no summary": dict(summary=False),
    "no summary, small chunks": dict(summary=False, chunk_size=300),
    "no summary, unchunked": dict(summary=False, chunked=False, compression="none"),
    "no message indexes": dict(index_types=IndexType.CHUNK),
}


@pytest.mark.parametrize("variant", VARIANTS.values(), ids=list(VARIANTS))
def test_blocks_give_the_messages_mcap_parses(tmp_path, variant):
    path = write(tmp_path / "m.mcap", mixed_records(), **variant)
    source = McapSource(str(path))
    got = by_topic(source.messages(source.topics))
    want = reference(path)
    assert set(got) == set(want) == {"/odom", "/sonar", "/scan"}
    for name in want:
        assert got[name] == want[name], name  # every message, its log time and bytes, in file order
    for group in source.blocks(source.topics):
        names = [b.topic.name for b in group]
        assert len(names) == len(set(names))  # one block a topic in a stretch of the log
        for b in group:
            assert b.log_ns.dtype == np.int64 and b.packed.buf.dtype == np.uint8
            assert b.packed.starts.dtype == b.packed.ends.dtype == np.int64


@pytest.mark.parametrize(
    "variant",
    [VARIANTS["zstd, mixed chunks"], VARIANTS["small chunks"], VARIANTS["no summary"]],
    ids=["mixed", "small", "no summary"],
)
def test_one_topic_reads_only_its_messages(tmp_path, variant):
    path = write(tmp_path / "m.mcap", mixed_records(), **variant)
    source = McapSource(str(path))
    sonar = [t for t in source.topics if t.name == "/sonar"]
    got = by_topic(source.messages(sonar))
    assert list(got) == ["/sonar"] and got["/sonar"] == reference(path)["/sonar"]
    assert len(got["/sonar"]) == 60


def test_a_chunk_block_lies_over_the_chunk_buffer(tmp_path):
    """No message is copied: a chunk's blocks share one buffer, the decompressed chunk."""
    path = write(tmp_path / "m.mcap", mixed_records(), chunk_size=1 << 20)
    source = McapSource(str(path))
    groups = list(source.blocks(source.topics))
    assert len(groups) == 1 and len(groups[0]) == 3
    bufs = {id(b.packed.buf) for b in groups[0]}
    assert len(bufs) == 1
    sizes = {b.topic.name: len(b) for b in groups[0]}
    assert sizes == {"/odom": 60, "/sonar": 60, "/scan": 30}


@pytest.mark.parametrize(
    "variant",
    [dict(), dict(chunk_size=300), dict(summary=False), dict(chunked=False, compression="none")],
    ids=["mixed", "small", "no summary", "unchunked"],
)
def test_logs_read_in_blocks_equal_logs_read_message_by_message(tmp_path, monkeypatch, variant):
    """The whole Log (readings, poses, counts, report) is what the old per-message path gives:
    here, the blocks cut back into one block a message."""
    path = str(write(tmp_path / "m.mcap", mixed_records(), **variant))
    options = ReadOptions(chunk_size=7, start=0.5, end=6.0)
    fast = open_log(path, options)
    real = McapSource.blocks

    def one_by_one(self, topics, near=None):
        return (
            [Block(b.topic, Packed.of([b.packed.raw(i)]), b.log_ns[i : i + 1])]
            for g in real(self, topics, near)
            for b in g
            for i in range(len(b))
        )

    monkeypatch.setattr(McapSource, "blocks", one_by_one)
    monkeypatch.setattr(rosbulk, "_bulk_pose", lambda *a: None)  # rosbags for the poses too
    slow = open_log(path, options)
    assert (fast.reading_count, fast.skipped, fast.topics, fast.reordered) == (
        slow.reading_count,
        slow.skipped,
        slow.topics,
        slow.reordered,
    )
    assert fast.sensors == slow.sensors
    for f in ("time", "x", "y", "yaw"):
        np.testing.assert_array_equal(getattr(fast.poses, f), getattr(slow.poses, f), err_msg=f)
    a, b = list(fast.chunks()), list(slow.chunks())
    assert sum(map(len, a)) == sum(map(len, b)) == fast.reading_count > 0
    for f in ("time", "sensor", "range", "bearing"):
        np.testing.assert_array_equal(
            np.concatenate([getattr(c, f) for c in a]), np.concatenate([getattr(c, f) for c in b]), err_msg=f
        )
    for c in a:
        assert np.all(np.diff(c.time) >= 0)


def test_overlapping_chunks_are_merged_by_log_time(tmp_path):
    """Chunks that overlap in time go through mcap's log-time merge, then into blocks."""
    recs = mixed_records(40)
    late = [r for r in recs if r[0] == "/sonar"]
    early = [r for r in recs if r[0] != "/sonar"]
    path = write(tmp_path / "m.mcap", early + late, chunk_size=2000, two_channels=False)
    source = McapSource(str(path))
    assert source.overlapping
    got = by_topic(source.messages(source.topics))
    for name, msgs in reference(path).items():
        assert sorted(got[name]) == sorted(msgs)
        assert [ns for ns, _ in got[name]] == sorted(ns for ns, _ in msgs)


def _plain_chunk(path):
    """The first chunk of an uncompressed MCAP: its record offset and where its records start."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    index = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = path.read_bytes()
    body = index.chunk_start_offset + 9
    assert data[index.chunk_start_offset] == 0x06  # Chunk
    comp_len = struct.unpack_from("<I", data, body + 28)[0]
    records = body + 32 + comp_len + 8
    return body, records


def _spoil_length(path, record: int, new_length: int):
    """Set the length of the chunk's ``record``-th record, and the chunk's CRC to 0 (not checked)."""
    body, start = _plain_chunk(path)
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, body + 24, 0)  # uncompressed_crc 0: no CRC, the walk must catch it
    pos = start
    for _ in range(record):
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    struct.pack_into("<Q", data, pos + 1, new_length)
    path.write_bytes(bytes(data))
    return pos - start


@pytest.mark.parametrize(
    "new_length,words",
    [
        (10**6, "runs past the chunk's"),
        (2**63, "runs past the chunk's"),
        (5, "truncated or corrupt MCAP"),  # the walk goes on inside the message and runs past the end
    ],
)
def test_corrupt_record_length_is_one_error_naming_the_file(tmp_path, new_length, words):
    path = write(tmp_path / "m.mcap", mixed_records(10), compression="none", two_channels=False)
    _spoil_length(path, 4, new_length)  # a message record (schemas and channels come first)
    with pytest.raises(InputError) as err:
        log = open_log(str(path))
        list(log.chunks())
    text = str(err.value)
    assert text.startswith(f"{path}: truncated or corrupt MCAP (") and words in text, text
    assert "\n" not in text


def test_record_spans_and_chunk_errors():
    data = bytes([5]) + (22 + 3).to_bytes(8, "little") + bytes(25) + bytes([1]) + (2).to_bytes(8, "little") + b"ab"
    at, end = mcaplog._record_spans(data, len(data))
    assert at.dtype == end.dtype == np.int64
    assert at.tolist() == [0, 34] and end.tolist() == [34, 45]
    with pytest.raises(EOFError, match="header cut at byte 34 of 40"):
        mcaplog._record_spans(data[:40], 40)
    with pytest.raises(EOFError, match="record of 2 bytes at byte 34 runs past the chunk's 44"):
        mcaplog._record_spans(data[:44], 44)
    assert [len(a) for a in mcaplog._record_spans(b"", 0)] == [0, 0]


def _chunk(data: bytes) -> tuple:
    """An uncompressed chunk of ``data`` as the reader holds it once inflated (buffer, size)."""
    chunk = Chunk(
        compression="",
        data=data,
        message_end_time=0,
        message_start_time=0,
        uncompressed_crc=0,
        uncompressed_size=len(data),
    )
    return mcaplog._inflate(chunk, "test.mcap", mcaplog.MAX_CHUNK_BYTES)


def test_chunk_blocks_check_message_records(tmp_path):
    topic = rossource.Topic("/a", rostypes.RANGE, "cdr")
    head = (7).to_bytes(2, "little") + bytes(4) + (123).to_bytes(8, "little") + bytes(8)
    good = bytes([5]) + (22 + 2).to_bytes(8, "little") + head + b"hi"
    other = bytes([5]) + (22 + 1).to_bytes(8, "little") + (8).to_bytes(2, "little") + head[2:] + b"x"
    unknown = bytes([0x7F]) + (3).to_bytes(8, "little") + b"???"  # an opcode mcap does not define: skipped
    (block,) = mcaplog._chunk_blocks(_chunk(good + other + unknown + good), {7: topic})
    assert block.log_ns.tolist() == [123, 123] and block.packed.raw(0) == block.packed.raw(1) == b"hi"
    assert mcaplog._chunk_blocks(_chunk(b""), {7: topic}) == []
    assert mcaplog._chunk_blocks(_chunk(other + unknown), {7: topic}) == []
    short = bytes([5]) + (5).to_bytes(8, "little") + bytes(5)
    with pytest.raises(EOFError, match="message record of 5 bytes at byte 33"):
        mcaplog._chunk_blocks(_chunk(good + short), {7: topic})


def test_log_time_beyond_int64_is_corrupt(tmp_path):
    path = write(tmp_path / "m.mcap", mixed_records(4), compression="none", two_channels=False)
    body, start = _plain_chunk(path)
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, body + 24, 0)
    pos = start
    while data[pos] != 0x05:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    struct.pack_into("<Q", data, pos + 9 + 6, 2**64 - 1)
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="truncated or corrupt MCAP .*beyond 2\\*\\*63"):
        open_log(str(path))


def test_packed_joined_and_raw():
    raws = [b"abc", b"", b"defgh", b"i"]
    one = Packed.of(raws)
    assert [one.raw(i) for i in range(len(one))] == raws
    # a block over a wider buffer (records between the messages), and an empty one
    buf = np.frombuffer(b"xxHELLOyyWORLDzz", np.uint8)
    wide = Packed(buf, np.array([2, 9], np.int64), np.array([7, 14], np.int64))
    empty = Packed.of([])
    joined = Packed.joined([one, empty, wide])
    assert [joined.raw(i) for i in range(len(joined))] == raws + [b"HELLO", b"WORLD"]
    assert joined.buf.dtype == np.uint8 and joined.starts.dtype == np.int64
    assert len(joined.buf) == 9 + 12 + rospacked.PAD  # only each part's span is copied, and the spare bytes


def test_blocks_of_keeps_each_topics_order_and_bounds_blocks(monkeypatch):
    a, b = rossource.Topic("/a", rostypes.RANGE, "cdr"), rossource.Topic("/b", rostypes.RANGE, "cdr")
    monkeypatch.setattr(rossource, "BATCH_MESSAGES", 4)
    passed = [Block(a, Packed.of([b"P"]), np.array([99], np.int64))]
    stream = [
        (a, 1, b"1"),
        (b, 2, b"2"),
        (a, 3, b"3"),
        passed,
        (b, 4, b"4"),
        (a, 5, b"5"),
        (a, 6, b"6"),
        (b, 7, b"7"),
        (a, 8, b"8"),
    ]
    groups = list(blocks_of(stream))
    assert [[(blk.topic.name, blk.log_ns.tolist()) for blk in g] for g in groups] == [
        [("/a", [1, 3]), ("/b", [2])],
        [("/a", [99])],
        [("/b", [4, 7]), ("/a", [5, 6])],
        [("/a", [8])],
    ]
    assert [raw for _t, _ns, raw in messages_of(groups)] == [b"1", b"3", b"2", b"P", b"4", b"7", b"5", b"6", b"8"]
    big = [(a, k, bytes(400_000)) for k in range(5)]
    assert [len(blk) for g in blocks_of(big) for blk in g] == [3, 2]  # BLOCK_BYTES: 1 MiB


@pytest.mark.parametrize("kind", ["bag1", "bag2-sqlite3", "bag2-mcap"])
def test_bag_blocks_are_its_messages(tmp_path, kind):
    if kind == "bag1":
        path = rr.write_bag1(tmp_path / "run.bag")
    else:
        path = rr.write_bag2(tmp_path / "run", storage=kind.split("-")[1])
    source = BagSource(str(path))
    groups = list(source.blocks(source.topics))
    assert by_topic(messages_of(groups)) == by_topic(source.messages(source.topics))
    assert sum(len(b) for g in groups for b in g) == len(rr.recording(ROS2))


# ---------------------------------------------------------------------------
# Poses in bulk


def pose_records(store, msgtype: str, n: int = 12) -> list:
    recs = []
    for k in range(n):
        t = 50.0 + k / 4
        x, y, yaw = 0.25 * k, -0.5 + k / 8, -3.0 + k / 2
        if msgtype == rostypes.ODOMETRY:
            msg = rr.odometry_msg(store, t, x, y, yaw)
        else:
            T = store.types
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=rr._quaternion(store, yaw)
            )
            if msgtype == rostypes.POSE_COV:
                pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.arange(36.0))
            msg = T[msgtype](header=rr._header(store, t, "map"), pose=pose)
        if k == 3:  # a zero stamp: the log time instead
            msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
        if k == 5:
            (msg.pose.pose if msgtype != rostypes.POSE else msg.pose).position.x = math.nan
        if k == 6:
            (msg.pose.pose if msgtype != rostypes.POSE else msg.pose).position.y = 1e13
        recs.append(("/pose", msgtype, int(t * 1e9) + 7, msg))
        recs.append(("/sonar", rostypes.RANGE, int(t * 1e9) + 9, rr.range_msg(store, t, "base_link", 1.0)))
    return recs


@pytest.mark.parametrize("msgtype", [rostypes.ODOMETRY, rostypes.POSE_COV, rostypes.POSE])
@pytest.mark.parametrize("ros1", [False, True])
def test_bulk_poses_equal_rosbags(tmp_path, monkeypatch, msgtype, ros1):
    path = str(rr.write_mcap(tmp_path / "p.mcap", pose_records(ROS1 if ros1 else ROS2, msgtype), ros1=ros1))
    topic = next(t for t in McapSource(path).topics if t.name == "/pose")
    assert topic.bulk
    calls = []
    real = rosbulk._bulk_pose
    monkeypatch.setattr(rosbulk, "_bulk_pose", lambda *a: calls.append(1) or real(*a))
    fast = open_log(path, ReadOptions(pose_source="/pose"))
    assert calls
    monkeypatch.setattr(rosbulk, "_bulk_pose", lambda *a: None)
    slow = open_log(path, ReadOptions(pose_source="/pose"))
    assert len(fast.poses) == 10
    for f in ("time", "x", "y", "yaw"):
        np.testing.assert_array_equal(getattr(fast.poses, f), getattr(slow.poses, f), err_msg=f)
    assert fast.poses.time[3] == 50.75 + 7e-9  # the log time where the stamp is zero
    assert fast.skipped == slow.skipped == {"poses or transforms with a NaN, infinite or far-off value": 2}
    assert fast.topics == slow.topics
    assert [t.get("stamp_zero") for t in fast.topics if t["topic"] == "/pose"] == [1]
    assert fast.pose_source == slow.pose_source


def test_a_pose_of_the_wrong_size_goes_to_rosbags(tmp_path):
    """A message longer than its layout is not read in bulk: rosbags reports it as it always has."""
    recs = pose_records(ROS2, rostypes.ODOMETRY, 4)
    path = tmp_path / "p.mcap"
    rr.write_mcap(path, recs)
    source = McapSource(str(path))
    topic = next(t for t in source.topics if t.name == "/pose")
    (block,) = [b for g in source.blocks([topic]) for b in g]
    p = block.packed
    assert rosbulk._bulk_pose(p, topic.msgtype, "cdr") is not None
    longer = Packed.of([p.raw(i) + bytes(8) for i in range(len(p))])
    assert rosbulk._bulk_pose(longer, topic.msgtype, "cdr") is None
    shorter = Packed.of([p.raw(i)[:-8] for i in range(len(p))])
    assert rosbulk._bulk_pose(shorter, topic.msgtype, "cdr") is None
    with pytest.raises(InputError, match=r"topic /pose: cannot decode nav_msgs/msg/Odometry at log time"):
        scan = rosscan.FirstPass.__new__(rosscan.FirstPass)
        scan.path = str(path)
        scan._poses(Block(topic, shorter, block.log_ns), "poses")


def test_a_pose_layout_other_than_ros_is_not_bulk(tmp_path):
    """A schema whose Pose has an extra field is read by rosbags, message by message."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(
        get_types_from_msg(
            "std_msgs/Header header\ngeometry_msgs/Pose pose\nuint8 extra", "geometry_msgs/msg/PoseStamped"
        )
    )
    store.register(get_types_from_msg("builtin_interfaces/Time stamp\nstring frame_id", "std_msgs/msg/Header"))
    store.register(get_types_from_msg("int32 sec\nuint32 nanosec", "builtin_interfaces/msg/Time"))
    store.register(
        get_types_from_msg(
            "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation", "geometry_msgs/msg/Pose"
        )
    )
    store.register(get_types_from_msg("float64 x\nfloat64 y\nfloat64 z", "geometry_msgs/msg/Point"))
    store.register(get_types_from_msg("float64 x\nfloat64 y\nfloat64 z\nfloat64 w", "geometry_msgs/msg/Quaternion"))
    topic = rossource.Topic("/p", rostypes.POSE, "cdr", typestore=store)
    assert not topic.bulk
    standard = rossource.Topic("/p", rostypes.POSE, "cdr", typestore=ROS2)
    assert standard.bulk


# ---------------------------------------------------------------------------
# Message indexes: a chunk's message offsets without walking it, checked against the chunk


def _message_indexes(path):
    """``[(file offset of the pairs, number of pairs)]`` of the first chunk's message index records."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    index = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = path.read_bytes()
    out = []
    for _channel, at in sorted(index.message_index_offsets.items(), key=lambda kv: kv[1]):
        assert data[at] == 0x07
        size = struct.unpack_from("<I", data, at + 11)[0]
        out.append((at + 15, size // 16))
    return out


def _spying(monkeypatch) -> dict:
    seen = {"listed": 0, "walked": 0}
    real = mcaplog._listed_spans

    def spy(*a):
        got = real(*a)
        seen["listed" if got is not None else "walked"] += 1
        return got

    monkeypatch.setattr(mcaplog, "_listed_spans", spy)
    return seen


def test_message_indexes_are_used_when_they_match(tmp_path, monkeypatch):
    path = write(tmp_path / "m.mcap", mixed_records(), chunk_size=1500)
    seen = _spying(monkeypatch)
    source = McapSource(str(path))
    assert by_topic(source.messages(source.topics)) == reference(path)
    assert seen["listed"] > 3 and seen["walked"] == 0


def _spoil_index(path, how: str):
    data = bytearray(path.read_bytes())
    (first, n1), (second, _n2) = _message_indexes(path)[:2]
    offset = lambda at, k: at + 16 * k + 8  # noqa: E731 - the k-th pair's offset field
    if how == "offset to a schema record":
        struct.pack_into("<Q", data, offset(first, 0), 0)
    elif how == "an offset listed twice":
        struct.pack_into("<Q", data, offset(first, 1), struct.unpack_from("<Q", data, offset(first, 0))[0])
    elif how == "a channel left out":
        struct.pack_into("<I", data, second - 4, 0)
    elif how == "offset past the chunk":
        struct.pack_into("<Q", data, offset(first, n1 - 1), 2**40)
    elif how == "offset inside a message":
        struct.pack_into("<Q", data, offset(first, 0), struct.unpack_from("<Q", data, offset(first, 0))[0] + 3)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "how",
    [
        "offset to a schema record",
        "an offset listed twice",
        "a channel left out",
        "offset past the chunk",
        "offset inside a message",
    ],
)
def test_message_indexes_that_disagree_with_the_chunk_are_not_trusted(tmp_path, monkeypatch, how):
    """A message index that lies (the file is not checked by a CRC there) changes nothing: the chunk is walked."""
    path = write(tmp_path / "m.mcap", mixed_records(), chunk_size=1 << 20, compression="none")
    want = reference(path)
    _spoil_index(path, how)
    seen = _spying(monkeypatch)
    source = McapSource(str(path))
    assert by_topic(source.messages(source.topics)) == want
    assert seen == {"listed": 0, "walked": 1}


def test_listed_spans_need_every_message_listed():
    head = (7).to_bytes(2, "little") + bytes(20)
    msg = bytes([5]) + (22 + 2).to_bytes(8, "little") + head + b"hi"
    schema = bytes([3]) + (4).to_bytes(8, "little") + b"abcd"
    data = schema + msg + schema + msg
    buf = np.frombuffer(data + bytes(rospacked.PAD), np.uint8)
    at, end = mcaplog._listed_spans(data, buf, np.array([13, 13 + 33 + 13], np.uint64))
    assert at.tolist() == [13, 59] and end.tolist() == [46, 92]
    assert mcaplog._listed_spans(data, buf, np.array([13], np.uint64)) is None  # the second is in a gap
    assert mcaplog._listed_spans(data, buf, np.array([0, 13, 59], np.uint64)) is None  # a schema is no message


# ---------------------------------------------------------------------------
# Strided gathers and strings


@pytest.mark.parametrize("dtype", ["<u2", "<u4", "<i4", "<f4", "<u8", "<f8", "u1"])
def test_gather_reads_any_offset_up_to_the_spare_bytes(dtype):
    rng = np.random.default_rng(5)
    k = np.dtype(dtype).itemsize
    for size in (0, 1, 7, 8, 9, 31, 64, 1000):
        buf = np.concatenate([rng.integers(0, 256, size, dtype=np.uint8), np.zeros(rospacked.PAD, np.uint8)])
        pos = np.arange(0, max(size - k + 1, 0), dtype=np.int64)  # every value that ends inside the data
        want = np.array([buf[p : p + k].view(dtype)[0] for p in pos], dtype=dtype)
        got = rospacked.gather(buf, pos, dtype)
        assert got.dtype == np.dtype(dtype)
        np.testing.assert_array_equal(got.view(np.uint8), want.view(np.uint8))
    with pytest.raises(IndexError):  # past the view: an error, never a read outside the buffer
        rospacked.gather(np.zeros(20, np.uint8), np.array([19], np.int64), "<u8")


def _packed_strings(names: list[bytes]):
    parts = [b"%" + n + b"\0" * 3 for n in names]  # a byte before and after each string
    p = Packed.of(parts)
    return p.buf, p.starts + 1, np.array([len(n) for n in names], np.int64)


@pytest.mark.parametrize(
    "names",
    [
        [b"sonar0", b"sonar12", b"sonar0", b"laser", b"", b"sonar12"],
        [b"a", b"a", b"a"],
        [b"base_link_front_left_sonar", b"base_link_front_right_sonar", b"x" * 40, b"base_link_front_left_sonar"],
        [b"\xff\xfe", b"ok", b"\xff\xfe", b"ab\0", b"ab"],
        [b"12345678", b"123456789", b"1234567", b"12345678"],
    ],
)
def test_strings_equal_the_bytewise_strings(names, monkeypatch):
    buf, start, length = _packed_strings(names)
    want = rosbulk._strings_bytewise(buf, start, length)
    got = rosbulk._strings(buf, start, length)
    assert got[0] == want[0] and got[1].tolist() == want[1].tolist() and got[1].dtype == np.int32
    assert [got[0][i] for i in got[1]] == [n.rstrip(b"\0").decode("utf-8", "replace") for n in names]
    monkeypatch.setattr(rosbulk, "_MIX", np.uint64(0))  # every long string's key is its last word alone
    collided = rosbulk._strings(buf, start, length)
    assert collided[0] == want[0] and collided[1].tolist() == want[1].tolist()

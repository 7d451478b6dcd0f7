"""Hostile containers: MCAP chunks and bag chunks that expand past what memory holds.

Every bomb is made here, at test time, by streaming compressors (never a
committed blob), and read in a child process under an address-space limit
(``RLIMIT_AS``) and a time limit, through ``certgrid build`` and through
``open_log``: the child exits 1 with one line naming the file and the limit,
no traceback, nothing written, within a few hundred MB.
"""

from __future__ import annotations

import io
import struct
import sys
import zlib
from pathlib import Path

import lz4.frame
import pytest
import ros_recording as rr
import zstandard
from limited import PEAK_LIMIT, assert_refused, run_child
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics
from mcap.stream_reader import StreamReader

from certgrid.readers import InputError, ReadOptions, open_log
from certgrid.readers.mcaplog import MAX_CHUNK_BYTES

#: A bomb expands to this many bytes, twice the child's memory.
BOMB = 3 << 30
PIECE = 1 << 24
MAGIC = b"\x89MCAP0\r\n"


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _message_record(channel_id: int, t: int, payload: bytes) -> bytes:
    return _record(0x05, struct.pack("<HIQQ", channel_id, 0, t, t) + payload)


def _compressed(compression: str, pieces) -> bytes:
    """The pieces streamed through the compressor: never all in memory at once."""
    if compression == "zstd":
        c = zstandard.ZstdCompressor(level=1).compressobj()
        out = [c.compress(p) for p in pieces]
        return b"".join([*out, c.flush()])
    c = lz4.frame.LZ4FrameCompressor()
    out = [c.begin(), *(c.compress(p) for p in pieces)]
    return b"".join([*out, c.flush()])


def _bomb_pieces(total: int):
    """Message records on channel 1 of about ``total`` bytes, one record of zeros a piece."""
    head = _message_record(1, 1_000_000_000, b"")[: 9 + 22]
    body_len = PIECE - len(head)
    record = struct.pack("<BQ", 0x05, 22 + body_len) + head[9:] + bytes(body_len)
    for _ in range(total // PIECE):
        yield record


def _serialize(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return bytes(builder.end())


def _chunk(start: int, end: int, size: int, crc: int, compression: str, data: bytes) -> Chunk:
    return Chunk(
        message_start_time=start,
        message_end_time=end,
        uncompressed_size=size,
        uncompressed_crc=crc,
        compression=compression,
        data=data,
    )


def write_bomb_mcap(
    path: Path, compression: str, *, stated: int | None = None, summary: bool = True, overlap: bool = False
) -> Path:
    """An MCAP file of one chunk of odometry messages (the poses a build reads) whose records
    expand to :data:`BOMB` bytes; the chunk states ``stated`` bytes uncompressed (default: the
    truth).  ``overlap``: a small chunk before it, overlapping it in time (the file is then read in
    log-time order)."""
    size = BOMB // PIECE * PIECE
    text, _md5 = rr.ROS2.generate_msgdef("nav_msgs/msg/Odometry", ros_version=2)
    schema = Schema(id=1, name="nav_msgs/msg/Odometry", encoding="ros2msg", data=text.encode())
    channel = Channel(id=1, topic="/odom", message_encoding="cdr", schema_id=1, metadata={})
    t = 1_000_000_000
    chunks = []  # (chunk, message count)
    if overlap:
        small = _message_record(1, t, bytes(64))
        chunks.append((_chunk(t - 1, t + 1, len(small), zlib.crc32(small), "", small), 1))
    data = _compressed(compression, _bomb_pieces(BOMB))
    chunks.append((_chunk(t, t, size if stated is None else stated, 0, compression, data), size // PIECE))
    head = MAGIC + _serialize(Header(profile="ros2", library="test")) + _serialize(schema) + _serialize(channel)
    body, indexes = head, []
    for chunk, _n in chunks:
        chunk_bytes = _serialize(chunk)
        indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=len(body),
                chunk_length=len(chunk_bytes),
                message_index_offsets={},
                message_index_length=0,
                compression=chunk.compression,
                compressed_size=len(chunk.data),
                uncompressed_size=chunk.uncompressed_size,
            )
        )
        body += chunk_bytes
    body += _serialize(DataEnd(data_section_crc=0))
    out = body
    if summary:
        count = sum(n for _c, n in chunks)
        stats = Statistics(
            message_count=count,
            schema_count=1,
            channel_count=1,
            attachment_count=0,
            metadata_count=0,
            chunk_count=len(chunks),
            message_start_time=min(c.message_start_time for c, _n in chunks),
            message_end_time=max(c.message_end_time for c, _n in chunks),
            channel_message_counts={1: count},
        )
        summary_bytes = _serialize(schema) + _serialize(channel) + b"".join(map(_serialize, indexes))
        out += summary_bytes + _serialize(stats)
        out += _serialize(Footer(summary_start=len(body), summary_offset_start=0, summary_crc=0))
    else:
        out += _serialize(Footer(summary_start=0, summary_offset_start=0, summary_crc=0))
    path.write_bytes(out + MAGIC)
    return path


@pytest.fixture(scope="module")
def bombs(tmp_path_factory) -> dict:
    """The MCAP bombs, made once: (compression, honest or lying, summary or not) -> path."""
    folder = tmp_path_factory.mktemp("bombs")
    made = {}
    for compression in ("zstd", "lz4"):
        made[compression, "honest", True] = write_bomb_mcap(folder / f"{compression}.mcap", compression)
        made[compression, "honest", False] = write_bomb_mcap(
            folder / f"{compression}-nosummary.mcap", compression, summary=False
        )
        made[compression, "lying", True] = write_bomb_mcap(
            folder / f"{compression}-lying.mcap", compression, stated=PIECE
        )
        made[compression, "lying", False] = write_bomb_mcap(
            folder / f"{compression}-lying-nosummary.mcap", compression, stated=PIECE, summary=False
        )
        made[compression, "lying", "overlap"] = write_bomb_mcap(
            folder / f"{compression}-lying-overlap.mcap", compression, stated=PIECE, overlap=True
        )
    return made


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
@pytest.mark.parametrize("summary", [True, False], ids=["summary", "no-summary"])
@pytest.mark.parametrize("mode", ["cli", "open"])
def test_mcap_chunk_over_the_limit_is_refused(tmp_path, bombs, compression, summary, mode):
    path = bombs[compression, "honest", summary]
    assert path.stat().st_size < 20 << 20
    out = tmp_path / "out"
    args = ["build", str(path), "-o", f"{out}/"] if mode == "cli" else [str(path)]
    proc = run_child(mode, *args)
    assert_refused(proc, path, str(MAX_CHUNK_BYTES), "max_chunk_bytes" if mode == "open" else "")
    assert "corrupt" not in proc.stderr
    assert not list(tmp_path.glob("out*"))


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
@pytest.mark.parametrize("layout", [True, False, "overlap"], ids=["summary", "no-summary", "overlapping"])
@pytest.mark.parametrize("mode", ["cli", "open"])
def test_mcap_chunk_expanding_past_its_stated_size_is_refused(tmp_path, bombs, compression, layout, mode):
    path = bombs[compression, "lying", layout]
    out = tmp_path / "out"
    args = ["build", str(path), "-o", f"{out}/"] if mode == "cli" else [str(path)]
    proc = run_child(mode, *args)
    assert_refused(proc, path, f"expands past the {PIECE} bytes it states")
    assert not list(tmp_path.glob("out*"))


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_valid_compressed_mcap_reads_under_the_limits(tmp_path, compression):
    path = rr.write_mcap(tmp_path / "run.mcap", compression=compression)
    proc = run_child("open", str(path))
    assert proc.returncode == 0 and proc.stdout.strip() == "read", proc.stderr
    out = tmp_path / "out"
    proc = run_child("cli", "build", str(path), "-o", f"{out}/")
    assert proc.returncode == 0, proc.stderr
    assert any(out.iterdir())


def test_chunk_limit_is_an_option(tmp_path):
    path = rr.write_mcap(tmp_path / "run.mcap", compression="lz4")
    with pytest.raises(InputError, match="over the limit of 100 bytes") as err:
        list(open_log(str(path), ReadOptions(extra={"max_chunk_bytes": 100})).chunks())
    assert err.value.params == ("max_chunk_bytes",)


def test_crc_of_a_streamed_chunk_is_checked(tmp_path):
    path = rr.write_mcap(tmp_path / "run.mcap", compression="lz4")
    data = bytearray(path.read_bytes())
    crc = struct.pack("<I", _first_chunk_crc(bytes(data)))
    at = data.index(crc)
    data[at : at + 4] = struct.pack("<I", zlib.crc32(b"other"))
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="chunk crc"):
        list(open_log(str(path), ReadOptions()).chunks())


def _first_chunk_crc(data: bytes) -> int:
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if isinstance(record, Chunk):
            return record.uncompressed_crc
    raise AssertionError("no chunk")


# ---------------------------------------------------------------------------
# ROS 1 bags (format 2.0), written here record by record


def _bag_record(fields: dict[str, bytes], data: bytes) -> bytes:
    header = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items())
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def _bag_time(ns: int) -> bytes:
    return struct.pack("<II", ns // 10**9, ns % 10**9)


def _connection(conn: int, topic: str, msgtype: str) -> bytes:
    text, md5 = rr.ROS1.generate_msgdef(msgtype, ros_version=1)
    name = msgtype.replace("/msg/", "/")
    data = b"".join(
        struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v
        for k, v in {
            "topic": topic.encode(),
            "type": name.encode(),
            "md5sum": md5.encode(),
            "message_definition": text.encode(),
        }.items()
    )
    return _bag_record({"op": b"\x07", "conn": struct.pack("<I", conn), "topic": topic.encode()}, data)


def _message_data(conn: int, ns: int, raw: bytes) -> bytes:
    return _bag_record({"op": b"\x02", "conn": struct.pack("<I", conn), "time": _bag_time(ns)}, raw)


def write_bomb_bag(path: Path, *, stated: int | None = None) -> Path:
    """A ROS 1 bag of ros_recording's run (one uncompressed chunk) and a second, lz4 chunk of
    laser scans on ``/scan2`` whose records expand to :data:`BOMB` bytes, stating ``stated``
    (default: the truth)."""
    records = rr.recording(rr.ROS1)
    topics = list(dict.fromkeys((topic, msgtype) for topic, msgtype, _ns, _m in records))
    conn_of = {topic: k for k, (topic, _t) in enumerate(topics)}
    bomb_conn, bomb_ns = len(topics), records[-1][2]
    connections = [_connection(k, topic, msgtype) for k, (topic, msgtype) in enumerate(topics)]
    connections.append(_connection(bomb_conn, "/scan2", "sensor_msgs/msg/LaserScan"))

    # chunk 1: the run, uncompressed, with its index records
    body, offsets = bytearray(b"".join(connections[:-1])), {}
    for topic, msgtype, ns, msg in records:
        offsets.setdefault(conn_of[topic], []).append((ns, len(body)))
        body += _message_data(conn_of[topic], ns, rr.serialize(rr.ROS1, msg, msgtype))
    chunk1 = [(b"none", bytes(body), len(body), offsets)]

    # chunk 2: the bomb, streamed through lz4
    head = connections[-1]
    record_head = _message_data(bomb_conn, bomb_ns, b"")[:-4]
    n = BOMB // PIECE
    raw_len = PIECE - len(record_head) - 4
    one = record_head + struct.pack("<I", raw_len) + bytes(raw_len)
    size = len(head) + n * len(one)
    data = _compressed("lz4", [head, *(one for _ in range(n))])
    bomb_offsets = {bomb_conn: [(bomb_ns, len(head) + k * len(one)) for k in range(n)]}
    chunks = [*chunk1, (b"lz4", data, size if stated is None else stated, bomb_offsets)]

    out = bytearray(b"#ROSBAG V2.0\n")
    bag_header_at = len(out)
    out += bytes(4096)  # the bag header record, written at the end
    infos = []
    for compression, payload, stated_size, index in chunks:
        pos = len(out)
        out += _bag_record({"op": b"\x05", "compression": compression, "size": struct.pack("<I", stated_size)}, payload)
        for conn, entries in index.items():
            data = b"".join(_bag_time(ns) + struct.pack("<I", off) for ns, off in entries)
            fields = {
                "op": b"\x04",
                "ver": struct.pack("<I", 1),
                "conn": struct.pack("<I", conn),
                "count": struct.pack("<I", len(entries)),
            }
            out += _bag_record(fields, data)
        times = [ns for entries in index.values() for ns, _ in entries]
        infos.append((pos, min(times), max(times), {c: len(e) for c, e in index.items()}))
    index_pos = len(out)
    out += b"".join(connections)
    for pos, start, end, counts in infos:
        fields = {
            "op": b"\x06",
            "ver": struct.pack("<I", 1),
            "chunk_pos": struct.pack("<Q", pos),
            "start_time": _bag_time(start),
            "end_time": _bag_time(end),
            "count": struct.pack("<I", len(counts)),
        }
        out += _bag_record(fields, b"".join(struct.pack("<II", c, k) for c, k in counts.items()))
    fields = {
        "op": b"\x03",
        "index_pos": struct.pack("<Q", index_pos),
        "conn_count": struct.pack("<I", len(connections)),
        "chunk_count": struct.pack("<I", len(chunks)),
    }
    header = _bag_record(fields, b"")
    header = header[:-4] + struct.pack("<I", 4096 - len(header)) + bytes(4096 - len(header))
    out[bag_header_at : bag_header_at + 4096] = header
    path.write_bytes(bytes(out))
    return path


@pytest.fixture(scope="module")
def bag_bombs(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("bags")
    return {
        "honest": write_bomb_bag(folder / "bomb.bag"),
        "lying": write_bomb_bag(folder / "lying.bag", stated=PIECE),
    }


def test_bag_bomb_is_a_valid_bag_and_reads_without_its_topic(tmp_path, bag_bombs):
    path = bag_bombs["honest"]
    assert path.stat().st_size < 20 << 20
    proc = run_child("open", str(path), "/scan", "/sonar")
    assert proc.returncode == 0 and proc.stdout.strip() == "read", proc.stderr
    assert proc.peak < PEAK_LIMIT, f"peak {proc.peak >> 20} MiB"
    out = tmp_path / "out"
    proc = run_child("cli", "build", str(path), "--topics", "/scan,/sonar", "-o", f"{out}/")
    assert proc.returncode == 0, proc.stderr
    assert any(out.iterdir())
    assert proc.peak < PEAK_LIMIT, f"peak {proc.peak >> 20} MiB"


@pytest.mark.parametrize("mode", ["cli", "open"])
def test_bag_chunk_over_the_limit_is_refused_when_read(tmp_path, bag_bombs, mode):
    path = bag_bombs["honest"]
    out = tmp_path / "out"
    args = ["build", str(path), "--topics", "/scan2", "-o", f"{out}/"] if mode == "cli" else [str(path), "/scan2"]
    proc = run_child(mode, *args)
    assert_refused(proc, path, "bag chunk at byte", f"over the limit of {MAX_CHUNK_BYTES} bytes")
    assert not list(tmp_path.glob("out*"))


@pytest.mark.parametrize("mode", ["cli", "open"])
def test_bag_chunk_expanding_past_its_stated_size_is_refused(tmp_path, bag_bombs, mode):
    path = bag_bombs["lying"]
    out = tmp_path / "out"
    args = ["build", str(path), "--topics", "/scan2", "-o", f"{out}/"] if mode == "cli" else [str(path), "/scan2"]
    proc = run_child(mode, *args)
    assert_refused(proc, path, f"expands past the {PIECE} bytes it states")
    assert not list(tmp_path.glob("out*"))


@pytest.mark.parametrize("compression", ["bz2", "lz4", None])
def test_bag_chunk_limit_is_an_option(tmp_path, compression):
    path = rr.write_bag1(tmp_path / "run.bag", compression=compression)
    assert len(list(open_log(str(path)).chunks())) > 0
    with pytest.raises(InputError, match="over the limit of 100 bytes") as err:
        list(open_log(str(path), ReadOptions(extra={"max_chunk_bytes": 100})).chunks())
    assert err.value.params == ("max_chunk_bytes",)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_message_or_chunk_over_the_limit_is_refused(tmp_path, storage):
    folder = rr.write_bag2(tmp_path / "bag", storage=storage)
    assert len(list(open_log(str(folder)).chunks())) > 0
    with pytest.raises(InputError, match="over the limit of 100 bytes a (message|chunk) may hold") as err:
        list(open_log(str(folder), ReadOptions(extra={"max_chunk_bytes": 100})).chunks())
    assert err.value.params == ("max_chunk_bytes",)


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_chunk_whose_frame_disagrees_with_its_stated_size_is_refused_before_allocating(compression):
    from certgrid.readers.mcaplog import _inflate

    records = _message_record(1, 1, bytes(1000))
    data = {"zstd": zstandard.compress, "lz4": lz4.frame.compress, "": bytes}[compression](records)
    chunk = _chunk(1, 1, MAX_CHUNK_BYTES, 0, compression, data)  # would be a 1 GiB buffer
    with pytest.raises(ValueError, match=f"chunk of {len(records)} bytes"):
        _inflate(chunk, "run.mcap", MAX_CHUNK_BYTES)
    buf, size = _inflate(
        _chunk(1, 1, len(records), zlib.crc32(records), compression, data), "run.mcap", MAX_CHUNK_BYTES
    )
    assert bytes(buf[:size]) == records


@pytest.mark.parametrize("value", [0, -5, 1.5, "1G", True])
def test_chunk_limit_must_be_a_positive_whole_number(tmp_path, value):
    for path in (rr.write_mcap(tmp_path / "run.mcap"), rr.write_bag1(tmp_path / "run.bag")):
        with pytest.raises(InputError, match="max_chunk_bytes: must be a positive whole number") as err:
            open_log(str(path), ReadOptions(extra={"max_chunk_bytes": value}))
        assert err.value.param == "max_chunk_bytes"


@pytest.mark.parametrize("command", ["build", "info"])
def test_max_chunk_bytes_is_an_option_of_the_commands_that_read_logs(tmp_path, run, command):
    from conftest import SAMPLES

    log = SAMPLES / "corridor.mcap"  # one zstd chunk of 604,152 bytes
    extra = ["-o", f"{tmp_path}/"] if command == "build" else []
    result = run(command, log, "--max-chunk-bytes", 1000, *extra)
    assert result.exit_code == 1 and "over the limit of 1000 bytes" in result.stderr
    assert "(--max-chunk-bytes raises it)" in result.stderr and list(tmp_path.iterdir()) == []
    assert run(command, log, "--max-chunk-bytes", 604152, *extra).exit_code == 0


def test_ros2_bag_whose_mcap_chunk_lies_about_its_size_is_refused(tmp_path, monkeypatch):
    """rosbags decompresses a ROS 2 bag's MCAP storage without a cap: each chunk is first checked to
    expand to no more than it states."""
    import certgrid.readers.rosbag  # noqa: F401

    folder = rr.write_bag2(tmp_path / "bag", storage="mcap")
    (storage,) = folder.glob("*.mcap")
    monkeypatch.setattr(sys.modules[__name__], "BOMB", 64 << 20)  # 64 MiB behind a 1 MiB statement
    write_bomb_mcap(storage, "zstd", stated=1 << 20)
    with pytest.raises(InputError, match=r"corrupt MCAP chunk at byte \d+ \(chunk expands past the 1048576 bytes"):
        open_log(str(folder))

"""A time window of an MCAP log (a part of ``--parts``) reads only the chunks whose messages' log
times (the chunk index) can hold readings stamped inside it, given how far the first pass found
the stamps from the log times; the map is the one every chunk gives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from certgrid.fusion.build import BuildOptions, build_log
from certgrid.readers import ReadOptions, mcaplog, open_log
from certgrid.writers import npz

CORRIDOR_MCAP = Path(__file__).parents[1] / "sample_logs" / "corridor.mcap"
TOML = Path(__file__).parents[1] / "sample_logs" / "corridor.toml"
GATE_OFF = ("robot.min_translation=0", "robot.min_rotation_deg=0")


def rechunked(out: Path, late_ns: int, chunk_size: int = 8 << 10) -> Path:
    """The sample corridor MCAP written again in small chunks, every message logged ``late_ns``
    after its stamp (a recorder's delay)."""
    with open(CORRIDOR_MCAP, "rb") as f, open(out, "wb") as g:
        reader = make_reader(f)
        w = Writer(g, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start(profile="ros2", library="test")
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
            t = max(0, message.log_time + late_ns)
            w.add_message(channels[channel.id], log_time=t, publish_time=t, data=message.data)
        w.finish()
    return out


def _chunks(path: Path) -> int:
    with open(path, "rb") as f:
        return len(make_reader(f).get_summary().chunk_indexes)


def counted_chunks(monkeypatch) -> list[bool]:
    seen: list[bool] = []
    real = mcaplog._reaches
    monkeypatch.setattr(mcaplog, "_reaches", lambda *a: seen.append(real(*a)) or seen[-1])
    return seen


@pytest.mark.parametrize("late_ns", [0, 700_000_000, -300_000_000])
def test_a_window_reads_only_its_chunks(tmp_path, monkeypatch, late_ns):
    path = rechunked(tmp_path / "c.mcap", late_ns)
    assert _chunks(path) >= 8
    whole = open_log(str(path), ReadOptions())
    seen = counted_chunks(monkeypatch)
    for start, end in ((None, 20.0), (20.0, 40.0), (40.0, None)):
        seen.clear()
        part = whole.reopen(ReadOptions(start=start, end=end))
        got = list(part.chunks())
        assert 0 < sum(seen) < len(seen)  # some chunks passed over, unread
        with monkeypatch.context() as m:  # the same window, every chunk read
            m.setattr(mcaplog, "_reaches", lambda *a: True)
            ref = list(open_log(str(path), ReadOptions(start=start, end=end)).chunks())
        assert sum(map(len, got)) == sum(map(len, ref)) > 0
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a.time, b.time)
            np.testing.assert_array_equal(a.range, b.range)


def test_parts_of_a_rechunked_log_give_the_one_process_map(tmp_path):
    path = str(rechunked(tmp_path / "d.mcap", 400_000_000))
    options = dict(config_path=str(TOML), sets=GATE_OFF)
    whole = npz.arrays(build_log(path, BuildOptions(**options)))
    split = npz.arrays(build_log(path, BuildOptions(parts=3, jobs=1, **options)))
    np.testing.assert_allclose(split["log_odds"], whole["log_odds"], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(split["observed"], whole["observed"])


def test_drop_reads_every_chunk(tmp_path, monkeypatch):
    """With clock_jumps 'drop' a reading before the window decides what is dropped in it."""
    path = rechunked(tmp_path / "e.mcap", 0)
    seen = counted_chunks(monkeypatch)
    log = open_log(str(path), ReadOptions(start=20.0, end=40.0, extra={"clock_jumps": "drop"}))
    list(log.chunks())
    assert seen == []  # never asked: every chunk read

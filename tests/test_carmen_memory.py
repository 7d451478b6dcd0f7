"""The CARMEN first pass holds a bounded amount of text and range temporaries, whatever the log's
length: ODOM lines parsed a batch at a time, the range counts a batch of ranges at a time; the
poses, counts and the one-line errors are what one parse of the whole log gives."""

from __future__ import annotations

import numpy as np
import pytest

from certgrid.readers import InputError, ReadOptions, carmen, open_log


def _odom_log(path, n: int, bad: int | None = None):
    """``n`` ODOM lines (one FLASER among them), line ``bad`` (1-based) with a non-number x."""
    lines = []
    for k in range(n):
        x = "oops" if bad is not None and k + 1 == bad else f"{k * 0.01:.3f}"
        lines.append(f"ODOM {x} {k * 0.02:.3f} 0.1 0 0 0 {k * 0.1:.3f} host {k * 0.1:.3f}")
    lines.insert(5, "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 0.55 host 0.55")
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_odom_lines_parsed_in_batches(tmp_path, monkeypatch):
    monkeypatch.setattr(carmen._OdomLines, "BATCH", 7)
    held = []
    extend = carmen._OdomLines.extend

    def watched(self, numbers, texts):
        extend(self, numbers, texts)
        held.append(len(self.texts))

    monkeypatch.setattr(carmen._OdomLines, "extend", watched)
    scan = carmen._Scan(_odom_log(tmp_path / "a.log", 50))
    assert max(held) < 7  # never a whole log's text: one batch at most
    p = np.asarray(scan.poses["ODOM"])
    assert p.shape == (50, 4) and p.dtype == np.float64
    np.testing.assert_array_equal(p[:, 0], [float(f"{k * 0.1:.3f}") for k in range(50)])
    np.testing.assert_array_equal(p[:, 1], [float(f"{k * 0.01:.3f}") for k in range(50)])
    assert scan.counts["ODOM"] == 50 and scan.first_line["ODOM"] == 1


@pytest.mark.parametrize("bad", [3, 20, 50])
def test_a_bad_odom_line_in_any_batch_is_named(tmp_path, monkeypatch, bad):
    monkeypatch.setattr(carmen._OdomLines, "BATCH", 7)
    path = _odom_log(tmp_path / "b.log", 50, bad=bad)
    line = bad + (1 if bad > 5 else 0)  # the FLASER line sits at line 6
    with pytest.raises(InputError, match=rf"b\.log: line {line}: "):
        open_log(path, ReadOptions(pose_source="odom"))


def test_first_bad_odom_line_wins_across_batches(tmp_path, monkeypatch):
    """A batch refused, then a later one with another bad line: the first is named."""
    monkeypatch.setattr(carmen._OdomLines, "BATCH", 4)
    path = tmp_path / "c.log"
    _odom_log(path, 30, bad=9)
    text = path.read_text().splitlines()
    text[25] = text[25].replace(" 0.1 ", " zz ", 1)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match=r"c\.log: line 10: "):
        open_log(str(path), ReadOptions(pose_source="odom"))


def test_range_counts_in_small_batches_count_the_same(tmp_path, monkeypatch):
    lines = [f"FLASER 4 {k % 7 * 0.5} nan -1 85.0 1 2 0 1 2 0 {k}.5 h {k}.5" for k in range(40)]
    path = tmp_path / "d.log"
    path.write_text("\n".join(lines) + "\n")
    whole = carmen._Scan(str(path))
    monkeypatch.setattr(carmen._RangeTally, "BATCH", 5)
    batched = carmen._Scan(str(path))
    assert batched.dropped == whole.dropped == {"NaN range": 40, "negative range": 40}
    np.testing.assert_array_equal(batched.histogram["FLASER"], whole.histogram["FLASER"])


@pytest.mark.parametrize(
    "ranges, coded",
    [
        ([0.0, 1.0, 2.37, 655.35, 12.5], True),  # whole centimetres: uint16
        ([1.234, 2.0], False),  # a millimetre: float32
        ([1.0, float("nan")], False),
        ([1.0, float("inf")], False),
        ([1.0, -0.5], False),
        ([655.36], False),  # past uint16
    ],
)
def test_kept_ranges_in_centimetres_only_where_exact(ranges, coded, monkeypatch):
    monkeypatch.setattr(carmen._Kept, "BLOCK", 1)  # each line a block of its own
    kept = carmen._Kept()
    lines = [np.array(ranges, np.float64).astype(np.float32), np.array([3.5, 0.01, 7.0], np.float32)]
    for k, r in enumerate(lines):
        kept.add(("FLASER", float(k), r, -1.5, 0.5))
    kept.seal()
    assert len(kept.blocks) == 2 and (kept.blocks[0].dtype == np.uint16) == coded
    assert kept.blocks[1].dtype == np.uint16
    got = [reading for _k, reading in kept]
    for (key, _t, r, start, step), want in zip(got, lines):
        assert r.dtype == np.float32 and r.tobytes() == want.tobytes()  # the same float32 bits (NaN too)
        assert (key, start, step) == ("FLASER", -1.5, 0.5)


def test_kept_ranges_taken_across_blocks_are_the_ranges_kept(monkeypatch):
    """Positions over several sealed blocks (centimetres and float32) and the unsealed tail."""
    monkeypatch.setattr(carmen._Kept, "BLOCK", 5)
    rng = np.random.default_rng(0)
    kept, every = carmen._Kept(), []
    for k in range(12):  # lines of 1 to 4 ranges: a block seals once it holds 5 or more
        r = (rng.integers(0, 2000, rng.integers(1, 5)) / (100.0 if k % 3 else 1000.0)).astype(np.float32)
        kept.add(("FLASER", float(k), r, -1.5, 0.5))
        every.append(r)
    every = np.concatenate(every)
    assert (
        len(kept.blocks) >= 3 and len(kept.ranges) > 0 and {b.dtype.name for b in kept.blocks} == {"uint16", "float32"}
    )
    at = np.sort(rng.integers(0, len(every), 40))  # repeats too
    assert kept.take(at).tobytes() == every[at].tobytes()
    assert kept.take(np.arange(len(every))).tobytes() == every.tobytes()
    assert kept.take(np.zeros(0, np.int64)).size == 0


def test_two_decimal_text_ranges_come_back_as_parsed(tmp_path, monkeypatch):
    """Every 2-decimal range text to 655.35 m: float32(float(text)) == float32(cm / 100)."""
    cm = np.arange(65536)
    texts = [f"{c // 100}.{c % 100:02d}" for c in cm]
    parsed = np.array([float(t) for t in texts]).astype(np.float32)
    assert carmen._centimetres(parsed).dtype == np.uint16
    assert carmen._float32_ranges(carmen._centimetres(parsed)).tobytes() == parsed.tobytes()


def test_odom_poses_let_go_of_and_read_again(tmp_path):
    path = _odom_log(tmp_path / "e.log", 30)
    log = carmen.open_carmen(path, ReadOptions())
    assert log.pose_source.startswith("FLASER")
    odom = carmen.open_carmen(path, ReadOptions(pose_source="odom"))
    again = log.reopen(ReadOptions(pose_source="odom"))  # from the first pass, ODOM read again
    np.testing.assert_array_equal(again.poses.time, odom.poses.time)
    np.testing.assert_array_equal(again.poses.x, odom.poses.x)
    assert len(odom.poses.time) == 30

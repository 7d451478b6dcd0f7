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
    add = carmen._OdomLines.add

    def watched(self, n, text):
        add(self, n, text)
        held.append(len(self.texts))

    monkeypatch.setattr(carmen._OdomLines, "add", watched)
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

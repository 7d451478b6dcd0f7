"""A CARMEN log's first pass made by several processes, each over a stretch of its text cut at a
line end (``scan_in_ranges``, what ``--parts N --jobs N`` opens a long log with): the joined pass
is the one pass cell for cell (counts and their order, first lines, poses, the kept readings,
range histograms, PARAMs), and where it cannot be (bad input, carriage returns, a PARAM given
again otherwise, a short log) the one pass is made instead, with its one-line error."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
import ros_recording as rr

from certgrid.fusion.build import BuildOptions, build_log
from certgrid.readers import InputError, ReadOptions, carmen, open_log
from certgrid.writers import npz


def _flaser(k: int) -> str:
    ranges = " ".join(f"{1.0 + 0.01 * ((k * 7 + i) % 300):.2f}" for i in range(180))
    if k % 11 == 0:
        ranges = ranges.replace("1.00", "nan", 1)
    x, y, th = 0.05 * k, 0.02 * k, 0.001 * k
    return f"FLASER 180 {ranges} {x:.3f} {y:.3f} {th:.4f} {x:.3f} {y:.3f} {th:.4f} {k * 0.2:.3f} host {k * 0.2:.3f}"


def _lines(n: int = 400) -> list[str]:
    out = ["# CARMEN Logfile", "PARAM robot_front_laser_max 50.0 nohost 0"]
    for k in range(n):
        out.append(f"ODOM {0.05 * k:.3f} {0.02 * k:.3f} 0.1 0 0 0 {k * 0.2 + 0.1:.3f} host {k * 0.2:.3f}")
        out.append(_flaser(k))
        if k % 50 == 7:
            out.append(f"NEFF {k} 1 2 host {k}")
        if k == 300:
            out.append("# a comment late in the log")
    return out


def _state(scan: carmen._Scan) -> dict:
    """Every field of a first pass, comparable with ==."""
    d = dict(vars(scan))
    kept = d.pop("kept")
    names = ("ends", "keys", "times", "starts", "steps")
    d["kept"] = None if kept is None else {n: bytes(getattr(kept, n)) for n in names}
    if kept is not None:
        d["kept"]["ranges"] = b"".join(reading[2].tobytes() for _k, reading in kept)
    d["poses"] = {k: np.asarray(v).tolist() for k, v in d["poses"].items()}
    d["histogram"] = {k: v.tolist() for k, v in d["histogram"].items()}
    d["first"] = repr(d["first"])
    d["order"] = (list(scan.counts), list(scan.params), list(scan.first_line))
    return d


@pytest.fixture
def split_small(monkeypatch):
    monkeypatch.setattr(carmen, "SPLIT_BYTES", 0)


@pytest.mark.parametrize("jobs", [2, 3])
@pytest.mark.parametrize("gz", [False, True])
def test_joined_first_pass_is_the_one_pass(tmp_path, split_small, jobs, gz):
    path = rr.write_carmen(tmp_path / ("a.log.gz" if gz else "a.log"), gz=gz, lines=_lines())
    one = carmen._Scan(str(path))
    joined = carmen.scan_in_ranges(str(path), jobs)
    assert joined is not None
    assert _state(joined) == _state(one)
    assert one.counts["FLASER"] == 400 and one.counts["ODOM"] == 400


def test_ros_style_lines_join_too(tmp_path, split_small):
    """ROBOTLASER1, SONAR and ODOM lines (the test recording's CARMEN log)."""
    lines = rr.carmen_lines()
    path = rr.write_carmen(tmp_path / "b.log", lines=lines + lines[3:])
    assert _state(carmen.scan_in_ranges(str(path), 2)) == _state(carmen._Scan(str(path)))


def test_a_param_given_again_otherwise_in_a_later_stretch(tmp_path, split_small):
    lines = _lines()
    path = rr.write_carmen(tmp_path / "c.log", lines=[*lines, "PARAM robot_front_laser_max 50.0 nohost 0"])
    same = carmen.scan_in_ranges(str(path), 2)
    assert same is not None and _state(same) == _state(carmen._Scan(str(path)))
    path = rr.write_carmen(tmp_path / "d.log", lines=[*lines, "PARAM robot_front_laser_max 30.0 nohost 0"])
    assert carmen.scan_in_ranges(str(path), 2) is None  # the one pass says which came last


def test_carriage_returns_and_short_logs_take_one_pass(tmp_path, monkeypatch):
    path = tmp_path / "e.log"
    path.write_bytes("\r\n".join(_lines()).encode() + b"\r\n")
    monkeypatch.setattr(carmen, "SPLIT_BYTES", 0)
    assert carmen.scan_in_ranges(str(path), 2) is None
    monkeypatch.setattr(carmen, "SPLIT_BYTES", path.stat().st_size + 1)
    path.write_text("\n".join(_lines()) + "\n")
    assert carmen.scan_in_ranges(str(path), 2) is None


@pytest.mark.parametrize("where", [10, 700])
def test_bad_input_in_a_stretch_is_the_one_pass_error(tmp_path, split_small, where):
    lines = _lines()
    lines[where] = "FLASER 180 1.0 x"  # too few fields
    path = rr.write_carmen(tmp_path / "f.log", lines=lines)
    with pytest.raises(InputError) as one:
        open_log(str(path), ReadOptions())
    with pytest.raises(InputError) as split:
        open_log(str(path), ReadOptions(extra={"scan_jobs": 2}))
    assert str(split.value) == str(one.value) and f"line {where + 1}:" in str(one.value)


def test_corrupt_gzip_is_the_one_pass_error(tmp_path, split_small):
    data = gzip.compress(("\n".join(_lines()) + "\n").encode())
    path = tmp_path / "g.log.gz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as one:
        open_log(str(path), ReadOptions())
    with pytest.raises(InputError) as split:
        open_log(str(path), ReadOptions(extra={"scan_jobs": 2}))
    assert str(split.value) == str(one.value) and "gzip" in str(one.value)


def test_parts_with_a_split_first_pass_give_the_one_process_map(tmp_path, monkeypatch):
    monkeypatch.setattr(carmen, "SPLIT_BYTES", 0)
    used = []
    real = carmen.scan_in_ranges
    monkeypatch.setattr(carmen, "scan_in_ranges", lambda path, jobs: used.append(jobs) or real(path, jobs))
    path = str(rr.write_carmen(tmp_path / "h.log", lines=_lines()))
    whole = npz.arrays(build_log(path, BuildOptions(max_range=20.0)))
    split = build_log(path, BuildOptions(max_range=20.0, parts=2, jobs=2))
    assert used == [2] and split.info["engine"]["parts"] == 2
    arrays = npz.arrays(split)
    np.testing.assert_allclose(arrays["log_odds"], whole["log_odds"], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(arrays["observed"], whole["observed"])

"""A CARMEN log built in parts reads its first pass once: each part opens its window from the
build's opened log (``Log.reopen``), and a log too big to keep re-reads only up to its window,
parsing only the lines inside it.  The maps are the maps of opening each part afresh."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import ros_recording as rr

from certgrid.fusion import parts
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.prepare import prepare_build
from certgrid.readers import carmen

GATE_OFF = ("robot.min_translation=0", "robot.min_rotation_deg=0")


@pytest.fixture
def carmen_log(tmp_path):
    path = tmp_path / "run.log"
    path.write_text("\n".join(rr.carmen_lines()) + "\n")
    return path


@pytest.fixture
def counted(monkeypatch):
    """How often a CARMEN log's first pass runs, and how many reading lines are parsed."""
    seen = {"scans": 0, "parsed": 0}
    scan, parse = carmen._Scan, carmen.parse_line

    def counting_scan(path):
        seen["scans"] += 1
        return scan(path)

    def counting_parse(where, tokens):
        seen["parsed"] += tokens[0] in carmen.READING_LINES
        return parse(where, tokens)

    monkeypatch.setattr(carmen, "_Scan", counting_scan)
    monkeypatch.setattr(carmen, "parse_line", counting_parse)
    return seen


@pytest.mark.parametrize("keep", [True, False], ids=["kept", "read again"])
def test_parts_read_the_first_pass_once_and_give_the_same_map(carmen_log, counted, monkeypatch, keep):
    if not keep:
        monkeypatch.setattr(carmen, "KEEP_BYTES", 0)
    options = BuildOptions(method="bayes", parts=3, max_range=10.0, resolution=0.1)
    reused = build_log(str(carmen_log), options)
    assert counted["scans"] == 1
    monkeypatch.setattr(parts, "_part_prepared", prepare_build)  # each part opens the log afresh
    fresh = build_log(str(carmen_log), options)
    assert counted["scans"] == 1 + 1 + 2 * 3  # the parent, then each part for its box and its map
    assert np.array_equal(reused.occupancy, fresh.occupancy)
    assert reused.info["readings"] == fresh.info["readings"]


def test_a_window_read_again_parses_only_its_lines(carmen_log, counted, monkeypatch):
    monkeypatch.setattr(carmen, "KEEP_BYTES", 0)
    log = carmen.open_carmen(str(carmen_log), carmen.ReadOptions())
    lines = len([1 for t in rr.carmen_lines() if t.split()[0] in carmen.READING_LINES])
    assert counted["parsed"] == lines  # the first pass
    whole = [c for c in log.chunks()]
    assert counted["parsed"] == 2 * lines
    span = float(whole[-1].time.max() - whole[0].time.min())
    early = log.reopen(carmen.ReadOptions(end=span / 4))
    counted["parsed"] = 0
    got = np.concatenate([c.time for c in early.chunks()])
    assert 0 < counted["parsed"] < lines / 2  # the lines after the window are not even read
    assert np.array_equal(got, np.concatenate([c.time for c in whole])[: len(got)])
    assert got.max() < whole[0].time.min() + span / 4


def test_a_log_with_unusable_stamps_in_parts_is_its_one_build(tmp_path):
    """Its stamps repaired (scan k at k s) once, when first opened: each part's window is cut on
    the repaired times, as one build's is."""
    lines = []
    for line in rr.carmen_lines():
        tokens = line.split()
        if tokens[0] == "ODOM":
            continue  # the laser lines carry the poses
        if tokens[0] in carmen.READING_LINES:
            tokens[-1] = tokens[-3] = "7.5"  # one stamp for every line
        lines.append(" ".join(tokens))
    path = tmp_path / "still.log"
    path.write_text("\n".join(lines) + "\n")
    options = BuildOptions(method="bayes", max_range=10.0, resolution=0.1, sets=GATE_OFF)
    one = build_log(str(path), options)
    assert one.info["time_stamps"]["usable"] is False
    split = build_log(str(path), dataclasses.replace(options, parts=3))
    assert np.array_equal(one.occupancy, split.occupancy)
    assert one.info["readings"]["used"] == split.info["readings"]["used"] > 0


@pytest.mark.parametrize("name", ["corridor.bag", "corridor_ros2"])  # the sample MCAP is one chunk
def test_a_ros_window_decodes_only_the_blocks_it_may_hold(name, monkeypatch):
    """Reading a window of a ROS log (a part), blocks whose header stamps all lie outside it are
    not decoded; the readings are those of decoding every block."""
    from certgrid.readers import ReadOptions, open_log, roslog

    path = str(Path(__file__).resolve().parents[1] / "sample_logs" / name)
    whole = open_log(path)
    calls = {"decoded": 0}
    decode = roslog.decode_readings

    def counting(*args, **kwargs):
        calls["decoded"] += len(args[2])
        return decode(*args, **kwargs)

    monkeypatch.setattr(roslog, "decode_readings", counting)
    window = whole.reopen(ReadOptions(start=10.0, end=20.0))
    got = [c for c in window.chunks()]
    skipped = calls["decoded"]
    calls["decoded"] = 0
    monkeypatch.setattr(roslog, "_may_hold", lambda *a: True)  # every block decoded
    every = [c for c in window.chunks()]
    assert 0 < skipped < calls["decoded"]
    for field in ("time", "sensor", "range", "bearing"):
        a = np.concatenate([getattr(c, field) for c in got])
        b = np.concatenate([getattr(c, field) for c in every])
        assert np.array_equal(a, b), field
    assert len(a) > 0


def test_a_window_is_opened_once_for_its_box_and_its_map(carmen_log, monkeypatch):
    """Both rounds of a part (what it saw, its map) build from one opening of its window where
    the same process makes both (here: all of them), and the map is the map of opening it twice."""
    opened = []
    real = carmen._open_scanned
    monkeypatch.setattr(carmen, "_open_scanned", lambda *a: opened.append(a[2]) or real(*a))
    options = BuildOptions(method="bayes", parts=3, max_range=10.0, resolution=0.1)
    once = build_log(str(carmen_log), options)
    assert len(opened) == 1 + 3  # the build, then each window once
    assert parts._OPENED == {}  # nothing kept past the build
    monkeypatch.setattr(parts, "_OPENED", type("Forgetful", (dict,), {"__setitem__": lambda *a: None})())
    twice = build_log(str(carmen_log), options)
    assert len(opened) == 4 + 1 + 2 * 3
    assert np.array_equal(once.occupancy, twice.occupancy)
    assert once.info["readings"] == twice.info["readings"]

"""The logs a build reads: a log's format sniffed from its bytes over its name, bad logs
failing with one line that names the file (and line), MCAP files never finished, CARMEN
counts that do not match their lines, readings across a pose gap dropped and counted, clock
jumps sorted or dropped (and counted without keeping per-reading arrays), and --pose-source
applied to the --poses log."""

from __future__ import annotations

import json
import shutil
import struct

import numpy as np
import pytest
import ros_recording as rr
from conftest import (
    GATE_OFF_TOML,
    MURPHY_TOML,
    SAMPLES,
    SONAR_TOML,
    TIAGO,
    TIAGO_SONARS,
    files_in,
    one_line,
    one_line_error,
    write,
)
from test_readers_mcap import assert_recording

from certgrid.fusion.pipeline import POSE_GAP
from certgrid.readers import InputError, open_log, sniff
from certgrid.readers.base import JUMP_DROPPED
from certgrid.readers.csvlog import accepts as csv_accepts

BAD_LOGS = [
    ("time,x,y,sensor,range\n0,0,0,s0,1\n", "line 1: pose column 'yaw' missing"),
    ("x,y,yaw\n0,0,0\n", "line 1: no 'time' column"),
    ("time,x,y,yaw,sensor,range\n0,0,0,0,s0,abc\n", "line 2: column 'range': 'abc' is not a number"),
    ("time,x,y,yaw,sensor,range\n0,0,0,0,,\n1,0,0,0,s0,nan\n", "line 3: column 'range': nan is not a valid range"),
    ("time,x,y,yaw,sensor,range\n0,0,0,0,,\n1,0,0,0,s0,-1\n", "line 3: column 'range': -1.0 is not a valid range"),
    ("time,sensor,range\n0,s0,1\n", "holds no robot poses (a CSV log keeps them in rows of time, x, y, yaw)"),
    (
        "time,x,y,yaw,sensor,range\n0,0,0,0,,\n1,0,0,0,,\n5,,,,s0,1\n",
        "no reading falls inside the pose track's time span",
    ),
    ("time,x,y,yaw,sensor,range\n0,0,0,0,s9,1\n", "sensor 's9' (line 2) is not configured"),
    ("time,x,y,yaw\n0,0,0,0\n", "the log holds no range readings"),
    ("", "file is empty"),
]


@pytest.mark.parametrize("text,message", BAD_LOGS)
def test_bad_logs_fail_with_one_line_and_no_output(tmp_path, run, text, message):
    cfg = write(tmp_path / "m.toml", MURPHY_TOML)
    log = write(tmp_path / "bad.csv", text)
    r = run("build", log, "--config", cfg, "-o", f"{tmp_path}/out/")
    assert r.exit_code == 1, r.output
    assert message in r.stderr
    assert str(log) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert files_in(tmp_path / "out") == []


def test_a_binary_log_named_csv_goes_to_its_reader(run, tmp_path):
    for magic in (b"\x89MCAP0\r\n", b"#ROSBAG V2.0\n", b"\x1f\x8b\x08\x00", b"SQLite format 3\x00"):
        assert not csv_accepts("log.csv", magic + b"\x00" * 32)
    assert csv_accepts("log.csv", b"time,x,y,yaw\n") and csv_accepts("log.csv", b"\xff\xfe")
    shutil.copy(SAMPLES / "corridor.mcap", tmp_path / "mc.csv")
    shutil.copy(SAMPLES / "corridor.bag", tmp_path / "b1.csv")
    assert sniff(str(tmp_path / "mc.csv")).name == "mcap" and sniff(str(tmp_path / "b1.csv")).name == "rosbag"
    toml = SAMPLES / "corridor.toml"
    assert run("build", tmp_path / "mc.csv", "-c", toml, "-f", "npz", "-o", f"{tmp_path}/a/", "-q").exit_code == 0
    assert run("build", SAMPLES / "corridor.mcap", "-c", toml, "-f", "npz", "-o", f"{tmp_path}/b/", "-q").exit_code == 0
    a, b = np.load(tmp_path / "a" / "mc.npz"), np.load(tmp_path / "b" / "corridor.npz")
    np.testing.assert_array_equal(a["occupancy"], b["occupancy"])


def record_offsets(data: bytes) -> list[tuple[int, int]]:
    """(offset, opcode) of every top-level record after the magic."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, opcode))
        pos += 9 + length
    return out


@pytest.mark.parametrize("chunked", [True, False])
def test_an_mcap_cut_at_a_record_boundary_is_streamed(tmp_path, chunked):
    full = rr.write_mcap(tmp_path / "full.mcap", chunked=chunked)
    data = full.read_bytes()
    data_end = next(pos for pos, op in record_offsets(data) if op == 0x0F)  # DataEnd: all data before it
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:data_end])
    assert_recording(open_log(str(cut)))
    # Cut after the DataEnd record, in the summary, or before the closing magic: still every
    # record of the data section.
    for end in [pos for pos, _op in record_offsets(data)[-3:]] + [len(data) - 8]:
        cut.write_bytes(data[:end])
        assert_recording(open_log(str(cut)))


def test_an_mcap_cut_inside_a_record_says_so(run, tmp_path):
    full = rr.write_mcap(tmp_path / "full.mcap")
    data = full.read_bytes()
    offsets = [p for p, _op in record_offsets(data)]
    k = [op for _p, op in record_offsets(data)].index(0x06)  # the first chunk
    pos, after = offsets[k], offsets[k + 1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: (pos + after) // 2])
    with pytest.raises(
        InputError,
        match=r"cut\.mcap: truncated or corrupt MCAP \(the file ends inside a record: "
        rf"the chunk record at byte {pos} has \d+ bytes, the file only \d+ of them\)",
    ):
        open_log(str(cut))
    cut.write_bytes(data[: pos + 4])
    with pytest.raises(InputError, match="the file ends inside a record: the last 4 bytes"):
        open_log(str(cut))
    one_line_error(run("build", cut, "-o", f"{tmp_path}/m/"), "the file ends inside a record")
    assert not (tmp_path / "m").exists() or files_in(tmp_path / "m") == []


def test_a_flaser_count_that_does_not_match_its_line_is_refused(run, tmp_path):
    tail = ["1.0", "2.0", "0.5", "1.0", "2.0", "0.5", "10.0", "host", "10.0"]
    good = " ".join(["FLASER", "180", *["2.5"] * 180, *tail])
    log = write(tmp_path / "run.log", good + "\n" + " ".join(["FLASER", "0", *["2.5"] * 180, *tail]) + "\n")
    with pytest.raises(
        InputError,
        match=r"run\.log: line 2: FLASER num_readings 0 does not match the line: "
        r"189 fields follow its 0 ranges, where at most 9 belong",
    ):
        open_log(str(log))
    one_line_error(run("build", log, "-o", f"{tmp_path}/m/"), "line 2: FLASER num_readings 0 does not match")
    write(tmp_path / "ok.log", good + "\n" + " ".join(["RLASER", "180", *["2.5"] * 180, *tail[:7]]) + "\n")
    assert open_log(str(tmp_path / "ok.log")).reading_count == 360  # host and logger_time may be left out


def test_readings_across_a_pose_gap_are_dropped_and_counted(tmp_path, run):
    rows = ["time,x,y,yaw,sensor,range", "0,0,0,0,,", "1,0.5,0,0,,", "11,5,0,0,,", "12,5.5,0,0,,"]
    rows += [f"{t},,,,s0,1.5" for t in (0.5, 0.7, 5.0, 6.0, 11.5)]
    log = write(tmp_path / "gap.csv", "\n".join(rows) + "\n")
    cfg = write(tmp_path / "gap.toml", SONAR_TOML + GATE_OFF_TOML)
    res = run("build", log, "-c", cfg, "--max-pose-gap", "2", "-o", f"{tmp_path}/a/", "-q")
    assert res.exit_code == 0, res.output
    readings = json.loads((tmp_path / "a" / "gap.json").read_text())["readings"]
    assert readings["used"] == 3 and readings["discarded"] == {POSE_GAP: 2} == {"pose gap over max_pose_gap": 2}
    res = run("build", log, "-c", cfg, "--max-pose-gap", "2", "-o", f"{tmp_path}/c/", "-f", "json")
    assert "(dropped: 2 pose gap over --max-pose-gap)" in res.stderr  # the summary says it as the option
    res = run("build", log, "-c", cfg, "-o", f"{tmp_path}/b/", "-q")
    assert json.loads((tmp_path / "b" / "gap.json").read_text())["readings"]["used"] == 5


@pytest.mark.parametrize("mode", ["sort", "drop"])
def test_clock_jumps_are_sorted_or_dropped_and_reported(tmp_path, run, mode):
    log = write(
        tmp_path / "jump.csv",
        "time,x,y,yaw,sensor,range\n0,1,3,0,,\n5,2,3,0,,\n1,,,,s0,1.0\n3,,,,s0,1.2\n2,,,,s0,1.1\n4,,,,s0,1.3\n",
    )
    write(tmp_path / "jump.toml", SONAR_TOML + GATE_OFF_TOML)
    res = run("build", log, "--clock-jumps", mode, "-o", f"{tmp_path}/out/", "-f", "json")
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "out" / "jump.json").read_text())
    if mode == "sort":
        assert report["readings"]["used"] == 4 and report["reader"]["reordered"] == 1
        assert "1 reading put back in time order after clock jumps" in res.stderr
    else:
        assert report["readings"]["used"] == 3
        assert report["reader"]["skipped"] == {JUMP_DROPPED: 1} == {"clock jumped backwards (clock_jumps='drop')": 1}
        assert "1 clock jumped backwards (--clock-jumps drop)" in res.stderr


@pytest.mark.parametrize("mode", ["sort", "drop"])
def test_csv_first_pass_counts_jumps_holding_one_block_of_records(tmp_path, mode):
    """The CSV first pass counts each sensor's readings after a jump back as it goes; a window
    covering the whole log counts them from the kept records and gives the same counts.  Neither
    holds more than one block of records in memory (the rest spill to a file, when there are more)."""
    from certgrid.readers import ReadOptions, csvlog, open_log

    rows = "time,x,y,yaw,sensor,range\n0,1,3,0,,\n9,2,3,0,,\n"
    rows += "".join(
        f"{t},,,,{s},1.0\n"
        for t, s in [(1, "a"), (3, "a"), (2, "a"), (1.5, "b"), (2.5, "a"), (1.2, "b"), (4, "a"), (3.9, "a")]
    )
    log = write(tmp_path / "jumps.csv", rows)
    extra = {"clock_jumps": mode}
    kept = []
    real_scan = csvlog._Scan

    def spy(*args, **kw):
        scan = real_scan(*args, **kw)
        kept.append((len(scan.kept.time), scan.kept.spilled))  # records in memory, records spilled
        return scan

    csvlog._Scan, block = spy, csvlog._Kept.BLOCK
    csvlog._Kept.BLOCK = 3  # blocks of 3 records: 6 of the 8 readings spill
    try:
        plain = open_log(str(log), ReadOptions(extra=extra))
        windowed = open_log(str(log), ReadOptions(start=0.0, end=100.0, extra=extra))
    finally:
        csvlog._Scan, csvlog._Kept.BLOCK = real_scan, block
    assert kept == [(2, 6), (2, 6)]
    for opened in (plain, windowed):
        assert opened.reading_count == (8 if mode == "sort" else 4)
        assert opened.reordered == (4 if mode == "sort" else 0)
        assert opened.skipped == ({} if mode == "sort" else {JUMP_DROPPED: 4})


@pytest.mark.skipif(not TIAGO.is_dir(), reason="../shared/realdata/tiago-ros1 is not on this machine")
def test_pose_source_applies_to_the_poses_log(tmp_path, run):
    cfg = write(tmp_path / "tiago.toml", TIAGO_SONARS)
    base = ["build", TIAGO / "sonar.bag", "-c", cfg, "--poses", TIAGO / "odometry.bag", "-o", f"{tmp_path}/out/"]
    res = run(*base, "--pose-source", "/mobile_base_controller/odom")
    assert res.exit_code == 1  # the two recordings do not overlap in time: found, then refused
    assert one_line(res).startswith(f"certgrid: {TIAGO / 'sonar.bag'}: no reading falls inside the pose track's")
    res = run(*base, "--pose-source", "/nope")
    assert one_line(res) == (
        f"certgrid: {TIAGO / 'odometry.bag'}: pose source /nope is not a pose topic of "
        f"the log (candidates: /mobile_base_controller/odom)"
    )
    assert files_in(tmp_path / "out") == []


def test_a_repeated_column_is_refused(tmp_path, run):
    twice = write(tmp_path / "t.csv", "time,x,y,yaw,time\n0,0,0,0,1\n")
    res = run("build", twice, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and "line 1: column 'time' appears more than once" in res.stderr
    assert files_in(tmp_path / "out") == []


def test_sensors_a_robot_preset_has_are_pointed_to_it(tmp_path, run):
    """The corridor's sonars without their config: the one line names the tables, and the preset that has
    sensors of those names; a sensor no preset has gets no such hint."""
    log = tmp_path / "run.csv"
    log.write_text((SAMPLES / "corridor.csv").read_text())
    res = run("build", log, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and res.stderr.count("\n") == 1
    assert "[sensors.sonar0]" in res.stderr and "or use --robot NAME (pioneer3dx has such sensors))" in res.stderr
    assert "sensors 'sonar0', 'sonar1', ... and 'sonar15' (16 in all) are not configured" in res.stderr
    assert "add kind, x, y, yaw_deg, max_range, and half_angle_deg for a sonar or infrared, to" in res.stderr
    other = tmp_path / "other.csv"
    other.write_text("time,x,y,yaw,sensor,range\n0,0,0,0,s9,1\n")
    res = run("build", other, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and "--robot" not in res.stderr

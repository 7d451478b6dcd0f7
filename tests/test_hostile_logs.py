"""Hostile text logs, configs and inputs: bounded in memory and time, refused in one line.

Each bomb is generated here by streaming writers (nothing committed), and each case runs
``certgrid`` in a child process under an address-space limit (``resource.setrlimit``) and a
time limit, then checks: exit code 1, stderr exactly one line ``certgrid: ...`` with no
traceback, nothing written to the output folder, and the child's peak memory.
"""

from __future__ import annotations

import gzip
import os
import time
from pathlib import Path

import pytest
from conftest import CORRIDOR, files_in
from limited import assert_refused, run_child

from certgrid.readers import MAX_ANGLE
from certgrid.readers.carmen import MAX_LINE
from certgrid.readers.config import MAX_CONFIG_BYTES, MAX_NESTING

#: The address space a child may use (bytes): far below what any bomb expands to.
MEMORY = 1 << 30


def refused(out: Path, *args, needs: tuple[str, ...] = (), feed: str | None = None) -> str:
    """Assert ``certgrid ARGS`` fails with one line holding ``needs``, writing nothing into ``out``."""
    out.mkdir(exist_ok=True)
    line = assert_refused(run_child("cli", *args, feed=feed, memory=MEMORY), None, *needs)
    assert line.startswith("certgrid: "), line
    assert files_in(out) == []
    return line


def build(tmp_path: Path, log, *extra, needs: tuple[str, ...] = (), feed: str | None = None) -> str:
    out = tmp_path / "out"
    return refused(out, "build", log, *extra, "-o", f"{out}/", needs=needs, feed=feed)


# ----------------------------------------------------------------------------
# Files that are not regular files


def test_a_fifo_as_the_log_is_refused(tmp_path):
    fifo = tmp_path / "log.csv"
    os.mkfifo(fifo)
    build(tmp_path, fifo, "--robot", "pioneer3dx", needs=("named pipe", str(fifo)))


def test_dev_stdin_from_a_pipe_is_refused_and_dash_reads_it(tmp_path):
    text = CORRIDOR.read_text()
    build(tmp_path, "/dev/stdin", "--robot", "pioneer3dx", needs=("named pipe", "'-'"), feed=text)
    out = tmp_path / "dash"
    child = run_child("cli", "build", "-", "--robot", "pioneer3dx", "-o", f"{out}/", "-q", feed=text)
    assert child.returncode == 0, child.stderr
    assert files_in(out)


def test_standard_input_over_its_limit_is_refused_naming_the_option(tmp_path):
    text = CORRIDOR.read_text()
    limit = len(text.encode()) - 1
    line = build(
        tmp_path, "-", "--robot", "pioneer3dx", "--max-stdin-bytes", limit, needs=("<stdin>", f"{limit:,}"), feed=text
    )
    assert "--max-stdin-bytes" in line


@pytest.mark.parametrize("device", ["/dev/zero", "fifo"])
def test_a_device_or_fifo_as_the_config_is_refused(tmp_path, device):
    if device == "fifo":
        device = tmp_path / "robot.toml"
        os.mkfifo(device)
    build(tmp_path, CORRIDOR, "-c", device, needs=(str(device), "not a regular config file"))


def test_a_config_over_the_size_limit_is_refused(tmp_path):
    cfg = tmp_path / "big.toml"
    with open(cfg, "w") as f:
        line = "# " + "x" * 1021 + "\n"
        for _ in range(MAX_CONFIG_BYTES // len(line) + 2):
            f.write(line)
    build(tmp_path, CORRIDOR, "-c", cfg, needs=(str(cfg), "larger than 10 MB"))


# ----------------------------------------------------------------------------
# CARMEN: long lines and many comments


def _gzip_member(data: bytes) -> bytes:
    return gzip.compress(data, compresslevel=9, mtime=0)


def test_a_gzip_carmen_log_of_one_4_gb_line_is_refused_at_its_line(tmp_path):
    """A 4 MB file: one ODOM line, then 4 GiB without a newline (gzip members repeated)."""
    log = tmp_path / "run.log.gz"
    block = _gzip_member(b"1" * (16 << 20))
    with open(log, "wb") as f:
        f.write(_gzip_member(b"ODOM 0 0 0 0 0 0 1 host 1\n"))
        for _ in range(256):
            f.write(block)
    assert log.stat().st_size < 8 << 20
    build(tmp_path, log, needs=(str(log), "line 2", "longer than 1 MB"))  # within the child's time limit


def test_a_gzip_carmen_log_damaged_inside_says_its_gzip_data_is_corrupt(tmp_path):
    """Bytes overwritten inside the deflate stream: the text it gives reads as a bad line, but the
    error names the damage (the check sum at the stream's end), not the line's format."""
    import ros_recording as rr

    text = "\n".join(rr.carmen_lines() * 200) + "\n"  # 2 MB: read in blocks, the damage before the end
    data = bytearray(gzip.compress(text.encode(), compresslevel=0, mtime=0))  # stored: the text as it is
    at = data.index(b"ROBOTLASER1", len(data) // 4) + 14
    data[at : at + 8] = b"x" * 8  # inside a line's numbers
    log = tmp_path / "run.log.gz"
    log.write_bytes(bytes(data))
    with pytest.raises(OSError, match="CRC check failed"):  # the damage is real: gzip itself refuses it
        gzip.decompress(bytes(data))
    build(tmp_path, log, needs=(str(log), "corrupt gzip data", "the text it gives fails at line"))


def test_a_plain_carmen_line_over_the_limit_is_refused(tmp_path):
    log = tmp_path / "run.log"
    with open(log, "w") as f:
        f.write("ODOM 0 0 0 0 0 0 1 host 1\nODOM " + "1" * (MAX_LINE + 10) + "\n")
    build(tmp_path, log, needs=(str(log), "line 2", "longer than 1 MB"))


def test_comment_lines_are_streamed(tmp_path):
    """256 MiB of comment lines (16 MiB in the file) are counted, never held."""
    log = tmp_path / "run.log.gz"
    block = _gzip_member(b"# a comment line of a CARMEN log\n" * ((1 << 20) // 33))
    with open(log, "wb") as f:
        f.write(_gzip_member(b"# CARMEN Logfile\nODOM 0 0 0 0 0 0 1 host 1\n"))
        for _ in range(256):
            f.write(block)
    build(tmp_path, log, needs=(str(log),))


# ----------------------------------------------------------------------------
# CSV: a wide header parses in linear time


def test_a_40000_column_csv_header_is_parsed_in_linear_time(tmp_path):
    log = tmp_path / "wide.csv"
    cols = ["time", "x", "y", "yaw", *(f"c{i}" for i in range(40_000)), "c0"]
    log.write_text(",".join(cols) + "\n" + ",".join(["0"] * len(cols)) + "\n")
    start = time.monotonic()
    build(tmp_path, log, needs=(str(log), "line 1", "'c0' appears more than once"))
    assert time.monotonic() - start < 20


def test_a_csv_line_of_128_mb_is_refused_at_its_line(tmp_path):
    """One 128 MiB row of commas: refused at its line, never held (the child has 1 GiB)."""
    log = tmp_path / "long.csv"
    with open(log, "w") as f:
        f.write("time,x,y,yaw\n0,0,0,0\n")
        block = "," * (16 << 20)
        for _ in range(8):
            f.write(block)
    build(tmp_path, log, needs=(str(log), "line 3", "longer than 1 MB"))


def test_a_wide_header_without_time_is_named_briefly(tmp_path):
    log = tmp_path / "wide.csv"
    log.write_text(",".join(f"c{i}" for i in range(40_000)) + "\n0\n")
    line = build(tmp_path, log, needs=("no 'time' column", "39990 more"))
    assert len(line) < 500


# ----------------------------------------------------------------------------
# Deep nesting in configs and --set


def _deep(kind: str, depth: int) -> str:
    return "[" * depth + "]" * depth if kind == "array" else "{a = " * depth + "1" + "}" * depth


@pytest.mark.parametrize("kind", ["array", "inline table"])
def test_deeply_nested_config_is_refused(tmp_path, kind):
    cfg = tmp_path / "deep.toml"
    cfg.write_text(f"[grid]\nbounds = {_deep(kind, 3000)}\n")
    build(tmp_path, CORRIDOR, "-c", cfg, needs=(str(cfg), "3000 deep", f"at most {MAX_NESTING}"))


@pytest.mark.parametrize("kind", ["array", "inline table"])
def test_deeply_nested_set_is_refused(tmp_path, kind):
    build(tmp_path, CORRIDOR, "--set", f"grid.bounds={_deep(kind, 3000)}", needs=("--set", "3000 deep"))


def test_deeply_dotted_keys_are_refused(tmp_path):
    dotted = ".".join(["a"] * 3000)
    cfg = tmp_path / "dotted.toml"
    cfg.write_text(f"[method.bayes.{dotted}]\nx = 1\n[grid]\nbounds = {{{dotted} = 1}}\n")
    build(tmp_path, CORRIDOR, "-c", cfg, needs=(str(cfg), f"deeper than {MAX_NESTING} levels"))
    build(tmp_path, CORRIDOR, "--set", f"grid.{dotted}=1", needs=("--set", f"deeper than {MAX_NESTING} levels"))


def test_nesting_in_strings_and_comments_is_not_counted(tmp_path):
    cfg = tmp_path / "ok.toml"
    cfg.write_text(f'# {"[" * 3000}\n[sensors.sonar0]\nmodel = "{"{" * 3000}"\n')
    build(tmp_path, CORRIDOR, "-c", cfg, needs=("not configured",))  # parsed: refused further on


# ----------------------------------------------------------------------------
# Nothing silently ignored


def test_a_sensor_table_matching_no_sensor_is_an_error(tmp_path):
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[sensors.sonar1]\nmax_range = 5.0\n[sensors.sonr0]\nmax_range = 5.0\n")
    line = build(tmp_path, CORRIDOR, "--robot", "pioneer3dx", "-c", cfg, needs=(f"{cfg} line 3", "[sensors.sonr0]"))
    assert "sonar0, sonar1" in line and "did you mean sonar0" in line


def test_a_sensor_table_from_set_matching_no_sensor_is_an_error(tmp_path):
    build(tmp_path, CORRIDOR, "--robot", "pioneer3dx", "--set", "sensors.front.max_range=5", needs=("--set", "front"))


def test_preset_sensors_are_not_checked(tmp_path):
    """pioneer3dx defines 16 sonars; a log with two of them builds."""
    log = tmp_path / "two.csv"
    log.write_text("time,x,y,yaw,sensor,range\n0,0,0,0,,\n0,,,,sonar0,1.0\n0.1,,,,sonar1,1.0\n")
    out = tmp_path / "out"
    child = run_child("cli", "build", log, "--robot", "pioneer3dx", "-o", f"{out}/", "-q")
    assert child.returncode == 0, child.stderr


@pytest.mark.parametrize(
    "rows, column",
    [
        ("0,0,0,1e30,,,\n", "yaw"),
        ("0,0,0,0,,,\n0.1,,,,sonar0,1.0,-1e13\n", "bearing"),
    ],
)
def test_csv_angles_too_large_to_resolve_are_refused(tmp_path, rows, column):
    log = tmp_path / "run.csv"
    log.write_text("time,x,y,yaw,sensor,range,bearing\n" + rows)
    build(tmp_path, log, "--robot", "pioneer3dx", needs=(str(log), f"column '{column}'", "too large an angle"))


@pytest.mark.parametrize(
    "line",
    [
        "ODOM 0 0 1e30 0 0 0 2 host 2",
        "FLASER 2 1.0 1.0 0 0 -1e30 0 0 0 2 host 2",
    ],
)
def test_carmen_angles_too_large_to_resolve_are_refused(tmp_path, line):
    log = tmp_path / "run.log"
    log.write_text("ODOM 0 0 0 0 0 0 1 host 1\n" + line + "\n")
    build(tmp_path, log, needs=(str(log), "line 2", "too large an angle"))


def test_an_angle_below_the_limit_is_read():
    assert MAX_ANGLE == 2.0**43
    from certgrid.readers import angle_problem

    assert angle_problem(1e12) is None
    assert angle_problem(-1e13) and angle_problem(float("inf"))

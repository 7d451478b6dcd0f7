"""The CARMEN reader's quick paths give what its checked paths give, and the
CLI imports a command's module only when the command is used.

The reference is the same reader with every quick path off: pose and time fields through the
numpy conversion that names a bad field, every ODOM line through the checked parser, and the
chunks from a second read of the log.  No timings here (benchmarks/bench_octomap.py has them).
"""

from __future__ import annotations

import contextlib
import gzip
import subprocess
import sys
from pathlib import Path
from unittest import mock

import click
import numpy as np
import pytest
import ros_recording as rr
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from certgrid.cli.main import LAZY_COMMANDS, cli
from certgrid.readers import InputError, ReadOptions, carmen

INTEL = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "radish-intel" / "intel-corrected.log.gz"
READ_BLOCKS = carmen._line_blocks
needs_intel = pytest.mark.skipif(not INTEL.exists(), reason=f"real data {INTEL} not present")

#: Field texts where a quick conversion and the checked one could part: numbers float() and numpy
#: both read in their own ways, non-finite values, values past the coordinate and time limits.
ODD = [
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-Infinity",
    "1e13",
    "-1e13",
    "1e12",
    "1.7e18",
    "1e16",
    "2e308",
    "1_0",
    "0x10",
    "x",
    "",
    "\ufffd",
    "-0.0",
    "+1.5",
    ".5",
    "1.",
    "1e",
    "3",
    "180",
    "-1",
    "host",
]


@contextlib.contextmanager
def checked_only():
    """The reader with its quick paths off, (the checked paths alone)."""
    with (
        mock.patch.object(carmen._Fields, "_quick", lambda self, a, b: None),
        mock.patch.object(carmen, "_quick_odom", lambda tokens: None),
        mock.patch.object(carmen, "KEEP_BYTES", -1),
    ):
        yield


def outcome(path: Path, options: ReadOptions = ReadOptions()):
    """Everything open_carmen gives, the chunks read twice; or the error's text."""
    try:
        log = carmen.open_carmen(str(path), options)
        runs = [
            [tuple(getattr(c, f) for f in ("time", "sensor", "range", "bearing")) for c in log.chunks()]
            for _ in range(2)
        ]
    except InputError as err:
        return str(err)
    poses = tuple(getattr(log.poses, f) for f in ("time", "x", "y", "yaw"))
    return (log.sensors, log.reading_count, log.topics, log.skipped, log.pose_source, log.reordered), poses, runs


def assert_same(a, b):
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
        return
    assert a[0] == b[0]
    for x, y in zip(a[1], b[1]):
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
    for run_a, run_b in zip(a[2], b[2], strict=True):
        assert len(run_a) == len(run_b)
        for chunk_a, chunk_b in zip(run_a, run_b):
            for x, y in zip(chunk_a, chunk_b):
                assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)


def quick_and_checked(path: Path, options: ReadOptions = ReadOptions()):
    quick = outcome(path, options)
    with checked_only():
        checked = outcome(path, options)
    assert_same(quick, checked)
    return quick


OPTIONS = [
    ReadOptions(),
    ReadOptions(pose_source="odom"),
    ReadOptions(topics=("SONAR",)),
    ReadOptions(start=0.5, end=3.0),
    ReadOptions(extra={"clock_jumps": "drop"}),
    ReadOptions(chunk_size=7),
]


@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: repr(o)[12:60])
def test_the_recording_reads_the_same(tmp_path, options):
    got = quick_and_checked(rr.write_carmen(tmp_path / "run.log.gz", gz=True), options)
    assert not isinstance(got, str) and got[0][1] > 0


@needs_intel
@pytest.mark.parametrize(
    "options",
    [ReadOptions(), ReadOptions(pose_source="odom"), ReadOptions(extra={"clock_jumps": "drop"})],
    ids=["flaser", "odom", "drop"],
)
def test_the_intel_log_reads_the_same(options):
    got = quick_and_checked(INTEL, options)
    assert not isinstance(got, str) and got[0][1] > 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.integers(0, 200), st.sampled_from(ODD)), min_size=1, max_size=3))
def test_a_changed_field_reads_or_fails_the_same(tmp_path_factory, edits):
    """One to three fields of the recording replaced by odd texts: the same log, or the same error."""
    lines = rr.carmen_lines()
    for i, j, text in edits:
        tokens = lines[3 + i % (len(lines) - 3)].split()
        tokens[j % len(tokens)] = text
        lines[3 + i % (len(lines) - 3)] = " ".join(tokens)
    path = tmp_path_factory.mktemp("run") / "run.log"
    path.write_text("\n".join(lines) + "\n")
    quick_and_checked(path)


@pytest.mark.parametrize(
    "fields",
    [
        ["1", "2", "3"],
        ["1", "2", "3", "0", "0", "0", "5"],
        *(
            ["1", "2", "3", "0", "0", "0", "5", "h", "5"][:k]
            + [text]
            + ["1", "2", "3", "0", "0", "0", "5", "h", "5"][k + 1 :]
            for k in (0, 1, 2, 6)
            for text in ODD
        ),
    ],
)
def test_quick_odom_takes_only_what_the_checked_parser_takes(fields):
    tokens = ["ODOM", *fields]
    try:
        checked = carmen._odom(carmen._Fields("here", tokens))
    except InputError:
        checked = None
    assert carmen._quick_odom(tokens) == checked
    # the bulk parse of a batch: the checked values, or None (the batch then goes line by line)
    good = "ODOM 4 5 0.5 0 0 0 7 h 7"
    bulk = carmen._odom_columns([good, " ".join(tokens), good])
    if checked is None:
        assert bulk is None
    elif bulk is not None:
        assert bulk[1].tolist() == [checked.time, *checked.pose] and bulk[0].tolist() == [7.0, 4.0, 5.0, 0.5]


def test_a_small_log_is_read_once(tmp_path):
    path = rr.write_carmen(tmp_path / "run.log", gz=False)
    log = carmen.open_carmen(str(path), ReadOptions())
    with mock.patch.object(carmen, "_line_blocks", side_effect=AssertionError("read again")):
        assert sum(len(c) for c in log.chunks()) == log.reading_count


def test_a_log_over_the_bound_is_read_again_and_gives_the_same_chunks(tmp_path):
    lines = rr.carmen_lines()
    path = tmp_path / "run.log"
    path.write_text("\n".join(lines) + "\n")
    kept = outcome(path)
    with mock.patch.object(carmen, "KEEP_BYTES", 2 * carmen.LINE_BYTES):  # over it after a few lines
        log = carmen.open_carmen(str(path), ReadOptions())
        reads = []
        with mock.patch.object(carmen, "_line_blocks", side_effect=lambda p: reads.append(p) or READ_BLOCKS(p)):
            assert sum(len(c) for c in log.chunks()) == log.reading_count
        assert reads == [str(path)]
        assert_same(outcome(path), kept)


@needs_intel
def test_the_second_read_skips_unstreamed_lines_but_the_first_checks_them(tmp_path):
    """A bad ODOM line fails the open even when FLASER carries the poses (it is checked once)."""
    with gzip.open(INTEL, "rt") as f:
        lines = [next(f).rstrip("\n") for _ in range(300)]
    k = next(i for i, line in enumerate(lines) if line.startswith("ODOM") and i > 100)
    lines[k] = "ODOM 1.0 two 0.0 0 0 0 100.0 host 100.0"
    path = tmp_path / "intel-head.log"
    path.write_text("\n".join(lines) + "\n")
    assert outcome(path) == f"{path}: line {k + 1}: ODOM pose: 'two' is not a number"


# --- the CLI's lazy commands ------------------------------------------------------------------


def test_importing_the_cli_does_not_import_the_other_commands():
    code = "import sys, certgrid.cli.main; print(' '.join(m for m in sys.modules if m.startswith('certgrid.cli.')))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert not {f"certgrid.cli.{name}" for name in LAZY_COMMANDS} & set(loaded)
    assert "certgrid.cli.main" in loaded


def test_every_command_is_listed_and_runs_its_help():
    result = CliRunner().invoke(cli, ["--help"])
    assert result.exit_code == 0
    listed = [line.split()[0] for line in result.output.split("Commands:")[1].splitlines() if line.strip()]
    assert listed == sorted({"build", "methods", *LAZY_COMMANDS})
    for name in LAZY_COMMANDS:
        assert CliRunner().invoke(cli, [name, "--help"]).exit_code == 0, name


def test_a_mistyped_command_still_gets_close_names():
    result = CliRunner().invoke(cli, ["simulat"])
    assert result.exit_code == 2 and "No such command 'simulat'." in result.output
    if hasattr(click.exceptions, "NoSuchCommand"):  # click >= 8.2 suggests close names
        assert "Did you mean 'simulate'?" in result.output


def test_each_scan_gets_the_bearings_of_its_own_beam_layout(tmp_path):
    """Scans of 180, 90 and again 180 beams (CARMEN's layout, and 90 spread over 180 degrees)."""

    def flaser(t: float, n: int) -> str:
        return " ".join(["FLASER", str(n), *["2.5"] * n, "1 2 0.5", "1 2 0.5", repr(t), "host", repr(t)])

    path = tmp_path / "layouts.log"
    path.write_text("\n".join([flaser(1.0, 180), flaser(2.0, 90), flaser(3.0, 180)]) + "\n")
    log = carmen.open_carmen(str(path), ReadOptions())
    bearing = np.concatenate([c.bearing for c in log.chunks()])
    step90 = np.pi / 89
    want = [
        -np.pi / 2 + np.arange(180) * np.pi / 180,
        -np.pi / 2 + np.arange(90) * step90,
        -np.pi / 2 + np.arange(180) * np.pi / 180,
    ]
    np.testing.assert_array_equal(bearing, np.concatenate(want).astype(np.float32))


#: The shared Radish logs (``../shared/realdata/radish``, or the folder above a worktree's).
RADISH = next(
    (p / "shared" / "realdata" / "radish" for p in Path(__file__).parents if (p / "shared" / "realdata").is_dir()),
    Path(__file__).parents[1] / ".." / "shared" / "realdata" / "radish",
)
REAL_LOGS = sorted(RADISH.glob("*.log.gz")) + [RADISH.parent / "radish-intel" / "intel-corrected.log.gz"]


@pytest.mark.parametrize(
    "options",
    [ReadOptions(), ReadOptions(chunk_size=1), ReadOptions(start=5.0, end=60.0, extra={"clock_jumps": "drop"})],
    ids=["default", "one-scan-chunks", "window-drop"],
)
@pytest.mark.parametrize("path", REAL_LOGS, ids=lambda p: p.name.split("-corrected")[0])
def test_the_kept_lines_give_the_chunks_a_second_read_gives(path, options):
    """The chunks made from the first pass's kept columns (whole-chunk numpy passes) are those
    of the line-by-line second read, on the real logs (unusable stamps and mount offsets included)."""
    if not path.exists():
        pytest.skip(f"real data {path} not present")
    kept = outcome(path, options)
    with mock.patch.object(carmen, "KEEP_BYTES", -1):
        assert_same(outcome(path, options), kept)


@pytest.mark.parametrize(
    "data",
    [
        b"A 1\r\nB 2\r\n\r\nC",
        b"A\rB\r\rC\r",
        b"",
        b"\n\n",
        b"A\x0cB\x0bC\x1cD\n",  # separators str.splitlines would split at; readline does not
        b"A \xe9 B\n",
        b"x" * (carmen.READ_BLOCK - 1) + b"\r\nnext\n",  # a CR LF across two blocks
        b"y" * (2 * carmen.READ_BLOCK + 5) + b"\nlast",  # a line over several blocks, no final newline
    ],
    ids=["crlf", "cr", "empty", "blank", "form-feed", "non-ascii", "crlf-across-blocks", "long-line"],
)
def test_lines_read_in_blocks_are_the_lines_readline_gives(tmp_path, data):
    path = tmp_path / "run.log"
    path.write_bytes(data)
    with carmen._open_text(str(path)) as f:
        want = [(n, line.removesuffix("\n")) for n, line in enumerate(iter(f.readline, ""), 1)]
    blocks = list(carmen._line_blocks(str(path)))
    assert [(n, line) for first, lines in blocks for n, line in enumerate(lines, first)] == want
    assert all(lines for _, lines in blocks)  # no empty block

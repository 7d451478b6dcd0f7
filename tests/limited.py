"""certgrid in a child process under an address-space limit (``resource.setrlimit``) and a time
limit, with its peak memory: how the hostile-input tests show that a bomb is refused cheaply.

Modes: ``cli`` runs ``certgrid ARGS``; ``open`` opens a log (``ARGS`` = path, topics...) and reads
every chunk, printing ``read``; ``load`` reads a map file back and prints its shape.  The library
modes print an ``InputError`` on stderr and exit 1, as the command does.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

#: The child's address space (bytes): far below what any bomb expands to.
MEMORY_LIMIT = 1536 << 20
#: The child's wall-clock limit (s): generous for a loaded machine, far below what a bomb used to take.
TIME_LIMIT = 60
#: What a refusal may cost at most (the child's peak resident set, bytes).
PEAK_LIMIT = 400 << 20

CHILD = """\
import resource, sys
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
peak_file, mode, args = sys.argv[2], sys.argv[3], sys.argv[4:]

def peak():
    # this process's own peak: ru_maxrss would count the parent's memory at the fork
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

code = 0
try:
    if mode == "cli":
        from certgrid.cli.main import main
        sys.argv = ["certgrid", *args]
        try:
            main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    else:
        from certgrid.readers import InputError, ReadOptions, open_log
        from certgrid.readers.mapfile import load_map
        try:
            if mode == "open":
                for _ in open_log(args[0], ReadOptions(topics=tuple(args[1:]))).chunks():
                    pass
                print("read")
            else:
                print(load_map(args[0]).shape)
        except InputError as e:
            print(e, file=sys.stderr)
            code = 1
finally:
    with open(peak_file, "w") as f:
        f.write(str(peak()))
sys.exit(code)
"""


@dataclass(frozen=True)
class Child:
    """A finished child: its exit code, output, wall time (s) and peak memory (bytes)."""

    returncode: int
    stdout: str
    stderr: str
    seconds: float
    peak: int


def run_child(mode: str, *args, feed: str | None = None, memory: int = MEMORY_LIMIT) -> Child:
    """Run the child in ``mode`` with ``args`` (standard input ``feed``) under ``memory`` bytes and
    :data:`TIME_LIMIT`; a child over the time limit fails the test."""
    fd, peak_file = tempfile.mkstemp(prefix="certgrid-peak-")
    os.close(fd)
    command = [sys.executable, "-c", CHILD, str(memory), peak_file, mode, *map(str, args)]
    start = time.monotonic()
    try:
        proc = subprocess.run(
            command,
            input=feed,
            stdin=subprocess.DEVNULL if feed is None else None,
            capture_output=True,
            text=True,
            timeout=TIME_LIMIT,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{mode} {' '.join(map(str, args))} ran over {TIME_LIMIT} s")
    finally:
        text = Path(peak_file).read_text()
        os.unlink(peak_file)
    return Child(proc.returncode, proc.stdout, proc.stderr, time.monotonic() - start, int(text or 0))


def assert_refused(
    child: Child, path: Path | None, *words: str, peak: int = PEAK_LIMIT, seconds: float | None = None
) -> str:
    """Exit 1 and one line on stderr naming ``path`` (its name at least) and holding ``words``, no
    traceback, at most ``peak`` bytes (and ``seconds``); the line."""
    lines = child.stderr.strip().splitlines()
    assert child.returncode == 1, child.stderr[-2000:]
    assert len(lines) == 1, child.stderr[-2000:]
    assert "Traceback" not in child.stderr
    if path is not None:
        assert str(path) in lines[0] or Path(path).name in lines[0], lines[0]
    for word in words:
        assert word in lines[0], lines[0]
    assert child.peak < peak, f"peak {child.peak >> 20} MiB"
    if seconds is not None:
        assert child.seconds < seconds, f"{child.seconds:.1f} s"
    return lines[0]

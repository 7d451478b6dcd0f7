"""Signals and worker processes: SIGINT or SIGTERM stops a build (in one process, with --jobs
workers, or while a worker is halfway through sending its map back) at once, exit 130 or 143,
one line, no worker left, and no output not finished; a worker the system kills is one error."""

import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import CORRIDOR, CORRIDOR_TOML, GATE_OFF_TOML, SONAR_TOML, files_in, write

from certgrid.readers.base import InputError

HAS_PROC = os.path.exists(f"/proc/{os.getpid()}/status")
needs_proc = pytest.mark.skipif(not HAS_PROC, reason="waits for the child's signal handlers in Linux /proc")


def signal_mask(pid: int, field: str = "SigCgt") -> int:
    """A signal mask of process ``pid`` from /proc/PID/status (``SigCgt``: those it has handlers for,
    ``SigIgn``: those it ignores); 0 once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return next((int(line.split()[1], 16) for line in f if line.startswith(f"{field}:")), 0)
    except OSError:
        return 0


def wait_for_handlers(proc: subprocess.Popen, timeout: float = 60) -> None:
    """Wait until ``proc`` catches SIGINT and SIGTERM (certgrid installs its handlers), or fail."""
    wanted = 1 << (signal.SIGINT - 1) | 1 << (signal.SIGTERM - 1)
    deadline = time.monotonic() + timeout
    while signal_mask(proc.pid) & wanted != wanted:
        assert proc.poll() is None, "certgrid exited before it caught SIGINT and SIGTERM"
        assert time.monotonic() < deadline, f"certgrid did not catch SIGINT and SIGTERM within {timeout} s"
        time.sleep(0.01)


def long_log(path, n=400_000):
    """A log that takes several seconds to build: a robot on a 10 m circle, one sonar."""
    t = np.arange(n) * 0.01
    a = t / 10
    lines = ["time,x,y,yaw,sensor,range"]
    lines += [
        f"{ti:.2f},{5 + 4 * np.cos(ai):.4f},{5 + 4 * np.sin(ai):.4f},{ai:.4f},s0,{1 + (i % 20) / 10:.2f}"
        for i, (ti, ai) in enumerate(zip(t, a))
    ]
    path.write_text("\n".join(lines) + "\n")
    write(path.with_suffix(".toml"), SONAR_TOML + GATE_OFF_TOML)
    return path


@needs_proc
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_build_leaves_nothing(tmp_path, sig, code):
    log = long_log(tmp_path / "long.csv")
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "certgrid.cli.main", "build", str(log), "-o", f"{out}/", "-m", "dempster", "-q"],
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_handlers(proc)
    assert proc.poll() is None, "the build finished before it could be interrupted"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code
    assert err.strip().splitlines() == [
        f"certgrid: interrupted by {signal.Signals(sig).name}; maps not finished were not written"
    ]
    assert files_in(out) == []  # no output, no staged temporary


def children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(c) for c in f.read().split()]


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children"), reason="needs Linux /proc")
@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_the_workers_and_nothing_is_written_after_it(tmp_path, sig, code):
    logs = []
    for k in range(4):
        logs.append(shutil.copy(CORRIDOR, tmp_path / f"c{k}.csv"))
        shutil.copy(CORRIDOR_TOML, tmp_path / f"c{k}.toml")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "certgrid.cli.main",
            "build",
            *map(str, logs),
            "--jobs",
            "2",
            "--bounds",
            "0,0,150,150",
            "-r",
            "0.05",
            "-o",
            f"{out}/",
            "-q",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_handlers(proc)
    deadline = time.monotonic() + 60
    ignores_sigint = 1 << (signal.SIGINT - 1)  # a worker that ran its initializer

    def started(workers):
        """Both workers ran their initializer (a signal while they are forked: the next test)."""
        return len(workers) >= 2 and all(signal_mask(w, "SigIgn") & ignores_sigint for w in workers)

    while not started(children(proc.pid)) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    workers = children(proc.pid)
    assert proc.poll() is None and workers, "the build finished before it could be interrupted"
    proc.send_signal(sig)
    signalled = time.time()
    _, err = proc.communicate(timeout=60)
    took = time.time() - signalled
    assert proc.returncode == code, err
    assert err.strip().splitlines() == [
        f"certgrid: interrupted by {signal.Signals(sig).name}; maps not finished were not written"
    ]
    assert took < 5, f"exited {took:.1f} s after the signal"
    time.sleep(1)
    assert not any(
        os.path.exists(f"/proc/{w}") and open(f"/proc/{w}/stat").read().split()[2] != "Z" for w in workers
    ), "a worker outlived certgrid"
    written = files_in(out)
    assert not [f for f in written if f.endswith((".tmp", ".old"))]
    assert all((out / f).stat().st_mtime <= signalled + 0.05 for f in written)
    for k in range(4):  # each map's set is complete or absent
        assert sum(f.startswith(f"c{k}.") for f in written) in (0, 5)


#: certgrid with a part_map whose worker, sending its map back (its large arrays go as files, the
#: rest through the pool's pipe), stops halfway and signals certgrid: the executor's manager
#: thread is left waiting for the rest of the message.
HALF_SENT = """\
import functools, os, signal, sys, time
from multiprocessing import connection
from certgrid.cli import main
from certgrid.fusion import parts

whole_send = connection.Connection._send

def half_send(self, buf, write=os.write):
    if len(buf) < 16:  # a length header alone goes as is
        return whole_send(self, buf)
    write(self._handle, bytes(buf[:len(buf) // 2]))
    os.kill(os.getppid(), signal.SIGTERM)
    time.sleep(60)  # until certgrid stops this worker

@functools.wraps(parts.part_map)
def part_map(*args):
    result = parts.__wrapped_part_map__(*args)
    connection.Connection._send = half_send  # in this worker only
    return result

parts.__wrapped_part_map__, parts.part_map = parts.part_map, part_map
sys.argv = ["certgrid", *sys.argv[1:]]
main.main()
"""


@pytest.mark.skipif(
    multiprocessing.get_all_start_methods()[0] != "fork", reason="the workers must inherit the patched part_map (fork)"
)
def test_sigterm_while_a_map_is_sent_back_exits_at_once(tmp_path):
    """A worker stopped halfway through sending its map used to leave the executor's manager
    thread in recv() for good, and certgrid hung at exit after its message."""
    script = write(tmp_path / "half_sent.py", HALF_SENT)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, str(script), "build", str(CORRIDOR), "--parts", "2", "--jobs", "2", "-o", f"{out}/", "-q"],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    started = time.monotonic()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # certgrid and its workers
        proc.communicate()
        pytest.fail("certgrid hung after SIGTERM")
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == ["certgrid: interrupted by SIGTERM; maps not finished were not written"]
    assert time.monotonic() - started < 15
    assert files_in(out) == []


def _killed(_):
    os.kill(os.getpid(), signal.SIGKILL)  # as the kernel's out-of-memory killer does


def test_a_worker_killed_by_the_system_is_one_error_not_a_traceback():
    from certgrid.fusion.parts import worker_pool

    with pytest.raises(InputError, match="^jobs: a worker process was killed") as err:
        with worker_pool(2) as pool:
            list(pool.map(_killed, [1, 2]))
    assert err.value.param == "jobs"


#: certgrid with a SIGINT to itself in every fork's parent-side hook, as when Ctrl-C arrives while the
#: worker pool starts: Python drops an exception raised in an at-fork hook, so a handler run there is lost.
SIGINT_IN_FORK = """\
import os, signal, sys
from certgrid.cli import main

def interrupt_in_hook():
    os.kill(os.getpid(), signal.SIGINT)
    sum(range(10_000))  # Python code, where the pending handler runs

os.register_at_fork(after_in_parent=interrupt_in_hook)
sys.argv = ["certgrid", *sys.argv[1:]]
main.main()
"""


@pytest.mark.skipif(multiprocessing.get_all_start_methods()[0] != "fork", reason="the workers are forked here only")
def test_ctrl_c_while_the_workers_are_forked_is_not_lost(tmp_path):
    logs = [shutil.copy(CORRIDOR, tmp_path / f"c{k}.csv") for k in range(2)]
    for k in range(2):
        shutil.copy(CORRIDOR_TOML, tmp_path / f"c{k}.toml")
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-c", SIGINT_IN_FORK, "build", *map(str, logs), "--jobs", "2", "-o", f"{out}/", "-q"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip().splitlines() == ["certgrid: interrupted by SIGINT; maps not finished were not written"]
    assert files_in(out) == []


def test_ctrl_c_while_the_command_loads_is_one_line_and_130(tmp_path):
    """Ctrl-C before certgrid's own handlers are in place (while numpy and the library load): the
    console script's entry point says so in one line, exit 130, no traceback."""
    script = (
        "import sys\n"
        "class Interrupting:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'certgrid.fusion.build':\n"
        "            raise KeyboardInterrupt\n"
        "sys.meta_path.insert(0, Interrupting())\n"
        "from certgrid.cli import run\n"
        "run()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script, "build", str(CORRIDOR)], capture_output=True, text=True, cwd=tmp_path
    )
    assert proc.returncode == 130
    assert proc.stderr == "certgrid: interrupted by SIGINT while starting; nothing was written\n"
    assert files_in(tmp_path) == []

"""Bounds on what one build may use: grids over --max-cells refused before allocating, sizes
that would overflow, a resolution too coarse for float32 footprints, too many snapshots or
parts, running out of memory as one line, and the allocator that keeps freed memory for
numpy's temporaries (set by the command first)."""

import subprocess
import sys

import pytest
from conftest import CORRIDOR, files_in, one_line

from certgrid.cli import main as cli_main
from certgrid.fusion import prepare as fusion_prepare
from certgrid.fusion.parts import keep_freed_memory


def test_grid_too_large_stops_before_allocating(tmp_path, run):
    res = run("build", CORRIDOR, "-r", "0.001", "-o", f"{tmp_path}/")
    assert res.exit_code == 1
    msg = res.stderr.strip()
    assert "cells" in msg and "over --max-cells 100,000,000" in msg and "--bounds" in msg
    assert files_in(tmp_path) == []
    res = run("build", CORRIDOR, "--max-cells", "1000", "-o", f"{tmp_path}/")
    assert res.exit_code == 1 and "over --max-cells 1,000" in res.stderr


def test_sizes_from_the_command_line_or_config_never_overflow(tmp_path, run):
    for args in (
        ["--bounds=-1e308,-1e308,1e308,1e308"],
        ["--set", "sensors.sonar0.max_range=1e308"],
        ["--set", "sensors.sonar0.x=1e308"],
    ):
        res = run("build", CORRIDOR, *args, "-o", f"{tmp_path}/out/")
        assert res.exit_code == 1, (args, res.output)
        assert res.stderr.strip().splitlines() == [
            f"certgrid: {CORRIDOR}: the map would be unbounded, over "
            f"--max-cells 100,000,000; bound it with --bounds or a "
            f"coarser --resolution"
        ]
    assert files_in(tmp_path / "out") == []


def test_resolution_too_coarse_for_float32_footprints_is_refused(tmp_path, run):
    res = run("build", CORRIDOR, "-r", "1e300", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and res.stderr.count("\n") == 1
    assert "--resolution" in res.stderr and "wider than" in res.stderr and "Warning" not in res.stderr
    assert files_in(tmp_path / "out") == []


def test_running_out_of_memory_is_one_line(tmp_path, run, monkeypatch):
    def no_memory(*args, **kwargs):
        raise MemoryError("Unable to allocate 488. MiB for an array with shape (8000, 8000)")

    monkeypatch.setattr(fusion_prepare, "build_map", no_memory)
    res = run("build", CORRIDOR, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    msg = one_line(res)
    assert msg.startswith(f"certgrid: {CORRIDOR}: ran out of memory building the bayes map")
    assert "--max-cells" in msg and "coarser --resolution or smaller --bounds" in msg
    assert files_in(tmp_path) == []


def test_too_many_snapshots_are_refused_before_any_work(tmp_path, run):
    res = run("build", CORRIDOR, "--snapshot-every", "0.001", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    assert one_line(res) == (
        f"certgrid: {CORRIDOR}: --snapshot-every 0.001 would keep up to 62,401 snapshots "
        f"over the pose track's 62.400 s (at most 1,000); give a longer interval"
    )
    res = run("build", CORRIDOR, "--snapshot-every", "1e-320", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and "would keep up to inf snapshots" in one_line(res)
    assert files_in(tmp_path) == []
    res = run("build", CORRIDOR, "--snapshot-every", "1", "-f", "npz", "-o", f"{tmp_path}/out/", "-q")
    assert res.exit_code == 0 and files_in(tmp_path / "out") == ["corridor.npz", "corridor.snapshots.npz"]


def test_too_many_parts_are_a_usage_error(tmp_path, run):
    res = run("build", CORRIDOR, "--parts", "100000", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 2 and "--parts" in res.stderr and "1<=x<=100" in res.stderr
    assert files_in(tmp_path) == []


WORK = """
import resource, sys
import numpy as np
if sys.argv[1] == "tuned":
    from certgrid.fusion.parts import keep_freed_memory
    assert keep_freed_memory()
a = np.random.default_rng(0).random(400_000)
def work():
    return np.floor(a * 2.0 + (a - 1.0) * a).sum()  # 3.2 MB temporaries, three alive at once
work()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    work()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def page_faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", WORK, mode], capture_output=True, text=True, check=True)
    return int(out.stdout)


def test_temporaries_reuse_freed_memory_instead_of_faulting_new_pages():
    if not keep_freed_memory():
        pytest.skip("no glibc mallopt here: the allocator is left as it is")
    default, tuned = page_faults("default"), page_faults("tuned")
    assert default > 5_000  # glibc's defaults: each temporary is mapped anew (about 800 pages each)
    assert tuned < default / 20


def test_the_command_sets_it_first(monkeypatch):
    calls = []
    monkeypatch.setattr(cli_main, "keep_freed_memory", lambda: calls.append(True) or True)
    monkeypatch.setattr(sys, "argv", ["certgrid", "--help"])
    with pytest.raises(SystemExit) as done:
        cli_main.main()
    assert done.value.code == 0 and calls == [True]

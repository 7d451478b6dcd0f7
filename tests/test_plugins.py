"""Reader plugins: a plugin with a priority claims a file before the built-ins (or declines it),
and one that fails to load is one warning naming it while every other reader works.

In-process tests install the example plugin (tests/example_plugin.py) through a fake
``importlib.metadata.entry_points``; the subprocess tests install it as a dist-info folder on
``sys.path``, as pip would, and run the ``certgrid`` command.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from importlib.metadata import EntryPoint
from pathlib import Path

import example_plugin
import pytest
from click.testing import CliRunner

import certgrid.readers as readers
from certgrid.cli.main import cli
from certgrid.readers import ReaderPlugin, ReaderPluginWarning, open_log, sniff

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CORRIDOR = ROOT / "sample_logs" / "corridor.csv"
GROUP = readers.ENTRY_POINT_GROUP


def marked_log(path: Path) -> Path:
    """An example log of 20 poses along y, each with a ray 2.05 m ahead along x: a wall at x = 2.05."""
    rows = [f"{t:.1f},0.0,{0.05 + 0.1 * t:.2f},0.0,2.05" for t in range(20)]
    path.write_text("# example-log v1\n" + "\n".join(rows) + "\n")
    return path


@pytest.fixture
def fresh(monkeypatch):
    """The reader registry as a new process has it; ``install(*entry points)`` fakes them."""
    monkeypatch.setattr(readers, "_PLUGINS", {})
    monkeypatch.setattr(readers, "_entry_points_loaded", False)

    def install(*eps: EntryPoint):
        monkeypatch.setattr(readers, "_declared", lambda: True)
        monkeypatch.setattr("importlib.metadata.entry_points", lambda group=None: [e for e in eps if e.group == group])

    return install


def ep(name: str, value: str) -> EntryPoint:
    return EntryPoint(name, value, GROUP)


def test_a_plugin_with_a_priority_claims_a_file_a_built_in_would_read(fresh, tmp_path):
    fresh(ep("example", "example_plugin:PLUGIN"))
    log_path = marked_log(tmp_path / "run.csv")  # named .csv: the built-in CSV reader would claim it
    assert sniff(str(log_path)).name == "example"
    log = open_log(str(log_path))
    assert log.format == "example" and log.reading_count == 20
    assert sum(len(c) for c in log.chunks()) == 20


def test_the_plugin_declines_other_files_and_the_built_ins_read_them(fresh):
    fresh(ep("example", "example_plugin:make_plugin"))  # a callable returning the plugin
    assert sniff(str(CORRIDOR)).name == "csv"
    assert list(readers.plugins())[0] == "example"  # asked first: the highest priority


def test_a_plugin_of_priority_0_is_asked_after_the_built_ins(fresh, tmp_path):
    plain = ReaderPlugin("late", lambda path, head: True, example_plugin.open_example)
    readers.register(plain)
    assert sniff(str(CORRIDOR)).name == "csv"
    assert sniff(str(marked_log(tmp_path / "run.txt"))).name == "late"  # no built-in claims it
    assert list(readers.plugins()) == ["csv", "mcap", "rosbag", "carmen", "late"]


@pytest.mark.parametrize(
    "value, says",
    [
        ("no_such_module_anywhere:PLUGIN", "ModuleNotFoundError: No module named 'no_such_module_anywhere'"),
        ("example_plugin:broken", "RuntimeError: the example's factory always fails"),
        ("example_plugin:MARKER", "TypeError: 'bytes' object is not callable"),
        ("example_plugin:accepts", "TypeError: accepts() missing 2 required positional arguments: 'path' and 'head'"),
        ("example_plugin:exits", "SystemExit: 3"),
    ],
)
def test_a_plugin_that_fails_to_load_is_one_warning_and_the_others_work(fresh, value, says):
    fresh(ep("broken", value), ep("example", "example_plugin:PLUGIN"))
    with pytest.warns(ReaderPluginWarning) as caught:
        assert sniff(str(CORRIDOR)).name == "csv"
    assert [str(w.message) for w in caught] == [f"reader plugin broken ({value}) not loaded: {says}"]
    assert "example" in readers.plugins() and "broken" not in readers.plugins()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # loaded once: no second warning
        assert sniff(str(CORRIDOR)).name == "csv"


def test_a_plugin_whose_sniff_raises_declines_with_a_warning(fresh):
    def bad(path, head):
        raise ValueError("cannot look")

    readers.register(ReaderPlugin("nosy", bad, example_plugin.open_example, priority=5))
    with pytest.warns(ReaderPluginWarning, match=r"reader plugin nosy failed to sniff .*ValueError: cannot look"):
        assert sniff(str(CORRIDOR)).name == "csv"


def test_a_plugin_reads_standard_input_too(fresh, tmp_path, monkeypatch):
    fresh(ep("example", "example_plugin:PLUGIN"))
    monkeypatch.setattr(readers, "_spooled", None)
    text = marked_log(tmp_path / "run.csv").read_text()
    out = tmp_path / "out" / "m"
    result = CliRunner().invoke(cli, ["build", "-", "-o", str(out), "-f", "npz"], input=text)
    assert result.exit_code == 0, result.output
    assert "<stdin>: bayes, 20 of 20 readings used" in result.stderr


def test_no_installed_distribution_declares_a_reader_here():
    """This environment has no reader plugins: the metadata is never imported for them."""
    assert not readers._declared()


# --- as installed: a dist-info on sys.path, the certgrid command in a subprocess --------------


def dist_info(site: Path, name: str, entry_points: str) -> None:
    info = site / f"{name}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{GROUP}]\n{entry_points}\n")


def certgrid(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(HERE)]))
    code = "import sys; from certgrid.cli.main import main; sys.argv[0] = 'certgrid'; main()"
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=120)


def test_an_installed_plugin_builds_a_map_and_a_broken_one_is_one_line(tmp_path):
    site = tmp_path / "site"
    dist_info(site, "certgrid_example", "example = example_plugin:PLUGIN")
    dist_info(site, "certgrid_broken", "broken = certgrid_broken_reader:PLUGIN")
    log_path = marked_log(tmp_path / "run.csv")
    res = certgrid(site, "build", str(log_path), "-o", f"{tmp_path}/out/", "-f", "npz,json")
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    assert lines[0] == (
        "certgrid: warning: reader plugin broken (certgrid_broken_reader:PLUGIN) not loaded: "
        "ModuleNotFoundError: No module named 'certgrid_broken_reader'"
    )
    assert len(lines) == 2 and "bayes, 20 of 20 readings used" in lines[1]
    assert "Traceback" not in res.stderr
    res = certgrid(site, "info", str(log_path))
    assert res.returncode == 0 and "reader example: Example logs" in res.stdout
    res = certgrid(site, "build", str(CORRIDOR), "--robot", "pioneer3dx", "-o", f"{tmp_path}/c/", "-f", "npz")
    assert res.returncode == 0 and res.stderr.count("warning: reader plugin broken") == 1


def test_a_broken_plugin_is_one_warning_with_parallel_workers_too(tmp_path):
    site = tmp_path / "site"
    dist_info(site, "certgrid_broken", "broken = certgrid_broken_reader:PLUGIN")
    logs = [marked_log(tmp_path / name) for name in ("a.txt", "b.txt")]  # no reader but the plugin's
    dist_info(site, "certgrid_example", "example = example_plugin:PLUGIN")
    res = certgrid(site, "build", *map(str, logs), "-j", "2", "-o", f"{tmp_path}/out/", "-f", "npz")
    assert res.returncode == 0, res.stderr
    assert res.stderr.count("warning: reader plugin broken") == 1, res.stderr


def test_the_example_map_has_the_wall_where_the_rays_end(fresh, tmp_path):
    import certgrid

    fresh(ep("example", "example_plugin:PLUGIN"))
    result = certgrid.build_map(str(marked_log(tmp_path / "run.csv")), resolution=0.1)
    g = result.grid
    wall = int(math.floor((2.05 - g.origin_x) / g.resolution))  # the column the rays end in
    rows = [int(math.floor((0.05 + 0.1 * t - g.origin_y) / g.resolution)) for t in range(2, 18)]
    assert (result.occupancy[rows, wall] > 0.5).all()
    assert (result.occupancy[rows, wall - 5] < 0.5).all()  # the free space the rays crossed


# --- standard input, recognised by its bytes ----------------------------------------------------


@pytest.fixture
def stdin(monkeypatch):
    """``feed(data)``: standard input holding ``data`` (bytes), read afresh."""
    import io

    def feed(data: bytes):
        monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(data)))

    monkeypatch.setattr(readers, "_spooled", None)
    return feed


def carmen_gz(tmp_path: Path) -> bytes:
    import ros_recording as rr

    return rr.write_carmen(tmp_path / "run.log.gz", gz=True).read_bytes()


@pytest.mark.parametrize("log, fmt", [("corridor.mcap", "mcap"), ("corridor.bag", "ros1 bag"), ("carmen", "carmen")])
def test_a_container_on_standard_input_is_read_as_what_it_is(log, fmt, tmp_path, stdin):
    data = carmen_gz(tmp_path) if log == "carmen" else (ROOT / "sample_logs" / log).read_bytes()
    stdin(data)
    opened = open_log("-")
    assert opened.path == "<stdin>" and opened.format == fmt
    assert sum(len(c) for c in opened.chunks()) == opened.reading_count > 0
    args = ["build", "-", "--robot", "pioneer3dx", "-o", str(tmp_path / "m"), "-f", "npz"]
    result = CliRunner().invoke(cli, args, input=data)
    assert result.exit_code == 0, result.output
    assert result.stderr.startswith("<stdin>: bayes, ")


def test_standard_input_over_its_budget_is_one_line_naming_the_limit(stdin):
    stdin(CORRIDOR.read_bytes())
    with pytest.raises(readers.InputError) as err:
        open_log("-", readers.ReadOptions(extra={"max_stdin_bytes": 1000}))
    assert (
        str(err.value) == "<stdin>: more than 1,000 bytes on standard input, the most read (max_stdin_bytes raises it)"
    )
    assert err.value.params == ("max_stdin_bytes",)
    with pytest.raises(readers.InputError, match="max_stdin_bytes: must be a positive whole number of bytes, not 0"):
        open_log("-", readers.ReadOptions(extra={"max_stdin_bytes": 0}))


def test_errors_of_a_log_on_standard_input_name_it_not_its_spool(stdin):
    stdin((ROOT / "sample_logs" / "corridor.mcap").read_bytes()[:3000])  # cut short
    with pytest.raises(readers.InputError) as err:
        log = open_log("-")
        for _ in log.chunks():
            pass
    assert str(err.value).startswith("<stdin>: ") and "certgrid-stdin-" not in str(err.value)


def test_the_spooled_copy_is_removed_at_exit(tmp_path):
    env = dict(os.environ, TMPDIR=str(tmp_path))
    code = "from certgrid.readers import open_log; print(open_log('-').format)"
    res = subprocess.run(
        [sys.executable, "-c", code], input=CORRIDOR.read_bytes(), env=env, capture_output=True, timeout=120
    )
    assert res.stdout.decode().strip() == "csv", res.stderr
    assert not list(tmp_path.iterdir())

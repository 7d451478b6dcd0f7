"""The command imports what the job needs: a build of a CARMEN or CSV log imports no MCAP or bag
library, and no Pillow or YAML library when no picture is asked for (certgrid's writer formats
the map_server YAML itself).  Each build runs in a fresh interpreter, which prints ``sys.modules``.

No timings here: ``python -X importtime -c "import certgrid.cli.main"`` and whole builds (best
of 5) measure them (docs/plugins.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import ros_recording as rr

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_logs"
#: Libraries only some formats need (MCAP, bags: mcap, rosbags and the decompressors, sqlite3).
CONTAINER_LIBRARIES = ("mcap", "rosbags", "zstandard", "lz4", "sqlite3", "google.protobuf")
PICTURE_LIBRARIES = ("PIL",)
YAML_LIBRARIES = ("yaml",)

RUN = """
import json, sys
from certgrid.cli.main import cli
try:
    cli.main(sys.argv[1:], standalone_mode=False)
finally:
    print(json.dumps(sorted(sys.modules)))
"""


def imported(*args) -> set[str]:
    """The top-level packages (and dotted names) a ``certgrid`` run has imported by its end."""
    res = subprocess.run(
        [sys.executable, "-c", RUN, *map(str, args)], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert res.returncode == 0, res.stderr
    names = json.loads(res.stdout.splitlines()[-1])
    return set(names) | {n.split(".")[0] for n in names}


def loaded(modules: set[str], libraries) -> list[str]:
    return [lib for lib in libraries if lib in modules]


@pytest.fixture(scope="module")
def carmen_log(tmp_path_factory) -> Path:
    return rr.write_carmen(tmp_path_factory.mktemp("carmen") / "run.log.gz", gz=True)


def build(log, out: Path, formats: str) -> set[str]:
    return imported("build", log, "--robot", "pioneer3dx", "-o", f"{out}/", "-f", formats, "-q", "--overwrite")


@pytest.mark.parametrize("kind", ["carmen", "csv"])
def test_a_text_log_build_imports_no_container_library(kind, carmen_log, tmp_path):
    log = carmen_log if kind == "carmen" else SAMPLES / "corridor.csv"
    modules = build(log, tmp_path, "npz,json")
    assert not loaded(modules, CONTAINER_LIBRARIES)
    assert "certgrid.readers.mcaplog" not in modules and "certgrid.readers.rosbag" not in modules
    assert f"certgrid.readers.{'carmen' if kind == 'carmen' else 'csvlog'}" in modules
    assert "certgrid.writers.picture" not in modules


@pytest.mark.parametrize("formats", ["npz", "pgm"])
def test_a_build_without_a_picture_imports_neither_pillow_nor_yaml(formats, carmen_log, tmp_path):
    modules = build(carmen_log, tmp_path, formats)
    assert not loaded(modules, PICTURE_LIBRARIES + YAML_LIBRARIES)


def test_a_picture_imports_pillow_and_an_mcap_its_reader(tmp_path):
    modules = build(SAMPLES / "corridor.mcap", tmp_path, "png")
    assert loaded(modules, ("PIL", "mcap")) == ["PIL", "mcap"]
    assert "certgrid.readers.carmen" not in modules


#: What a one-process build of a CARMEN log needs none of: the worker pool's libraries, the TOML
#: parser (no config file; plain ``--set`` values), importlib.metadata (the version is read from
#: the metadata file), numpy.ma (first loaded by np.unique and np.median).
ONE_PROCESS_UNNEEDED = ("concurrent.futures", "multiprocessing", "tomllib", "importlib.metadata", "numpy.ma")


def flaser_log(path: Path) -> Path:
    """A corrected-pose CARMEN laser log as Radish's are: FLASER lines of 180 beams, and ODOM lines."""
    lines = []
    for k in range(40):
        x, t = 0.1 * k, 100.0 + 0.2 * k
        ranges = " ".join(f"{2.0 + (i % 7) * 0.25:.2f}" for i in range(180))
        lines.append(f"ODOM {x:.3f} 0 0 0.5 0 0 {t - 0.1:.3f} host {t - 0.1:.3f}")
        lines.append(f"FLASER 180 {ranges} {x:.3f} 0 0 {x:.3f} 0 0 {t:.3f} host {t:.3f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_laser_log_build_with_plain_settings_imports_no_pool_toml_metadata_or_masked_arrays(tmp_path):
    log = flaser_log(tmp_path / "laser.log")
    modules = imported(
        *("build", log, "--method", "bayes", "--max-range", "20", "--set", "sensors.flaser.no_return=clear"),
        *("--set", "method.bayes.clamp_min=0.1192", "-o", f"{tmp_path}/", "-f", "npz,json", "-q", "--overwrite"),
    )
    assert "certgrid.readers.carmen" in modules
    assert [m for m in ONE_PROCESS_UNNEEDED if m in modules] == []


def test_plain_set_values_parse_as_toml_parses_them():
    import math

    import tomllib

    from certgrid.readers.config import _parse_value

    for text in ["0.1192", "1", "-3", "01", "1.", "1e5", "+0.5", "clear", "true", "inf", "nan", "trueish",
                 '"x"', "[1, 2]", "1_000", "0x10", "a-b", "1.0E+2", "x y", "-0.0", "2020-01-01"]:  # fmt: skip
        try:
            want = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            want = text
        got = _parse_value(text)
        assert type(got) is type(want) and (got == want or (math.isnan(got) and math.isnan(want))), text


def test_sniffing_a_carmen_log_imports_only_its_reader(carmen_log):
    code = (
        "import sys; from certgrid.readers import sniff; print(sniff(sys.argv[1]).name); "
        "print(' '.join(m for m in sys.modules if m.startswith('certgrid.readers.')))"
    )
    res = subprocess.run([sys.executable, "-c", code, str(carmen_log)], capture_output=True, text=True, check=True)
    name, modules = res.stdout.splitlines()
    assert name == "carmen"
    assert {m.rsplit(".", 1)[1] for m in modules.split()} <= {
        "base",
        "carmen",
        "compiled",
        "_textkernel",
    }  # its own number reader


@pytest.mark.parametrize("given", [None, "2"])
def test_the_command_asks_for_one_blas_thread_unless_told(given):
    """numpy's OpenBLAS would start a thread per core at import (CPU the command does not need)."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given:
        env["OPENBLAS_NUM_THREADS"] = given
    code = "import sys, os, certgrid.cli; print('numpy' in sys.modules, os.environ['OPENBLAS_NUM_THREADS'])"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert res.stdout.split() == ["False", given or "1"]  # set before numpy is imported


def test_the_version_is_read_when_asked():
    res = subprocess.run(
        [sys.executable, "-c", "import certgrid.cli.main as m; import sys; m.cli(['--version'])"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0 and res.stdout.startswith("certgrid ")


def test_npz_members_are_deflated_at_the_measured_level_and_read_back_the_same():
    import io
    import zipfile

    import numpy as np

    import certgrid
    from certgrid.writers import npz

    result = certgrid.build_map(str(SAMPLES / "corridor.csv"), method="dempster")
    data = npz.render(result)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_DEFLATED}
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        for key, array in npz.arrays(result).items():
            assert z[key].dtype == np.asarray(array).dtype and np.array_equal(z[key], array), key
    assert npz.COMPRESS_LEVEL == 1 and npz.render(result) == data  # the same bytes every time


def test_a_large_member_deflated_from_the_array_gives_the_bytes_writestr_gives():
    """Members of STREAM_BYTES or more are deflated straight from the array: the archive is byte for
    byte the one ``writestr`` of each member's .npy bytes makes."""
    import io
    import zipfile

    import numpy as np

    from certgrid.writers import npz

    rng = np.random.default_rng(3)
    grid = np.zeros((700, 900))
    grid[100:400, 200:700] = rng.normal(size=(300, 500)).round(2)
    named = {"log_odds": grid, "occupancy": grid.astype(np.float32), "observed": grid != 0, "method": np.array("x")}
    assert grid.nbytes >= npz.STREAM_BYTES
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, array in named.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=npz._EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            data = io.BytesIO()
            np.lib.format.write_array(data, array, allow_pickle=False)
            zf.writestr(info, data.getvalue(), compresslevel=npz.COMPRESS_LEVEL)
    assert npz.npz_bytes(named) == buf.getvalue()


# --- CSV logs parsed once -------------------------------------------------------------------------


def csv_outcome(path: Path, options, block: int | None = None):
    """Everything open_csv gives, the chunks streamed twice; with ``block``, the first pass's
    readings spilled to its temporary file ``block`` readings at a time."""
    from unittest import mock

    from certgrid.readers import InputError, csvlog

    with mock.patch.object(csvlog._Kept, "BLOCK", block or csvlog._Kept.BLOCK):
        try:
            log = csvlog.open_csv(str(path), options)
            runs = [[(c.time, c.sensor, c.range, c.bearing, c.sigma) for c in log.chunks()] for _ in range(2)]
        except InputError as err:
            return str(err)
    head = (log.sensors, log.reading_count, log.skipped, log.reordered, log.topics)
    return head, [log.poses.time, log.poses.x, log.poses.y, log.poses.yaw], runs


def assert_same_outcome(a, b):
    import numpy as np

    if isinstance(a, str) or isinstance(b, str):
        assert a == b
        return
    assert a[0] == b[0]
    for x, y in zip(a[1], b[1], strict=True):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    for run_a, run_b in zip(a[2], b[2], strict=True):
        assert len(run_a) == len(run_b)
        for chunk_a, chunk_b in zip(run_a, run_b, strict=True):
            for x, y in zip(chunk_a, chunk_b, strict=True):
                assert (x is None) == (y is None)
                if x is not None:
                    assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)


JUMPY = "time,x,y,yaw,sensor,range,bearing,sigma\n0,1,3,0,,,,\n9,2,3,0,,,,\n" + "".join(
    f"{t},,,,{s},{r},{b},{sg}\n"
    for t, s, r, b, sg in [
        (1, "a", 1.0, "", ""),
        (3, "a", 2.0, "0.5", "0.1"),
        (2, "a", 1.5, "7.0", ""),
        (1.5, "b", 2.5, "-4", "0.2"),
        (2.5, "a", 3.0, "", ""),
        (1.2, "b", 0.5, "0.1", ""),
        (4, "a", 1.0, "", "0.3"),
        (3.9, "a", 2.0, "1e3", ""),
        (4, "b", 2.0, "", ""),
        (4, "b", 2.1, "", ""),
    ]
)


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"chunk_size": 1},
        {"chunk_size": 2},
        {"chunk_size": 3, "extra": {"clock_jumps": "drop"}},
        {"start": 1.5, "end": 3.95},
        {"topics": ("b",), "chunk_size": 1},
        {"start": 1.0, "extra": {"clock_jumps": "drop"}, "chunk_size": 2},
    ],
    ids=repr,
)
@pytest.mark.parametrize("log", ["jumps", "corridor.csv", "corridor_stereo.csv", "corridor_effects.csv"])
def test_a_csv_log_spilled_in_blocks_streams_what_one_block_streams(log, options, tmp_path):
    from certgrid.readers import ReadOptions

    path = SAMPLES / log if log != "jumps" else tmp_path / "jumps.csv"
    if log == "jumps":
        path.write_text(JUMPY)
    if "topics" in options and log != "jumps":
        options = {**options, "topics": ("sonar3",)}
    read = ReadOptions(**options)
    once = csv_outcome(path, read)
    assert not isinstance(once, str) and once[0][1] > 0
    for block in (1, 3):
        assert_same_outcome(once, csv_outcome(path, read, block))


@pytest.mark.parametrize(
    "options, times",
    [
        ({}, [1, 1.2, 1.5, 2, 2.5, 3, 3.9, 4, 4, 4]),  # in time order, equal times in file order
        ({"extra": {"clock_jumps": "drop"}}, [1, 1.5, 3, 4, 4, 4]),  # a: 1, 3, 4; b: 1.5, 4, 4
    ],
    ids=["sorted", "dropped"],
)
def test_a_csv_log_whose_clock_jumps_streams_in_time_order(options, times, tmp_path):
    # worked by hand from JUMPY's readings: a at 1, 3, 2, 2.5, 4, 3.9 and b at 1.5, 1.2, 4, 4
    from certgrid.readers import ReadOptions

    path = tmp_path / "jumps.csv"
    path.write_text(JUMPY)
    for block in (None, 1, 2):
        head, _, runs = csv_outcome(path, ReadOptions(chunk_size=2, **options), block)
        got = [float(t) for chunk in runs[0] for t in chunk[0]]
        assert got == times
        assert all(
            len(set(chunk[0].tolist()) & set(later[0].tolist())) == 0 for chunk, later in zip(runs[0], runs[0][1:])
        )


def test_a_csv_log_that_fits_is_read_once(tmp_path):
    from unittest import mock

    from certgrid.readers import ReadOptions, csvlog

    log = csvlog.open_csv(str(SAMPLES / "corridor.csv"), ReadOptions())
    with mock.patch.object(csvlog, "_rows", side_effect=AssertionError("read again")):
        assert sum(len(c) for c in log.chunks()) == log.reading_count

"""One log built in parts (time windows), in local processes or on a Dask cluster, then merged:
the same map and counts as one build, the windows of a one-sided --start/--end, one quiet
local cluster for several logs, an unreachable scheduler, and the error one build gives when
no part gives a map."""

import json
import socket
import subprocess
import sys

import numpy as np
import pytest
from conftest import (
    CORRIDOR,
    CORRIDOR_TOML,
    EFFECTS,
    REALDATA,
    SONAR_TOML,
    STEREO,
    TIAGO,
    TIAGO_SONARS,
    files_in,
    one_line,
    write,
)

from certgrid.fusion import parts as fusion_parts
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.readers.base import NOT_SELECTED
from certgrid.writers import npz

GATE_OFF = ("--set", "robot.min_translation=0", "--set", "robot.min_rotation_deg=0")


def build_arrays(**options):
    """The corridor's map (the gate off) as its NPZ holds it, and its report, from the library."""
    result = build_log(str(CORRIDOR), BuildOptions(sets=GATE_OFF[1::2], **options))
    return npz.arrays(result), result.info


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_parts_in_processes_equal_one_build(method):
    whole, rep_whole = build_arrays(method=method)
    parts, rep = build_arrays(method=method, parts=3, jobs=2)
    assert rep["engine"]["parts"] == 3 and rep["engine"]["parts_with_readings"] == 3
    assert rep["readings"]["used"] == rep_whole["readings"]["used"]
    np.testing.assert_allclose(parts["occupancy"], whole["occupancy"], atol=1e-6, rtol=0)
    for layer in ("log_odds", "m_occupied", "m_empty", "mu_occupied", "mu_empty"):
        if layer in whole:
            np.testing.assert_allclose(parts[layer], whole[layer], atol=1e-9, rtol=0)


INTEL = REALDATA / "radish-intel" / "intel-corrected.log.gz"


@pytest.mark.parametrize("method, layer", [("bayes", "log_odds"), ("borenstein", "certainty")])
@pytest.mark.parametrize(
    "log, parts",
    [(STEREO, 3), pytest.param(INTEL, 4, marks=pytest.mark.skipif(not INTEL.exists(), reason=f"{INTEL} absent"))],
)
def test_clamped_updates_in_parts_equal_one_build(log, parts, method, layer):
    """Bayes clamps after each laser or point scan and Borenstein after each reading, which does not
    commute: a part keeps each cell's updates as one clamped add, and the parts compose in time order
    into the one-process map (merged by the map-combining rule, bayes on the Intel log in 4 parts
    differed by up to 0.88 in occupancy, on corridor_stereo by 5.8 in log-odds)."""
    options = {"sets": GATE_OFF[1::2]} if log == STEREO else {"max_range": 20.0}
    whole = npz.arrays(build_log(str(log), BuildOptions(method=method, **options)))
    split = npz.arrays(build_log(str(log), BuildOptions(method=method, parts=parts, jobs=2, **options)))
    assert sorted(split) == sorted(whole)  # the parts' composing layers stay inside the merge
    np.testing.assert_allclose(split[layer], whole[layer], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(split["observed"], whole["observed"])


def test_parts_on_a_local_dask_cluster_equal_one_build():
    pytest.importorskip("dask.distributed", reason="the dask extra is not installed")
    whole, _ = build_arrays(method="dempster")
    parts, rep = build_arrays(method="dempster", engine="dask", jobs=2, parts=4)
    assert rep["engine"]["name"] == "dask" and rep["engine"]["parts"] == 4
    np.testing.assert_allclose(parts["m_occupied"], whole["m_occupied"], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(parts["observed"], whole["observed"])


def test_parts_errors(tmp_path, run):
    res = run("build", CORRIDOR, "-m", "muriel", "--parts", "2", "-o", f"{tmp_path}/")
    assert res.exit_code == 1 and "muriel maps cannot be built in parts" in res.stderr
    res = run("build", CORRIDOR, "--parts", "2", "--decay", "0.1", "-o", f"{tmp_path}/")
    assert res.exit_code == 2
    res = run("build", CORRIDOR, "--scheduler", "tcp://x:1", "-o", f"{tmp_path}/")
    assert res.exit_code == 2 and "--scheduler needs --engine dask" in res.stderr
    assert files_in(tmp_path) == []


def test_parts_report_counts_what_one_build_counts(tmp_path, run):
    """Each part's reader counts the other parts' readings as outside its window, and file-wide
    skips once per part; a part with readings but no map still counts them."""
    lines = CORRIDOR.read_text().splitlines()
    rows = [lines[0]]
    for line in lines[1:]:
        f = line.split(",")
        if f[4] and float(f[0]) < 21.0:  # the first of 3 windows: every sonar reading a no-return
            f[5] = "9.0"
        rows.append(",".join(f))
    log = tmp_path / "run.csv"
    log.write_text("\n".join(rows) + "\n")
    (tmp_path / "run.toml").write_text(CORRIDOR.with_suffix(".toml").read_text())
    reports, lines = {}, {}
    for name, extra in (("whole", ()), ("parts", ("--parts", "3", "--jobs", "2"))):
        res = run(
            "build",
            log,
            *GATE_OFF,
            "--topics",
            "sonar0,sonar3,sonar7",
            "-o",
            f"{tmp_path / name}/",
            "-f",
            "json",
            *extra,
        )
        assert res.exit_code == 0, res.output
        reports[name] = json.loads((tmp_path / name / "run.json").read_text())
        lines[name] = res.stderr.split(" readings used")[1].split("; wrote")[0]
    parts, whole = reports["parts"], reports["whole"]
    assert parts["engine"]["parts_with_readings"] == 2  # the first window gave no map
    assert whole["reader"]["skipped"] == {NOT_SELECTED: 13 * (whole["readings"]["total"] // 3)}
    assert "not selected (--topics)" in lines["whole"]  # the summary line says it as the option
    assert parts["reader"] == whole["reader"]
    assert parts["readings"] == whole["readings"]
    assert whole["readings"]["discarded"]["no return (at or beyond max range)"] > 0
    assert lines["parts"] == lines["whole"] and "outside the --start/--end window" not in lines["parts"]


def test_errors_cross_process_boundaries_whole():
    """A worker's error is pickled to certgrid's own process: the same one-line error comes back."""
    import pickle

    from certgrid.fusion.pipeline import NoReadings
    from certgrid.readers.base import InputError

    for err in (
        InputError("run.csv", "line 3: bad\\nvalue"),
        InputError("", "no file"),
        NoReadings("run.csv", "no reading could be used", {"total": 4, "used": 0, "discarded": {"x": 4}}),
    ):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err) and back.where == err.where
    assert back.readings == {"total": 4, "used": 0, "discarded": {"x": 4}}


def test_dask_with_several_logs_is_quiet_even_with_port_8787_taken(tmp_path):
    pytest.importorskip("dask.distributed", reason="the dask extra is not installed")
    taken = socket.socket()
    try:
        taken.bind(("", 8787))  # as another cluster's dashboard would; if it is in use, so much the better
        taken.listen()
    except OSError:
        pass
    try:
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "certgrid.cli.main",
                "build",
                str(CORRIDOR),
                str(EFFECTS),
                "--engine",
                "dask",
                "-o",
                f"{tmp_path}/out/",
                "-f",
                "json",
                "-q",
                *GATE_OFF,  # with the gate on, parts warn that the map can differ from one build's
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        taken.close()
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    assert files_in(tmp_path / "out") == ["corridor.json", "corridor_effects.json"]


def test_dask_makes_one_local_cluster_for_all_logs(tmp_path, run, monkeypatch):
    distributed = pytest.importorskip("dask.distributed", reason="the dask extra is not installed")
    made = []

    class Counted(distributed.LocalCluster):
        def __init__(self, *args, **kwargs):
            made.append(self)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(distributed, "LocalCluster", Counted)
    res = run("build", CORRIDOR, EFFECTS, "--engine", "dask", "--parts", "2", "-o", f"{tmp_path}/", "-f", "json", "-q")
    assert res.exit_code == 0, res.stderr
    assert len(made) == 1
    assert made[0].status.name == "closed"  # closed when the command ended


def test_windows_split_the_requested_window():
    assert fusion_parts.windows(4, 50.0, None, 62.0) == [(50.0, 53.0), (53.0, 56.0), (56.0, 59.0), (59.0, None)]
    assert fusion_parts.windows(2, None, 20.0, 62.0) == [(None, 10.0), (10.0, 20.0)]
    assert fusion_parts.windows(2, None, None, 62.0) == [(None, 31.0), (31.0, None)]
    assert fusion_parts.windows(3, 100.0, None, 62.0) == [(100.0, 100.0), (100.0, 100.0), (100.0, None)]


@pytest.mark.parametrize("window", [("--start", "50"), ("--end", "20")])
@pytest.mark.parametrize("poses", [(), ("--poses", CORRIDOR)])
def test_one_sided_windows_stay_inside_the_log(tmp_path, run, window, poses):
    """corridor.csv ends at 62.4 s: with --start 50 every part used to reach past it with --poses."""
    res = run("build", CORRIDOR, *window, *poses, "--parts", "4", "-o", f"{tmp_path}/", "-f", "json", "-q")
    assert res.exit_code == 0, res.stderr
    engine = json.loads((tmp_path / "corridor.json").read_text())["engine"]
    assert engine["parts_with_readings"] == 4
    cuts = [w[1] for w in engine["windows"][:-1]]
    if window[0] == "--start":
        assert engine["windows"][0][0] == 50 and engine["windows"][-1][1] is None and cuts[-1] < 62.4
    else:
        assert engine["windows"][0][0] is None and engine["windows"][-1][1] == 20 and cuts == [5, 10, 15]


def readings_before_their_poses(tmp_path):
    """Readings 0-30 s, poses (another log) 1000-1030 s: each of 3 parts holds readings, none placed."""
    log = write(tmp_path / "r.csv", "time,sensor,range\n" + "".join(f"{k / 2},s0,1.0\n" for k in range(61)))
    write(tmp_path / "r.toml", SONAR_TOML)
    track = write(tmp_path / "track.csv", "time,x,y,yaw\n" + "".join(f"{1000 + k},{k / 10},0,0\n" for k in range(31)))
    return log, ("--poses", track)


def no_returns(tmp_path):
    """corridor.csv with every sonar range a no-return."""
    rows = CORRIDOR.read_text().splitlines()
    fixed = [rows[0]] + [",".join(f[:5] + ["9.0"]) if f[4] else line for line in rows[1:] for f in [line.split(",")]]
    log = write(tmp_path / "nr.csv", "\n".join(fixed) + "\n")
    write(tmp_path / "nr.toml", (CORRIDOR_TOML).read_text())
    return log, ()


def start_past_the_end(tmp_path):
    return CORRIDOR, ("--start", "1000")


@pytest.mark.parametrize("case", [readings_before_their_poses, no_returns, start_past_the_end])
@pytest.mark.parametrize("engine", [("--parts", "3"), ("--parts", "3", "--jobs", "2")])
def test_no_part_gives_a_map_says_what_one_build_says(tmp_path, run, case, engine):
    log, extra = case(tmp_path)
    whole = run("build", log, *extra, "-o", f"{tmp_path}/a/")
    parts = run("build", log, *extra, *engine, "-o", f"{tmp_path}/b/")
    assert whole.exit_code == parts.exit_code == 1
    assert one_line(parts) == one_line(whole)
    assert "no part of the log" not in parts.stderr
    assert files_in(tmp_path / "a") == files_in(tmp_path / "b") == []


@pytest.mark.skipif(not TIAGO.is_dir(), reason="../shared/realdata/tiago-ros1 is not on this machine")
def test_tiago_sonar_in_parts_says_why(tmp_path, run):
    cfg = write(
        tmp_path / "tiago.toml",
        TIAGO_SONARS,
    )
    args = ("build", TIAGO / "sonar.bag", "-c", cfg, "--poses", TIAGO / "odometry.bag", "-o", f"{tmp_path}/out/")
    whole, parts = run(*args), run(*args, "--parts", "3")
    assert "no reading falls inside the pose track's time span (poses " in one_line(whole)
    assert one_line(parts) == one_line(whole)


def test_an_unreachable_scheduler_is_one_line(tmp_path, run, monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setattr(fusion_parts, "SCHEDULER_TIMEOUT", 1)
    res = run("build", CORRIDOR, "--engine", "dask", "--scheduler", "tcp://127.0.0.1:1", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    assert one_line(res).startswith("certgrid: tcp://127.0.0.1:1: cannot connect to the Dask scheduler (")
    res = run("build", CORRIDOR, "--engine", "dask", "--scheduler", "nonsense", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1 and one_line(res).startswith("certgrid: nonsense: cannot connect")
    assert files_in(tmp_path) == []


def test_parts_maps_reach_the_parent_as_files_then_none_is_left(tmp_path, monkeypatch):
    """A local worker leaves its part's large arrays in a folder of the temporary directory;
    the parent reads them back (the merged map is the one-process map) and removes them all."""
    monkeypatch.setattr(fusion_parts.tempfile, "tempdir", str(tmp_path))  # the folder goes here
    read = []
    monkeypatch.setattr(
        fusion_parts._Shipped,
        "read",
        lambda self, read_=fusion_parts._Shipped.read: read.append(self.path) or read_(self),
    )
    whole, _ = build_arrays(method="bayes")
    parts, rep = build_arrays(method="bayes", parts=2, jobs=2)
    assert rep["engine"]["parts_with_readings"] == 2
    np.testing.assert_allclose(parts["log_odds"], whole["log_odds"], atol=1e-9, rtol=0)
    assert len(read) >= 2 * 4 and all(p.startswith(str(tmp_path)) for p in read)  # each part's layers, as files
    assert list(tmp_path.iterdir()) == []


def test_parts_report_no_returns_spread_over_ranges_as_one_build_does():
    """Each part counts its no-returns that spread over many ranges; the merged report sums them."""
    a = {"flaser": {"readings": 10, "of": 100, "from_m": 10.0, "to_m": 30.0, "max_range_m": 10.0}}
    b = {"flaser": {"readings": 5, "of": 50, "from_m": 12.0, "to_m": 40.5, "max_range_m": 10.0}, "rear": a["flaser"]}
    merged = fusion_parts._beyond([a, {}, b])
    assert merged["flaser"] == {"readings": 15, "of": 150, "from_m": 10.0, "to_m": 40.5, "max_range_m": 10.0}
    assert merged["rear"] == a["flaser"] and a["flaser"]["readings"] == 10  # the parts' own left as they were


def test_the_folder_the_arrays_come_back_through_outlives_the_workers(tmp_path, monkeypatch):
    """The workers are stopped before the folder is removed: removed first, a worker still writing
    there (a build interrupted or failing) left files behind and a traceback (directory not empty)."""
    import contextlib

    monkeypatch.setattr(fusion_parts.tempfile, "tempdir", str(tmp_path))
    real, left = fusion_parts.worker_pool, []

    @contextlib.contextmanager
    def watched(jobs):
        with real(jobs) as pool:
            yield pool
        left.append([p.name for p in tmp_path.iterdir()])  # the workers stopped

    monkeypatch.setattr(fusion_parts, "worker_pool", watched)
    build_arrays(method="bayes", parts=2, jobs=2)
    assert len(left) == 1 and len(left[0]) == 1 and left[0][0].startswith("certgrid-parts-")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("method", ["bayes", "fuzzy"])
def test_parts_of_sensors_with_parameters_of_their_own_merge(method):
    """One sonar with another lobe model: the report's parameters are by sensor, and the merge reads
    the calculus's own (prior, safe set) from the first, as one build combines its groups."""
    sets = (*GATE_OFF[1::2], "sensors.sonar0.model=ribo-pinz")
    whole = build_log(str(CORRIDOR), BuildOptions(method=method, sets=sets))
    split = build_log(str(CORRIDOR), BuildOptions(method=method, sets=sets, parts=2, jobs=2))
    assert "sonar0" in whole.info["parameters"] and split.info["parameters"] == whole.info["parameters"]
    np.testing.assert_allclose(split.occupancy, whole.occupancy, atol=1e-6, rtol=0)


def test_the_summary_line_says_a_map_was_built_in_parts(tmp_path, run):
    res = run("build", CORRIDOR, "--parts", "3", "-o", f"{tmp_path}/")
    assert res.exit_code == 0
    assert res.stderr.splitlines()[-1].startswith(f"{CORRIDOR}: bayes in 3 parts, ")  # after the gate's warning
    res = run("build", CORRIDOR, "-o", f"{tmp_path}/one/")
    assert res.stderr.splitlines()[-1].startswith(f"{CORRIDOR}: bayes, ")

"""Many logs and many calculi in one `certgrid build`.

Subfolders per method, --jobs, one failure not stopping the rest."""

import json
import shutil

import numpy as np
import pytest
from conftest import CORRIDOR, CORRIDOR_TOML, files_in, write


def two_logs(tmp_path):
    a, b = tmp_path / "logs" / "a.csv", tmp_path / "logs" / "b.csv"
    a.parent.mkdir()
    for log in (a, b):
        shutil.copy(CORRIDOR, log)
        shutil.copy(CORRIDOR_TOML, log.with_suffix(".toml"))
    return a, b


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_methods_list_builds_one_map_per_calculus_in_subfolders(tmp_path, run, jobs):
    a, b = two_logs(tmp_path)
    out = tmp_path / "maps"
    res = run("build", a, b, "-m", "bayes,borenstein", "--jobs", jobs, "-o", f"{out}/", "-f", "npz,json")
    assert res.exit_code == 0, res.output
    assert files_in(out) == ["bayes", "borenstein"]
    for method in ("bayes", "borenstein"):
        assert files_in(out / method) == ["a.json", "a.npz", "b.json", "b.npz"]
        assert json.loads((out / method / "a.json").read_text())["method"] == method
    # the same map whichever process built it
    one = np.load(out / "bayes" / "a.npz")["occupancy"]
    assert (one == np.load(out / "bayes" / "b.npz")["occupancy"]).all()


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_failing_log_is_reported_and_the_others_still_build(tmp_path, run, jobs):
    a, b = two_logs(tmp_path)
    bad = write(tmp_path / "logs" / "bad.csv", "time,x,y,yaw\n0,0,0,zero\n")
    out = tmp_path / "maps"
    res = run("build", a, bad, b, "--jobs", jobs, "-o", f"{out}/", "-f", "npz")
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert any(line.startswith(f"certgrid: {bad}") for line in lines)
    assert lines[-1] == "certgrid: 1 of 3 maps failed"
    assert files_in(out) == ["a.npz", "b.npz"]  # nothing for the bad log, no partial file


def test_a_missing_log_is_said_once_for_all_its_methods(tmp_path, run):
    missing = tmp_path / "runs" / "*.bag"  # a shell glob that matched nothing
    res = run("build", missing, "-m", "bayes,dempster,fuzzy", "-o", f"{tmp_path}/maps/")
    assert res.exit_code == 1
    assert res.stderr.strip().splitlines() == [
        f"certgrid: {missing}: no such file or folder",
        "certgrid: 3 of 3 maps failed",
    ]


def test_batch_usage_errors(tmp_path, run):
    a, b = two_logs(tmp_path)
    res = run("build", a, "-m", "bayes,fuzzy", "-o", tmp_path / "stem")
    assert res.exit_code == 2 and "with several methods, -o/--output must be a folder" in res.stderr
    res = run("build", "-", a, "--jobs", "2", "-o", f"{tmp_path}/")
    assert res.exit_code == 2 and "cannot be read in parallel or in parts" in res.stderr
    res = run("build", a, "-m", "bayes,nope", "-o", f"{tmp_path}/")
    assert res.exit_code == 2 and "nope: choose from" in res.stderr

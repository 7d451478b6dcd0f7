"""One log built in parts (time windows), locally or on a Dask cluster, then merged (#9)."""
import json

import numpy as np
import pytest

from conftest import ROOT, files_in

CORRIDOR = ROOT / "sample_logs" / "corridor.csv"
GATE_OFF = ("--set", "robot.min_translation=0", "--set", "robot.min_rotation_deg=0")


def build(run, out, *args):
    res = run("build", CORRIDOR, *GATE_OFF, "-o", f"{out}/", "-q", "-f", "npz,json", *args)
    assert res.exit_code == 0, res.output
    return np.load(out / "corridor.npz"), json.loads((out / "corridor.json").read_text())


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_parts_in_processes_equal_one_build(tmp_path, run, method):
    whole, rep_whole = build(run, tmp_path / "whole", "-m", method)
    parts, rep = build(run, tmp_path / "parts", "-m", method, "--parts", "3", "--jobs", "2")
    assert rep["engine"]["parts"] == 3 and rep["engine"]["parts_with_readings"] == 3
    assert rep["readings"]["used"] == rep_whole["readings"]["used"]
    np.testing.assert_allclose(parts["occupancy"], whole["occupancy"], atol=1e-6, rtol=0)
    for layer in ("log_odds", "m_occupied", "m_empty", "mu_occupied", "mu_empty"):
        if layer in whole.files:
            np.testing.assert_allclose(parts[layer], whole[layer], atol=1e-9, rtol=0)


def test_parts_on_a_local_dask_cluster_equal_one_build(tmp_path, run):
    pytest.importorskip("dask.distributed", reason="the dask extra is not installed")
    whole, _ = build(run, tmp_path / "whole", "-m", "dempster")
    parts, rep = build(run, tmp_path / "dask", "-m", "dempster", "--engine", "dask", "--jobs", "2", "--parts", "4")
    assert rep["engine"]["name"] == "dask" and rep["engine"]["parts"] == 4
    np.testing.assert_allclose(parts["m_occupied"], whole["m_occupied"], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(parts["observed"], whole["observed"])


def test_parts_errors(tmp_path, run):
    res = run("build", CORRIDOR, "-m", "moravec", "--parts", "2", "-o", f"{tmp_path}/")
    assert res.exit_code == 1 and "moravec maps cannot be built in parts" in res.stderr
    res = run("build", CORRIDOR, "--parts", "2", "--decay", "0.1", "-o", f"{tmp_path}/")
    assert res.exit_code == 2
    res = run("build", CORRIDOR, "--scheduler", "tcp://x:1", "-o", f"{tmp_path}/")
    assert res.exit_code == 2 and "--scheduler needs --engine dask" in res.stderr
    assert files_in(tmp_path) == []

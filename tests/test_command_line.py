"""The command line as a whole: --version, ``methods`` and its listing, -q and the JSON schema on
every command, number options that must be finite and counts that must be positive (usage
errors, exit 2), and a missing log as bad input for info as for build."""

import json

import pytest
from conftest import CORRIDOR, SAMPLES, files_in

from certgrid.cli.main import certgrid_version


def test_version(run):
    r = run("--version")
    assert r.exit_code == 0 and r.output.strip() == f"certgrid {certgrid_version()}"


def test_methods_lists_parameters_with_paper_references(run):
    r = run("methods", "--json")
    listing = json.loads(r.output)
    assert listing["schema"] == 1
    doc = {m["name"]: m for m in listing["methods"]}
    params = {p["name"]: p for p in doc["bayes"]["parameters"]}
    assert params["p_e"]["default"] == 0.3 and "[Ivanjko09]" in params["p_e"]["reference"]
    assert params["p_o"]["default"]["ribo-pinz"] == 0.6
    assert set(doc["bayes"]["models"]) == {"quadratic", "ribo-pinz", "murphy", "chavez-bendtsen", "wedge"}
    text = run("methods").output
    assert "max_occupied = 0.98" in text


def test_every_build_command_takes_q_and_its_json_has_the_schema(tmp_path, run):
    listing = run("methods", "--json", "-q")
    assert listing.exit_code == 0 and json.loads(listing.output)["schema"] == 1 and listing.stderr == ""
    bench = run("bench", "-n", "200", "--repeat", "1", "-m", "bayes,dempster", "--json", "-q")
    assert bench.exit_code == 0, bench.output
    doc = json.loads(bench.output)
    assert doc["schema"] == 1 and [r["method"] for r in doc["benchmarks"]] == ["bayes", "dempster"]
    assert doc["targets"][0]["method"] == "dempster" and isinstance(doc["targets"][0]["met"], bool)
    corridor = CORRIDOR
    info = run("info", corridor, "-q", "--json")
    assert info.exit_code == 0 and json.loads(info.output)["schema"] == 1 and info.stderr == ""
    build = run("build", corridor, "-q", "-f", "json", "-o", f"{tmp_path}/")
    assert build.exit_code == 0 and build.stderr == ""
    assert json.loads((tmp_path / "corridor.json").read_text())["schema"] == 1


@pytest.mark.parametrize(
    "args",
    [
        ["build", CORRIDOR, "--decay", "nan"],
        ["build", CORRIDOR, "--decay", "inf"],
        ["build", CORRIDOR, "-r", "inf"],
        ["build", CORRIDOR, "--max-range", "nan"],
        ["build", CORRIDOR, "--free-thresh", "nan"],
        ["build", CORRIDOR, "--snapshot-every", "nan"],
        ["build", CORRIDOR, "--start", "nan"],
        ["fuse", CORRIDOR, CORRIDOR, "--prior", "nan"],
        ["bench", "--size", "inf"],
    ],
)
def test_nan_and_inf_are_usage_errors(tmp_path, run, args):
    result = run(*args, "-o", tmp_path / "out") if args[0] != "bench" else run(*args)
    assert result.exit_code == 2
    assert "is not a finite number" in result.stderr
    assert "Traceback" not in result.stderr
    assert files_in(tmp_path / "out") == []


@pytest.mark.parametrize(
    "args, hint",
    [
        (["bench", "--repeat", "0", "-n", "100"], "--repeat"),  # was an IndexError traceback
        (["bench", "-n", "0", "--repeat", "1"], "--readings"),  # was a silent 16-reading benchmark
        (["bench", "-n", "-5", "--repeat", "1"], "--readings"),
        (["info", CORRIDOR, "--set", "nokey"], "--set"),  # exit 1 before; build said 2
    ],
)
def test_counts_and_assignments_are_usage_errors(run, args, hint):
    result = run(*args)
    assert result.exit_code == 2, result.stderr
    assert hint in result.stderr.strip().splitlines()[-1] and "Traceback" not in result.stderr


def test_a_missing_log_is_bad_input_for_info_as_for_build(tmp_path, run):
    for command in (["info"], ["build", "-o", f"{tmp_path}/"]):
        result = run(*command, tmp_path / "none.csv")
        assert (
            result.exit_code == 1
            and result.stderr.strip() == f"certgrid: {tmp_path / 'none.csv'}: no such file or folder"
        )


def test_two_logs_of_one_name_are_named_before_any_work(tmp_path, run):
    for d in ("d1", "d2"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "run.csv").write_text((SAMPLES / "corridor.csv").read_text())
    a, b = tmp_path / "d1" / "run.csv", tmp_path / "d2" / "run.csv"
    res = run("build", a, b, "-c", SAMPLES / "corridor.toml", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 2
    want = f"Error: {a} and {b} would both write {tmp_path}/out/run.*; build them with separate -o folders, one"
    assert want in res.stderr
    assert not (tmp_path / "out").exists()
    res = run("build", a, a, "-c", SAMPLES / "corridor.toml", "-o", f"{tmp_path}/out/")
    assert (
        res.exit_code == 2
        and f"Error: {a} is given twice: both would write {tmp_path}/out/run.*; give it once" in res.stderr
    )

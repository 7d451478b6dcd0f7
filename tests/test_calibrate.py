"""``certgrid calibrate``: sensor parameters recovered from simulated logs, the AUC it raises, the
config it writes read back by ``build``, and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from certgrid.analysis.calibrate import calibrate
from certgrid.fusion.build import build_log
from certgrid.fusion.options import BuildOptions
from certgrid.readers.config import dump_config, load_config
from tests.conftest import one_line_error, write

SAMPLE = Path(__file__).resolve().parent.parent / "sample_logs"
WORLD = SAMPLE / "corridor_world.yaml"
PIONEER = '[grid]\nresolution = 0.1\n[robot]\npreset = "pioneer3dx"\n'
LASER = '[grid]\nresolution = 0.1\n[sensors.front]\nkind = "laser"\nx = 0.1\ny = 0.0\nyaw_deg = 0.0\nmax_range = 3.0\n'


def near(value: float, truth: float, share: float = 0.10) -> bool:
    return abs(value - truth) <= share * truth


@pytest.fixture(scope="module")
def narrow_log(tmp_path_factory) -> tuple[Path, Path]:
    """A Pioneer whose sonars have an 8 degree lobe, 3 % range noise and 10 % outliers (reach 3 m),
    and a config that says nothing of them (the preset's 12.5 degrees)."""
    from click.testing import CliRunner

    from certgrid.cli.main import cli

    d = tmp_path_factory.mktemp("narrow")
    sim = write(d / "sim.toml", PIONEER + "".join(f"[sensors.sonar{i}]\nhalf_angle_deg = 8.0\n" for i in range(16)))
    args = [str(WORLD), "--config", str(sim), "--path", str(SAMPLE / "corridor_path.csv"), "--noise", "0.03"]
    args += ["--effects", "outliers", "--outlier-rate", "0.1", "--sensor-range", "3", "--seed", "1", "-q"]
    result = CliRunner().invoke(cli, ["simulate", *args, "-o", str(d / "narrow.csv")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return d / "narrow.csv", write(d / "start.toml", PIONEER)


def test_dump_config_reads_back_to_the_same_tables(tmp_path):
    data = {
        "grid": {"resolution": 0.05, "bounds": [-1.0, -2.0, 3.5, 4.0]},
        "robot": {"preset": "pioneer3dx", "shared": True},
        "sensors": {"robot1/laser": {"kind": "laser", "yaw_deg": -90.0, "max_range": 8.0}},
        "method": {"bayes": {"model": "wedge", "e_hit": 0.05}, "fuzzy": {"safe_set": "less-conservative"}},
    }
    text = dump_config(data, "a header\nof two lines")
    assert text.startswith("# a header\n# of two lines\n")
    assert load_config(str(write(tmp_path / "c.toml", text))).data == data


def test_truth_recovers_the_simulated_lobe_noise_and_outlier_rate(narrow_log):
    log, start = narrow_log
    c = calibrate([log], truth=WORLD, options=BuildOptions(config_path=str(start)), model="wedge")
    (fit,) = c.fits
    assert fit.kind == "sonar" and fit.given_half_angle_deg == 12.5
    assert near(fit.half_angle_deg, 8.0) and near(fit.noise, 0.03) and near(fit.outlier_rate, 0.1)
    assert fit.explained > fit.explained_before + 0.2  # the narrow lobe explains the readings
    # a phantom is an outlier landing short of the wall, a miss one landing past it: together
    # about the outlier rate
    assert 0.05 < fit.e_hit < 0.1 and 0.8 * 0.1 < fit.e_hit + fit.e_miss < 1.2 * 0.1
    # the rates the maps choose: never a lower AUC, nor a lower F1, than the given wedge's
    assert c.method_values["model"] == "wedge" and c.given["e_hit"] == 0.05
    assert c.auc_after >= c.auc_before and c.f1_after >= c.f1_before


def test_moravecs_iteration_learns_e_hit_without_the_truth(narrow_log):
    log, start = narrow_log
    sim = log.parent / "sim.toml"  # the lobe known: a map cannot measure the lobe that drew it
    truth = calibrate([log], truth=WORLD, options=BuildOptions(config_path=str(sim)), model="wedge").fits[0]
    own = calibrate([log], options=BuildOptions(config_path=str(sim)), model="wedge")
    assert own.reference == "self" and 2 <= len(own.iterations) <= 6
    assert near(own.fits[0].e_hit, truth.e_hit, 0.15)
    assert own.sensor_values == {}  # no lobe written without a truth


def test_calibrating_the_sample_corridor_raises_its_auc(tmp_path):
    c = calibrate([SAMPLE / "corridor.csv"], truth=WORLD)
    assert c.auc_after > c.auc_before + 0.002 and c.f1_after >= c.f1_before
    assert c.fits[0].half_angle_deg == 12.5  # the sample's own Polaroid lobe
    assert near(c.fits[0].noise, 0.01)  # simulated with --noise 0.01


def test_the_written_config_builds_the_map_calibrate_scored(tmp_path, run):
    out = tmp_path / "robot.toml"
    result = run("calibrate", SAMPLE / "corridor.csv", "--truth", WORLD, "-o", out, "--json", "-q")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert doc["schema"] == 1 and doc["given"]["p_o"] == 0.7
    values = doc["method_values"]
    assert load_config(str(out)).methods["bayes"] == values
    m = build_log(str(SAMPLE / "corridor.csv"), BuildOptions(config_path=str(out)))
    sets = tuple(
        f"method.bayes.{k}={v!r}" if not isinstance(v, str) else f'method.bayes.{k}="{v}"' for k, v in values.items()
    )
    ref = build_log(str(SAMPLE / "corridor.csv"), BuildOptions(sets=sets))
    assert np.array_equal(m.occupancy, ref.occupancy)
    # never overwritten unless asked
    before = out.read_bytes()
    again = run("calibrate", SAMPLE / "corridor.csv", "--truth", WORLD, "-o", out)
    one_line_error(again, "robot.toml", "already exists")
    assert out.read_bytes() == before


def test_laser_hit_and_miss_probabilities_follow_the_outliers(tmp_path, run):
    cfg = write(tmp_path / "laser.toml", LASER)
    probabilities = []
    for rate in (0.0, 0.3):
        log = tmp_path / f"laser{rate}.csv"
        args = ["simulate", WORLD, "--config", cfg, "--path", SAMPLE / "corridor_path.csv", "--laser-beams", "31"]
        args += ["--effects", "outliers", "--outlier-rate", rate, "--seed", "2", "-q", "-o", log]
        assert run(*args).exit_code == 0
        (fit,) = calibrate([log], truth=WORLD, options=BuildOptions(config_path=str(cfg))).fits
        assert fit.kind == "laser" and near(fit.outlier_rate + 1e-3, rate + 1e-3, 0.15 if rate else 10)
        probabilities.append((fit.p_hit, fit.p_miss))
    (clean_hit, clean_miss), (noisy_hit, noisy_miss) = probabilities
    assert clean_hit > 0.9 and clean_miss < 0.05
    assert noisy_hit < clean_hit - 0.1 and noisy_miss > clean_miss


def test_the_summary_says_each_value_given_and_written(tmp_path, run):
    result = run("calibrate", SAMPLE / "corridor.csv", "--truth", WORLD, "-o", tmp_path / "c.toml")
    assert result.exit_code == 0
    text = (tmp_path / "c.toml").read_text()
    p_o = load_config(str(tmp_path / "c.toml")).methods["bayes"]["p_o"]
    assert f"# method.bayes.p_o: 0.7 -> {p_o!r}" in text and f"method.bayes.p_o: 0.7 -> {p_o!r}" in result.output


def test_a_truth_of_another_place_is_refused(tmp_path, run):
    """A 2 m square room with no wall: the corridor's readings lie near none of its walls."""
    write(tmp_path / "other.pgm", "P2\n40 40\n255\n" + "254 " * 1600 + "\n")
    yaml = "image: other.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
    write(tmp_path / "other.yaml", yaml + "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    result = run("calibrate", SAMPLE / "corridor.csv", "--truth", tmp_path / "other.yaml", "-o", tmp_path / "c.toml")
    one_line_error(result, "other.yaml", "is it a map of this place")
    assert not (tmp_path / "c.toml").exists()


def test_without_a_truth_only_the_wedge_is_learnt(tmp_path, run):
    result = run("calibrate", SAMPLE / "corridor.csv", "-o", tmp_path / "c.toml")
    assert result.exit_code == 2 and "--model wedge" in result.output
    laser = tmp_path / "laser.csv"
    args = [
        "simulate",
        WORLD,
        "--config",
        write(tmp_path / "laser.toml", LASER),
        "--path",
        SAMPLE / "corridor_path.csv",
    ]
    assert run(*args, "--laser-beams", "11", "-q", "-o", laser).exit_code == 0
    one_line_error(run("calibrate", laser, "--model", "wedge", "-o", tmp_path / "c.toml"), "laser.csv", "no sonar")


def test_errors_are_one_line(tmp_path, run):
    missing = run("calibrate", tmp_path / "missing.csv", "--truth", WORLD, "-o", tmp_path / "c.toml")
    one_line_error(missing, "missing.csv")
    result = run("calibrate", SAMPLE / "corridor.csv", "--truth", tmp_path / "none.yaml", "-o", tmp_path / "c.toml")
    one_line_error(result, "none.yaml")
    assert not (tmp_path / "c.toml").exists()

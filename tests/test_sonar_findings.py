"""benchmarks/sonar_findings.py in small: one hard run, the verdicts' direction, the Mahalanobis gap."""

import importlib.util
import sys

import numpy as np
import pytest
from conftest import ROOT

from certgrid.analysis.compare import mahalanobis_figures, mahalanobis_gap
from certgrid.readers.mapfile import load_map


@pytest.fixture(scope="module")
def findings():
    spec = importlib.util.spec_from_file_location("sonar_findings", ROOT / "benchmarks" / "sonar_findings.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["sonar_findings"] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def back(findings, tmp_path_factory):
    """The there-and-back run (smooth walls, 3 % outliers), seed 0: figures per calculus."""
    folder = str(tmp_path_factory.mktemp("findings"))
    scenario = next(s for s in findings.SCENARIOS if s.name == "back")
    log = findings.simulate_log(scenario, 0, folder)
    truth = load_map(str(findings.WORLD))
    rows = {m: (m, ()) for m in ("bayes", "dempster", "muriel", "tbf")}
    rows["paper"] = ("muriel", ("method.muriel.specular_shadow=false",))
    return {k: findings.measure(log, m, sets, truth, folder) for k, (m, sets) in rows.items()}


def test_muriel_is_not_among_the_best_two_at_the_maps_threshold(back):
    """[Ivanjko09]'s "D-S and MURIEL the best two" does not come out: D-S's F1 is well above MURIEL's."""
    assert back["dempster"]["f1"] > back["muriel"]["f1"] + 0.1
    assert back["bayes"]["f1"] > back["muriel"]["f1"] + 0.1


def test_muriel_has_the_fewest_phantoms_only_with_the_specular_shadow(back):
    """Behind smooth walls: MURIEL with the shadow marks fewer phantom cells than bayes, the paper's steps more."""
    assert back["muriel"]["beyond"] < back["bayes"]["beyond"] < back["paper"]["beyond"]
    assert back["paper"]["f1"] > back["muriel"]["f1"]  # what the shadow costs


def test_tbf_walls_are_segmented(back):
    assert back["tbf"]["recall"] < 0.5 * back["bayes"]["recall"]
    assert back["tbf"]["best_f1"] < 0.5 * back["bayes"]["best_f1"]  # missing walls, not a threshold


def test_the_mahalanobis_mean_of_a_perfect_map_is_two_and_its_gap_zero():
    rng = np.random.default_rng(0)
    walls = rng.integers(0, 50, (200, 2)).astype(np.float64)
    same = mahalanobis_figures(walls, walls)["mahalanobis_mean"]
    assert same == pytest.approx(2.0)
    assert mahalanobis_gap(same) == pytest.approx(0.0, abs=1e-12)
    huddled = mahalanobis_figures(walls, walls.mean(axis=0) + 0.1 * (walls - walls.mean(axis=0)))
    assert huddled["mahalanobis_mean"] < same  # "lower is better" would prefer it
    assert mahalanobis_gap(huddled["mahalanobis_mean"]) > 1.9
    assert mahalanobis_gap(None) is None


def test_rank_correlation(findings):
    assert findings.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert findings.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert findings.ranks([3.0, 1.0, 3.0]).tolist() == [2.5, 1.0, 2.5]

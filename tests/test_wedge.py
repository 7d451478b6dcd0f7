"""bayes's sonar wedge model ([Moravec88] eq 18-28): hand-computed updates on a tiny grid, the map
read before each reading, noninformative errors, the beam's edge, no-return readings, decay, the
report, parts refused, and the sample corridor against its world."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from certgrid.fusion import METHODS
from certgrid.fusion.calculus import lobe_model
from certgrid.fusion.geometry import Frame, Grid
from certgrid.fusion.pipeline import method_params
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor

ROOT = Path(__file__).resolve().parents[1]
RES = 0.1
GRID = Grid(0.0, 0.0, RES, 12, 11)
SX, SY = 0.05, 0.55  # the centre of cell (row 5, column 0); the beam points along +x
E_HIT, E_MISS = 0.1, 0.05


def make(half_angle=0.2, **given):
    sensor = Sensor("s0", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=half_angle, min_range=0.0, max_range=1.0)
    given = {"model": "wedge", "e_hit": E_HIT, "e_miss": E_MISS, **given}
    params = method_params(METHODS["bayes"], [sensor], given, "test")
    return METHODS["bayes"](Frame.for_reach(GRID, 1.2), [sensor], params)


def reading(R=0.6, occupied=True, t=0.0, n=1):
    one = lambda v, dt: np.full(n, v, dt)  # noqa: E731
    return Beams(
        np.arange(n, dtype=np.float64) + t,
        one(0, np.int32),
        one(SX, np.float64),
        one(SY, np.float64),
        one(0.0, np.float64),
        one(R, np.float32),
        one(occupied, bool),
    )


def log_odds(calc) -> np.ndarray:
    return calc.result().layers["log_odds"]


def at(L, di, dj):
    """The cell di rows, dj columns from the sensor's cell."""
    return L[5 + di, dj]


def cone_arcs(half_angle):
    """Cells (di, dj) of the cone by hand: centre within the half angle, arc round(hypot)."""
    arcs: dict[int, list] = {}
    for di in range(-10, 11):
        for dj in range(0, 11):
            if abs(math.atan2(di, dj)) <= half_angle:
                arcs.setdefault(int(math.floor(math.hypot(di, dj) + 0.5)), []).append((di, dj))
    return arcs


def test_one_reading_on_the_prior_map():
    """Interior on the axis: log(e_miss / (1 - e_hit)) (eq 24-27). Range surface at R = 0.6 m, arc 6: the
    cells (0, 6) and (+-1, 6) (hypot 6.08; (+-2, 6) lies at 0.32 rad, outside 0.2), n = 3;
    b = S (n - 1) / (n - P(R)), ratio [(1 - e_miss) + b e_miss] / [b (1 - e_hit) + e_hit] (eq 18, 22, 23, 26, 27)."""
    calc = make()
    calc.integrate(reading())
    L = log_odds(calc)
    assert at(L, 0, 3) == pytest.approx(math.log(E_MISS / (1 - E_HIT)), abs=1e-12)
    assert at(L, 0, 1) == pytest.approx(math.log(E_MISS / (1 - E_HIT)), abs=1e-12)
    arcs = cone_arcs(0.2)
    assert sorted(arcs[6]) == [(-1, 6), (0, 6), (1, 6)]
    d = 0.5 * (1 - E_MISS) + 0.5 * E_HIT  # eq 28 at p(o|A) = 0.5
    S = 1 - (1 - d) ** 3
    before = sum(len(arcs[k]) for k in range(6))
    P = S * (1 - d) ** before  # eq 18: the pulse passed every nearer arc
    b = S * 2 / (3 - P)
    want = math.log(((1 - E_MISS) + b * E_MISS) / (b * (1 - E_HIT) + E_HIT))
    assert at(L, 0, 6) == pytest.approx(want, abs=1e-9)
    assert want > 0.05
    # beyond the range arc, and outside the cone: no change
    assert at(L, 0, 7) == 0.0 and at(L, 2, 6) == 0.0 and at(L, 3, 3) == 0.0
    # an off-axis range-surface cell gets less (its errors creep toward 1/2)
    assert 0 < at(L, 1, 6) < at(L, 0, 6)


def test_a_second_reading_reads_the_map():
    """The same reading again: the interior is cleared and the surface more likely occupied, so the
    map explains the echo better and the range surface gains less (S and P(R) changed); the interior
    gains the same again (its ratio does not depend on the map)."""
    calc = make()
    calc.integrate(reading())
    first = log_odds(calc).copy()
    calc.integrate(reading(t=1.0))
    second = log_odds(calc) - first
    assert 0 < at(second, 0, 6) < at(first, 0, 6) - 1e-3
    assert at(second, 0, 3) == pytest.approx(at(first, 0, 3), abs=1e-12)


def test_noninformative_errors_leave_the_map_unchanged():
    """e_hit = e_miss = 1/2: random readings, p(M|o)_err = p(M|not o)_err ([Moravec88], Measurement Errors)."""
    calc = make(e_hit=0.5, e_miss=0.5)
    calc.integrate(reading(n=3))
    calc.integrate(reading(R=1.0, occupied=False, t=5.0))
    assert np.all(log_odds(calc) == 0.0)


def test_the_edge_of_the_beam_gets_less_than_the_axis():
    """Interior cell (1, 3) at 0.3217 rad of a 0.4 rad beam: e(theta) = 1/2 - (1/2 - e)(1 - (theta/theta0)^2)."""
    calc = make(half_angle=0.4)
    calc.integrate(reading())
    L = log_odds(calc)
    k = 1 - (math.atan2(1, 3) / 0.4) ** 2
    em, eh = 0.5 - (0.5 - E_MISS) * k, 0.5 - (0.5 - E_HIT) * k
    assert at(L, 1, 3) == pytest.approx(math.log(em / (1 - eh)), abs=1e-6)
    assert at(L, 0, 3) < at(L, 1, 3) < 0


def test_a_no_return_reading_only_clears():
    """A no-return reading (max range, not occupied) has only an interior, its last arc included."""
    calc = make()
    calc.integrate(reading(R=1.0, occupied=False))
    L = log_odds(calc)
    assert L.max() == 0.0
    assert at(L, 0, 10) == pytest.approx(math.log(E_MISS / (1 - E_HIT)), abs=1e-12)
    assert np.count_nonzero(L) == sum(len(v) for k, v in cone_arcs(0.2).items() if k <= 10)


def test_decay_reads_the_map_at_each_readings_time():
    """With decay, a chunk's readings read the map as it stood at their time: one chunk equals one
    reading a chunk (1e-9)."""
    beams = Beams(
        np.array([0.0, 0.5, 1.5, 3.0]),
        np.zeros(4, np.int32),
        np.full(4, SX),
        np.array([SY, SY, SY + 0.1, SY]),
        np.array([0.0, 0.05, -0.05, 0.0]),
        np.array([0.6, 0.6, 0.5, 0.7], np.float32),
        np.array([True, True, True, False]),
    )
    bulk, single = make(), make()
    bulk.decay = single.decay = 0.3
    bulk.integrate(beams)
    for i in range(len(beams)):
        single.integrate(beams.take(slice(i, i + 1)))
    np.testing.assert_allclose(log_odds(bulk), log_odds(single), atol=1e-9)
    assert np.abs(log_odds(bulk)).max() > 0.5


def build(tmp_path, *extra):
    from certgrid.cli.main import cli

    log = str(ROOT / "sample_logs" / "corridor.csv")
    args = ["build", log, "--method", "bayes", "--set", "method.bayes.model=wedge", "-o", f"{tmp_path}/", "-q"]
    return CliRunner().invoke(cli, [*args, *extra])


def test_the_sample_corridor_against_its_world(tmp_path):
    """Measured: AUC 0.998, accuracy 0.865, precision 0.966, recall 0.343, 15 false occupied in free
    space (quadratic: AUC 0.899, accuracy 0.711, 588 false occupied)."""
    from certgrid.analysis.compare import compare_maps

    built = build(tmp_path)
    assert built.exit_code == 0, built.output
    report = json.loads((tmp_path / "corridor.json").read_text())
    assert report["order_dependent"] is True and report["parameters"]["model"] == "wedge"
    (s,) = compare_maps([tmp_path / "corridor.npz"], ROOT / "sample_logs" / "corridor_world.yaml", truth_resample=True)
    s = s.to_dict()
    assert s["auc"] > 0.95 and s["accuracy"] > 0.8 and s["false_occupied_free"] < 100


def test_parts_are_refused(tmp_path):
    """A wedge reading reads the map built before it: parts built apart are not the log's map."""
    built = build(tmp_path, "--parts", "2")
    assert built.exit_code == 1
    assert "wedge" in built.output and "parts" in built.output and "Traceback" not in built.output
    assert len(built.output.strip().splitlines()) == 1


def test_methods_say_wedge_is_order_dependent():
    from certgrid.fusion.describe import method_docs, methods_text

    (bayes,) = [m for m in method_docs() if m["name"] == "bayes"]
    assert "wedge" in bayes["models"] and bayes["order_dependent_models"] == ["wedge"]
    assert "order-dependent: no (yes with model wedge)" in methods_text([bayes])


def test_wedge_and_bulk_sensors_together_keep_time_order():
    """A wedge sensor and a quadratic one interleaved: the quadratic readings between two wedge
    readings are in the map the second reads, so one chunk equals one reading a chunk (1e-9), and
    differs from the wedge readings all taken first."""
    sensors = [
        Sensor("w", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=0.2, min_range=0.0, max_range=1.0, model="wedge"),
        Sensor("q", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=0.2, min_range=0.0, max_range=1.0),
    ]
    params = method_params(METHODS["bayes"], sensors, {}, "test")
    assert [lobe_model(s, p) for s, p in zip(sensors, params)] == ["wedge", "quadratic"]
    fresh = lambda: METHODS["bayes"](Frame.for_reach(GRID, 1.2), sensors, params)  # noqa: E731
    n = 6
    beams = Beams(
        np.arange(n, dtype=np.float64),
        np.array([0, 1, 0, 1, 1, 0], np.int32),
        np.full(n, SX),
        np.full(n, SY),
        np.zeros(n),
        np.full(n, 0.6, np.float32),
        np.ones(n, bool),
    )
    bulk, single, wedges_first = fresh(), fresh(), fresh()
    bulk.integrate(beams)
    for i in range(n):
        single.integrate(beams.take(slice(i, i + 1)))
    order = np.argsort(beams.sensor, kind="stable")
    for i in order.tolist():
        wedges_first.integrate(beams.take(slice(i, i + 1)))
    np.testing.assert_allclose(log_odds(bulk), log_odds(single), atol=1e-9)
    assert np.abs(log_odds(bulk) - log_odds(wedges_first)).max() > 1e-3
    assert bulk.order_dependent

"""MURIEL ([Ivanjko09] §3.5, eq 30-33): hand-built cases, the sample corridor, the Intel log, quality.

Hand values: delta(1 m) = 0.01 + 0.015 = 0.025 m (eq 32), alpha(1 m) = 0.6 x 0.75 = 0.45
(eq 33); with 10 cm cells delta_eff(1 m) = sqrt(0.025^2 + 0.1^2 / 12) = 0.03819 m, and a
sonar of half-angle 12.5 degrees has sigma = 6.25 degrees = 0.10908 rad, so one reading's
surface evidence at the cell on its axis at its range is
ln(1 + 0.45 / (2 pi 0.03819 0.10908 F)) = ln(1 + 17.19 / F) = 1.0044 for F = 10, and
its freespace evidence at a cell 0.5 m before the range, 0.5 m from the sensor, is
ln(1 - alpha(0.5) Phi(0.5 / delta(0.5))) = ln(1 - 0.525) = -0.7444.
"""

import json
import math

import numpy as np
import pytest
from conftest import REALDATA, ROOT, report_of, write

from certgrid.fusion import METHODS, muriel
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.geometry import Frame, Grid
from certgrid.fusion.muriel import Muriel
from certgrid.fusion.pipeline import method_params
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor

CORRIDOR = ROOT / "sample_logs" / "corridor.csv"
WORLD = ROOT / "sample_logs" / "corridor_world.yaml"
INTEL = REALDATA / "radish-intel" / "intel-corrected.log.gz"


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    """The CLI finds calculi in METHODS; make sure muriel is there (also before it is registered)."""
    monkeypatch.setitem(METHODS, "muriel", Muriel)


def make(**given):
    sensor = Sensor(
        "s0", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=math.radians(12.5), min_range=0.0, max_range=3.0
    )
    params = method_params(Muriel, [sensor], given, "test")
    grid = Grid(-0.05, -1.05, 0.1, 31, 21)  # cell centres on x = 0.0 .. 3.0, y = -1.0 .. 1.0
    return Muriel(Frame.for_reach(grid, 3.0 + Muriel.margin(sensor, params[0])), [sensor], params)


def beams(*readings):
    """Beams from (t, x, y, yaw, range) tuples (one sonar)."""
    t, x, y, yaw, r = (np.array(v, np.float64) for v in zip(*readings))
    return Beams(t, np.zeros(len(t), np.int32), x, y, yaw, r.astype(np.float32), np.ones(len(t), bool))


def at(result, layer, x, y):
    i, j = result.grid.cell_of(x, y)
    return float(result.layers[layer][i, j])


def test_sensor_model_hand_values():
    assert muriel.delta(1.0) == pytest.approx(0.025)
    assert float(muriel.alpha(1.0)) == pytest.approx(0.45)
    assert float(muriel.alpha(4.0)) == 0.0 and float(muriel.alpha(7.0)) == 0.0
    assert float(muriel.normal_cdf(0.0)) == pytest.approx(0.5)
    assert float(muriel.normal_cdf(1.0)) == pytest.approx(0.841345, abs=1e-6)
    # the lookup table holds eq 30 (surface side) and -eq 31's Gaussian integral (freespace side)
    table = muriel.lookup_table(0.1).reshape(muriel.ROWS, muriel.COLS)
    row = lambda rho: int(rho / muriel.STEP)  # noqa: E731
    col = lambda z: int((z + muriel.Z_BEYOND) / muriel.STEP)  # noqa: E731
    assert table[row(1.0), col(0.0)] == pytest.approx(float(muriel.surface_part(1.0025, 0.0025, 0.1)), rel=1e-6)
    assert table[row(1.0), col(0.0)] == pytest.approx(0.45 / (2 * math.pi * 0.038188), rel=5e-3)  # bin centre 1.0025 m
    assert table[row(0.5), col(0.4)] == pytest.approx(-0.525, rel=2e-3)
    assert table[row(2.0), col(-0.29)] == 0.0  # 0.29 m behind the range: no evidence
    assert table[row(1.0), col(0.1)] < 0 < table[row(1.0), col(0.05)]  # the surface side ends 2 delta_eff before R


def test_one_reading_hand_values():
    calc = make()
    calc.integrate(beams((0, 0.0, 0.0, 0.0, 1.0)))
    r = calc.result()
    assert at(r, "surface_llr", 1.0, 0.0) == pytest.approx(math.log1p(17.19 / 10.0), rel=3e-3)
    assert at(r, "freespace_llr", 0.5, 0.0) == pytest.approx(math.log(1 - 0.525), rel=3e-3)
    assert at(r, "log_odds", 1.0, 0.0) == pytest.approx(at(r, "surface_llr", 1.0, 0.0))
    assert at(r, "surface_llr", 2.0, 0.0) == 0.0 and not r.observed[r.grid.cell_of(2.0, 0.0)]
    assert r.occupancy[r.grid.cell_of(1.0, 0.0)] > 0.5 > r.occupancy[r.grid.cell_of(0.5, 0.0)]


def test_pose_buckets_skip_a_redundant_reading_and_keep_a_new_angle_class():
    """Step 1: the second reading from the same pose is skipped; one from a new angle class counts."""
    once, twice, third = make(), make(), make()
    first = (0, 0.0, 0.0, 0.0, 1.0)
    once.integrate(beams(first))
    twice.integrate(beams(first, (1, 0.0, 0.0, 0.0, 1.0)))
    # from (0.4, 0.6) the cell (1, 0) is 0.849 m away, at 135 - 180 = -45 degrees: another angle class
    other = (2, 0.4, 0.6, math.atan2(-0.6, 0.6), math.hypot(0.6, 0.6))
    third.integrate(beams(first, (1, 0.0, 0.0, 0.0, 1.0), other))
    a, b, c = once.result(), twice.result(), third.result()
    for layer in ("surface_llr", "freespace_llr"):
        np.testing.assert_array_equal(a.layers[layer], b.layers[layer])
    assert b.info["muriel"]["readings_redundant"] == 1  # every pair of the second reading was redundant
    assert b.info["muriel"]["redundant_pairs"] == b.info["muriel"]["pairs"] // 2
    assert at(c, "surface_llr", 1.0, 0.0) > at(b, "surface_llr", 1.0, 0.0) + 0.5
    assert at(c, "surface_buckets", 1.0, 0.0) == 2
    assert c.info["muriel"]["readings_redundant"] == 1


def test_first_reading_of_a_bucket_wins_within_a_chunk_and_across_chunks():
    first = (0, 0.0, 0.0, 0.0, 1.0)
    second = (1, 0.01, 0.0, 0.0, 1.05)  # same buckets for the cells near the arc
    together, apart = make(), make()
    together.integrate(beams(first, second))
    apart.integrate(beams(first))
    apart.integrate(beams(second))
    for layer in ("surface_llr", "freespace_llr"):
        np.testing.assert_array_equal(together.result().layers[layer], apart.result().layers[layer])


def test_specularity_discounts_glancing_freespace_readings_only():
    """Step 3-4: a wall cell heard from -x keeps its surface against a beam at 60 degrees, not at 0."""
    wall = (0, 0.0, 0.0, 0.0, 1.0)  # the surface at (1, 0) faces -x
    glancing = make()
    glancing.integrate(
        beams(wall, (1, 1.0 - math.cos(math.radians(60)), -math.sin(math.radians(60)), math.radians(60), 2.0))
    )
    square = make()
    square.integrate(beams(wall, (1, 0.02, 0.0, 0.0, 2.0)))
    g, s = glancing.result(), square.result()
    assert at(g, "freespace_llr", 1.0, 0.0) < -0.3 and at(s, "freespace_llr", 1.0, 0.0) < -0.3
    assert at(g, "specular_discount", 1.0, 0.0) > 0.95
    assert at(s, "specular_discount", 1.0, 0.0) < 0.05
    assert at(g, "log_odds", 1.0, 0.0) > at(s, "log_odds", 1.0, 0.0)
    assert muriel.specularity(math.radians(25), 25.0, 5.0) == pytest.approx(0.5)
    assert muriel.incidence(math.radians(170), 0.0) == pytest.approx(math.radians(10))  # either face


def shadow_case(*extra):
    """An arc heard at 1.005 m by a sonar at (0, 0.1) looking at W = (1, 0) (the arc's cells face it), and a
    cell T = (1.5, -0.4) heard by a sonar 1.25 m away, 141.3 degrees from T, whose walk back to that sensor
    crosses the arc at W; ``extra`` readings come first."""
    to_w = math.atan2(0.4, -0.5)
    b = (1.5 + 1.25 * math.cos(to_w), -0.4 + 1.25 * math.sin(to_w))
    arc = (1, 0.0, 0.1, math.atan2(-0.1, 1.0), math.hypot(1.0, 0.1))
    calc = make()
    calc.integrate(beams(*extra, arc, (2, *b, to_w - math.pi, 1.25)))
    return calc.result()


def test_a_held_surface_shadows_the_reading_behind_it():
    """W: 0.998 nats of surface (eq 30 at rho = R = 1.005 m) less the glancing reading's freespace
    (ln(1 - 0.6 (1 - 0.25 x 0.61)) = -0.711, discounted by s(33.75 deg) = 0.852): log-odds 0.893, occupancy
    0.71, held.  Its one surface bucket (concentration 1) faces -5.625 degrees; the walk's class direction,
    140.625 degrees, meets it at 33.75 degrees, so T's one surface reading is discounted by at least
    s(33.75 deg) = 0.852 (the arc's next cell meets the walk at 45 degrees: 0.982)."""
    r = shadow_case()
    s = 0.5 + 0.5 * math.tanh((33.75 - 25.0) / 10.0)
    assert at(r, "specular_discount", 1.0, 0.0) == pytest.approx(s, rel=1e-5)
    assert at(r, "log_odds", 1.0, 0.0) == pytest.approx(0.998 - 0.711 * (1 - s), abs=2e-3)
    assert s * (1 - 1e-6) <= at(r, "specular_shadow", 1.5, -0.4) <= 0.5 + 0.5 * math.tanh(2.0) + 1e-6
    assert at(r, "log_odds", 1.5, -0.4) < 0.905 * (1 - s) + 1e-3


def test_a_surface_not_held_shadows_nothing():
    """A square freespace reading along the same axis (range 2 m: ln(1 - 0.449) = -0.597 at W) leaves W at
    log-odds 0.998 - 1.308 (1 - 0.477) = 0.314, occupancy 0.578 < 0.65, and the rest of the arc lower: no
    surface the map holds, so T keeps its 0.905 nats.  Weighted by their occupancy instead, the arc's cells
    and the fringe cells around T (log-odds near 0: weight 0.5) would discount T by about half."""
    r = shadow_case((0, 0.0, 0.1, math.atan2(-0.1, 1.0), 2.0))
    assert at(r, "log_odds", 1.0, 0.0) == pytest.approx(0.314, abs=2e-3)
    assert at(r, "specular_shadow", 1.5, -0.4) == 0.0
    assert at(r, "log_odds", 1.5, -0.4) == pytest.approx(0.905, abs=2e-3)
    assert muriel.mirror_strength([0.61, 0.62, 3.0], [1.0, 0.8, 0.5]).tolist() == [0.0, 0.8, 0.5]


def test_memory_under_38_times_a_float32_bayes_grid():
    calc = make()
    assert calc.bytes_per_cell() == 12 + 2 * muriel.RANGE_CLASSES * muriel.ANGLE_CLASSES // 8 == 76
    assert calc.bytes_per_cell() < 38 * 4


def test_laser_beams_are_narrow_lobes():
    sensor = Sensor("l0", kind="laser", x=0.0, y=0.0, yaw=0.0, half_angle=0.0, min_range=0.0, max_range=30.0)
    params = method_params(Muriel, [sensor], {}, "test")
    calc = Muriel(Frame.for_reach(Grid(-0.05, -1.05, 0.1, 61, 31), 0.0), [sensor], params)
    b = Beams(
        np.zeros(2),
        np.zeros(2, np.int32),
        np.zeros(2),
        np.zeros(2),
        np.array([0.0, 0.3]),
        np.array([1.0, 30.0], np.float32),
        np.array([True, False]),
    )
    calc.integrate(b)
    r = calc.result()
    assert at(r, "surface_llr", 1.0, 0.0) > 2.0  # the cell its axis ends in, at theta = 0
    assert at(r, "freespace_llr", 0.5, 0.0) < 0
    assert at(r, "surface_llr", 0.0, 1.0) == 0 and not r.observed[r.grid.cell_of(0.0, 1.0)]
    # the no-return beam at 0.3 rad clears out to 4 m (alpha = 0 beyond), never marks a surface
    far = (4.5 * math.cos(0.3), 4.5 * math.sin(0.3))
    assert at(r, "freespace_llr", 2 * math.cos(0.3), 2 * math.sin(0.3)) < 0
    assert not r.observed[r.grid.cell_of(*far)]


# -- through the command line ---------------------------------------------------------------------


def test_muriel_on_the_sample_corridor(tmp_path, run):
    res = run("build", CORRIDOR, "-m", "muriel", "-o", f"{tmp_path}/", "-q", "--png-style", "layers")
    assert res.exit_code == 0, res.output
    d = np.load(tmp_path / "corridor.npz", allow_pickle=False)
    assert set(Muriel.layers_doc) <= set(d.files)
    occ, observed = d["occupancy"], d["observed"]
    assert occ.dtype == np.float32 and 0 <= occ.min() and occ.max() <= 1
    assert 0.2 < observed.mean() < 1
    rep = json.loads((tmp_path / "corridor.json").read_text())
    assert rep["memory"]["bytes_per_cell"] == 76
    assert rep["muriel"]["redundant_pairs"] > 0 and rep["order_dependent"] is True
    assert rep["cells"]["occupied"] > 300
    for layer in Muriel.layers_doc:
        assert (tmp_path / f"corridor.{layer}.png").exists()


@pytest.mark.skipif(
    not INTEL.exists(), reason=f"real data {INTEL} not present (../shared/realdata is not part of the repo)"
)
def test_muriel_on_the_intel_carmen_log():
    rep = report_of(build_log(str(INTEL), BuildOptions(method="muriel", max_range=30.0)))
    assert rep["readings"]["used"] == 159628  # the 4,172 laser no-returns are discarded by default
    assert rep["cells"]["occupied"] > 3000 and rep["cells"]["free"] > 10000
    assert rep["muriel"]["readings_redundant"] > 0


# -- quality: fewer false walls behind the walls than bayes -----------------------------------------


def test_fewer_false_occupied_cells_beyond_the_walls_than_bayes(tmp_path, run):
    """The sample corridor driven there and back, sonars mirrored by the walls beyond 30 degrees
    of incidence and 2 % outliers: the mirror images behind the walls are what MURIEL removes."""
    path = write(tmp_path / "there_and_back.csv", "x,y\n1,3\n26,3\n1,3\n")
    log = tmp_path / "specular.csv"
    res = run(
        "simulate",
        WORLD,
        "--robot",
        "pioneer3dx",
        "--path",
        path,
        "--speed",
        "0.4",
        "--rate",
        "5",
        "--noise",
        "0.01",
        "--sensor-range",
        "5.0",
        "--seed",
        "0",
        "--effects",
        "specular,outliers",
        "--specular-angle",
        "30",
        "--outlier-rate",
        "0.02",
        "-o",
        log,
    )
    assert res.exit_code == 0, res.output
    write(tmp_path / "specular.toml", (ROOT / "sample_logs" / "corridor.toml").read_text())
    maps = []
    for method in ("bayes", "muriel"):
        res = run("build", log, "-m", method, "-f", "npz", "-q", "-o", f"{tmp_path}/{method}/")
        assert res.exit_code == 0, res.output
        maps.append(tmp_path / method / "specular.npz")
    res = run("compare", *maps, "--truth", WORLD, "--truth-resample", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    bayes, mur = doc["maps"] if isinstance(doc, dict) else doc  # compare --json: a document holding the maps' rows
    assert mur["false_occupied_beyond"] < bayes["false_occupied_beyond"]
    assert mur["false_occupied_free"] < 1.2 * bayes["false_occupied_free"]

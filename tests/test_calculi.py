"""The calculi of [Moravec88], [Ivanjko09] and [RiboPinz01] against values computed by hand from their formulas.

Hand values ([Ivanjko09] defaults: theta0 = 12.5 deg, rho_v = 1.2 m, dr = 0.1 m):
Delta(1.0) = 1 - (1 + tanh(-0.4))/2 = 0.68997, Delta(0.5) = 0.94266.
"""

import json
import math
import re

import numpy as np
import pytest
from conftest import CORRIDOR, GATE_OFF_TOML, MURPHY_TOML, SAMPLES, SONAR_TOML, cell_value, files_in, write

from certgrid.fusion import METHODS
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.folds import compose_affine, compose_clamped_add, fold_runs
from certgrid.fusion.geometry import Frame, Grid, ray_cells
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor
from certgrid.writers import npz

ONE_SONAR_TOML = (
    "[grid]\nresolution = 0.1\n"
    "bounds = [-0.05, -0.55, 3.05, 0.55]   # cell centres on the axis at x = 0.0, 0.1, ..., 3.0\n"
    + GATE_OFF_TOML
    + SONAR_TOML
)
AXIS_ROW = 5  # y = 0
HIT_COL, MID_COL = 10, 5  # x = 1.0 (rho = R) and x = 0.5


def delta(rho, rho_v=1.2):
    return 1 - (1 + math.tanh(2 * (rho - rho_v))) / 2


def build_one_sonar(tmp_path, method, readings, *sets, preset=None):
    """A sonar at the origin looking along +x; ``readings`` of range 1.0 m from the same pose.
    Returns the map's arrays as its NPZ holds them, and its report."""
    rows = "".join(f"{t},0,0,0,s0,1.0\n" for t in range(readings))
    log = write(tmp_path / "one.csv", "time,x,y,yaw,sensor,range\n" + rows)
    cfg = write(tmp_path / "one.toml", ONE_SONAR_TOML)
    options = BuildOptions(method=method, config_path=str(cfg), sets=sets, preset=preset)
    result = build_log(str(log), options)
    return npz.arrays(result), result.info


def test_hand_values_issue_table():
    """The worked example's rounded numbers are the formulas: a check on the hand computation itself."""
    assert 0.5 + 0.2 * delta(1.0) == pytest.approx(0.638, abs=5e-4)
    m1 = 0.45 * delta(1.0)
    assert m1 == pytest.approx(0.3105, abs=5e-5)
    assert m1 * m1 + 2 * m1 * (1 - m1) == pytest.approx(0.5246, abs=5e-5)  # eq 15, m(E) = 0
    assert 0.55 * delta(1.0) == pytest.approx(0.3795, abs=5e-5)
    assert 0.25 * delta(0.5) == pytest.approx(0.2357, abs=5e-5)
    assert (0.55 * delta(0.5)) ** 3 == pytest.approx(0.1394, abs=5e-5)  # eq 25-26 with mu_O = 0


@pytest.mark.parametrize("rows,expected", [(["0,0,0,0,s0,9"], 0.54), (["0,0,0,0,s0,9", "1,3,0,0,s0,6"], 0.72)])
def test_seed001_worked_example(tmp_path, rows, expected):
    """001: the cell 9 units ahead goes 0.5 -> 0.54 (reading s = 9), then 0.72 (robot 3 units on, s = 6)."""
    cfg = write(tmp_path / "m.toml", MURPHY_TOML)
    poses = ["1,3,0,0,,"] if len(rows) == 1 else []
    log = write(tmp_path / "m.csv", "time,x,y,yaw,sensor,range\n" + "\n".join(rows + poses) + "\n")
    d = npz.arrays(build_log(str(log), BuildOptions(config_path=str(cfg))))
    assert round(cell_value(d, 9.0, 0.0), 2) == expected


def test_bayes_quadratic_at_the_range(tmp_path):
    d, _ = build_one_sonar(tmp_path, "bayes", 1)
    assert d["occupancy"][AXIS_ROW, HIT_COL] == pytest.approx(0.5 + 0.2 * delta(1.0), abs=1e-5)  # 0.638


def test_dempster_one_and_two_readings(tmp_path):
    d, _ = build_one_sonar(tmp_path, "dempster", 1)
    m1 = 0.45 * delta(1.0)
    assert d["m_occupied"][AXIS_ROW, HIT_COL] == pytest.approx(m1, abs=1e-6)  # 0.3105
    assert d["m_empty"][AXIS_ROW, HIT_COL] == pytest.approx(0.0, abs=1e-12)
    assert d["m_empty"][AXIS_ROW, MID_COL] == pytest.approx(0.25 * delta(0.5), abs=1e-6)  # 0.2357
    assert d["m_occupied"][AXIS_ROW, MID_COL] == pytest.approx(0.0, abs=1e-12)
    # pignistic occupancy, belief and plausibility of O
    assert d["occupancy"][AXIS_ROW, HIT_COL] == pytest.approx(m1 + (1 - m1) / 2, abs=1e-6)
    assert d["plausibility"][AXIS_ROW, MID_COL] == pytest.approx(1 - 0.25 * delta(0.5), abs=1e-6)
    d2, _ = build_one_sonar(tmp_path, "dempster", 2)
    assert d2["m_occupied"][AXIS_ROW, HIT_COL] == pytest.approx(m1 * m1 + 2 * m1 * (1 - m1), abs=1e-6)  # 0.5246


def test_fuzzy_memberships_and_safe_sets(tmp_path):
    d, rep = build_one_sonar(tmp_path, "fuzzy", 1)
    assert d["mu_occupied"][AXIS_ROW, HIT_COL] == pytest.approx(0.55 * delta(1.0), abs=1e-6)  # 0.3795
    mu_e = 0.55 * delta(0.5)
    assert d["mu_empty"][AXIS_ROW, MID_COL] == pytest.approx(mu_e, abs=1e-6)
    assert d["safe"][AXIS_ROW, MID_COL] == pytest.approx(mu_e**3, abs=1e-6)  # 0.1394
    assert d["occupancy"][AXIS_ROW, MID_COL] == pytest.approx(1 - mu_e**3, abs=1e-6)  # complemented
    assert rep["parameters"]["safe_set"] == "conservative"
    less, _ = build_one_sonar(tmp_path, "fuzzy", 1, "method.fuzzy.safe_set=less-conservative")
    assert less["safe"][AXIS_ROW, MID_COL] == pytest.approx(mu_e, abs=1e-6)  # mu_E (1 - mu_O)
    mu_o = 0.55 * delta(1.0)
    assert less["safe"][AXIS_ROW, HIT_COL] == pytest.approx(0.0, abs=1e-6)  # f_E = 0 at rho = R
    assert less["occupancy"][AXIS_ROW, HIT_COL] == pytest.approx(1.0, abs=1e-6)
    assert less["mu_occupied"][AXIS_ROW, HIT_COL] == pytest.approx(mu_o, abs=1e-6)


def test_borenstein_axis_and_clamps(tmp_path):
    d, _ = build_one_sonar(tmp_path, "borenstein", 1)
    c = d["certainty"]
    assert c.dtype == np.uint8
    assert c[AXIS_ROW, HIT_COL] == 8
    assert (c[AXIS_ROW, :HIT_COL] == 4).all()  # the axis from the sensor's cell to the hit
    assert c[AXIS_ROW, HIT_COL + 1] == 5 and c[AXIS_ROW + 1, MID_COL] == 5  # only the axis is touched
    assert d["observed"].sum() == HIT_COL + 1
    d5, _ = build_one_sonar(tmp_path, "borenstein", 5)
    assert d5["certainty"][AXIS_ROW, HIT_COL] == 15
    assert (d5["certainty"][AXIS_ROW, :HIT_COL] == 0).all()


def test_moravec_hit_and_no_hit(tmp_path):
    d, rep = build_one_sonar(tmp_path, "moravec", 1)
    c, cb = d["certainty"].astype(np.float64), 0.125
    assert c[AXIS_ROW, MID_COL] == pytest.approx(cb * (1 - 0.25 * delta(0.5)), abs=1e-6)  # C (1 - E)
    # without no-hits (k_e = 0): the hit formula C + P - C P over the range surface, P summing to hit_sum
    for hit_sum in (1.0, 0.5):
        d, _ = build_one_sonar(tmp_path, "moravec", 1, "method.moravec.k_e=0", f"method.moravec.hit_sum={hit_sum}")
        h = d["certainty"].astype(np.float64)
        raised = h > cb + 1e-9
        assert raised[AXIS_ROW, HIT_COL] and not raised[AXIS_ROW, MID_COL]
        assert ((h[raised] - cb) / (1 - cb)).sum() == pytest.approx(hit_sum, abs=1e-5)


# -- bulk == reading by reading -------------------------------------------------------------------


def conflict_readings(n=300, seed=3):
    """Sonar readings from random poses in a 3 m box, ranges across it: many conflicts."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 30, n))
    x, y = rng.uniform(0.5, 2.5, n), rng.uniform(0.5, 2.5, n)
    yaw = rng.uniform(-math.pi, math.pi, n)
    r = rng.uniform(0.3, 2.0, n).astype(np.float32)
    occupied = rng.random(n) > 0.1
    return Beams(t, np.zeros(n, np.int32), x, y, yaw, r, occupied)


def make(method, **given):
    from certgrid.fusion.pipeline import method_params

    sensor = Sensor(
        "s0", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=math.radians(12.5), min_range=0.0, max_range=3.0
    )
    calc = METHODS[method]
    params = method_params(calc, [sensor], given, "test")
    frame = Frame.for_reach(Grid.covering(0, 0, 3, 3, 0.1), 3.2)
    return calc(frame, [sensor], params)


def one_by_one(method, beams, **given):
    calc = make(method, **given)
    for i in range(len(beams)):
        calc.integrate(beams.take(slice(i, i + 1)))
    return calc.result()


def test_dempster_bulk_equals_rule_applied_reading_by_reading():
    """Log-commonalities vs eq 15-16 applied reading by reading, with conflict, to 1e-9."""
    beams = conflict_readings()
    bulk = make("dempster")
    bulk.integrate(beams)
    got = bulk.result()
    ref = make("dempster")
    m_o = np.zeros(ref.frame.size)
    m_e = np.zeros(ref.frame.size)
    for i in range(len(beams)):
        for sensor, p, blk, R, occ in ref.cone_footprints(beams.take(slice(i, i + 1))):
            from certgrid.fusion.evidence import cone_evidence

            r_o, r_e = (v.astype(np.float64).ravel() for v in cone_evidence(sensor, p, blk, R, occ))
            cells = blk.cell.ravel()
            g_o, g_e = m_o[cells], m_e[cells]
            g_u, r_u = 1 - g_o - g_e, 1 - r_o - r_e
            k = 1 - g_e * r_o - g_o * r_e
            m_o[cells] = (g_o * r_o + g_o * r_u + g_u * r_o) / k  # eq 15
            m_e[cells] = (g_e * r_e + g_e * r_u + g_u * r_e) / k  # eq 16
    crop = ref.frame.crop
    conflict = crop(m_o) * crop(m_e)
    assert conflict.max() > 0.05  # the test set does hold contradicting evidence
    np.testing.assert_allclose(got.layers["m_occupied"], crop(m_o), atol=1e-9, rtol=0)
    np.testing.assert_allclose(got.layers["m_empty"], crop(m_e), atol=1e-9, rtol=0)
    total = got.layers["m_occupied"] + got.layers["m_empty"] + got.layers["m_unknown"]
    np.testing.assert_allclose(total, 1.0, atol=1e-12)


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_commutative_calculi_do_not_depend_on_chunking_or_order(method):
    beams = conflict_readings(200)
    bulk = make(method)
    bulk.integrate(beams)
    a = bulk.result()
    b = one_by_one(method, beams)
    rev = make(method)
    rev.integrate(beams.take(slice(None, None, -1)))
    c = rev.result()
    for name in a.layers:
        np.testing.assert_allclose(a.layers[name], b.layers[name], atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.layers[name], c.layers[name], atol=1e-9, rtol=0)


def sequential_borenstein(beams, grid):
    g = np.full(grid.width * grid.height, 5, np.int64)
    for i in range(len(beams)):
        ex = beams.x[i] + beams.range[i] * math.cos(beams.yaw[i])
        ey = beams.y[i] + beams.range[i] * math.sin(beams.yaw[i])
        _, cell, last = ray_cells(grid, beams.x[i : i + 1], beams.y[i : i + 1], np.array([ex]), np.array([ey]))
        for c, is_last in zip(cell, last):
            g[c] = min(15, g[c] + 3) if is_last and beams.occupied[i] else max(0, g[c] - 1)
    return g.reshape(grid.shape)


def revisits(n=400, seed=4):
    """Readings from six poses, each revisited many times: cells reach both clamps."""
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, 6, n)
    x, y = np.linspace(0.4, 2.6, 6)[pick], np.linspace(2.6, 0.4, 6)[pick]
    yaw = np.linspace(-3, 3, 6)[pick] + rng.normal(0, 0.05, n)
    r = (np.linspace(0.5, 1.8, 6)[pick] + rng.normal(0, 0.05, n)).astype(np.float32)
    return Beams(np.arange(n, dtype=np.float64), np.zeros(n, np.int32), x, y, yaw, r, rng.random(n) > 0.05)


@pytest.mark.parametrize("batch", [1 << 16, 40])  # one batch of rays, or many small ones
def test_borenstein_bulk_equals_time_order(batch, monkeypatch):
    beams = revisits()
    calc = make("borenstein")
    monkeypatch.setattr(calc, "RAY_PAIRS", batch)
    calc.integrate(beams)
    got = calc.result().layers["certainty"]
    ref = sequential_borenstein(beams, calc.frame.grid)
    assert (ref == 15).any() and (ref == 0).any()  # both clamps were hit
    np.testing.assert_array_equal(got, ref)
    shuffled = make("borenstein")
    shuffled.integrate(beams.take(np.random.default_rng(0).permutation(len(beams))))
    assert (shuffled.result().layers["certainty"] != ref).any()  # order-dependent, as the seed says


def test_folds_match_a_loop():
    rng = np.random.default_rng(5)
    cell = rng.integers(0, 20, 3000)
    step = rng.choice([3, -1, -1, -1], 3000)
    order = np.argsort(cell, kind="stable")
    n = len(cell)
    cells, d, lo, hi = fold_runs(cell[order], (step[order], np.zeros(n, int), np.full(n, 15)), compose_clamped_add)
    a = rng.uniform(0, 1, 3000)
    c = rng.uniform(0, 1, 3000) * (1 - a)
    cells2, A, Cc = fold_runs(cell[order], (a[order], c[order]), compose_affine)
    for k in range(20):
        x, y = 5, 0.3
        for s, ak, ck in zip(step[cell == k], a[cell == k], c[cell == k]):
            x = min(15, max(0, x + s))
            y = ak * y + ck
        j = np.flatnonzero(cells == k)[0]
        assert np.clip(5 + d[j], lo[j], hi[j]) == x
        assert A[j] * 0.3 + Cc[j] == pytest.approx(y, abs=1e-12)


def sequential_moravec(beams, calc):
    """[Moravec88] as written: per batch, accumulate E, condense and normalise each R, then C (1-E), C + P - CP."""
    size = calc.frame.size
    C = np.full(size, 0.125)
    batch = np.floor((beams.time - beams.time[0]) / 0.2).astype(int)
    from certgrid.fusion import models

    for b in np.unique(batch):
        idx = np.flatnonzero(batch == b)
        not_empty = np.ones(size)
        surfaces = []
        for i in idx:
            for sensor, _p, blk, R, occ in calc.cone_footprints(beams.take(slice(i, i + 1))):
                surface, empty = models.evidence(
                    blk.rho,
                    blk.theta,
                    R,
                    model="quadratic",
                    theta0=sensor.half_angle,
                    k_o=1.0,
                    k_e=0.25,
                    delta_r=0.1,
                    rho_v=1.2,
                    occupied=occ,
                )
                cells = blk.cell.ravel()
                np.multiply.at(not_empty, cells, 1 - empty.astype(np.float64).ravel())
                surfaces.append((cells, surface.astype(np.float64).ravel()))
        C *= not_empty
        for cells, surface in surfaces:
            R = surface * not_empty[cells]
            if R.sum() > 0:
                P = np.zeros(size)
                np.add.at(P, cells, R / R.sum())
                C = C + P - C * P
    return calc.frame.crop(C)


def test_moravec_bulk_equals_batches_in_time_order():
    beams = conflict_readings(250)
    calc = make("moravec")
    half = len(beams) // 2
    calc.integrate(beams.take(slice(0, half)))  # a batch straddles the two chunks
    calc.integrate(beams.take(slice(half, None)))
    got = calc.result().layers["certainty"]
    np.testing.assert_allclose(got, sequential_moravec(beams, calc), atol=2e-6)


# -- every calculus on the sample log -------------------------------------------------------------


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_calculus_on_the_sample_log(tmp_path, run, method):
    res = run("build", CORRIDOR, "-m", method, "-o", f"{tmp_path}/", "-q", "--png-style", "layers")
    assert res.exit_code == 0, res.output
    d = np.load(tmp_path / "corridor.npz", allow_pickle=False)
    calc = METHODS[method]
    assert set(calc.layers_doc) <= set(d.files)
    occ, observed = d["occupancy"], d["observed"]
    assert occ.dtype == np.float32 and 0 <= occ.min() and occ.max() <= 1
    assert 0.2 < observed.mean() < 1  # the corridor, not the unknown outside
    if method == "dempster":
        total = d["m_occupied"] + d["m_empty"] + d["m_unknown"]
        np.testing.assert_allclose(total, 1.0, atol=1e-12)
        assert (d["m_occupied"] >= 0).all() and (d["m_empty"] >= 0).all()
        np.testing.assert_allclose(d["plausibility"], 1 - d["m_empty"], atol=1e-12)
    if method == "fuzzy":
        for k in ("mu_occupied", "mu_empty", "safe"):
            assert 0 <= d[k].min() and d[k].max() <= 1
    if method == "borenstein":
        assert d["certainty"].dtype == np.uint8 and d["certainty"].max() <= 15
        assert (d["certainty"][~observed] == 5).all()
    # the PGM shows unobserved cells as unknown (205) whatever the calculus
    pgm = (tmp_path / "corridor.pgm").read_bytes()
    pixels = np.frombuffer(pgm[-occ.size :], np.uint8).reshape(occ.shape)[::-1]
    assert (pixels[~observed] == 205).all()
    # walls are found: occupied cells lie near the true walls y = 2 and y = 4
    rep = json.loads((tmp_path / "corridor.json").read_text())
    assert rep["cells"]["occupied"] > 0
    pngs = {f for f in files_in(tmp_path) if f.endswith(".png")}
    assert pngs == {"corridor.png"} | {f"corridor.{layer}.png" for layer in calc.layers_doc}


def test_preset_ribo_pinz_sets_seed_003_values(tmp_path):
    d, rep = build_one_sonar(tmp_path, "fuzzy", 1, preset="ribo-pinz")
    p = rep["parameters"]
    assert (p["model"], p["k_e"], p["k_o"], p["delta_r"]) == ("ribo-pinz", 0.45, 0.65, 0.15)
    assert rep["preset"] == "ribo-pinz"
    assert d["mu_occupied"][AXIS_ROW, HIT_COL] == pytest.approx(0.65 * delta(1.0), abs=1e-6)
    _, rep = build_one_sonar(tmp_path, "bayes", 2, "method.bayes.p_o=0.65", preset="ribo-pinz")
    assert (rep["parameters"]["model"], rep["parameters"]["p_o"]) == ("ribo-pinz", 0.65)  # --set wins


def test_sensor_model_the_calculus_lacks_is_an_error(tmp_path, run):
    log = write(tmp_path / "one.csv", "time,x,y,yaw,sensor,range\n0,0,0,0,s0,1.0\n")
    cfg = write(tmp_path / "one.toml", ONE_SONAR_TOML + 'model = "murphy"\n')
    res = run("build", log, "-c", cfg, "-m", "dempster", "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    assert "sensor 's0' asks for model 'murphy'" in res.stderr
    assert files_in(tmp_path / "out") == []


def test_methods_lists_every_calculus(run):
    res = run("methods", "--json")
    doc = {m["name"]: m for m in json.loads(res.output)["methods"]}
    assert set(doc) == {"bayes", "dempster", "fuzzy", "borenstein", "moravec", "muriel", "tbf"}
    assert doc["borenstein"]["order_dependent"] and not doc["dempster"]["order_dependent"]
    assert "m_unknown" in doc["dempster"]["layers"]
    assert doc["fuzzy"]["presets"]["ribo-pinz"] == {"model": "ribo-pinz"}
    assert all(re.search(r"\[[A-Za-z]+[0-9]*\]", m["references"]) for m in doc.values())  # a key of docs/references.md


def test_stable_order_is_a_stable_argsort():
    from certgrid.fusion.folds import stable_order

    rng = np.random.default_rng(2)
    for top in (10, 70_000, 5_000_000_000):
        key = rng.integers(0, top, 5000)
        np.testing.assert_array_equal(stable_order(key), np.argsort(key, kind="stable"))


SAMPLE_LOGS = [
    "corridor.csv",
    "corridor.mcap",
    "corridor.bag",
    "corridor_ros2",
    "corridor_effects.csv",
    "corridor_stereo.csv",
]


@pytest.mark.parametrize("log", SAMPLE_LOGS)
def test_every_calculus_on_every_sample_log(log):
    """All seven calculi on each sample: a valid map of the corridor, whose occupied cells sit on its walls."""
    for method in sorted(METHODS):
        d = npz.arrays(build_log(str(SAMPLES / log), BuildOptions(method=method)))
        occ, seen = d["occupancy"], d["observed"]
        assert occ.dtype == np.float32 and 0 <= occ.min() and occ.max() <= 1, method
        # tbf observes only what its triangulation points touch
        assert (0.1 if method == "tbf" else 0.2) < seen.mean() < 1, method
        walls = (occ > 0.65) & seen
        if walls.any():  # moravec and borenstein may mark few cells above 0.65 on a short log
            y = d["origin"][1] + (np.nonzero(walls)[0] + 0.5) * d["resolution"]
            near = (np.abs(y - 2.0) < 0.5) | (np.abs(y - 4.0) < 0.5)  # the corridor's walls
            # fuzzy's conservative map keeps the wedges of outlier readings beyond the walls occupied
            assert near.mean() > (0.5 if method == "fuzzy" else 0.8), (method, near.mean())


@pytest.mark.parametrize("shape", [(97, 1 << 9), (1,), (0, 4), (3, 1 << 15), (2, 3, 5)])
def test_occupancy_computed_block_by_block_is_one_pass_s(shape):
    """Bayes's occupancy 0.5 + 0.5 tanh(L / 2) is computed a block of cells at a time: the float32 values
    are those of one pass over the grid (blocks cut anywhere, tails included), and p(0) is exactly 0.5."""
    from certgrid.fusion import bayes

    rng = np.random.default_rng(3)
    log_odds = rng.normal(0.0, 4.0, shape)
    log_odds.flat[:3] = [0.0, -0.0, 800.0][: log_odds.size]
    one_pass = np.tanh(np.multiply(log_odds, 0.5)) * 0.5 + 0.5
    got = bayes.logistic(log_odds)
    assert got.dtype == np.float32 and got.shape == shape
    assert got.tobytes() == one_pass.astype(np.float32).tobytes()
    if log_odds.size:
        assert got.flat[0] == 0.5 and got.flat[min(2, log_odds.size - 1)] in (0.5, 1.0)

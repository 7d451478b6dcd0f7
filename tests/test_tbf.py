"""TBF ([Ivanjko09] §3.6, eq 34-39): hand-built triangulations, outliers, the map update, the CLI, quality.

Hand values: a reading of range r has the range standard deviation 0.01 r + 0.01 m (eq 34)
and the bearing variance beta^2 / 3 across its beam (eq 35, beta = 12.5 degrees).  Two
readings of a target at T = (1.5, 1.0) from sensors at (0.5, 0.0) and (0.5, 2.0), both
at sqrt(2) m, cross at right angles, so P_T is about diag(s^2, s^2) with s = 0.0241 m
(the bearing terms, r^2 beta^2 / 3 = 0.0317 m^2, are weak): the point passes the 0.1 m
gate, and its peak is g = A n_t / (2 pi det P_T) with A = pi 1e-4 m^4.
"""

import json
import math

import numpy as np
import pytest
from conftest import REALDATA, ROOT, report_of, write

from certgrid.fusion import METHODS, tbf
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.folds import fold_runs, stable_order
from certgrid.fusion.geometry import Frame, Grid
from certgrid.fusion.pipeline import method_params
from certgrid.fusion.tbf import TBF
from certgrid.fusion.types import Beams
from certgrid.readers.base import Sensor

CORRIDOR = ROOT / "sample_logs" / "corridor.csv"
WORLD = ROOT / "sample_logs" / "corridor_world.yaml"
INTEL = REALDATA / "radish-intel" / "intel-corrected.log.gz"
SONAR = Sensor("s0", kind="sonar", x=0.0, y=0.0, yaw=0.0, half_angle=math.radians(12.5), min_range=0.0, max_range=3.0)


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    """The CLI finds calculi in METHODS; make sure tbf is there (also before it is registered)."""
    monkeypatch.setitem(METHODS, "tbf", TBF)


def make(sensors=(SONAR,), **given):
    params = method_params(TBF, list(sensors), given, "test")
    return TBF(Frame.for_reach(Grid(-0.05, -1.05, 0.1, 41, 41), 3.0), list(sensors), params)


def aimed(t, sx, sy, target, off=0.0, sensor=0):
    """A reading at time t from (sx, sy) of the target, its axis turned ``off`` radians from it."""
    dx, dy = target[0] - sx, target[1] - sy
    return t, sensor, sx, sy, math.atan2(dy, dx) + off, math.hypot(dx, dy)


def beams(*readings):
    t, s, x, y, yaw, r = zip(*readings)
    return Beams(
        np.array(t, np.float64),
        np.array(s, np.int32),
        np.array(x, np.float64),
        np.array(y, np.float64),
        np.array(yaw, np.float64),
        np.array(r, np.float32),
        np.ones(len(t), bool),
    )


def mahalanobis2(point, mean, cov):
    d = np.asarray(point) - mean
    return float(d @ np.linalg.solve(cov, d))


def test_two_readings_whose_arcs_meet_give_a_point_there():
    T = (1.5, 1.0)
    calc = make()
    calc.integrate(beams(aimed(0.0, 0.5, 0.0, T, off=0.1), aimed(1.0, 0.5, 2.0, T, off=-0.15)))
    r = calc.result()
    xy, n, cov, mapped = (r.layers[k] for k in ("points_xy", "points_n", "points_cov", "points_mapped"))
    assert xy.shape == (1, 2) and n.tolist() == [1] and cov.shape == (1, 2, 2)
    assert mahalanobis2(T, xy[0], cov[0]) < 9  # within its 3-sigma ellipse
    np.testing.assert_allclose(xy[0], T, atol=1e-6)  # exact ranges: exactly there
    s = 0.01 * math.sqrt(2) + 0.01
    np.testing.assert_allclose(np.sqrt(np.diag(cov[0])), s, rtol=0.15)
    assert mapped.tolist() == [True]
    assert r.info["tbf"]["outliers"] == 0 and r.info["outliers"] == 0
    assert r.info["tbf"]["triangulated"] == 2
    # eq 38-39 at T's cell: A |n_t| f, f = exp(-m^2 / 2) / (2 pi det P_T)
    i, j = r.grid.cell_of(*T)
    d = np.array([r.grid.origin_x + (j + 0.5) * 0.1, r.grid.origin_y + (i + 0.5) * 0.1]) - xy[0]
    f = math.exp(-0.5 * mahalanobis2(d + xy[0], xy[0], cov[0])) / (2 * math.pi * np.linalg.det(cov[0]))
    assert r.layers["certainty"][i, j] == pytest.approx(math.pi * 1e-4 * f, rel=1e-5)
    assert r.occupancy[i, j] == 1.0 and r.observed[i, j]
    # L: the cells from T to the newest reading's sensor, outside E, are halved from 0: seen, still 0
    i, j = r.grid.cell_of(0.7, 1.8)
    assert r.observed[i, j] and r.layers["certainty"][i, j] == 0.0


def test_a_lone_reading_gives_no_point_and_is_an_outlier():
    calc = make()
    calc.integrate(beams(aimed(0.0, 0.5, 0.0, (1.5, 1.0))))
    r = calc.result()
    assert len(r.layers["points_xy"]) == 0 and r.layers["points_xy"].shape == (0, 2)
    assert r.info["tbf"]["outliers"] == 1 and r.info["outliers"] == 1
    assert not r.observed.any() and not r.occupancy.any()


def test_readings_that_miss_each_other_are_outliers_and_the_window_ends():
    """Arcs that do not cross inside both lobes are not partners; past the window nothing pairs."""
    T = (1.5, 1.0)
    calc = make(window=3)  # a reading pairs with the two scans before its own
    far = aimed(0.0, 0.5, 0.0, T)
    other = aimed(1.0, 0.5, 2.0, (1.5, 1.6))  # its arc passes 0.6 m from T
    fillers = [aimed(2.0, 0.5, 0.0, (0.5, -0.5)), aimed(3.0, 0.5, 0.0, (0.2, -0.6))]  # one pose: no baseline
    calc.integrate(beams(far, other, *fillers, aimed(4.0, 0.5, 2.0, T)))  # T again, 4 scans later: too late
    r = calc.result()
    assert len(r.layers["points_xy"]) == 0
    assert r.info["tbf"]["outliers"] == 5
    again = make(window=5)  # with a window of 5 scans, the first and the last reading meet at T
    again.integrate(beams(far, other, *fillers, aimed(4.0, 0.5, 2.0, T)))
    r = again.result()
    np.testing.assert_allclose(r.layers["points_xy"], [T], atol=1e-6)
    assert r.info["tbf"]["outliers"] == 3


def test_further_readings_refine_the_point():
    T = (1.5, 1.0)
    poses = [(0.5, 0.0), (0.5, 2.0), (0.3, 0.6), (0.4, 1.4), (0.2, 1.0)]
    calc = make()
    calc.integrate(beams(*[aimed(float(k), x, y, T, off=0.05 * (-1) ** k) for k, (x, y) in enumerate(poses)]))
    r = calc.result()
    n, cov = r.layers["points_n"], r.layers["points_cov"]
    assert n.tolist() == [1, 2, 3, 4]  # each new reading triangulates with every earlier one
    radius = [max(np.linalg.eigvalsh(c)) for c in cov]
    assert all(b < a for a, b in zip(radius, radius[1:]))  # P_T shrinks as support grows
    np.testing.assert_allclose(r.layers["points_xy"], np.tile(T, (4, 1)), atol=1e-6)


def test_the_line_to_the_sensor_halves_the_cells_it_crosses():
    """eq 38: g := g / 2 on L outside E — an earlier point on a later point's line loses half."""
    A, B = (1.5, 0.5), (2.5, 0.5)
    first = [aimed(0.0, 0.5, -0.5, A), aimed(1.0, 0.5, 1.5, A)]
    second = [aimed(2.0, 1.5, 1.5, B), aimed(3.0, 0.2, 0.5, B)]  # the newest sensor sees B through A
    before = make()
    before.integrate(beams(*first))
    g0 = before.result().layers["certainty"]
    calc = make()
    calc.integrate(beams(*first, *second))
    r = calc.result()
    assert r.layers["points_mapped"].tolist() == [True, True]
    i, j = r.grid.cell_of(*A)
    assert g0[i, j] > 0 and r.layers["certainty"][i, j] == pytest.approx(g0[i, j] / 2, rel=1e-6)
    i, j = r.grid.cell_of(1.5, 1.0)  # off B's line: untouched
    assert r.layers["certainty"][i, j] == g0[i, j]


def test_max_scale_maps_fold_like_a_loop():
    rng = np.random.default_rng(3)
    cell = rng.integers(0, 15, 2000)
    halve = rng.random(2000) < 0.4
    c = np.where(halve, 0.5, 1.0)
    m = np.where(halve, 0.0, rng.uniform(0, 3, 2000))
    order = stable_order(cell)
    cells, cc, mm = fold_runs(cell[order], (c[order], m[order]), tbf.compose_max_scale)
    for k in range(15):
        g = 0.7
        for ck, mk in zip(c[cell == k], m[cell == k]):
            g = max(ck * g, mk)
        j = np.flatnonzero(cells == k)[0]
        assert max(cc[j] * 0.7, mm[j]) == pytest.approx(g, abs=1e-12)


def test_scans_end_where_a_sensor_fires_again():
    ring = tbf.scan_numbers(np.repeat([0.0, 0.2, 0.4], 4), np.tile(np.arange(4), 3))
    assert ring.tolist() == [0] * 4 + [1] * 4 + [2] * 4
    staggered = tbf.scan_numbers(np.arange(8) * 0.05, np.tile(np.arange(4), 2))
    assert staggered.tolist() == [0] * 4 + [1] * 4
    laser = tbf.scan_numbers(np.repeat([0.0, 0.1], 5), np.zeros(10, np.int64))
    assert laser.tolist() == [0] * 5 + [1] * 5


def test_chunks_do_not_change_the_map():
    """A scan cut by a chunk boundary waits for the rest of it."""
    T = (1.5, 1.0)
    readings = [
        aimed(0.0, 0.5, 0.0, T),
        aimed(0.0, 0.5, 2.0, (1.5, 1.4)),
        aimed(1.0, 0.3, 0.6, T),
        aimed(1.0, 0.4, 1.4, T),
        aimed(2.0, 0.2, 1.0, T),
    ]
    whole, parts = make(), make()
    whole.integrate(beams(*readings))
    for k in range(len(readings)):
        parts.integrate(beams(readings[k]))
    a, b = whole.result(), parts.result()
    for name in a.layers:
        np.testing.assert_array_equal(a.layers[name], b.layers[name])
    assert a.info["tbf"] == b.info["tbf"]


def test_a_scales_the_certainty_and_the_clamp_only_moves_the_threshold():
    """Eq 38's max and halving are both scale-free, so twice A gives exactly twice every g: A, and the
    occupancy's clamp min(1, g), only move the threshold a map is read at (the walls TBF finds do not
    depend on them).  On the sample corridor, every cell and bit for bit (a power of two)."""
    opts = BuildOptions(method="tbf")
    one = build_log(str(CORRIDOR), opts)
    two = build_log(str(CORRIDOR), BuildOptions(method="tbf", sets=(f"method.tbf.A={2 * math.pi * 1e-4!r}",)))
    g1, g2 = one.layers["certainty"], two.layers["certainty"]
    assert g1.max() > 1.0  # the clamp is met
    np.testing.assert_array_equal(g2, 2 * g1)
    np.testing.assert_array_equal(one.occupancy, np.minimum(g1, np.float32(1)))  # occupancy >= t iff g >= t


def test_memory_per_cell():
    assert make().bytes_per_cell() == 5  # g (float32) and the observed mask


# -- through the command line ---------------------------------------------------------------------


def test_tbf_on_the_sample_corridor(tmp_path, run):
    res = run("build", CORRIDOR, "-m", "tbf", "-o", f"{tmp_path}/", "-q", "--png-style", "layers")
    assert res.exit_code == 0, res.output
    d = np.load(tmp_path / "corridor.npz", allow_pickle=False)
    for key in ("certainty", "points_xy", "points_n", "points_cov", "points_mapped", "points_time"):
        assert key in d.files
    n = len(d["points_n"])
    assert n > 500 and d["points_xy"].shape == (n, 2) and d["points_cov"].shape == (n, 2, 2)
    assert d["points_n"].min() >= 1 and d["points_mapped"].sum() > 0.5 * n
    assert 0 <= d["occupancy"].min() and d["occupancy"].max() <= 1
    rep = json.loads((tmp_path / "corridor.json").read_text())
    assert rep["tbf"]["outliers"] == rep["outliers"] >= 0
    assert rep["tbf"]["triangulated"] + rep["tbf"]["outliers"] == rep["tbf"]["readings"] - rep["tbf"]["no_return"]
    assert rep["memory"]["bytes_per_cell"] == 5 and rep["cells"]["occupied"] > 200
    # the point table is not a grid: only the certainty layer gets a picture
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["corridor.certainty.png", "corridor.png"]


@pytest.mark.skipif(
    not INTEL.exists(), reason=f"real data {INTEL} not present (../shared/realdata is not part of the repo)"
)
def test_tbf_on_the_intel_carmen_log():
    rep = report_of(build_log(str(INTEL), BuildOptions(method="tbf", max_range=30.0)))
    assert rep["tbf"]["readings"] == 159628  # the 4,172 laser no-returns are discarded by default
    assert rep["tbf"]["points_mapped"] > 10000 and rep["cells"]["occupied"] > 1000
    assert 0 < rep["tbf"]["outliers"] < rep["tbf"]["readings"]


# -- quality: fewer false walls in free space than bayes --------------------------------------------


def test_fewer_false_occupied_cells_in_free_space_than_bayes(tmp_path, run):
    """The sample corridor with specular walls (beyond 60 degrees) and 2 % outliers, as
    sample_logs/make.sh simulates corridor_effects.csv."""
    log = tmp_path / "effects.csv"
    res = run(
        "simulate",
        WORLD,
        "--robot",
        "pioneer3dx",
        "--path",
        ROOT / "sample_logs" / "corridor_path.csv",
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
        "60",
        "--outlier-rate",
        "0.02",
        "-o",
        log,
    )
    assert res.exit_code == 0, res.output
    write(tmp_path / "effects.toml", (ROOT / "sample_logs" / "corridor.toml").read_text())
    maps = []
    for method in ("bayes", "tbf"):
        res = run("build", log, "-m", method, "-f", "npz,json", "-q", "-o", f"{tmp_path}/{method}/")
        assert res.exit_code == 0, res.output
        maps.append(tmp_path / method / "effects.npz")
    res = run("compare", *maps, "--truth", WORLD, "--truth-resample", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    bayes, t = doc["maps"] if isinstance(doc, dict) else doc  # compare --json: a document holding the maps' rows
    assert t["false_occupied_free"] < bayes["false_occupied_free"]
    rep = json.loads((tmp_path / "tbf" / "effects.json").read_text())
    assert rep["tbf"]["outliers"] > 0  # the outliers found no partner

"""Fusion order (reading / sensor) and map-level fusion (certgrid.analysis.fuse, and `certgrid fuse`):
[Moravec88] eq 15-17, [ChavezBendtsen] §4.1.2 and §4.2."""

import json
import math

import numpy as np
import pytest
from conftest import ROOT, files_in, write

from certgrid.analysis.fuse import fuse_files
from certgrid.readers.base import InputError
from certgrid.writers.npz import npz_bytes

CORRIDOR = ROOT / "sample_logs" / "corridor.csv"
FRONT, BACK = "front=sonar[0-7]", "back=sonar[89],sonar1?"
GATE_OFF = ("--set", "robot.min_translation=0", "--set", "robot.min_rotation_deg=0")


def build(run, out, method, *args):
    res = run("build", CORRIDOR, "-m", method, "-o", f"{out}/", "-q", *args)
    assert res.exit_code == 0, res.output
    return np.load(out / "corridor.npz"), json.loads((out / "corridor.json").read_text())


def grid_layers(d):
    return {k: d[k] for k in d.files if not k.startswith("group/") and d[k].ndim == 2 and k != "conflict"}


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_sensor_order_equals_reading_order(tmp_path, run, method):
    by_reading, _ = build(run, tmp_path / "r", method)
    by_sensor, rep = build(run, tmp_path / "s", method, "--fusion", "sensor", "--group", FRONT, "--group", BACK)
    assert rep["fusion"] == "sensor"
    assert rep["groups"] == {"front": [f"sonar{i}" for i in range(8)], "back": [f"sonar{i}" for i in range(8, 16)]}
    a, b = grid_layers(by_reading), grid_layers(by_sensor)
    assert set(a) == set(b)
    for name in a:
        np.testing.assert_allclose(b[name], a[name], atol=1e-9, rtol=0, err_msg=name)
    # each group's map is kept, and it is not the whole map
    assert "group/front/occupancy" in by_sensor.files and "group/back/observed" in by_sensor.files
    assert by_sensor["group/front/observed"].sum() < by_sensor["observed"].sum()


def test_borenstein_sensor_order_differs_only_where_both_groups_count(tmp_path, run):
    """Borenstein's counts add across maps, but its clamps make the sum depend on the order of the
    steps: a cell both groups updated can differ from reading order; a cell one group alone saw
    cannot (its map is that group's readings in time order)."""
    r, _ = build(run, tmp_path / "r", "borenstein")
    s, _ = build(run, tmp_path / "s", "borenstein", "--fusion", "sensor", "--group", FRONT, "--group", BACK)
    differ = r["certainty"] != s["certainty"]
    both = s["group/front/observed"] & s["group/back/observed"]
    assert differ.any()
    assert not (differ & ~both).any()


def test_moravec_maps_do_not_combine(tmp_path, run):
    res = run("build", CORRIDOR, "-m", "moravec", "--fusion", "sensor", "-o", f"{tmp_path}/")
    assert res.exit_code == 1
    assert "moravec maps cannot be combined" in res.stderr and "\n" not in res.stderr.strip()
    assert files_in(tmp_path) == []


def test_group_errors(tmp_path, run):
    res = run("build", CORRIDOR, "--fusion", "sensor", "--group", FRONT, "-o", f"{tmp_path}/")
    assert res.exit_code == 1 and "sensor 'sonar8' is in no --group" in res.stderr
    res = run("build", CORRIDOR, "--group", FRONT, "-o", f"{tmp_path}/")
    assert res.exit_code == 2 and "--group needs --fusion sensor" in res.stderr
    res = run("build", CORRIDOR, "--fusion", "sensor", "--group", "x", "-o", f"{tmp_path}/")
    assert res.exit_code == 2


@pytest.mark.parametrize("method", ["bayes", "dempster", "fuzzy"])
def test_parts_of_a_log_fuse_into_the_whole(tmp_path, run, method):
    """The corridor log cut in three at reading times (readings come every 0.2 s; a window
    [start, end) holds the readings at its start, not at its end), built apart, fused."""
    whole, _ = build(run, tmp_path / "whole", method, *GATE_OFF)
    cuts = [(None, 20.0), (20.0, 40.0), (40.0, None)]
    parts = []
    for k, (a, b) in enumerate(cuts):
        window = ([] if a is None else ["--start", a]) + ([] if b is None else ["--end", b])
        build(run, tmp_path / f"p{k}", method, *GATE_OFF, *window)
        parts.append(tmp_path / f"p{k}" / "corridor.npz")
    res = run("fuse", *parts, "-o", tmp_path / "fused", "-q")
    assert res.exit_code == 0, res.output
    fused = np.load(tmp_path / "fused.npz")
    assert fused["occupancy"].shape == whole["occupancy"].shape
    np.testing.assert_allclose(fused["origin"], whole["origin"])
    a, b = grid_layers(whole), grid_layers(fused)
    for name in a:
        np.testing.assert_allclose(b[name], a[name], atol=1e-9, rtol=0, err_msg=name)
    np.testing.assert_array_equal(fused["observed"], whole["observed"])
    assert json.loads((tmp_path / "fused.json").read_text())["fusion"] == "maps"


def write_map(path, method, layers, observed, params, origin=(0.0, 0.0), resolution=0.1, occupancy=None):
    shape = observed.shape
    arrays = {
        "occupancy": np.full(shape, 0.5, np.float32) if occupancy is None else occupancy,
        "observed": observed,
        **layers,
        "resolution": np.array(resolution),
        "origin": np.array([*origin, 0.0]),
        "method": np.array(method),
        "parameters": np.array(json.dumps(params)),
    }
    path.write_bytes(npz_bytes(arrays))
    return path


def logit(p):
    return math.log(p / (1 - p))


def test_seed000_eq17_by_hand(tmp_path, run):
    """L(o|A,B) = L(o|A) + L(o|B) - L(o) with P(o) = 1/8: p = 0.6 and 0.3 fuse to 0.6 x 0.3 / ... by hand."""
    prior = 0.125
    pa, pb = 0.6, 0.3
    obs = np.ones((1, 2), bool)
    la = np.array([[logit(pa), logit(prior)]])
    lb = np.array([[logit(pb), logit(0.9)]])
    a = write_map(tmp_path / "a.npz", "bayes", {"log_odds": la}, obs, {"prior": prior})
    b = write_map(tmp_path / "b.npz", "bayes", {"log_odds": lb}, obs, {"prior": prior})
    d = fuse_files([a, b])
    # odds(o|A,B) = odds(o|A) odds(o|B) / odds(o) = 1.5 * (3/7) / (1/7) = 4.5 -> p = 4.5 / 5.5
    assert d.occupancy[0, 0] == pytest.approx(4.5 / 5.5, abs=1e-6)
    assert d.occupancy[0, 1] == pytest.approx(0.9, abs=1e-6)  # A says only the prior
    # maps in memory fuse as their files do
    from certgrid.fusion.mapfusion import result_of
    from certgrid.readers.mapfile import load_map

    in_memory = fuse_files([result_of(load_map(a)), load_map(b)])
    assert np.array_equal(in_memory.occupancy, d.occupancy) and in_memory.info["inputs"][0]["path"] == "map 1"
    # prior overrides what the maps store: odds 1.5 * (3/7) / 1 = 9/14
    assert fuse_files([a, b], prior=0.5).occupancy[0, 0] == pytest.approx((9 / 14) / (1 + 9 / 14), abs=1e-6)
    # the command: --prior, and its outputs
    assert run("fuse", a, b, "--prior", "0.5", "-o", tmp_path / "half", "-q", "-f", "npz").exit_code == 0
    assert np.load(tmp_path / "half.npz")["occupancy"][0, 0] == pytest.approx((9 / 14) / (1 + 9 / 14), abs=1e-6)


def test_seed004_reinforcement_by_hand(tmp_path, run):
    """[ChavezBendtsen] eq 8: above T -> 1, inside the band -> 0.5, else kept; then eq 9."""
    obs = np.ones((1, 3), bool)
    pa = np.array([[0.8, 0.5, 0.2]])
    pb = np.array([[0.6, 0.1, 0.2]])
    a = write_map(tmp_path / "a.npz", "bayes", {"log_odds": np.log(pa / (1 - pa))}, obs, {"prior": 0.5})
    b = write_map(tmp_path / "b.npz", "bayes", {"log_odds": np.log(pb / (1 - pb))}, obs, {"prior": 0.5})
    got = fuse_files([a, b], rule="reinforce", threshold=0.7).occupancy[0]
    # cell 0: 0.8 -> 1 (kept inside [1e-6, 1 - 1e-6]), 0.6 -> 0.5: eq 9 gives 1 - 1e-6
    assert got[0] == pytest.approx(1 - 1e-6, abs=1e-6)
    # cell 1: 0.5 -> 0.5, 0.1 kept: 0.1
    assert got[1] == pytest.approx(0.1, abs=1e-6)
    # cell 2: 0.2 and 0.2 kept: 0.04 / (0.04 + 0.64)
    assert got[2] == pytest.approx(0.04 / 0.68, abs=1e-6)


def test_dempster_fuse_reports_conflict(tmp_path, run):
    obs = np.ones((1, 1), bool)
    a = write_map(
        tmp_path / "a.npz",
        "dempster",
        {"m_occupied": np.array([[0.6]]), "m_empty": np.array([[0.0]]), "m_unknown": np.array([[0.4]])},
        obs,
        {},
    )
    b = write_map(
        tmp_path / "b.npz",
        "dempster",
        {"m_occupied": np.array([[0.0]]), "m_empty": np.array([[0.5]]), "m_unknown": np.array([[0.5]])},
        obs,
        {},
    )
    d = fuse_files([a, b]).layers
    k = 1 - 0.6 * 0.5  # [ChavezBendtsen] eq 14-17: conflict 0.3 normalised away
    assert d["conflict"][0, 0] == pytest.approx(0.3, abs=1e-12)
    assert d["m_occupied"][0, 0] == pytest.approx(0.6 * 0.5 / k, abs=1e-12)
    assert d["m_empty"][0, 0] == pytest.approx(0.4 * 0.5 / k, abs=1e-12)
    assert d["m_unknown"][0, 0] == pytest.approx(0.4 * 0.5 / k, abs=1e-12)


def test_fuse_places_maps_with_different_extents(tmp_path, run):
    """Two 1 x 2 maps two cells apart along x fuse onto a 1 x 4 grid; cells no map covers are unobserved."""
    obs = np.ones((1, 1), bool)
    mu = {"mu_occupied": np.array([[0.5]]), "mu_empty": np.array([[0.0]]), "safe": np.array([[0.0]])}
    a = write_map(tmp_path / "a.npz", "fuzzy", mu, obs, {"safe_set": "conservative"}, origin=(0.0, 0.0))
    b = write_map(tmp_path / "b.npz", "fuzzy", mu, obs, {"safe_set": "conservative"}, origin=(0.3, 0.0))
    d = fuse_files([a, b])
    assert d.observed.tolist() == [[True, False, False, True]]
    assert d.layers["mu_occupied"][0].tolist() == pytest.approx([0.5, 0.0, 0.0, 0.5])


def test_fuse_errors(tmp_path, run):
    obs = np.ones((2, 2), bool)
    lo = {"log_odds": np.zeros((2, 2))}
    a = write_map(tmp_path / "a.npz", "bayes", lo, obs, {"prior": 0.5})
    coarse = write_map(tmp_path / "coarse.npz", "bayes", lo, obs, {"prior": 0.5}, resolution=0.2)
    shifted = write_map(tmp_path / "shifted.npz", "bayes", lo, obs, {"prior": 0.5}, origin=(0.05, 0.0))
    d = write_map(
        tmp_path / "d.npz",
        "dempster",
        {"m_occupied": np.zeros((2, 2)), "m_empty": np.zeros((2, 2)), "m_unknown": np.ones((2, 2))},
        obs,
        {},
    )
    text = tmp_path / "notes.npz"
    text.write_text("not a map")
    pickled = tmp_path / "pickled.npz"
    np.savez(
        pickled,
        occupancy=np.zeros((2, 2), np.float32),
        observed=obs,
        resolution=np.array(0.1),
        origin=np.zeros(3),
        method=np.array(["bayes", None], dtype=object),
    )
    other = tmp_path / "other.npz"
    np.savez(other, image=np.zeros((2, 2)))
    cases = [
        ((a, coarse), "resolution 0.2 m differs"),
        ((a, shifted), "not a whole number of cells"),
        ((a, d), "is a dempster map, not bayes"),
        ((a, text), "not a readable NPZ archive"),
        ((a, pickled), "holds pickled objects"),
        ((a, other), "is not a certgrid map (no 'occupancy' array)"),
    ]
    for inputs, message in cases:
        with pytest.raises(InputError) as info:
            fuse_files(inputs)
        assert message in str(info.value) and "\n" not in str(info.value), (inputs, str(info.value))
        assert str(info.value).startswith(str(inputs[1]))  # the map at fault is named
    m = write_map(tmp_path / "m.npz", "moravec", {"certainty": np.zeros((2, 2))}, obs, {})
    with pytest.raises(InputError, match="moravec maps cannot be combined"):
        fuse_files([m, m])
    # the command says the same in one line and writes nothing
    (tmp_path / "out").mkdir()
    res = run("fuse", a, coarse, "-o", tmp_path / "out" / "x")
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1
    assert "resolution 0.2 m differs" in res.stderr and files_in(tmp_path / "out") == []


POINTS_TOML = """\
[grid]
resolution = 0.1
bounds = [-0.05, -0.55, 3.05, 0.55]
[sensors.cam]
kind = "points"
x = 0.0
y = 0.0
yaw_deg = 0.0
max_range = 3.0
sigma = 0.1
"""


@pytest.mark.parametrize("method", ["bayes", "dempster"])
def test_a_point_is_a_gaussian_with_free_space_before_it(tmp_path, run, method):
    """[ChavezBendtsen] §3.3: one stereo point at 1 m, sigma 0.1 m: hit evidence exp(-d^2 / 2 sigma^2) within 3 sigma,
    the ray before it free."""
    log = write(tmp_path / "p.csv", "time,x,y,yaw,sensor,range,bearing\n0,0,0,0,cam,1.0,0\n")
    cfg = write(tmp_path / "p.toml", POINTS_TOML)
    res = run("build", log, "-c", cfg, "-m", method, "-o", f"{tmp_path}/", "-q")
    assert res.exit_code == 0, res.output
    d = np.load(tmp_path / "p.npz")
    row = 5  # y = 0; columns are x = 0.0, 0.1, ...
    if method == "bayes":
        lo = d["log_odds"][row]
        for col, dist in ((10, 0.0), (11, 0.1), (8, 0.2), (13, 0.3)):
            p = 0.5 + 0.2 * math.exp(-(dist**2) / (2 * 0.01))
            assert lo[col] == pytest.approx(logit(p), abs=1e-6)
        assert lo[:7] == pytest.approx([logit(0.4)] * 7, abs=1e-6)  # free up to 3 sigma before the point
        assert lo[14] == 0.0  # beyond 3 sigma: untouched
        assert d["log_odds"][row + 1, 10] == pytest.approx(logit(0.5 + 0.2 * math.exp(-0.5)), abs=1e-6)
    else:
        m = d["m_occupied"][row]
        assert m[10] == pytest.approx(0.45, abs=1e-9) and m[12] == pytest.approx(0.45 * math.exp(-2), abs=1e-9)
        assert d["m_empty"][row, 3] == pytest.approx(0.25, abs=1e-9)


def as_map(d, prefix, path):
    """A group of a --fusion sensor NPZ written as a map of its own (for compare)."""
    path.write_bytes(
        npz_bytes(
            {
                "occupancy": d[prefix + "occupancy"],
                "observed": d[prefix + "observed"],
                "resolution": d["resolution"],
                "origin": d["origin"],
                "method": d["method"],
            }
        )
    )
    return path


@pytest.mark.parametrize("method", ["bayes", "dempster"])
def test_sonar_and_stereo_fused_beat_each_alone(tmp_path, run, method):
    """[ChavezBendtsen]'s finding: fusing the sonar grid with the stereo (SIFT) grid reinforces the empty and
    the occupied areas: the fused map scores better against the truth than either sensor's map."""
    stereo = ROOT / "sample_logs" / "corridor_stereo.csv"
    assert run("build", stereo, "-m", method, "--fusion", "sensor", "-o", f"{tmp_path}/", "-q").exit_code == 0
    d = np.load(tmp_path / "corridor_stereo.npz")
    maps = [as_map(d, f"group/{g}/", tmp_path / f"{g}.npz") for g in ("sonar", "points")]
    res = run(
        "compare",
        *maps,
        tmp_path / "corridor_stereo.npz",
        "--truth",
        ROOT / "sample_logs" / "corridor_world.yaml",
        "--truth-resample",
        "--json",
    )
    assert res.exit_code == 0, res.output
    sonar, points, fused = json.loads(res.stdout)["maps"]
    for metric in ("f1", "accuracy", "free_coverage"):
        assert fused[metric] > max(sonar[metric], points[metric]), metric


def test_a_points_own_sigma_from_the_csv(tmp_path, run):
    """A `sigma` column gives each point its own uncertainty; empty cells fall back to the sensor's."""
    log = write(
        tmp_path / "p.csv",
        "time,x,y,yaw,sensor,range,bearing,sigma\n0,0,0,0,,,,\n0,,,,cam,1.0,0,0.05\n1,0,0,0,,,,\n1,,,,cam,2.0,0,\n",
    )
    cfg = write(tmp_path / "p.toml", POINTS_TOML + "[robot]\nmin_translation = 0.0\nmin_rotation_deg = 0.0\n")
    assert run("build", log, "-c", cfg, "-o", f"{tmp_path}/", "-q").exit_code == 0
    lo = np.load(tmp_path / "p.npz")["log_odds"][5]
    # point at 1 m, sigma 0.05: 0.1 m away is 2 sigma; the cell at 1.2 m is beyond 3 sigma, crossed by the ray to 2 m
    assert lo[11] == pytest.approx(logit(0.5 + 0.2 * math.exp(-2)) + logit(0.4), abs=1e-6)  # then crossed
    assert lo[12] == pytest.approx(logit(0.4), abs=1e-6)  # 4 sigma from the first point: only crossed
    # point at 2 m with the sensor's sigma 0.1: 0.1 m away is 1 sigma
    assert lo[21] == pytest.approx(logit(0.5 + 0.2 * math.exp(-0.5)), abs=1e-6)
    bad = write(tmp_path / "b.csv", "time,x,y,yaw,sensor,range,bearing,sigma\n0,0,0,0,cam,1.0,0,-1\n")
    res = run("build", bad, "-c", cfg, "-o", f"{tmp_path}/bad/")
    assert res.exit_code == 1 and "line 2: column 'sigma': -1 is not a positive number" in res.stderr


def test_fusing_maps_that_met_a_laser_clamp_says_they_may_not_be_one_build(tmp_path, run):
    """Bayes laser scans are clamped after each scan: maps of time windows fused by eq 17 are not the
    one-build map where a clamp was met, so fuse warns, counting those cells (by hand: 2 of 3 here)."""
    from certgrid.fusion.bayes import scan_log_odds

    params = {"prior": 0.5, "clamp_min": 0.1192, "clamp_max": 0.971}
    *_, lo, hi = scan_log_odds(0.7, 0.4, params["clamp_min"], params["clamp_max"])  # the scans' clamp, as log-odds
    assert abs(hi - logit(0.971)) < 1e-6 and abs(lo - logit(0.1192)) < 1e-6
    observed = np.array([[True, True, True, False]])
    first = write_map(tmp_path / "a.npz", "bayes", {"log_odds": np.array([[hi, 0.3, 0.0, hi]])}, observed, params)
    second = write_map(tmp_path / "b.npz", "bayes", {"log_odds": np.array([[0.2, lo, 0.1, 0.0]])}, observed, params)
    res = run("fuse", first, second, "-o", tmp_path / "fused")
    assert res.exit_code == 0, res.output
    (warning,) = [line for line in res.stderr.splitlines() if "warning" in line]
    assert warning.startswith(
        "certgrid: warning: 2 of the fused map's cells met a laser scan's clamp (clamp_min, clamp_max)"
    )
    assert "a build with --parts merges them exactly" in warning
    assert len(fuse_files([first, second]).info["warnings"]) == 1
    unclamped = write_map(tmp_path / "c.npz", "bayes", {"log_odds": np.array([[0.2, 0.4, 0.1, 0.0]])}, observed, params)
    assert fuse_files([first, unclamped]).info["warnings"][0].startswith("1 of the fused map's cells")
    assert (
        fuse_files(
            [unclamped, write_map(tmp_path / "d.npz", "bayes", {"log_odds": np.array([[0.1] * 4])}, observed, params)]
        ).info["warnings"]
        == []
    )  # no clamp met
    assert fuse_files([first, second], rule="reinforce").info["warnings"] == []  # thresholds, not sums


def test_fusing_one_map_twice_says_its_evidence_counts_twice(tmp_path, run):
    params = {"prior": 0.5}
    a = write_map(tmp_path / "a.npz", "bayes", {"log_odds": np.array([[0.4, 0.0]])}, np.array([[True, False]]), params)
    res = run("fuse", a, a, "-o", tmp_path / "fused", "-q")
    assert res.exit_code == 0
    assert (
        res.stderr
        == f"certgrid: warning: {a} is the same map as one before it (one SHA-256): its evidence is counted twice\n"
    )
    assert np.load(tmp_path / "fused.npz")["log_odds"][0, 0] == pytest.approx(0.8)  # fused as asked, and said

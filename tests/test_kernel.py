"""The compiled laser kernel and the numpy path give the same maps, cell for cell (exact equality).

Every calculus is built both ways in one process (``kernel.numpy_only``) on the sample log with
ray readings (the stereo points), on a simulated laser run and on the real CARMEN logs; the
traversal and the once-per-scan rule are compared on hand-made rays (grid corners, axis-parallel,
outside the grid, zero length) and on random ones.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import CORRIDOR, REALDATA, STEREO

from certgrid.fusion import METHODS, kernel
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.fusion.calculus import Calculus
from certgrid.fusion.geometry import Frame, Grid, ray_cells

needs_compiled = pytest.mark.skipif(not kernel.available(), reason="the compiled kernel is not built here")

ALL = tuple(METHODS)
#: Calculi whose ray readings go through Calculus.scan_updates (the kernel's once-per-scan path).
SCAN_UPDATES = tuple(m for m, c in METHODS.items() if "integrate" not in vars(c))

INTEL = REALDATA / "radish-intel" / "intel-corrected.log.gz"
RADISH = sorted((REALDATA / "radish").glob("*.log.gz")) if (REALDATA / "radish").is_dir() else []


def both_ways(log, method: str, **options):
    """The map built by the numpy path and by the compiled kernel."""
    out = []
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            out.append(build_log(str(log), BuildOptions(method=method, **options)))
    return out


def assert_same_map(a, b) -> None:
    """Occupancy, observed and every layer equal, value for value (NaN where NaN), dtypes too."""
    assert a.info["kernel"] == "numpy" and b.info["kernel"] == "compiled"
    assert a.grid == b.grid
    pairs = [("occupancy", a.occupancy, b.occupancy), ("observed", a.observed, b.observed)]
    assert set(a.layers) == set(b.layers)
    pairs += [(k, a.layers[k], b.layers[k]) for k in a.layers]
    for name, x, y in pairs:
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        differ = x != y
        if x.dtype.kind in "fc":
            differ &= ~(np.isnan(x) & np.isnan(y))
        assert not differ.any(), f"{name}: {int(differ.sum())} cells differ"
    assert a.info["cell_updates"] == b.info["cell_updates"]
    assert a.info["footprint_cells"] == b.info["footprint_cells"]


# -- maps ------------------------------------------------------------------------------------


@needs_compiled
@pytest.mark.parametrize("method", ALL)
def test_stereo_sample_both_ways(method):
    assert_same_map(*both_ways(STEREO, method))


@needs_compiled
@pytest.mark.parametrize("method", ALL)
def test_simulated_laser_both_ways(laser_log, method):
    assert_same_map(*both_ways(laser_log, method))


@needs_compiled
@pytest.mark.parametrize("method", ("bayes", "borenstein"))
def test_parts_both_ways(laser_log, method):
    """A part of a log keeps its clamp bounds (bayes in one fused pass with the compiled kernel), on
    the grid one build plans: the simulated robot drives along a cell edge, where the cells a ray
    crosses depend on the grid's origin."""
    gate_off = ("robot.min_translation=0", "robot.min_rotation_deg=0")
    numpy_map, compiled = both_ways(laser_log, method, parts=3, sets=gate_off)
    assert numpy_map.info["engine"]["parts"] == 3 and compiled.info["kernel"] == "compiled"
    one = build_log(str(laser_log), BuildOptions(method=method, sets=gate_off))
    for name in ("occupancy", "observed"):
        assert np.array_equal(getattr(numpy_map, name), getattr(compiled, name)), name
        assert np.array_equal(getattr(one, name), getattr(compiled, name)), name  # on one build's grid


@needs_compiled
@pytest.mark.parametrize("method", ("bayes", "dempster", "fuzzy"))
def test_decay_weights_both_ways(laser_log, method):
    assert_same_map(*both_ways(laser_log, method, decay=0.05))


@needs_compiled
@pytest.mark.parametrize(
    "options",
    [{}, {"decay": 0.05}, {"parts": 3}, {"sets": ("method.bayes.p_o=0.9999999",)}],
    ids=["plain", "decay", "parts", "clipped"],
)
def test_sonar_bayes_quadratic_both_ways(options):
    """Bayes's quadratic sonar lobe, compiled between numpy's loops (kernel.cone_log_odds):
    the numpy path's map, float for float (a part of a log with its clamp bounds; P clipped to
    [1e-6, 1 - 1e-6] where p_o reaches past it)."""
    out = []
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            out.append(build_log(str(CORRIDOR), BuildOptions(method="bayes", **options)))
    numpy_map, compiled = out
    assert np.array_equal(numpy_map.occupancy, compiled.occupancy)
    assert np.array_equal(numpy_map.layers["log_odds"], compiled.layers["log_odds"])
    assert numpy_map.info["footprint_cells"] == compiled.info["footprint_cells"] > 0
    assert numpy_map.info["cell_updates"] == compiled.info["cell_updates"]


@needs_compiled
@pytest.mark.parametrize("method", ("dempster", "fuzzy"))
@pytest.mark.parametrize("options", [{}, {"decay": 0.05}, {"parts": 2}], ids=["plain", "decay", "parts"])
def test_sonar_evidence_quadratic_both_ways(method, options):
    """dempster's and fuzzy's [Ivanjko09] eq 17-20 masses computed in C (kernel.cone_sums): the
    numpy path's maps, float for float."""
    out = []
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            out.append(build_log(str(CORRIDOR), BuildOptions(method=method, **options)))
    numpy_map, compiled = out
    assert np.array_equal(numpy_map.occupancy, compiled.occupancy)
    for name in numpy_map.layers:
        assert np.array_equal(numpy_map.layers[name], compiled.layers[name]), name
    assert numpy_map.info["footprint_cells"] == compiled.info["footprint_cells"] > 0


@needs_compiled
def test_sonar_bayes_quadratic_runs_compiled(monkeypatch):
    calls = []
    for name in ("cone_log_odds", "cone_sums"):
        fn = getattr(kernel, name)
        monkeypatch.setattr(kernel, name, lambda *a, fn=fn, name=name, **k: calls.append(name) or fn(*a, **k))
    with kernel.numpy_only(False):
        for method in ("bayes", "dempster", "fuzzy"):
            build_log(str(CORRIDOR), BuildOptions(method=method))
    assert set(calls) == {"cone_log_odds", "cone_sums"}


@needs_compiled
@pytest.mark.parametrize("method", ("dempster", "fuzzy"))
@pytest.mark.parametrize("zero", ("k_o", "k_e"))
def test_a_mass_of_zero_both_ways(laser_log, method, zero):
    """A mass of 0 adds no term: the compiled sums skip its cells as numpy leaves them out (and the
    footprint count, which counts only the pairs with evidence, agrees)."""
    numpy_map, compiled = both_ways(laser_log, method, sets=(f"method.{method}.{zero}=0",))
    assert_same_map(numpy_map, compiled)
    assert compiled.info["footprint_cells"] < compiled.info["cell_updates"]


@needs_compiled
@pytest.mark.parametrize("method", ("dempster", "fuzzy"))
def test_evidence_calculi_add_their_scans_in_the_kernel(laser_log, method, monkeypatch):
    """dempster and fuzzy add each scan's terms as the kernel walks it (kernel.sum_scans), not from
    the hit and free cells kernel.scans hands to numpy."""
    calls = []
    monkeypatch.setattr(kernel, "scans", lambda *a: pytest.fail("kernel.scans ran"))
    sum_scans = kernel.sum_scans
    monkeypatch.setattr(kernel, "sum_scans", lambda *a: calls.append(1) or sum_scans(*a))
    with kernel.numpy_only(False):
        out = build_log(str(laser_log), BuildOptions(method=method))
    assert calls and out.info["kernel"] == "compiled"


@needs_compiled
def test_end_points_are_numpy_s():
    """The compiled end points x + r cos(yaw), y + r sin(yaw) are numpy's, float for float."""
    assert kernel.same_trig()  # the C library's cos and sin are numpy's here
    rng = np.random.default_rng(3)
    x, y, yaw = rng.uniform(-50, 50, 10000), rng.uniform(-50, 50, 10000), rng.uniform(-9, 9, 10000)
    r = rng.uniform(0, 30, 10000).astype(np.float32)  # ranges are float32
    ex, ey = kernel.ends(x, y, r, yaw)
    assert np.array_equal(ex, x + r * np.cos(yaw)) and np.array_equal(ey, y + r * np.sin(yaw))


@needs_compiled
@pytest.mark.parametrize("method", SCAN_UPDATES)
def test_points_with_sigma_both_ways(method):
    """A point sensor that spreads its hit stays on numpy's path in both builds: the same map."""
    assert_same_map(*both_ways(STEREO, method, sets=("sensors.stereo.sigma=0.05",)))


@needs_compiled
@pytest.mark.skipif(not INTEL.exists(), reason=f"real data not here: {INTEL}")
@pytest.mark.parametrize("method", ALL)
def test_intel_both_ways(method):
    assert_same_map(*both_ways(INTEL, method))


@needs_compiled
@pytest.mark.skipif(not RADISH, reason=f"real data not here: {REALDATA / 'radish'}")
@pytest.mark.parametrize("log", RADISH, ids=[p.name.split("-")[0] for p in RADISH])
@pytest.mark.parametrize("method", SCAN_UPDATES)
def test_radish_both_ways(log, method):
    assert_same_map(*both_ways(log, method))


# -- rays ------------------------------------------------------------------------------------

GRID = Grid(-1.0, -0.5, 0.25, 12, 8)  # x in [-1, 2], y in [-0.5, 1.5]
FRAME = Frame(GRID, 3)


def hand_made_rays() -> np.ndarray:
    """(x0, y0, x1, y1) rows: corners, axis-parallel, edges, outside, zero length, long."""
    c = [-1.0 + 0.25 * k for k in range(13)]  # the grid lines in x
    r = [-0.5 + 0.25 * k for k in range(9)]  # in y
    rays = [
        (c[1], r[1], c[5], r[5]),  # a diagonal through grid corners
        (c[5], r[5], c[1], r[1]),  # backwards
        (c[1], r[5], c[5], r[1]),  # the other diagonal
        (c[0], r[0], c[12], r[8]),  # corner to corner of the grid
        (c[12], r[8], c[0], r[0]),
        (c[2], r[3], c[9], r[3]),  # along a grid line in x
        (c[9], r[3], c[2], r[3]),
        (c[4], r[0], c[4], r[8]),  # along a grid line in y
        (c[4], r[8], c[4], r[0]),
        (0.1, 0.2, 1.7, 0.2),  # axis-parallel inside cells
        (0.1, 0.2, 0.1, 1.3),
        (-0.3, 1.1, -0.3, -0.4),
        (c[0], 0.3, c[12], 0.3),  # along the grid's edges
        (c[12], 0.3, c[0], 0.3),
        (0.2, r[0], 0.2, r[8]),
        (-3.0, 0.3, 5.0, 0.3),  # crossing the grid from outside to outside
        (5.0, 0.3, -3.0, 0.3),
        (0.3, -2.0, 0.3, 4.0),
        (-2.0, -2.0, 4.0, 3.0),
        (-3.0, 0.3, 0.5, 0.9),  # from outside, ending inside
        (0.5, 0.9, -3.0, 0.3),  # from inside, ending outside
        (-3.0, -3.0, -2.0, -2.5),  # wholly outside
        (5.0, 5.0, 6.0, 5.0),
        (-2.0, 3.0, 3.0, 3.0),  # parallel to the grid, outside it
        (0.4, 0.4, 0.4, 0.4),  # zero length, inside
        (c[3], r[3], c[3], r[3]),  # zero length on a corner
        (9.0, 9.0, 9.0, 9.0),  # zero length, outside
        (0.0, 0.0, 1e-12, 1e-12),  # tiny
        (0.01, 0.01, 0.24, 0.02),  # within one cell
        (0.1, 0.1, 0.6, 0.1 + 1e-15),  # nearly axis-parallel
        (-1.0, -0.5, 2.0 - 1e-10, 1.5 - 1e-10),  # to just inside the far corner
        (0.0, 0.0, 1e6, 3e5),  # very long
    ]
    return np.array(rays, np.float64)


def numpy_and_compiled(x0, y0, x1, y1, frame):
    with kernel.numpy_only(True):
        a = ray_cells(GRID, x0, y0, x1, y1, frame)
    return a, kernel.walk(GRID, x0, y0, x1, y1, frame)


def assert_same_walk(a, b) -> None:
    for name, u, v in zip(("ray", "cell", "last"), a, b):
        assert u.dtype == v.dtype, name
        assert np.array_equal(u, v), name


@needs_compiled
@pytest.mark.parametrize("frame", [None, FRAME], ids=["grid", "frame"])
def test_hand_made_rays_walk_the_same_cells(frame):
    rays = hand_made_rays()
    a, b = numpy_and_compiled(*rays.T, frame)
    assert_same_walk(a, b)
    for ray in rays:  # one by one, too: nothing depends on the other rays
        assert_same_walk(*numpy_and_compiled(*ray[:, None], frame))
    ray, _, last = b
    assert set(np.unique(ray).tolist()) >= {0, 5, 7, 15, 24}
    assert not np.isin(ray, [21, 22, 23, 26]).any()  # outside: no cells
    assert last[ray == 24].tolist() == [True]  # zero length inside: its own cell, the end


@needs_compiled
@pytest.mark.parametrize("seed", range(6))
def test_random_rays_walk_the_same_cells(seed):
    rng = np.random.default_rng(seed)
    n = 2000
    x0, x1 = rng.uniform(-2, 3, (2, n))
    y0, y1 = rng.uniform(-1.5, 2.5, (2, n))
    if seed % 2:  # on the grid lines
        x0, y0, x1, y1 = (np.round(v * 4) / 4 for v in (x0, y0, x1, y1))
    if seed % 3 == 1:
        y1 = y0.copy()
    for frame in (None, FRAME):
        assert_same_walk(*numpy_and_compiled(x0, y0, x1, y1, frame))


@needs_compiled
def test_ray_cells_runs_the_compiled_walk():
    rays = hand_made_rays()
    with kernel.numpy_only(False):
        compiled = ray_cells(GRID, *rays.T, FRAME)
    assert_same_walk(compiled, numpy_and_compiled(*rays.T, FRAME)[0])
    assert not compiled[1].flags.owndata  # a view of the kernel's buffer: the compiled walk ran


def test_empty_batch():
    z = np.zeros(0)
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            ray, cell, last = ray_cells(GRID, z, z, z, z)
        assert len(ray) == len(cell) == len(last) == 0


@needs_compiled
@pytest.mark.parametrize("seed", range(4))
def test_scans_keep_each_cell_once_as_numpy_does(seed):
    """kernel.scans gives once_per_scan's hit and free cells, in its order, scan by scan."""
    rng = np.random.default_rng(seed)
    calc = Calculus(FRAME, [], [])
    sizes = rng.integers(0, 60, 25)
    starts = np.r_[0, np.cumsum(sizes)]
    n = int(starts[-1])
    x0 = np.repeat(rng.uniform(-1.5, 2.5, len(sizes)), sizes)  # one origin a scan, as a laser's
    y0 = np.repeat(rng.uniform(-1.0, 2.0, len(sizes)), sizes)
    x1, y1 = x0 + rng.uniform(-2, 2, n), y0 + rng.uniform(-2, 2, n)
    occupied = rng.random(n) < 0.8
    hit, hoff, free, foff = kernel.scans(FRAME, calc.stamps(), x0, y0, x1, y1, occupied, starts)
    with kernel.numpy_only(True):
        for s in range(len(sizes)):
            a, b = starts[s], starts[s + 1]
            ray, cell, last = ray_cells(GRID, x0[a:b], y0[a:b], x1[a:b], y1[a:b], FRAME)
            want_hit, want_free = calc.once_per_scan(cell, last & occupied[a:b][ray])
            assert np.array_equal(hit[hoff[s] : hoff[s + 1]], want_hit)
            assert np.array_equal(free[foff[s] : foff[s + 1]], want_free)


@needs_compiled
def test_stamps_wrap_around():
    """The one-byte marks run out after 255 scans: the kernel clears them and goes on, so a cell
    marked 255 scans before is not taken for one of this scan's (the scans alternate two rays)."""
    calc = Calculus(FRAME, [], [])
    stamps = kernel.Stamps(FRAME.size)
    stamps.array[-1] = 250  # the last scan's mark
    n = 20
    x0, y0 = np.full(n, 0.05), np.tile([0.05, 0.8], n // 2)
    x1, y1, starts, occupied = x0 + 0.9, y0 + 0.3, np.arange(n + 1), np.ones(n, bool)
    hit, hoff, free, foff = kernel.scans(FRAME, stamps, x0, y0, x1, y1, occupied, starts)
    assert stamps.array[-1] == 15 and set(np.unique(stamps.array[:-1]).tolist()) <= {0, 14, 15}
    with kernel.numpy_only(True):
        for s in range(n):
            ray, cell, last = ray_cells(GRID, x0[s : s + 1], y0[s : s + 1], x1[s : s + 1], y1[s : s + 1], FRAME)
            want_hit, want_free = calc.once_per_scan(cell, last)
            assert len(want_free) > 0
            assert np.array_equal(hit[hoff[s] : hoff[s + 1]], want_hit)
            assert np.array_equal(free[foff[s] : foff[s + 1]], want_free)
    acc, inf = np.zeros(FRAME.size), np.full(n, np.inf)
    kernel.bayes_scans(
        FRAME, stamps, acc, x0, y0, x1, y1, occupied, starts, np.full(n, 2.0), np.full(n, -1.0), -inf, inf
    )
    want = np.zeros(FRAME.size)
    np.add.at(want, hit, 2.0)
    np.add.at(want, free, -1.0)
    assert stamps.array[-1] == 35 and np.array_equal(acc, want)


@needs_compiled
def test_kernel_rejects_a_short_buffer():
    z = np.zeros(3)
    with pytest.raises(ValueError, match="x0"):
        kernel._raykernel.walk(4, z, z, z, z, (0.0, 0.0, 0.1, 5, 5, 5, 0))
    with pytest.raises(ValueError, match="frame"):
        kernel.scans(Frame(Grid(0.0, 0.0, 0.1, 5, 5), 2), kernel.Stamps(4), z, z, z, z, z > 0, [0, 3])


@needs_compiled
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_kernel_refuses_an_end_that_is_not_finite(bad):
    z, end = np.zeros(2) + 0.05, np.array([0.3, bad])
    frame = Frame(Grid(0.0, 0.0, 0.1, 5, 5), 2)
    with pytest.raises(ValueError, match="not a finite number"):
        kernel.walk(frame.grid, z, z, end, z)
    with pytest.raises(ValueError, match="not a finite number"):
        kernel.scans(frame, kernel.Stamps(frame.size), z, z, end, z, z > 0, [0, 2])
    acc = np.zeros(frame.size)
    with pytest.raises(ValueError, match="not a finite number"):
        kernel.bayes_scans(frame, kernel.Stamps(frame.size), acc, z, z, end, z, z > 0, [0, 2], [1.0], [1.0], [0], [2])


# -- the switch ------------------------------------------------------------------------------


def test_environment_variable_turns_the_compiled_kernel_off(monkeypatch):
    monkeypatch.setenv(kernel.ENV, "1")
    assert kernel.name() == "numpy" and not kernel.compiled()
    monkeypatch.setenv(kernel.ENV, "0")
    assert kernel.name() == ("compiled" if kernel.available() else "numpy")
    with kernel.numpy_only():
        assert kernel.name() == "numpy"
        with kernel.numpy_only(False):
            assert kernel.compiled() == kernel.available()
        assert kernel.name() == "numpy"


def test_report_says_which_kernel_ran(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from certgrid.cli.main import cli

    for value, want in (("1", "numpy"), ("", "compiled" if kernel.available() else "numpy")):
        monkeypatch.setenv(kernel.ENV, value)
        stem = tmp_path / f"map{value}"
        r = CliRunner().invoke(cli, ["build", str(STEREO), "-f", "json", "-q", "-o", str(stem)])
        assert r.exit_code == 0, r.output
        assert json.loads(stem.with_suffix(".json").read_text())["kernel"] == want
    # sonar cones: compiled with the quadratic lobe (bayes, dempster, fuzzy); no kernel serves the others
    for args, want in (
        ([], "compiled" if kernel.available() else "numpy"),
        (["--method", "dempster"], "compiled" if kernel.available() else "numpy"),
        (["--preset", "ribo-pinz"], None),
        (["--method", "borenstein"], None),
    ):
        stem = tmp_path / f"sonar{len(args) and args[1]}"
        sonar = CliRunner().invoke(cli, ["build", str(CORRIDOR), *args, "-f", "json", "-q", "-o", str(stem)])
        assert sonar.exit_code == 0 and json.loads(stem.with_suffix(".json").read_text())["kernel"] == want, args

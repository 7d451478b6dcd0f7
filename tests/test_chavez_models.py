"""[ChavezBendtsen]'s sonar model (eq 1-3) and stereo point covariance (eq 4-6), against values
computed by hand from the equations."""

import math

import numpy as np
import pytest
from conftest import GATE_OFF_TOML, SONAR_TOML, write

from certgrid.fusion import models
from certgrid.fusion.build import BuildOptions, build_log
from certgrid.writers import npz

F = np.float32
#: u = 0.1 m, eps = 0.1 m, r = 2.0 m, sigma = 0.1 rad, omega / 2 = 0.2 rad.
KW = dict(u=0.1, eps=0.1, sigma=0.1, half_angle=0.2)


def test_empty_profile_eq1():
    # E_s = 1 - ((delta - u) / (r - eps - u))^2: at delta = 1.0, ((0.9) / (1.8))^2 = 0.25
    e = lambda d: float(models.chavez_empty(F(d), F(2.0), u=0.1, eps=0.1))  # noqa: E731
    assert e(1.0) == pytest.approx(0.75, abs=1e-6)
    assert e(0.1) == pytest.approx(1.0, abs=1e-6)  # at the minimal measurement u
    assert e(0.55) == pytest.approx(1 - 0.25**2, abs=1e-6)  # (0.45 / 1.8) = 0.25
    assert e(1.9) == pytest.approx(0.0, abs=1e-6)  # r - eps: where O_s begins
    assert e(0.05) == 0.0 and e(1.95) == 0.0 and e(2.5) == 0.0  # before u, in the band, beyond
    # no empty region when r - eps <= u
    assert float(models.chavez_empty(F(0.1), F(0.2), u=0.1, eps=0.1)) == 0.0


def test_occupied_profile_eq2():
    # O_s = 1 - ((delta - r) / eps)^2 within eps of r
    o = lambda d: float(models.chavez_occupied(F(d), F(2.0), eps=0.1))  # noqa: E731
    assert o(2.0) == pytest.approx(1.0, abs=1e-6)
    assert o(1.95) == pytest.approx(0.75, abs=1e-5) and o(2.05) == pytest.approx(0.75, abs=1e-5)
    assert o(1.0) == 0.0 and o(2.2) == 0.0


def test_angular_gaussian_eq3():
    a = lambda t: float(models.chavez_angular(F(t), sigma=0.1, half_angle=0.2))  # noqa: E731
    assert a(0.0) == pytest.approx(1.0)
    assert a(0.1) == pytest.approx(math.exp(-0.5), abs=1e-6)  # one sigma
    assert a(-0.2) == pytest.approx(math.exp(-2.0), abs=1e-6)  # the cone's edge omega / 2
    assert a(0.21) == 0.0  # outside the cone


def test_range_surface_and_interior_cells():
    """P_O = O_s A_n on the range surface, P_E = E_s A_n inside: 0.75 exp(-0.5) = 0.45490 at delta = 1, theta = 0.1."""
    rho = F([[2.0, 1.0, 1.95]])
    theta = F([[0.0, 0.1, 0.1]])
    p_o, p_e = models.chavez_pair(rho, theta, F([[2.0]]), **KW)
    assert p_o[0] == pytest.approx([1.0, 0.0, 0.75 * math.exp(-0.5)], abs=1e-6)
    assert p_e[0] == pytest.approx([0.0, 0.75 * math.exp(-0.5), 0.0], abs=1e-6)
    # Bayes: P = 0.5 + (p_O - 0.5) P_O - (0.5 - p_E) P_E
    p = models.p_chavez(rho, theta, F([[2.0]]), p_e=0.3, p_o=0.7, **KW)
    assert p[0] == pytest.approx([0.7, 0.5 - 0.2 * 0.75 * math.exp(-0.5), 0.5 + 0.2 * 0.75 * math.exp(-0.5)], abs=1e-6)
    assert p[0, 1] == pytest.approx(0.40902, abs=1e-5)
    # a no-return reading only clears
    p = models.p_chavez(rho, theta, F([[2.0]]), p_e=0.3, p_o=0.7, occupied=F([[0.0]]), **KW)
    assert p[0, 0] == pytest.approx(0.5) and p[0, 1] == pytest.approx(0.40902, abs=1e-5)
    # Dempster: m(O) = k_O P_O, m(E) = k_E P_E, never a mass of 1
    m_o, m_e = models.chavez_evidence(rho, theta, F([[2.0]]), k_o=1.0, k_e=0.25, **KW)
    assert m_o[0, 0] == pytest.approx(1 - models.P_EPS, abs=1e-7) and m_o[0, 0] < 1
    assert m_e[0, 1] == pytest.approx(0.25 * 0.75 * math.exp(-0.5), abs=1e-6)


ONE_SONAR = (
    "[grid]\nresolution = 0.1\nbounds = [-0.05, -0.55, 3.05, 0.55]\n" + GATE_OFF_TOML + SONAR_TOML
)  # a 12.5 deg sonar at the origin looking along +x, cell centres at x = 0.0, 0.1, ...
ROW, HIT, MID = 5, 10, 5  # y = 0; x = 1.0 (the range) and x = 0.5


def build(tmp_path, method, *sets):
    log = write(tmp_path / "one.csv", "time,x,y,yaw,sensor,range\n0,0,0,0,s0,1.0\n")
    cfg = write(tmp_path / "one.toml", ONE_SONAR)
    return npz.arrays(build_log(str(log), BuildOptions(method=method, config_path=str(cfg), sets=sets)))


def test_bayes_build_with_the_model(tmp_path):
    """u = 0 (the sensor's min_range), eps = delta_r = 0.1, r = 1: at x = 0.5, E_s = 1 - (0.5/0.9)^2;
    at x = 1.0, O_s = 1; on the axis A_n = 1."""
    d = build(tmp_path, "bayes", "method.bayes.model=chavez-bendtsen")
    base = build(tmp_path, "bayes")
    assert not np.array_equal(d["occupancy"], base["occupancy"])
    assert d["occupancy"][ROW, HIT] == pytest.approx(0.7, abs=1e-6)
    assert d["occupancy"][ROW, MID] == pytest.approx(0.5 - 0.2 * (1 - (0.5 / 0.9) ** 2), abs=1e-6)
    # off axis: the cell at (0.5, 0.1) is at theta = atan(0.2) = 11.3 deg, A_n = exp(-theta^2 / 2 sigma^2),
    # sigma = omega / 4 = 6.25 deg
    rho, theta = math.hypot(0.5, 0.1), math.atan2(0.1, 0.5)
    a = math.exp(-(theta**2) / (2 * math.radians(6.25) ** 2))
    assert d["occupancy"][ROW + 1, MID] == pytest.approx(0.5 - 0.2 * (1 - (rho / 0.9) ** 2) * a, abs=1e-6)


def test_dempster_build_with_the_model(tmp_path):
    d = build(tmp_path, "dempster", "method.dempster.model=chavez-bendtsen")
    assert d["m_occupied"][ROW, HIT] == pytest.approx(0.45, abs=1e-6)  # k_O P_O, P_O = 1
    assert d["m_empty"][ROW, MID] == pytest.approx(0.25 * (1 - (0.5 / 0.9) ** 2), abs=1e-6)
    assert d["m_occupied"][ROW, MID] == 0.0


def test_the_model_is_refused_where_the_paper_does_not_use_it(tmp_path):
    from certgrid.readers.base import InputError

    with pytest.raises(InputError, match="chavez-bendtsen"):
        build(tmp_path, "fuzzy", "method.fuzzy.model=chavez-bendtsen")


# -- stereo point covariance, [ChavezBendtsen] eq 4-6 ------------------------------------------

from certgrid.fusion import stereo  # noqa: E402

B, FPX, SPX = 0.12, 500.0, 0.5  # baseline (m), focal length (px), image point sigma (px)


def test_midpoint_triangulation_eq4_5():
    # skew rays: the left one along z from the origin, the right one from T = (0, 1, 2) along x;
    # the closest points are (0, 0, 2) and (0, 1, 2), their midpoint (0, 0.5, 2)
    M = stereo.triangulate(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]), np.eye(3), [0.0, 1.0, 2.0])
    assert M[0] == pytest.approx([0.0, 0.5, 2.0], abs=1e-12)
    # a right camera turned 10 deg about y and moved: its image of a point gives the point back
    a = math.radians(10)
    R = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    T = np.array([0.3, 0.02, 0.05])
    P = np.array([0.4, -0.1, 2.5])
    in_right = R @ (P - T)  # the right camera's frame: p_l = R^T p_r + T
    M = stereo.triangulate((P / P[2])[None], (in_right / in_right[2])[None], R, T)
    assert M[0] == pytest.approx(P, abs=1e-12)
    # the rectified rig: projected then triangulated
    pts = np.array([[0.0, 0.0, 2.0], [1.0, 0.2, 3.0]])
    assert stereo.rig_point(stereo.project(pts, B, FPX), B, FPX) == pytest.approx(pts, abs=1e-12)


@pytest.mark.parametrize("Z", [1.0, 2.0, 4.0])
def test_covariance_straight_ahead_is_the_textbook_one(Z):
    """sigma_Z = Z^2 / (f b) sigma_d, sigma_d = sqrt(2) sigma_px; sigma_X = Z / (sqrt(2) f) sigma_px (the
    mean of the two image points' x); sigma_Y = Z / (sqrt(2) f) sigma_px; no correlation."""
    W = stereo.point_covariance(np.array([[0.0, 0.0, Z]]), baseline=B, focal_px=FPX, pixel_sigma=SPX)[0]
    assert math.sqrt(W[2, 2]) == pytest.approx(Z**2 / (FPX * B) * math.sqrt(2) * SPX, rel=1e-6)
    assert math.sqrt(W[0, 0]) == pytest.approx(Z / (math.sqrt(2) * FPX) * SPX, rel=1e-6)
    assert math.sqrt(W[1, 1]) == pytest.approx(Z / (math.sqrt(2) * FPX) * SPX, rel=1e-6)
    assert abs(W[0, 2]) < 1e-9 * W[2, 2]


def test_covariance_grows_as_depth_squared():
    W = stereo.point_covariance(np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 3.0]]), baseline=B, focal_px=FPX, pixel_sigma=SPX)
    assert math.sqrt(W[1, 2, 2] / W[0, 2, 2]) == pytest.approx(4.0, rel=1e-6)  # twice as deep: 4x sigma_Z
    assert math.sqrt(W[1, 0, 0] / W[0, 0, 0]) == pytest.approx(2.0, rel=1e-6)  # lateral: 2x


def test_covariance_off_axis_is_elongated_along_the_line_of_sight():
    heading, bearing = 0.3, 0.5  # camera axis 0.3 rad in the map; the point 0.5 rad left of it
    C = stereo.plane_covariance(
        np.array([3.0]), np.array([bearing]), np.array([heading]), baseline=B, focal_px=FPX, pixel_sigma=SPX
    )[0]
    w, v = np.linalg.eigh(C)
    major = math.atan2(v[1, 1], v[0, 1]) % math.pi
    assert major == pytest.approx(heading + bearing, abs=math.radians(0.5))  # the ray from the rig
    assert w[1] / w[0] > 100
    # straight ahead the major axis is the camera's axis, in the map's frame
    C0 = stereo.plane_covariance(
        np.array([3.0]), np.array([0.0]), np.array([heading]), baseline=B, focal_px=FPX, pixel_sigma=SPX
    )[0]
    w0, v0 = np.linalg.eigh(C0)
    assert math.atan2(v0[1, 1], v0[0, 1]) % math.pi == pytest.approx(heading, abs=1e-6)
    assert math.sqrt(w0[1]) == pytest.approx(9 / (FPX * B) * math.sqrt(2) * SPX, rel=1e-6)


STEREO_CAM = """\
[grid]
resolution = 0.1
bounds = [-0.05, -0.55, 3.05, 0.55]
[robot]
min_translation = 0.0
min_rotation_deg = 0.0
[sensors.cam]
kind = "points"
x = 0.0
y = 0.0
yaw_deg = 0.0
max_range = 3.0
sigma = 0.02
"""
STEREO_KEYS = 'covariance = "stereo"\nbaseline = 0.12\nfocal_px = 500.0\npixel_sigma = 0.5\n'


def logit(p):
    return math.log(p / (1 - p))


def point_map(tmp_path, rng, bearing=0.0, keys=STEREO_KEYS, method="bayes"):
    log = write(tmp_path / "p.csv", f"time,x,y,yaw,sensor,range,bearing\n0,0,0,0,cam,{rng},{bearing}\n")
    cfg = write(tmp_path / "p.toml", STEREO_CAM + keys)
    return npz.arrays(build_log(str(log), BuildOptions(method=method, config_path=str(cfg))))


def test_build_spreads_a_point_over_its_stereo_covariance(tmp_path):
    """A point at 2 m straight ahead: sigma_Z^2 = (4 / 60)^2 2 (0.5)^2 + 0.02^2 = 0.0026222; the cell 0.1 m
    behind it gets exp(-0.01 / (2 sigma_Z^2)) = 0.1486; the cell 0.1 m beside it is 5 sigma away: untouched."""
    d = point_map(tmp_path, 2.0)
    lo = d["log_odds"]
    var = (4 / 60) ** 2 * 2 * 0.25 + 0.02**2
    g = math.exp(-0.01 / (2 * var))
    assert lo[5, 20] == pytest.approx(logit(0.7), abs=1e-6)  # the point's own cell: strength 1
    assert lo[5, 21] == pytest.approx(logit(0.5 + 0.2 * g), abs=1e-6)
    assert lo[5, 19] == pytest.approx(logit(0.5 + 0.2 * g), abs=1e-6)  # crossed, but a hit wins
    assert lo[6, 20] == 0.0 and lo[4, 20] == 0.0
    assert lo[5, 10] == pytest.approx(logit(0.4), abs=1e-6)  # free space before it
    iso = point_map(tmp_path, 2.0, keys="")["log_odds"]  # sigma 0.02 alone: the neighbours are 5 sigma off
    assert iso[5, 21] == 0.0 and iso[5, 20] == pytest.approx(logit(0.7), abs=1e-6)


@pytest.mark.parametrize("method", ["bayes", "dempster"])
def test_a_far_point_is_spread_more_than_a_near_one(tmp_path, method):
    key = "log_odds" if method == "bayes" else "m_occupied"
    hits = lambda d: int(np.count_nonzero(d[key] > 0))  # noqa: E731
    near, far = point_map(tmp_path, 1.0, method=method), point_map(tmp_path, 2.8, method=method)
    assert hits(far) > 2 * hits(near) >= 2
    iso_near = point_map(tmp_path, 1.0, keys="", method=method)
    iso_far = point_map(tmp_path, 2.8, keys="", method=method)
    assert hits(iso_near) == hits(iso_far) == 1


@pytest.mark.parametrize(
    "keys,words",
    [
        ('covariance = "wide"\n', ["sensors.cam.covariance", "isotropic, stereo"]),
        ('covariance = "stereo"\nbaseline = -0.1\n', ["sensors.cam.baseline", "above 0"]),
        ('covariance = "stereo"\nfocal_px = 0\n', ["sensors.cam.focal_px"]),
        ('covariance = "stereo"\nkind = "laser"\n', ["sensors.cam.covariance", "'laser'"]),
    ],
)
def test_bad_stereo_keys(tmp_path, run, keys, words):
    from conftest import one_line_error

    log = write(tmp_path / "p.csv", "time,x,y,yaw,sensor,range,bearing\n0,0,0,0,cam,1.0,0\n")
    base = STEREO_CAM.replace('kind = "points"\n', "") if "kind" in keys else STEREO_CAM
    cfg = write(tmp_path / "p.toml", base + keys)
    one_line_error(run("build", log, "-c", cfg, "-o", f"{tmp_path}/", "-q"), *words)


def test_stereo_covariance_on_a_preset_sonar_is_refused(tmp_path, run):
    from conftest import CORRIDOR, one_line_error

    cfg = write(tmp_path / "c.toml", '[robot]\npreset = "pioneer3dx"\n[sensors.sonar0]\ncovariance = "stereo"\n')
    one_line_error(run("build", CORRIDOR, "-c", cfg, "-o", f"{tmp_path}/", "-q"), "sonar0", "covariance", "points")


def test_points_taken_in_batches_give_the_same_map(tmp_path, monkeypatch):
    from certgrid.fusion.calculus import Calculus

    rows = "".join(f"0,0,0,0,cam,{1.0 + 0.4 * k},{0.1 * (k - 2)}\n" for k in range(5))
    log = write(tmp_path / "p.csv", "time,x,y,yaw,sensor,range,bearing\n" + rows)
    cfg = write(tmp_path / "p.toml", STEREO_CAM + STEREO_KEYS)
    whole = npz.arrays(build_log(str(log), BuildOptions(config_path=str(cfg))))["log_odds"]
    monkeypatch.setattr(Calculus, "ELLIPSE_PAIRS", 1)  # one point a batch
    batched = npz.arrays(build_log(str(log), BuildOptions(config_path=str(cfg))))["log_odds"]
    assert np.count_nonzero(whole > 0) > 5 and np.array_equal(whole, batched)

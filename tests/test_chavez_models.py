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

"""Sensor models against values computed by hand from the seeds' formulas."""
import math

import numpy as np
import pytest

from certgrid.fusion import models

T0 = math.radians(12.5)
P002 = dict(theta0=T0, p_e=0.3, p_o=0.7, delta_r=0.1, rho_v=1.2)


def delta(rho, rho_v=1.2):  # 002 eq 2, by hand
    return 1 - (1 + math.tanh(2 * (rho - rho_v))) / 2


def test_radial_modulation_values():
    assert models.radial_modulation(np.float32(1.0), 1.2) == pytest.approx(0.689974, abs=1e-6)
    assert models.radial_modulation(np.float32(1.2), 1.2) == pytest.approx(0.5, abs=1e-7)


def test_quadratic_on_axis_at_the_range():
    # 002 eq 7, 10: 0.5 + (p_O - 0.5) alpha(0) Delta(1.0) = 0.5 + 0.2 * 0.68997 = 0.638
    p = models.p_quadratic(np.float32(1.0), np.float32(0.0), np.float32(1.0), **P002)
    assert p == pytest.approx(0.638, abs=5e-4)
    assert p == pytest.approx(0.5 + 0.2 * delta(1.0), abs=1e-6)


def test_quadratic_free_region_and_transition():
    # rho = 0.5 < R - 2 dr: 0.5 + (0.3 - 0.5) Delta(0.5) (eq 8)
    p = models.p_quadratic(np.float32(0.5), np.float32(0.0), np.float32(1.0), **P002)
    assert p == pytest.approx(0.5 - 0.2 * delta(0.5), abs=1e-6)
    assert p == pytest.approx(0.3115, abs=1e-4)
    # rho = R - 1.5 dr: f2 = alpha Delta [1 - (2 - 1.5)^2] = 0.75 alpha Delta (eq 9)
    rho = 1.0 - 0.15
    p = models.p_quadratic(np.float32(rho), np.float32(0.0), np.float32(1.0), **P002)
    assert p == pytest.approx(0.5 - 0.2 * 0.75 * delta(rho), abs=1e-6)
    # off axis at half the half-angle: alpha = 1 - 0.25 = 0.75 (eq 1)
    p = models.p_quadratic(np.float32(1.0), np.float32(T0 / 2), np.float32(1.0), **P002)
    assert p == pytest.approx(0.5 + 0.2 * 0.75 * delta(1.0), abs=1e-6)


@pytest.mark.parametrize("rho,theta", [(1.0, T0), (0.5, T0 * 1.01), (1.1, 0.0), (1.5, 0.0)])
def test_quadratic_no_information_at_lobe_edge_and_beyond(rho, theta):
    p = models.p_quadratic(np.float32(rho), np.float32(theta), np.float32(1.0), **P002)
    assert p == pytest.approx(0.5, abs=1e-7)


def test_quadratic_clear_only_keeps_free_part():
    p = models.p_quadratic(np.float32(1.0), np.float32(0.0), np.float32(1.0), occupied=0.0, **P002)
    assert p == pytest.approx(0.5)


def test_ribo_pinz_values():
    # 003 eq 4-6 with p_O = 0.6 (p_E = 0.4), dr = 0.15
    lam = lambda rho, th: (1 - 21 * th ** 2) * delta(rho)
    p = models.p_ribo_pinz(np.float32(1.0), np.float32(0.0), np.float32(1.0), p_o=0.6, delta_r=0.15, rho_v=1.2)
    assert p == pytest.approx(0.5 + 0.1 * delta(1.0), abs=1e-6)
    p = models.p_ribo_pinz(np.float32(0.5), np.float32(0.1), np.float32(1.0), p_o=0.6, delta_r=0.15, rho_v=1.2)
    assert p == pytest.approx(0.5 - 0.1 * lam(0.5, 0.1), abs=1e-6)
    # at rho = r - 1.5 dr: ((r - dr - rho)/dr)^2 = 0.25
    p = models.p_ribo_pinz(np.float32(0.775), np.float32(0.0), np.float32(1.0), p_o=0.6, delta_r=0.15, rho_v=1.2)
    assert p == pytest.approx(0.5 - 0.1 * 0.25 * delta(0.775), abs=1e-6)
    # Gamma reaches 0 at 12.5 degrees (003 eq 2)
    assert models.angular_modulation_ribo(np.float32(math.radians(12.5))) == pytest.approx(0.0, abs=1e-3)


def test_murphy_worked_example():
    # 001: R = 10, beta = 15 deg, Max_occupied = 0.98, s = 9 at r = 9 -> 0.54; s = 6 -> 0.69
    kw = dict(max_range=10.0, beta=math.radians(15), tolerance=0.5, max_occupied=0.98)
    p1 = models.p_murphy(np.float32(9.0), np.float32(0.0), np.float32(9.0), **kw)
    p2 = models.p_murphy(np.float32(6.0), np.float32(0.0), np.float32(6.0), **kw)
    assert round(float(p1), 2) == 0.54 and round(float(p2), 2) == 0.69
    # region II: P(s|E) = ((R - r)/R + (beta - alpha)/beta) / 2 at r = 3, alpha = beta / 2
    p = models.p_murphy(np.float32(3.0), np.float32(math.radians(7.5)), np.float32(9.0), **kw)
    assert p == pytest.approx(1 - (0.7 + 0.5) / 2, abs=1e-6)
    # region III (beyond s + eps, or outside the cone): no update
    assert models.p_murphy(np.float32(9.6), np.float32(0.0), np.float32(9.0), **kw) == 0.5
    assert models.p_murphy(np.float32(9.0), np.float32(math.radians(16)), np.float32(9.0), **kw) == 0.5


def test_log_odds_sum_equals_repeated_eq6():
    rng = np.random.default_rng(3)
    P = rng.uniform(0.2, 0.8, 50)
    p = 0.5
    for q in P:  # 002 eq 6, one reading at a time
        p = q * p / (q * p + (1 - q) * (1 - p))
    L = float(np.sum(models.logit(P.astype(np.float32)), dtype=np.float64))
    assert 1 / (1 + math.exp(-L)) == pytest.approx(p, rel=1e-5)

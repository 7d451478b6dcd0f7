"""Sonar sensor models of the seeds, as pure float32 array functions.

Every function takes the polar coordinates of cell centres seen from the
sensor (``rho`` metres, ``theta`` radians from the axis) and the reading's
range ``R`` (broadcastable arrays) and returns the model's value; cells
outside the lobe get the "no information" value (0.5, or 0 for masses).
Region boundaries are written as clipped polynomials, so each model is a
handful of branch-free array operations.
"""
from __future__ import annotations

import numpy as np

F32 = np.float32


def angular_modulation(theta, theta0):
    """alpha(theta) = 1 - (theta/theta0)^2 inside the lobe, 0 outside.

    References: 002_ff6b5738dd6117c9.txt eq 1.
    """
    t = theta / F32(theta0)
    return np.maximum(F32(0), F32(1) - t * t)


def angular_modulation_ribo(theta):
    """Gamma(theta) = 1 - 21 (theta pi / 180)^2 for |theta| <= 12.5 deg (theta in degrees), else 0.

    With theta in radians this is 1 - 21 theta^2; it reaches 0 at 12.5 deg.
    References: 003_52846ff1b1236463.txt eq 2.
    """
    return np.maximum(F32(0), F32(1) - F32(21) * theta * theta)


def radial_modulation(rho, rho_v):
    """Delta(rho) = 1 - (1 + tanh(2 (rho - rho_v))) / 2.

    References: 002_ff6b5738dd6117c9.txt eq 2; 003_52846ff1b1236463.txt eq 3.
    """
    return F32(0.5) - F32(0.5) * np.tanh(F32(2) * (rho - F32(rho_v)))


def p_quadratic(rho, theta, R, *, theta0, p_e, p_o, delta_r, rho_v, occupied=1.0):
    """P(R | S = O) of the Bayesian map, seed 002 eq 7-10.

    ``0.5 + (p_E - 0.5) f1`` for rho < R - 2 dr, ``0.5 + (p_E - 0.5) f2`` up to
    R - dr, ``0.5 + (p_O - 0.5) f3`` within dr of R, 0.5 beyond, with
    f1 = alpha Delta, f2 = alpha Delta [1 - (2 + (rho - R)/dr)^2],
    f3 = alpha Delta [1 - ((rho - R)/dr)^2].  ``occupied`` (0 or 1, per
    reading) scales the occupied part: 0 for a no-return reading that only
    clears free space.

    References: 002_ff6b5738dd6117c9.txt eq 1, 2, 7, 8, 9, 10.
    """
    g = (rho - R) / F32(delta_r)
    free = F32(1) - np.square(np.clip(g + F32(2), F32(0), F32(1)))
    occ = np.maximum(F32(0), F32(1) - g * g) * occupied
    w = angular_modulation(theta, theta0) * radial_modulation(rho, rho_v)
    return F32(0.5) + w * (F32(p_e - 0.5) * free + F32(p_o - 0.5) * occ)


def p_ribo_pinz(rho, theta, R, *, p_o, delta_r, rho_v, occupied=1.0):
    """p[r | s(C_ij) = O] of Ribo and Pinz, seed 003 eq 4-6, with p_E = 1 - p_O.

    0.5 - lambda (0.5 - p_E) for rho < r - 2 dr; 0.5 - lambda (0.5 - p_E)
    ((r - dr - rho)/dr)^2 up to r - dr; 0.5 + lambda (p_O - 0.5)
    (1 - ((r - rho)/dr)^2) within dr of r; 0.5 beyond; lambda = Gamma Delta.

    The seed's eq 5 is garbled in print; this is the reading that makes
    p1 + p2 (eq 4, 6) continuous at r - 2 dr and r - dr and equal to 0.5
    beyond r + dr, as the text ("minimum and maximum values p_E, p_O") and
    its Fig. 2 require.
    References: 003_52846ff1b1236463.txt eq 2-6, §3 parameters.
    """
    g = (rho - R) / F32(delta_r)
    free = np.square(np.clip(-(g + F32(1)), F32(0), F32(1)))
    occ = np.maximum(F32(0), F32(1) - g * g) * occupied
    lam = angular_modulation_ribo(theta) * radial_modulation(rho, rho_v)
    p_e = 1.0 - p_o
    return F32(0.5) + lam * (F32(p_e - 0.5) * free + F32(p_o - 0.5) * occ)


def p_murphy(rho, theta, s, *, max_range, beta, tolerance, max_occupied, occupied=1.0):
    """P(s | Occupied) of Murphy's sonar model (regions I and II), seed 001.

    Region I (s - eps < r < s + eps): ((R - r)/R + (beta - alpha)/beta) / 2
    x Max_occupied.  Region II (r < s - eps): 1 - ((R - r)/R + (beta -
    alpha)/beta) / 2.  Region III (elsewhere, or outside the cone): 0.5,
    no update.  ``R`` is the sensor's maximum range, ``beta`` the half-angle.

    References: 001_2163a588063012b5.txt, "Mapping Sonar values to Occ grid
    values: Region I / Region II" and the worked example (0.54, then 0.72).
    """
    inside = np.abs(theta) <= F32(beta)
    base = F32(0.5) * ((F32(max_range) - rho) / F32(max_range) + (F32(beta) - np.abs(theta)) / F32(beta))
    eps = F32(tolerance)
    region1 = inside & (rho > s - eps) & (rho < s + eps) & (np.asarray(occupied) > 0)
    region2 = inside & (rho < s - eps)
    p = np.where(region1, base * F32(max_occupied), F32(0.5))
    return np.where(region2, F32(1) - base, p).astype(F32)


#: Probabilities are kept inside [P_EPS, 1 - P_EPS] before taking log-odds, so
#: a model value of exactly 0 or 1 (Murphy's region II at the sensor itself)
#: is strong evidence, not an infinite log-odds that no reading could undo.
P_EPS = 1e-6


def logit(p):
    """log(p / (1 - p)), float32, with p clipped to [P_EPS, 1 - P_EPS]."""
    p = np.clip(np.asarray(p, dtype=F32), F32(P_EPS), F32(1 - P_EPS))
    return np.log(p / (F32(1) - p))


def lobe(theta, model: str, theta0: float):
    """The angular modulation of a lobe model: alpha (002 eq 1) or Gamma (003 eq 2)."""
    return angular_modulation_ribo(theta) if model == "ribo-pinz" else angular_modulation(theta, theta0)


def evidence(rho, theta, R, *, model, theta0, k_o, k_e, delta_r, rho_v, occupied=1.0):
    """(occupied, empty) evidence of one reading at each cell: alpha Delta f_O, alpha Delta f_E.

    f_O = k_O [1 - ((R - rho)/dr)^2] within dr of R, else 0; f_E = k_E for
    rho < R - dr, k_E ((R - rho)/dr)^2 up to R, 0 beyond.  Seed 002 uses it
    for the Dempster-Shafer masses m(O), m(E) (eq 17-20) and the fuzzy
    memberships mu_O, mu_E (§3.3, "the same equations"); seed 003 writes
    the same functions with Gamma for alpha (eq 9-11, 13).  ``occupied`` 0
    drops f_O (a no-return reading only clears).

    References: 002_ff6b5738dd6117c9.txt eq 1, 2, 17-20; 003_52846ff1b1236463.txt eq 2, 3, 9-11, 13.
    """
    g = (rho - R) / F32(delta_r)
    w = lobe(theta, model, theta0) * radial_modulation(rho, rho_v)
    f_o = F32(k_o) * np.maximum(F32(0), F32(1) - g * g) * occupied
    f_e = F32(k_e) * np.square(np.clip(-g, F32(0), F32(1)))
    return w * f_o, w * f_e

"""Sonar sensor models of the papers, as pure float32 array functions.

Every function takes the polar coordinates of cell centres seen from the
sensor (``rho`` metres, ``theta`` radians from the axis) and the reading's
range ``R`` (broadcastable arrays) and returns the model's value; cells
outside the lobe get the "no information" value (0.5, or 0 for masses).
Region boundaries are written as clipped polynomials, so each model is a
handful of branch-free array operations.
"""

from __future__ import annotations

import numpy as np

try:  # numpy's clip ufunc itself: np.clip's wrappers cost 3 us a call, a tenth of a block's pass
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip

F32 = np.float32


def _fresh(x) -> np.ndarray:
    """``x``, a value this module just computed, as an array its next steps may overwrite
    (a 0-d array for a scalar), so each step is one array pass and no new allocation."""
    return np.asarray(x)


def _hump(t):
    """max(0, 1 - t^2) for the fresh array ``t``, in place (t^2 >= 0, so a clip to [0, 1])."""
    np.multiply(t, t, out=t)
    np.subtract(F32(1), t, out=t)
    return _clip(t, F32(0), F32(1), out=t)


def angular_modulation(theta, theta0):
    """alpha(theta) = 1 - (theta/theta0)^2 inside the lobe, 0 outside.

    References: [Ivanjko09] eq 1.
    """
    return _hump(_fresh(theta * F32(1 / theta0)))


#: Where [RiboPinz01]'s Gamma ends (eq 2: 0 for |theta| > 12.5 deg), radians.
RIBO_EDGE = float(np.radians(12.5))


def angular_modulation_ribo(theta, theta0=None):
    """Gamma(theta) = 1 - 21 (theta pi / 180)^2 for |theta| <= 12.5 deg (theta in degrees), else 0.

    With theta in radians this is 1 - 21 theta^2, which is 4.7e-4 at 12.5 deg (0 at 12.504
    deg), so the lobe is cut at 12.5 deg as eq 2 says, or at the sensor's own half-angle
    ``theta0`` where that is narrower (Gamma is the Polaroid's beam pattern; a narrower
    sensor's cone still ends at its edge).
    References: [RiboPinz01] eq 2.
    """
    w = _hump(_fresh(theta * F32(np.sqrt(21.0))))
    edge = RIBO_EDGE if theta0 is None else min(RIBO_EDGE, theta0)
    w *= np.abs(theta) <= F32(edge)
    return w


def _twice_radial(rho, rho_v):
    """2 Delta(rho) = 1 - tanh(2 (rho - rho_v)) ([Ivanjko09] eq 2 without its factor 1/2, which
    callers fold into their coefficients)."""
    r = _fresh(rho * F32(2))
    r -= F32(2 * rho_v)
    np.tanh(r, out=r)
    return np.subtract(F32(1), r, out=r)


def radial_modulation(rho, rho_v):
    """Delta(rho) = 1 - (1 + tanh(2 (rho - rho_v))) / 2.

    References: [Ivanjko09] eq 2; [RiboPinz01] eq 3.
    """
    r = _twice_radial(rho, rho_v)
    r *= F32(0.5)
    return r


def _band(rho, R, delta_r):
    """g = (rho - R) / dr: where a cell lies against the reading's range, in band widths."""
    g = _fresh(rho - R)
    g *= F32(1 / delta_r)
    return g


def p_quadratic(rho, theta, R, *, theta0, p_e, p_o, delta_r, rho_v, occupied=1.0):
    """P(R | S = O) of the Bayesian map, [Ivanjko09] eq 7-10.

    ``0.5 + (p_E - 0.5) f1`` for rho < R - 2 dr, ``0.5 + (p_E - 0.5) f2`` up to
    R - dr, ``0.5 + (p_O - 0.5) f3`` within dr of R, 0.5 beyond, with
    f1 = alpha Delta, f2 = alpha Delta [1 - (2 + (rho - R)/dr)^2],
    f3 = alpha Delta [1 - ((rho - R)/dr)^2].  ``occupied`` (0 or 1, per
    reading) scales the occupied part: 0 for a no-return reading that only
    clears free space.

    Written as one pass per array operation: with c = clip(g + 2, 0, 1),
    P = 0.5 + alpha 2 Delta [a (1 - c^2) + b max(0, 1 - g^2)], a = (p_E - 0.5)/2,
    b = (p_O - 0.5)/2 times ``occupied``.

    References: [Ivanjko09] eq 1, 2, 7, 8, 9, 10.
    """
    a = F32((p_e - 0.5) / 2)
    g = _band(rho, R, delta_r)
    free = _fresh(g + F32(2))
    _clip(free, F32(0), F32(1), out=free)
    np.multiply(free, free, out=free)
    free *= -a
    free += a
    occ = _hump(g)
    occ *= F32((p_o - 0.5) / 2) * occupied
    free += occ
    w = angular_modulation(theta, theta0)
    w *= _twice_radial(rho, rho_v)
    free *= w
    free += F32(0.5)
    return free


def p_ribo_pinz(rho, theta, R, *, p_o, delta_r, rho_v, occupied=1.0, theta0=None):
    """p[r | s(C_ij) = O] of Ribo and Pinz, [RiboPinz01] eq 4-6, with p_E = 1 - p_O.

    0.5 - lambda (0.5 - p_E) for rho < r - 2 dr; 0.5 - lambda (0.5 - p_E)
    ((r - dr - rho)/dr)^2 up to r - dr; 0.5 + lambda (p_O - 0.5)
    (1 - ((r - rho)/dr)^2) within dr of r; 0.5 beyond; lambda = Gamma Delta.

    The paper's eq 5 is garbled in print; this is the reading that makes
    p1 + p2 (eq 4, 6) continuous at r - 2 dr and r - dr and equal to 0.5
    beyond r + dr, as the text ("minimum and maximum values p_E, p_O") and
    its Fig. 2 require.
    References: [RiboPinz01] eq 2-6, §3 parameters.
    """
    p_e = 1.0 - p_o
    g = _band(rho, R, delta_r)
    free = _fresh(g + F32(1))
    np.negative(free, out=free)
    _clip(free, F32(0), F32(1), out=free)
    np.multiply(free, free, out=free)
    free *= F32((p_e - 0.5) / 2)
    occ = _hump(g)
    occ *= F32((p_o - 0.5) / 2) * occupied
    free += occ
    lam = angular_modulation_ribo(theta, theta0)
    lam *= _twice_radial(rho, rho_v)
    free *= lam
    free += F32(0.5)
    return free


def p_murphy(rho, theta, s, *, max_range, beta, tolerance, max_occupied, occupied=1.0):
    """P(s | Occupied) of Murphy's sonar model (regions I and II), [OccGridSlides].

    Region I (s - eps < r < s + eps): ((R - r)/R + (beta - alpha)/beta) / 2
    x Max_occupied.  Region II (r < s - eps): 1 - ((R - r)/R + (beta -
    alpha)/beta) / 2.  Region III (elsewhere, or outside the cone): 0.5,
    no update.  ``R`` is the sensor's maximum range, ``beta`` the half-angle.

    References: [OccGridSlides], "Mapping Sonar values to Occ grid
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


def logit(p, clip: bool = True):
    """log(p / (1 - p)), float32, with p clipped to [P_EPS, 1 - P_EPS] (``clip=False``: the
    caller knows ``p`` lies inside, a float32 array this function may overwrite)."""
    p = np.asarray(p, dtype=F32)
    if clip:
        p = _clip(p, F32(P_EPS), F32(1 - P_EPS))
    odds = _fresh(F32(1) - p)
    np.divide(p, odds, out=odds)
    return np.log(odds, out=odds)


def lobe(theta, model: str, theta0: float):
    """The angular modulation of a lobe model: alpha ([Ivanjko09] eq 1) or Gamma ([RiboPinz01] eq 2)."""
    return angular_modulation_ribo(theta, theta0) if model == "ribo-pinz" else angular_modulation(theta, theta0)


def evidence(rho, theta, R, *, model, theta0, k_o, k_e, delta_r, rho_v, occupied=1.0):
    """(occupied, empty) evidence of one reading at each cell: alpha Delta f_O, alpha Delta f_E.

    f_O = k_O [1 - ((R - rho)/dr)^2] within dr of R, else 0; f_E = k_E for
    rho < R - dr, k_E ((R - rho)/dr)^2 up to R, 0 beyond.  [Ivanjko09] uses it
    for the Dempster-Shafer masses m(O), m(E) (eq 17-20) and the fuzzy
    memberships mu_O, mu_E (§3.3, "the same equations"); [RiboPinz01] writes
    the same functions with Gamma for alpha (eq 9-11, 13).  ``occupied`` 0
    drops f_O (a no-return reading only clears).

    One pass per array operation: k_E/2 clip(-g, 0, 1)^2 is computed as
    clip(-g s, 0, s)^2 with s = sqrt(k_E/2), and 2 Delta carries the 1/2.

    References: [Ivanjko09] eq 1, 2, 17-20; [RiboPinz01] eq 2, 3, 9-11, 13.
    """
    s = F32(np.sqrt(k_e / 2))
    g = _band(rho, R, delta_r)
    f_e = _fresh(g * -s)
    _clip(f_e, F32(0), s, out=f_e)
    np.multiply(f_e, f_e, out=f_e)
    f_o = _hump(g)
    f_o *= F32(k_o / 2) * occupied
    w = lobe(theta, model, theta0)
    w *= _twice_radial(rho, rho_v)
    f_o *= w
    f_e *= w
    return f_o, f_e


# -- [Moravec88]'s sonar wedge: a reading's p(M|o) / p(M|not o) from the map read so far ----------


def wedge_errors(alpha, e: float) -> np.ndarray:
    """e(theta) = 1/2 - (1/2 - e) alpha(theta), alpha = 1 - (theta/theta0)^2 (:func:`angular_modulation`):
    ``e`` on the axis, 1/2 at the beam's edge.

    [Moravec88], Measurement Errors: "toward the edges of the beam, they [e_hit, e_miss] creep
    toward 1/2, achieving this value perfectly outside the beam"; alpha is [Ivanjko09] eq 1's
    lobe, one way to creep.  float64.
    """
    return 0.5 - (0.5 - e) * np.asarray(alpha, np.float64)


def arc_echoes(p_occ, arc, n_arcs: int, *, e_hit: float, e_miss: float) -> np.ndarray:
    """S(R_k) per range arc k < ``n_arcs``: the chance that some cell of the arc echoes.

    Each cell echoes with d = p(o|A) (1 - e_miss) + p(not o|A) e_hit ([Moravec88] eq 28, whose
    "=" is a misprinted "+"), and S = 1 - prod(1 - d) over the arc's cells.  The paper's S is
    the sum of the d, which is this to first order but exceeds 1 on an arc of many cells.  float64.
    """
    d = np.asarray(p_occ, np.float64) * (1.0 - e_miss - e_hit) + e_hit
    return -np.expm1(np.bincount(arc, np.log1p(-d), minlength=n_arcs)[:n_arcs])


def range_probabilities(S) -> tuple[np.ndarray, np.ndarray]:
    """(P(R_k), sum_{j >= k} P(R_j)) per arc: [Moravec88] eq 18, P(R_i) = S(R_i) (1 - sum_{j<i} P(R_j)).

    1 - sum_{j<i} P(R_j) = prod_{j<i} (1 - S(R_j)) (the pulse passed every nearer arc), which is
    also sum_{R >= R_i} P(R) with "no echo" counted as a range beyond the last arc.  float64.
    """
    S = np.asarray(S, np.float64)
    beyond = np.concatenate(([1.0], np.cumprod(1.0 - S)[:-1]))
    return S * beyond, beyond


def wedge_log_ratio(p_occ, arc, alpha, *, arc_range: int, e_hit: float, e_miss: float, occupied):
    """log(p(M|o) / p(M|not o)) of one sonar reading M at each cell of its cone, with errors.

    ``p_occ`` is p(o|A) of the map read so far at the cells (|theta| <= theta0), ``arc`` their
    range arc (round(rho / cell size)), ``alpha`` their 1 - (theta/theta0)^2, ``arc_range`` the arc
    of the reading's range R(M).  Cells of
    arc ``arc_range`` are the range surface (n cells), nearer ones the interior, farther ones
    external (0: eq 19-21).  A no-return reading (``occupied`` false) has only an interior,
    ``arc_range`` included.  Bayes's rule in log-odds (eq 7) adds the result to each cell's L.

    Perfect sensor ([Moravec88] eq 22-25): range surface p(M|o) = sum_{R >= R(M)} P(R),
    p(M|not o) = P(R(M)) (n - 1)/(n - P(R(M))); interior p(M|o) = 0,
    p(M|not o) = P(R(M)) / (1 - P(Rc)/k).  Errors (eq 26-27; eq 27's second term is misprinted
    as p(M|not o), and "e_hit = e_miss = 1/2 gives p(M|o) = p(M|not o)" makes it p(M|o)):
    p(M|o)_err = p(M|o) (1 - e_miss) + p(M|not o) e_miss,
    p(M|not o)_err = p(M|not o) (1 - e_hit) + p(M|o) e_hit, with e(theta) of
    :func:`wedge_errors`.  Divided through by sum_{R >= R(M)} P(R), everything stays finite:
    the range surface's ratio is [(1 - e_miss) + b e_miss] / [b (1 - e_hit) + e_hit] with
    b = S(R(M)) (n - 1)/(n - P(R(M))) (eq 18: P(R(M)) = S(R(M)) sum_{R >= R(M)} P(R)), the
    interior's e_miss / (1 - e_hit): eq 25's p(M|not o) multiplies both of its terms, so its
    normalisation cancels.  The detection chance in S (eq 28, :func:`arc_echoes`) takes the
    axis values ``e_hit``, ``e_miss``.  float64.
    """
    arc = np.asarray(arc, np.int64)
    em = wedge_errors(alpha, e_miss)
    eh = wedge_errors(alpha, e_hit)
    out = np.log(em / (1.0 - eh))  # interior, eq 24-27
    if occupied:
        surface = arc == arc_range
        n = np.count_nonzero(surface)
        S = arc_echoes(p_occ, arc, arc_range + 1, e_hit=e_hit, e_miss=e_miss)
        P, _ = range_probabilities(S)
        b = S[arc_range] * (n - 1) / (n - P[arc_range]) if n > 1 else 0.0
        em, eh = em[surface], eh[surface]
        out[surface] = np.log(((1.0 - em) + b * em) / (b * (1.0 - eh) + eh))
    out[arc > arc_range] = 0.0
    return out


def chavez_empty(rho, R, *, u, eps):
    """E_s(delta, r) = 1 - ((delta - u) / (r - eps - u))^2 for u <= delta <= r - eps, else 0.

    ``rho`` is delta, the distance sensor -> cell, ``u`` the sensor's minimal
    measurement, ``eps`` the mean sonar deviation error.  1 at the sensor's minimal range,
    0 at r - eps, where O_s begins (Elfes' empty profile).  The print splits the fraction
    over lines; this is the reading whose region is the one the equation states
    ([u, r - eps]) and that vanishes where the occupied region starts.
    References: [ChavezBendtsen] eq 1.
    """
    span = np.asarray(R - F32(eps) - F32(u), dtype=F32)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _fresh((rho - F32(u)) / span)
    t = np.where((span > 0) & (t >= 0), t, F32(1)).astype(F32)  # before u, or no region: 0
    return _hump(t)


def chavez_occupied(rho, R, *, eps):
    """O_s(delta, r) = 1 - ((delta - r) / eps)^2 for r - eps <= delta <= r + eps, else 0.

    The print shows a garbled factor before the parenthesis; it is taken as 1, so O_s
    peaks at 1 on the range surface as E_s does at the sensor's minimal range.
    References: [ChavezBendtsen] eq 2.
    """
    return _hump(_band(rho, R, eps))


def chavez_angular(theta, *, sigma, half_angle):
    """A_n(theta) = exp(-theta^2 / (2 sigma^2)) for |theta| <= omega / 2, else 0.

    ``omega`` is the top angle of the cone (twice the sensor's ``half_angle``).  The
    print's normalising factor in front is unreadable; a density's 1 / (sigma sqrt(2 pi))
    would make P_E and P_O exceed 1 for sigma below 0.4 rad, so A_n here peaks at 1.
    References: [ChavezBendtsen] eq 3.
    """
    t = _fresh(theta * F32(1 / sigma))
    np.multiply(t, t, out=t)
    t *= F32(-0.5)
    np.exp(t, out=t)
    t *= np.abs(theta) <= F32(half_angle)
    return t


def chavez_pair(rho, theta, R, *, u, eps, sigma, half_angle, occupied=1.0):
    """(P_O, P_E) = (O_s A_n, E_s A_n): the cell's probabilities of being occupied and empty.

    ``occupied`` 0 (a no-return reading) drops P_O.
    References: [ChavezBendtsen] §3.2, eq 1-3.
    """
    a = chavez_angular(theta, sigma=sigma, half_angle=half_angle)
    p_o = chavez_occupied(rho, R, eps=eps)
    p_o *= a
    if not (np.isscalar(occupied) and occupied == 1):
        p_o = p_o * occupied
    p_e = chavez_empty(rho, R, u=u, eps=eps)
    p_e *= a
    return p_o, p_e


def p_chavez(rho, theta, R, *, u, eps, sigma, half_angle, p_e, p_o, occupied=1.0):
    """P(R | S = O) of the Bayesian map from [ChavezBendtsen]'s P_O and P_E.

    P = 0.5 + (p_O - 0.5) P_O - (0.5 - p_E) P_E: the paper's eq 7 takes "the probabilistic
    sensor model" P_O as P(R | O) but P_O is 0 wherever the cell is seen empty (and not
    observed), so the two profiles are mapped onto [p_E, p_O] around the prior 0.5 as
    [Ivanjko09] eq 7-10 map theirs; with p_E = 0 and p_O = 1 this is (1 + P_O - P_E) / 2.
    The regions do not overlap (both are 0 at r - eps), so P is continuous.
    References: [ChavezBendtsen] eq 1-3, 7.
    """
    occ, emp = chavez_pair(rho, theta, R, u=u, eps=eps, sigma=sigma, half_angle=half_angle, occupied=occupied)
    occ *= F32(p_o - 0.5)
    emp *= F32(0.5 - p_e)
    occ -= emp
    occ += F32(0.5)
    return occ


def chavez_evidence(rho, theta, R, *, u, eps, sigma, half_angle, k_o, k_e, occupied=1.0):
    """(m(O), m(E)) = (k_O P_O, k_E P_E), each at most 1 - P_EPS.

    The paper's Dempster-Shafer masses are the model's P_O and P_E (k_O = k_E = 1); a
    mass of exactly 1 on the range surface's axis would make Dempster's rule undefined for
    a later conflicting reading, hence the clip, and certgrid's k_O, k_E scale them.
    References: [ChavezBendtsen] eq 1-3, 15-17.
    """
    occ, emp = chavez_pair(rho, theta, R, u=u, eps=eps, sigma=sigma, half_angle=half_angle, occupied=occupied)
    top = F32(1 - P_EPS)
    occ *= F32(k_o)
    emp *= F32(k_e)
    return np.minimum(occ, top, out=occ), np.minimum(emp, top, out=emp)

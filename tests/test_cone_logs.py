"""The compiled evidence cones take numpy's log1p only for the terms that change a sum.

A pair with evidence but no empty mass (m_e = 0: in the band, beyond the range) adds
w log(1 - 0) = -0.0 to the first log sum of dempster and fuzzy ([Ivanjko09] eq 17-20, 23-24), which
changes no float (x + -0.0 is x); the kernel leaves its log1p and its add out.  The sums stay the
numpy path's, bit for bit (``tests/test_cone_tiles.py``); here the number of logarithms is counted.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_cone_tiles import _Spy, assert_same, build, readings

from certgrid.fusion import METHODS, kernel

pytestmark = pytest.mark.skipif(not kernel.available(), reason="the compiled kernel is not built here")


def test_minus_zero_changes_no_sum():
    """The identity the kernel relies on, on the values a sum can hold (-0.0 included)."""
    s = np.array([0.0, -0.0, 1.5, -2.25, 1e-300, -np.inf, np.nan, 5e-324])
    got = s + np.float64(np.log1p(-np.float64(0.0)))  # log1p(-0) = -0
    assert np.signbit(np.log1p(-np.float64(0.0)))
    assert np.array_equal(got.view(np.uint64), s.view(np.uint64))


@pytest.mark.parametrize("method", ["dempster", "fuzzy"])
@pytest.mark.parametrize("simd", [True, False], ids=["simd", "portable"])
@pytest.mark.parametrize("weighted", [False, True], ids=["plain", "weighted"])
def test_log1p_only_where_a_term_changes_a_sum(monkeypatch, method, simd, weighted):
    monkeypatch.setattr(kernel, "SIMD", simd)
    beams = readings()
    w = np.exp(-0.05 * (beams.time[-1] - beams.time)) if weighted else None
    pairs = {"evidence": 0, "empty": 0, "occupied": 0}
    cls = METHODS[method]
    accumulate = cls.accumulate

    def counted(self, cells, m_o, m_e, weight):  # the numpy path's pairs with evidence
        pairs["evidence"] += len(cells)
        pairs["empty"] += int(np.count_nonzero(m_e > 0))
        pairs["occupied"] += int(np.count_nonzero(m_o > 0))
        return accumulate(self, cells, m_o, m_e, weight)

    with monkeypatch.context() as m:
        m.setattr(cls, "accumulate", counted)
        ref = build(method, beams, w, True)
    logs = []

    def log1p(x, out):
        logs.append(len(x))
        return np.log1p(x, out)

    cones = kernel._raykernel.cones
    monkeypatch.setattr(kernel, "_raykernel", _Spy(kernel._raykernel, lambda *a: cones(*a[:4], log1p, *a[5:])))
    got = build(method, beams, w, False)
    assert_same(ref, got)
    per_band = 2 if method == "dempster" else 1  # log Q(E) and log Q(O,E) / Q(O); log(1 - mu_O)
    assert sum(logs) == pairs["empty"] + per_band * pairs["occupied"]
    assert pairs["empty"] < pairs["evidence"]  # some pairs with evidence had no empty mass: left out

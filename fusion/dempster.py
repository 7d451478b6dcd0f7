"""Dempster–Shafer evidence grid ([Ivanjko09] §3.2, [RiboPinz01] §2.2, [ChavezBendtsen] §4.2).

Each cell holds masses on {O, E}: m(O), m(E) and the ignorance m(O,E),
starting at total ignorance m(O,E) = 1 ([Ivanjko09] eq 14).  A reading gives
m_R(O) = alpha Delta f_O and m_R(E) = alpha Delta f_E ([Ivanjko09] eq 17-20; model
``chavez-bendtsen``: k_O P_O and k_E P_E, [ChavezBendtsen] eq 1-3) and is
combined by Dempster's rule ([Ivanjko09] eq 15-16, [RiboPinz01] eq 12).

Exact and order-free: on the frame {O, E} Dempster's rule multiplies the
commonalities Q(O) = m(O) + m(O,E), Q(E) = m(E) + m(O,E), Q(O,E) = m(O,E)
and normalising once at the end gives what normalising after every
reading gives (expand the numerators of eq 15-16).  So each cell keeps the
three log-commonalities — sums of log(1 - m_R(E)), log(1 - m_R(O)) and
log(1 - m_R(O) - m_R(E)) — and a chunk of readings is one scatter-add per
layer, in any order.  They are float64: the masses come back as
differences of commonalities, and the map must match eq 15-16 applied
reading by reading to 1e-9.  The third is kept as its excess over the
first, log(1 - m_R(O) - m_R(E)) - log(1 - m_R(E)) = log(1 - m_R(O) / (1 - m_R(E))),
which, like the second, is zero unless the reading gives the cell an
occupied mass (the band around its range): each sum then only visits the
pairs that change it, and the two band sums visit the same pairs.

Laser and point sensors: the end cell of a ray gets m(O) = k_O, the cells
it passes through m(E) = k_E, each once per scan (a hit wins).
"""

from __future__ import annotations

import numpy as np

from certgrid.readers.base import Sensor

from .evidence import CHAVEZ, LOBE_PARAMS, MODELS, Evidence, picked, weighted_log1m, with_chavez
from .geometry import Frame
from .types import MapResult, Param

PARAMS = with_chavez(LOBE_PARAMS) + (
    Param(
        "k_o",
        0.45,
        "[Ivanjko09] §3.2; [RiboPinz01] §3",
        "maximum evidence that a cell is occupied (f_O)",
        low=0.0,
        high=1.0,
    ),
    Param(
        "k_e",
        0.25,
        "[Ivanjko09] §3.2; [RiboPinz01] §3",
        "maximum evidence that a cell is empty (f_E)",
        low=0.0,
        high=1.0,
    ),
)


def masses(q_o: np.ndarray, q_e: np.ndarray, q_oe: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised m(O), m(E), m(O,E) from log-commonalities ([Ivanjko09] eq 15-16, normalised once).

    m(O,E) : m(O) : m(E) = Q(O,E) : Q(O) - Q(O,E) : Q(E) - Q(O,E), scaled by
    the largest of Q(O), Q(E) so nothing underflows.
    """
    top = np.maximum(q_o, q_e)
    u = np.exp(q_oe - top)
    o = np.exp(q_o - top) * (0.0 - np.expm1(q_oe - q_o))
    e = np.exp(q_e - top) * (0.0 - np.expm1(q_oe - q_e))
    k = o + e + u
    return o / k, e / k, u / k


class Dempster(Evidence):
    """Dempster–Shafer grid in log-commonalities; see the module docstring."""

    name = "dempster"
    summary = "Dempster-Shafer masses on {O, E}, combined by Dempster's rule"
    references = "[Ivanjko09] §3.2 eq 11-20; [RiboPinz01] §2.2 eq 8-12; [ChavezBendtsen] §4.2"
    layers_doc = {
        "m_occupied": "float64 m(O)",
        "m_empty": "float64 m(E)",
        "m_unknown": "float64 m(O,E); the three sum to 1",
        "belief": "float64 Bel(O) = m(O)",
        "plausibility": "float64 Pl(O) = m(O) + m(O,E)",
    }
    models = (*MODELS, CHAVEZ)
    params = PARAMS
    presets = {"ribo-pinz": {"model": "ribo-pinz"}}
    order_dependent = False
    decays = True
    combining = "Dempster's rule between maps ([ChavezBendtsen] eq 14-17, = [Ivanjko09] eq 15-16); conflict per cell"

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        self.q_o = np.zeros(frame.size, np.float64)  # sum of log(1 - m_R(E))
        self.q_e = np.zeros(frame.size, np.float64)  # sum of log(1 - m_R(O))
        self.q_oe_over_o = np.zeros(frame.size, np.float64)  # sum of log(1 - m_R(O) / (1 - m_R(E)))

    def evidence(self):
        return [(self.q_o, 0.0), (self.q_e, 0.0), (self.q_oe_over_o, 0.0)]

    def accumulate(self, cells, m_o, m_e, weight) -> None:
        """Commonalities multiply: each log-commonality sum gains w log(1 - mass)."""
        np.add.at(self.q_o, cells, weighted_log1m(m_e, weight))  # where m_e = 0 it adds log 1 = 0
        cells, weight, m_o, m_e = picked(m_o > 0, cells, weight, m_o, m_e)  # the band
        np.add.at(self.q_e, cells, weighted_log1m(m_o, weight))
        np.add.at(self.q_oe_over_o, cells, weighted_log1m(m_o / (1.0 - m_e.astype(np.float64)), weight))

    def cone_sums(self):
        """Log Q(O), log Q(E), log Q(O,E) / Q(O), as :meth:`accumulate` adds to them (the compiled cone path)."""
        return "dempster", (self.q_o, self.q_e, self.q_oe_over_o)

    def ray_sums(self):
        """Free cells into log Q(O); hits into log Q(E) and log Q(O,E) / Q(O) (:meth:`add_group`)."""
        return self.q_o, (self.q_e, self.q_oe_over_o)

    def add_group(self, group, k_o, k_e) -> None:
        """:meth:`accumulate` of a group of scans: the free cells' w log(1 - k_E) into log Q(O); the
        hits' w log(1 - k_O) into log Q(E) and, since m(E) = 0 there, into log Q(O,E) / Q(O)."""
        hit, l_hit, free, l_free = self.group_terms(group, k_o, k_e)
        np.add.at(self.q_o, free, l_free)
        np.add.at(self.q_e, hit, l_hit)
        np.add.at(self.q_oe_over_o, hit, l_hit)

    def result(self) -> MapResult:
        crop = self.frame.crop
        q_o, q_e = crop(self.q_o), crop(self.q_e)
        q_oe = q_o + crop(self.q_oe_over_o)  # log Q(O,E), the sum of log(1 - m_R(O) - m_R(E))
        m_o, m_e, m_u = masses(q_o, q_e, q_oe)
        return dempster_map(self.frame.grid, m_o, m_e, m_u, q_oe != 0)

    @classmethod
    def neutral(cls, params: dict) -> dict[str, float]:
        return {"m_occupied": 0.0, "m_empty": 0.0, "m_unknown": 1.0, "conflict": 0.0}

    @classmethod
    def combine(cls, maps: list[MapResult], params: dict, **rule) -> MapResult:
        """Dempster's rule between maps, cell by cell; ``conflict`` is the mass
        the rule normalised away, 1 - prod(1 - K_i) over the combinations.

        References: [ChavezBendtsen] eq 14-17; [Ivanjko09] eq 15-16.
        """
        first = maps[0].layers
        m_o, m_e, m_u = first["m_occupied"], first["m_empty"], first["m_unknown"]
        kept = 1.0 - first.get("conflict", 0.0)
        for m in maps[1:]:
            b_o, b_e, b_u = m.layers["m_occupied"], m.layers["m_empty"], m.layers["m_unknown"]
            k = 1.0 - m_o * b_e - m_e * b_o
            m_o, m_e, m_u = (
                (m_o * b_o + m_o * b_u + m_u * b_o) / k,
                (m_e * b_e + m_e * b_u + m_u * b_e) / k,
                m_u * b_u / k,
            )
            kept = kept * k * (1.0 - m.layers.get("conflict", 0.0))
        return dempster_map(
            maps[0].grid, m_o, m_e, m_u, np.logical_or.reduce([m.observed for m in maps]), conflict=1.0 - kept
        )


def dempster_map(grid, m_o, m_e, m_u, observed, conflict=None) -> MapResult:
    """The map of masses: pignistic occupancy m(O) + m(O,E)/2, Bel(O) and Pl(O) layers."""
    layers = {"m_occupied": m_o, "m_empty": m_e, "m_unknown": m_u, "belief": m_o, "plausibility": m_o + m_u}
    if conflict is not None:
        layers["conflict"] = np.broadcast_to(conflict, m_o.shape).astype(np.float64)
    return MapResult(grid, "dempster", (m_o + 0.5 * m_u).astype(np.float32), observed, layers)

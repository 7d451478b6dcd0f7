"""Fuzzy occupancy grid ([Ivanjko09] §3.3, [RiboPinz01] §2.3).

Each cell holds memberships mu_O and mu_E of the fuzzy sets Occupied and
Empty, starting at 0 ([Ivanjko09] eq 22), raised by each reading's sensor model
(the evidence functions of [Ivanjko09] eq 17-20 with the fuzzy k_O, k_E) with the
algebraic sum mu := mu + mu_R - mu mu_R ([Ivanjko09] eq 23-24, [RiboPinz01] eq 14).  That
sum is 1 - mu := (1 - mu)(1 - mu_R), so each cell keeps log(1 - mu) and a
chunk is one scatter-add per set, in any order (float64, as Bayes, so maps
built in parts merge to 1e-9).

The map is the complement of the safe set S ([Ivanjko09] §3.3):

- ``conservative`` ([Ivanjko09] eq 25-26 = [RiboPinz01] eq 15): S = E^2 ∩ ¬O ∩ ¬A ∩ ¬I with
  A = E ∩ O (ambiguous) and I = ¬E ∩ ¬O (indeterminate), algebraic
  products: mu_S = mu_E^2 (1 - mu_O) (1 - mu_E mu_O) (1 - (1 - mu_E)(1 - mu_O)).
- ``less-conservative`` ([Ivanjko09] eq 27): printed as mu_O + mu_E - mu_E mu_O,
  the union O ∪ E, which is 1 for a certainly occupied cell: a wall would
  be fully safe, the opposite of what the text asks of a safe set ("higher
  values ... higher probability to be empty").  certgrid reads it as
  mu_S = mu_E - mu_E mu_O = mu_E (1 - mu_O), i.e. E ∩ ¬O: the printed
  formula without its first term, and the conservative set without the
  squared E and the ambiguous/indeterminate discount, which is exactly
  what the text says the less conservative approach drops.

Laser and point sensors: the end cell of a ray gets mu_O = k_O, the cells
it passes through mu_E = k_E, each once per scan (a hit wins).
"""

from __future__ import annotations

import numpy as np

from certgrid.readers.base import Sensor

from .evidence import LOBE_PARAMS, MODELS, Evidence, picked, weighted_log1m
from .geometry import Frame
from .types import MapResult, Param

F32 = np.float32
SAFE_SETS = ("conservative", "less-conservative")

PARAMS = LOBE_PARAMS + (
    Param(
        "k_o",
        {"ribo-pinz": 0.65, None: 0.55},
        "[Ivanjko09] §3.3; [RiboPinz01] §3",
        "maximum membership to Occupied (f_O)",
        low=0.0,
        high=1.0,
    ),
    Param(
        "k_e",
        {"ribo-pinz": 0.45, None: 0.55},
        "[Ivanjko09] §3.3; [RiboPinz01] §3",
        "maximum membership to Empty (f_E)",
        low=0.0,
        high=1.0,
    ),
    Param(
        "safe_set",
        "conservative",
        "[Ivanjko09] eq 25-27; [RiboPinz01] eq 15",
        "conservative (eq 25-26) or less-conservative (eq 27, read as E ∩ ¬O)",
        str,
        SAFE_SETS,
    ),
)


def safe_set(mu_o: np.ndarray, mu_e: np.ndarray, kind: str) -> np.ndarray:
    """mu_S of the safe cells ([Ivanjko09] eq 25-27; see the module docstring for eq 27)."""
    if kind == "conservative":
        mu_c = (1 - mu_e * mu_o) * (1 - (1 - mu_e) * (1 - mu_o))  # eq 26
        return mu_e * mu_e * (1 - mu_o) * mu_c  # eq 25
    return mu_e * (1 - mu_o)


class Fuzzy(Evidence):
    """Fuzzy grid in log(1 - mu); see the module docstring."""

    name = "fuzzy"
    summary = "fuzzy sets Occupied and Empty (algebraic sums), map = complement of the safe set"
    references = "[Ivanjko09] §3.3 eq 21-27; [RiboPinz01] §2.3 eq 13-15"
    layers_doc = {
        "mu_occupied": "float64 mu_O",
        "mu_empty": "float64 mu_E",
        "safe": "float64 mu_S (occupancy = 1 - safe)",
    }
    models = MODELS
    params = PARAMS
    presets = {"ribo-pinz": {"model": "ribo-pinz"}}
    order_dependent = False
    decays = True
    combining = "algebraic sum of the memberships ([Ivanjko09] eq 23-24), safe set recomputed"

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        self.kind = params_by_sensor[0]["safe_set"] if params_by_sensor else "conservative"
        self.not_o = np.zeros(frame.size, np.float64)  # sum of log(1 - mu_R(O))
        self.not_e = np.zeros(frame.size, np.float64)  # sum of log(1 - mu_R(E))

    def evidence(self):
        return [(self.not_o, 0.0), (self.not_e, 0.0)]

    def accumulate(self, cells, mu_o, mu_e, weight) -> None:
        """Algebraic sums: each log(1 - mu) sum gains w log(1 - mu_R)."""
        np.add.at(self.not_e, cells, weighted_log1m(mu_e, weight))  # where mu_e = 0 it adds log 1 = 0
        c, w, m = picked(mu_o > 0, cells, weight, mu_o)  # mu_O is nonzero near the range only
        np.add.at(self.not_o, c, weighted_log1m(m, w))

    def cone_sums(self):
        """The sums for mu(E) and for mu(O), as :meth:`accumulate` adds to them (the compiled cone path)."""
        return "fuzzy", (self.not_e, self.not_o)

    def ray_sums(self):
        """Free cells into the sum for mu(E), hits into the sum for mu(O) (:meth:`add_group`)."""
        return self.not_e, (self.not_o,)

    def add_group(self, group, k_o, k_e) -> None:
        """:meth:`accumulate` of a group of scans: the free cells' w log(1 - k_E) into the sum for
        mu(E), the hits' w log(1 - k_O) into the sum for mu(O)."""
        hit, l_hit, free, l_free = self.group_terms(group, k_o, k_e)
        np.add.at(self.not_e, free, l_free)
        np.add.at(self.not_o, hit, l_hit)

    def result(self) -> MapResult:
        not_o, not_e = self.frame.crop(self.not_o), self.frame.crop(self.not_e)
        observed = (not_o != 0) | (not_e != 0)
        return fuzzy_map(self.frame.grid, 0.0 - np.expm1(not_o), 0.0 - np.expm1(not_e), observed, self.kind)

    @classmethod
    def neutral(cls, params: dict) -> dict[str, float]:
        return {"mu_occupied": 0.0, "mu_empty": 0.0}

    @classmethod
    def combine(cls, maps: list[MapResult], params: dict, **rule) -> MapResult:
        """mu = 1 - prod(1 - mu_i) for O and for E ([Ivanjko09] eq 23-24 between maps); S recomputed."""
        not_o = np.prod([1.0 - m.layers["mu_occupied"] for m in maps], axis=0)
        not_e = np.prod([1.0 - m.layers["mu_empty"] for m in maps], axis=0)
        return fuzzy_map(
            maps[0].grid, 1.0 - not_o, 1.0 - not_e, np.logical_or.reduce([m.observed for m in maps]), params["safe_set"]
        )


def fuzzy_map(grid, mu_o: np.ndarray, mu_e: np.ndarray, observed: np.ndarray, kind: str) -> MapResult:
    safe = safe_set(mu_o, mu_e, kind)
    return MapResult(
        grid, "fuzzy", (1.0 - safe).astype(F32), observed, {"mu_occupied": mu_o, "mu_empty": mu_e, "safe": safe}
    )

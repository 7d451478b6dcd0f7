"""What flows between the pipeline, the calculi and the writers."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from certgrid.readers.base import InputError

from .geometry import Grid

__all__ = ["Beams", "Rays3D", "MapResult", "VoxelMap", "Param", "resolve_params"]


@dataclass(frozen=True)
class Beams:
    """Readings placed in the map frame, ready for a calculus (time order).

    ``x, y`` is the sensor origin, ``yaw`` the beam axis (sensor heading
    plus the reading's bearing), ``range`` the distance used, and
    ``occupied`` False for a no-return reading that only clears free space
    out to the sensor's max range.
    """

    time: np.ndarray  # float64
    sensor: np.ndarray  # int32, index into the resolved sensors
    x: np.ndarray  # float64
    y: np.ndarray  # float64
    yaw: np.ndarray  # float64
    range: np.ndarray  # float32
    occupied: np.ndarray  # bool
    sigma: np.ndarray | None = None  # float32 a point's own position std. dev. (NaN: the sensor's)
    axis: np.ndarray | None = None  # float64 the sensor's heading (stereo covariance only; NaN: unknown)

    def __len__(self) -> int:
        return len(self.time)

    def take(self, keep) -> Beams:
        return Beams(
            self.time[keep],
            self.sensor[keep],
            self.x[keep],
            self.y[keep],
            self.yaw[keep],
            self.range[keep],
            self.occupied[keep],
            None if self.sigma is None else self.sigma[keep],
            None if self.axis is None else self.axis[keep],
        )

    @staticmethod
    def joined(parts: Sequence[Beams | None]) -> Beams:
        """The beams of ``parts`` one after the other (None or empty parts: nothing pending; the last
        part given when all are); an optional column where any part has it, NaN in the others."""
        given = [p for p in parts if p is not None]
        full = [p for p in given if len(p)]
        if len(full) <= 1:
            return full[0] if full else given[-1]
        sigma = None
        if any(c.sigma is not None for c in full):
            sigma = np.concatenate([np.full(len(c), np.nan, np.float32) if c.sigma is None else c.sigma for c in full])
        axis = None
        if any(c.axis is not None for c in full):
            axis = np.concatenate([np.full(len(c), np.nan) if c.axis is None else c.axis for c in full])
        return Beams(
            *(
                np.concatenate([getattr(c, f) for c in full])
                for f in ("time", "sensor", "x", "y", "yaw", "range", "occupied")
            ),
            sigma,
            axis,
        )


@dataclass(frozen=True)
class Rays3D:
    """Readings placed in 3-D, in the map frame, ready for a voxel grid (time order).

    Ray ``k`` runs from the sensor origin ``origin[k]`` to ``end[k]``: the return's point, or
    for a no-return (``hit`` False) the point at the sensor's max range, which only clears.
    ``scan`` numbers the sweeps (a cloud, a depth image, one LaserScan): nondecreasing, and
    within one scan each voxel is updated once, a hit winning over a pass ([OccGridSlides]'s
    once-per-scan rule, as OctoMap inserts a cloud).
    """

    time: np.ndarray  # float64
    sensor: np.ndarray  # int32, index into the resolved sensors
    scan: np.ndarray  # int64, nondecreasing
    origin: np.ndarray  # float64 (n, 3)
    end: np.ndarray  # float64 (n, 3)
    hit: np.ndarray  # bool

    def __len__(self) -> int:
        return len(self.time)

    def take(self, keep) -> Rays3D:
        return Rays3D(*(getattr(self, f)[keep] for f in ("time", "sensor", "scan", "origin", "end", "hit")))


@dataclass
class MapResult:
    """A finished map: what every writer sees, and all it sees.

    ``occupancy`` is float32 in [0, 1], indexed ``[row, col]`` with row 0 at
    the lowest y; ``observed`` marks cells some reading updated; ``layers``
    are the calculus's own arrays (same indexing), ``ranges`` the display
    range of a layer whose values are not in [0, 1]; ``info`` carries the
    report: inputs, parameters, counts, timings; ``groups`` the map of each
    sensor group a ``fusion="sensor"`` build combined.
    """

    grid: Grid
    method: str
    occupancy: np.ndarray
    observed: np.ndarray
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    groups: dict[str, MapResult] = field(default_factory=dict)  # per sensor group, fusion="sensor"
    snapshots: list[tuple[float, MapResult]] = field(default_factory=list)  # (time, map), snapshot_every


@dataclass
class VoxelMap:
    """A finished 3-D map, stored sparsely: only the voxels some reading observed.

    Voxel ``(i, j, k)`` is the cube ``[i, i + 1) x [j, j + 1) x [k, k + 1)`` times ``resolution``
    metres: the lattice is anchored at the map frame's origin, as OctoMap's keys are (its key is
    ``index + 32768``).  ``index`` (m, 3) int32 lists the observed voxels in C order of
    ``(k, j, i)`` (by height, then row, then column); ``occupancy`` (m,) float32 in [0, 1] is each
    one's probability, ``layers`` the calculus's own per-voxel values (same order), ``info`` the
    report.  ``allocated`` counts the voxels the store held (its blocks), observed or not.
    """

    resolution: float
    method: str
    index: np.ndarray  # int32 (m, 3): i (x), j (y), k (z)
    occupancy: np.ndarray  # float32 (m,)
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    allocated: int = 0


@dataclass(frozen=True)
class Param:
    """One calculus parameter: default (or defaults per sensor model),
    the paper it comes from, and what it means."""

    name: str
    default: object
    reference: str
    doc: str
    kind: type = float
    choices: tuple = ()
    low: float | None = None
    high: float | None = None
    whole: bool = False  # a count: a whole number, though TOML may give it as 25.0

    def default_for(self, model: str | None):
        if isinstance(self.default, dict):
            return self.default.get(model, self.default.get(None))
        return self.default


def check_value(param: Param, value, where: str):
    """``value`` converted to the parameter's type, or an InputError."""
    if param.kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(where, f"'{param.name}' must be a number, not {value!r}")
        value = float(value)
        if not np.isfinite(value):
            raise InputError(where, f"'{param.name}' must be finite")
        if param.low is not None and value < param.low or param.high is not None and value > param.high:
            bound = (
                f"at least {param.low:g}"
                if param.high is None
                else f"at most {param.high:g}"
                if param.low is None
                else f"between {param.low:g} and {param.high:g}"
            )
            raise InputError(where, f"'{param.name}' = {value:g} must be {bound}")
        if param.whole and value != int(value):
            raise InputError(where, f"'{param.name}' = {value:g} must be a whole number")
    elif param.kind is str:
        if not isinstance(value, str):
            raise InputError(where, f"'{param.name}' must be a string, not {value!r}")
        if param.choices and value not in param.choices:
            raise InputError(where, f"'{param.name}' = {value!r} is not one of {', '.join(param.choices)}")
    elif param.kind is bool:
        if not isinstance(value, bool):
            raise InputError(where, f"'{param.name}' must be true or false, not {value!r}")
    return value


def resolve_params(specs: tuple[Param, ...], given: dict, where: str, model: str | None = None) -> dict:
    """Every parameter's value: the given one (checked) or its default for ``model``."""
    names = {p.name: p for p in specs}
    for key in given:
        if key not in names:
            raise InputError(where, f"unknown parameter '{key}' (known: {', '.join(names)})")
    return {p.name: check_value(p, given[p.name], where) if p.name in given else p.default_for(model) for p in specs}

"""The robot's own footprint: the cells its body covers are known empty.

[Moravec88] ("Inserting Measurements"): "Areas traversed by the robot are almost certainly empty,
and their cells can be reduced by the no-hit formula, applied over a confident sharp-edged
distribution in the shape of the robot."  [Ivanjko09] §4 sets the "locations traversed by the
mobile robot" to pure empty space (occupancy 0); certgrid gives them each calculus's own
free-space evidence instead (:meth:`~certgrid.fusion.calculus.Calculus.add_footprint`), so a cell
stays a cell of that calculus.  Footprint poses pass the pose-change gate of [Ivanjko09] §3.1 /
§4.1 (the robot has moved or turned enough since the last), so a robot standing still covers its
cells once, not at every reading.

    footprint poses (distinct reading times, gated) -> cells_under -> Calculus.add_footprint

The outline is a disc about the robot's base frame origin (``radius``) or a polygon of vertices
in the base frame (x forward, y left, metres).  A cell is under the robot when its centre lies
inside the outline (a disc's edge included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import Grid

__all__ = ["Footprint", "cells_under", "FootprintGate"]


@dataclass(frozen=True)
class Footprint:
    """The robot's outline in its base frame: a disc of ``radius`` (m) about the origin, or a
    ``polygon`` of (x, y) vertices (m, in order, at least 3); exactly one is given.  ``source``
    says where it came from (a config key, an option)."""

    radius: float | None = None
    polygon: tuple[tuple[float, float], ...] | None = None
    source: str = ""

    def describe(self) -> dict:
        """The footprint as the report names it."""
        if self.radius is not None:
            return {"shape": "disc", "radius": self.radius, "source": self.source}
        return {"shape": "polygon", "vertices": [list(v) for v in self.polygon], "source": self.source}

    def reach(self) -> float:
        """The farthest point of the outline from the base frame origin (m)."""
        if self.radius is not None:
            return float(self.radius)
        return max(math.hypot(x, y) for x, y in self.polygon)


def _inside_polygon(u: np.ndarray, v: np.ndarray, polygon) -> np.ndarray:
    """Whether points (u, v) lie inside ``polygon`` (even-odd rule: a ray along +u crosses the
    edges an odd number of times)."""
    inside = np.zeros(len(u), bool)
    n = len(polygon)
    for k in range(n):
        (x0, y0), (x1, y1) = polygon[k], polygon[(k + 1) % n]
        if y0 == y1:
            continue  # a horizontal edge: no crossing of a horizontal ray
        spans = (v >= min(y0, y1)) & (v < max(y0, y1))
        cross = x0 + (v - y0) * (x1 - x0) / (y1 - y0)
        inside ^= spans & (u < cross)
    return inside


def cells_under(grid: Grid, footprint: Footprint, x: float, y: float, yaw: float) -> np.ndarray:
    """The grid cells whose centre lies under the robot's outline at a pose.

    A disc: centres within ``radius`` of (x, y).  A polygon: centres turned into the robot's frame,
    ``u = cos(yaw) dx + sin(yaw) dy``, ``v = -sin(yaw) dx + cos(yaw) dy`` (dx, dy from (x, y)),
    inside the polygon by the even-odd rule.  [Moravec88] (Inserting Measurements)'s "sharp-edged
    distribution in the shape of the robot": a cell is wholly under the robot or not at all.

    Parameters
    ----------
    grid : Grid
        The map's cells.
    footprint : Footprint
        The outline in the robot's base frame.
    x, y, yaw : float
        The robot's pose in the map frame (m, m, rad).

    Returns
    -------
    numpy.ndarray
        int64 flat cells ``row * width + col``, ascending, each once; cells outside the grid are
        left out.
    """
    res = grid.resolution
    reach = footprint.reach()
    j0 = max(int(math.floor((x - reach - grid.origin_x) / res)), 0)
    j1 = min(int(math.floor((x + reach - grid.origin_x) / res)), grid.width - 1)
    i0 = max(int(math.floor((y - reach - grid.origin_y) / res)), 0)
    i1 = min(int(math.floor((y + reach - grid.origin_y) / res)), grid.height - 1)
    if j1 < j0 or i1 < i0:
        return np.zeros(0, np.int64)
    ii, jj = np.meshgrid(np.arange(i0, i1 + 1, dtype=np.int64), np.arange(j0, j1 + 1, dtype=np.int64), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    dx = grid.origin_x + (jj + 0.5) * res - x
    dy = grid.origin_y + (ii + 0.5) * res - y
    if footprint.radius is not None:
        keep = dx * dx + dy * dy <= footprint.radius * footprint.radius
    else:
        c, s = math.cos(yaw), math.sin(yaw)
        keep = _inside_polygon(c * dx + s * dy, -s * dx + c * dy, footprint.polygon)
    return ii[keep] * grid.width + jj[keep]


class FootprintGate:
    """Which footprint poses count: the first, then each once the robot has moved at least
    ``min_translation`` (m) or turned at least ``min_rotation_deg`` since the last that counted —
    the pose-change gate of [Ivanjko09] §3.1 / §4.1, carried across chunks."""

    def __init__(self, min_translation: float, min_rotation_deg: float):
        self.dmin = float(min_translation)
        self.amin = math.radians(min_rotation_deg)
        self.last: tuple[float, float, float] | None = None

    def __call__(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Whether each pose (in time order) counts."""
        keep = np.zeros(len(x), bool)
        d2 = self.dmin * self.dmin
        for k, (px, py, pa) in enumerate(zip(x.tolist(), y.tolist(), yaw.tolist())):
            prev = self.last
            if prev is not None:
                dx, dy = px - prev[0], py - prev[1]
                turn = abs((pa - prev[2] + math.pi) % (2 * math.pi) - math.pi)
                if dx * dx + dy * dy < d2 and turn < self.amin:
                    continue
            keep[k] = True
            self.last = (px, py, pa)
        return keep

"""Maps combined after they were built: one grid per sensor group, or maps of parts of a log.

    [MapResult, ...] -> union_grid -> embed (neutral outside a map) -> calculus.combine -> MapResult

Maps must share a cell lattice (:func:`certgrid.readers.mapfile.lattice_offset`:
the resolution, origins whole cells apart); each is embedded in the grid
covering all of them, cells outside a map holding its calculus's "no
information" values, and the calculus's own rule combines them
(``Calculus.combining``).  :func:`result_of` turns a map read back from disk
into the MapResult these functions combine.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from certgrid.readers.base import InputError
from certgrid.readers.mapfile import Map, lattice_offset

from .geometry import Grid
from .types import MapResult

__all__ = ["union_grid", "embed", "fuse_maps", "merge_parts", "result_of"]


class _Lattice(NamedTuple):
    """A grid as :func:`~certgrid.readers.mapfile.lattice_offset` sees a map."""

    path: str
    resolution: float
    origin: tuple[float, float, float]
    shape: tuple[int, int]


def union_grid(grids: list[Grid], where: list[str]) -> Grid:
    """The grid covering every grid; a LatticeError (naming the grid's ``where``) unless each shares the
    first's cell lattice (:func:`~certgrid.readers.mapfile.lattice_offset`)."""
    first = grids[0]
    lattices = [_Lattice(w, g.resolution, (g.origin_x, g.origin_y, 0.0), g.shape) for g, w in zip(grids, where)]
    for lattice in lattices[1:]:
        lattice_offset(lattices[0], lattice)
    r = first.resolution
    x0 = min(g.origin_x for g in grids)
    y0 = min(g.origin_y for g in grids)
    x1 = max(g.origin_x + g.width * r for g in grids)
    y1 = max(g.origin_y + g.height * r for g in grids)
    return Grid(x0, y0, r, round((x1 - x0) / r), round((y1 - y0) / r))


def embed(result: MapResult, grid: Grid, neutral: dict[str, float]) -> MapResult:
    """``result``'s ``neutral`` layers placed in the larger ``grid``, neutral values outside it."""
    g = result.grid
    i = round((g.origin_y - grid.origin_y) / grid.resolution)
    j = round((g.origin_x - grid.origin_x) / grid.resolution)
    window = (slice(i, i + g.height), slice(j, j + g.width))

    def place(array: np.ndarray, fill) -> np.ndarray:
        out = np.full(grid.shape, fill, array.dtype)
        out[window] = array
        return out

    layers = {k: place(v, neutral[k]) for k, v in result.layers.items() if k in neutral}
    return MapResult(
        grid,
        result.method,
        place(result.occupancy, 0.5),
        place(result.observed, False),
        layers,
        dict(result.info),
        dict(result.ranges),
    )


def result_of(m: Map) -> MapResult:
    """A map read back from disk as the MapResult the calculi combine: its grid (the origin's yaw is
    ``info["origin_yaw"]``: a MapResult's grid has none), occupancy, observed cells and layers."""
    h, w = m.shape
    grid = Grid(m.origin[0], m.origin[1], m.resolution, w, h)
    info = {"parameters": dict(m.params), "origin_yaw": m.origin[2]}
    return MapResult(grid, m.method, m.occupancy.astype(np.float32), m.observed.copy(), dict(m.layers), info)


def merge_parts(calculus, maps: list[MapResult], params: dict, where: list[str]) -> MapResult:
    """The map of consecutive time windows of one log, in time order: composed exactly where the
    calculus composes its updates (bayes, ``compose``), else fused by its map-combining rule."""
    if not hasattr(calculus, "compose"):
        return fuse_maps(calculus, maps, params, where)
    grid = union_grid([m.grid for m in maps], where)
    neutral = calculus.part_neutral(params)
    return calculus.compose([embed(m, grid, neutral) for m in maps], params)


def fuse_maps(calculus, maps: list[MapResult], params: dict, where: list[str], **rule) -> MapResult:
    """One map of ``calculus`` from ``maps`` (any extents on one lattice)."""
    if calculus.combining is None:
        raise InputError(where[0], f"{calculus.name} maps cannot be combined: {calculus.no_combining}")
    grid = union_grid([m.grid for m in maps], where)
    neutral = calculus.neutral(params)
    missing = [(w, k) for m, w in zip(maps, where) for k in neutral if k not in m.layers and k != "conflict"]
    if missing:
        raise InputError(missing[0][0], f"is not a complete {calculus.name} map: no '{missing[0][1]}' layer")
    return calculus.combine([embed(m, grid, neutral) for m in maps], params, **rule)

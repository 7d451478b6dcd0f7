"""3-D maps (:class:`~certgrid.fusion.types.VoxelMap`) as files: the voxel NPZ, its 2-D
projection for map_server, PNG slices and a PNG height map.

The voxel NPZ (format ``certgrid-voxels-1``, docs/formats.md) holds the observed voxels only:
``index`` int32 (m, 3) (i, j, k: voxel ``[i, i+1) x [j, j+1) x [k, k+1)`` times ``resolution``,
anchored at the map frame's origin as OctoMap's keys are), ``occupancy`` float32 (m,), the
calculus's layers as ``layer_<name>`` (m,), ``resolution`` float64, ``method`` and ``format``
strings, ``parameters`` (the resolved parameters as JSON) and ``allocated`` (int64: voxels the
store held).  It is written as the 2-D NPZ is (fixed timestamps and order: the same map, the same
bytes) and read back with every member's header checked before any data is decompressed.

All files go through :func:`certgrid.readers.atomic.write_outputs`: all or nothing, an existing
file replaced only with ``overwrite``.  Pillow is imported only when a picture is drawn.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib

import numpy as np

from certgrid.fusion.geometry import Grid
from certgrid.fusion.types import MapResult, VoxelMap
from certgrid.readers import atomic
from certgrid.readers.base import MAX_CELLS, InputError

from .npz import npz_bytes

__all__ = [
    "FORMAT",
    "voxel_arrays",
    "write_voxel_npz",
    "read_voxel_npz",
    "load_voxels",
    "project_2d",
    "slices_png",
    "height_png",
    "write_slices_png",
    "write_height_png",
]

#: The ``format`` member of a voxel NPZ.
FORMAT = "certgrid-voxels-1"
#: Members every voxel NPZ has.
REQUIRED = ("format", "index", "occupancy", "resolution", "method")
#: At most this many ``layer_<name>`` members are read.
MAX_LAYERS = 16
#: PNG greys: a slice's unobserved voxels (as the 2-D picture's unobserved cells), the lines between slices.
UNOBSERVED_GREY, SEPARATOR = 128, 64
#: Height map greys: unobserved columns, observed columns with no occupied voxel, and the range of
#: occupied columns' tops (lowest to highest).
HEIGHT_UNOBSERVED, HEIGHT_FREE, HEIGHT_LOW, HEIGHT_HIGH = 0, 32, 64, 255


def voxel_arrays(vmap: VoxelMap) -> dict[str, np.ndarray]:
    """The NPZ members of ``vmap``, in the order written."""
    out = {
        "format": np.array(FORMAT),
        "index": np.ascontiguousarray(vmap.index, np.int32).reshape(-1, 3),
        "occupancy": np.ascontiguousarray(vmap.occupancy, np.float32).reshape(-1),
        "resolution": np.array(vmap.resolution, np.float64),
        "method": np.array(vmap.method),
        "parameters": np.array(json.dumps(vmap.info.get("parameters", {}), sort_keys=True, default=str)),
        "allocated": np.array(vmap.allocated, np.int64),
    }
    out.update({f"layer_{name}": np.asarray(v).reshape(-1) for name, v in vmap.layers.items()})
    return out


def write_voxel_npz(vmap: VoxelMap, path: str, *, overwrite: bool = False) -> None:
    """Write ``vmap`` as a voxel NPZ (all or nothing; an existing file only with ``overwrite``)."""
    atomic.write_outputs({path: npz_bytes(voxel_arrays(vmap))}, overwrite=overwrite)


def read_voxel_npz(path: str, *, max_cells: int = MAX_CELLS) -> VoxelMap:
    """A voxel NPZ read back: ``index``, ``occupancy``, layers, resolution, method; ``info`` has
    ``parameters``.  An :class:`InputError` naming the file for anything but a sound one (a
    member over ``max_cells`` is refused from its header, before it is decompressed)."""
    from certgrid.readers.mapfile import _read_member, check_members  # imports Pillow: only when reading

    try:
        with zipfile.ZipFile(path) as zf:
            members = check_members(path, max_cells, zf)
            missing = [k for k in REQUIRED if k not in members]
            if missing:
                raise InputError(path, f"is not a certgrid voxel map (no '{missing[0]}' array)")
            layers = [k for k in members if k.startswith("layer_")]
            if len(layers) > MAX_LAYERS:
                raise InputError(path, f"is not a certgrid voxel map ({len(layers)} layers, over {MAX_LAYERS})")
            wanted = [*REQUIRED, *(k for k in ("parameters", "allocated") if k in members), *layers]
            got = {k: _read_member(path, zf, members[k]) for k in wanted}
    except InputError:
        raise
    except (OSError, zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError, RuntimeError, ValueError) as err:
        first = (str(err).strip() or type(err).__name__).splitlines()[0]
        raise InputError(path, f"is not a certgrid voxel map (not a readable NPZ archive: {first})") from None
    return _voxel_map(path, got)


def _voxel_map(path: str, got: dict[str, np.ndarray]) -> VoxelMap:
    """The VoxelMap of a voxel NPZ's arrays, each checked."""
    if got["format"].shape != () or str(got["format"]) != FORMAT:
        raise InputError(path, f"format is {str(got['format'])[:40]!r}, not {FORMAT!r}")
    index, occ = got["index"], got["occupancy"]
    if index.ndim != 2 or index.shape[1] != 3 or index.dtype != np.int32:
        raise InputError(path, f"'index' must be int32 of shape (m, 3), not {index.dtype} {index.shape}")
    if occ.shape != (len(index),) or occ.dtype != np.float32:
        raise InputError(path, f"'occupancy' must be float32 of shape ({len(index)},), not {occ.dtype} {occ.shape}")
    if not np.all((occ >= 0) & (occ <= 1)):
        raise InputError(path, "'occupancy' holds values outside [0, 1] (or NaN)")
    res = got["resolution"]
    if res.shape != () or res.dtype.kind != "f" or not (math.isfinite(float(res)) and float(res) > 0):
        raise InputError(path, "'resolution' must be one positive finite number")
    layers = {}
    for key in (k for k in got if k.startswith("layer_")):
        if got[key].shape != (len(index),) or got[key].dtype.kind not in "fiub":
            raise InputError(path, f"'{key}' must be a number per voxel ({len(index)},), not {got[key].shape}")
        layers[key[len("layer_") :]] = got[key]
    try:
        params = json.loads(str(got["parameters"])) if "parameters" in got else {}
    except ValueError:
        raise InputError(path, "'parameters' is not JSON") from None
    allocated = int(got["allocated"]) if "allocated" in got and got["allocated"].shape == () else len(index)
    info = {"parameters": params}
    return VoxelMap(float(res), str(got["method"]), index, occ, layers, info, allocated)


def _columns(vmap: VoxelMap, keep: np.ndarray | None = None):
    """The map's (i, j) bounding box as a Grid, and each voxel's (row, col) in it (``keep``: of those voxels)."""
    idx = vmap.index if keep is None else vmap.index[keep]
    r = float(vmap.resolution)
    if len(vmap.index):
        i0, j0 = (int(v) for v in vmap.index[:, :2].min(axis=0))
        i1, j1 = (int(v) for v in vmap.index[:, :2].max(axis=0))
    else:
        i0 = j0 = i1 = j1 = 0
    grid = Grid(i0 * r, j0 * r, r, i1 - i0 + 1, j1 - j0 + 1)
    return grid, idx[:, 1].astype(np.int64) - j0, idx[:, 0].astype(np.int64) - i0


def _check_columns(grid: Grid, max_cells: int) -> None:
    if grid.width * grid.height > max_cells:
        raise InputError(
            "3-D map",
            f"its 2-D picture would be {grid.width:,} x {grid.height:,} cells, over max_cells {max_cells:,}",
            params=("max_cells",),
        )


def project_2d(vmap: VoxelMap, z_min: float | None, z_max: float | None, *, max_cells: int = MAX_CELLS) -> MapResult:
    """The 3-D map seen from above in a band of heights, as a 2-D map for the map_server writer.

    A voxel is in the band when its centre height ``(k + 0.5) * resolution`` lies in
    ``[z_min, z_max]`` (None: unbounded).  A cell's occupancy is the highest of its column's
    voxels in the band (OctoMap's inner-node rule, the maximum of its children), so with any
    thresholds a cell is occupied if one voxel in the band is, free if all observed voxels in the
    band are free, unknown otherwise; a cell with no observed voxel in the band is unobserved.
    The grid covers the map's (i, j) extent, anchored on its lattice.
    """
    r = float(vmap.resolution)
    centre = (vmap.index[:, 2].astype(np.float64) + 0.5) * r
    band = (centre >= (-math.inf if z_min is None else z_min)) & (centre <= (math.inf if z_max is None else z_max))
    grid, row, col = _columns(vmap, band)
    _check_columns(grid, max_cells)
    occ = np.full(grid.shape, -np.inf, np.float64)
    np.maximum.at(occ, (row, col), vmap.occupancy[band].astype(np.float64))
    observed = np.isfinite(occ)
    occupancy = np.where(observed, occ, 0.5).astype(np.float32)
    info = {**vmap.info, "projection": {"z_min": z_min, "z_max": z_max, "voxels": int(band.sum())}}
    return MapResult(grid, vmap.method, occupancy, observed, info=info)


def _levels(vmap: VoxelMap) -> tuple[int, int]:
    k = vmap.index[:, 2]
    return (int(k.min()), int(k.max())) if len(k) else (0, 0)


def slices_png(vmap: VoxelMap, *, columns: int | None = None, max_cells: int = MAX_CELLS) -> bytes:
    """PNG of the map's horizontal slices, one a voxel layer, lowest first, left to right then
    top to bottom (``columns`` a row; default about square), each north up and drawn as the 2-D
    picture is (white free, black occupied, unobserved mid-grey), one pixel a voxel, a dark line
    between slices.  Text chunks record each slice's height range and the layout."""
    from . import picture

    grid, row, col = _columns(vmap)
    k0, k1 = _levels(vmap)
    n = k1 - k0 + 1
    cols = columns or max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    h, w = grid.height, grid.width
    _check_columns(Grid(0.0, 0.0, 1.0, cols * (w + 1), rows * (h + 1)), max_cells)
    pixels = np.full((rows * (h + 1) - 1, cols * (w + 1) - 1), SEPARATOR, np.uint8)
    level = vmap.index[:, 2].astype(np.int64) - k0
    for s in range(n):
        occ = np.full(grid.shape, 0.5, np.float32)
        seen = np.zeros(grid.shape, bool)
        on = level == s
        occ[row[on], col[on]] = vmap.occupancy[on]
        seen[row[on], col[on]] = True
        tile = picture.grey(occ, seen)  # north up
        y, x = (s // cols) * (h + 1), (s % cols) * (w + 1)
        pixels[y : y + h, x : x + w] = tile
    res = float(vmap.resolution)
    text = {
        "certgrid:slices": f"{n} slices of {w} x {h} voxels, {cols} a row, lowest first",
        "certgrid:z": f"{k0 * res:.17g} {(k1 + 1) * res:.17g} {res:.17g}",
        "certgrid:origin": f"{grid.origin_x:.17g} {grid.origin_y:.17g}",
    }
    return picture.png_bytes(pixels, text)


def height_png(vmap: VoxelMap, *, occupied: float = 0.5, max_cells: int = MAX_CELLS) -> bytes:
    """PNG height map, north up, one pixel a column: the top of each column's highest occupied
    voxel (occupancy at least ``occupied``) from grey :data:`HEIGHT_LOW` (the top of the map's
    lowest voxel layer) to white (of its highest); observed columns with no occupied voxel :data:`HEIGHT_FREE`,
    unobserved ones black.  Text chunks record the heights the two ends stand for."""
    from . import picture

    grid, row, col = _columns(vmap)
    _check_columns(grid, max_cells)
    res = float(vmap.resolution)
    top = np.full(grid.shape, np.iinfo(np.int64).min, np.int64)
    hit = vmap.occupancy >= occupied
    np.maximum.at(top, (row[hit], col[hit]), vmap.index[hit, 2].astype(np.int64))
    seen = np.zeros(grid.shape, bool)
    seen[row, col] = True
    has = top > np.iinfo(np.int64).min
    pixels = np.where(seen, HEIGHT_FREE, HEIGHT_UNOBSERVED).astype(np.uint8)
    lo, hi = _levels(vmap)
    span = max(hi - lo, 1)
    shade = HEIGHT_LOW + np.rint((HEIGHT_HIGH - HEIGHT_LOW) * (top[has] - lo) / span)
    pixels[has] = shade.astype(np.uint8)
    text = {
        "certgrid:height": f"{(lo + 1) * res:.17g} {(hi + 1) * res:.17g}",
        "certgrid:greys": f"{HEIGHT_LOW} {HEIGHT_HIGH} (free {HEIGHT_FREE}, unobserved {HEIGHT_UNOBSERVED})",
        "certgrid:origin": f"{grid.origin_x:.17g} {grid.origin_y:.17g} {res:.17g}",
    }
    return picture.png_bytes(np.ascontiguousarray(pixels[::-1]), text)


def write_slices_png(vmap: VoxelMap, path: str, *, overwrite: bool = False, columns: int | None = None) -> None:
    """Write :func:`slices_png` (all or nothing)."""
    atomic.write_outputs({path: slices_png(vmap, columns=columns)}, overwrite=overwrite)


def write_height_png(vmap: VoxelMap, path: str, *, overwrite: bool = False, occupied: float = 0.5) -> None:
    """Write :func:`height_png` (all or nothing)."""
    atomic.write_outputs({path: height_png(vmap, occupied=occupied)}, overwrite=overwrite)


def load_voxels(path: str | os.PathLike, *, max_cells: int = MAX_CELLS) -> VoxelMap:
    """A voxel NPZ (``certgrid build --3d``'s ``STEM.npz``) read back: :func:`read_voxel_npz`."""
    return read_voxel_npz(os.fspath(path), max_cells=max_cells)

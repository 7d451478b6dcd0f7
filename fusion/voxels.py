"""3-D certainty grids: placed rays integrated into a blocked sparse voxel store.

Voxel ``(i, j, k)`` is the cube ``[i, i + 1) x [j, j + 1) x [k, k + 1)`` times the resolution,
anchored at the map frame's origin as OctoMap's keys are.  The store holds blocks of
``BLOCK**3`` voxels, allocated when a ray first touches one of their voxels; ``max_cells``
bounds the voxels allocated.

Each ray is walked exactly (Amanatides and Woo's traversal: every voxel the segment from its
origin to its end passes, from the origin's voxel to the end's, one axis step at a time, a tie
at an edge or corner stepping z before y before x as OctoMap's ``computeRayKeys`` does).  Within
a scan each voxel is updated once, a hit winning over a pass ([OccGridSlides]'s once-per-scan
rule, as OctoMap's ``insertPointCloud`` does): a hit ray's end voxel is occupied, the voxels
before it free; a no-return's voxels are all free, out to its end at max range (as the 2-D laser
update clears them; OctoMap leaves that last voxel alone).

The per-scan terms are the 2-D laser update's:

- ``bayes``: OctoMap's log-odds L += logit(p_hit) or logit(p_miss), clamped to
  [logit(clamp_min), logit(clamp_max)] after each scan (:meth:`~certgrid.fusion.bayes.Bayes.add_scan`);
  voxels start at logit(prior) ([Ivanjko09] eq 5-6).
- ``dempster`` and ``fuzzy``: a hit adds log(1 - k_O), a pass log(1 - k_E), to the voxel's two
  float64 log-domain sums ([Ivanjko09] eq 15-16 and eq 23-24 as products of complements); the map
  is then :func:`~certgrid.fusion.dempster.masses` or :func:`~certgrid.fusion.fuzzy.safe_set`.

The numpy path below is the reference; the compiled kernel (``certgrid.fusion._voxelkernel``)
repeats its float64 operations in the same order, so both give the same maps bit for bit.
``CERTGRID_NUMPY=1`` (or :func:`~certgrid.fusion.kernel.numpy_only`) runs numpy.
"""

from __future__ import annotations

import time as _time
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from certgrid.readers.base import MAX_CELLS, InputError, ParamName

from . import kernel
from .bayes import PARAMS as BAYES_PARAMS
from .bayes import logistic, prior_log_odds, scan_log_odds
from .dempster import PARAMS as DEMPSTER_PARAMS
from .dempster import masses
from .fuzzy import PARAMS as FUZZY_PARAMS
from .fuzzy import safe_set
from .types import Rays3D, VoxelMap, resolve_params

try:
    from . import _voxelkernel
except ImportError:  # no compiler at install: the numpy path
    _voxelkernel = None

__all__ = [
    "METHODS_3D",
    "BLOCK",
    "voxel_walk",
    "integrate_rays",
    "compiled",
    "scan_table",
    "method_params",
]

#: Block edge in voxels: a block of BLOCK**3 voxels is allocated at once.
BLOCK = 8
BLOCK_VOXELS = BLOCK**3
#: Voxel indices lie in [-LIMIT, LIMIT): 21 bits an axis, as packed block keys hold them.
LIMIT = 1 << 20
#: Voxel visits a numpy walk holds at once (the rest of a scan walks in further pieces).
WALK_VISITS = 1 << 21
#: Voxels whose occupancy is computed at once when the map is finished.
FINISH_BLOCK = 1 << 20
#: The calculi a voxel grid builds: their per-scan terms commute with each other but for bayes's
#: clamp, which OctoMap applies in scan order as the 2-D laser update does.
METHODS_3D = {"bayes": BAYES_PARAMS, "dempster": DEMPSTER_PARAMS, "fuzzy": FUZZY_PARAMS}
LAYERS = {"bayes": 1, "dempster": 2, "fuzzy": 2}


def compiled() -> bool:
    """Whether the compiled voxel kernel runs now (built, and not turned off)."""
    return _voxelkernel is not None and kernel.enabled()


def method_params(method: str, given: dict | Sequence[dict], where: str = "config") -> list[dict]:
    """Resolved parameters of ``method``: one dict (every sensor's) or one a sensor."""
    if method not in METHODS_3D:
        raise InputError(
            ParamName("method"),
            f"3-D grids build {', '.join(METHODS_3D)}; {method} updates do not commute with the voxel "
            "update OctoMap makes (build its 2-D map without 3-D)",
            params=("method",),
        )
    spec = METHODS_3D[method]
    given_list = [given] if isinstance(given, dict) else list(given)
    return [resolve_params(spec, g, where) for g in given_list]


def scan_table(method: str, params: list[dict]) -> np.ndarray:
    """Per sensor (n, 4) float64: bayes (logit p_hit, logit p_miss, clamp low, clamp high), as
    :func:`~certgrid.fusion.bayes.scan_log_odds`; dempster, fuzzy (log(1 - k_O), log(1 - k_E), 0, 0)
    as :func:`~certgrid.fusion.evidence.weighted_log1m` computes them."""
    rows = []
    for p in params:
        if method == "bayes":
            rows.append(scan_log_odds(p["p_hit"], p["p_miss"], p["clamp_min"], p["clamp_max"]))
        else:
            terms = np.log1p(np.negative(np.array([p["k_o"], p["k_e"]], np.float64)))
            rows.append((float(terms[0]), float(terms[1]), 0.0, 0.0))
    return np.array(rows, np.float64).reshape(-1, 4)


# -- traversal ---------------------------------------------------------------------------------
def voxel_walk(origin: np.ndarray, end: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every voxel each segment passes, in order from the origin's voxel to the end's.

    An exact 3-D traversal (Amanatides and Woo's, 1987, vectorised): in lattice units
    ``u = p / resolution`` the segment crosses the plane ``x_a = c`` at
    ``t = (c - u0_a) / (u1_a - u0_a)``; its voxels are the origin's ``floor(u0)`` and one axis step
    at each crossing in the order of ``t``, a tie stepping the higher axis first (z, y, x, as
    OctoMap's ``computeRayKeys``).  A segment makes ``|floor(u1) - floor(u0)|_1`` steps and ends
    in the voxel of its end point.

    Returns
    -------
    ray : int64 (m,)
        The segment of each visit.
    index : int64 (m, 3)
        The voxel (i, j, k) of each visit.
    last : bool (m,)
        Whether the visit is its segment's end voxel.
    """
    u0 = np.asarray(origin, np.float64) / resolution
    u1 = np.asarray(end, np.float64) / resolution
    k0 = np.floor(u0).astype(np.int64)
    k1 = np.floor(u1).astype(np.int64)
    d = u1 - u0
    step = np.sign(k1 - k0)
    n = np.abs(k1 - k0)  # (r, 3) crossings per axis
    r = len(u0)
    steps = n.sum(axis=1)
    counts = n.ravel()
    group = np.repeat(np.arange(3 * r, dtype=np.int64), counts)
    ray_c, axis_c = group // 3, group % 3
    first = np.cumsum(counts) - counts
    m = np.arange(len(group), dtype=np.int64) - first[group] + 1
    s = step.ravel()[group]
    plane = (k0.ravel()[group] + np.where(s > 0, m, 1 - m)).astype(np.float64)
    t = (plane - u0.ravel()[group]) / d.ravel()[group]
    order = np.lexsort((-axis_c, t, ray_c))  # by ray, then t, then z before y before x
    ray_c, axis_c, s = ray_c[order], axis_c[order], s[order]
    visits = steps + 1
    delta = np.zeros((int(visits.sum()), 3), np.int64)
    starts = np.cumsum(visits) - visits
    previous = np.vstack([np.zeros((1, 3), np.int64), k1[:-1]]) if r else k1
    delta[starts] = k0 - previous  # the cumulative sum restarts at each segment's origin voxel
    delta[np.arange(len(order), dtype=np.int64) + ray_c + 1, axis_c] = s
    index = np.cumsum(delta, axis=0)
    ray = np.repeat(np.arange(r, dtype=np.int64), visits)
    last = np.zeros(len(ray), bool)
    last[starts + steps] = True
    return ray, index, last


# -- the store ---------------------------------------------------------------------------------
def block_keys(index: np.ndarray) -> np.ndarray:
    """Packed int64 keys of the blocks holding voxels ``index`` (m, 3): 18 bits an axis."""
    b = (index + LIMIT) >> 3
    return (b[:, 2] << 36) | (b[:, 1] << 18) | b[:, 0]


def too_many_voxels(max_cells: int, resolution: float) -> InputError:
    return InputError(
        ParamName("max_cells"),
        f"the voxel grid would allocate over max_cells {max_cells:,} voxels at resolution {resolution:g} m; "
        "give a coarser resolution, a shorter max_range or a larger max_cells",
        params=("max_cells", "resolution", "max_range"),
    )


class NumpyStore:
    """Blocks of voxels in numpy: sorted block keys, each block's slot, per-voxel values and stamps.

    ``values`` (capacity, layers) float64 (the first ``allocated`` rows in use, the rest at the
    initial value); ``stamp`` (capacity,) uint32 the once-per-scan marks:
    0 for a voxel never updated, else the hit (odd) or free (even) mark of the last scan that
    touched it, so ``stamp != 0`` is the observed mask.
    """

    def __init__(self, layers: int, initial: float, max_cells: int, resolution: float):
        self.layers, self.initial, self.max_cells, self.resolution = layers, initial, max_cells, resolution
        self.keys = np.empty(0, np.int64)  # sorted
        self.slots = np.empty(0, np.int64)
        self.block_of_slot = np.empty(0, np.int64)
        self.values = np.empty((0, layers), np.float64)
        self.stamp = np.empty(0, np.uint32)
        self.scans = 0

    @property
    def allocated(self) -> int:
        return len(self.block_of_slot) * BLOCK_VOXELS

    def locate(self, index: np.ndarray) -> np.ndarray:
        """Flat voxel numbers of ``index`` (m, 3), allocating the blocks not held yet."""
        keys = block_keys(index)
        unique, inverse = np.unique(keys, return_inverse=True)
        pos = np.searchsorted(self.keys, unique)
        known = pos < len(self.keys)
        known[known] = self.keys[pos[known]] == unique[known]
        new = unique[~known]
        if len(new):
            self._allocate(new)
            pos = np.searchsorted(self.keys, unique)
        local = index & (BLOCK - 1)
        offset = (local[:, 2] * BLOCK + local[:, 1]) * BLOCK + local[:, 0]
        return self.slots[pos][inverse.ravel()] * BLOCK_VOXELS + offset

    def _allocate(self, new: np.ndarray) -> None:
        if self.allocated + len(new) * BLOCK_VOXELS > self.max_cells:
            raise too_many_voxels(self.max_cells, self.resolution)
        first = len(self.block_of_slot)
        self.block_of_slot = np.concatenate([self.block_of_slot, new])
        keys = np.concatenate([self.keys, new])
        slots = np.concatenate([self.slots, np.arange(first, first + len(new), dtype=np.int64)])
        order = np.argsort(keys, kind="stable")
        self.keys, self.slots = keys[order], slots[order]
        need = self.allocated
        if need > len(self.stamp):  # capacity doubled: no copy of the whole store a scan
            size = max(need, 2 * len(self.stamp))
            values = np.full((size, self.layers), self.initial, np.float64)
            values[: len(self.values)] = self.values
            stamp = np.zeros(size, np.uint32)
            stamp[: len(self.stamp)] = self.stamp
            self.values, self.stamp = values, stamp

    def observed(self) -> tuple[np.ndarray, np.ndarray]:
        """(index (m, 3) int64, values (m, layers)) of the voxels some scan updated."""
        v = np.flatnonzero(self.stamp[: self.allocated])
        block = self.block_of_slot[v // BLOCK_VOXELS]
        b = np.stack([block & 0x3FFFF, (block >> 18) & 0x3FFFF, block >> 36], axis=1)
        off = v % BLOCK_VOXELS
        local = np.stack([off % BLOCK, (off // BLOCK) % BLOCK, off // (BLOCK * BLOCK)], axis=1)
        return (b << 3) + local - LIMIT, self.values[v]


def _apply(store: NumpyStore, method: str, cells: np.ndarray, row: np.ndarray, hit: bool) -> None:
    """One scan's update of its (distinct) ``cells``: bayes's clamped log-odds, else a term added."""
    if method == "bayes":
        x = store.values[cells, 0]
        x += row[0] if hit else row[1]
        store.values[cells, 0] = np.clip(x, row[2], row[3], out=x)
    else:
        store.values[cells, 0 if hit else 1] += row[0] if hit else row[1]


def _numpy_scan(store: NumpyStore, method: str, rays: Rays3D, row: np.ndarray) -> tuple[int, int]:
    """One scan into the numpy store: hits marked and updated first, then the passed voxels not
    marked in this scan, walked in pieces of at most WALK_VISITS; (hit voxels, free voxels)."""
    store.scans += 1
    if store.scans >= 0x7FFFFFFF:
        raise InputError("rays", "more than 2,147,483,646 scans in one voxel grid")
    h_mark, f_mark = np.uint32(2 * store.scans - 1), np.uint32(2 * store.scans)
    origin, end = rays.origin, rays.end
    end_voxel = np.floor(end / store.resolution)
    k1 = end_voxel[np.flatnonzero(rays.hit)].astype(np.int64)
    hit_cells = np.unique(store.locate(k1)) if len(k1) else np.empty(0, np.int64)
    store.stamp[hit_cells] = h_mark
    _apply(store, method, hit_cells, row, True)
    n_free = 0
    visits = np.abs(end_voxel - np.floor(origin / store.resolution)).sum(axis=1) + 1
    for a, b in pieces(visits, WALK_VISITS):
        ray, index, last = voxel_walk(origin[a:b], end[a:b], store.resolution)
        keep = ~(last & rays.hit[a:b][ray])
        cells = store.locate(index[keep])
        mark = store.stamp[cells]
        cells = np.unique(cells[(mark != h_mark) & (mark != f_mark)])
        store.stamp[cells] = f_mark
        _apply(store, method, cells, row, False)
        n_free += len(cells)
    return len(hit_cells), n_free


def pieces(sizes: np.ndarray, limit: int) -> list[tuple[int, int]]:
    """Consecutive ranges ``[a, b)`` of items whose ``sizes`` sum to at most ``limit`` (an item
    larger than it alone)."""
    total = np.cumsum(sizes)
    out, a = [], 0
    while a < len(sizes):
        before = float(total[a - 1]) if a else 0.0
        b = max(int(np.searchsorted(total, before + limit, side="right")), a + 1)
        out.append((a, b))
        a = b
    return out


def _check(rays: Rays3D, resolution: float) -> None:
    for name in ("origin", "end"):
        a = getattr(rays, name)
        if a.ndim != 2 or a.shape[1] != 3 or len(a) != len(rays):
            raise ValueError(f"Rays3D.{name} must be (n, 3)")
        if not np.isfinite(a).all():
            raise InputError("rays", f"a ray's {name} is not a finite number")
        if len(a) and np.abs(a).max() / resolution >= LIMIT - 1:
            raise InputError(
                ParamName("resolution"),
                f"a ray reaches {np.abs(a).max():.6g} m from the map frame's origin, beyond the voxel grid's "
                f"{LIMIT:,} voxels an axis at resolution {resolution:g} m",
                params=("resolution",),
            )
    if len(rays) > 1 and (np.diff(rays.scan) < 0).any():
        raise ValueError("Rays3D.scan must be nondecreasing")


def whole_scans(rays: Iterable[Rays3D]) -> Iterator[Rays3D]:
    """The chunks of ``rays`` with each scan whole: a chunk's last scan held back and joined to
    the next chunk's start when that continues it."""
    held: Rays3D | None = None
    fields = ("time", "sensor", "scan", "origin", "end", "hit")
    for chunk in rays:
        if not len(chunk):
            continue
        if held is not None:
            chunk = Rays3D(*(np.concatenate([getattr(held, f), getattr(chunk, f)]) for f in fields))
        last = chunk.scan[-1]
        cut = int(np.searchsorted(chunk.scan, last, side="left"))
        if cut:
            yield chunk.take(slice(0, cut))
        held = chunk.take(slice(cut, None))
    if held is not None and len(held):
        yield held


class CompiledStore:
    """The compiled kernel's store (its memory held in C), with :class:`NumpyStore`'s interface."""

    def __init__(self, layers: int, initial: float, max_cells: int, resolution: float):
        self.layers, self.max_cells, self.resolution = layers, max_cells, resolution
        self.handle = _voxelkernel.new(layers, float(initial))

    @property
    def allocated(self) -> int:
        return _voxelkernel.allocated(self.handle)

    def integrate(self, method: str, rays: Rays3D, sensor: np.ndarray, table: np.ndarray) -> tuple[int, int]:
        """The chunk's scans (whole) walked and updated in C: (hit voxels, free voxels)."""
        scan = np.ascontiguousarray(rays.scan, np.int64)
        sensor = np.ascontiguousarray(sensor, np.int32)
        result = _voxelkernel.integrate(
            self.handle,
            0 if method == "bayes" else 1,
            len(rays),
            np.ascontiguousarray(rays.origin, np.float64),
            np.ascontiguousarray(rays.end, np.float64),
            np.ascontiguousarray(rays.hit, np.uint8),
            scan,
            sensor,
            np.ascontiguousarray(table, np.float64),
            float(self.resolution),
            int(min(self.max_cells, 1 << 62)),
        )
        if result is None:
            raise too_many_voxels(self.max_cells, self.resolution)
        return result

    def observed(self) -> tuple[np.ndarray, np.ndarray]:
        """In C order of (k, j, i) already."""
        index, values = _voxelkernel.export(self.handle)
        return np.frombuffer(index, np.int32).reshape(-1, 3), np.frombuffer(values, np.float64).reshape(-1, self.layers)


def integrate_rays(
    rays: Iterable[Rays3D],
    method: str = "bayes",
    params: dict | Sequence[dict] | None = None,
    resolution: float = 0.1,
    max_cells: int = MAX_CELLS,
) -> VoxelMap:
    """The voxel grid of placed rays (see the module docstring).

    Parameters
    ----------
    rays : iterable of Rays3D
        Placed rays in time order, ``scan`` nondecreasing across chunks (a scan may span chunks).
    method : str
        ``bayes``, ``dempster`` or ``fuzzy``.
    params : dict or sequence of dict, optional
        The calculus's parameters given (defaults for the rest): one dict for every sensor, or one
        a sensor (``Rays3D.sensor`` indexes them).  A scan takes its first ray's sensor's terms.
    resolution : float
        Voxel edge (m).
    max_cells : int
        Most voxels the store may allocate (whole blocks of BLOCK**3).

    Returns
    -------
    VoxelMap
        The observed voxels in C order of (k, j, i); ``info`` holds counts, timings, ``allocated``
        and ``kernel``.

    Raises
    ------
    InputError
        Over ``max_cells``, a method that builds no voxel grid, a ray beyond the lattice.
    """
    if not (resolution > 0 and np.isfinite(resolution)):
        raise InputError(ParamName("resolution"), f"must be a positive number, not {resolution!r}")
    given = {} if params is None else params
    resolved = method_params(method, given)
    table = scan_table(method, resolved)
    initial = prior_log_odds(resolved[0]["prior"]) if method == "bayes" else 0.0
    use_c = compiled()
    store = (CompiledStore if use_c else NumpyStore)(LAYERS[method], initial, int(max_cells), float(resolution))
    counts = {"rays": 0, "hits": 0, "scans": 0, "hit_voxels": 0, "free_voxels": 0}
    t0 = _time.perf_counter()
    for chunk in whole_scans(rays):
        _check(chunk, resolution)
        sensor = np.zeros(len(chunk), np.int32) if len(table) == 1 else np.asarray(chunk.sensor, np.int32)
        if len(sensor) and (sensor.min() < 0 or sensor.max() >= len(table)):
            raise ValueError("Rays3D.sensor indexes no given parameters")
        counts["rays"] += len(chunk)
        counts["hits"] += int(np.count_nonzero(chunk.hit))
        bounds = np.flatnonzero(np.diff(chunk.scan)) + 1
        starts = np.r_[0, bounds].astype(np.int64)
        counts["scans"] += len(starts)
        if use_c:
            h, f = store.integrate(method, chunk, sensor, table)
        else:
            h = f = 0
            for a, b in zip(starts.tolist(), np.r_[bounds, len(chunk)].astype(int).tolist()):
                hh, ff = _numpy_scan(store, method, chunk.take(slice(a, b)), table[int(sensor[a])])
                h, f = h + hh, f + ff
        counts["hit_voxels"] += h
        counts["free_voxels"] += f
    t1 = _time.perf_counter()
    index, values = store.observed()
    allocated = store.allocated
    del store  # its memory back before the map's arrays are made
    vmap = voxel_map(method, resolved[0], float(resolution), index, values, ordered=use_c)
    vmap.allocated = allocated
    vmap.info.update(
        {
            "method": method,
            "resolution": float(resolution),
            "counts": {**counts, "voxels": len(vmap.index), "allocated": vmap.allocated},
            "allocated": vmap.allocated,
            "kernel": "compiled" if use_c else "numpy",
            "timings": {"integrate_s": t1 - t0, "finish_s": _time.perf_counter() - t1},
        }
    )
    return vmap


def packed_keys(index: np.ndarray) -> np.ndarray:
    """int64 keys of voxels ``index`` (m, 3) whose order is C order of (k, j, i): 21 bits an axis."""
    u = index.astype(np.int64) + LIMIT
    return (u[:, 2] << 42) | (u[:, 1] << 21) | u[:, 0]


def voxel_map(
    method: str, p: dict, resolution: float, index: np.ndarray, values: np.ndarray, ordered: bool = False
) -> VoxelMap:
    """The finished map of the observed voxels ``index`` with their store ``values`` (``ordered``:
    already in C order of (k, j, i), else sorted so), occupancy and the calculus's layers as its
    2-D map has them."""
    if not ordered:
        order = np.argsort(packed_keys(index), kind="stable")
        index, values = index[order], values[order]
    index = np.ascontiguousarray(index, np.int32)
    if method == "bayes":
        L = np.ascontiguousarray(values[:, 0])
        occupancy = np.empty(len(L), np.float32)
        for a in range(0, len(L), FINISH_BLOCK):  # logistic's temporaries a block at a time
            occupancy[a : a + FINISH_BLOCK] = logistic(L[a : a + FINISH_BLOCK])
        return VoxelMap(resolution, method, index, occupancy, {"log_odds": L})
    hit, free = values[:, 0].copy(), values[:, 1].copy()
    if method == "dempster":  # log Q(O) = the free terms, log Q(E) = the hit terms, log Q(O,E) both
        m_o, m_e, m_u = masses(free, hit, free + hit)
        layers = {"m_occupied": m_o, "m_empty": m_e, "m_unknown": m_u, "belief": m_o, "plausibility": m_o + m_u}
        return VoxelMap(resolution, method, index, (m_o + 0.5 * m_u).astype(np.float32), layers)
    mu_o, mu_e = 0.0 - np.expm1(hit), 0.0 - np.expm1(free)
    safe = safe_set(mu_o, mu_e, p["safe_set"])
    layers = {"mu_occupied": mu_o, "mu_empty": mu_e, "safe": safe}
    return VoxelMap(resolution, method, index, (1.0 - safe).astype(np.float32), layers)

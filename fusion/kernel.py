"""Which laser kernel runs: the compiled one (``certgrid.fusion._raykernel``) or numpy's.

The compiled kernel is optional at install (docs/install.md): built where a C compiler exists,
absent where none did.  It walks the same cells as :func:`~certgrid.fusion.geometry.ray_cells`
(the same float64 operations in the same order), keeps each cell once per scan as
:meth:`~certgrid.fusion.calculus.Calculus.once_per_scan` does (in the same order) and, for
bayes, applies the clamped log-odds update in the same pass: the maps are bit-identical.

The numpy path runs when the compiled kernel is not importable, when the environment variable
``CERTGRID_NUMPY`` is ``1``, or inside :func:`numpy_only` (tests run both ways in one process).
"""

from __future__ import annotations

import functools
import math
import sys
import threading

import numpy as np

from certgrid.readers.compiled import ENV, enabled, numpy_only  # noqa: F401 - the switch, here as before

try:
    from . import _raykernel
except ImportError:  # no compiler at install: the numpy path
    _raykernel = None

__all__ = [
    "name",
    "enabled",
    "compiled",
    "available",
    "numpy_only",
    "Stamps",
    "walk",
    "ends",
    "scans",
    "bayes_scans",
    "sum_scans",
    "wrap_angle",
    "range_flags",
    "sensor_origins",
    "headings",
    "cone_rows",
    "cone_needs",
    "cone_log_odds",
    "cone_sums",
    "negative_zero",
]


def available() -> bool:
    """Whether the compiled kernel was built and imports."""
    return _raykernel is not None


def compiled() -> bool:
    """Whether the compiled kernel runs now (available, not turned off)."""
    return _raykernel is not None and enabled()


def name() -> str:
    """``"compiled"`` or ``"numpy"``: the kernel that runs now (the report's ``kernel``)."""
    return "compiled" if compiled() else "numpy"


def _grid(frame_or_grid, frame=None) -> tuple:
    """The kernel's grid tuple: (origin_x, origin_y, resolution, W, H, row stride, margin)."""
    g = frame_or_grid
    if frame is None:
        return (g.origin_x, g.origin_y, g.resolution, g.width, g.height, g.width, 0)
    return (g.origin_x, g.origin_y, g.resolution, g.width, g.height, frame.shape[1], frame.pad)


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def walk(grid, x0, y0, x1, y1, frame=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~certgrid.fusion.geometry.ray_cells`, compiled: ``(ray, cell, last)``."""
    x0, y0, x1, y1 = (_f64(a) for a in (x0, y0, x1, y1))
    ray, cell, last = _raykernel.walk(len(x0), x0, y0, x1, y1, _grid(grid, frame))
    return np.frombuffer(ray, np.int64), np.frombuffer(cell, np.int64), np.frombuffer(last, np.bool_)


_same_trig: bool | None = None  # whether the C library's cos and sin are numpy's (checked once)


def same_trig() -> bool:
    """Whether the compiled kernel's cos and sin (the C library's) give numpy's float64 values: checked
    once a process on 65,536 angles over [-7, 7] and a few far ones (numpy may have its own loops)."""
    global _same_trig
    if _same_trig is None:
        yaw = np.r_[np.linspace(-7.0, 7.0, 65536), 1e3, -1e5, 1e-300, 0.0, np.pi / 2, np.pi]
        zero, one = np.zeros_like(yaw), np.ones_like(yaw)
        ex, ey = _ends(zero, zero, one, yaw)  # 0 + 1 cos(yaw): the cosine itself, to the last bit
        _same_trig = bool(np.array_equal(ex, np.cos(yaw)) and np.array_equal(ey, np.sin(yaw)))
    return _same_trig


def _ends(x, y, r, yaw) -> tuple[np.ndarray, np.ndarray]:
    x, y, r, yaw = (_f64(a) for a in (x, y, r, yaw))
    ex, ey = np.empty_like(x), np.empty_like(x)
    _raykernel.ends(len(x), x, y, r, yaw, ex, ey)
    return ex, ey


def ends(x, y, r, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Each beam's end point ``(x + r cos(yaw), y + r sin(yaw))``: compiled where the C library's
    cos and sin are numpy's (:func:`same_trig`), else numpy's; the same floats either way."""
    if compiled() and same_trig():
        return _ends(x, y, r, yaw)
    return x + r * np.cos(yaw), y + r * np.sin(yaw)


def wrap_angle(a) -> np.ndarray:
    """:func:`certgrid.readers.base.wrap_angle` (``(a + pi) % (2 pi) - pi``, float64): compiled where the kernel
    runs (numpy's remainder, operation by operation: the same floats), else numpy's."""
    if not compiled():
        return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
    a = _f64(a)
    out = np.empty_like(a)
    _raykernel.wrap(a.size, a, out, np.pi, 2 * np.pi)
    return out


def range_flags(r, inside, sensor, rmin, rmax, clear) -> tuple | None:
    """A chunk's range checks in one compiled pass (``pipeline._checked``'s booleans): ``(rmax, beyond, keep,
    of_sensor, below, n_beyond, dropped)``, ``rmax`` each reading's max range (float32), ``beyond`` its
    no-returns, ``keep`` the readings kept, ``of_sensor`` each sensor's readings and the numbers below min range,
    beyond max range and of no-returns dropped.  ``rmin``, ``rmax`` (float32) and ``clear`` (bool): tables by
    sensor.  None where the kernel does not run, ``r`` is not float32 or a sensor index lies outside the tables."""
    if not compiled() or np.asarray(r).dtype != np.float32:
        return None
    n = len(r)
    out = (np.empty(n, np.float32), np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(len(rmin), np.int64))
    args = (np.ascontiguousarray(r), np.ascontiguousarray(inside, np.bool_), np.ascontiguousarray(sensor, np.int32))
    tables = (_f32(rmin), _f32(rmax), np.ascontiguousarray(clear, np.bool_))
    counted = _raykernel.range_flags(*args, *tables, *out)
    return None if counted is None else (*out, *counted)


def sensor_origins(rx, ry, ryaw, sensor, mx, my) -> tuple[np.ndarray, np.ndarray] | None:
    """Each reading's sensor origin ``(rx + c mx - s my, ry + s mx + c my)`` (``c``, ``s``: cos and sin of the
    robot's ``ryaw``; ``mx``, ``my``: float64 tables of the sensors' mounts, ``sensor`` int32 indices into them),
    compiled, to the floats ``pipeline._place`` computes: where the kernel runs and the C library's cos and sin
    are numpy's (:func:`same_trig`); else (or for a yaw that is not finite) None."""
    if not (compiled() and same_trig()):
        return None
    rx, ry, ryaw, mx, my = (_f64(a) for a in (rx, ry, ryaw, mx, my))
    sensor = np.ascontiguousarray(sensor, np.int32)
    sx, sy = np.empty_like(rx), np.empty_like(rx)
    return (sx, sy) if _raykernel.origins(len(rx), rx, ry, ryaw, sensor, mx, my, sx, sy) else None


def headings(idx, ryaw, sensor, myaw, bearing) -> np.ndarray:
    """The beams' headings ``wrap_angle(ryaw[idx] + myaw[sensor[idx]] + bearing[idx])`` in one compiled pass
    (``myaw`` a float64 table of the mounts' yaws, ``bearing`` float32): the floats of those numpy operations."""
    idx = np.ascontiguousarray(idx, np.int64)
    out = np.empty(len(idx), np.float64)
    sensor, bearing = np.ascontiguousarray(sensor, np.int32), np.ascontiguousarray(bearing, np.float32)
    _raykernel.headings(idx, _f64(ryaw), sensor, _f64(myaw), bearing, out, np.pi, 2 * np.pi)
    return out


class Stamps:
    """Scratch marks for the once-per-scan rule: one byte a frame cell (not map state).

    The kernel marks a scan's cells with the scan's own mark, kept in the byte after the frame's;
    it clears the marks once every 255 scans, so no pass clears them between scans.
    """

    def __init__(self, size: int):
        self.array = np.zeros(size + 1, np.uint8)


def _scan_args(frame, stamps: Stamps, x0, y0, x1, y1, occupied, starts) -> tuple:
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    n_scans = len(starts) - 1
    x0, y0, x1, y1 = (_f64(a) for a in (x0, y0, x1, y1))
    occ = np.ascontiguousarray(occupied, dtype=np.uint8)
    return (len(x0), n_scans, x0, y0, x1, y1, occ, starts, _grid(frame.grid, frame), stamps.array)


def scans(frame, stamps: Stamps, x0, y0, x1, y1, occupied, starts) -> tuple[np.ndarray, ...]:
    """Each scan's hit and free cells (padded frame indices), as ``once_per_scan`` gives them.

    ``starts`` (n_scans + 1) are the scans' first beams and the number of beams.  Returns
    ``(hit, hit_starts, free, free_starts)``: scan s's cells are ``hit[hit_starts[s]:hit_starts[s + 1]]``
    and ``free[free_starts[s]:free_starts[s + 1]]``.
    """
    hit, hoff, free, foff = _raykernel.scans(*_scan_args(frame, stamps, x0, y0, x1, y1, occupied, starts))
    return tuple(np.frombuffer(a, np.int64) for a in (hit, hoff, free, foff))


def bayes_scans(
    frame,
    stamps: Stamps,
    acc: np.ndarray,
    x0,
    y0,
    x1,
    y1,
    occupied,
    starts,
    hit_value,
    miss_value,
    lo,
    hi,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> int:
    """Each scan's update of the log-odds ``acc`` (float64, in place): its hit cells
    ``clip(acc + hit_value, lo, hi)``, its free cells ``clip(acc + miss_value, lo, hi)``, with
    the scan's values (arrays, one a scan); the number of cells updated.  With ``bounds`` (a part
    of a log: its clamp bounds ``(low, high)``), ``acc`` gets the values unclamped and each bound
    ``clip(bound + value, lo, hi)``, in the same pass."""
    arrays = (acc,) if bounds is None else (acc, *bounds)
    if any(a.dtype != np.float64 or not a.flags.c_contiguous or a.size != frame.size for a in arrays):
        raise ValueError("acc (and bounds) must be the frame's contiguous float64 accumulators")
    values = tuple(_f64(v) for v in (hit_value, miss_value, lo, hi))
    extra = () if bounds is None else tuple(bounds)
    return _raykernel.bayes(*_scan_args(frame, stamps, x0, y0, x1, y1, occupied, starts), acc, *values, *extra)


def sum_scans(
    frame,
    stamps: Stamps,
    free_sum: np.ndarray,
    hit_sums: tuple,
    x0,
    y0,
    x1,
    y1,
    occupied,
    starts,
    free_value,
    hit_value,
) -> tuple[np.ndarray, np.ndarray]:
    """Each scan's terms added to sums (float64, in place; dempster's and fuzzy's log sums): its free
    cells ``free_value`` into ``free_sum``, its hit cells ``hit_value`` into each of ``hit_sums`` (one
    or two), scan by scan (the values arrays, one a scan; a value of 0 adds nothing), the cells as
    :func:`scans` gives them.  Returns each scan's numbers of hit and of free cells."""
    arrays = (free_sum, *hit_sums)
    if not 1 <= len(hit_sums) <= 2 or any(
        a.dtype != np.float64 or not a.flags.c_contiguous or a.size != frame.size for a in arrays
    ):
        raise ValueError("the sums must be one or two hit sums and the frame's contiguous float64 arrays")
    args = _scan_args(frame, stamps, x0, y0, x1, y1, occupied, starts)
    n_hit, n_free = np.zeros(args[1], np.int64), np.zeros(args[1], np.int64)
    _raykernel.sums(*args, free_sum, _f64(free_value), hit_sums[0], _f64(hit_value), n_hit, n_free, *hit_sums[1:])
    return n_hit, n_free


def _row_scratch(n: int) -> np.ndarray:
    """:func:`cone_rows`'s scratch (40 bytes a reading), the thread's own, kept between calls (not map state)."""
    need = (40 * n + 7) // 8
    buf = getattr(_scratch, "rows", None)
    if buf is None or len(buf) < need:
        buf = _scratch.rows = np.empty(max(need, 1 << 14), np.int64)
    return buf


def _row_block(n: int) -> np.ndarray:
    """The bytes of :func:`cone_rows`'s arrays (36 a reading): the thread's last block again where nothing refers
    to it any more (no array of an earlier call is alive: its pages are not faulted in afresh), else a new one."""
    last = getattr(_scratch, "block", None)
    # references to an unused block: the thread's attribute, ``last`` and getrefcount's argument
    if last is not None and len(last) >= 36 * n and sys.getrefcount(last) <= 3:
        return last
    block = _scratch.block = np.empty(max(36 * n, 1 << 16), np.uint8)
    return block


def cone_rows(frame, sx, sy, yaw, reach, cos, sin) -> tuple | None:
    """:func:`geometry._class_rows <certgrid.fusion.geometry._class_rows>` in C, to the same values (the same
    float64 operations in the same order; the same two stable sorts' order): the readings of
    :func:`~certgrid.fusion.geometry.cone_classes` in block order.  ``cos``, ``sin``: the 64 heading classes'
    (:func:`~certgrid.fusion.geometry.class_cos_sin`).  None where a value lies outside what C covers (not
    finite, a negative reach, a cell index past 2^52): numpy's path then."""
    if len(cos) != 64:
        return None
    g = frame.grid
    sx, sy, yaw, reach = (_f64(a) for a in (sx, sy, yaw, reach))
    n = len(sx)
    block = _row_block(n)
    order, base, cells = (
        block[k * 8 * n : (k + 1) * 8 * n].view(t) for k, t in enumerate((np.int64, np.int64, np.float64))
    )
    px, py, within = (block[(24 + 4 * k) * n : (28 + 4 * k) * n].view(np.float32) for k in range(3))
    counts = np.empty(64, np.int64)
    grid = (g.origin_x, g.origin_y, g.resolution, frame.shape[1], frame.pad, math.pi, 2 * math.pi / 64)
    out = (order, base, px, py, within, cells, counts, _row_scratch(n))
    if not _raykernel.cone_rows(n, sx, sy, yaw, reach, grid, _f64(cos), _f64(sin), *out):
        return None
    keys = np.flatnonzero(counts)
    ends = np.cumsum(counts)[keys]
    starts = ends - counts[keys]
    return order, base, px, py, within, cells, keys.tolist(), starts.tolist(), ends.tolist()


def cone_needs(cells: np.ndarray, starts: list, ends: list, leasts: list) -> np.ndarray:
    """Each row's template cells needed (int64), class by class (rows ``starts[c]:ends[c]``, consecutive, of the
    float64 reaches ``cells``, no NaN; ``leasts[c]`` its template's sorted least distances): what
    :func:`~certgrid.fusion.geometry.cone_classes` computes, ``maximum.accumulate(searchsorted(least, cells,
    "right"))``, by one merge a class in C (comparisons only: the same integers)."""
    cells = _f64(cells)
    need = np.empty(len(cells), np.int64)
    bounds = np.array([*starts[:1], *ends] if starts else [0], np.int64)
    _raykernel.cone_needs(cells, bounds, tuple(_f64(v) for v in leasts), need)
    return need


#: Pairs a fused cone call works on at a time (:func:`cone_log_odds`, :func:`cone_sums`): its float32
#: tiles (32 kB each) stay in the second-level cache between numpy's loops and C's.
TILE_PAIRS = 8192

#: Whether the fused cone path may take its AVX-512 loops where the CPU has them (False: its portable loops
#: only, which give the same floats; tests run both).
SIMD = True

_BAYES, _DEMPSTER, _FUZZY = 0, 1, 2
#: How C gets a class's angles (``ConeClass.arctan``): numpy's ``arctan2`` called on each tile,
#: ``cone_arctan_f32``'s operations in C (its limit and coefficients), or the function called on each tile.
_ARCTAN = {"numpy": 0, "lobe": 1, "general": 2}


_scratch = threading.local()  # each thread's tiles, kept between calls (scratch, not map state)


def _tiles() -> tuple:
    """A fused call's tiles: dx, dy, theta, tanh's argument (float32) and evidence's logs (float64, 3 a pair
    and 16 to spare for each of its three lists); the thread's own, allocated once for :data:`TILE_PAIRS`."""
    t = TILE_PAIRS
    tiles = getattr(_scratch, "tiles", None)
    if tiles is None or len(tiles[0]) != t:
        tiles = _scratch.tiles = (*(np.empty(t, np.float32) for _ in range(4)), np.empty(3 * t + 48, np.float64))
    return tiles


def _cone_rows(cls, R, value, weight) -> tuple:
    f32 = np.float32
    w = None if weight is None else np.ascontiguousarray(weight, np.float64)
    cols = (cls.px, cls.py, cls.within)
    return (
        *(np.ascontiguousarray(a, f32) for a in cols),
        np.ascontiguousarray(cls.base, np.int64),
        np.ascontiguousarray(R, f32),
        np.ascontiguousarray(value, f32),
        w,
    )


#: How far past the half angle (rad) a pair must lie for the compiled cone path to skip it (its lobe factor
#: is 0: no log-odds, no evidence): far above float32's rounding of the angle (1e-7 rad).
LOBE_MARGIN = 1e-3


def _lobe_tan(theta0: float) -> float:
    """tan(theta0 + LOBE_MARGIN), the C filter's bound on |v| / u; 0 (no filter) for lobes near 90 degrees."""
    edge = theta0 + LOBE_MARGIN
    return math.tan(edge) if edge < 1.5 else 0.0


def _cone_call(kind, log, cls, R, value, weight, params, sums, minus_zero=True) -> tuple[int, int]:
    mode, fn = cls.arctan
    template = (
        np.ascontiguousarray(cls.ox, np.float32),
        np.ascontiguousarray(cls.oy, np.float32),
        np.ascontiguousarray(cls.offset, np.int64),
    )
    blocks = (np.ascontiguousarray(cls.need, np.int64), int(cls.block_pairs))
    rows = _cone_rows(cls, R, value, weight)
    return _raykernel.cones(
        kind,
        _ARCTAN[mode],
        fn,
        np.tanh,
        log,
        _tiles(),
        template,
        rows,
        blocks,
        params,
        tuple(sums),
        SIMD,
        minus_zero,
    )


def negative_zero(*arrays: np.ndarray) -> bool:
    """Whether any of the float64 arrays holds a -0.0 (for :func:`cone_log_odds`'s ``minus_zero``)."""
    return bool(_raykernel.negative_zero(*(np.ascontiguousarray(a, np.float64) for a in arrays)))


@functools.lru_cache(maxsize=256)
def _bayes_params(theta0: float, p_e: float, p_o: float, delta_r: float, rho_v: float, clip: bool) -> tuple:
    """:func:`cone_log_odds`'s float32 factor of ``occupied`` and its parameters to C (once a sensor profile)."""
    F32 = np.float32
    lo, hi = float(F32(1e-6)), float(F32(1 - 1e-6))  # models.P_EPS
    a, inv_dr, inv_t0 = (float(F32(v)) for v in ((p_e - 0.5) / 2, 1 / delta_r, 1 / theta0))
    return F32((p_o - 0.5) / 2), (
        a,
        inv_dr,
        inv_t0,
        float(F32(2 * rho_v)),
        lo,
        hi,
        1.0 if clip else 0.0,
        _lobe_tan(theta0),
    )


@functools.lru_cache(maxsize=256)
def _evidence_params(theta0: float, k_o: float, k_e: float, delta_r: float, rho_v: float) -> tuple:
    """:func:`cone_sums`'s float32 factor of ``occupied`` and its parameters to C (once a sensor profile)."""
    F32 = np.float32
    s, inv_dr, inv_t0 = (float(F32(v)) for v in (np.sqrt(k_e / 2), 1 / delta_r, 1 / theta0))
    return F32(k_o / 2), (s, inv_dr, inv_t0, float(F32(2 * rho_v)), _lobe_tan(theta0))


def cone_log_odds(
    acc: np.ndarray,
    cls,
    R,
    occupied,
    *,
    theta0,
    p_e,
    p_o,
    delta_r,
    rho_v,
    clip,
    weight=None,
    bounds=None,
    minus_zero=True,
) -> tuple[int, int]:
    """:meth:`Bayes.add_cone <certgrid.fusion.bayes.Bayes.add_cone>` of every block of a heading class (a
    :class:`~certgrid.fusion.geometry.ConeClass`) in one call, to the same floats.  C computes each pair's
    dx, dy, rho and band and leaves out the numpy loops for a pair beyond the band or surely outside the lobe
    (:data:`LOBE_MARGIN`): its log-odds is log(1) = 0 exactly.  The others go in tiles of :data:`TILE_PAIRS`
    to numpy's own ``arctan2`` (or C does :func:`~certgrid.fusion.geometry.cone_arctan_f32`'s operations,
    :data:`~certgrid.fusion.geometry.ARCTAN`), ``tanh`` and ``log`` (elementwise: an element's value does not
    depend on where it lies in its array); C computes the lobe's operations and adds the log-odds in the
    blocks' order.  ``R``, ``occupied`` and ``weight``: one a row of the class.  ``minus_zero`` False:
    ``acc`` and ``bounds`` hold no -0.0 (:func:`negative_zero`), so the +0.0 of a pair left out changes no
    sum and is not added.  Returns the number of nonzero log-odds and of pairs (``ConeClass.pairs``)."""
    factor, params = _bayes_params(float(theta0), float(p_e), float(p_o), float(delta_r), float(rho_v), bool(clip))
    bo = factor * np.asarray(occupied, np.float32)
    sums = (acc,) if bounds is None else (acc, *bounds)
    return _cone_call(_BAYES, np.log, cls, R, bo, weight, params, sums, minus_zero)


def cone_sums(
    calculus: str, sums: tuple, cls, R, occupied, *, theta0, k_o, k_e, delta_r, rho_v, weight=None
) -> tuple[int, int]:
    """The evidence pairs of every block of a heading class (:func:`~certgrid.fusion.models.evidence`) added to a
    calculus's log sums as ``Evidence._scatter`` and its ``accumulate`` add them, to the same floats, in
    one call (tiles as :func:`cone_log_odds`, the pairs left out giving no evidence; numpy's ``log1p``).
    ``calculus`` ``"dempster"``: ``sums`` (log Q(O), log Q(E), log Q(O,E) / Q(O)); ``"fuzzy"``:
    (log(1 - mu_E), log(1 - mu_O)).  Returns the number of pairs with evidence and of pairs."""
    factor, params = _evidence_params(float(theta0), float(k_o), float(k_e), float(delta_r), float(rho_v))
    fo = factor * np.asarray(occupied, np.float32)
    kind = {"dempster": _DEMPSTER, "fuzzy": _FUZZY}[calculus]
    return _cone_call(kind, np.log1p, cls, R, fo, weight, params, sums)

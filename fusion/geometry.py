"""Grid geometry and sensor footprints: which cells a reading touches.

A footprint is the set of cells whose centre lies inside a reading's lobe
(a cone for sonar and infrared) or on its ray (laser, stereo points),
with the polar coordinates (rho, theta) of each cell centre seen from the
sensor.  Sensor models are evaluated at those cell centres, as the papers do
("for each cell C_ij which lies within the main lobe of the reading",
[Ivanjko09] §3.1).

Speed (DESIGN.md §5): cones are cut from precomputed offset templates.
Readings are grouped by heading class and ordered by reach; a block of a
group's readings uses the leading cells of one list of cell offsets (sorted
by distance, cut at the block's farthest reach), so it is one broadcast
``(readings, offsets)`` array computation with no ragged indexing, and
cells outside the lobe simply get a zero update.  Accumulators carry a
margin (``Frame.pad``) as wide as the longest footprint, so no footprint
needs a bounds check; the margin is cut off when the map is finished.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

try:  # numpy's clip ufunc itself, without np.clip's wrappers (3 us a call)
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip

__all__ = [
    "Grid",
    "Frame",
    "ConeBlock",
    "cone_blocks",
    "ConeClass",
    "cone_classes",
    "cone_angle",
    "cone_arctan_spec",
    "ray_cells",
    "walk_counts",
    "walk_setup",
    "walk_places",
    "walk_slots",
    "Walks",
    "ray_lengths",
    "batches",
    "HEADING_CLASSES",
]

#: Heading classes of the cone templates (360 / 64 = 5.625 degrees each).
HEADING_CLASSES = 64
#: Footprint radii are rounded up to a multiple of this many cells.
RADIUS_STEP = 4
#: Broadcast blocks are cut to about this many (reading, cell) pairs.
BLOCK_PAIRS = 1 << 15
#: :func:`ray_cells` walks its segments in pieces of about this many (segment, cell) pairs.
WALK_PAIRS = 1 << 16
_HALF_DIAGONAL = math.sqrt(0.5)

#: atan(t) / t = P(t^2) on [0, 1], degree 7: float32 coefficients (a weighted least-squares fit, max
#: error 3.8e-8 rad; 1.4e-7 rad, about 2 ulp of pi/4, evaluated in float32 by :func:`arctan2_f32`).
ATAN_COEFFS = tuple(
    np.float32(c)
    for c in (
        0.9999993443489075,
        -0.33329859375953674,
        0.19946566224098206,
        -0.1390863060951233,
        0.0964219719171524,
        -0.055912308394908905,
        0.02186293713748455,
        -0.0040545593947172165,
    )
)

#: Which float32 arctangent the sonar footprints use: ``"auto"`` (numpy's ``np.arctan2`` where it is
#: a vectorised loop, else :func:`arctan2_f32`), ``"numpy"`` or ``"polynomial"``.
ARCTAN = "auto"


def numpy_arctan2_vectorised() -> bool:
    """Whether numpy's float32 ``arctan2`` runs as a vectorised loop here: numpy builds one (SVML's)
    only for Linux on x86-64 with AVX-512 (its dispatch target ``X86_V4``, ``AVX512_SKX`` before
    numpy 2.4); elsewhere it calls the C library's ``atan2f`` element by element (about 27 ns an
    element on an AVX2 machine, against 1 ns)."""
    import platform
    import sys

    if not sys.platform.startswith("linux") or platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy 1.x
        try:
            from numpy.core._multiarray_umath import __cpu_features__ as features
        except ImportError:
            return True  # unknown: numpy's own, as before
    return bool(features.get("X86_V4") or features.get("AVX512_SKX"))


def use_polynomial_arctan() -> bool:
    """Whether :func:`cone_blocks` computes its angles with :func:`arctan2_f32` (see :data:`ARCTAN`)."""
    if ARCTAN == "auto":
        return not _NUMPY_ARCTAN2_VECTORISED
    return ARCTAN == "polynomial"


def arctan2_f32(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """float32 arctangent of y / x in (-pi, pi], quadrant by quadrant as ``np.arctan2``, from +, -, *,
    / and comparisons only (so any implementation doing them in this order gets the same floats).

    With t = min(|x|, |y|) / max(|x|, |y|) in [0, 1], atan(t) = t P(t^2) (:data:`ATAN_COEFFS`,
    Horner's rule), then pi/2 - r where |y| > |x|, pi - r where x < 0, and y's sign.  Max error
    about 1.5e-7 rad against float64's arctan2.  About 25 array passes: several times numpy's
    vectorised ``arctan2`` where it has one, a third of its element-by-element one elsewhere.
    """
    x, y = np.broadcast_arrays(np.asarray(x, np.float32), np.asarray(y, np.float32))
    ax, ay = np.abs(x), np.abs(y)
    t = np.maximum(ax, ay)
    np.maximum(t, np.float32(1e-30), out=t)  # 0 / 0 at the origin: atan2(0, 0) = 0
    steep = ay > ax
    np.minimum(ax, ay, out=ax)
    t = np.divide(ax, t, out=t)
    s = np.multiply(t, t, out=ay)
    r = np.multiply(s, ATAN_COEFFS[-1], out=ax)
    for c in ATAN_COEFFS[-2:0:-1]:
        r += c
        r *= s
    r += ATAN_COEFFS[0]
    r *= t
    _reflect(r, steep, np.float32(np.pi / 2), t)  # pi/2 - r where |y| > |x|
    _reflect(r, np.less(x, 0, out=steep), np.float32(np.pi), t)  # pi - r where x < 0
    sign = np.bitwise_and(y.view(np.uint32), np.uint32(0x80000000), out=t.view(np.uint32))
    bits = r.view(np.uint32)
    np.bitwise_or(bits, sign, out=bits)  # y's sign (copysign, an array pass faster)
    return r


def _reflect(r: np.ndarray, where: np.ndarray, c: np.float32, scratch: np.ndarray) -> None:
    """r := c - r where ``where`` is set, in place, branch-free: r (+-1) + (c or 0), which rounds
    as c - r does (and leaves r >= 0 unchanged)."""
    np.multiply(where, np.float32(-2), out=scratch)
    scratch += np.float32(1)
    r *= scratch
    np.multiply(where, c, out=scratch)
    r += scratch


#: atan(q) / q = P(q^2) for |q| up to a limit: {limit: float32 coefficients} (weighted least-squares fits;
#: evaluated in float32 by :func:`cone_arctan_f32`, max error 6.2e-8 rad up to 0.36 with degree 3, 6.4e-8
#: rad up to 1/2 with degree 4: about 1 ulp).  The smallest limit that covers a lobe is used.
CONE_ATAN_COEFFS = {
    np.float32(0.36): tuple(
        np.float32(c) for c in (0.9999991655349731, -0.3332444131374359, 0.19745104014873505, -0.11511445790529251)
    ),
    np.float32(0.5): tuple(
        np.float32(c)
        for c in (
            0.999999463558197,
            -0.33329036831855774,
            0.1989930123090744,
            -0.13301150500774384,
            0.06646094471216202,
        )
    ),
}
#: The largest |dy / dx| :func:`cone_arctan_f32` resolves: angles beyond atan(1/2) (26.6 deg) come out as it.
CONE_ATAN_LIMIT = np.float32(0.5)


def cone_arctan_f32(y: np.ndarray, x: np.ndarray, limit: np.float32 = CONE_ATAN_LIMIT) -> np.ndarray:
    """float32 angle of (x, y) from the +x axis where it lies within atan(``limit``) of it (26.6 deg for
    1/2, 19.8 deg for 0.36); else any angle of that size or more with y's sign (a lobe cut off at a
    smaller half angle ignores it).

    q = y / max(x, |y|) is y / x near the axis and +-1 elsewhere (behind the sensor too); clipped to
    +-``limit``, atan(q) = q P(q^2) (:data:`CONE_ATAN_COEFFS` of that limit, Horner's rule).  Max error
    about 7e-8 rad within the limit; 13 to 15 array passes, from +, -, *, / and comparisons only.
    """
    coeffs = CONE_ATAN_COEFFS[np.float32(limit)]
    d = np.maximum(x, np.abs(y))
    np.maximum(d, np.float32(1e-30), out=d)  # the origin: q = 0
    q = np.divide(y, d, out=d)
    _clip(q, -np.float32(limit), np.float32(limit), out=q)
    s = np.multiply(q, q)
    r = np.multiply(s, coeffs[-1])
    for c in coeffs[-2:0:-1]:
        r += c
        r *= s
    r += coeffs[0]
    r *= q
    return r


def cone_arctan_limit(half_angle: float) -> np.float32 | None:
    """The smallest limit of :func:`cone_arctan_f32` that resolves every angle a lobe of ``half_angle``
    uses in :func:`cone_blocks` (the half angle plus a heading class's half width, 1 mrad to spare);
    None if none does."""
    need = half_angle + math.pi / HEADING_CLASSES + 1e-3
    fits = [q for q in CONE_ATAN_COEFFS if need < math.atan(float(q))]
    return min(fits) if fits else None


def cone_arctan_covers(half_angle: float) -> bool:
    """Whether :func:`cone_arctan_f32` resolves a lobe of ``half_angle`` (:func:`cone_arctan_limit`)."""
    return cone_arctan_limit(half_angle) is not None


_NUMPY_ARCTAN2_VECTORISED = numpy_arctan2_vectorised()


@dataclass(frozen=True)
class Grid:
    """A regular grid: ``width`` columns (x) by ``height`` rows (y).

    Cell ``(i, j)`` (row, column) has its centre at
    ``origin_x + (j + 0.5) * resolution, origin_y + (i + 0.5) * resolution``;
    row 0 is the lowest y (nav_msgs/OccupancyGrid order).
    """

    origin_x: float
    origin_y: float
    resolution: float
    width: int
    height: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        r = self.resolution
        return (self.origin_x, self.origin_y, self.origin_x + self.width * r, self.origin_y + self.height * r)

    @staticmethod
    def covering(xmin: float, ymin: float, xmax: float, ymax: float, resolution: float, snap: bool = True) -> Grid:
        """The grid over a box; with ``snap`` the origin is a multiple of the
        resolution and the box is grown outwards to whole cells, so grids of
        different parts of one log line up cell for cell."""
        if snap:
            xmin = math.floor(xmin / resolution) * resolution
            ymin = math.floor(ymin / resolution) * resolution
        width = max(1, math.ceil((xmax - xmin) / resolution - 1e-9))
        height = max(1, math.ceil((ymax - ymin) / resolution - 1e-9))
        return Grid(float(xmin), float(ymin), float(resolution), int(width), int(height))

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, column) of the cell holding point (x, y)."""
        return (
            int(math.floor((y - self.origin_y) / self.resolution)),
            int(math.floor((x - self.origin_x) / self.resolution)),
        )


@dataclass(frozen=True)
class Frame:
    """A grid with a margin of ``pad`` cells on every side (accumulator layout)."""

    grid: Grid
    pad: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.height + 2 * self.pad, self.grid.width + 2 * self.pad

    @property
    def size(self) -> int:
        h, w = self.shape
        return h * w

    def crop(self, padded: np.ndarray) -> np.ndarray:
        """The grid's cells of a padded ``(rows, cols)`` or flat array."""
        a = padded.reshape(self.shape)
        p = self.pad
        return a[p : p + self.grid.height, p : p + self.grid.width]

    @staticmethod
    def for_reach(grid: Grid, reach: float) -> Frame:
        """A frame whose margin holds any footprint of radius ``reach`` metres
        from a sensor that can touch the grid at all."""
        k = math.ceil(reach / grid.resolution) + RADIUS_STEP + 1
        return Frame(grid, 2 * k + 2)

    def reach_cells(self) -> int:
        return (self.pad - 2) // 2

    def padded(self, cell: np.ndarray) -> np.ndarray:
        """Flat grid cell indices (row * width + col) as flat indices into the padded frame."""
        row, col = np.divmod(cell, self.grid.width)  # one integer division for both
        row += self.pad
        row *= self.shape[1]
        row += col
        row += self.pad
        return row


@dataclass(frozen=True)
class ConeBlock:
    """Footprints of ``n`` readings over ``m`` template cells (broadcast).

    ``reading`` (n,) indexes the readings given to :func:`cone_blocks`;
    ``cell`` (n, m) are flat indices into the padded frame; ``rho`` (n, m)
    is the distance in metres and ``theta`` (n, m) the angle in radians
    from the sensor axis, of each cell centre.  Cells outside the lobe or
    beyond the reading's reach are included: models give them no update.

    ``cell`` is computed when asked for (each reading's cell ``base`` plus
    the template's ``offset``): read it once, after the sensor model, so its
    int64 array is not in the cache while the model runs.
    """

    reading: np.ndarray
    base: np.ndarray
    offset: np.ndarray
    rho: np.ndarray
    theta: np.ndarray

    @property
    def cell(self) -> np.ndarray:
        return self.base[:, None] + self.offset[None, :]


@lru_cache(maxsize=1024)
def _template(half_angle: float, radius: int, heading_class: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell offsets (di, dj) that some reading of this class can touch.

    Conservative: a cell is kept if its centre could lie within ``radius``
    cells and within the lobe for any sensor position inside its cell and
    any heading inside the class.
    """
    r = np.arange(-radius - 1, radius + 2)
    di, dj = (a.ravel() for a in np.meshgrid(r, r, indexing="ij"))
    dist = np.hypot(di, dj)
    width = 2 * math.pi / HEADING_CLASSES
    centre = (heading_class + 0.5) * width - math.pi
    off = np.abs((np.arctan2(di, dj) - centre + math.pi) % (2 * math.pi) - math.pi)
    slack = np.arcsin(np.minimum(1.0, _HALF_DIAGONAL / np.maximum(dist, 1e-9)))
    near = dist <= _HALF_DIAGONAL + 1e-9
    keep = (dist <= radius + _HALF_DIAGONAL) & (near | (off <= width / 2 + half_angle + slack + 1e-9))
    return di[keep].astype(np.int64), dj[keep].astype(np.int64)


def cone_blocks(
    frame: Frame, sx: np.ndarray, sy: np.ndarray, yaw: np.ndarray, reach: np.ndarray, half_angle: float
) -> Iterator[ConeBlock]:
    """Footprints of cone readings, as broadcast blocks.

    Parameters
    ----------
    sx, sy, yaw : (n,) float64
        Sensor pose in the map frame.
    reach : (n,) float64
        Largest distance at which each reading updates a cell.
    half_angle : float
        Half opening of the lobe (all readings share it).

    Readings whose sensor is too far outside the grid to touch it must have
    been dropped by the caller (see :meth:`Frame.reach_cells`).

    Readings are grouped by heading class and, within a class, ordered by
    reach; the class's template cells are ordered by their least distance
    from the sensor's cell, so each block takes the rows of about
    :data:`BLOCK_PAIRS` pairs and only the leading template cells its
    farthest-reaching reading can touch (slices, no copies).

    A template's cell offsets are stored rotated into its heading class's
    centre direction, so a block costs two subtractions, one ``arctan2``
    and one ``sqrt`` per (reading, cell) pair: the angle from the sensor
    axis is the angle in the class frame minus the reading's heading
    within its class.  It is therefore unwrapped: ``theta`` lies in
    (-pi - w/2, pi + w/2] for a class width w, past +-pi only behind the
    sensor, where no lobe reaches.  Where numpy has no vectorised float32
    ``arctan2`` (:data:`ARCTAN`), the angle comes from :func:`cone_arctan_f32`
    for a half angle it covers: exact to float32 rounding within atan(1/2) of
    the class axis, and beyond the half angle (not the true angle) elsewhere.
    """
    angle = cone_angle(half_angle)
    for c in cone_classes(frame, sx, sy, yaw, reach, half_angle):
        px, py, within = c.px[:, None], c.py[:, None], c.within[:, None]
        for lo, hi, m in c.blocks:
            r = slice(lo, hi)
            dx = np.subtract(c.ox[:m], px[r])
            dy = np.subtract(c.oy[:m], py[r])
            theta = angle(dy, dx)
            theta -= within[r]
            rho = np.multiply(dx, dx, out=dx)
            rho += np.multiply(dy, dy, out=dy)
            yield ConeBlock(c.reading[r], c.base[r], c.offset[:m], np.sqrt(rho, out=rho), theta)


def cone_angle(half_angle: float):
    """The float32 angle function ``f(y, x)`` of :func:`cone_blocks` for a lobe of ``half_angle``
    (:func:`cone_arctan_spec`)."""
    kind, arg = cone_arctan_spec(half_angle)
    if kind == "lobe":
        return functools.partial(cone_arctan_f32, limit=arg[0])
    return arg


def cone_arctan_spec(half_angle: float) -> tuple[str, object]:
    """Which float32 angle :func:`cone_blocks` takes for a lobe of ``half_angle``: ``("numpy",
    np.arctan2)``; where numpy has no vectorised one (:data:`ARCTAN`) ``("lobe", [limit, *coefficients])``
    (float32: :func:`cone_arctan_f32` at :func:`cone_arctan_limit`, its :data:`CONE_ATAN_COEFFS`), or
    ``("general", arctan2_f32)`` if no limit covers the lobe."""
    if not use_polynomial_arctan():
        return "numpy", np.arctan2
    limit = cone_arctan_limit(float(half_angle))
    if limit is None:
        return "general", arctan2_f32
    return "lobe", np.array([limit, *CONE_ATAN_COEFFS[np.float32(limit)]], np.float32)


@dataclass(frozen=True)
class ConeClass:
    """One heading class's readings in :func:`cone_blocks`, before a block's array passes.

    ``reading`` (n,) indexes the readings given to :func:`cone_classes`, in block order; ``base`` (n,)
    is each one's cell (a flat index into the padded frame), ``px``, ``py`` (n,) float32 its sensor's
    offset inside that cell in the class frame (m) and ``within`` (n,) float32 its heading from the
    class's centre direction (rad).  ``offset``, ``ox``, ``oy`` (M,) are the class's template: flat
    offsets and cell centres (float32, class frame, m).  ``need`` (n,) int64 are the template cells each
    reading needs (nondecreasing) and :attr:`blocks` :func:`cone_blocks`'s ``(lo, hi, m)`` cut from it
    (:func:`_row_blocks`, ``block_pairs``): rows ``lo:hi`` over the first ``m`` template cells.  A block's
    pair (row r, cell j) has dx = ox[j] - px[r], dy = oy[j] - py[r] (float32), theta =
    angle(dy, dx) - within[r] and rho = sqrt(dx dx + dy dy), the angle :func:`cone_arctan_spec`'s
    ``arctan``."""

    reading: np.ndarray
    base: np.ndarray
    px: np.ndarray
    py: np.ndarray
    within: np.ndarray
    offset: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    need: np.ndarray
    block_pairs: int
    arctan: tuple[str, object]

    @functools.cached_property
    def blocks(self) -> tuple[tuple[int, int, int], ...]:
        return tuple(_row_blocks(self.need, self.block_pairs))

    @property
    def pairs(self) -> int:
        """The (reading, cell) pairs of all its blocks."""
        return sum((hi - lo) * m for lo, hi, m in self.blocks)


def cone_classes(
    frame: Frame, sx: np.ndarray, sy: np.ndarray, yaw: np.ndarray, reach: np.ndarray, half_angle: float
) -> Iterator[ConeClass]:
    """The heading classes :func:`cone_blocks` cuts its blocks from, in its order (same parameters)."""
    from . import kernel  # here, not at the top: kernel stays free of geometry's imports

    wp, res = frame.shape[1], frame.grid.resolution
    rows = kernel.cone_rows(frame, sx, sy, yaw, reach, *class_cos_sin()) if kernel.compiled() else None
    order, base, px, py, within, cells, keys, starts, ends = rows or _class_rows(frame, sx, sy, yaw, reach)
    arctan = cone_arctan_spec(half_angle)
    farthest = np.maximum.reduceat(cells, starts).tolist() if starts else []  # each class's farthest reach
    templates = [
        _class_offsets(float(half_angle), -(-math.ceil(top) // RADIUS_STEP) * RADIUS_STEP, k, wp, res)
        for k, top in zip(keys, farthest)
    ]
    # template cells each reading needs: those no farther than its reach from its cell (C: one call for all)
    needs = kernel.cone_needs(cells, starts, ends, [t[3] for t in templates]) if rows else None
    for a, b, (offset, ox, oy, least) in zip(starts, ends, templates):
        if needs is None:
            need = np.maximum.accumulate(np.searchsorted(least, cells[a:b], side="right"))
        else:
            need = needs[a:b]
        r = slice(a, b)
        yield ConeClass(order[r], base[r], px[r], py[r], within[r], offset, ox, oy, need, BLOCK_PAIRS, arctan)


def _class_rows(frame: Frame, sx: np.ndarray, sy: np.ndarray, yaw: np.ndarray, reach: np.ndarray) -> tuple:
    """:func:`cone_classes`'s readings in block order (by heading class, then reach: :func:`_class_then_reach`):
    ``(order, base, px, py, within, cells, keys, starts, ends)``, ``cells`` the reaches in cells and the last
    three lists of the classes present, their first and past-the-last rows (as :class:`ConeClass` has them)."""
    g = frame.grid
    res = g.resolution
    wp = frame.shape[1]
    gx = (sx - g.origin_x) / res
    gy = (sy - g.origin_y) / res
    ci = np.floor(gy)
    cj = np.floor(gx)
    fx = (gx - cj) * res  # sensor position inside its cell (m)
    fy = (gy - ci) * res
    base = (ci.astype(np.int64) + frame.pad) * wp + (cj.astype(np.int64) + frame.pad)
    cells = np.asarray(reach, np.float64) / res  # reach in cells
    width = 2 * math.pi / HEADING_CLASSES
    turns = (yaw + math.pi) / width  # class widths from -pi: any yaw, wrapped or not
    whole = np.floor(turns)
    heading = whole.astype(np.int64) % HEADING_CLASSES
    within = ((turns - whole - 0.5) * width).astype(np.float32)  # heading in its class, from its centre
    cos, sin = class_cos_sin()
    cos, sin = cos[heading], sin[heading]
    px = (fx * cos + fy * sin).astype(np.float32)  # sensor offset in the class frame
    py = (fy * cos - fx * sin).astype(np.float32)
    order = _class_then_reach(heading, cells)
    heading, cells = heading[order], cells[order]
    starts = np.flatnonzero(np.r_[len(heading) > 0, heading[1:] != heading[:-1]])  # np.unique's (heading sorted)
    keys = heading[starts]
    ends = np.append(starts[1:], len(order))
    # per-reading values in block order, once: a class takes slices (views), not gathers
    base, px, py, within = base[order], px[order], py[order], within[order]
    return order, base, px, py, within, cells, keys.tolist(), starts.tolist(), ends.tolist()


@lru_cache(maxsize=1)
def class_cos_sin() -> tuple[np.ndarray, np.ndarray]:
    """The cosine and sine (float64, numpy's) of each heading class's centre direction, from -pi."""
    width = 2 * math.pi / HEADING_CLASSES
    centres = (np.arange(HEADING_CLASSES) + 0.5) * width - math.pi
    return np.cos(centres), np.sin(centres)


def _class_then_reach(heading: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Reading order by heading class, then by reach: two stable sorts of 16-bit keys (numpy's radix
    sort, 10x faster than sorting floats).  The reach is quantised to 16 bits, so readings within one
    quantum keep their order and a block's width is its rows' largest need, not its last row's."""
    top = float(cells.max(initial=0.0))
    q = (cells * (65535.0 / top)).astype(np.uint16) if top > 0 else np.zeros(len(cells), np.uint16)
    by_reach = np.argsort(q, kind="stable")
    return by_reach[np.argsort(heading[by_reach].astype(np.uint16), kind="stable")]


def _row_blocks(need: np.ndarray, pairs: int) -> Iterator[tuple[int, int, int]]:
    """``(lo, hi, m)`` blocks of rows ``lo:hi`` over the first ``m`` template cells, for rows needing
    a nondecreasing number ``need`` of cells: as many rows as ``pairs`` holds at the width of the
    block's first row, then as many as it holds at the width of the last of those (at least one
    row), so a block holds at most ``pairs`` pairs and its rows' needs differ little."""
    need = np.asarray(need).tolist()  # Python ints: a block costs a few list reads, not numpy scalars
    n = len(need)
    lo = 0
    while lo < n:
        hi = min(n, lo + max(1, pairs // max(1, need[lo])))
        hi = min(hi, lo + max(1, pairs // max(1, need[hi - 1])))
        yield lo, hi, need[hi - 1]
        lo = hi


@lru_cache(maxsize=1024)
def _class_offsets(
    half_angle: float, radius: int, heading_class: int, wp: int, res: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A template's flat offsets in a padded frame ``wp`` cells wide, the centres of its cells (m,
    seen from the corner of the sensor's cell) in the heading class's frame, and each cell's least
    distance (cells) from a point of the sensor's cell, by which the cells are sorted."""
    di, dj = _template(half_angle, radius, heading_class)
    least = np.maximum(0.0, np.hypot(di, dj) - _HALF_DIAGONAL)
    s = np.argsort(least, kind="stable")
    di, dj, least = di[s], dj[s], least[s]
    centre = (heading_class + 0.5) * 2 * math.pi / HEADING_CLASSES - math.pi
    x, y = (dj + 0.5) * res, (di + 0.5) * res
    ox = (x * math.cos(centre) + y * math.sin(centre)).astype(np.float32)
    oy = (y * math.cos(centre) - x * math.sin(centre)).astype(np.float32)
    return di * wp + dj, ox, oy, least


def _clip_segments(x0, y0, x1, y1, xmin, ymin, xmax, ymax):
    """Liang–Barsky clip of segments to a box: (t0, t1) per segment, t0 > t1 if outside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        dx, dy = x1 - x0, y1 - y0
        xa, xb = (xmin - x0) / dx, (xmax - x0) / dx  # +-inf where parallel: inside or not
        ya, yb = (ymin - y0) / dy, (ymax - y0) / dy  # NaN where parallel on the box's edge
        # np.minimum / maximum keep a NaN, which fmax / fmin then skip: no bound from that axis
        t0 = np.fmax(np.fmax(np.minimum(xa, xb), np.minimum(ya, yb)), 0.0)
        t1 = np.fmin(np.fmin(np.maximum(xa, xb), np.maximum(ya, yb)), 1.0)
    return t0, t1


def ray_cells(grid: Grid, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, frame: Frame | None = None):
    """Every cell each segment passes through, in order from its start.

    Returns ``(ray, cell, last)``: for each traversed cell, the index of its
    segment, the flat cell index (row * width + col; with ``frame``, the
    index into that padded frame) and whether it is the cell holding the
    segment's end point.  Segments are clipped to the grid; a segment whose
    end lies outside the grid has no ``last`` cell.  This is an exact
    traversal, a 4-connected walk (a segment through a grid corner takes one
    of the two cells beside it, as a DDA does), computed for all segments at
    once and without sorting.

    Each segment is walked along its main axis, the one it moves further
    along, one main-axis cell ("column") at a time: it enters a column in the
    row where it crossed the column's first grid line and, since it moves at
    most one row per column, leaves it in that row or the next, which is the
    row where it enters the next column.  So per column there is one affine
    function of the column number (the row at the grid line, with numpy's
    ``np.repeat`` of per-segment values, no gathers) and two slots in the
    walk, the entry cell and the cell of the row change, left empty if the
    row does not change; the empty slots are dropped at the end.

    With the compiled kernel (:mod:`~certgrid.fusion.kernel`) the same walk runs in C, to the
    same cells: every float64 operation below is repeated there in the same order.
    """
    from . import kernel  # here, not at the top: kernel stays free of geometry's imports

    if kernel.compiled():
        return kernel.walk(grid, x0, y0, x1, y1, frame)
    pieces = batches(ray_lengths(grid, x0, y0, x1, y1), WALK_PAIRS)  # the walk's arrays stay in the cache
    if len(pieces) > 1:
        walks = [walk_counts(grid, x0[a:b], y0[a:b], x1[a:b], y1[a:b], frame) for a, b in pieces]
        count, cell, end_inside = (np.concatenate(parts) for parts in zip(*walks))
    else:
        count, cell, end_inside = walk_counts(grid, x0, y0, x1, y1, frame)
    ray = np.repeat(np.arange(len(count)), count)
    last = np.zeros(len(ray), bool)
    walked = count > 0
    last[(np.cumsum(count) - 1)[walked]] = end_inside[walked]
    return ray, cell, last


def ray_hits(grid: Grid, x0, y0, x1, y1, occupied: np.ndarray, frame: Frame | None = None):
    """:func:`ray_cells`'s cells and, instead of ``ray`` and ``last``, the places of the hit pairs
    (ascending): each segment's end cell, where its end lies inside the grid and ``occupied``
    (one a segment) says the reading has a return."""
    from . import kernel

    if kernel.compiled():
        ray, cell, last = kernel.walk(grid, x0, y0, x1, y1, frame)
        return cell, np.flatnonzero(last & occupied[ray])
    count, cell, end_inside = walk_counts(grid, x0, y0, x1, y1, frame)
    ends = np.cumsum(count) - 1
    return cell, ends.compress((count > 0) & end_inside & occupied)


class Walks(NamedTuple):
    """Segments set up for their walks (:func:`walk_setup`), one value each: whether its end point lies in
    the grid, its places (main-axis columns, then one for its end row; 0 if it misses the grid), the
    row step a column ``d slope`` and the row at its first grid line ``intercept``, its cell step a
    column, its row stride, its first column's cell at row 0, and its start and end rows.
    ``cells_bound`` bounds every cell index (32-bit arithmetic where it and the places fit)."""

    end_inside: np.ndarray
    places: np.ndarray
    dslope: np.ndarray
    intercept: np.ndarray
    step: np.ndarray
    other_stride: np.ndarray
    base: np.ndarray
    start_row: np.ndarray
    end_row: np.ndarray
    cells_bound: int

    def part(self, a: int, b: int) -> Walks:
        """Segments ``a:b`` (views)."""
        return self._replace(**{k: v[a:b] for k, v in self._asdict().items() if k != "cells_bound"})


def walk_setup(grid: Grid, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, frame: Frame | None = None):
    """:func:`ray_cells`'s walk set up for every segment (:class:`Walks`): what :func:`walk_places` and
    :func:`walk_slots` need per segment (the clip, main axis, slope and strides: a few dozen passes
    over arrays one value a segment), computed once for a run of segments walked in several batches."""
    res = grid.resolution
    eps = 1e-9
    W, H = grid.width, grid.height
    gx0 = (np.asarray(x0, np.float64) - grid.origin_x) / res
    gy0 = (np.asarray(y0, np.float64) - grid.origin_y) / res
    gx1 = (np.asarray(x1, np.float64) - grid.origin_x) / res
    gy1 = (np.asarray(y1, np.float64) - grid.origin_y) / res
    end_inside = (gx1 >= 0.0) & (gx1 <= W - eps) & (gy1 >= 0.0) & (gy1 <= H - eps)
    t0, t1 = _clip_segments(gx0, gy0, gx1, gy1, 0.0, 0.0, W - eps, H - eps)
    ok = t1 >= t0
    t0, t1 = np.where(ok, t0, 0.0), np.where(ok, t1, 0.0)  # finite where outside too (no slots there)
    n = len(gx0)
    ddx, ddy = gx1 - gx0, gy1 - gy0
    # the clipped ends, kept inside the grid against rounding (a start at -1e-15 is in row 0)
    ax, bx = (np.clip(gx0 + t * ddx, 0.0, W - eps) for t in (t0, t1))
    ay, by = (np.clip(gy0 + t * ddy, 0.0, H - eps) for t in (t0, t1))
    width, pad = (W, 0) if frame is None else (frame.shape[1], frame.pad)
    x_main = np.abs(bx - ax) >= np.abs(by - ay)
    a_main, b_main = np.where(x_main, ax, ay), np.where(x_main, bx, by)
    a_other, b_other = np.where(x_main, ay, ax), np.where(x_main, by, bx)
    c_main = np.floor(a_main).astype(np.int64)
    steps = np.where(ok, np.abs(np.floor(b_main).astype(np.int64) - c_main), -2)  # -2: no slots at all
    span = b_main - a_main
    d = np.where(span >= 0, 1, -1)
    slope = np.divide(b_other - a_other, span, out=np.zeros(n), where=steps > 0)  # |slope| <= 1
    # the other coordinate where the segment crosses its k-th main-axis grid line, c_main + d k + (d < 0)
    intercept = a_other + (c_main + (d < 0) - a_main) * slope
    main_stride, other_stride = np.where(x_main, 1, width), np.where(x_main, width, 1)
    base = (c_main + pad) * main_stride + pad * other_stride
    # per segment: its steps + 1 columns, then one place for the row its end lies in
    places = steps + 2
    bound = (H + 2 * pad + 2) * (width + 2)
    return Walks(
        end_inside,
        places,
        d * slope,
        intercept,
        d * main_stride,
        other_stride,
        base,
        np.floor(a_other),
        np.floor(b_other),
        bound,
    )


_COUNTING = np.zeros(0, np.int32)  # 0, 1, 2, ...: counting(n)'s cache


#: :func:`counting` caches up to this many values (16 MB); longer counts are made when asked for.
COUNTING_CACHE = 1 << 22


def counting(n: int, dtype=np.int32) -> np.ndarray:
    """0, 1, ..., n - 1: for int32, a read-only view of a cached array (no pass to fill it each batch;
    a count longer than :data:`COUNTING_CACHE` is made anew)."""
    global _COUNTING
    if np.dtype(dtype) != np.int32 or n > COUNTING_CACHE:
        return np.arange(n, dtype=dtype)
    if len(_COUNTING) < n:
        _COUNTING = np.arange(min(COUNTING_CACHE, max(n, 2 * len(_COUNTING))), dtype=np.int32)
        _COUNTING.flags.writeable = False
    return _COUNTING[:n]


def _place_slots(walks: Walks) -> tuple[np.ndarray, ...]:
    """The set-up segments' places, two slots each: ``(slots, other, offset, first, end)``.

    ``slots`` (places, 2), int32 where every cell index fits (else int64), holds per place its column's
    entry cell, then the next column's entry one column back: the cell of the row change if the next
    place's row differs, else the entry cell again.  A segment's end place (``end``, after its
    ``first``) holds no cell of the walk, its row (``other``) being the last column's change;
    ``offset`` (n + 1) is where each segment's places start.
    """
    places = walks.places
    n = len(places)
    ok = places > 0
    starts = np.zeros(n + 1, np.int64)
    np.cumsum(places, out=starts[1:])
    total = int(starts[-1])
    offset = starts[:-1]
    # cell arithmetic in 32 bits where every index and place number fits (half the memory traffic)
    it = np.int32 if max(total, walks.cells_bound) < 2**31 else np.int64
    k = np.subtract(counting(total, it), np.repeat(offset.astype(it), places))
    # the rows (other coordinates) are >= 0 inside the clipped segment, so truncation is floor
    row = np.repeat(walks.dslope, places)
    row *= k
    row += np.repeat(walks.intercept, places)
    other = row.astype(it)
    first, end = offset[ok], (offset + places - 1)[ok]
    other[first] = walks.start_row[ok]  # the start cell's row
    other[end] = walks.end_row[ok]  # the end cell's row
    step = np.repeat(walks.step.astype(it), places)  # from a column to the next
    entry = np.repeat(walks.other_stride.astype(it), places)
    entry *= other
    k *= step
    entry += k
    entry += np.repeat(walks.base.astype(it), places)
    slots = np.empty((total, 2), it)  # 32 bits where they fit: half the bytes to write and read
    slots[:, 0] = entry
    entry -= step
    slots[:-1, 1] = entry[1:]  # the next column's entry, one column back
    return slots, other, starts, first, end


def walk_places(walks: Walks) -> tuple[np.ndarray, np.ndarray]:
    """The set-up segments' walks (:func:`walk_setup`), as ``(count, cell)``: each segment's number of
    cells (its cells follow the previous segments') and the cells (:func:`walk_counts`): the slots of
    :func:`_place_slots` that hold a cell, in order."""
    slots, other, offset, first, end = _place_slots(walks)
    total = len(slots)
    change = np.empty(total, bool)
    np.not_equal(other[1:], other[:-1], out=change[:-1])
    change[end] = False
    # which of a place's two slots hold a cell, as the two bytes of a uint16 (two passes, not three): the
    # entry's (not at a segment's end place), the row change's
    entry_bit, change_bit = (0, 8) if np.little_endian else (8, 0)
    keep = np.left_shift(change.view(np.uint8), change_bit, dtype=np.uint16)
    keep |= np.uint16(1 << entry_bit)
    keep[end] = 0
    cell = slots.ravel().compress(keep.view(bool)).astype(np.int64, copy=False)
    count = np.zeros(len(walks.places), np.int64)
    if len(first):  # cells a segment: its columns and its row changes
        ok = walks.places > 0
        count[ok] = np.add.reduceat(change.view(np.uint8), first, dtype=np.int64) + (walks.places[ok] - 1)
    return count, cell


def walk_slots(walks: Walks, empty: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The set-up segments' walks (:func:`walk_setup`) without the pass that drops empty slots:
    ``(slots, starts, last)``.

    ``slots`` (int32 where every cell index fits, else int64) holds every segment's cells in order, two
    slots a column (:func:`_place_slots`): a column's entry cell, then its row change's cell or, if the
    row does not change, the entry cell again (the same cell at once: the same walk to a rule that
    keeps each cell once); the end place's two slots hold ``empty``.  Segment s's slots are
    ``starts[s]:starts[s + 1]``; ``last[s]`` is the slot of its last cell (-1 if it has none): the
    second slot of the place before its end place.
    """
    slots, _other, offset, _first, end = _place_slots(walks)
    slots[end] = empty
    last = np.full(len(walks.places), -1, np.int64)
    last[walks.places > 0] = 2 * end - 1
    return slots.ravel(), 2 * offset, last


def walk_counts(grid: Grid, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, frame: Frame | None = None):
    """:func:`ray_cells`'s walk in numpy, as ``(count, cell, end_inside)``: each segment's number of
    cells (its cells follow the previous segments'), the cells, and whether each segment's end point
    lies inside the grid (its last cell, if it has cells, is then the end point's)."""
    walks = walk_setup(grid, x0, y0, x1, y1, frame)
    return (*walk_places(walks), walks.end_inside)


def ray_lengths(grid: Grid, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray) -> np.ndarray:
    """About how many cells each segment's walk holds (its Manhattan length in cells, plus 2)."""
    return (np.abs(x1 - x0) + np.abs(y1 - y0)) / grid.resolution + 2


def batches(load: np.ndarray, per_batch: float) -> list[tuple[int, int]]:
    """Consecutive ``(start, end)`` index ranges over ``load`` whose loads sum to about
    ``per_batch`` each (a range holds at least one item; none for an empty ``load``)."""
    if not len(load):
        return []
    cuts = (np.flatnonzero(np.diff((np.cumsum(load) // per_batch).astype(np.int64))) + 1).tolist()
    return list(zip([0] + cuts, cuts + [len(load)]))

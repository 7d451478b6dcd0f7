"""Grid geometry and sensor footprints: which cells a reading touches.

A footprint is the set of cells whose centre lies inside a reading's lobe
(a cone for sonar and infrared) or on its ray (laser, stereo points),
with the polar coordinates (rho, theta) of each cell centre seen from the
sensor.  Sensor models are evaluated at those cell centres, as the seeds do
("for each cell C_ij which lies within the main lobe of the reading",
002 §3.1).

Speed (DESIGN.md §5): cones are cut from precomputed offset templates.
Readings are grouped by footprint size and heading class; within a group,
every reading uses the same list of cell offsets, so the whole group is one
broadcast ``(readings, offsets)`` array computation with no ragged indexing,
and cells outside the lobe simply get a zero update.  Accumulators carry a
margin (``Frame.pad``) as wide as the longest footprint, so no footprint
needs a bounds check; the margin is cut off when the map is finished.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Iterator

import numpy as np

__all__ = ["Grid", "Frame", "ConeBlock", "cone_blocks", "ray_cells", "HEADING_CLASSES"]

#: Heading classes of the cone templates (360 / 32 = 11.25 degrees each).
HEADING_CLASSES = 32
#: Footprint radii are rounded up to a multiple of this many cells.
RADIUS_STEP = 4
#: Broadcast blocks are cut to about this many (reading, cell) pairs.
BLOCK_PAIRS = 1 << 16
_HALF_DIAGONAL = math.sqrt(0.5)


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
        return (self.origin_x, self.origin_y,
                self.origin_x + self.width * r, self.origin_y + self.height * r)

    @staticmethod
    def covering(xmin: float, ymin: float, xmax: float, ymax: float, resolution: float,
                 snap: bool = True) -> "Grid":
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
        return (int(math.floor((y - self.origin_y) / self.resolution)),
                int(math.floor((x - self.origin_x) / self.resolution)))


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
        return a[p:p + self.grid.height, p:p + self.grid.width]

    @staticmethod
    def for_reach(grid: Grid, reach: float) -> "Frame":
        """A frame whose margin holds any footprint of radius ``reach`` metres
        from a sensor that can touch the grid at all."""
        k = math.ceil(reach / grid.resolution) + RADIUS_STEP + 1
        return Frame(grid, 2 * k + 2)

    def reach_cells(self) -> int:
        return (self.pad - 2) // 2

    def padded(self, cell: np.ndarray) -> np.ndarray:
        """Flat grid cell indices (row * width + col) as flat indices into the padded frame."""
        w = self.grid.width
        return (cell // w + self.pad) * self.shape[1] + (cell % w + self.pad)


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


@lru_cache(maxsize=512)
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


def cone_blocks(frame: Frame, sx: np.ndarray, sy: np.ndarray, yaw: np.ndarray,
                reach: np.ndarray, half_angle: float) -> Iterator[ConeBlock]:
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

    A template's cell offsets are stored rotated into its heading class's
    centre direction, so a block costs two subtractions, one ``arctan2``
    and one ``sqrt`` per (reading, cell) pair: the angle from the sensor
    axis is the angle in the class frame minus the reading's heading
    within its class.  It is therefore unwrapped: ``theta`` lies in
    (-pi - w/2, pi + w/2] for a class width w, past +-pi only behind the
    sensor, where no lobe reaches.
    """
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
    radius = np.ceil(reach / res).astype(np.int64)
    radius = -(-radius // RADIUS_STEP) * RADIUS_STEP
    width = 2 * math.pi / HEADING_CLASSES
    heading = np.floor((yaw + math.pi) / width).astype(np.int64) % HEADING_CLASSES
    centre = (heading + 0.5) * width - math.pi
    within = ((yaw - centre + math.pi) % (2 * math.pi) - math.pi).astype(np.float32)  # heading in its class
    cos, sin = np.cos(centre), np.sin(centre)
    px = (fx * cos + fy * sin).astype(np.float32)  # sensor offset in the class frame
    py = (fy * cos - fx * sin).astype(np.float32)
    key = radius * HEADING_CLASSES + heading
    order = np.argsort(key, kind="stable")
    keys, starts = np.unique(key[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    for k, a, b in zip(keys.tolist(), starts.tolist(), ends.tolist()):
        offset, ox, oy = _class_offsets(float(half_angle), k // HEADING_CLASSES, k % HEADING_CLASSES, wp, res)
        rows = max(1, BLOCK_PAIRS // max(1, len(offset)))
        for lo in range(a, b, rows):
            r = order[lo:min(b, lo + rows)]
            dx = np.subtract(ox[None, :], px[r][:, None])
            dy = np.subtract(oy[None, :], py[r][:, None])
            theta = np.arctan2(dy, dx)
            theta -= within[r][:, None]
            rho = np.multiply(dx, dx, out=dx)
            rho += np.multiply(dy, dy, out=dy)
            yield ConeBlock(r, base[r], offset, np.sqrt(rho, out=rho), theta)


@lru_cache(maxsize=512)
def _class_offsets(half_angle: float, radius: int, heading_class: int, wp: int,
                   res: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A template's flat offsets in a padded frame ``wp`` cells wide, and the centres of its
    cells (m, seen from the corner of the sensor's cell) in the heading class's frame."""
    di, dj = _template(half_angle, radius, heading_class)
    centre = (heading_class + 0.5) * 2 * math.pi / HEADING_CLASSES - math.pi
    x, y = (dj + 0.5) * res, (di + 0.5) * res
    ox = (x * math.cos(centre) + y * math.sin(centre)).astype(np.float32)
    oy = (y * math.cos(centre) - x * math.sin(centre)).astype(np.float32)
    return di * wp + dj, ox, oy


def _clip_segments(x0, y0, x1, y1, xmin, ymin, xmax, ymax):
    """Liang–Barsky clip of segments to a box: (t0, t1) per segment, t0 > t1 if outside."""
    dx = x1 - x0
    dy = y1 - y0
    t0 = np.zeros_like(x0)
    t1 = np.ones_like(x0)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-dx, x0 - xmin), (dx, xmax - x0), (-dy, y0 - ymin), (dy, ymax - y0)):
            parallel = p == 0
            t = q / p
            t0 = np.where(~parallel & (p < 0), np.maximum(t0, t), t0)
            t1 = np.where(~parallel & (p > 0), np.minimum(t1, t), t1)
            t1 = np.where(parallel & (q < 0), -1.0, t1)
    return t0, t1


def ray_cells(grid: Grid, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
              frame: Frame | None = None):
    """Every cell each segment passes through, in order from its start.

    Returns ``(ray, cell, last)``: for each traversed cell, the index of its
    segment, the flat cell index (row * width + col; with ``frame``, the
    index into that padded frame) and whether it is the cell holding the
    segment's end point.  Segments are clipped to the grid; a segment whose
    end lies outside the grid has no ``last`` cell.  This is an exact
    traversal (the cells entered at each crossing of a grid line), computed
    for all segments at once and without sorting: a 4-connected walk enters
    its k-th cell k Manhattan steps from its first, so each cell entered at
    a crossing goes straight to its place.  (A segment through a grid corner
    steps diagonally; the empty place is dropped.)

    Speed: per segment, the crossings of one axis are an affine function of
    k = 1, 2, ... (an intercept and a slope), so each crossing costs a few
    contiguous passes (``np.repeat`` of per-segment values, no gathers).  A
    crossing whose computed place falls past its segment's end (rounding)
    goes to a spare slot after the segment, dropped with the empty places.
    """
    res = grid.resolution
    eps = 1e-9
    xmin, ymin, xmax, ymax = 0.0, 0.0, grid.width - eps, grid.height - eps
    gx0 = (np.asarray(x0, np.float64) - grid.origin_x) / res
    gy0 = (np.asarray(y0, np.float64) - grid.origin_y) / res
    gx1 = (np.asarray(x1, np.float64) - grid.origin_x) / res
    gy1 = (np.asarray(y1, np.float64) - grid.origin_y) / res
    end_inside = (gx1 >= xmin) & (gx1 <= xmax) & (gy1 >= ymin) & (gy1 <= ymax)
    t0, t1 = _clip_segments(gx0, gy0, gx1, gy1, xmin, ymin, xmax, ymax)
    ok = t1 >= t0
    n = len(gx0)
    ddx, ddy = gx1 - gx0, gy1 - gy0
    ax, ay = gx0 + t0 * ddx, gy0 + t0 * ddy
    bx, by = gx0 + t1 * ddx, gy0 + t1 * ddy
    col0, row0 = np.floor(ax).astype(np.int64), np.floor(ay).astype(np.int64)
    steps_x = np.where(ok, np.abs(np.floor(bx).astype(np.int64) - col0), 0)
    steps_y = np.where(ok, np.abs(np.floor(by).astype(np.int64) - row0), 0)
    length = np.where(ok, steps_x + steps_y + 1, 0)
    width, pad = (grid.width, 0) if frame is None else (frame.shape[1], frame.pad)
    slots = np.where(ok, length + 1, 0)  # a segment's cells, then its spare slot
    offset = np.cumsum(slots) - slots
    out = np.full(int(slots.sum()), -1, np.int64)
    start = (row0 + pad) * width + (col0 + pad)
    out[offset[ok]] = start[ok]
    for a_main, b_main, a_other, b_other, c_main, c_other, count, main_stride, other_stride, limit in (
            (ax, bx, ay, by, col0, row0, steps_x, 1, width, grid.height),
            (ay, by, ax, bx, row0, col0, steps_y, width, 1, grid.width)):
        crossings = int(count.sum())
        if not crossings:
            continue
        span = b_main - a_main
        d = np.where(span > 0, 1, -1)
        slope = np.divide(b_other - a_other, span, out=np.zeros(n), where=count > 0)
        # The k-th crossing (k = 1..count) enters c_main + d k across the grid line
        # c_main + d k + (d < 0), where the other coordinate is intercept + k d slope.
        intercept = a_other + (c_main + (d < 0) - a_main) * slope
        k = np.arange(1, crossings + 1) - np.repeat(np.cumsum(count) - count, count)
        other = np.floor(np.repeat(intercept, count) + k * np.repeat(d * slope, count)).astype(np.int64)
        np.clip(other, 0, limit - 1, out=other)  # rounding at the grid's edge
        other -= np.repeat(c_other, count)  # lines crossed on the other axis before this one
        cell = other * other_stride
        cell += k * np.repeat(d * main_stride, count)
        cell += np.repeat(start, count)
        place = np.abs(other)
        place += k
        np.minimum(place, np.repeat(length, count), out=place)  # past the end: the spare slot
        place += np.repeat(offset, count)
        out[place] = cell
    out[(offset + length)[ok]] = -1  # the spare slots
    kept = np.flatnonzero(out >= 0)
    cell = out.take(kept)
    ray = np.repeat(np.arange(n), slots).take(kept)
    if len(ray):
        fresh = np.ones(len(ray), bool)  # a corner crossing may place one cell twice
        fresh[1:] = (ray[1:] != ray[:-1]) | (cell[1:] != cell[:-1])
        if not fresh.all():
            ray, cell = ray[fresh], cell[fresh]
    last = np.zeros(len(ray), bool)
    if len(ray):
        is_end = np.append(ray[1:] != ray[:-1], True)
        last = is_end & end_inside[ray]
    return ray, cell, last

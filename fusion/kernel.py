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

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

try:
    from . import _raykernel
except ImportError:  # no compiler at install: the numpy path
    _raykernel = None

__all__ = ["name", "enabled", "compiled", "available", "numpy_only", "Stamps", "walk", "scans", "bayes_scans"]

#: The environment variable that makes certgrid run its numpy path.
ENV = "CERTGRID_NUMPY"

_forced: bool | None = None  # numpy_only's setting; None: the environment decides


def available() -> bool:
    """Whether the compiled kernel was built and imports."""
    return _raykernel is not None


def enabled() -> bool:
    """Whether compiled kernels may run now (not turned off by ``CERTGRID_NUMPY`` or :func:`numpy_only`)."""
    if _forced is not None:
        return not _forced
    return os.environ.get(ENV, "") != "1"


def compiled() -> bool:
    """Whether the compiled kernel runs now (available, not turned off)."""
    return _raykernel is not None and enabled()


def name() -> str:
    """``"compiled"`` or ``"numpy"``: the kernel that runs now (the report's ``kernel``)."""
    return "compiled" if compiled() else "numpy"


@contextmanager
def numpy_only(on: bool = True) -> Iterator[None]:
    """Run the numpy path (``on``) or the compiled one if available (not ``on``) inside the block."""
    global _forced
    before, _forced = _forced, bool(on)
    try:
        yield
    finally:
        _forced = before


def _grid(frame_or_grid, frame=None) -> tuple:
    """The kernel's grid tuple: (origin_x, origin_y, resolution, W, H, row stride, margin)."""
    g = frame_or_grid
    if frame is None:
        return (g.origin_x, g.origin_y, g.resolution, g.width, g.height, g.width, 0)
    return (g.origin_x, g.origin_y, g.resolution, g.width, g.height, frame.shape[1], frame.pad)


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def walk(grid, x0, y0, x1, y1, frame=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~certgrid.fusion.geometry.ray_cells`, compiled: ``(ray, cell, last)``."""
    x0, y0, x1, y1 = (_f64(a) for a in (x0, y0, x1, y1))
    ray, cell, last = _raykernel.walk(len(x0), x0, y0, x1, y1, _grid(grid, frame))
    return np.frombuffer(ray, np.int64), np.frombuffer(cell, np.int64), np.frombuffer(last, np.bool_)


class Stamps:
    """Scratch marks for the once-per-scan rule: one uint32 a frame cell (not map state).

    Each scan takes two fresh stamp values (its hit and free marks), so no pass clears the
    array between scans; it is cleared once every two billion scans.
    """

    def __init__(self, size: int):
        self.array = np.zeros(size, np.uint32)
        self.next = 0

    def take(self, scans: int) -> int:
        """The first stamp of ``scans`` scans (the kernel uses 2 per scan from it)."""
        if self.next + 2 * scans + 2 > 0xFFFFFFFF:
            self.array[:] = 0
            self.next = 0
        first, self.next = self.next, self.next + 2 * scans
        return first


def _scan_args(frame, stamps: Stamps, x0, y0, x1, y1, occupied, starts) -> tuple:
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    n_scans = len(starts) - 1
    x0, y0, x1, y1 = (_f64(a) for a in (x0, y0, x1, y1))
    occ = np.ascontiguousarray(occupied, dtype=np.uint8)
    first = stamps.take(n_scans)
    return (len(x0), n_scans, x0, y0, x1, y1, occ, starts, _grid(frame.grid, frame), stamps.array, first)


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

"""Order-dependent updates applied in bulk, exactly.

An order-dependent calculus updates a cell with a map x -> f_k(x) per
reading, in time order.  When the maps of one family compose into a map of
the same family (clamped adds for Borenstein, affine maps for Moravec),
a chunk's updates are sorted by cell, kept in time order within each cell,
and folded pairwise: every pass composes neighbours of one cell's run, so
log2(longest run) vectorised passes give one composed map per cell —
exactly the sequential result, with no Python loop over readings.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["stable_order", "fold_runs", "compose_clamped_add", "compose_affine"]


def stable_order(key: np.ndarray) -> np.ndarray:
    """``np.argsort(key, kind="stable")`` for non-negative integer keys, as LSD radix passes.

    numpy's stable sort of 16-bit integers is a radix sort, several times
    faster than its stable sort of 64-bit ones; a key is sorted 16 bits at
    a time, low digits first, each pass stable.
    """
    key = np.asarray(key, np.int64)
    top = int(key.max()) if len(key) else 0
    order = np.argsort(key.astype(np.uint16), kind="stable")  # the low digit: no gather yet
    shift = 16
    while top >> shift:
        digit = (key.take(order) >> shift).astype(np.uint16)  # uint16 keeps the digit's 16 bits
        order = order.take(np.argsort(digit, kind="stable"))
        shift += 16
    return order


def fold_runs(cell: np.ndarray, maps: tuple[np.ndarray, ...], compose: Callable) -> tuple:
    """Fold consecutive runs of equal ``cell`` (already in application order).

    ``maps`` are parallel arrays describing one map per entry; ``compose(first,
    second)`` returns the arrays of "first, then second".  Returns the unique
    cells (in no particular order) and their composed maps.  A run folded
    down to one entry leaves the working set, so the work is about twice
    the number of entries however long the longest run.
    """
    done: list[tuple[np.ndarray, ...]] = []
    maps = tuple(np.array(m) for m in maps)
    while len(cell):
        n = len(cell)
        start = np.ones(n, bool)
        start[1:] = cell[1:] != cell[:-1]
        end = np.append(start[1:], True)
        alone = start & end
        if alone.any():
            done.append((cell[alone],) + tuple(m[alone] for m in maps))
            rest = ~alone
            cell, start = cell[rest], start[rest]
            maps = tuple(m[rest] for m in maps)
            n = len(cell)
        if not n:
            break
        first = np.maximum.accumulate(np.where(start, np.arange(n), 0))
        lead = (np.arange(n) - first) % 2 == 0  # even position within its cell's run
        pair = np.flatnonzero(lead[:-1] & ~start[1:])  # a leader with a successor in its run
        composed = compose(tuple(m[pair] for m in maps), tuple(m[pair + 1] for m in maps))
        for m, c in zip(maps, composed):
            m[pair] = c
        cell = cell[lead]
        maps = tuple(m[lead] for m in maps)
    if not done:
        return (cell,) + maps
    return tuple(np.concatenate(parts) for parts in zip(*done))


def compose_clamped_add(first, second):
    """x -> clip(x + d, lo, hi) twice is one: d1 + d2, clip(lo1 + d2, lo2, hi2), clip(hi1 + d2, lo2, hi2)."""
    (d1, lo1, hi1), (d2, lo2, hi2) = first, second
    return d1 + d2, np.clip(lo1 + d2, lo2, hi2), np.clip(hi1 + d2, lo2, hi2)


def compose_affine(first, second):
    """x -> a x + c twice is one: a2 a1 x + (a2 c1 + c2)."""
    (a1, c1), (a2, c2) = first, second
    return a1 * a2, a2 * c1 + c2

"""Scores of maps against a ground-truth map.

Maps and truth are each a certgrid NPZ or a map_server map
(:func:`~certgrid.readers.mapfile.load_map`).  Every grid is brought to three
classes per cell (:meth:`Map.classes`):

- NPZ: ``observed`` and occupancy above ``occupied_thresh`` is occupied,
  ``observed`` and below ``free_thresh`` free, anything else unknown (as
  ``certgrid build`` writes its PGM).
- map_server: 100 occupied, 0 free, anything else (-1, scale values 1..99)
  unknown.  Its score for the ROC AUC is ``value / 100`` where ``value >= 0``.

A map is laid onto the truth's cells by origin and resolution: the two must
share a cell lattice (:func:`~certgrid.readers.mapfile.lattice_offset`: the
resolution, the yaw, origins whole cells apart).  Cells outside either map are
unknown in it.  With ``truth_resample`` a truth whose resolution is a whole
factor k finer than a map's is coarsened to the map's cells first
(:func:`coarsen_truth`).

Metrics of one map, with the truth's known cells K = truth occupied (walls W)
or free (F); a map cell it calls unknown is never right:

- ``accuracy`` = (TP + TN) / |K|, TP = map occupied on W, TN = map free on F;
- ``precision`` = TP / (TP + FP), FP = map occupied on F; ``recall`` = TP / |W|;
  ``f1`` = 2 TP / (2 TP + FP + FN), FN = |W| - TP;
- ``auc``: ROC AUC of the map's occupancy against "truth occupied" over the
  cells of K the map observed, rank-based (Mann-Whitney U, ties get their mean
  rank), so it does not depend on the thresholds;
- ``free_coverage`` = TN / |F|;
- ``false_occupied_free`` = FP; ``false_occupied_beyond``: map occupied cells
  where the truth is unknown or that lie outside the truth (behind the walls);
  TP + FP + this is every occupied cell of the map;
- ``wall_distance_max`` / ``wall_distance_mean``: Euclidean distance in cells
  from each occupied cell of the map to the nearest truth wall cell (exact,
  :func:`~certgrid.analysis.grid.distance_at`), largest and mean ([RiboPinz01] §4
  reports at most 3 cells for Bayes and D-S);
- ``mahalanobis_cells`` / ``mahalanobis_mean`` / ``mahalanobis_variance``:
  [ChavezBendtsen] Table 1 (:func:`mahalanobis_figures`); ``mahalanobis_gap``:
  |mean - 2|, which ranks maps (:func:`mahalanobis_gap`).

Values that are undefined (no positive cell, a zero denominator, no wall) are
``None``.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from certgrid.readers.base import InputError
from certgrid.readers.mapfile import FREE, MAX_CELLS, OCCUPIED, UNKNOWN, Map, as_map, lattice_offset

from . import grid
from .errors import ParameterError

__all__ = [
    "compare_maps",
    "compare_picture",
    "Score",
    "METRICS",
    "coarsen_truth",
    "align",
    "score",
    "roc_auc",
    "mahalanobis_figures",
    "mahalanobis_gap",
]

UNKNOWN_GREY = 128
#: The metrics of a :class:`Score`, in their order.
METRICS = (
    "accuracy",
    "precision",
    "recall",
    "f1",
    "auc",
    "free_coverage",
    "false_occupied_free",
    "false_occupied_beyond",
    "wall_distance_max",
    "wall_distance_mean",
    "mahalanobis_cells",
    "mahalanobis_mean",
    "mahalanobis_variance",
    "mahalanobis_gap",
)


@dataclass(frozen=True, eq=False)
class Score:
    """One map's metrics against the truth (see the module's description; None where undefined).

    ``offset_cells`` is where the map's cell (0, 0) lies on the truth's (coarsened)
    cells, ``truth_resample`` the factor the truth was coarsened by (1: not),
    ``cells`` the cell counts behind the metrics, ``pixels`` the map drawn on the
    truth's cells (uint8, row 0 at the lowest y) for :func:`compare_picture`.
    """

    map: str
    method: str
    truth: str
    resolution: float
    offset_cells: tuple[int, int]
    truth_resample: int
    accuracy: float | None
    precision: float | None
    recall: float | None
    f1: float | None
    auc: float | None
    free_coverage: float | None
    false_occupied_free: int
    false_occupied_beyond: int
    wall_distance_max: float | None
    wall_distance_mean: float | None
    mahalanobis_cells: int
    mahalanobis_mean: float | None
    mahalanobis_variance: float | None
    mahalanobis_gap: float | None
    cells: dict
    pixels: np.ndarray = field(repr=False, default=None)

    def to_dict(self) -> dict:
        """As JSON values: the map, its method, the truth, the alignment, every metric and the cell counts."""
        out = {
            "map": self.map,
            "method": self.method,
            "truth": self.truth,
            "resolution": self.resolution,
            "offset_cells": list(self.offset_cells),
            "truth_resample": self.truth_resample,
        }
        out.update({k: getattr(self, k) for k in METRICS})
        out["cells"] = dict(self.cells)
        return out


def compare_maps(
    maps: Iterable[Map | str | os.PathLike],
    truth: Map | str | os.PathLike,
    *,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.25,
    truth_resample: bool = False,
    max_cells: int = MAX_CELLS,
) -> list[Score]:
    """Score every map against the truth (maps read from files within ``max_cells`` cells each).

    Parameters
    ----------
    maps : iterable of Map or path
        The maps (paths are read in turn, after the truth).
    truth : Map or path
        The ground truth.
    occupied_thresh, free_thresh : float
        An NPZ's observed cells above / below these are occupied / free (``free_thresh <
        occupied_thresh``).
    truth_resample : bool
        Coarsen a truth whose cells are a whole factor finer than a map's (occupied if any
        fine cell is, free if none is occupied and one is free).

    Returns
    -------
    list of Score
        One per map, in order.

    Raises
    ------
    LatticeError
        Naming a map whose cells do not lie on the truth's.
    ParameterError
        Thresholds the wrong way round; with ``truth_resample``, a map whose resolution is
        not a whole multiple of the truth's.
    InputError
        A truth with no known cell.
    """
    if not free_thresh < occupied_thresh:
        raise ParameterError("", f"`free_thresh` {free_thresh:g} must be below `occupied_thresh` {occupied_thresh:g}")
    truth = as_map(truth, max_cells=max_cells).classified(occupied_thresh, free_thresh)
    if not truth.occupied.any() and not truth.free.any():
        raise InputError(truth.path, "the truth has no known cell (neither occupied nor free)")
    out = []
    for m in maps:
        m = as_map(m, max_cells=max_cells).classified(occupied_thresh, free_thresh)
        frame, k, pad = coarsen_truth(truth, m) if truth_resample else (truth, 1, (0, 0))
        offset = lattice_offset(frame, m, a_name="the truth")
        pixels = _grey(align(m, frame.shape, offset))
        if k > 1:
            pixels = np.repeat(np.repeat(pixels, k, axis=0), k, axis=1)
        pixels = pixels[pad[0] : pad[0] + truth.shape[0], pad[1] : pad[1] + truth.shape[1]]
        out.append(
            Score(
                map=m.path,
                method=m.method,
                truth=truth.path,
                resolution=m.resolution,
                offset_cells=offset,
                truth_resample=k,
                pixels=pixels,
                **score(m, frame, offset),
            )
        )
    return out


def coarsen_truth(truth: Map, m: Map) -> tuple[Map, int, tuple[int, int]]:
    """The truth on ``m``'s lattice when ``m``'s cells are k x k truth cells (k whole).

    A coarse cell is occupied if any of its fine cells is occupied, free if none is
    occupied and at least one is free, unknown if all are unknown (fine cells beyond the
    truth's edge count as unknown): the coarse truth's ``values`` are those classes.
    Blocks start on ``m``'s cell edges.  Returns the coarse truth, k and the fine cells
    (rows, cols) it extends before the truth's first cell.
    """
    ratio = m.resolution / truth.resolution
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-6 * ratio:
        raise ParameterError(
            m.path,
            f"`truth_resample`: resolution {m.resolution:g} m is not a whole "
            f"multiple of the truth's {truth.resolution:g} m ({truth.path})",
        )
    phase = lattice_offset(
        truth, replace(m, resolution=truth.resolution), a_name="the truth"
    )  # m's origin in truth cells
    pad = tuple((-p) % k for p in phase)  # fine cells before the truth's row/col 0
    h, w = truth.shape
    rows, cols = -(-(h + pad[0]) // k), -(-(w + pad[1]) // k)

    def blocks(mask: np.ndarray) -> np.ndarray:
        big = np.zeros((rows * k, cols * k), dtype=bool)
        big[pad[0] : pad[0] + h, pad[1] : pad[1] + w] = mask
        return big.reshape(rows, k, cols, k).any(axis=(1, 3))

    occupied = blocks(truth.occupied)
    free = blocks(truth.free) & ~occupied
    yaw = truth.origin[2]
    c, s = math.cos(yaw), math.sin(yaw)
    ox = truth.origin[0] - (c * pad[1] - s * pad[0]) * truth.resolution
    oy = truth.origin[1] - (s * pad[1] + c * pad[0]) * truth.resolution
    values = np.where(occupied, OCCUPIED, np.where(free, FREE, UNKNOWN)).astype(np.int8)
    coarse = Map(
        truth.path,
        truth.kind,
        truth.method,
        np.where(occupied, 1.0, np.where(free, 0.0, 0.5)),
        occupied | free,
        truth.resolution * k,
        (ox, oy, yaw),
        truth.params,
        0.5,
        values,
    )
    return coarse, k, pad


def align(m: Map, shape: tuple[int, int], offset: tuple[int, int]) -> Map:
    """``m`` cut and padded to a truth of ``shape``; cells it does not cover are unknown and unobserved.
    ``m`` must have ``values`` (:meth:`Map.classified`)."""
    h, w = shape
    r0, c0 = offset
    gh, gw = m.shape
    tr = slice(max(r0, 0), min(r0 + gh, h))
    tc = slice(max(c0, 0), min(c0 + gw, w))
    gr = slice(tr.start - r0, tr.stop - r0) if tr.stop > tr.start else slice(0, 0)
    gc = slice(tc.start - c0, tc.stop - c0) if tc.stop > tc.start else slice(0, 0)

    def put(src: np.ndarray, fill) -> np.ndarray:
        out = np.full(shape, fill, dtype=src.dtype)
        if tr.stop > tr.start and tc.stop > tc.start:
            out[tr, tc] = src[gr, gc]
        return out

    return replace(
        m,
        occupancy=put(m.occupancy, m.background),
        observed=put(m.observed, False),
        values=put(m.values, UNKNOWN),
        layers={},
    )


def _ratio(num: float, den: float) -> float | None:
    return None if den == 0 else float(num) / float(den)


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the ROC curve of ``scores`` for the bool labels ``positive``.

    The Mann-Whitney U statistic over n+ positives and n- negatives:
    (sum of the positives' ranks - n+ (n+ + 1) / 2) / (n+ n-), tied scores
    sharing their mean rank (a tie between a positive and a negative counts
    one half).  ``None`` without both classes.
    """
    scores = np.asarray(scores, dtype=np.float64).ravel()
    positive = np.asarray(positive, dtype=bool).ravel()
    n_pos = int(positive.sum())
    n_neg = positive.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return None
    order = np.argsort(scores, kind="stable")
    ordered = scores[order]
    first = np.r_[True, ordered[1:] != ordered[:-1]]
    starts = np.flatnonzero(first)
    ends = np.r_[starts[1:], ordered.size]
    mean_rank = (starts + 1 + ends) / 2.0  # ranks start+1 .. end, 1-based
    ranks = np.empty(ordered.size, dtype=np.float64)
    ranks[order] = mean_rank[np.cumsum(first) - 1]
    u = ranks[positive].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def mahalanobis_figures(reference: np.ndarray, cells: np.ndarray) -> dict:
    """[ChavezBendtsen]'s Table 1 figures for a map: its number of occupied cells and the mean and
    variance of their squared Mahalanobis distances to the reference's occupied cells.

    [ChavezBendtsen] §6.3 "Mahalanobis
    Distance Comparison", eq 24-26: the elements of a map's vector are the
    coordinates of its occupied cells, the reference (there the laser map, here
    the truth) likewise; for each occupied cell y of the map,
    d_M(y) = ((y - x̄)^T C_x^-1 (y - x̄))^(1/2) (eq 24), with the reference
    centroid x̄ = (1/N) sum x_i (eq 25) and covariance
    C_x = (1/N) sum (x_i - x̄)(x_i - x̄)^T (eq 26).  Table 1 lists per map the
    number of occupied cells and the mean and variance of the distances, which
    §6.3 says are "computed in squared units" (its figures "oscillate from 1 to
    4.0 square units"), so the figures here are of d_M^2, in cells (the paper's
    unit is one 5 cm cell).  That reading fits the table: a map identical to
    its reference has a mean d_M^2 of exactly 2 (the dimension), and Table 1's
    means are 1.5 to 2.1.  Eq 26's normaliser is illegible in the paper; 1/N is
    used (so that identity holds); the variance is the population variance.

    Parameters
    ----------
    reference, cells : ndarray, shape (n, 2)
        (row, col) of the reference's and the map's occupied cells, in the same frame.

    Returns
    -------
    dict
        ``mahalanobis_cells`` (int), ``mahalanobis_mean``, ``mahalanobis_variance``
        (float, or None when the map has no occupied cell or the reference's
        covariance is singular: fewer than three cells, or all on one line).
    """
    out = {"mahalanobis_cells": int(len(cells)), "mahalanobis_mean": None, "mahalanobis_variance": None}
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 2)
    y = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    if len(y) == 0 or len(ref) < 3:
        return out
    centroid = ref.mean(axis=0)  # eq 25
    dev = ref - centroid
    cov = dev.T @ dev / len(ref)  # eq 26
    if np.linalg.matrix_rank(cov) < 2:
        return out
    d = y - centroid
    d2 = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)  # eq 24, squared
    out["mahalanobis_mean"] = float(d2.mean())
    out["mahalanobis_variance"] = float(d2.var())
    return out


def mahalanobis_gap(mean: float | None) -> float | None:
    """|mean d_M^2 - 2|: how far [ChavezBendtsen]'s Table 1 mean is from a map equal to its reference.

    The reference's own cells have a mean squared Mahalanobis distance of
    exactly 2 (the dimension: the trace of C_x^-1 C_x), so a map identical to
    it scores 2, a map whose cells huddle near the reference's centroid
    scores less and one spread beyond the walls more.  "Lower is better" on
    the mean therefore favours maps that miss the outer walls; the gap from 2
    is 0 for the identical map and grows either way, so it ranks maps more
    nearly as their agreement with the reference does
    (``benchmarks/sonar_findings.py`` measures both rankings against F1).

    Parameters
    ----------
    mean : float or None
        ``mahalanobis_mean`` of :func:`mahalanobis_figures`.

    Returns
    -------
    float or None
        The gap, or None where the mean is undefined.
    """
    return None if mean is None else abs(float(mean) - 2.0)


def score(m: Map, truth: Map, offset: tuple[int, int]) -> dict:
    """Every metric of ``m`` against ``truth`` (same lattice; ``offset`` from
    :func:`~certgrid.readers.mapfile.lattice_offset`); both :meth:`classified <Map.classified>`."""
    placed = align(m, truth.shape, offset)
    walls, free_t = truth.occupied, truth.free
    known = walls | free_t
    tp = int((placed.occupied & walls).sum())
    fp = int((placed.occupied & free_t).sum())
    tn = int((placed.free & free_t).sum())
    n_walls, n_free = int(walls.sum()), int(free_t.sum())
    fn = n_walls - tp
    map_occupied = int(m.occupied.sum())
    rows, cols = np.nonzero(m.occupied)
    rows, cols = rows + offset[0], cols + offset[1]
    dist = grid.distance_at(walls, rows, cols)
    finite = dist.size > 0 and bool(np.isfinite(dist).all())
    rated = known & placed.observed
    metrics = {
        "accuracy": _ratio(tp + tn, n_walls + n_free),
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, n_walls),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "auc": roc_auc(placed.occupancy[rated], walls[rated]),
        "free_coverage": _ratio(tn, n_free),
        "false_occupied_free": fp,
        "false_occupied_beyond": map_occupied - tp - fp,
        "wall_distance_max": float(dist.max()) if finite else None,
        "wall_distance_mean": float(dist.mean()) if finite else None,
    }
    metrics.update(mahalanobis_figures(np.argwhere(walls), np.column_stack([rows, cols])))
    metrics["mahalanobis_gap"] = mahalanobis_gap(metrics["mahalanobis_mean"])
    metrics["cells"] = {
        "truth_occupied": n_walls,
        "truth_free": n_free,
        "map_occupied": map_occupied,
        "true_occupied": tp,
        "true_free": tn,
        "false_occupied": fp,
        "missed_occupied": fn,
        "auc_cells": int(rated.sum()),
    }
    return metrics


def _grey(m: Map) -> np.ndarray:
    """uint8 [row, col] as the PNG writer draws: 255 (1 - occupancy), unobserved 128 (row 0 = lowest y)."""
    g = np.rint(255.0 * (1.0 - np.clip(m.occupancy, 0.0, 1.0))).astype(np.uint8)
    g[~m.observed] = UNKNOWN_GREY
    return g


def _panel(pixels: np.ndarray, label: str, font, scale: int) -> Image.Image:
    """A labelled panel: the label above the grid (north up, each cell scale x scale pixels), framed."""
    image = Image.fromarray(np.ascontiguousarray(pixels[::-1]), mode="L")
    image = image.resize((image.width * scale, image.height * scale), Image.NEAREST)
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    left, top, right, bottom = probe.textbbox((0, 0), label, font=font)
    text_h = bottom - top + 6
    width = max(image.width + 2, right - left + 4)
    panel = Image.new("L", (width, text_h + image.height + 2), 255)
    draw = ImageDraw.Draw(panel)
    draw.text((2 - left, 3 - top), label, fill=0, font=font)
    x0 = (width - image.width - 2) // 2
    draw.rectangle([x0, text_h, x0 + image.width + 1, text_h + image.height + 1], outline=0)
    panel.paste(image, (x0 + 1, text_h + 1))
    return panel


def compare_picture(truth: Map, scores: list[Score]) -> bytes:
    """PNG: the truth and each scored map in one labelled panel, all on the truth's cells.

    Panels sit side by side, or one above the other when the truth is wider than tall;
    small grids are enlarged by a whole factor (nearest cell).
    """
    font = ImageFont.load_default()
    h, w = truth.shape
    scale = max(1, math.ceil(240 / max(h, w)))
    panels = [_panel(_grey(truth), f"truth: {os.path.basename(truth.path)}", font, scale)]
    panels += [_panel(s.pixels, f"{os.path.basename(s.map)} ({s.method})", font, scale) for s in scores]
    gap = 8
    if w > h:
        size = (max(p.width for p in panels) + 2 * gap, sum(p.height + gap for p in panels) + gap)
    else:
        size = (sum(p.width + gap for p in panels) + gap, max(p.height for p in panels) + 2 * gap)
    sheet = Image.new("L", size, 255)
    at = gap
    for p in panels:
        sheet.paste(p, (gap, at) if w > h else (at, gap))
        at += (p.height if w > h else p.width) + gap
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    return buf.getvalue()

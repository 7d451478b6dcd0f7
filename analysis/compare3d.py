"""Scores of voxel maps against a ground-truth voxel map, and the truth of a 3-D world.

Both maps are :class:`~certgrid.fusion.types.VoxelMap` s on the same lattice (voxel
``(i, j, k)`` is ``[i, i + 1) x [j, j + 1) x [k, k + 1)`` times the resolution, anchored at the
origin), so they meet voxel by voxel; a voxel a map does not list is unknown in it.  A listed
voxel above ``occupied_thresh`` is occupied, below ``free_thresh`` free, in between unknown
(as the 2-D compare classes an NPZ's cells).  With K the truth's known voxels (occupied W,
free F), TP = map occupied on W, TN = map free on F, FP = map occupied on F, FN = |W| - TP:

- ``accuracy`` = (TP + TN) / the voxels both maps know (truth in K, map occupied or free);
- ``coverage`` = the voxels both know / |K|: how much of the truth the map has an opinion on;
- ``precision``, ``recall``, ``f1``, ``free_coverage`` (TN / |F|), ``false_occupied_free``
  (FP) and ``false_occupied_beyond`` (map occupied where the truth is unknown or has no
  voxel) as the 2-D compare defines them (:mod:`certgrid.analysis.compare`);
- ``auc``: ROC AUC of the map's occupancy against "truth occupied" over the voxels of K the
  map lists (:func:`~certgrid.analysis.compare.roc_auc`, Mann-Whitney U, ties halved);
- ``voxels``: the counts behind them, and ``confusion``: for each truth class the voxels of
  each map class (``occupied``, ``free``, ``unknown``).

A map a whole factor k finer than the truth meets it with each truth voxel split in k^3
(``truth_split``).

The 2-D compare's wall distances and [ChavezBendtsen] Mahalanobis figures are not computed.
Undefined values (a zero denominator, one class only) are ``None``.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Sequence

import numpy as np

from certgrid.fusion.types import VoxelMap
from certgrid.readers.base import MAX_CELLS, InputError, ParamName
from certgrid.readers.world3d import World3D
from certgrid.writers.voxels import FORMAT as VOXEL_FORMAT
from certgrid.writers.voxels import read_voxel_npz

from .compare import roc_auc

__all__ = [
    "VOXEL_FORMAT",
    "MAX_TRUTH_VOXELS",
    "truth_voxels",
    "voxel_keys",
    "compare3d",
    "compare_voxels",
    "merged_truth",
    "is_voxel_npz",
    "compare3d_paths",
    "table3d",
]

#: Most voxels :func:`truth_voxels` makes (16 bytes each).
MAX_TRUTH_VOXELS = 50_000_000
#: Voxel keys pack (i, j, k) into 21 bits each, so indices must lie within +-2^20.
_BITS, _HALF = 21, 1 << 20
CLASSES = ("occupied", "free", "unknown")


def truth_voxels(
    world: World3D, resolution: float, box: tuple | None = None, *, max_voxels: int = MAX_TRUTH_VOXELS
) -> VoxelMap:
    """The world on a voxel lattice: occupancy 1 for voxels whose centre lies in a box, else 0.

    Every voxel whose centre ``((i, j, k) + 0.5) resolution`` lies in ``box`` is listed: voxel
    ``i`` along an axis for ``ceil(lo / r - 1/2) <= i <= floor(hi / r - 1/2)``; a world box
    covers the same range of its own faces (closed boxes; a centre exactly on a face counts as
    inside, up to rounding).

    Parameters
    ----------
    world : World3D
    resolution : float
        Voxel edge, m, > 0.
    box : tuple of two (3,) sequences, optional
        ``(lo, hi)`` corners of the region (m); default the world's bounds.
    max_voxels : int
        Refuse a region of more voxels, before allocating them.

    Returns
    -------
    VoxelMap
        ``method`` ``"truth"``, voxels in C order of ``(k, j, i)``.
    """
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise InputError(ParamName("resolution"), f"must be a finite number > 0, not {resolution!r}")
    lo, hi = world.bounds if box is None else (np.asarray(box[0], np.float64), np.asarray(box[1], np.float64))
    first = np.ceil(lo / resolution - 0.5).astype(np.int64)
    last = np.floor(hi / resolution - 0.5).astype(np.int64)
    size = np.maximum(last - first + 1, 0)
    if np.abs(np.r_[first, last]).max(initial=0) >= _HALF:
        raise InputError(ParamName("box"), f"reaches beyond {_HALF} voxels from the origin")
    total = int(np.prod(size))
    if total > max_voxels:
        raise InputError(ParamName("max_voxels"), f"the truth would hold {total:,} voxels, more than {max_voxels:,}")
    dense = np.zeros(size[::-1], np.float32)  # (k, j, i)
    for b in range(len(world)):
        a = np.maximum(np.ceil(world.lo[b] / resolution - 0.5).astype(np.int64) - first, 0)
        z = np.minimum(np.floor(world.hi[b] / resolution - 0.5).astype(np.int64) - first + 1, size)
        if (z > a).all():
            dense[a[2] : z[2], a[1] : z[1], a[0] : z[0]] = 1.0
    ni, nj, nk = (int(n) for n in size)
    index = np.empty((total, 3), np.int32)  # filled column by column: no (3, m) temporaries
    index[:, 0] = np.tile(np.arange(ni, dtype=np.int32) + np.int32(first[0]), nj * nk)
    index[:, 1] = np.tile(np.repeat(np.arange(nj, dtype=np.int32) + np.int32(first[1]), ni), nk)
    index[:, 2] = np.repeat(np.arange(nk, dtype=np.int32) + np.int32(first[2]), nj * ni)
    info = {"world": world.name, "box": [lo.tolist(), hi.tolist()], "voxels": total}
    return VoxelMap(float(resolution), "truth", index, dense.ravel(), {}, info, total)


def voxel_keys(index: np.ndarray) -> np.ndarray:
    """int64 keys of (m, 3) voxel indices, ordered as C order of ``(k, j, i)``."""
    a = np.asarray(index, np.int64).reshape(-1, 3) + _HALF
    if len(a) and (a.min() < 0 or a.max() >= 2 * _HALF):
        raise InputError(ParamName("index"), f"voxel indices beyond +-{_HALF}")
    return (a[:, 2] << (2 * _BITS)) | (a[:, 1] << _BITS) | a[:, 0]


def _classes(occupancy: np.ndarray, occupied: float, free: float) -> np.ndarray:
    """0 occupied, 1 free, 2 unknown (int8) of listed voxels."""
    out = np.full(len(occupancy), 2, np.int8)
    out[occupancy > occupied] = 0
    out[occupancy < free] = 1
    return out


def _ratio(num: int, den: int) -> float | None:
    return None if den == 0 else float(num) / float(den)


def merged_truth(truth: VoxelMap, k: int) -> VoxelMap:
    """``truth`` on voxels ``k`` times its own: each the highest occupancy of the voxels it holds."""
    index = np.floor_divide(truth.index, k)
    keys = voxel_keys(index)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]]) if len(keys) else np.zeros(0, np.int64)
    occupancy = np.asarray(truth.occupancy, np.float32)[order]
    merged = np.maximum.reduceat(occupancy, first) if len(first) else occupancy
    return VoxelMap(truth.resolution * k, truth.method, index[order][first].astype(np.int32), merged, info=truth.info)


def compare3d(
    map: VoxelMap,  # noqa: A002 - the name the API documents
    truth: VoxelMap,
    *,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.25,
) -> dict:
    """The scores of ``map`` against ``truth`` (see the module's description).

    A map whose voxels are a whole factor k finer than the truth's is scored on the truth's
    voxels split in k^3 (each takes its parent's class; exact where the truth's boxes lie on its
    own voxel edges, as the built-in worlds do): ``truth_split`` is k, and the truth's counts are
    of split voxels.  A map a whole factor k coarser is scored on the truth merged k^3 voxels
    into one (:func:`merged_truth`: occupied where any of them is, as a voxel any return falls in
    is): ``truth_merged`` is k.

    Raises
    ------
    InputError
        The map's voxels are not a whole factor finer or coarser than the truth's (another
        lattice), or the thresholds are the wrong way round.
    """
    if not free_thresh < occupied_thresh:
        raise InputError(ParamName("free_thresh"), f"{free_thresh:g} must be below occupied_thresh {occupied_thresh:g}")
    ratio = truth.resolution / map.resolution
    merge = round(1.0 / ratio) if ratio < 1 else 1
    if merge > 1 and abs(1.0 / ratio - merge) <= 1e-9 / ratio:  # a coarser map: the truth merged to its voxels
        truth, ratio = merged_truth(truth, merge), 1.0
    split = round(ratio)
    if split < 1 or abs(ratio - split) > 1e-9 * ratio:
        raise InputError(
            ParamName("resolution"),
            f"the map's voxels are {map.resolution:g} m and the truth's {truth.resolution:g} m: "
            "a map compares with a truth whose voxels are its own, a whole multiple or a whole fraction of them",
        )
    tk, mk = voxel_keys(truth.index), voxel_keys(np.floor_divide(map.index, split))
    order = np.argsort(tk, kind="stable")
    tk = tk[order]
    t_cls = _classes(np.asarray(truth.occupancy)[order], occupied_thresh, free_thresh)
    m_occ = np.asarray(map.occupancy, np.float64)
    m_cls = _classes(m_occ, occupied_thresh, free_thresh)
    at = np.clip(np.searchsorted(tk, mk), 0, max(len(tk) - 1, 0))
    listed = (tk[at] == mk) if len(tk) else np.zeros(len(mk), bool)
    tc = np.where(listed, t_cls[at] if len(tk) else 2, 2)  # truth class of each map voxel
    confusion = {t: {m: 0 for m in CLASSES} for t in CLASSES}
    pairs = np.bincount(tc.astype(np.int64) * 3 + m_cls, minlength=9).reshape(3, 3)
    truth_counts = np.bincount(t_cls, minlength=3) * split**3
    for a, t in enumerate(CLASSES):
        for b, m in enumerate(CLASSES):
            confusion[t][m] = int(pairs[a, b])
    confusion["occupied"]["unknown"] = int(truth_counts[0] - pairs[0, 0] - pairs[0, 1])
    confusion["free"]["unknown"] = int(truth_counts[1] - pairs[1, 0] - pairs[1, 1])
    tp, fp, tn = int(pairs[0, 0]), int(pairs[1, 0]), int(pairs[1, 1])
    n_walls, n_free = int(truth_counts[0]), int(truth_counts[1])
    both = int(pairs[:2, :2].sum())
    rated = tc < 2
    fn = n_walls - tp
    map_occupied = int((m_cls == 0).sum())
    return {
        "method": map.method,
        "resolution": map.resolution,
        "truth_split": split,
        "truth_merged": merge,
        "accuracy": _ratio(tp + tn, both),
        "coverage": _ratio(both, n_walls + n_free),
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, n_walls),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "auc": roc_auc(m_occ[rated], tc[rated] == 0),
        "free_coverage": _ratio(tn, n_free),
        "false_occupied_free": fp,
        "false_occupied_beyond": map_occupied - tp - fp,
        "voxels": {
            "truth_occupied": n_walls,
            "truth_free": n_free,
            "map_listed": len(mk),
            "map_occupied": map_occupied,
            "map_free": int((m_cls == 1).sum()),
            "both_known": both,
            "true_occupied": tp,
            "true_free": tn,
            "false_occupied": fp,
            "false_free": int(pairs[0, 1]),
            "missed_occupied": fn,
            "auc_voxels": int(rated.sum()),
        },
        "confusion": confusion,
    }


def is_voxel_npz(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a voxel NPZ (a zip whose small ``format`` member says
    :data:`VOXEL_FORMAT`); False for anything else, readable or not."""
    try:
        with zipfile.ZipFile(path) as zf:
            info = zf.getinfo("format.npy")
            if info.file_size > 4096:
                return False
            with zf.open(info) as f:
                return str(np.lib.format.read_array(f, allow_pickle=False)) == VOXEL_FORMAT
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError, RuntimeError, NotImplementedError):
        return False


def compare3d_paths(
    maps: Sequence[str],
    truth: str,
    *,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.25,
    max_cells: int = MAX_CELLS,
) -> list[dict]:
    """:func:`compare3d` of every voxel NPZ in ``maps`` against the voxel NPZ ``truth``, each
    dict with its ``map`` and ``truth`` paths first (each file read within ``max_cells`` voxels).

    Raises
    ------
    InputError
        Naming a file that is a 2-D map among 3-D ones (or one that is not a voxel NPZ), or a
        map on another lattice.
    """
    paths = [truth, *maps]
    kinds = [is_voxel_npz(p) for p in paths]
    if not all(kinds):
        odd = paths[kinds.index(False)]
        three = paths[kinds.index(True)]
        if str(odd).lower().endswith(".npz") and not zipfile.is_zipfile(odd):
            raise InputError(odd, "is not a readable NPZ archive (no zip header)")
        raise InputError(odd, f"is not a 3-D voxel map ({VOXEL_FORMAT}) but {three} is: compare 3-D maps with 3-D")
    t = read_voxel_npz(truth, max_cells=max_cells)
    out = []
    for p in maps:
        try:
            m = read_voxel_npz(p, max_cells=max_cells)
            scores = compare3d(m, t, occupied_thresh=occupied_thresh, free_thresh=free_thresh)
        except InputError as err:
            raise InputError(p, err.problem) from None
        out.append({"map": p, "truth": truth, **scores})
    return out


def table3d(rows: list[dict]) -> str:
    """One line per map: path, method, then the scores (3 decimals; ``-`` undefined)."""
    keys = ("accuracy", "coverage", "precision", "recall", "f1", "auc", "free_coverage", "false_occupied_free")
    head = ["map", "method", "acc", "cov", "prec", "recall", "F1", "AUC", "free cov", "FO free"]
    text = lambda v: "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
    body = [[r["map"], r["method"], *(text(r[k]) for k in keys)] for r in rows]
    widths = [max(len(line[i]) for line in [head, *body]) for i in range(len(head))]
    return "\n".join(
        "  ".join(v.ljust(w) if i < 2 else v.rjust(w) for i, (v, w) in enumerate(zip(line, widths)))
        for line in [head, *body]
    )


def compare_voxels(map, truth, *, occupied_thresh: float = 0.65, free_thresh: float = 0.25) -> dict:  # noqa: A002
    """The scores of a voxel map against a voxel truth (each a :class:`VoxelMap` or a voxel NPZ's
    path), as ``certgrid compare MAP.npz --truth TRUTH.npz``: :func:`compare3d`."""

    def loaded(m):
        return m if isinstance(m, VoxelMap) else read_voxel_npz(os.fspath(m))

    return compare3d(loaded(map), loaded(truth), occupied_thresh=occupied_thresh, free_thresh=free_thresh)

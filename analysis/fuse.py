"""Certgrid maps of one calculus, read back from disk and combined into one map.

Maps of different sensors ([Moravec88] eq 15-17, [ChavezBendtsen] §4.1.2), or maps of parts
of one log built apart: for bayes, dempster and fuzzy the fused map of the parts
equals the map of the whole log to rounding.  Each map is checked as any input
is -- its calculus known and the same as the others', its origin unturned, its
cells on the first map's lattice, the parameters the fusion reads from it (bayes's
``prior``, fuzzy's ``safe_set``) valid, the layers it needs present and of its
shape -- then :func:`certgrid.fusion.mapfusion.fuse_maps` combines them by the
calculus's own rule.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable

import numpy as np

from certgrid.fusion import METHODS, models
from certgrid.fusion.mapfusion import embed, fuse_maps, result_of, union_grid
from certgrid.fusion.pipeline import MAX_CELLS
from certgrid.fusion.types import MapResult, check_value
from certgrid.readers.base import InputError, certgrid_version, file_digest
from certgrid.readers.mapfile import LatticeError, Map, as_map, background_of

from .errors import NotApplicable, ParameterError

__all__ = ["fuse_files", "RULES"]

#: bayes's map-combining rules: [Moravec88] eq 17, or [ChavezBendtsen] §4.1.2's threshold reinforcement then eq 9.
RULES = ("independent", "reinforce")


def fuse_files(
    maps: Iterable[Map | MapResult | str | os.PathLike],
    *,
    method: str | None = None,
    prior: float | None = None,
    rule: str | None = None,
    threshold: float | None = None,
    band: tuple[float, float] | None = None,
    max_cells: int = MAX_CELLS,
) -> MapResult:
    """One map of the calculus of ``maps`` (certgrid NPZ maps, any extents on one cell lattice).

    Parameters
    ----------
    maps : iterable of Map, MapResult or path
        Certgrid NPZ maps (paths are read in order), or maps built in memory (named ``map 1``,
        ``map 2``, ... in messages).
    method : str, optional
        The calculus the maps must be of [default: the first map's].
    prior : float, optional
        bayes: the prior P(o) of [Moravec88] eq 17, in (0, 1) [default: the one the maps store,
        which must then agree].
    rule : {"independent", "reinforce"}, optional
        bayes: [Moravec88] eq 17 [default], or [ChavezBendtsen] §4.1.2's threshold reinforcement then eq 9.
    threshold : float, optional
        reinforce: probabilities above this become 1 ([ChavezBendtsen] eq 8) [default: 0.7].
    band : (float, float), optional
        reinforce: probabilities inside [low, high] become 0.5 ([ChavezBendtsen] eq 8) [default: (0.3, 0.7)].
    max_cells : int
        Refuse maps whose covering grid would have more cells than this.

    Returns
    -------
    MapResult
        On the grid covering every map; its ``info`` holds the version, the inputs with
        their SHA-256, ``"fusion": "maps"``, the parameters and the rule.

    Raises
    ------
    NotApplicable
        ``prior``, ``rule``, ``threshold`` or ``band`` for maps that are not bayes maps;
        ``threshold`` or ``band`` without ``rule="reinforce"``.
    LatticeError
        A map whose origin is turned, or whose cells do not lie on the first map's.
    InputError
        A map that is not a certgrid NPZ, of an unknown or another calculus, with stored
        parameters or layers the fusion cannot use; maps whose calculus does not combine.
    ParameterError
        A parameter out of its range; maps with different priors and no ``prior``; a
        covering grid over ``max_cells``.
    """
    given = [
        k for k, v in (("prior", prior), ("rule", rule), ("threshold", threshold), ("band", band)) if v is not None
    ]
    _check_options(method, prior, rule, threshold, band, max_cells)
    reinforce_only = [k for k in given if k in ("threshold", "band")]
    if reinforce_only and rule != "reinforce":
        raise NotApplicable("", f"`{reinforce_only[0]}` needs `rule` reinforce")
    loaded = [_as_map(m, k, max_cells) for k, m in enumerate(maps, 1)]
    if not loaded:
        raise ParameterError("", "`maps`: no map to fuse")
    where = [m.path for m in loaded]
    for m in loaded:
        if m.method not in METHODS:
            raise InputError(m.path, f"is a map of an unknown method '{m.method}'")
    name = method or loaded[0].method
    for m in loaded:
        if m.method != name:
            kinds = ", ".join(sorted({m.method for m in loaded}))
            raise InputError(m.path, f"is a {m.method} map, not {name} (maps: {kinds})")
    if name != "bayes" and given:
        raise NotApplicable(where[0], f"`{given[0]}` only applies to bayes maps; the maps are {name} maps")
    for m in loaded:
        if abs(m.origin[2]) > 1e-12:
            raise LatticeError(m.path, f"origin yaw {m.origin[2]:g} is not 0: fused maps are written unrotated", "yaw")
    results = [result_of(m) for m in loaded]
    grid = union_grid([r.grid for r in results], where)
    if grid.width * grid.height > max_cells:
        raise ParameterError(
            where[0],
            f"the grid covering {', '.join(where)} would be {grid.width:,} x "
            f"{grid.height:,} = {grid.width * grid.height:,} cells, over `max_cells` "
            f"{max_cells:,} (are they maps of one place?)",
        )
    calculus = METHODS[name]
    params = dict(loaded[0].params)
    if name == "bayes":
        priors = {stored(calculus, "prior", m.params, m.path) for m in loaded}
        if prior is not None:
            params["prior"] = prior
        elif len(priors) > 1:
            raise ParameterError(
                where[0], f"the maps were built with different priors ({sorted(priors)}); say which with `prior`"
            )
        else:
            params["prior"] = priors.pop()
    if name == "fuzzy":
        params["safe_set"] = stored(calculus, "safe_set", params, where[0])
    rules = {}
    if name == "bayes":
        rules = {
            "rule": rule or "independent",
            "threshold": 0.7 if threshold is None else threshold,
            "band": (0.3, 0.7) if band is None else tuple(band),
        }
    check_layers(calculus, params, loaded)
    result = fuse_maps(calculus, results, params, where, **rules)
    result.info.update(
        {
            "version": certgrid_version(),
            "inputs": [_input(p) for p in where],
            "fusion": "maps",
            "parameters": params,
            "rule": rules or calculus.combining,
        }
    )
    result.info["warnings"] = fuse_warnings(loaded, results, grid, result.info["inputs"], rules.get("rule"))
    return result


def fuse_warnings(maps: list[Map], results: list[MapResult], grid, inputs: list[dict], rule: str | None) -> list[str]:
    """What makes a fused map suspect: one map given twice (its evidence counted twice), and for bayes
    maps summed by [Moravec88] eq 17, cells where a laser scan's clamp was met (clamped updates do not
    add: time windows of one log fused are not the map one build gives)."""
    out = []
    digests = [i.get("sha256") for i in inputs]
    twice = [i["path"] for k, i in enumerate(inputs) if i.get("sha256") and i["sha256"] in digests[:k]]
    if twice:
        out.append(f"{twice[0]} is the same map as one before it (one SHA-256): its evidence is counted twice")
    clamped = clamped_cells(maps, results, grid) if maps[0].method == "bayes" and rule == "independent" else 0
    if clamped:
        out.append(
            f"{clamped:,} of the fused map's cells met a laser scan's clamp (clamp_min, clamp_max) in a map, and "
            "clamped updates do not add: if the maps are time windows of one log, the fused map is not the "
            "one a single build gives (a build with --parts merges them exactly)"
        )
    return out


def clamped_cells(maps: list[Map], results: list[MapResult], grid) -> int:
    """The cells of ``grid`` (covering the bayes ``maps``, ``results`` their MapResults) where a map's
    log-odds lie at a laser or point scan's clamp bound, logit(clamp_min) or logit(clamp_max) (each map's,
    by sensor where they differ): a clamp was met there, so the maps' evidence does not simply add
    ([Moravec88] eq 17 sums it)."""
    anywhere = np.zeros(grid.shape, bool)
    for m, r in zip(maps, results):
        by_sensor = [v for v in m.params.values() if isinstance(v, dict)] or [m.params]
        bounds = {b for p in by_sensor for k in ("clamp_min", "clamp_max") if (b := p.get(k)) is not None}
        log_odds = m.layers.get("log_odds")
        if not bounds or log_odds is None:
            continue
        at = np.zeros(log_odds.shape, bool)
        for b in bounds:
            at |= np.abs(log_odds - float(models.logit(float(b)))) <= 1e-9
        anywhere |= embed(dataclasses.replace(r, observed=at & m.observed), grid, {}).observed
    return int(np.count_nonzero(anywhere))


def _as_map(m, k: int, max_cells: int) -> Map:
    """A map to fuse: read from a path (within ``max_cells``), given, or (a MapResult built in memory) seen as one."""
    if not isinstance(m, MapResult):
        return as_map(m, "npz", max_cells=max_cells)
    return map_of_result(m, f"map {k}")


def map_of_result(m: MapResult, name: str) -> Map:
    """A map built in memory seen as the :class:`Map` its NPZ would read back as, named ``name``."""
    g = m.grid
    params = dict(m.info.get("parameters", {}))
    background = background_of(m.method, params)
    observed = np.asarray(m.observed, bool)
    occupancy = np.where(observed, np.asarray(m.occupancy, np.float64), background)
    layers = {k: v for k, v in m.layers.items() if v.shape == observed.shape}
    yaw = float(m.info.get("origin_yaw", 0.0))
    return Map(
        name,
        "npz",
        m.method,
        occupancy,
        observed,
        g.resolution,
        (g.origin_x, g.origin_y, yaw),
        params,
        background,
        None,
        layers,
    )


def _input(where: str) -> dict:
    """The report's entry for one input: a file with its digest, or a map given in memory."""
    if os.path.isfile(where):
        return {"path": where, "format": "certgrid npz", **file_digest(where)}
    return {"path": where, "format": "in memory"}


def _check_options(method, prior, rule, threshold, band, max_cells) -> None:
    """A ParameterError for an option outside its range."""
    if method is not None and method not in METHODS:
        raise ParameterError("", f"`method` must be one of {', '.join(sorted(METHODS))}, not {method!r}")
    if prior is not None and not (_number(prior) and 0.0 < prior < 1.0):
        raise ParameterError("", f"`prior` must be a number between 0 and 1 (both excluded), not {prior!r}")
    if rule is not None and rule not in RULES:
        raise ParameterError("", f"`rule` must be one of {', '.join(RULES)}, not {rule!r}")
    if threshold is not None and not (_number(threshold) and 0.0 <= threshold <= 1.0):
        raise ParameterError("", f"`threshold` must be a number between 0 and 1, not {threshold!r}")
    if band is not None:
        lo, hi = band
        if not (_number(lo) and _number(hi) and 0.0 <= lo <= hi <= 1.0):
            raise ParameterError("", f"`band` must be (low, high) with 0 <= low <= high <= 1, not {band!r}")
    if isinstance(max_cells, bool) or not isinstance(max_cells, int) or max_cells < 1:
        raise ParameterError("", f"`max_cells` must be a whole number of at least 1, not {max_cells!r}")


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def stored(calculus, name: str, params: dict, path: str):
    """A parameter the fusion reads from a map's stored ones (its default if absent), checked as a
    config value is: a map file is input like any other."""
    spec = next(p for p in calculus.params if p.name == name)
    return check_value(spec, params.get(name, spec.default_for(None)), f"{path}: its parameters")


def check_layers(calculus, params: dict, loaded: list[Map]) -> None:
    """An InputError naming the map whose file holds a layer the fusion needs in a shape other than
    its occupancy's (a map keeps only grid-shaped layers, so it would seem missing)."""
    if calculus.combining is None:
        return  # fuse_maps says why such maps cannot be combined
    for m in loaded:
        missing = [k for k in calculus.neutral(params) if k not in m.layers]
        if not missing or not os.path.isfile(m.path):
            continue
        with np.load(m.path, allow_pickle=False) as z:
            odd = [(k, z[k].shape) for k in missing if k in z.files]
        if odd:
            key, shape = odd[0]
            raise InputError(m.path, f"layer '{key}' has shape {shape}, not the map's {m.shape}")

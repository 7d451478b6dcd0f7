"""What ``certgrid build --3d`` writes for a log's voxel grid, and the build that makes it.

``STEM.npz`` (the voxel NPZ, ``certgrid-voxels-1``) and ``STEM.bt`` (OctoMap's binary tree) with
``-f npz``; ``STEM.pgm`` / ``STEM.yaml`` (the 2-D projection over the ``z_min`` / ``z_max`` band,
for map_server) with ``pgm``; ``STEM.png`` (the height map) and ``STEM-slices.png`` (the
horizontal slices) with ``png``; ``STEM.json`` (the report, with the other files' SHA-256) with
``json``.  All written together through :func:`certgrid.readers.atomic.write_outputs`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

from certgrid.fusion.build3d import build_log_3d
from certgrid.fusion.jobs import Job
from certgrid.fusion.options import BuildOptions
from certgrid.fusion.types import VoxelMap
from certgrid.readers import atomic

from . import mapserver
from .npz import npz_bytes
from .octomap import bt_bytes
from .report import SCHEMA, _plain
from .voxels import height_png, project_2d, slices_png, voxel_arrays

__all__ = ["SUFFIXES", "output_paths_3d", "render_3d", "build_3d"]

#: Each format's files for a 3-D map.
SUFFIXES = {"npz": (".npz", ".bt"), "pgm": (".pgm", ".yaml"), "png": (".png", "-slices.png"), "json": (".json",)}


def output_paths_3d(stem: str, formats: list[str]) -> list[str]:
    """The files a 3-D build writes for ``formats``."""
    return [stem + suffix for f in formats for suffix in SUFFIXES.get(f, ())]


def report_3d(vmap: VoxelMap, outputs: dict, thresholds: mapserver.Thresholds) -> bytes:
    """The JSON report of a voxel grid: its ``info``, the voxel classes at ``thresholds`` and the outputs."""
    occ = vmap.occupancy
    doc = {
        "schema": SCHEMA,
        "kind": "voxels",
        "certgrid": vmap.info.get("version"),
        "method": vmap.method,
        "resolution": vmap.resolution,
        **{k: v for k, v in vmap.info.items() if k not in ("version", "method", "resolution")},
        "voxels": {
            "observed": int(len(occ)),
            "occupied": int((occ > thresholds.occupied).sum()),
            "free": int((occ < thresholds.free).sum()),
            "allocated": int(vmap.allocated),
        },
        "thresholds": {"occupied": thresholds.occupied, "free": thresholds.free},
        "outputs": outputs,
    }
    return (json.dumps(_plain(doc), indent=2, default=str) + "\n").encode()


def render_3d(
    vmap: VoxelMap,
    stem: str,
    formats: list[str],
    *,
    thresholds: mapserver.Thresholds = mapserver.Thresholds(),
    pgm_mode: str = "trinary",
    z_band: tuple[float | None, float | None] = (None, None),
) -> dict[str, bytes]:
    """Every output's bytes, by path (see the module docstring); the JSON report last."""
    out: dict[str, bytes] = {}
    if "npz" in formats:
        out[stem + ".npz"] = npz_bytes(voxel_arrays(vmap))
        out[stem + ".bt"] = bt_bytes(vmap)
    if "pgm" in formats:
        flat = project_2d(vmap, *z_band)
        out[stem + ".pgm"], out[stem + ".yaml"] = mapserver.render(
            flat, os.path.basename(stem) + ".pgm", thresholds, pgm_mode
        )
    if "png" in formats:
        out[stem + ".png"] = height_png(vmap)
        out[stem + "-slices.png"] = slices_png(vmap)
    if "json" in formats:
        hashes = {p: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)} for p, b in out.items()}
        out[stem + ".json"] = report_3d(vmap, hashes, thresholds)
    return out


def build_3d(
    job: Job,
    options: BuildOptions,
    overwrite: bool = False,
    *,
    formats: list[str],
    thresholds: mapserver.Thresholds = mapserver.Thresholds(),
    pgm_mode: str = "trinary",
    png_style: str = "gray",
) -> str:
    """Build the voxel grid of ``job.log`` with ``job.method`` and write its files at ``job.stem``
    (each checked before any work); the summary line of what was built and written.  ``png_style`` is the 2-D build's
    option, taken and not used: a voxel grid's pictures are its height map and slices."""
    stem = job.stem
    atomic.check_targets(output_paths_3d(stem, formats), overwrite=overwrite)
    vmap = build_log_3d(job.log, dataclasses.replace(options, method=job.method))
    files = render_3d(vmap, stem, formats, thresholds=thresholds, pgm_mode=pgm_mode, z_band=vmap.info["band"])
    atomic.write_outputs(files, overwrite=overwrite)
    i, r = vmap.info, vmap.info["readings"]
    config = f", config {i['config']['path']}" if i.get("config") else ""
    return (
        f"{i['inputs'][0]['path']}: {vmap.method} 3-D grid at {vmap.resolution:g} m{config}, "
        f"{r['used']} of {r['total']} readings used, {len(vmap.index):,} voxels observed "
        f"({vmap.allocated:,} allocated, {i['kernel']} kernel); "
        f"wrote {', '.join(files)}"
    )

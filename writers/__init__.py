"""Writers: each turns a MapResult into the bytes of one output format.

``write_outputs`` renders every requested format in memory, then writes
each to a temporary file in the target folder and renames them all into
place, so a failed run leaves no partial or corrupt file and never touches
a file the user already has unless ``overwrite`` was asked for.
"""
from __future__ import annotations

import hashlib
import os
import tempfile


from certgrid.fusion.types import MapResult
from certgrid.readers.base import InputError

from . import mapserver, npz, picture, report

__all__ = ["FORMATS", "Thresholds", "classify", "output_paths", "check_outputs", "write_outputs"]

Thresholds = mapserver.Thresholds
classify = mapserver.classify

#: format name -> file suffixes it writes
FORMATS = {"pgm": (".pgm", ".yaml"), "png": (".png",), "npz": (".npz",), "json": (".json",)}


def output_paths(stem: str, formats: list[str], layers: tuple[str, ...] = ()) -> list[str]:
    """Every file a build writes; ``layers``: the extra ``STEM.LAYER.png`` pictures of ``--png-style layers``."""
    paths = [stem + suffix for f in formats for suffix in FORMATS[f]]
    if "png" in formats:
        paths += [f"{stem}.{name}.png" for name in layers]
    return paths


def check_outputs(paths: list[str], overwrite: bool) -> None:
    """Fail before any work if an output exists (without ``overwrite``) or
    its folder is missing."""
    for path in paths:
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise InputError(path, f"output folder {folder} does not exist")
        if os.path.exists(path) and not overwrite:
            raise InputError(path, "already exists (use --overwrite to replace it)")


def render(result: MapResult, stem: str, formats: list[str], *, thresholds: Thresholds,
           pgm_mode: str = "trinary", png_style: str = "gray") -> dict[str, bytes]:
    """Every output's bytes, by path; the JSON report last, with the others' hashes.

    ``png_style="layers"`` adds one picture per layer of the calculus.
    """
    name = os.path.basename(stem)
    out: dict[str, bytes] = {}
    if "pgm" in formats:
        pgm, yaml = mapserver.render(result, name + ".pgm", thresholds, pgm_mode)
        out[stem + ".pgm"], out[stem + ".yaml"] = pgm, yaml
    if "png" in formats:
        out[stem + ".png"] = picture.render(result)
        if png_style == "layers":
            for name, data in picture.render_layers(result).items():
                out[f"{stem}.{name}.png"] = data
            for group, part in result.groups.items():  # --fusion sensor: each group's map too
                out[f"{stem}.group-{group}.png"] = picture.render(part)
                for name, data in picture.render_layers(part).items():
                    out[f"{stem}.group-{group}.{name}.png"] = data
    if "npz" in formats:
        out[stem + ".npz"] = npz.render(result)
        if result.snapshots:
            out[stem + ".snapshots.npz"] = npz.render_snapshots(result)
    if "png" in formats and result.snapshots:
        for k, (_, snap) in enumerate(result.snapshots, 1):
            out[f"{stem}.snapshot-{k:04d}.png"] = picture.render(snap)
    if "json" in formats:
        hashes = {p: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)} for p, b in out.items()}
        out[stem + ".json"] = report.render(result, hashes, thresholds, pgm_mode, png_style)
    return out


def write_outputs(files: dict[str, bytes], overwrite: bool) -> None:
    """Atomically put every file in place: all temporaries first, then renames."""
    staged = []
    try:
        for path, data in files.items():
            if os.path.exists(path) and not overwrite:
                raise InputError(path, "already exists (use --overwrite to replace it)")
            fd, tmp = tempfile.mkstemp(prefix=".certgrid-", suffix=".tmp",
                                       dir=os.path.dirname(os.path.abspath(path)))
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        for tmp, path in staged:
            os.replace(tmp, path)
    except OSError as err:
        raise InputError(err.filename or "output", f"cannot write ({err.strerror})") from None
    finally:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)

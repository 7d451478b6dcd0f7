"""Writers: each turns a MapResult into the bytes of one output format.

``render`` renders every requested format in memory; ``write_outputs`` writes
each to a temporary file in the target folder and renames them all into
place, all or none (:mod:`certgrid.readers.atomic`), so a failed run leaves no
partial, corrupt or mixed set of files and never touches a file the user
already has unless ``overwrite`` was asked for.

The PNG writer (and so Pillow) is imported only when a picture is rendered.
"""

from __future__ import annotations

import glob
import hashlib
import importlib
import os

from certgrid.fusion.types import MapResult
from certgrid.readers import atomic

from . import mapserver, npz, report

__all__ = ["FORMATS", "Thresholds", "classify", "output_paths", "check_outputs", "write_outputs", "render", "save_map"]

Thresholds = mapserver.Thresholds
classify = mapserver.classify

#: format name -> file suffixes it writes
FORMATS = {"pgm": (".pgm", ".yaml"), "png": (".png",), "npz": (".npz",), "json": (".json",)}


def output_paths(
    stem: str, formats: list[str], layers: tuple[str, ...] = (), groups: tuple[str, ...] = (), snapshots: bool = False
) -> list[str]:
    """Every file a build writes, as far as it is known before the build: ``layers``, the extra
    ``STEM.LAYER.png`` pictures of ``--png-style layers``; ``groups``, the sensor groups whose
    ``STEM.group-NAME.png`` (and layer pictures) it adds; ``snapshots``, ``STEM.snapshots.npz``
    and the PNG frames ``STEM.snapshot-NNNN.png``, whose number is known only after the build:
    the frames that exist already are given."""
    paths = [stem + suffix for f in formats for suffix in FORMATS[f]]
    if "npz" in formats and snapshots:
        paths.append(stem + ".snapshots.npz")
    if "png" in formats:
        paths += [f"{stem}.{name}.png" for name in layers]
        for group in groups:
            paths += [f"{stem}.group-{group}.png"] + [f"{stem}.group-{group}.{name}.png" for name in layers]
        if snapshots:
            paths += sorted(glob.glob(glob.escape(stem) + ".snapshot-[0-9][0-9][0-9][0-9].png"))
    return paths


def check_outputs(paths: list[str], overwrite: bool) -> None:
    """Fail before any work if an output exists (without ``overwrite``), is a folder, or
    its folder is missing (:func:`certgrid.readers.atomic.check_targets`).

    Raises
    ------
    InputError
        Naming the first output that may not be written.
    """
    atomic.check_targets(paths, overwrite=overwrite)


def _picture():
    """The PNG writer, imported when a picture is asked for (it imports Pillow)."""
    return importlib.import_module(f"{__name__}.picture")


def render(
    result: MapResult,
    stem: str,
    formats: list[str],
    *,
    thresholds: Thresholds,
    pgm_mode: str = "trinary",
    png_style: str = "gray",
) -> dict[str, bytes]:
    """Every output's bytes, by path; the JSON report last, with the others' hashes.

    ``png_style="layers"`` adds one picture per layer of the calculus.
    """
    name = os.path.basename(stem)
    out: dict[str, bytes] = {}
    if "pgm" in formats:
        pgm, yaml = mapserver.render(result, name + ".pgm", thresholds, pgm_mode)
        out[stem + ".pgm"], out[stem + ".yaml"] = pgm, yaml
    picture = _picture() if "png" in formats else None
    if picture is not None:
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
    if picture is not None and result.snapshots:
        for k, (_, snap) in enumerate(result.snapshots, 1):
            out[f"{stem}.snapshot-{k:04d}.png"] = picture.render(snap)
    if "json" in formats:
        hashes = {p: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)} for p, b in out.items()}
        out[stem + ".json"] = report.render(result, hashes, thresholds, pgm_mode, png_style)
    return out


def write_outputs(files: dict[str, bytes], overwrite: bool) -> None:
    """Put every file in place, all or none (:func:`certgrid.readers.atomic.write_outputs`).

    Each file is staged beside its target; then each existing target is moved aside to a
    backup and the staged file renamed in.  If anything fails (or a signal arrives) the
    new files are removed and the backups renamed back, so the user's files end as they
    were; errors name the target, never a temporary.  A new file gets the mode ``open()``
    would give it (0o666 less the umask); a replaced file keeps its own.

    Raises
    ------
    InputError
        An output may not be written (as :func:`check_outputs` says), or writing or
        renaming one failed: ``PATH: cannot write (reason)``.
    """
    atomic.write_outputs(files, overwrite=overwrite)


def save_map(
    result: MapResult,
    stem: str,
    formats: tuple[str, ...] = tuple(FORMATS),
    *,
    overwrite: bool = False,
    thresholds: Thresholds = Thresholds(),
    pgm_mode: str = "trinary",
    png_style: str = "gray",
) -> list[str]:
    """Render ``result`` and write its outputs ``STEM.pgm``, ``STEM.yaml``, ``STEM.png`` ... all or none.

    Parameters
    ----------
    result : MapResult
        A map from :func:`certgrid.build_map` (or a fuse, or a match's resampled map).
    stem : str
        Path stem of the outputs; its folder must exist.
    formats : tuple of str
        Any of ``pgm`` (PGM + map_server YAML), ``png``, ``npz``, ``json`` (the report).
    overwrite : bool
        Replace outputs that exist; without it an existing output is an error and nothing is written.
    thresholds, pgm_mode, png_style
        As ``certgrid build``'s ``--occupied-thresh``/``--free-thresh``, ``--pgm-mode`` and ``--png-style``.

    Returns
    -------
    list of str
        The paths written.
    """
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"unknown output format {unknown[0]!r} (formats: {', '.join(FORMATS)})")
    files = render(result, stem, list(formats), thresholds=thresholds, pgm_mode=pgm_mode, png_style=png_style)
    check_outputs(list(files), overwrite)
    write_outputs(files, overwrite)
    return list(files)

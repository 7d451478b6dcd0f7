"""``certgrid compare MAP... --truth TRUTH``: score maps against a ground-truth map
(:func:`certgrid.analysis.compare.compare_maps`)."""

from __future__ import annotations

import json

import click
import numpy as np

from certgrid import writers
from certgrid.analysis.compare import compare_maps, compare_picture
from certgrid.analysis.compare3d import compare3d_paths, is_voxel_npz, table3d
from certgrid.readers.base import InputError
from certgrid.readers.mapfile import LatticeError, load_map

from . import maps as mapcli
from . import options
from .common import certgrid_version

__all__ = ["compare", "format_table"]

COLUMNS = [
    ("accuracy", "acc"),
    ("precision", "prec"),
    ("recall", "recall"),
    ("f1", "F1"),
    ("auc", "AUC"),
    ("free_coverage", "free cov"),
    ("false_occupied_free", "FO free"),
    ("false_occupied_beyond", "FO beyond"),
    ("wall_distance_max", "d max"),
    ("wall_distance_mean", "d mean"),
    ("mahalanobis_cells", "occ cells"),
    ("mahalanobis_mean", "D2 mean"),
    ("mahalanobis_variance", "D2 var"),
    ("mahalanobis_gap", "D2 gap"),
]


def _cell_text(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def format_table(rows: list[dict]) -> str:
    """One line per map: its path and method, then every metric (3 decimals; ``-`` undefined)."""
    header = ["map", "method"] + [title for _, title in COLUMNS]
    body = [[r["map"], r["method"]] + [_cell_text(r[key]) for key, _ in COLUMNS] for r in rows]
    widths = [max(len(line[i]) for line in [header] + body) for i in range(len(header))]
    fmt = lambda line: "  ".join(
        v.ljust(w) if i < 2 else v.rjust(w)  # noqa: E731
        for i, (v, w) in enumerate(zip(line, widths))
    )
    return "\n".join([fmt(header)] + [fmt(line) for line in body])


@click.command()
@click.argument("maps", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "--truth",
    "truth_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Ground-truth map: certgrid .npz or map_server .yaml.",
)
@click.option(
    "--truth-resample",
    is_flag=True,
    help="Coarsen a truth whose cells are a whole factor finer than a map's (occupied if any "
    "fine cell is, free if none is occupied and one is free).",
)
@options.thresholds("NPZ occupancy")
@click.option("--json", "as_json", is_flag=True, help="Print JSON: the truth and one object per map.")
@click.option("--picture", type=click.Path(dir_okay=False), help="Write a PNG: truth and maps side by side.")
@options.overwrite("an existing --picture file")
@options.quiet("No 'wrote' line on stderr.")
@options.max_cells("Refuse a map file of more cells than this, before reading its cells.")
def compare(
    maps, truth_path, truth_resample, occupied_thresh, free_thresh, as_json, picture, overwrite, quiet, max_cells
):
    """Score each MAP (certgrid .npz or map_server .yaml) against a ground-truth map.

    \b
      certgrid compare maps/bayes/run.npz maps/fuzzy/run.npz --truth world.yaml
      certgrid compare out/corridor.npz --truth sample_logs/corridor_world.yaml --truth-resample --json
    """
    if any(is_voxel_npz(p) for p in (truth_path, *maps)):  # 3-D: voxel maps against voxel truth
        with mapcli.map_errors(truth_path):
            bounds = dict(occupied_thresh=occupied_thresh, free_thresh=free_thresh, max_cells=max_cells)
            rows = compare3d_paths(maps, truth_path, **bounds)
        if picture:
            raise click.UsageError("--picture draws 2-D maps; these are voxel maps")
        click.echo(json.dumps({"truth": truth_path, "maps": rows}, indent=2) if as_json else table3d(rows))
        return
    with mapcli.map_errors(truth_path):
        if picture:
            writers.check_outputs([picture], overwrite)
        truth = load_map(truth_path, max_cells=max_cells)
        try:
            scores = compare_maps(
                maps,
                truth,
                occupied_thresh=occupied_thresh,
                free_thresh=free_thresh,
                truth_resample=truth_resample,
                max_cells=max_cells,
            )
        except LatticeError as err:
            if err.reason != "resolution" or truth_resample:
                raise
            raise InputError(
                err.where,
                f"{err.problem} ({truth_path}); --truth-resample coarsens a truth that is a whole factor finer",
            ) from None
        if picture:
            writers.write_outputs({picture: compare_picture(truth, scores)}, overwrite)
    classes = truth.classes(occupied_thresh, free_thresh)
    occupied, free = int(np.count_nonzero(classes == 100)), int(np.count_nonzero(classes == 0))
    rows = [s.to_dict() for s in scores]
    if as_json:
        doc = {"schema": mapcli.SCHEMA, "version": certgrid_version(), "truth": truth_path}
        doc["truth_cells"] = {"occupied": occupied, "free": free}
        doc["thresholds"] = {"occupied": occupied_thresh, "free": free_thresh}
        doc["maps"] = rows
        click.echo(json.dumps(doc, indent=2))
    else:
        resampled = sorted(
            {
                f"; coarsened x{r['truth_resample']} for {r['resolution']:g} m maps"
                for r in rows
                if r["truth_resample"] > 1
            }
        )
        click.echo(
            f"truth: {truth_path} ({truth.shape[0]} x {truth.shape[1]} cells of {truth.resolution:g} m; "
            f"{occupied} occupied, {free} free)" + "".join(resampled)
        )
        click.echo(format_table(rows))
    if picture and not quiet:
        click.echo(f"wrote {picture}", err=True)

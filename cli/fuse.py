"""``certgrid fuse`` (:func:`certgrid.analysis.fuse.fuse_files`): maps of different sensors ([Moravec88] eq
15-17, [ChavezBendtsen] §4.1.2), or of time windows of one log built apart: one build's map where the
updates add (sonar; dempster, fuzzy), not where a laser scan's clamp was met (a warning says so)."""

from __future__ import annotations

import click

from certgrid import writers
from certgrid.analysis.errors import NotApplicable
from certgrid.analysis.fuse import fuse_files
from certgrid.fusion import METHODS
from certgrid.readers.base import InputError
from certgrid.readers.mapfile import LatticeError

from . import maps as mapcli
from . import options
from .common import Finite, flag_words, output_stem

__all__ = ["fuse"]

ON_CELLS_HINT = " (certgrid match A B --apply puts a map on another's cells)"


def parse_band(ctx, param, value):
    try:
        lo, hi = (float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter("expected LOW,HIGH probabilities") from None
    if not 0 <= lo <= hi <= 1:
        raise click.BadParameter("expected 0 <= LOW <= HIGH <= 1")
    return lo, hi


@click.command()
@click.argument("maps", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "-m", "--method", type=click.Choice(sorted(METHODS)), help="Calculus the maps must be of [default: theirs]."
)
@click.option(
    "--prior",
    type=Finite(0, 1, min_open=True, max_open=True),
    help="bayes: the prior P(o) of eq 17 [default: the one stored in the maps].",
)
@click.option(
    "--rule",
    type=click.Choice(["independent", "reinforce"]),
    default="independent",
    show_default=True,
    help="bayes: [Moravec88] eq 17, or [ChavezBendtsen] §4.1.2's threshold reinforcement then eq 9.",
)
@click.option(
    "--threshold",
    type=Finite(0, 1),
    default=0.7,
    show_default=True,
    help="reinforce: probabilities above this become 1 ([ChavezBendtsen] eq 8).",
)
@click.option(
    "--band",
    default="0.3,0.7",
    show_default=True,
    callback=parse_band,
    metavar="LOW,HIGH",
    help="reinforce: probabilities inside become 0.5 ([ChavezBendtsen] eq 8).",
)
@click.option(
    "-o",
    "--output",
    required=True,
    metavar="STEM",
    help="Path stem of the outputs (fused -> fused.pgm ...), or a folder ending in / (FOLDER/fused.pgm ...).",
)
@options.map_outputs
@options.thresholds()
@options.max_cells("Refuse maps whose covering grid would have more cells than this.")
@options.quiet()
@click.pass_context
def fuse(
    ctx,
    maps,
    method,
    prior,
    rule,
    threshold,
    band,
    output,
    formats,
    overwrite,
    pgm_mode,
    png_style,
    occupied_thresh,
    free_thresh,
    max_cells,
    quiet,
):
    """Combine certgrid NPZ maps of one calculus (sensors apart, or parts of one log) into one map.

    \b
      certgrid fuse sonar.npz vision.npz --method bayes --prior 0.125 -o fused
      certgrid fuse part1.npz part2.npz part3.npz -o whole
    """
    stem, note = output_stem(output, "fused")
    given = {
        name: value
        for name, value in (("prior", prior), ("rule", rule), ("threshold", threshold), ("band", band))
        if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT
    }
    with mapcli.map_errors(maps[0]):
        try:
            result = fuse_files(maps, method=method, max_cells=max_cells, **given)
        except NotApplicable as err:
            raise click.UsageError(err.worded(mapcli.flag_names())) from None
        except LatticeError as err:
            raise InputError(err.where, err.problem + ON_CELLS_HINT) from None
        name = result.method
        layers = tuple(METHODS[name].layers_doc) if png_style == "layers" else ()
        writers.check_outputs(writers.output_paths(stem, formats, layers), overwrite)
        files = writers.render(
            result,
            stem,
            formats,
            thresholds=writers.Thresholds(occupied_thresh, free_thresh),
            pgm_mode=pgm_mode,
            png_style=png_style,
        )
        writers.write_outputs(files, overwrite)
    for warning in result.info.get("warnings", ()):
        click.echo(f"certgrid: warning: {flag_words(warning, ('parts',))}", err=True)
    if not quiet:
        click.echo(
            f"fused {len(maps)} {name} map{'s' * (len(maps) > 1)} ({result.grid.width} x {result.grid.height} cells); "
            f"wrote {', '.join(files)}" + (f" ({note})" if note else ""),
            err=True,
        )

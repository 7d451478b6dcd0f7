"""``certgrid fuse``: combine certgrid maps of one calculus into one map.

Maps of different sensors (seed 000 eq 15-17, 004 §4.1.2), or maps of parts
of one log built apart: for bayes, dempster and fuzzy the fused map of the
parts equals the map of the whole log to rounding.
"""
from __future__ import annotations

import os

import click

from certgrid import writers
from certgrid.fusion import METHODS
from certgrid.fusion.mapfusion import fuse_maps
from certgrid.readers.base import InputError
from certgrid.writers import npz

from .common import Finite, certgrid_version, file_digest, parse_formats, readable_errors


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
@click.option("-m", "--method", type=click.Choice(sorted(METHODS)), help="Calculus the maps must be of [default: theirs].")
@click.option("--prior", type=Finite(0, 1, min_open=True, max_open=True),
              help="bayes: the prior P(o) of eq 17 [default: the one stored in the maps].")
@click.option("--rule", type=click.Choice(["independent", "reinforce"]), default="independent", show_default=True,
              help="bayes: 000 eq 17, or 004 §4.1.2's threshold reinforcement then eq 9.")
@click.option("--threshold", type=Finite(0, 1), default=0.7, show_default=True,
              help="reinforce: probabilities above this become 1 (004 eq 8).")
@click.option("--band", default="0.3,0.7", show_default=True, callback=parse_band, metavar="LOW,HIGH",
              help="reinforce: probabilities inside become 0.5 (004 eq 8).")
@click.option("-o", "--output", required=True, metavar="STEM", help="Path stem of the outputs (fused -> fused.pgm ...).")
@click.option("-f", "--format", "formats", default="pgm,png,npz,json", show_default=True, callback=parse_formats,
              help="Comma list of pgm (PGM + YAML), png, npz, json.")
@click.option("--overwrite", is_flag=True, help="Replace output files that already exist.")
@click.option("--pgm-mode", type=click.Choice(["trinary", "scale"]), default="trinary", show_default=True)
@click.option("--png-style", type=click.Choice(["gray", "layers"]), default="gray", show_default=True)
@click.option("--occupied-thresh", type=Finite(0, 1), default=0.65, show_default=True)
@click.option("--free-thresh", type=Finite(0, 1), default=0.25, show_default=True)
@click.option("-q", "--quiet", is_flag=True, help="No summary on stderr.")
def fuse(maps, method, prior, rule, threshold, band, output, formats, overwrite, pgm_mode, png_style,
         occupied_thresh, free_thresh, quiet):
    """Combine certgrid NPZ maps of one calculus (sensors apart, or parts of one log) into one map.

    \b
      certgrid fuse sonar.npz vision.npz --method bayes --prior 0.125 -o fused
      certgrid fuse part1.npz part2.npz part3.npz -o whole
    """
    if free_thresh >= occupied_thresh:
        raise click.BadParameter("must be below --occupied-thresh", param_hint="--free-thresh")
    stem = output[:-4] if output.endswith(".npz") else output
    with readable_errors():
        folder = os.path.dirname(stem)
        if folder and not os.path.isdir(folder):
            raise InputError(stem, f"output folder {folder} does not exist")
        loaded = [npz.load(path) for path in maps]
        kinds = {r.method for r, _ in loaded}
        unknown = [p for p, (r, _) in zip(maps, loaded) if r.method not in METHODS]
        if unknown:
            raise InputError(unknown[0], f"is a map of an unknown method '{loaded[maps.index(unknown[0])][0].method}'")
        name = method or loaded[0][0].method
        odd = [p for p, (r, _) in zip(maps, loaded) if r.method != name]
        if odd:
            raise InputError(odd[0], f"is a {loaded[maps.index(odd[0])][0].method} map, not {name} "
                             f"(maps: {', '.join(sorted(kinds))})")
        calculus = METHODS[name]
        params = dict(loaded[0][1])
        if name == "bayes":
            priors = {p.get("prior", 0.5) for _, p in loaded}
            if prior is not None:
                params["prior"] = prior
            elif len(priors) > 1:
                raise InputError(maps[0], f"the maps were built with different priors ({sorted(priors)}); "
                                 f"say which with --prior")
            else:
                params["prior"] = priors.pop()
        if name == "fuzzy":
            params.setdefault("safe_set", "conservative")
        rules = {"rule": rule, "threshold": threshold, "band": band} if name == "bayes" else {}
        result = fuse_maps(calculus, [r for r, _ in loaded], params, list(maps), **rules)
        result.info.update({
            "version": certgrid_version(),
            "inputs": [{"path": p, "format": "certgrid npz", **file_digest(p)} for p in maps],
            "fusion": "maps", "parameters": params,
            "rule": rules or calculus.combining,
        })
        layers = tuple(calculus.layers_doc) if png_style == "layers" else ()
        writers.check_outputs(writers.output_paths(stem, formats, layers), overwrite)
        files = writers.render(result, stem, formats, thresholds=writers.Thresholds(occupied_thresh, free_thresh),
                               pgm_mode=pgm_mode, png_style=png_style)
        writers.write_outputs(files, overwrite)
    if not quiet:
        click.echo(f"fused {len(maps)} {name} maps ({result.grid.width} x {result.grid.height} cells); "
                   f"wrote {', '.join(files)}", err=True)

"""``certgrid calibrate LOG...``: learn sensor model parameters from logs and write a config that
``certgrid build`` reads (:func:`certgrid.analysis.calibrate.calibrate` does the work)."""

from __future__ import annotations

import json

import click

from certgrid import writers
from certgrid.analysis.calibrate import MODELS
from certgrid.analysis.calibrate import calibrate as fit
from certgrid.fusion.options import BuildOptions
from certgrid.writers.report import SCHEMA

from . import maps, options
from .common import certgrid_version

__all__ = ["calibrate"]


@click.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(dir_okay=True))
@click.option("--truth", metavar="MAP", type=click.Path(dir_okay=False), help="A map of the place (YAML or NPZ).")
@click.option("--model", type=click.Choice(MODELS), default="quadratic", show_default=True, help="Sonar model.")
@click.option("-o", "--output", metavar="OUT.toml", required=True, help="The config to write.")
@options.overwrite("an existing OUT.toml")
@options.as_json()
@options.quiet("No summary on stderr.")
@options.log_reading
def calibrate(logs, truth, model, output, overwrite, as_json, quiet, **settings):
    """Learn sensor model parameters from LOGs and write them as a config for build.

    Against a --truth map the values are chosen by the maps they build (the AUC against the
    truth never falls); without one, the wedge model's error rates by [Moravec88]'s iteration.

    \b
      certgrid calibrate run.csv --truth world.yaml -o robot.toml
      certgrid calibrate runs/*.bag --model wedge -o robot.toml
      certgrid build run.csv --config robot.toml
    """
    if truth is None and model != "wedge":
        raise click.UsageError(
            "without --truth only the wedge model's rates are learnt: give --truth MAP or --model wedge"
        )
    with maps.map_errors(output):
        writers.check_outputs([output], overwrite)
        c = fit(logs, truth=truth, options=BuildOptions(**settings), model=model)
        writers.write_outputs({output: c.config_text.encode()}, overwrite)
    if as_json:
        doc = {"schema": SCHEMA, "version": certgrid_version(), **c.to_dict(), "config": output}
        click.echo(json.dumps(doc, indent=2))
    if not quiet:
        summary = [line[2:] for line in c.config_text.splitlines() if line.startswith("# ")]
        click.echo("\n".join([*summary, f"wrote {output}"]), err=True)

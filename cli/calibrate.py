"""``certgrid calibrate LOG...``: learn sensor model parameters from logs and write a config that
``certgrid build`` reads (:func:`certgrid.analysis.calibrate.calibrate` does the work)."""

from __future__ import annotations

import json

import click

from certgrid import writers
from certgrid.analysis.calibrate import MODELS
from certgrid.analysis.calibrate import calibrate as fit
from certgrid.fusion.options import BuildOptions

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
@options.log_reading
def calibrate(logs, truth, model, output, overwrite, as_json, **settings):
    """Learn sensor model parameters from LOGs and write them as a config for build.

    Against a --truth map each reading's expected range is its lobe's nearest wall; without
    one, the map the readings build ([Moravec88]'s iteration, wedge model and lasers only).

    \b
      certgrid calibrate run.csv --truth world.yaml -o robot.toml
      certgrid calibrate runs/*.bag --model wedge -o robot.toml
      certgrid build run.csv --config robot.toml
    """
    with maps.map_errors(output):
        writers.check_outputs([output], overwrite)
        c = fit(logs, truth=truth, options=BuildOptions(**settings), model=model)
        writers.write_outputs({output: c.config_text.encode()}, overwrite)
    if as_json:
        click.echo(json.dumps({"version": certgrid_version(), **c.to_dict(), "config": output}, indent=2))
        return
    click.echo("\n".join(line[2:] for line in c.config_text.splitlines() if line.startswith("# ")))
    click.echo(f"wrote {output}", err=True)

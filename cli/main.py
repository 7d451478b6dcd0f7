"""The ``certgrid`` command line: one click group, one command per verb.

Every command is options -> one library call -> printed output.  ``build`` is
:func:`certgrid.fusion.jobs.run_jobs` over each log and method, its maps rendered by
``certgrid.writers`` and written here, in this process, each map's files all or none.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import json
import os
import signal
import sys
import warnings

import click

from certgrid import writers
from certgrid.fusion import METHODS, PRESETS
from certgrid.fusion.build import report_summary
from certgrid.fusion.jobs import Job, Outcome, run_jobs
from certgrid.fusion.options import ENGINES, FRAMES, FUSION_ORDERS, MAX_PARTS, BuildOptions, check_3d
from certgrid.fusion.parts import keep_freed_memory
from certgrid.readers.base import SENSOR_KINDS, InputError, certgrid_version  # noqa: F401 - tests import it here
from certgrid.writers.report import SCHEMA

from . import options
from .common import (
    FLAGS,
    Finite,
    cli_message,
    flag_words,
    log_stem,
    output_stem,
    parse_bounds,
    parse_groups,
    readable_errors,
    reason_words,
)

__all__ = ["cli", "main", "build", "methods"]

FRAME_HELP = "The map's frame: the log's, or the robot's at the last reading (at 0,0 facing +x), old readings blurred."
WINDOW_HELP = "--frame robot: the seconds of readings up to the last one that go in [default: 60]."
#: The parameters a map's warnings may name (said as options).
WARNING_PARAMS = ("max_range",)

#: The commands defined in modules of their own, imported when used: ``certgrid build`` does not
#: import the drawing, simulation and map-analysis code of the others.
LAZY_COMMANDS = {
    name: f".{name}"
    for name in ("bench", "calibrate", "compare", "diff", "explore", "fuse", "info", "match", "plan", "simulate")
}


class LazyGroup(click.Group):
    """A click group that imports a command's module (``lazy``: command name -> module, whose
    attribute of that name is the command) the first time the command is looked up."""

    def __init__(self, *args, lazy: dict[str, str], **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = lazy

    def list_commands(self, ctx) -> list[str]:
        return sorted({*self.commands, *self.lazy})

    def get_command(self, ctx, name: str):
        if name not in self.commands and name in self.lazy:
            self.add_command(getattr(importlib.import_module(self.lazy[name], __package__), name))
        return self.commands.get(name)

    def resolve_command(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in self.lazy:
            for name in self.lazy:  # an unknown name: click suggests close ones from self.commands
                self.get_command(ctx, name)
        return super().resolve_command(ctx, args)


@click.group(cls=LazyGroup, lazy=LAZY_COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(None, "--version", package_name="certgrid", prog_name="certgrid", message="%(prog)s %(version)s")
def cli():
    """Build certainty (occupancy) grid maps from robot logs.

    \b
      certgrid build sample_logs/corridor.csv --method bayes -o out/
      certgrid methods
    """


def parse_methods(ctx, param, value) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(v.strip() for v in value.split(",") if v.strip()))
    bad = [n for n in names if n not in METHODS]
    if bad or not names:
        raise click.BadParameter(f"{', '.join(bad) or repr(value)}: choose from {', '.join(METHODS)}")
    return names


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(allow_dash=True))
@click.option(
    "-m",
    "--method",
    "methods",
    default="bayes",
    show_default=True,
    callback=parse_methods,
    metavar="NAME[,NAME...]",
    help=f"Calculus: {', '.join(METHODS)} (see `certgrid methods`); a comma list builds one map per "
    f"calculus, in subfolders named after it.",
)
@click.option(
    "--preset",
    type=click.Choice(PRESETS),
    help="Parameter values of another paper for the calculus (ribo-pinz: [RiboPinz01]) [default: [Ivanjko09]'s].",
)
@click.option(
    "--fusion",
    type=click.Choice(FUSION_ORDERS),
    default="reading",
    show_default=True,
    help="Every reading into one grid, or one grid per sensor group combined by the calculus's rule.",
)
@click.option(
    "--group",
    "groups",
    multiple=True,
    callback=parse_groups,
    metavar="NAME=PATTERN[,PATTERN]",
    help="A sensor group for --fusion sensor: shell patterns over sensor names and topics (repeatable) "
    "[default: one group per sensor kind].",
)
@click.option(
    "-r", "--resolution", type=Finite(min=0, min_open=True), help="Cell size in metres [default: config, else 0.1]."
)
@click.option(
    "--bounds",
    callback=parse_bounds,
    metavar="XMIN,YMIN,XMAX,YMAX",
    help="Map extent in metres [default: what the log saw: the pose track and the end points of its returns].",
)
@options.log_reading
@click.option("-o", "--output", metavar="PATH", help="Output folder (ends in /, or exists) or path stem [default: .].")
@options.map_outputs
@options.thresholds()
@click.option(
    "--max-pose-gap",
    type=Finite(min=0, min_open=True),
    metavar="S",
    help="Drop readings between two poses more than S seconds apart instead of interpolating across.",
)
@click.option(
    "--footprint-radius",
    type=Finite(min=0, min_open=True),
    metavar="M",
    help="The robot's radius (m): cells under it along its path are free [default: config's [robot] footprint].",
)
@options.max_cells()
@click.option(
    "--decay",
    type=Finite(min=0),
    metavar="RATE",
    help="Let evidence evaporate toward the prior as exp(-RATE * age in s) (bayes, dempster, fuzzy).",
)
@click.option(
    "--snapshot-every",
    type=Finite(min=0, min_open=True),
    metavar="S",
    help="Also keep the map every S seconds: STEM.snapshots.npz (a time axis) and PNG frames.",
)
@click.option("--frame", type=click.Choice(FRAMES), default="world", show_default=True, help=FRAME_HELP)
@click.option("--window", type=Finite(min=0, min_open=True), metavar="S", help=WINDOW_HELP)
@click.option(
    "--parts",
    type=click.IntRange(min=1, max=MAX_PARTS),
    default=1,
    show_default=True,
    help="Build each log as this many time windows (in parallel with --jobs or --engine dask), "
    "then merge them: exactly where the calculus's updates compose (docs/fusion.md).",
)
@click.option(
    "--engine",
    type=click.Choice(ENGINES),
    default="local",
    show_default=True,
    help="Where parts are built: local processes, or a Dask cluster (pip install certgrid[dask]).",
)
@click.option("--scheduler", metavar="ADDRESS", help="--engine dask: the scheduler [default: a local cluster].")
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Build this many maps at once, in separate processes.",
)
@click.option(
    "--strict",
    is_flag=True,
    help="A map with any warning (stamps unusable, one pose or time for many scans, no-returns, almost "
    "nothing occupied, poses that jump, parts with the gate on) is an error: not written, exit 1.",
)
@click.option("--3d", "three_d", is_flag=True, help="Voxel grid (rays, clouds, depth images): .npz .bt .pgm .png.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary on stderr.")
def build(
    logs,
    methods,
    output,
    formats,
    overwrite,
    pgm_mode,
    png_style,
    occupied_thresh,
    free_thresh,
    quiet,
    **settings,
):
    """Build a map from each LOG (CSV, MCAP, ROS 1 bag, ROS 2 bag folder, CARMEN; '-' for standard input).

    \b
      certgrid build sample_logs/corridor.csv --method bayes -o out/
      certgrid build run.csv --robot pioneer3dx --set method.bayes.model=ribo-pinz -o maps/run
      certgrid build run.mcap --method dempster --preset ribo-pinz --png-style layers -o maps/
      certgrid build logs/*.bag --method bayes,dempster,fuzzy --jobs 2 -o maps/
    """
    three_d = settings.pop("three_d")
    try:
        options = BuildOptions(method=methods[0], **settings)
        check_3d(options, methods) if three_d else None
    except InputError as err:  # a value no build can use (--scheduler without --engine dask, ...)
        raise click.UsageError(flag_words(f"{err.where} {err.problem}", [err.param, *err.params])) from None
    if logs.count("-") > 1:
        raise click.UsageError("standard input ('-') can be given once")
    if "-" in logs and (options.jobs > 1 or options.in_parts):
        raise click.UsageError("standard input ('-') cannot be read in parallel or in parts")
    as_folder = bool(output) and (output.endswith(("/", os.sep)) or os.path.isdir(output))
    if len(logs) > 1 and output and not as_folder:
        raise click.UsageError("with several logs, -o/--output must be a folder (end it with /)")
    if len(methods) > 1 and not (as_folder or output is None):
        raise click.UsageError(
            "with several methods, -o/--output must be a folder (end it with /): "
            "each method's maps go to a subfolder named after it"
        )
    if "-" in logs and output is None:
        raise click.UsageError("a log on standard input needs -o/--output")
    render = functools.partial(
        writers.render,
        formats=list(formats),
        thresholds=writers.Thresholds(occupied_thresh, free_thresh),
        pgm_mode=pgm_mode,
        png_style=png_style,
    )
    todo, note = [], ""
    for method in methods:
        base = output if len(methods) == 1 else os.path.join(output or ".", method) + os.sep
        for log in logs:
            stem, note = output_stem(base, "stdin" if log == "-" else log_stem(log))
            todo.append(Job(log, stem, method))
    first: dict[str, Job] = {}
    for job in todo:
        if (twin := first.setdefault(job.stem, job)) is not job:
            same = twin.log == job.log
            two = f"{job.log} is given twice: both would" if same else f"{twin.log} and {job.log} would both"
            fix = "give it once" if same else "build them with separate -o folders, one command each"
            raise click.UsageError(f"{two} write {job.stem}.*; {fix}")
    with readable_errors():  # every output checked before any work; missing folders are made as maps are written
        for job in todo:
            writers.check_outputs(_planned_paths(job, options, formats, png_style), overwrite)
        while three_d and todo:  # a voxel grid a log, built and written by the library: no 2-D job left
            from certgrid.writers import render3d  # only a 3-D build loads it

            line = render3d.build_3d(todo.pop(0), options, overwrite, **render.keywords)
            click.echo(line, err=True) if not quiet else None
    bar = _progress_bar if not quiet and options.jobs == 1 and not options.in_parts else None
    # readable: a worker the system killed; closed: an interrupt stops the workers at once
    with readable_errors(), contextlib.closing(run_jobs(todo, options, render, progress=bar)) as outcomes:
        said: set[str] = set()  # a log's error once, not once for each method
        failed = sum(not _say(outcome, overwrite, quiet, note, said) for outcome in outcomes)
    if failed:
        if len(todo) > 1:
            click.echo(f"certgrid: {failed} of {len(todo)} maps failed", err=True)
        raise SystemExit(1)


def _planned_paths(job: Job, options: BuildOptions, formats: list[str], png_style: str) -> list[str]:
    """The files ``job`` would write, as far as they are known before the build."""
    layers = tuple(METHODS[job.method].layers_doc) if png_style == "layers" else ()
    # --fusion sensor with --png-style layers draws each group: --group's, else one per sensor kind
    groups = tuple(options.groups or SENSOR_KINDS) if layers and options.fusion == "sensor" else ()
    return writers.output_paths(job.stem, list(formats), layers, groups, bool(options.snapshot_every))


def _progress_bar(label: str, total: int | None):
    """One build's progress bar on stderr, shown on a terminal when the reading count is known."""
    return click.progressbar(
        length=total or 0, label=label, file=sys.stderr, hidden=not (total and sys.stderr.isatty())
    )


def _say(outcome: Outcome, overwrite: bool, quiet: bool, note: str, said: set[str]) -> bool:
    """Write one map's files, here, in certgrid's own process, and say how it went (its warnings
    even with -q: a warning is not progress); whether it was written."""
    info, err = outcome.info, outcome.error
    for warning in info.get("warnings", ()):
        click.echo(f"certgrid: warning: {info['inputs'][0]['path']}: {flag_words(warning, WARNING_PARAMS)}", err=True)
    if err is None:
        try:
            writers.write_outputs(outcome.files, overwrite)
        except InputError as write_err:
            err = write_err
    if err is not None:
        if (line := f"certgrid: {cli_message(err)}") not in said:
            said.add(line)
            click.echo(line, err=True)
    elif not quiet:
        click.echo(
            f"{report_summary(info, outcome.job.method, reason=reason_words)}; wrote {', '.join(outcome.files)}"
            + (f" ({note})" if note else ""),
            err=True,
        )
    return err is None


@cli.command()
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option("-q", "--quiet", is_flag=True, help="Nothing on stderr but errors (methods prints on stdout).")
def methods(as_json, quiet):
    """List each calculus: sensor models, parameters with defaults and references to the papers."""
    from certgrid.fusion.describe import method_docs, methods_text  # what only this command needs

    doc = method_docs()
    if as_json:
        click.echo(json.dumps({"schema": SCHEMA, "methods": doc}, indent=2))
        return
    click.echo(methods_text(doc, option=FLAGS.get))


class Interrupted(BaseException):
    """SIGINT or SIGTERM: unwinds like an exception (so staged outputs are removed), not caught by click."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _interrupt(signum, frame):
    raise Interrupted(signum)


def _show_warning(message, category, *args, _default=warnings.showwarning, **kwargs):
    """certgrid's own warnings (a reader plugin that did not load) as one line on stderr."""
    if not category.__module__.startswith("certgrid."):
        return _default(message, category, *args, **kwargs)
    click.echo(f"certgrid: warning: {message}", err=True)


def main():  # console script entry point
    """``certgrid``: Ctrl-C or SIGTERM leaves no partial output and exits 130 / 143."""
    warnings.showwarning = _show_warning
    keep_freed_memory()
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        cli()
    except Interrupted as sig:
        name = signal.Signals(sig.signum).name
        click.echo(f"certgrid: interrupted by {name}; maps not finished were not written", err=True)
        sys.exit(128 + sig.signum)


if __name__ == "__main__":  # pragma: no cover
    main()

"""Option bundles that several commands share, as decorators (one definition, one help text)."""

from __future__ import annotations

import functools

import click

from certgrid.fusion.pipeline import MAX_CELLS
from certgrid.readers.base import CLOCK_JUMPS
from certgrid.readers.presets import ROBOTS

from .common import TOPICS_HELP, Finite, parse_formats, parse_sets

__all__ = ["obstacles", "thresholds", "max_cells", "quiet", "overwrite", "as_json", "map_outputs", "log_reading"]


def _stack(*options):
    """One decorator applying ``options`` in the order listed (as they would be written above a command)."""

    def decorate(f):
        for option in reversed(options):
            f = option(f)
        return f

    return decorate


def thresholds(subject: str = "Occupancy"):
    """``--occupied-thresh`` and ``--free-thresh`` (nav2's defaults), the second checked to be below the first."""

    def decorate(f):
        @functools.wraps(f)
        def checked(*args, **kwargs):
            if kwargs["free_thresh"] >= kwargs["occupied_thresh"]:
                raise click.BadParameter("must be below --occupied-thresh", param_hint="--free-thresh")
            return f(*args, **kwargs)

        return _stack(
            click.option(
                "--occupied-thresh",
                type=Finite(0, 1),
                default=0.65,
                show_default=True,
                help=f"{subject} above this is occupied (nav2's default).",
            ),
            click.option(
                "--free-thresh",
                type=Finite(0, 1),
                default=0.25,
                show_default=True,
                help=f"{subject} below this is free (nav2's default).",
            ),
        )(checked)

    return decorate


def obstacles(radius: str):
    """``--robot-radius`` (what a cell within it of an obstacle is, said by ``radius``) and ``--max-occupancy``."""
    return _stack(
        click.option("--robot-radius", type=Finite(0), default=0.0, show_default=True, help=f"Metres; {radius}."),
        click.option(
            "--max-occupancy",
            type=Finite(0, 1),
            default=0.65,
            show_default=True,
            help="Cells above this occupancy are obstacles.",
        ),
    )


def max_cells(what: str = "Refuse, before allocating, a map of more cells than this."):
    return click.option("--max-cells", type=click.IntRange(min=1), default=MAX_CELLS, show_default=True, help=what)


def quiet(what: str = "No summary on stderr."):
    return click.option("-q", "--quiet", is_flag=True, help=what)


def overwrite(what: str = "output files that already exist"):
    return click.option("--overwrite", is_flag=True, help=f"Replace {what}.")


def as_json(what: str = "Print JSON."):
    return click.option("--json", "as_json", is_flag=True, help=what)


def map_outputs(f):
    """What a command that writes maps writes: ``-f``, ``--overwrite``, ``--pgm-mode``, ``--png-style``."""
    return _stack(
        click.option(
            "-f",
            "--format",
            "formats",
            default="pgm,png,npz,json",
            show_default=True,
            callback=parse_formats,
            help="Comma list of pgm (PGM + YAML), png, npz, json.",
        ),
        overwrite(),
        click.option(
            "--pgm-mode",
            type=click.Choice(["trinary", "scale"]),
            default="trinary",
            show_default=True,
            help="PGM pixels: 0/254/205 classes, or scaled occupancy.",
        ),
        click.option(
            "--png-style",
            type=click.Choice(["gray", "layers"]),
            default="gray",
            show_default=True,
            help="PNG of the occupancy only, or also one STEM.LAYER.png per layer of the calculus.",
        ),
    )(f)


def parse_topics(ctx, param, value) -> tuple[str, ...]:
    return tuple(t for t in value.split(",") if t)


def log_reading(f):
    """The options that say what a build reads of a log, ``build``'s and ``info``'s: ``-c``,
    ``--robot``, ``--set``, ``--max-range``, ``--z-min``, ``--z-max``, ``--topics``, ``--pose-source``,
    ``--base-frame``, ``--fixed-frame``, ``--poses``, ``--clock-jumps``, ``--start`` and ``--end`` (one not
    after the other, nor ``--z-max`` at or below ``--z-min``: usage errors), named as
    :class:`~certgrid.fusion.options.BuildOptions`' fields."""

    @functools.wraps(f)
    def checked(*args, **kwargs):
        start, end = kwargs["start"], kwargs["end"]
        if start is not None and end is not None and end <= start:  # an empty window: a map of nothing
            raise click.BadParameter(f"{end:g} must be after --start {start:g}", param_hint="--end")
        low, high = kwargs["z_min"], kwargs["z_max"]
        if low is not None and high is not None and high <= low:  # a band that keeps nothing
            raise click.BadParameter(f"{high:g} must be above --z-min {low:g}", param_hint="--z-max")
        return f(*args, **kwargs)

    for option in reversed(READING_OPTIONS):
        checked = option(checked)
    return checked


#: :func:`log_reading`'s options, in the order --help lists them.
READING_OPTIONS = (
    click.option(
        "-c",
        "--config",
        "config_path",
        type=click.Path(dir_okay=False),
        help="TOML config; default: LOG's stem + .toml beside the log, if there is one.",
    ),
    click.option("--robot", type=click.Choice(sorted(ROBOTS)), help="Built-in robot preset (sensor geometry)."),
    click.option(
        "--set",
        "sets",
        multiple=True,
        callback=parse_sets,
        metavar="KEY=VALUE",
        help="Override a config key, e.g. --set method.bayes.p_o=0.6 (repeatable).",
    ),
    click.option("--max-range", type=Finite(min=0, min_open=True), help="Override every sensor's max range (m)."),
    click.option("--z-min", type=Finite(), help="Drop readings ending below this height (m, robot frame; the floor)."),
    click.option("--z-max", type=Finite(), help="Drop readings ending above this height (m, robot frame)."),
    click.option("--topics", default="", callback=parse_topics, metavar="T1,T2", help=TOPICS_HELP),
    click.option("--pose-source", metavar="TOPIC", help="Pose topic when the log has several."),
    click.option("--base-frame", metavar="FRAME", help="Robot base tf frame [default: config, else found in tf]."),
    click.option("--fixed-frame", metavar="FRAME", help="tf frame the poses are in, e.g. map or odom [default: root]."),
    click.option(
        "--poses",
        "poses_from",
        type=click.Path(exists=False),
        metavar="LOG",
        help="Take the robot poses from this log (any format) instead of LOG's.",
    ),
    click.option(
        "--clock-jumps",
        type=click.Choice(CLOCK_JUMPS),
        default="sort",
        show_default=True,
        help="Readings whose time runs backwards: sort them into time order, or drop them (counted).",
    ),
    click.option(
        "--max-chunk-bytes",
        type=click.IntRange(min=1),
        help="Refuse an MCAP or bag chunk larger than this, uncompressed [default: 1 GiB].",
    ),
    click.option(
        "--max-stdin-bytes",
        type=click.IntRange(min=1),
        help="Refuse a log on standard input ('-') larger than this [default: 4 GiB].",
    ),
    click.option("--start", type=Finite(), help="Skip readings before this many seconds from the log start."),
    click.option("--end", type=Finite(), help="Skip readings from this many seconds after the log start on."),
)

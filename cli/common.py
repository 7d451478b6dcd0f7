"""What the commands share: click types, option parsing, output paths and error printing.

Library errors name the library's parameters (``max_cells``, ``start/end``, ``sets``);
:func:`cli_message` says them as the options that set them (``--max-cells``, ...), from
one table, :data:`FLAGS`.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections.abc import Iterable
from typing import NamedTuple

import click

from certgrid import writers
from certgrid.readers.base import InputError, certgrid_version, file_digest

__all__ = [
    "Finite",
    "Failure",
    "TOPICS_HELP",
    "FLAGS",
    "flag_words",
    "cli_message",
    "reason_words",
    "source_words",
    "readable_errors",
    "log_stem",
    "OutputStem",
    "output_stem",
    "parse_bounds",
    "parse_formats",
    "parse_sets",
    "parse_groups",
    "certgrid_version",  # the library's (certgrid.readers.base), for the commands that still import it here
    "file_digest",  # likewise
]

LOG_SUFFIXES = (".csv", ".mcap", ".bag", ".db3", ".log", ".txt", ".clf")


class Finite(click.FloatRange):
    """A finite float in its range (click's FloatRange lets nan and inf through); else a usage error, exit 2."""

    name = "number"

    def _describe_range(self) -> str:
        """The range in --help; none for an unbounded number (click would print ``x<=None``)."""
        return "" if self.min is None and self.max is None else super()._describe_range()

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


class Failure(click.ClickException):
    """Bad input: one line on stderr, exit 1."""

    def show(self, file=None):
        click.echo(f"certgrid: {self.format_message()}", err=True)


#: ``--topics`` help, the same for every command that reads logs.
TOPICS_HELP = (
    "Read only these topics (bag and MCAP logs); for a CARMEN log, these line types (FLASER, ...); "
    "for a CSV log, these sensor names."
)

#: Library parameter -> the option that sets it (``certgrid build``'s; ``info`` takes the reading ones).
FLAGS = {
    **{
        name: "--" + name.replace("_", "-")
        for name in (
            "method preset fusion robot resolution bounds max_range z_min z_max topics pose_source base_frame path "
            "fixed_frame start end clock_jumps max_pose_gap max_cells decay snapshot_every parts engine scheduler "
            "jobs strict overwrite max_chunk_bytes max_stdin_bytes frame window footprint_radius world3d sensor3d loop"
        ).split()
    },
    "groups": "--group",
    "config_path": "--config",
    "sets": "--set",
    "start/end": "--start/--end",
    "poses_from": "--poses",
}


def flag_words(text: str, params: Iterable[str]) -> str:
    """``text`` with each of ``params`` (library parameter names) said as its option: ``max_cells``
    -> ``--max-cells``, ``fusion='sensor'`` -> ``--fusion sensor``, ``robot=NAME`` -> ``--robot NAME``.
    Only whole words are replaced, never part of a path or of a longer name.  A parameter given
    with a value (``max_range=M``) replaces only that text (``--max-range M``), not the bare name."""
    for name in params:
        base, eq, value = name.partition("=")
        if eq and base in FLAGS:
            pattern = rf"(?<![\w./-]){re.escape(name)}(?![\w/-])"
            text = re.sub(pattern, lambda m, flag=f"{FLAGS[base]} {value}": flag, text)
            continue
        flag = FLAGS.get(name)
        if flag is None:
            continue
        pattern = rf"(?<![\w./-]){re.escape(name)}(?:=(?:'([^']*)'|([A-Z]+)))?(?![\w/-])"
        text = re.sub(pattern, lambda m, flag=flag: " ".join(filter(None, (flag, m[1] or m[2]))), text)
    return text


def cli_message(err: InputError) -> str:
    """The one line the command line prints for a library error: its parameters said as options."""
    where = flag_words(err.where, [err.param]) if err.param else err.where
    problem = flag_words(err.problem, err.params)
    return f"{where}: {problem}" if where else problem


#: The parameters the readers' and the pipeline's counts of left-out readings may name.
REASON_PARAMS = ("max_pose_gap", "clock_jumps", "start/end", "topics")


def reason_words(reason: str) -> str:
    """A count's reason (``Log.skipped``, ``readings.discarded``) as the command line says it."""
    return flag_words(reason, REASON_PARAMS)


def source_words(label: str) -> str:
    """Where a sensor's value came from (``Sensor.source``), a parameter said as its option."""
    return FLAGS.get(label, label)


@contextlib.contextmanager
def readable_errors():
    """Library errors (:class:`InputError`) as one line on stderr, exit 1."""
    try:
        yield
    except InputError as err:
        raise Failure(cli_message(err)) from None


def log_stem(path: str) -> str:
    """``corridor`` for corridor.csv, ``intel`` for intel.log.gz, the folder name of a ROS 2 bag."""
    name = os.path.basename(os.path.abspath(path)) or "map"  # abspath: the real name of "." or "run/"
    if name.endswith(".gz"):
        name = name[:-3]
    root, ext = os.path.splitext(name)
    return root if ext.lower() in LOG_SUFFIXES else name


class OutputStem(NamedTuple):
    """Where ``-o`` puts a command's outputs: the path ``stem`` (``maps/run`` for ``maps/run.pgm``
    ...) and a ``note`` for the summary line when a bare name was taken as a stem, else ``""``."""

    stem: str
    note: str = ""


def output_stem(output: str | None, name: str, suffixes: Iterable[str] | None = None) -> OutputStem:
    """The path stem of ``-o OUTPUT``, the same grammar for every command.

    ``OUTPUT`` ending in ``/`` (or an existing folder; ``None`` is ``.``) is a folder: the stem is
    ``OUTPUT/NAME``.  Anything else is a path stem, less a suffix of ``suffixes`` (default: every
    suffix a map output has), so ``-o run.pgm`` is ``run``.  Either folder may not exist yet:
    the writer makes it (:func:`certgrid.readers.atomic.write_outputs`).  A bare word that is not a folder (``-o maps``)
    is a stem, and the note says so.  A stem with no file name is a usage error.
    """
    if output is None or output.endswith(("/", os.sep)) or os.path.isdir(output):
        return OutputStem(os.path.join(output or ".", name))
    root, ext = os.path.splitext(output)
    if suffixes is None:
        suffixes = {s for fmt in writers.FORMATS.values() for s in fmt}
    known = {s.lower() for s in suffixes}
    stem = root if ext.lower() in known else output
    if os.path.basename(stem) in ("", ".", "..") or os.path.basename(output).lower() in known:  # -o maps/.npz
        raise click.BadParameter(f"{output!r} gives the outputs no file name", param_hint="-o/--output")
    bare = stem == output and not os.path.dirname(output)
    note = f"-o {output} taken as a path stem; end it with / for a folder" if bare else ""
    return OutputStem(stem, note)


def parse_bounds(ctx, param, value):
    if value is None:
        return None
    try:
        b = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter("expected XMIN,YMIN,XMAX,YMAX in metres") from None
    if len(b) != 4 or not (b[0] < b[2] and b[1] < b[3]):
        raise click.BadParameter("expected XMIN,YMIN,XMAX,YMAX with XMIN < XMAX and YMIN < YMAX")
    return b


def parse_formats(ctx, param, value):
    names = [v.strip() for v in value.split(",") if v.strip()]
    bad = [n for n in names if n not in writers.FORMATS]
    if bad or not names:
        raise click.BadParameter(f"{', '.join(bad) or value!r}: choose from {', '.join(writers.FORMATS)}")
    return names


def parse_sets(ctx, param, value) -> tuple[str, ...]:
    """``--set KEY=VALUE`` options: the shape is checked here (a usage error), the values by the config."""
    for assignment in value:
        key, sep, _ = assignment.partition("=")
        if not sep or not key.strip():
            raise click.BadParameter(f"{assignment!r} is not KEY=VALUE")
    return tuple(value)


def parse_groups(ctx, param, value) -> dict[str, list[str]]:
    """``("sonar=/sonar/*,s?", "vision=/stereo/points")`` -> ``{"sonar": ["/sonar/*", "s?"], ...}``."""
    groups: dict[str, list[str]] = {}
    for spec in value:
        name, sep, patterns = spec.partition("=")
        name = name.strip()
        pats = [p.strip() for p in patterns.split(",") if p.strip()]
        if not sep or not name or not pats:
            raise click.BadParameter(f"{spec!r} is not NAME=PATTERN[,PATTERN...]")
        if not re.fullmatch(r"[A-Za-z0-9_-]+", name):
            raise click.BadParameter(
                f"group name {name!r} must be letters, digits, '_' or '-' (it becomes part of file names)"
            )
        if name in groups:
            raise click.BadParameter(f"group '{name}' is given twice")
        groups[name] = pats
    return groups

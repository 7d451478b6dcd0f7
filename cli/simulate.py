"""``certgrid simulate``: drive a robot through a map_server world, log its sensors.

The command line of :func:`certgrid.readers.simulate.simulate` (the run) and
:func:`certgrid.readers.recording.write_log` (the log and its truth file):
options in, one run, the log out, and one summary line on stderr.
"""

from __future__ import annotations

import math
import os

import click

from certgrid.analysis.simulate3d import simulate3d_log
from certgrid.readers.base import MAX_COORD
from certgrid.readers.effects import EFFECTS, Drift, Effects
from certgrid.readers.presets import ROBOTS
from certgrid.readers.recording import LOG_FORMATS, check_log, log_format, write_log
from certgrid.readers.simulate import LaserSpec, StereoSpec
from certgrid.readers.simulate import simulate as simulate_run
from certgrid.readers.world3d import SENSORS3D

from .common import Finite, readable_errors

__all__ = ["simulate", "output_format", "EFFECT_OPTIONS"]

_positive = Finite(min=0.0, min_open=True)
_rate = Finite(min=0.0, max=1.0)
#: Options that only mean something with an effect switched on.
EFFECT_OPTIONS = {
    "specular_angle": "specular",
    "outlier_rate": "outliers",
    "crosstalk_rate": "crosstalk",
    "drift_scale": "drift",
    "drift_turn": "drift",
    "drift_noise": "drift",
}


def parse_effects(ctx, param, value):
    names = [v.strip() for v in (value or "").split(",") if v.strip()]
    bad = [n for n in names if n not in EFFECTS]
    if bad:
        raise click.BadParameter(f"{', '.join(bad)}: choose from {', '.join(EFFECTS)}")
    return tuple(dict.fromkeys(names))


def output_format(path: str, fmt: str | None) -> str:
    """The output format: ``fmt`` if given, else from the name (a usage error if it tells none)."""
    fmt = fmt if fmt is not None else log_format(path)
    if fmt is None:
        raise click.UsageError(
            f"cannot tell the format of {path} from its name (.csv, .mcap, .bag, or a folder "
            "name for a ROS 2 bag); use --format"
        )
    return fmt


@click.command("simulate")
@click.argument("world", metavar="WORLD.yaml", type=click.Path(dir_okay=False), required=False)
@click.option("--world3d", metavar="NAME", help="A 3-D world instead: room, building, or a map .yaml extruded.")
@click.option("--sensor3d", type=click.Choice(list(SENSORS3D)), default="depth", help="--world3d: its sensor (depth).")
@click.option(
    "--path",
    "path_csv",
    metavar="PATH.csv",
    type=click.Path(dir_okay=False),
    help="CSV of waypoints with columns x, y (metres, world frame).",
)
@click.option("--loop", is_flag=True, help="Instead of --path: drive once around the free space, --clearance from it.")
@click.option(
    "--clearance",
    type=Finite(min=0, min_open=True),
    default=0.5,
    show_default=True,
    help="--loop: distance (m) kept from anything that is not free.",
)
@click.option(
    "-o",
    "--output",
    metavar="OUT",
    type=click.Path(),
    required=True,
    help="The log to write: OUT.csv, OUT.mcap, OUT.bag, or a ROS 2 bag folder (OUT/ or a name without suffix); "
    "a folder it goes in that does not exist yet is made.",
)
@click.option(
    "-f",
    "--format",
    "fmt",
    type=click.Choice(list(LOG_FORMATS)),
    default=None,
    help="Output format (default: from the name of OUT).",
)
@click.option(
    "--storage",
    type=click.Choice(["sqlite3", "mcap"]),
    default="sqlite3",
    show_default=True,
    help="Storage of a ROS 2 bag.",
)
@click.option(
    "--compress",
    is_flag=True,
    help="Compress a bag: ROS 1 lz4 chunks; ROS 2 zstd (mcap storage: chunks, sqlite3: the file). "
    "MCAP files always have zstd chunks.",
)
@click.option(
    "--robot",
    type=click.Choice(sorted(ROBOTS)),
    default=None,
    help="Robot preset: its sensors and their mounts (default: the config's [robot] preset, "
    "else pioneer3dx without --config).",
)
@click.option(
    "-c",
    "--config",
    type=click.Path(dir_okay=False),
    default=None,
    help="TOML config whose [robot] preset and [sensors.NAME] tables give the sensors "
    "(the same file certgrid build reads).",
)
@click.option("--speed", type=_positive, default=0.4, show_default=True, help="Driving speed, m/s.")
@click.option(
    "--rate", type=_positive, default=5.0, show_default=True, help="Steps per second; every sensor fires at every step."
)
@click.option(
    "--noise",
    type=Finite(min=0.0),
    default=0.01,
    show_default=True,
    help="Range noise sigma as a fraction of the distance ([Ivanjko09]: about 1 %).",
)
@click.option(
    "--sensor-range",
    type=Finite(min=0.0, max=MAX_COORD, min_open=True),
    default=5.0,
    show_default=True,
    help="Reach of the sonars, m (no echo within it reads as this value); other sensors reach "
    "their max_range, or this without one.",
)
@click.option(
    "--effects",
    callback=parse_effects,
    default="",
    metavar="LIST",
    help=f"Comma list of sensor effects: {', '.join(EFFECTS)}.",
)
@click.option(
    "--specular-angle",
    type=Finite(min=0.0, max=90.0, min_open=True, max_open=True),
    default=60.0,
    show_default=True,
    help="specular: critical incidence angle, degrees from the surface normal.",
)
@click.option(
    "--outlier-rate",
    type=_rate,
    default=0.02,
    show_default=True,
    help="outliers: fraction of readings replaced by a uniform random range.",
)
@click.option(
    "--crosstalk-rate",
    type=_rate,
    default=0.05,
    show_default=True,
    help="crosstalk: fraction of sonar readings that are a neighbour's echo.",
)
@click.option(
    "--drift-scale",
    type=Finite(min=-0.5, max=0.5),
    default=0.01,
    show_default=True,
    help="drift: odometry reads (1 + this) x the true distance and turn.",
)
@click.option(
    "--drift-turn",
    type=Finite(),
    default=0.5,
    show_default=True,
    help="drift: heading drift, degrees per metre driven.",
)
@click.option(
    "--drift-noise",
    type=Finite(min=0.0),
    default=0.2,
    show_default=True,
    help="drift: heading random walk, degrees per square-root metre.",
)
@click.option(
    "--laser-beams", type=click.IntRange(min=1), default=181, show_default=True, help="Beams of every laser sensor."
)
@click.option(
    "--laser-fov",
    type=Finite(min=0.0, max=360.0, min_open=True),
    default=180.0,
    show_default=True,
    help="Field of view of every laser, degrees.",
)
@click.option(
    "--stereo-rays",
    type=click.IntRange(min=1),
    default=31,
    show_default=True,
    help="Rays of every stereo (points) sensor.",
)
@click.option(
    "--stereo-fov",
    type=Finite(min=0.0, max=180.0, min_open=True),
    default=60.0,
    show_default=True,
    help="Field of view of every stereo sensor, degrees.",
)
@click.option(
    "--texture-period",
    type=_positive,
    default=0.5,
    show_default=True,
    help="Stereo texture: checkerboard squares of this size, m, in the world frame.",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the random generators.")
@click.option("--overwrite", is_flag=True, help="Replace OUT (and its truth file) if they exist.")
@click.option("-q", "--quiet", is_flag=True, help="No summary on stderr.")
@click.pass_context
def simulate(
    ctx,
    world,
    world3d,
    sensor3d,
    path_csv,
    loop,
    clearance,
    output,
    fmt,
    storage,
    compress,
    robot,
    config,
    speed,
    rate,
    noise,
    sensor_range,
    effects,
    specular_angle,
    outlier_rate,
    crosstalk_rate,
    drift_scale,
    drift_turn,
    drift_noise,
    laser_beams,
    laser_fov,
    stereo_rays,
    stereo_fov,
    texture_period,
    seed,
    overwrite,
    quiet,
):
    """Simulate a robot's range sensors in a map_server world; write a log.

    The robot drives the waypoints of PATH.csv at --speed, yaw along the
    direction of travel, turning in place at corners.  At every step (--rate
    per second) every sensor fires; the log holds one pose per step and the
    sensors' readings.  Sensors come from --robot or --config (sonar,
    infrared, laser, points).  --effects adds specular reflection, outliers,
    crosstalk and odometry drift (the true path then goes to OUT's stem +
    .truth.csv).  The format follows OUT's name or --format: CSV, MCAP
    (ROS 2), ROS 1 bag, ROS 2 bag.  Output is identical for identical inputs
    and --seed.  A summary (poses, readings, the files written) goes to
    stderr unless -q.

    \b
    Example:
        certgrid simulate corridor_world.yaml --robot pioneer3dx \\
            --path corridor_path.csv --seed 0 -o corridor.csv
        certgrid simulate corridor_world.yaml --path corridor_path.csv \\
            --effects specular,outliers --outlier-rate 0.02 -o run.mcap
    """

    def given(name: str) -> bool:  # set on the command line, not left at its default
        return ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE

    if bool(world) == bool(world3d):
        raise click.UsageError("give either WORLD.yaml or --world3d NAME")
    if world3d:  # a depth camera's or lidar's clouds, and the world's voxels beside them (OUT-truth.npz)
        if planar := [n for n in ("robot", "config", "effects", "laser_beams", "stereo_rays") if given(n)]:
            raise click.UsageError(f"--{planar[0].replace('_', '-')} is for a 2-D world, not --world3d")
        run = {k: ctx.params[k] for k in "loop clearance speed rate noise seed storage compress overwrite".split()}
        run.update(sensor=sensor3d, path=path_csv)
        with readable_errors():
            rec, _, written = simulate3d_log(world3d, output, output_format(output, fmt), **run)
        world = world3d
    else:
        if loop == bool(path_csv):
            raise click.UsageError("give either --path PATH.csv or --loop")
        for name, effect in EFFECT_OPTIONS.items():
            if effect not in effects and given(name):
                raise click.UsageError(f"--{name.replace('_', '-')} needs {effect} in --effects")
        if given("clearance") and not loop:
            raise click.UsageError("--clearance needs --loop")
        fmt = output_format(output, fmt)
        if given("storage") and fmt != "ros2":
            raise click.UsageError(f"--storage is the storage of a ROS 2 bag; {output} is a {fmt} output")
        chosen = Effects(
            specular=math.radians(specular_angle) if "specular" in effects else None,
            outliers=outlier_rate if "outliers" in effects else None,
            crosstalk=crosstalk_rate if "crosstalk" in effects else None,
            drift=Drift(drift_scale, math.radians(drift_turn), math.radians(drift_noise))
            if "drift" in effects
            else None,
        )
        with readable_errors():  # a missing output folder is made when the log is written
            check_log(output, fmt, overwrite=overwrite, truth=chosen.drift is not None)
            rec = simulate_run(
                world,
                path=path_csv,
                **{k: ctx.params[k] for k in "loop clearance config robot speed rate noise sensor_range".split()},
                effects=chosen,
                laser=LaserSpec(laser_beams, math.radians(laser_fov)),
                stereo=StereoSpec(stereo_rays, math.radians(stereo_fov), texture_period),
                seed=seed,
            )
            written = write_log(rec, output, fmt, storage=storage, compress=compress, overwrite=overwrite)
    if not quiet:
        shown = [p + os.sep if os.path.isdir(p) else p for p in written]  # a ROS 2 bag is a folder
        click.echo(
            f"{world}: simulated {len(rec)} poses and {rec.reading_count} readings; wrote {', '.join(shown)}",
            err=True,
        )


if __name__ == "__main__":  # python -m certgrid.cli.simulate
    simulate(prog_name="certgrid simulate")

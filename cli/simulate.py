"""``certgrid simulate``: drive a robot through a map_server world, log its sonars.

The world is a map_server map (:func:`certgrid.readers.mapfile.load_map`);
its occupied cells (value 100) reflect, every other cell (free, unknown,
in between) lets sound through, and so does everything outside the grid.
The robot drives a polyline of waypoints at a constant speed, yaw along the
direction of travel, turning in place at the corners.  At every step every
sonar fires: its lobe is sampled by a fan of rays marched through the grid at
a fraction of a cell, and the nearest hit is the first echo.  Sensor effects
then act on the whole array of echoes; today there is one, Gaussian noise
with sigma proportional to the distance (seed 002 §1: relative error about
1 % of the distance).

The pieces are small pure functions over arrays, so that later effects
(specular reflection, outliers, crosstalk, odometry drift) are one more
function each:

    load_waypoints -> drive -> sensor_poses -> cast_lobes -> Echoes
                   -> [effect(echoes, rng) ...] -> format_log -> write_atomic
"""
from __future__ import annotations

import csv
import functools
import math
import os
import tempfile
from dataclasses import dataclass
from typing import Callable, Sequence

import click
import numpy as np

from certgrid.cli.presets import ROBOTS
from certgrid.readers.base import InputError, PoseTrack, Sensor, wrap_angle
from certgrid.readers.mapfile import MapFile, load_map

__all__ = [
    "Echoes", "load_waypoints", "check_path", "drive", "sensor_poses", "cast_lobes",
    "gaussian_noise", "simulate_log", "format_log", "write_atomic", "simulate",
]

#: Rays across one sonar lobe (edge to edge, through the axis).
RAYS_PER_LOBE = 11
#: Ray marching step, as a fraction of a cell.
STEP_FRACTION = 0.25
#: Bisection steps that refine a hit between the last free and first wall sample.
REFINE_STEPS = 12
#: Lobes ray-cast at once (bounds memory: lobes x rays x samples).
LOBES_PER_BATCH = 256
#: In-place turning rate at path corners, rad/s (a gentle Pioneer turn).
TURN_RATE = math.radians(60.0)
#: Digits after the point in the CSV log (0.1 mm, 0.0001 s, 0.0001 rad).
DIGITS = 4


@dataclass(frozen=True)
class Echoes:
    """What the sonars report, shape (steps, sensors).

    ``range`` is float64 metres (``max_range`` where no echo came back);
    ``echo`` is True where the range is an echo rather than the maximum.
    """

    range: np.ndarray
    echo: np.ndarray
    max_range: float


#: A sensor effect: echoes and a random generator in, new echoes out.
Effect = Callable[[Echoes, np.random.Generator], Echoes]


# --- the path ---------------------------------------------------------------

def load_waypoints(path: str) -> tuple[np.ndarray, list[int]]:
    """Waypoints from a CSV with a header holding ``x`` and ``y`` columns.

    Returns
    -------
    points : ndarray of float64, shape (n, 2)
        Waypoints in the world frame, metres, consecutive repeats removed.
    lines : list of int
        The CSV line of each waypoint, for error messages.
    """
    try:
        f = open(path, newline="", encoding="utf-8")
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None
    points, lines = [], []
    with f:
        reader = csv.reader(f)
        try:
            header = [c.strip() for c in next(reader, [])]
            if "x" not in header or "y" not in header:
                raise InputError(path, "line 1: the header must name columns x and y")
            ix, iy = header.index("x"), header.index("y")
            for cells in reader:
                if not any(c.strip() for c in cells):
                    continue
                line = reader.line_num
                try:
                    p = (float(cells[ix]), float(cells[iy]))
                except (ValueError, IndexError):
                    raise InputError(path, f"line {line}: x and y must be numbers") from None
                if not all(math.isfinite(v) for v in p):
                    raise InputError(path, f"line {line}: x and y must be finite")
                if not points or p != points[-1]:
                    points.append(p)
                    lines.append(line)
        except csv.Error as err:
            raise InputError(path, f"line {reader.line_num}: {err}") from None
        except UnicodeDecodeError:
            raise InputError(path, "not a text CSV file") from None
    if len(points) < 2:
        raise InputError(path, "a path needs at least two different waypoints")
    return np.array(points, dtype=np.float64), lines


def drive(points: np.ndarray, *, speed: float, rate: float, turn_rate: float = TURN_RATE) -> PoseTrack:
    """Poses of a robot driving the polyline ``points``, sampled at ``rate`` Hz.

    The robot starts at the first waypoint facing the second, drives each
    leg at ``speed`` m/s with its yaw along the leg, and at each inner
    waypoint turns in place the short way round at ``turn_rate`` rad/s.
    Step ``k`` is at time ``k / rate``; the last step is the last one at or
    before the end of the path.

    Parameters
    ----------
    points : ndarray of float64, shape (n, 2), n >= 2, no consecutive repeats
    speed, rate, turn_rate : float, positive

    Returns
    -------
    PoseTrack
    """
    legs = np.diff(points, axis=0)
    length = np.hypot(legs[:, 0], legs[:, 1])
    heading = np.arctan2(legs[:, 1], legs[:, 0])
    # Knots of a piecewise-linear (time -> x, y, unwrapped yaw) function.
    kt, kx, ky, kyaw = [0.0], [points[0, 0]], [points[0, 1]], [heading[0]]
    for i in range(len(legs)):
        kt.append(kt[-1] + length[i] / speed)
        kx.append(points[i + 1, 0]), ky.append(points[i + 1, 1]), kyaw.append(kyaw[-1])
        if i + 1 < len(legs):
            turn = float(wrap_angle(heading[i + 1] - heading[i]))
            if turn != 0.0:
                kt.append(kt[-1] + abs(turn) / turn_rate)
                kx.append(kx[-1]), ky.append(ky[-1]), kyaw.append(kyaw[-1] + turn)
    steps = int(math.floor(kt[-1] * rate + 1e-9)) + 1
    t = np.arange(steps, dtype=np.float64) / rate
    return PoseTrack(time=t, x=np.interp(t, kt, kx), y=np.interp(t, kt, ky),
                      yaw=wrap_angle(np.interp(t, kt, kyaw)))


def check_path(world: MapFile, points: np.ndarray, lines: Sequence[int], where: str) -> None:
    """Refuse a path that leaves the world or runs through a wall.

    Each leg is sampled every half cell; the robot's centre must stay on
    cells that are inside the grid and not occupied.
    """
    walls = world.occupied
    for i in range(len(points) - 1):
        a, b = points[i], points[i + 1]
        n = int(math.ceil(np.hypot(*(b - a)) / (0.5 * world.resolution))) + 1
        s = np.linspace(0.0, 1.0, n)
        px, py = a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])
        rows, cols, inside = _cells(world, px, py)
        bad = ~inside
        bad[inside] = walls[rows[inside], cols[inside]]
        if bad.any():
            k = int(np.argmax(bad))
            what = "leaves the world" if not inside[k] else "runs into a wall"
            raise InputError(where, f"lines {lines[i]}-{lines[i + 1]}: the path {what} "
                                    f"at ({px[k]:.2f}, {py[k]:.2f})")


# --- sensors and ray casting ------------------------------------------------

def sensor_poses(traj: PoseTrack, sensors: Sequence[Sensor]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World pose of every sensor at every step: mount composed with the robot pose.

    Returns
    -------
    x, y, yaw : ndarray of float64, shape (steps, sensors)
    """
    mx = np.array([s.x for s in sensors], dtype=np.float64)
    my = np.array([s.y for s in sensors], dtype=np.float64)
    myaw = np.array([s.yaw for s in sensors], dtype=np.float64)
    c, s = np.cos(traj.yaw)[:, None], np.sin(traj.yaw)[:, None]
    x = traj.x[:, None] + c * mx - s * my
    y = traj.y[:, None] + s * mx + c * my
    return x, y, wrap_angle(traj.yaw[:, None] + myaw)


def _cells(world: MapFile, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row, column (int64) of world points and whether they fall inside the grid."""
    ox, oy, oyaw = world.origin
    dx, dy = x - ox, y - oy
    c, s = math.cos(oyaw), math.sin(oyaw)
    u = (c * dx + s * dy) / world.resolution
    v = (-s * dx + c * dy) / world.resolution
    rows_n, cols_n = world.shape
    inside = (u >= 0) & (v >= 0) & (u < cols_n) & (v < rows_n)
    cols = np.where(inside, u, 0).astype(np.int64)
    rows = np.where(inside, v, 0).astype(np.int64)
    return rows, cols, inside


def _is_wall(world: MapFile, walls_flat: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    rows, cols, inside = _cells(world, x, y)
    return inside & walls_flat[rows * world.shape[1] + cols]


def cast_lobes(world: MapFile, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, half_angle: np.ndarray,
               max_range: float, *, rays: int = RAYS_PER_LOBE,
               step_fraction: float = STEP_FRACTION) -> np.ndarray:
    """Distance of the first echo of each sonar lobe, ``inf`` where none.

    Each lobe is a fan of ``rays`` rays from ``-half_angle`` to
    ``+half_angle`` about its axis; each ray is marched from the sensor in
    steps of ``step_fraction`` cells up to ``max_range`` and its first
    sample on an occupied cell is refined by bisection to the wall's edge.
    The lobe's echo is its nearest ray hit.

    Parameters
    ----------
    world : MapFile
    x, y, yaw : ndarray of float64, shape (n,)
        Sensor poses in the world frame.
    half_angle : ndarray of float64, shape (n,)
        Lobe half-angles, radians (12.5 deg for the Polaroid 6500, seed 002 §2).
    max_range : float
        Metres; hits beyond it are no echo.

    Returns
    -------
    ndarray of float64, shape (n,)
    """
    walls_flat = world.occupied.ravel()
    step = step_fraction * world.resolution
    d = np.arange(0.0, max_range + 0.5 * step, step, dtype=np.float64)  # (m,)
    fan = np.linspace(-1.0, 1.0, rays, dtype=np.float64)
    out = np.empty(len(x), dtype=np.float64)
    for lo in range(0, len(x), LOBES_PER_BATCH):
        sl = slice(lo, lo + LOBES_PER_BATCH)
        angle = yaw[sl, None] + half_angle[sl, None] * fan  # (b, rays)
        cx, cy = np.cos(angle)[..., None], np.sin(angle)[..., None]
        x0, y0 = x[sl, None, None], y[sl, None, None]
        hit = _is_wall(world, walls_flat, x0 + cx * d, y0 + cy * d)  # (b, rays, m)
        first = np.argmax(hit, axis=2)
        found = hit.any(axis=2)
        near = np.where(first > 0, d[np.maximum(first - 1, 0)], 0.0)  # last free sample
        far = d[first]
        ray_range = _refine(world, walls_flat, x0[..., 0], y0[..., 0], cx[..., 0], cy[..., 0], near, far)
        ray_range = np.where(found, ray_range, np.inf)
        out[sl] = ray_range.min(axis=1)
    out[out > max_range] = np.inf
    return out


def _refine(world, walls_flat, x0, y0, cx, cy, near, far):
    """Bisect [near, far] (free, wall) towards the wall's edge; returns the wall side."""
    for _ in range(REFINE_STEPS):
        mid = 0.5 * (near + far)
        wall = _is_wall(world, walls_flat, x0 + cx * mid, y0 + cy * mid)
        far = np.where(wall, mid, far)
        near = np.where(wall, near, mid)
    return far


# --- sensor effects ---------------------------------------------------------

def gaussian_noise(echoes: Echoes, rng: np.random.Generator, *, sigma_rel: float) -> Echoes:
    """Add Gaussian range noise with sigma = ``sigma_rel`` x distance to echoes.

    A sonar's relative error is about 1 % of the distance (seed 002 §1), so
    the default ``--noise`` is 0.01.  Readings without an echo keep the
    maximum range; noisy echoes are clipped to [0, max_range].  One normal
    draw is taken per reading, echo or not, so the random stream does not
    depend on the world.
    """
    z = rng.standard_normal(echoes.range.shape)
    noisy = echoes.range + z * (sigma_rel * echoes.range)
    noisy = np.clip(noisy, 0.0, echoes.max_range)
    return Echoes(np.where(echoes.echo, noisy, echoes.range), echoes.echo, echoes.max_range)


# --- the whole run ----------------------------------------------------------

def simulate_log(world: MapFile, traj: PoseTrack, sensors: Sequence[Sensor], *, sensor_range: float,
                 effects: Sequence[Effect], rng: np.random.Generator) -> Echoes:
    """Ray-cast every sensor at every step, then apply ``effects`` in order.

    Returns
    -------
    Echoes
        Shape (steps, sensors).
    """
    missing = [s.name for s in sensors if None in (s.x, s.y, s.yaw, s.half_angle)]
    if missing:
        raise InputError("", f"sensor {missing[0]} has no mount pose or lobe half-angle")
    sx, sy, syaw = sensor_poses(traj, sensors)
    half = np.broadcast_to(np.array([s.half_angle for s in sensors], dtype=np.float64), sx.shape)
    dist = cast_lobes(world, sx.ravel(), sy.ravel(), syaw.ravel(), half.ravel(), sensor_range)
    dist = dist.reshape(sx.shape)
    echo = np.isfinite(dist)
    echoes = Echoes(np.where(echo, dist, sensor_range), echo, sensor_range)
    for effect in effects:
        echoes = effect(echoes, rng)
    return echoes


def _fmt(values: np.ndarray) -> list[str]:
    """Fixed-point text of floats, with no ``-0.0000``."""
    out = [f"{v:.{DIGITS}f}" for v in values.tolist()]
    zero = f"{0:.{DIGITS}f}"
    return [zero if s == "-" + zero else s for s in out]


def format_log(traj: PoseTrack, names: Sequence[str], echoes: Echoes) -> str:
    """The CSV log: header, then per step one pose row and one row per sensor.

    Columns ``time,x,y,yaw,sensor,range`` (DESIGN.md §4); a pose row leaves
    sensor and range empty, a reading row leaves x, y and yaw empty.
    """
    t, x, y, yaw = (_fmt(a) for a in (traj.time, traj.x, traj.y, traj.yaw))
    r = _fmt(echoes.range.ravel())
    n = len(names)
    rows = ["time,x,y,yaw,sensor,range\n"]
    for k in range(len(traj)):
        rows.append(f"{t[k]},{x[k]},{y[k]},{yaw[k]},,\n")
        rows.extend(f"{t[k]},,,,{names[j]},{r[k * n + j]}\n" for j in range(n))
    return "".join(rows)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str, text: str, *, overwrite: bool) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder.

    Raises
    ------
    click.ClickException
        ``path`` exists and ``overwrite`` is False, or the folder cannot be written.
    """
    if os.path.exists(path) and not overwrite:
        raise click.ClickException(f"{path} already exists (use --overwrite to replace it)")
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    except OSError as err:
        raise click.ClickException(f"{path}: cannot write ({err.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError):
            raise click.ClickException(f"{path}: cannot write ({err.strerror})") from None
        raise


# --- the command ------------------------------------------------------------

_positive = click.FloatRange(min=0.0, min_open=True)


@click.command("simulate")
@click.argument("world", metavar="WORLD.yaml", type=click.Path(dir_okay=False))
@click.option("--robot", type=click.Choice(sorted(ROBOTS)), default="pioneer3dx", show_default=True,
              help="Robot preset: its sensors and their mounts.")
@click.option("--path", "path_csv", metavar="PATH.csv", type=click.Path(dir_okay=False), required=True,
              help="CSV of waypoints with columns x, y (metres, world frame).")
@click.option("--speed", type=_positive, default=0.4, show_default=True, help="Driving speed, m/s.")
@click.option("--rate", type=_positive, default=5.0, show_default=True,
              help="Steps per second; every sensor fires at every step.")
@click.option("--noise", type=click.FloatRange(min=0.0), default=0.01, show_default=True,
              help="Range noise sigma as a fraction of the distance (seed 002: about 1 %).")
@click.option("--sensor-range", type=_positive, default=5.0, show_default=True,
              help="Maximum range, m; no echo within it reads as this value.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the noise generator.")
@click.option("-o", "--output", metavar="OUT.csv", type=click.Path(dir_okay=False), required=True,
              help="The CSV log to write.")
@click.option("--overwrite", is_flag=True, help="Replace OUT.csv if it exists.")
def simulate(world, robot, path_csv, speed, rate, noise, sensor_range, seed, output, overwrite):
    """Simulate a robot's range sensors in a map_server world; write a CSV log.

    The robot drives the waypoints of PATH.csv at --speed, yaw along the
    direction of travel, turning in place at corners.  At every step (--rate
    per second) every sensor fires; the log holds one pose row per step and
    one reading row per sensor.  Output is identical for identical inputs and
    --seed.

    \b
    Example:
        certgrid simulate corridor_world.yaml --robot pioneer3dx \\
            --path corridor_path.csv --seed 0 -o corridor.csv
    """
    if os.path.exists(output) and not overwrite:
        raise click.ClickException(f"{output} already exists (use --overwrite to replace it)")
    try:
        world_map = load_map(world)
        points, lines = load_waypoints(path_csv)
        check_path(world_map, points, lines, path_csv)
        traj = drive(points, speed=speed, rate=rate)
        sensors = ROBOTS[robot]()
        effects = [functools.partial(gaussian_noise, sigma_rel=noise)]
        echoes = simulate_log(world_map, traj, sensors, sensor_range=sensor_range, effects=effects,
                              rng=np.random.default_rng(seed))
    except InputError as err:
        raise click.ClickException(str(err)) from None
    write_atomic(output, format_log(traj, [s.name for s in sensors], echoes), overwrite=overwrite)


if __name__ == "__main__":  # python -m certgrid.cli.simulate, until `certgrid simulate` is registered
    simulate(prog_name="certgrid simulate")

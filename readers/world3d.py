"""Simulated 3-D worlds and the 3-D range sensors a robot carries through them.

A :class:`World3D` is a set of solid axis-aligned boxes (walls, furniture, a floor slab whose
top is ``z = 0``), built from boxes (:func:`box_world`), from a map_server map whose occupied
cells are extruded to a wall height (:func:`extruded_world`), or by name (:data:`WORLDS`:
``room``, a room of 4 x 3 x 2 m with one box in it, and ``building``, 50 x 50 x 5 m of rooms,
corridors, doors with lintels, tables and cabinets; their faces lie just inside the voxels
the truth calls occupied, :data:`SHRINK`).

Ray casting is exact: the slab method (a ray meets a box where it is inside all three slabs), vectorised
over rays x boxes and chunked so that at most :data:`CHUNK` ray-box pairs are held at once
(:func:`cast_boxes`).  A ray that starts inside a box hits it at distance 0.

Sensors (:class:`DepthSpec`, :class:`LidarSpec`) are ``points`` sensors with a 3-D mount
(``x, y, z, roll, pitch, yaw`` in the robot frame, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``,
:func:`~certgrid.readers.base.rotation_rpy`).  Their points are given in the **sensor frame**
(x forward, y left, z up, as REP 103 puts a body frame; not a camera's optical frame), the
frame whose mount ``/tf_static`` carries, so that certgrid's readers place them through that
mount as any PointCloud2.  A ray that meets nothing within the sensor's max range gives no
point: no-returns are dropped, never written at max range (a point at max range would read
as an obstacle to a reader that does not know the range).

:func:`simulate3d` drives the robot as the 2-D simulator does
(:func:`~certgrid.readers.driving.drive`, z = 0) and returns a
:class:`~certgrid.readers.recording.Recording` whose ``z`` holds the points' heights, which
:func:`~certgrid.readers.recording.write_log` writes as MCAP or ROS 1 / ROS 2 bags.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from certgrid.readers.base import MAX_COORD, InputError, ParamName, PoseTrack, Sensor, rotation_rpy
from certgrid.readers.driving import as_waypoints, check_path, drive, load_waypoints, loop_waypoints, path_duration
from certgrid.readers.mapfile import FREE, OCCUPIED, Map, load_map
from certgrid.readers.recording import DIGITS, Recording, quantize

__all__ = [
    "CHUNK",
    "WALL_HEIGHT",
    "World3D",
    "box_world",
    "extruded_world",
    "named_world",
    "WORLDS",
    "cast_boxes",
    "cast_from",
    "cast_world",
    "footprint",
    "DepthSpec",
    "LidarSpec",
    "SENSORS3D",
    "sensor_directions",
    "BAND",
    "sensor_config",
    "simulate3d",
]

#: Most ray-box pairs one slab test holds at once (each pair costs about 100 bytes in flight).
CHUNK = 1 << 20
#: Wall height (m) of a map_server map extruded without one.
WALL_HEIGHT = 2.0
#: Thickness (m) of the floor slab under ``z = 0``.
FLOOR = 0.2
#: Height band (m) of the robot's body: a path must not cross a box that reaches into it.
BODY = (0.02, 1.0)


@dataclass(frozen=True, eq=False)
class World3D:
    """Solid axis-aligned boxes: box ``n`` is ``[lo[n], hi[n]]`` (x, y, z metres, closed).

    ``path`` is a default route (waypoints, (p, 2) float64) for the robot, or None.
    """

    name: str
    lo: np.ndarray  # float64 (n, 3)
    hi: np.ndarray  # float64 (n, 3)
    path: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.lo)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The smallest box holding every box: ``(lo (3,), hi (3,))``."""
        return self.lo.min(axis=0), self.hi.max(axis=0)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether each point ((n, 3) float64) lies in some box (closed boxes), chunked like the casts."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        out = np.zeros(len(p), bool)
        step = max(1, CHUNK // max(len(self), 1))
        for a in range(0, len(p), step):
            q = p[a : a + step, None, :]
            out[a : a + step] = ((q >= self.lo) & (q <= self.hi)).all(axis=2).any(axis=1)
        return out


def box_world(boxes, name: str = "boxes", path=None, where: str = "boxes") -> World3D:
    """A world of boxes given as ``(n, 6)`` numbers ``xmin, ymin, zmin, xmax, ymax, zmax``.

    Raises
    ------
    InputError
        No box, a non-finite or out-of-range coordinate, or a box whose minimum is not below its
        maximum on every axis.
    """
    a = np.asarray(boxes, np.float64)
    if a.ndim != 2 or a.shape[1] != 6 or not len(a):
        raise InputError(where, f"needs boxes of six numbers (xmin, ymin, zmin, xmax, ymax, zmax), got shape {a.shape}")
    if not np.isfinite(a).all() or np.abs(a).max() > MAX_COORD:
        raise InputError(where, f"box coordinates must be finite and within {MAX_COORD:g} m")
    bad = np.flatnonzero(~(a[:, :3] < a[:, 3:]).all(axis=1))
    if len(bad):
        raise InputError(where, f"box {int(bad[0])}: each minimum must be below its maximum, got {a[bad[0]].tolist()}")
    return World3D(name, a[:, :3].copy(), a[:, 3:].copy(), None if path is None else np.asarray(path, np.float64))


def _floor(lo_xy, hi_xy) -> list[float]:
    return [lo_xy[0], lo_xy[1], -FLOOR, hi_xy[0], hi_xy[1], 0.0]


def extruded_world(world: Map | str | os.PathLike, height: float = WALL_HEIGHT) -> World3D:
    """A map_server map's occupied cells as walls ``height`` metres high, over a floor slab.

    Each row's runs of occupied cells become one box (so a wall is a few boxes, not one per
    cell); the floor covers the map.  The map must not be turned (origin yaw 0).
    """
    m = load_map(os.fspath(world)) if isinstance(world, (str, os.PathLike)) else world
    if m.origin[2] != 0:
        raise InputError(m.path, "a turned map (origin yaw not 0) cannot be extruded into boxes")
    if not (math.isfinite(height) and 0 < height <= MAX_COORD):
        raise InputError(ParamName("height"), f"must be a finite number > 0, not {height!r}")
    occ = np.asarray(m.occupied, bool)
    r, (ox, oy, _) = m.resolution, m.origin
    pad = np.zeros((occ.shape[0], 1), bool)
    edges = np.diff(np.hstack([pad, occ, pad]).astype(np.int8), axis=1)
    rows, starts = np.nonzero(edges == 1)
    _, stops = np.nonzero(edges == -1)
    boxes = [
        [ox + a * r, oy + i * r, 0.0, ox + b * r, oy + (i + 1) * r, height] for i, a, b in zip(rows, starts, stops)
    ]
    h, w = occ.shape
    boxes.append(_floor((ox, oy), (ox + w * r, oy + h * r)))
    return box_world(boxes, os.path.splitext(os.path.basename(m.path))[0], where=m.path)


#: The built-in worlds are laid out on a 0.1 m grid, every box then shrunk by this (m) on each
#: face: a return from a face falls in a voxel whose centre lies inside the box, on lattices of
#: 0.1, 0.05 and 0.025 m, so that the returns and the truth agree (and the floor's top is 1 cm
#: below z = 0).  Boxes that meet overlap by at least a grid step, so no gap opens between them.
SHRINK = 0.01


def _built(boxes: list[list[float]], name: str, path) -> World3D:
    a = np.asarray(boxes, np.float64)
    return box_world(np.hstack([a[:, :3] + SHRINK, a[:, 3:] - SHRINK]), name, path=path)


def _room() -> World3D:
    """4 x 3 m outside, walls 0.1 m thick and 2 m high, a 0.5 m box at x 2.5..3, y 1..1.5, a floor."""
    walls = [
        [0, 0, -0.1, 4, 0.1, 2],
        [0, 2.9, -0.1, 4, 3, 2],
        [0, 0, -0.1, 0.1, 3, 2],
        [3.9, 0, -0.1, 4, 3, 2],
        [2.5, 1.0, -0.1, 3.0, 1.5, 0.5],
        _floor((0, 0), (4, 3)),
    ]
    return _built(walls, "room", path=[[0.6, 2.2], [2.6, 2.2]])


def _wall(axis: int, a: float, b: float, at: float, doors=(), h: float = 5.0):
    """A wall 0.2 m thick along x (axis 0) or y (axis 1) from ``a`` to ``b``, centred on ``at``,
    with a door 1.2 m wide centred on each of ``doors``, under a lintel from 2.1 m up."""
    gaps = [(c - 0.6, c + 0.6) for c in sorted(doors)]
    cuts = [a] + [c for g in gaps for c in g] + [b]
    spans = [(cuts[i], cuts[i + 1], -0.1, h) for i in range(0, len(cuts), 2)]
    spans += [(u - 0.1, v + 0.1, 2.1, h) for u, v in gaps]
    out = []
    for u, v, z0, z1 in spans:
        lo, hi = [u, at - 0.1, z0], [v, at + 0.1, z1]
        if axis == 1:
            lo[:2], hi[:2] = lo[1::-1], hi[1::-1]
        out.append(lo + hi)
    return out


def _furniture(x0: float, y0: float) -> list[list[float]]:
    """A table (a top 0.8 m high on four legs) and a cabinet (1.8 m high) in the 12 x 12 m room
    whose corner is (x0, y0)."""
    cx, cy = x0 + 6.0, y0 + 6.0
    top = [cx - 0.8, cy - 0.4, 0.7, cx + 0.8, cy + 0.4, 0.8]
    legs = [[lx, ly, -0.1, lx + 0.1, ly + 0.1, 0.8] for lx in (cx - 0.8, cx + 0.7) for ly in (cy - 0.4, cy + 0.3)]
    cabinet = [x0 + 1.0, y0 + 0.3, -0.1, x0 + 2.0, y0 + 0.8, 1.8]
    return [top, *legs, cabinet]


def _building() -> World3D:
    """50 x 50 x 5 m: two corridors (1.8 m clear) crossing at the centre, sixteen 12 x 12 m
    rooms (four a quadrant), doors 1.2 m wide and 2.1 m high onto the corridors and between
    rooms, a table and a cabinet in every room, a floor slab."""
    boxes: list[list[float]] = []
    for axis in (0, 1):
        boxes += _wall(axis, -0.1, 50.1, 0.0) + _wall(axis, -0.1, 50.1, 50.0)  # outer walls
        for at in (24.0, 26.0):  # corridor walls, a door into each room beside them
            boxes += _wall(axis, 0.0, 24.1, at, [5.6, 17.6]) + _wall(axis, 25.9, 50.0, at, [32.6, 44.6])
        for at in (12.0, 38.0):  # walls between the rooms of a quadrant, a door in each
            boxes += _wall(axis, 0.0, 24.0, at, [8.6]) + _wall(axis, 26.0, 50.0, at, [40.6])
    for x0 in (0.0, 12.0, 26.0, 38.0):
        for y0 in (0.0, 12.0, 26.0, 38.0):
            boxes += _furniture(x0, y0)
    boxes.append(_floor((-0.1, -0.1), (50.1, 50.1)))
    path = [[2, 25], [25, 25], [25, 48], [25, 2], [25, 25], [48, 25]]
    return _built(boxes, "building", path)


#: Built-in worlds by name.
WORLDS = {"room": _room, "building": _building}


def named_world(name: str) -> World3D:
    """A built-in world (:data:`WORLDS`), or a map_server YAML extruded to :data:`WALL_HEIGHT`."""
    if name in WORLDS:
        return WORLDS[name]()
    if name.endswith((".yaml", ".yml")):
        return extruded_world(name)
    raise InputError(ParamName("world3d"), f"unknown 3-D world {name!r} (known: {', '.join(WORLDS)}, or a map .yaml)")


# --- ray casting ----------------------------------------------------------------


def cast_boxes(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Distance along each ray to the first box it meets (slab method), ``inf`` for none.

    For a ray ``o + t d`` and one axis, the slab ``lo <= x <= hi`` is crossed for ``t`` between
    ``(lo - o) / d`` and ``(hi - o) / d``; the ray is in the box for ``t`` in
    ``[max of the entries, min of the exits]`` over the three axes, and hits it if that interval
    is not empty and ends at ``t >= 0``; the hit is at ``max(entry, 0)`` (0 for a ray that
    starts inside).  An axis with ``d = 0`` is crossed for every ``t`` if ``lo <= o <= hi``,
    else never.

    Parameters
    ----------
    lo, hi : ndarray of float64, shape (m, 3)
    origin, direction : ndarray of float64, shape (n, 3)
        Directions need not be unit vectors; distances are in units of ``|d|``.

    Returns
    -------
    ndarray of float64, shape (n,)
    """
    o = np.asarray(origin, np.float64).reshape(-1, 3)
    d = np.asarray(direction, np.float64).reshape(-1, 3)
    out = np.full(len(o), np.inf)
    if not len(lo):
        return out
    step = max(1, CHUNK // len(lo))
    for a in range(0, len(o), step):
        oc, dc = o[a : a + step, None, :], d[a : a + step, None, :]
        flat = dc == 0
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - oc) / dc, (hi - oc) / dc
        within = (oc >= lo) & (oc <= hi)
        enter = np.where(flat, np.where(within, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=2)
        leave = np.where(flat, np.where(within, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=2)
        hit = (enter <= leave) & (leave >= 0)
        out[a : a + step] = np.where(hit, np.maximum(enter, 0.0), np.inf).min(axis=1)
    return out


def cast_from(lo: np.ndarray, hi: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """:func:`cast_boxes` for rays that share one origin ``point`` (3,), as a sensor's rays of one
    scan do: the slab offsets ``lo - point``, ``hi - point`` are worked out once per box, and each
    ray-box pair costs two products with ``1 / d``.  An offset of exactly 0 (the origin on a face)
    is taken as a hair inside the box, so ``0 x inf`` never arises (``d + 0.0`` makes ``-0.0``
    +0: an axis with ``d = 0`` has ``1 / d = +inf``); the distances are those of
    :func:`cast_boxes`."""
    p = np.asarray(point, np.float64).reshape(3)
    d = np.asarray(direction, np.float64).reshape(-1, 3)
    out = np.full(len(d), np.inf)
    if not len(lo):
        return out
    near, far = np.asarray(lo, np.float64) - p, np.asarray(hi, np.float64) - p
    near[near == 0] = -_HAIR
    far[far == 0] = _HAIR
    with np.errstate(divide="ignore"):
        inv = 1.0 / (d + 0.0)
    step = max(1, CHUNK // len(near))
    for a in range(0, len(d), step):
        enter = leave = None
        for k in range(3):  # axis by axis on contiguous (rays, boxes) arrays
            t1, t2 = (
                np.multiply.outer(inv[a : a + step, k], near[:, k]),
                np.multiply.outer(inv[a : a + step, k], far[:, k]),
            )
            lo_k, hi_k = np.minimum(t1, t2), np.maximum(t1, t2, out=t2)
            enter = lo_k if enter is None else np.maximum(enter, lo_k, out=enter)
            leave = hi_k if leave is None else np.minimum(leave, hi_k, out=leave)
        hit = (enter <= leave) & (leave >= 0)
        np.maximum(enter, 0.0, out=enter)
        enter[~hit] = np.inf
        out[a : a + step] = enter.min(axis=1)
    return out


#: The offset (m) standing in for a slab offset of exactly 0 in :func:`cast_from`.
_HAIR = 1e-300


def _near(world: World3D, point: np.ndarray, reach: float) -> np.ndarray:
    """Indices of the boxes within ``reach`` of ``point`` (3,): the only ones its rays can meet."""
    gap = np.maximum(np.maximum(world.lo - point, point - world.hi), 0.0)
    return np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= reach * reach)


def cast_world(world: World3D, origin, direction, max_range: float = np.inf) -> np.ndarray:
    """Distance (m) along unit ``direction`` rays from ``origin`` ((n, 3) float64 each) to the
    world's first box, ``inf`` where nothing is within ``max_range`` (boxes out of reach of
    every origin are not tested)."""
    o = np.asarray(origin, np.float64).reshape(-1, 3)
    keep = np.arange(len(world))
    if math.isfinite(max_range) and len(o):
        centre, spread = (o.min(axis=0) + o.max(axis=0)) / 2, float(np.ptp(o, axis=0).max(initial=0.0))
        keep = _near(world, centre, max_range + spread)
    if len(o) and (o == o[0]).all():
        d = cast_from(world.lo[keep], world.hi[keep], o[0], direction)
    else:
        d = cast_boxes(world.lo[keep], world.hi[keep], o, direction)
    return np.where(d <= max_range, d, np.inf)


def footprint(world: World3D, resolution: float = 0.05, band: tuple[float, float] = BODY, around=None) -> Map:
    """The world seen from above as a map_server map: a cell is occupied where a box reaching into
    the height ``band`` covers its centre, free elsewhere; for checking and planning paths.  It
    covers the world's bounds, and ``around`` ((p, 2) points) with a metre to spare."""
    lo, hi = world.bounds
    if around is not None and len(around):
        lo = np.minimum(lo, np.r_[np.min(around, axis=0) - 1.0, lo[2]])
        hi = np.maximum(hi, np.r_[np.max(around, axis=0) + 1.0, hi[2]])
    w, h = (int(math.ceil((hi[k] - lo[k]) / resolution)) for k in (0, 1))
    xs = lo[0] + (np.arange(w) + 0.5) * resolution
    ys = lo[1] + (np.arange(h) + 0.5) * resolution
    occ = np.zeros((h, w), bool)
    for b in np.flatnonzero((world.hi[:, 2] >= band[0]) & (world.lo[:, 2] <= band[1])):
        cols = (xs >= world.lo[b, 0]) & (xs <= world.hi[b, 0])
        rows = (ys >= world.lo[b, 1]) & (ys <= world.hi[b, 1])
        occ[np.ix_(rows, cols)] = True
    values = np.where(occ, OCCUPIED, FREE).astype(np.int8)
    return Map(
        f"{world.name} (3-D world)",
        "map_server",
        "map_server",
        occ.astype(np.float64),
        np.ones_like(occ),
        resolution,
        (float(lo[0]), float(lo[1]), 0.0),
        values=values,
    )


# --- sensors ------------------------------------------------------------------------


@dataclass(frozen=True)
class DepthSpec:
    """A depth camera: ``width x height`` pixels over ``fov`` radians across, a pinhole (square
    pixels, focal ``width / 2 / tan(fov / 2)`` px), ranges to ``max_range`` m; mounted at
    ``x, y, z`` (m) and ``roll, pitch, yaw`` (rad; pitch > 0 looks down)."""

    width: int = 33
    height: int = 25
    fov: float = math.radians(70.0)
    max_range: float = 6.0
    x: float = 0.1
    y: float = 0.0
    z: float = 0.5
    roll: float = 0.0
    pitch: float = math.radians(10.0)
    yaw: float = 0.0
    name: str = "depth_camera"


@dataclass(frozen=True)
class LidarSpec:
    """A multi-beam lidar: ``rings`` beams spread over ``vfov`` radians of elevation (edge to edge),
    each swept over ``steps`` azimuths around the full circle, ranges to ``max_range`` m."""

    rings: int = 16
    steps: int = 90
    vfov: float = math.radians(30.0)
    max_range: float = 10.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.8
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    name: str = "lidar"


#: The 3-D sensors by name, with their default specs.
SENSORS3D = {"depth": DepthSpec, "lidar": LidarSpec}


def sensor_directions(spec: DepthSpec | LidarSpec) -> np.ndarray:
    """Unit ray directions (float64 (n, 3)) in the sensor frame (x forward, y left, z up).

    Depth camera: pixel ``(row, col)`` (row 0 at the top) looks along
    ``(f, -(col + 0.5 - width / 2), -(row + 0.5 - height / 2))``, normalised, rows first;
    an odd width and height put the centre pixel on the axis.  Lidar: ring ``i`` at elevation
    ``-vfov/2 + i vfov/(rings - 1)``, azimuth ``-pi + 2 pi j / steps``, rings first.
    """
    if isinstance(spec, DepthSpec):
        f = spec.width / 2 / math.tan(spec.fov / 2)
        v, u = np.mgrid[0 : spec.height, 0 : spec.width].astype(np.float64)
        d = np.stack([np.full(u.size, f), -(u.ravel() + 0.5 - spec.width / 2), -(v.ravel() + 0.5 - spec.height / 2)], 1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    e = np.linspace(-spec.vfov / 2, spec.vfov / 2, spec.rings) if spec.rings > 1 else np.zeros(1)
    a = -math.pi + 2 * math.pi * np.arange(spec.steps) / spec.steps
    e, a = np.meshgrid(e, a, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=2).reshape(-1, 3)


def _check_spec(spec: DepthSpec | LidarSpec) -> None:
    counts = ("width", "height") if isinstance(spec, DepthSpec) else ("rings", "steps")
    for name in counts:
        v = getattr(spec, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise InputError(ParamName(f"sensor.{name}"), f"must be a whole number of at least 1, not {v!r}")
    for name, high in (("max_range", MAX_COORD), ("fov", math.radians(170.0)), ("vfov", math.pi)):
        v = getattr(spec, name, None)
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        if v is not None and not (number and 0 < v <= high):
            raise InputError(ParamName(f"sensor.{name}"), f"must be a number in (0, {high:g}], not {v!r}")
    for name in ("x", "y", "z", "roll", "pitch", "yaw"):
        v = getattr(spec, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not abs(v) <= MAX_COORD:
            raise InputError(ParamName(f"sensor.{name}"), f"must be a finite number within {MAX_COORD:g}, not {v!r}")


def _mount(spec) -> Sensor:
    return Sensor(
        spec.name,
        kind="points",
        x=spec.x,
        y=spec.y,
        yaw=spec.yaw,
        z=spec.z,
        roll=spec.roll,
        pitch=spec.pitch,
        half_angle=0.0,
        max_range=spec.max_range,
    )


#: Heights (m, robot frame) of the points a 2-D map of a 3-D run keeps: above the floor, below the doors' lintels.
BAND = (0.1, 2.0)


def sensor_config(sensor: Sensor, band: tuple[float, float] = BAND) -> str:
    """The TOML table ``certgrid build`` reads beside a simulated log: the sensor's max range,
    which a PointCloud2 cannot carry, and the height band a 2-D map keeps (docs/config.md)."""
    return (
        "# The simulated sensor's range, which PointCloud2 has no field for, and the heights a 2-D map keeps.\n"
        f"[sensors.{sensor.name}]\nmax_range = {sensor.max_range!r}\nz_min = {band[0]!r}\nz_max = {band[1]!r}\n"
    )


def _waypoints(world: World3D, path, loop: bool, clearance: float):
    if loop:
        points = loop_waypoints(footprint(world), clearance)
        return points, list(range(1, len(points) + 1)), f"{world.name} (loop)", "waypoints"
    if isinstance(path, (str, os.PathLike)):
        return (*load_waypoints(os.fspath(path)), os.fspath(path), "lines")
    points = world.path if path is None else as_waypoints(path, ParamName("path"))
    if points is None:
        raise InputError(
            ParamName("path"), f"world {world.name} has no route of its own: give path or loop", params=("path", "loop")
        )
    return points, list(range(1, len(points) + 1)), ParamName("path"), "waypoints"


def _scan(world: World3D, track: PoseTrack, k: int, sensor: Sensor, dirs: np.ndarray) -> np.ndarray:
    """Step ``k``'s ranges (m, inf: none) of the rays ``dirs`` (sensor frame) of a sensor."""
    c, s = math.cos(track.yaw[k]), math.sin(track.yaw[k])
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rot = turn @ rotation_rpy(sensor.roll, sensor.pitch, sensor.yaw)
    origin = np.array([track.x[k], track.y[k], 0.0]) + turn @ np.array([sensor.x, sensor.y, sensor.z])
    return cast_world(world, np.broadcast_to(origin, dirs.shape), dirs @ rot.T, sensor.max_range)


def simulate3d(
    world: World3D | str,
    sensor: DepthSpec | LidarSpec | str = "depth",
    *,
    path: str | os.PathLike | np.ndarray | Sequence[Sequence[float]] | None = None,
    loop: bool = False,
    clearance: float = 0.5,
    speed: float = 0.4,
    rate: float = 5.0,
    noise: float = 0.0,
    seed: int = 0,
    max_readings: int = 10_000_000,
) -> Recording:
    """Drive a robot through a 3-D world and record a 3-D sensor's point clouds.

    The robot drives ``path`` (the world's own route if None; or a loop round the free space
    of its :func:`footprint`) at ``speed``, ``rate`` steps a second, on the floor (z = 0);
    at every step the sensor casts its rays (:func:`sensor_directions`) from its mount.  A ray
    meeting a box within the max range gives a point at distance ``d + e``, ``e`` drawn from
    ``N(0, (noise d)^2)`` (``default_rng(seed)``; [Ivanjko09] §1: about 1 % of the distance);
    one meeting nothing gives none.

    Returns
    -------
    Recording
        One column per ray: ``range`` the horizontal distance ``hypot(x, y)`` and ``z`` the
        height of the point in the sensor frame, rounded to 0.1 mm (``numpy.round``: a 3-D run
        has no CSV text to agree with), ``column_bearing`` ``atan2(y, x)``; times and poses
        quantised as the 2-D recordings are; ``emit`` False for no-returns.

    Raises
    ------
    InputError
        An unknown world or sensor, a path that leaves the world or crosses a box in the
        robot's height band, an option out of range, more than ``max_readings`` readings.
    """
    world = named_world(world) if isinstance(world, str) else world
    spec = SENSORS3D[sensor]() if isinstance(sensor, str) and sensor in SENSORS3D else sensor
    if not isinstance(spec, (DepthSpec, LidarSpec)):
        raise InputError(ParamName("sensor3d"), f"unknown 3-D sensor {sensor!r} (known: {', '.join(SENSORS3D)})")
    _check_spec(spec)
    for name, v in (("speed", speed), ("rate", rate), ("noise", noise)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 or name == "noise" and v == 0)):
            raise InputError(
                ParamName(name), f"must be a finite number {'>=' if name == 'noise' else '>'} 0, not {v!r}"
            )
    points, lines, where, unit = _waypoints(world, path, loop, clearance)
    check_path(footprint(world, around=points), points, lines, where, unit=unit)
    dirs = sensor_directions(spec)
    steps = math.floor(path_duration(points, speed=speed) * rate + 1e-9) + 1
    if steps * len(dirs) > max_readings:
        raise InputError(where, f"the run would log {steps * len(dirs):.3g} readings, more than {max_readings:,}")
    track = drive(points, speed=speed, rate=rate)
    mount = _mount(spec)
    dist = np.stack([_scan(world, track, k, mount, dirs) for k in range(len(track))])
    hit = np.isfinite(dist)
    if noise > 0:
        dist = dist + np.random.default_rng(seed).normal(0.0, 1.0, dist.shape) * noise * np.where(hit, dist, 0.0)
    dist = np.where(hit, np.maximum(dist, 0.0), 0.0)
    flat = np.hypot(dirs[:, 0], dirs[:, 1])
    pose = np.stack([quantize(track.x), quantize(track.y), quantize(track.yaw)], axis=1)
    return Recording(
        [mount],
        quantize(track.time),
        pose,
        np.zeros(len(dirs), np.int64),
        np.arctan2(dirs[:, 1], dirs[:, 0]).astype(np.float32),
        np.round(dist * flat, DIGITS),
        hit,
        None,
        {},
        z=np.round(dist * dirs[:, 2], DIGITS),
    )

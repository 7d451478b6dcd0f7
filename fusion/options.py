"""What a map build needs: :class:`BuildOptions`, one frozen value with keyword defaults.

The command line's ``certgrid build`` and ``certgrid info`` options map onto these fields
(``--group`` is ``groups``, ``--set`` is ``sets``, ``--poses`` is ``poses_from``); a
Python caller gives them as keywords::

    BuildOptions(method="dempster", resolution=0.05, start=10.0, end=40.0)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from certgrid.readers import ReadOptions
from certgrid.readers.base import CLOCK_JUMPS, InputError, ParamName
from certgrid.readers.config import MAX_FOOTPRINT_M
from certgrid.readers.rosdepth import DEPTH_STRIDES

from . import METHODS, PRESETS
from .pipeline import MAX_CELLS
from .robotframe import FRAMES

__all__ = [
    "BuildOptions",
    "FUSION_ORDERS",
    "ENGINES",
    "FRAMES",
    "FRAME_FIELDS",
    "MAX_PARTS",
    "MAX_SNAPSHOTS",
    "VOXEL_METHODS",
    "NOT_3D",
    "check_3d",
]

FUSION_ORDERS = ("reading", "sensor")
ENGINES = ("local", "dask")
#: Bounds on the work one build may ask for: each part is a map held until the merge, each
#: snapshot a map kept (and a picture written).
MAX_PARTS = 100
MAX_SNAPSHOTS = 1000
#: The fields naming tf frames of a ROS log (the reader's ``extra`` keys of the same names).
FRAME_FIELDS = ("base_frame", "fixed_frame")


@dataclass(frozen=True)
class BuildOptions:
    """Everything a map build needs besides the log.

    Parameters
    ----------
    method : str
        The calculus, a key of ``certgrid.fusion.METHODS`` (``bayes``, ``dempster``, ...).
    preset : str, optional
        Parameter values of another paper for the calculus (``ribo-pinz``); default [Ivanjko09]'s.
    fusion : {"reading", "sensor"}
        Every reading into one grid, or one grid per sensor group combined by the calculus's rule.
    groups : mapping of str to sequence of str, optional
        Sensor groups for ``fusion="sensor"``: group name -> shell patterns over sensor names and
        topics; default one group per sensor kind.
    config_path : str, optional
        TOML config; default the log's stem + ``.toml`` beside the log, if there is one.
    robot : str, optional
        Built-in robot preset (sensor geometry), over the config's ``[robot] preset``.
    sets : tuple of str
        ``KEY=VALUE`` overrides of config keys (``"method.bayes.p_o=0.6"``).
    resolution : float, optional
        Cell size (m); default the config's, else 0.1.
    bounds : (xmin, ymin, xmax, ymax), optional
        Map extent (m); default what the log saw: the pose track and the end points of its returns.
    max_range : float, optional
        Every sensor's max range (m), over the log's and the config's.
    z_min, z_max : float, optional
        Every sensor's band of end-point heights (m, robot base frame), over the config's:
        readings ending below ``z_min`` (the floor) or above ``z_max`` are dropped (counted).
    topics : tuple of str
        Read only these topics (bag and MCAP logs), line types (CARMEN) or sensor names (CSV).
    pose_source : str, optional
        The pose topic when the log has several.
    start, end : float, optional
        Read only the readings in ``[start, end)``, seconds from the log's start.
    clock_jumps : {"sort", "drop"}
        Readings whose time runs backwards: sorted into time order, or dropped (counted).
    base_frame : str, optional
        The robot's base frame in a ROS log's tf tree (``base_link``, ``robot1/base_link``); default
        the config's ``[robot] base_frame``, else found from the tree.
    fixed_frame : str, optional
        The tf frame the poses are in (``map``, ``odom``); default the config's ``[robot]
        fixed_frame``, else the tf tree's root.
    max_chunk_bytes : int, optional
        Refuse an MCAP or bag chunk (or a ROS 2 message) of more bytes than this, uncompressed, before
        decompressing it [default: the readers' 1 GiB].
    max_stdin_bytes : int, optional
        Refuse a log on standard input (``-``) of more bytes than this [default: 4 GiB].
    poses_from : str, optional
        Take the robot poses from this log (any format) instead of the map's log.
    max_pose_gap : float, optional
        Drop readings between two poses more than this many seconds apart.
    footprint_radius : float, optional
        The robot's radius (m), over the config's ``[robot] footprint_radius`` / ``footprint``: the
        cells under the robot along its path get the calculus's free-space evidence ([Moravec88]);
        default the config's outline, else none.
    max_cells : int
        Refuse, before allocating, a map of more cells.
    decay : float, optional
        Evidence evaporates toward the prior as exp(-decay * age in s) (bayes, dempster, fuzzy).
    snapshot_every : float, optional
        Also keep the map every so many seconds (``MapResult.snapshots``).
    parts : int
        Build the log as this many time windows and merge them (calculi that combine maps).
    engine : {"local", "dask"}
        Where parts are built: local processes, or a Dask cluster.
    scheduler : str, optional
        The Dask scheduler's address for ``engine="dask"``; default a local cluster.
    jobs : int
        Worker processes for the parts (or the local Dask cluster's workers).
    frame : {"world", "robot"}
        The map's frame: the log's own, or the robot's at the last reading of the last ``window``
        seconds, older readings blurred by the odometry drift since ([Moravec88]; the robot at
        (0, 0) heading along +x; :mod:`~certgrid.fusion.robotframe`).
    window : float, optional
        ``frame="robot"``: the seconds of readings before the last one that go in [default: 60].
    strict : bool
        A map with warnings (``result.info["warnings"]``: one pose or time for many scans, most
        readings no-returns, almost no occupied cells, poses that jump) is an error
        (:class:`~certgrid.fusion.suspect.SuspectMap`), not a result.
    """

    method: str = "bayes"
    preset: str | None = None
    fusion: str = "reading"
    groups: Mapping[str, tuple[str, ...]] | None = None
    config_path: str | None = None
    robot: str | None = None
    sets: tuple[str, ...] = ()
    resolution: float | None = None
    bounds: tuple[float, float, float, float] | None = None
    max_range: float | None = None
    z_min: float | None = None
    z_max: float | None = None
    topics: tuple[str, ...] = ()
    pose_source: str | None = None
    start: float | None = None
    end: float | None = None
    clock_jumps: str = "sort"
    base_frame: str | None = None
    fixed_frame: str | None = None
    max_chunk_bytes: int | None = None
    max_stdin_bytes: int | None = None
    poses_from: str | None = None
    max_pose_gap: float | None = None
    footprint_radius: float | None = None
    max_cells: int = MAX_CELLS
    decay: float | None = None
    snapshot_every: float | None = None
    parts: int = 1
    engine: str = "local"
    scheduler: str | None = None
    jobs: int = 1
    strict: bool = False
    frame: str = "world"
    window: float | None = None
    #: Reader options beyond these (a reader plugin's own), passed on as they are.
    reader_extra: Mapping = field(default_factory=dict)

    def __post_init__(self):
        for name in ("sets", "topics"):  # a list given for a tuple
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.groups is not None:
            groups = {str(k): tuple(v) for k, v in dict(self.groups).items()}
            object.__setattr__(self, "groups", groups or None)  # none given: one group per sensor kind
        problem = options_problem(self)
        if problem:
            name, why, named = problem
            raise InputError(ParamName(name), why, params=named)

    @property
    def in_parts(self) -> bool:
        """Whether the log is built as time windows merged (``parts > 1`` or on a Dask cluster)."""
        return self.parts > 1 or self.engine == "dask"

    def read_options(self) -> ReadOptions:
        """The reader's options for the map's own log."""
        return ReadOptions(
            topics=self.topics,
            pose_source=self.pose_source,
            start=self.start,
            end=self.end,
            extra={
                **self.reader_extra,
                "clock_jumps": self.clock_jumps,
                **({"max_chunk_bytes": self.max_chunk_bytes} if self.max_chunk_bytes else {}),
                **({"max_stdin_bytes": self.max_stdin_bytes} if self.max_stdin_bytes else {}),
                **{k: getattr(self, k) for k in FRAME_FIELDS if getattr(self, k) is not None},
                **({"scan_jobs": self.jobs} if self.parts > 1 and self.jobs > 1 and self.engine == "local" else {}),
            },
        )

    def with_config(self, cfg) -> BuildOptions:
        """These options with the config's ``[robot] base_frame`` / ``fixed_frame`` where they
        give none (a :class:`~certgrid.readers.config.Config`)."""
        given = {k: getattr(cfg, k, None) for k in FRAME_FIELDS if getattr(self, k) is None}
        given = {k: v for k, v in given.items() if v is not None}
        strides = tuple((s.name, s.topic, s.frame_id, s.stride) for s in cfg.sensors if s.stride is not None)
        if strides:  # a depth image's stride is the reader's to apply
            given["reader_extra"] = {**self.reader_extra, DEPTH_STRIDES: strides}
        return dataclasses.replace(self, **given) if given else self


def _positive(value: float | None) -> bool:
    return value is None or (math.isfinite(value) and value > 0)


def options_problem(o: BuildOptions) -> tuple[str, str, tuple[str, ...]] | None:
    """The first field of ``o`` that is wrong, why, and the other fields the reason names; None
    if all are right."""
    choices = {
        "method": METHODS,
        "fusion": FUSION_ORDERS,
        "engine": ENGINES,
        "clock_jumps": CLOCK_JUMPS,
        "frame": FRAMES,
    }
    for name, known in choices.items():
        if getattr(o, name) not in known:
            return name, f"{getattr(o, name)!r} is not one of {', '.join(known)}", ()
    if o.preset is not None and o.preset not in PRESETS:
        return "preset", f"{o.preset!r} is not one of {', '.join(PRESETS)}", ()
    for name in ("resolution", "max_range", "max_pose_gap", "snapshot_every", "window", "footprint_radius"):
        if not _positive(getattr(o, name)):
            return name, f"{getattr(o, name)!r} must be a finite number above 0", ()
    if o.decay is not None and not (math.isfinite(o.decay) and o.decay >= 0):
        return "decay", f"{o.decay!r} must be a finite number, at least 0", ()
    for name in ("start", "end", "z_min", "z_max"):
        if getattr(o, name) is not None and not math.isfinite(getattr(o, name)):
            return name, f"{getattr(o, name)!r} is not a finite number", ()
    if o.z_min is not None and o.z_max is not None and o.z_max <= o.z_min:
        return "z_max", f"{o.z_max:g} must be above z_min {o.z_min:g}", ("z_min",)
    for name in FRAME_FIELDS:
        value = getattr(o, name)
        if value is not None and (not isinstance(value, str) or not value.strip("/ \t")):
            return name, f"{value!r} is not a frame name", ()
    if o.start is not None and o.end is not None and o.end < o.start:  # equal: an empty window
        return "end", f"{o.end:g} must not be before start {o.start:g}", ("start",)
    if o.bounds is not None and not (len(o.bounds) == 4 and o.bounds[0] < o.bounds[2] and o.bounds[1] < o.bounds[3]):
        return "bounds", "must be (xmin, ymin, xmax, ymax) with xmin < xmax and ymin < ymax", ()
    for name, low, high in (("max_cells", 1, math.inf), ("parts", 1, MAX_PARTS), ("jobs", 1, math.inf)):
        value = getattr(o, name)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            return name, f"{value!r} must be a whole number from {low}" + (f" to {high}" if high < math.inf else ""), ()
    if o.footprint_radius is not None and o.footprint_radius > MAX_FOOTPRINT_M:
        return "footprint_radius", f"{o.footprint_radius:g} m is over {MAX_FOOTPRINT_M:g} m", ()
    if o.footprint_radius is not None and (o.fusion == "sensor" or o.frame == "robot"):
        return "footprint_radius", "goes into one grid: not with fusion='sensor' or frame='robot'", ("fusion", "frame")
    if o.groups and o.fusion != "sensor":
        return "groups", "needs fusion='sensor'", ("fusion",)
    if o.scheduler and o.engine != "dask":
        return "scheduler", "needs engine='dask'", ("engine",)
    if o.in_parts and (o.decay or o.snapshot_every or o.fusion == "sensor"):
        plain = "builds plain maps: not with decay, snapshot_every or fusion='sensor'"
        return ("parts" if o.parts > 1 else "engine='dask'"), plain, ("decay", "snapshot_every", "fusion")
    return _frame_problem(o)


def _frame_problem(o: BuildOptions) -> tuple[str, str, tuple[str, ...]] | None:
    """What is wrong with ``o``'s robot-frame fields, or None."""
    if o.window is not None and o.frame != "robot":
        return "window", "needs frame='robot'", ("frame",)
    if o.frame == "robot":
        clash = [n for n in ("decay", "snapshot_every", "in_parts") if getattr(o, n)]
        if o.fusion == "sensor" or clash:
            why = "builds one map of bands it blurs: not with decay, snapshot_every, parts or fusion='sensor'"
            return "frame='robot'", why, ("frame", "decay", "snapshot_every", "parts", "fusion")
    return None


#: The calculi a 3-D grid is built with: those whose per-scan voxel update is a sum (bayes, dempster, fuzzy).
VOXEL_METHODS = ("bayes", "dempster", "fuzzy")

#: Build options a 3-D grid does not take, with the value that means "not asked for".
NOT_3D = {
    "bounds": None,
    "decay": None,
    "snapshot_every": None,
    "parts": 1,
    "engine": "local",
    "frame": "world",
    "fusion": "reading",
    "footprint_radius": None,
}


def check_3d(o: BuildOptions, methods: Sequence[str] = ()) -> None:
    """Refuse, before any work, a calculus (``o.method`` and ``methods``) whose updates do not commute
    with the voxel update (borenstein, moravec, muriel, tbf) and options a 3-D grid does not take."""
    for method in (o.method, *methods):
        if method not in VOXEL_METHODS:
            raise InputError(
                ParamName("method"),
                f"{method} cannot build a 3-D grid: its update is not a per-scan sum "
                f"(use {', '.join(VOXEL_METHODS[:-1])} or {VOXEL_METHODS[-1]})",
                params=("method",),
            )
    for name, unset in NOT_3D.items():
        if getattr(o, name) != unset:
            raise InputError(ParamName(name), "is for 2-D maps, not 3-D grids", params=(name,))

"""The TOML config: grid, robot, sensors and method parameters.

    [grid]          resolution = 0.1, bounds = [xmin, ymin, xmax, ymax]
    [robot]         preset = "pioneer3dx", min_translation = 0.14, min_rotation_deg = 10,
                    shared = true (a config for several logs: tables matching no sensor warn),
                    base_frame = "base_link", fixed_frame = "odom" (ROS logs' tf frames),
                    drift_per_metre = 0.05, drift_deg_per_turn = 2 (odometry drift: robot-frame maps)
                    footprint_radius = 0.25 or footprint = [[x, y], ...] (the robot's outline:
                    the cells under it are known empty)
    [sensors.NAME]  kind, x, y, yaw_deg, half_angle_deg, min_range, max_range,
                    topic, frame_id, model, no_return, gate, sigma,
                    covariance, baseline, focal_px, pixel_sigma (points: stereo covariance),
                    z, roll_deg, pitch_deg (a 3-D mount), z_min, z_max (robot-frame heights kept)
    [method.NAME]   the calculus's parameters (``certgrid methods`` lists them)

``sets`` (``KEY=VALUE`` strings) override any dotted key (the value is read as TOML,
else as a string).  Unknown keys and wrong types are errors naming the key
and the line of the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field

from certgrid.readers import angle_problem, not_regular
from certgrid.readers.base import MIN_HALF_ANGLE, SENSOR_KINDS, InputError, ParamName, Sensor, coord_problem
from certgrid.readers.rosdepth import stride_problem

from .presets import ROBOTS

__all__ = [
    "Config",
    "load_config",
    "config_beside",
    "MAX_CONFIG_BYTES",
    "MAX_NESTING",
    "MAX_RESOLUTION",
    "MAX_FOOTPRINT_M",
    "MIN_HALF_ANGLE_DEG",
    "TABLE",
    "mark_table",
    "toml_key",
]


def toml_key(name: str) -> str:
    """``name`` as a TOML key: bare if it may be (letters, digits, ``_``, ``-``), else quoted
    (a frame id such as ``robot1/laser``)."""
    if name and all(c.isascii() and (c.isalnum() or c in "_-") for c in name):
        return name
    return json.dumps(name)


#: The largest config file read (bytes): a config is a few kilobytes.
MAX_CONFIG_BYTES = 10 << 20
#: The deepest nesting of arrays and inline tables in a config or a ``sets`` value.
MAX_NESTING = 50

#: The widest cell a map may have (m): footprint offsets are float32 metres.
MAX_RESOLUTION = 1e6
#: The narrowest cone half angle a config may give (degrees): narrower is a ray, and the
#: cone's lobe arithmetic (``1 / half_angle`` in float32) would overflow.
MIN_HALF_ANGLE_DEG = math.degrees(MIN_HALF_ANGLE)

#: The most odometry drift a robot-centred map takes: metres of standard deviation per square-root
#: metre driven, degrees per square-root full turn (past these, one metre blurs a map away).
MAX_DRIFT_M = 10.0
MAX_DRIFT_DEG = 360.0
#: Where a value given in ``sets`` (not in the file) is said to come from.
SETS = ParamName("sets")

SENSOR_KEYS = {
    "kind": str,
    "x": float,
    "y": float,
    "yaw_deg": float,
    "half_angle_deg": float,
    "min_range": float,
    "max_range": float,
    "topic": str,
    "frame_id": str,
    "model": str,
    "no_return": str,
    "gate": bool,
    "sigma": float,
    "z": float,
    "roll_deg": float,
    "pitch_deg": float,
    "z_min": float,
    "z_max": float,
    "covariance": str,
    "baseline": float,
    "focal_px": float,
    "pixel_sigma": float,
    "stride": float,
}
#: The values of a sensor's ``covariance`` key: a point's spread is isotropic (``sigma``) or
#: its stereo triangulation covariance plus that ([ChavezBendtsen] eq 4-6).
COVARIANCES = ("isotropic", "stereo")
TABLES = {
    "grid": {"resolution": float, "bounds": list},
    "robot": {
        "preset": str,
        "min_translation": float,
        "min_rotation_deg": float,
        "shared": bool,
        "base_frame": str,
        "fixed_frame": str,
        "drift_per_metre": float,
        "drift_deg_per_turn": float,
        "footprint_radius": float,
        "footprint": list,
    },
}
#: The most vertices a ``[robot] footprint`` polygon may have.
MAX_FOOTPRINT_VERTICES = 256
#: The farthest a robot outline may reach from its base frame origin (m): each footprint pose
#: tests the cells of its box, so a typo of kilometres would test a whole map at every pose.
MAX_FOOTPRINT_M = 100.0


@dataclass
class Config:
    path: str | None = None
    resolution: float = 0.1
    bounds: tuple | None = None
    preset: str | None = None
    min_translation: float | None = None
    min_rotation_deg: float = 10.0
    shared: bool = False  # one config for several logs: a table matching no sensor is a warning
    base_frame: str | None = None  # the robot's tf base frame (ROS logs); None: found from the tree
    fixed_frame: str | None = None  # the tf frame the poses are in (ROS logs); None: the tree's root
    frame_lines: dict = field(default_factory=dict)  # base_frame / fixed_frame -> where it was given
    drift_per_metre: float | None = None  # odometry drift, m std. dev. per sqrt(m) travelled; None: the default
    drift_deg_per_turn: float | None = None  # heading drift, deg std. dev. per sqrt(full turn); None: the default
    footprint_radius: float | None = None  # the robot's outline: a disc about the base frame origin (m)
    footprint: tuple | None = None  # or a polygon of (x, y) vertices in the base frame (m)
    footprint_where: str | None = None  # where the outline was given
    sensors: list[Sensor] = field(default_factory=list)
    methods: dict[str, dict] = field(default_factory=dict)
    method_lines: dict = field(default_factory=dict)  # method -> key -> where its value came from
    method_where: dict = field(default_factory=dict)  # method -> where its table came from
    data: dict = field(default_factory=dict)  # the file's tables with ``sets`` applied, as read


def config_beside(log_path: str) -> str | None:
    """``corridor.toml`` next to ``corridor.csv`` (or ``run.toml`` beside ``run.mcap``)."""
    if log_path == "-":
        return None
    base = log_path.rstrip("/\\")
    stem, _ = os.path.splitext(base)
    if stem.endswith((".log", ".tar")):
        stem, _ = os.path.splitext(stem)
    for candidate in (stem + ".toml", base + ".toml"):
        if os.path.isfile(candidate):
            return candidate
    return None


def _line_finder(text: str):
    """line_of(table, key) -> "line N" of ``key`` inside ``[table]``."""
    lines = text.splitlines()

    def line_of(table: str, key: str | None = None) -> str:
        current = ""
        for n, raw in enumerate(lines, 1):
            line = raw.split("#", 1)[0].strip()
            m = re.match(r"^\[\s*([^\]]+?)\s*\]$", line)
            if m:
                current = m.group(1).replace('"', "").replace(" ", "")
                if key is None and current == table:
                    return f"line {n}"
                continue
            if key is not None and current == table and re.match(rf'^"?{re.escape(key)}"?\s*=', line):
                return f"line {n}"
        return "" if key is None else line_of(table)

    return line_of


def nesting_depth(text: str) -> int:
    """The deepest nesting of ``[`` / ``{`` in TOML text, outside strings and comments (linear).

    Table headers (``[a]``, ``[[a]]``) count as one or two levels, never more, so the
    count bounds what the parser would recurse into.
    """
    depth = deepest = 0
    quote = None  # the open string's delimiter
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if quote is not None:
            if c == "\\" and quote in ('"', '"""'):
                i += 2
                continue
            if text.startswith(quote, i):
                i += len(quote)
                quote = None
                continue
        elif c == "#":
            end = text.find("\n", i)
            i = n if end < 0 else end
            continue
        elif c in "\"'":
            quote = c * 3 if text.startswith(c * 3, i) else c
            i += len(quote)
            continue
        elif c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth = max(depth - 1, 0)
        i += 1
    return deepest


def data_depth(data) -> int:
    """How deep tables and arrays nest in parsed ``data`` (dotted keys included), without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, (dict, list)):
            deepest = max(deepest, depth)
            if depth <= MAX_NESTING:  # deeper is refused anyway: stop counting there
                stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict) else node))
    return deepest


def _check_nesting(where, text: str) -> None:
    """Refuse text nested deeper than :data:`MAX_NESTING` before the parser recurses into it."""
    if (depth := nesting_depth(text)) > MAX_NESTING:
        raise InputError(where, f"arrays or inline tables nested {depth} deep (at most {MAX_NESTING})")


def _toml():
    """The TOML parser, imported when first needed (a build with no config file and only plain
    ``--set`` values never needs it)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    return tomllib


#: ``--set`` values that parse without the TOML parser, as it would parse them: decimal integers and
#: floats (a fraction, an optional exponent), and bare words, which TOML refuses (then the text is
#: the value) unless they start like one of its keywords.
_PLAIN_INT = re.compile(r"[+-]?(?:0|[1-9][0-9]*)")
_PLAIN_FLOAT = re.compile(r"[+-]?(?:0|[1-9][0-9]*)\.[0-9]+(?:[eE][+-]?[0-9]+)?")
_PLAIN_WORD = re.compile(r"(?!true|false|inf|nan)[A-Za-z_][A-Za-z0-9_-]*")


def _parse_value(text: str):
    if _PLAIN_INT.fullmatch(text):
        return int(text)
    if _PLAIN_FLOAT.fullmatch(text):
        return float(text)
    if _PLAIN_WORD.fullmatch(text):
        return text
    tomllib = _toml()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_set(data: dict, assignment: str) -> None:
    key, sep, value = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(SETS, f"{assignment!r} is not KEY=VALUE")
    parts = key.split(".")
    if not all(p.strip() for p in parts):
        raise InputError(SETS, f"{key}: empty key between dots")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise InputError(SETS, f"{key}: '{part}' is not a table")
    _check_nesting(SETS, value)
    node[parts[-1]] = _parse_value(value.strip())


def _typed(value, kind, where: str, key: str):
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(where, f"'{key}' must be a number, not {value!r}")
        if not math.isfinite(value):
            raise InputError(where, f"'{key}' must be finite")
        return float(value)
    if not isinstance(value, kind):
        name = {str: "a string", bool: "true or false", list: "a list"}[kind]
        raise InputError(where, f"'{key}' must be {name}, not {value!r}")
    return value


def _sensor(name: str, table: dict, at) -> Sensor:
    if not isinstance(table, dict):
        raise InputError(at(f"sensors.{name}"), f"'sensors.{name}' must be a table")
    values = {}
    for key, value in table.items():
        where = at(f"sensors.{name}", key)
        if key not in SENSOR_KEYS:
            raise InputError(where, f"unknown key 'sensors.{name}.{key}' (known: {', '.join(SENSOR_KEYS)})")
        values[key] = _typed(value, SENSOR_KEYS[key], where, f"sensors.{name}.{key}")
    kind = values.get("kind")
    if kind is not None and kind not in SENSOR_KINDS:
        raise InputError(
            at(f"sensors.{name}", "kind"), f"'sensors.{name}.kind' = {kind!r} is not one of {', '.join(SENSOR_KINDS)}"
        )
    half = values.get("half_angle_deg")
    if half is not None and not 0 < half <= 90:
        raise InputError(
            at(f"sensors.{name}", "half_angle_deg"),
            f"'sensors.{name}.half_angle_deg' = {half} must be above 0 and at most 90",
        )
    if half is not None and half < MIN_HALF_ANGLE_DEG:
        raise InputError(
            at(f"sensors.{name}", "half_angle_deg"),
            f"'sensors.{name}.half_angle_deg' = {half:g} must be at least {MIN_HALF_ANGLE_DEG:.3g} (a microradian)",
        )
    for key in (
        "sigma",
        "z",
        "z_min",
        "z_max",
    ):  # metres: a spread past MAX_COORD is a typo (and its square may overflow)
        if key in values and (why := coord_problem(values[key])):
            raise InputError(at(f"sensors.{name}", key), f"'sensors.{name}.{key}' = {values[key]:g} {why}")
    for key in ("min_range", "max_range"):
        if key in values and values[key] < 0:
            raise InputError(at(f"sensors.{name}", key), f"'sensors.{name}.{key}' must not be negative")
    if "max_range" in values and values["max_range"] <= 0:
        raise InputError(at(f"sensors.{name}", "max_range"), f"'sensors.{name}.max_range' must be positive")
    if values.get("min_range", 0.0) >= values.get("max_range", float("inf")):
        raise InputError(
            at(f"sensors.{name}", "min_range"),
            f"'sensors.{name}.min_range' = {values['min_range']:g} must be below its max_range {values['max_range']:g}",
        )
    if "sigma" in values and values["sigma"] <= 0:
        raise InputError(at(f"sensors.{name}", "sigma"), f"'sensors.{name}.sigma' must be positive")
    cov = values.get("covariance")
    if cov is not None and cov not in COVARIANCES:
        raise InputError(
            at(f"sensors.{name}", "covariance"),
            f"'sensors.{name}.covariance' = {cov!r} is not one of {', '.join(COVARIANCES)}",
        )
    if cov is not None and kind is not None and kind != "points":
        raise InputError(
            at(f"sensors.{name}", "covariance"), f"'sensors.{name}.covariance' is for kind \"points\", not {kind!r}"
        )
    for key in ("baseline", "focal_px", "pixel_sigma"):
        if key in values and not 0 < values[key] <= 1e6:
            raise InputError(
                at(f"sensors.{name}", key), f"'sensors.{name}.{key}' = {values[key]:g} must be above 0 and at most 1e6"
            )
    if "stride" in values and (why := stride_problem(values["stride"])):
        raise InputError(at(f"sensors.{name}", "stride"), f"'sensors.{name}.stride' = {values['stride']:g} {why}")
    nr = values.get("no_return")
    if nr is not None and nr not in ("discard", "clear"):
        raise InputError(
            at(f"sensors.{name}", "no_return"), f"'sensors.{name}.no_return' = {nr!r} is not one of discard, clear"
        )
    if values.get("z_min", -math.inf) >= values.get("z_max", math.inf):
        raise InputError(
            at(f"sensors.{name}", "z_min"),
            f"'sensors.{name}.z_min' = {values['z_min']:g} must be below its z_max {values['z_max']:g}",
        )
    for key in ("yaw_deg", "roll_deg", "pitch_deg"):
        if key in values and (why := angle_problem(math.radians(values[key]))):  # 1e30 wraps to noise
            raise InputError(at(f"sensors.{name}", key), f"'sensors.{name}.{key}' = {values[key]:g} {why}")
    angles = ("yaw_deg", "half_angle_deg", "roll_deg", "pitch_deg")
    deg = {k: math.radians(values[k]) for k in angles if k in values}
    fields = dict(
        kind=kind,
        x=values.get("x"),
        y=values.get("y"),
        yaw=deg.get("yaw_deg"),
        half_angle=deg.get("half_angle_deg"),
        min_range=values.get("min_range"),
        max_range=values.get("max_range"),
        topic=values.get("topic"),
        frame_id=values.get("frame_id"),
        model=values.get("model"),
        no_return=nr,
        gate=values.get("gate"),
        sigma=values.get("sigma"),
        z=values.get("z"),
        roll=deg.get("roll_deg"),
        pitch=deg.get("pitch_deg"),
        z_min=values.get("z_min"),
        z_max=values.get("z_max"),
        covariance=cov,
        baseline=values.get("baseline"),
        focal_px=values.get("focal_px"),
        pixel_sigma=values.get("pixel_sigma"),
        stride=int(values["stride"]) if "stride" in values else None,
    )
    return Sensor(name, **fields, source={k: "config" for k, v in fields.items() if v is not None})


def _polygon_problem(vertices) -> str | None:
    """Why ``vertices`` (a config value) is not a robot outline polygon, or None."""
    if not 3 <= len(vertices) <= MAX_FOOTPRINT_VERTICES:
        return f"must list 3 to {MAX_FOOTPRINT_VERTICES} [x, y] vertices, not {len(vertices)}"
    for k, v in enumerate(vertices):
        if not (isinstance(v, list) and len(v) == 2 and all(_number(c) for c in v)):
            return f"vertex {k} is {v!r}, not [x, y] (metres)"
        if why := coord_problem(float(v[0])) or coord_problem(float(v[1])):
            return f"vertex {k} {why}"
        if math.hypot(float(v[0]), float(v[1])) > MAX_FOOTPRINT_M:
            return f"vertex {k} is over {MAX_FOOTPRINT_M:g} m from the base frame origin"
    x, y = [float(v[0]) for v in vertices], [float(v[1]) for v in vertices]
    area = sum(x[k] * y[k - 1] - x[k - 1] * y[k] for k in range(len(x))) / 2
    if area == 0:
        return "encloses no area (its vertices lie on one line, or its edges cross)"
    return None


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _footprint(cfg: Config, rob: dict, at) -> None:
    """The ``[robot]`` outline keys into ``cfg``: ``footprint_radius`` (positive metres) or
    ``footprint`` (a polygon), not both."""
    if "footprint_radius" in rob and "footprint" in rob:
        raise InputError(
            at("robot", "footprint"), "give 'robot.footprint_radius' or 'robot.footprint' (a polygon), not both"
        )
    if "footprint_radius" in rob:
        r = float(rob["footprint_radius"])
        if r <= 0 or coord_problem(r) or r > MAX_FOOTPRINT_M:
            why = coord_problem(r) or ("must be positive" if r <= 0 else f"is over {MAX_FOOTPRINT_M:g} m")
            raise InputError(at("robot", "footprint_radius"), f"'robot.footprint_radius' = {r:g} {why}")
        cfg.footprint_radius, cfg.footprint_where = r, at("robot", "footprint_radius")
    if "footprint" in rob:
        if why := _polygon_problem(rob["footprint"]):
            raise InputError(at("robot", "footprint"), f"'robot.footprint' {why}")
        cfg.footprint = tuple((float(x), float(y)) for x, y in rob["footprint"])
        cfg.footprint_where = at("robot", "footprint")


#: The key of ``Sensor.source`` that marks a sensor given by a ``[sensors.NAME]`` table of the
#: config or ``sets`` (not only by a robot preset): where the table is.
TABLE = "table"


def mark_table(sensor: Sensor, where) -> Sensor:
    """``sensor`` marked as given by the user's ``[sensors.NAME]`` table at ``where``."""
    return dataclasses.replace(sensor, source={**sensor.source, TABLE: where})


def load_config(path: str | None, sets: list[str] = (), robot: str | None = None) -> Config:
    """Read, override and check a config; ``path=None`` gives the defaults."""
    text = ""
    if path is not None:
        if why := not_regular(path, "config file"):
            raise InputError(path, why)
        try:
            with open(path, "rb") as f:
                raw = f.read(MAX_CONFIG_BYTES + 1)
        except OSError as err:
            raise InputError(path, f"cannot read config ({err.strerror})") from None
        if len(raw) > MAX_CONFIG_BYTES:
            raise InputError(path, f"config is larger than {MAX_CONFIG_BYTES >> 20} MB (the most read)")
        tomllib = _toml()
        try:
            text = raw.decode("utf-8")
            _check_nesting(path, text)
            data = tomllib.loads(text)
        except UnicodeDecodeError:
            raise InputError(path, "config is not UTF-8 text") from None
        except tomllib.TOMLDecodeError as err:
            raise InputError(path, f"bad TOML: {err}") from None
    else:
        data = {}
    for assignment in sets:
        _apply_set(data, assignment)
    if data_depth(data) > MAX_NESTING:  # dotted keys nest tables without brackets
        deep_set = any(a.partition("=")[0].count(".") >= MAX_NESTING for a in sets)
        where = SETS if deep_set or path is None else path
        raise InputError(where, f"tables, dotted keys and arrays nested deeper than {MAX_NESTING} levels")
    line_of = _line_finder(text)
    name = path or "config"
    set_keys = {a.partition("=")[0].strip() for a in sets}

    def at(table: str, key: str | None = None) -> str:
        """Where a key's value came from: ``sets`` (its value wins over the file's), else the file and line."""
        dotted = f"{table}.{key}" if key is not None else table
        if dotted in set_keys:
            return SETS
        line = line_of(table, key) if text else ""
        own = line and (key is None or line != line_of(table))  # the key's own line, not its table's
        if not own and any(k.startswith(dotted + ".") for k in set_keys):
            return SETS
        return f"{name} {line}".strip() if line else name

    cfg = Config(path=path, data=data)
    for table in data:
        if table not in ("grid", "robot", "sensors", "method"):
            raise InputError(at(table), f"unknown table '[{table}]' (known: grid, robot, sensors, method)")
    for table, keys in TABLES.items():
        section = data.get(table, {})
        if not isinstance(section, dict):
            raise InputError(at(table), f"'{table}' must be a table")
        for key, value in section.items():
            if key not in keys:
                raise InputError(at(table, key), f"unknown key '{table}.{key}' (known: {', '.join(keys)})")
            _typed(value, keys[key], at(table, key), f"{table}.{key}")
    grid, rob = data.get("grid", {}), data.get("robot", {})
    if "resolution" in grid:
        cfg.resolution = float(grid["resolution"])
        if cfg.resolution <= 0:
            raise InputError(at("grid", "resolution"), "'grid.resolution' must be positive")
        if cfg.resolution > MAX_RESOLUTION:
            raise InputError(
                at("grid", "resolution"),
                f"'grid.resolution' = {cfg.resolution:g} m is wider than {MAX_RESOLUTION:g} m "
                "(footprint offsets are float32 metres)",
            )
    if "bounds" in grid:
        b = grid["bounds"]
        if len(b) != 4 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in b):
            raise InputError(at("grid", "bounds"), "'grid.bounds' must be [xmin, ymin, xmax, ymax]")
        if any(why := coord_problem(float(v)) for v in b):
            raise InputError(at("grid", "bounds"), f"'grid.bounds' {why}")
        if not (b[0] < b[2] and b[1] < b[3]):
            raise InputError(at("grid", "bounds"), "'grid.bounds' must have xmin < xmax and ymin < ymax")
        cfg.bounds = tuple(float(v) for v in b)
    cfg.preset = robot or rob.get("preset")
    if cfg.preset is not None and cfg.preset not in ROBOTS:
        raise InputError(
            at("robot", "preset") if not robot else ParamName("robot"),
            f"unknown robot preset {cfg.preset!r} (known: {', '.join(ROBOTS)})",
        )
    for key in ("min_translation", "min_rotation_deg"):
        if key in rob:
            if rob[key] < 0:
                raise InputError(at("robot", key), f"'robot.{key}' must not be negative")
            setattr(cfg, key, float(rob[key]))
    for key, most in (("drift_per_metre", MAX_DRIFT_M), ("drift_deg_per_turn", MAX_DRIFT_DEG)):  # finite (_typed)
        if key in rob:
            if not 0 <= rob[key] <= most:
                raise InputError(at("robot", key), f"'robot.{key}' = {rob[key]!r} must be from 0 to {most:g}")
            setattr(cfg, key, float(rob[key]))
    cfg.shared = rob.get("shared", False)
    for key in ("base_frame", "fixed_frame"):
        if key in rob:
            if not rob[key].strip("/ \t"):
                raise InputError(at("robot", key), f"'robot.{key}' must name a frame")
            setattr(cfg, key, rob[key])
            cfg.frame_lines[key] = at("robot", key)
    _footprint(cfg, rob, at)
    sensors = {s.name: s for s in (ROBOTS[cfg.preset]() if cfg.preset else [])}
    tables = data.get("sensors", {})
    if not isinstance(tables, dict):
        raise InputError(at("sensors"), "'sensors' must be a table of [sensors.NAME] tables")
    for sname, table in tables.items():
        own = _sensor(sname, table, at)
        base = sensors.get(sname)
        merged = own if base is None else base.merged({k: getattr(own, k) for k in own.source}, own.source)
        sensors[sname] = mark_table(merged, at(f"sensors.{sname}"))
    cfg.sensors = list(sensors.values())
    methods = data.get("method", {})
    if not isinstance(methods, dict):
        raise InputError(at("method"), "'method' must hold [method.NAME] tables")
    for mname, table in methods.items():
        if not isinstance(table, dict):
            raise InputError(at(f"method.{mname}"), f"'method.{mname}' must be a table")
        cfg.methods[mname] = dict(table)
        cfg.method_lines[mname] = {k: at(f"method.{mname}", k) for k in table}
        cfg.method_where[mname] = at(f"method.{mname}")
    return cfg


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")  # pragma: no cover - configs hold TOML values only


def dump_config(data: dict, header: str = "") -> str:
    """A config's tables (as :attr:`Config.data` holds them) as TOML text that
    :func:`load_config` reads back to the same values: ``[grid]``, ``[robot]``, then each
    ``[sensors.NAME]`` and ``[method.NAME]``; ``header`` lines go first as comments."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]

    def table(name: str, values: dict) -> None:
        scalars = {k: v for k, v in values.items() if not isinstance(v, dict)}
        if scalars or not values:
            lines.append(f"[{name}]")
            lines.extend(f"{toml_key(k)} = {_toml_value(v)}" for k, v in scalars.items())
        for key, sub in values.items():
            if isinstance(sub, dict):
                table(f"{name}.{toml_key(key)}", sub)

    for name, values in data.items():
        table(toml_key(name), values)
    return "\n".join(lines) + "\n"

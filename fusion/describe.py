"""What a log holds and how a build would read it, and what each calculus is: the data behind
``certgrid info`` and ``certgrid methods``, as JSON-ready dicts, and their text.

:func:`describe_log` reports the detected format and reader, the time span, every topic
(or CARMEN line type, or CSV column) with its type, count and use, the sensors after merging
the config (kind, mount, lobe, range limits, and where each value came from), the pose
source and frame, what would be skipped and why, and how many readings came after a clock
jump back.  It reads the readings once (in chunks) to count them per sensor and to find
those outside the pose track.  It never fails on a readable log: a sensor that neither the
log nor the config places is listed with what is missing.  :func:`describe_text`,
:func:`methods_text` and :func:`bench_text` (``certgrid bench``'s table) say these dicts as the
lines a person reads.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np

from certgrid.readers import sniff
from certgrid.readers.base import CONE_KINDS, Log, Sensor
from certgrid.readers.config import toml_key
from certgrid.readers.roscontainer import container_info

from . import METHODS
from .bench import targets
from .options import BuildOptions
from .pipeline import resolve_sensors
from .prepare import load_build_config, open_inputs
from .suspect import track_warnings

__all__ = [
    "describe_log",
    "describe_text",
    "container_text",
    "missing_fields",
    "method_docs",
    "methods_text",
    "bench_text",
    "GEOMETRY",
]

#: The fields a build needs of every sensor (and ``half_angle`` of cone sensors).
GEOMETRY = ("kind", "x", "y", "yaw", "max_range")


def missing_fields(s: Sensor) -> list[str]:
    """Fields a build needs that ``s`` still lacks (``half_angle`` for cone sensors)."""
    missing = [k for k in GEOMETRY if getattr(s, k) is None]
    if (s.kind in CONE_KINDS or s.kind is None) and s.half_angle is None:
        missing.append("half_angle")
    return missing


def _stream_stats(log: Log, n_sensors: int) -> dict:
    """One pass over the readings: span, per-sensor counts, readings outside the pose track."""
    counts = np.zeros(n_sensors, np.int64)
    lo, hi, outside, scans = math.inf, -math.inf, 0, 0
    has_poses = len(log.poses) > 0
    t0, t1 = log.poses.span if has_poses else (math.inf, -math.inf)
    for chunk in log.chunks():
        if not len(chunk):
            continue
        counts += np.bincount(chunk.sensor, minlength=n_sensors)[:n_sensors]
        lo, hi = min(lo, float(chunk.time.min())), max(hi, float(chunk.time.max()))
        outside += int(((chunk.time < t0) | (chunk.time > t1)).sum())
        scans += len(np.unique(chunk.time))  # a chunk never ends inside a scan
    return {
        "per_sensor": counts.tolist(),
        "span": (lo, hi) if lo <= hi else None,
        "outside_poses": outside,
        "scans": scans,
    }


def _sensor_doc(s: Sensor, n: int) -> dict:
    doc = {k: v for k, v in s.__dict__.items() if v is not None and k != "source"}
    doc["source"] = dict(s.source)
    doc["readings"] = n
    doc["missing"] = missing_fields(s)
    return doc


#: What :func:`describe_log` counts as left out because of the pose track.
NO_POSE_TRACK = "no pose track: a build has nothing to place readings with"
OUTSIDE_POSES = "outside the pose track's time span (dropped by the pipeline)"


def describe_log(log_path: str, options: BuildOptions = BuildOptions()) -> dict:
    """Everything ``certgrid info`` prints about ``log_path``, as a JSON-ready dict: besides the
    topics, sensors and poses, ``scans`` (distinct reading times), the log's parameters
    (``params``) and those a sensor's value comes from (``params_used``), what the reader did about
    unusable time stamps (``time_stamps``) and the track's ``warnings``.

    ``options`` says what a build would read: the config (``config_path``, ``robot``,
    ``sets``), ``max_range``, ``topics``, ``pose_source``, ``start``/``end``, ``clock_jumps``
    and ``poses_from``; the others do not change what is read.

    Raises
    ------
    InputError
        An unreadable log or config, an unknown topic.
    """
    plugin = sniff(log_path)
    cfg, cfg_path = load_build_config(log_path, options)
    log = open_inputs(log_path, options.with_config(cfg))
    sensors = resolve_sensors(
        log.sensors,
        cfg.sensors,
        log.path,
        options.max_range,
        require=False,
        config_name=cfg_path,
        band=(options.z_min, options.z_max),
    )
    stats = _stream_stats(log, len(sensors))
    spans = [s for s in (stats["span"], log.poses.span if len(log.poses) else None) if s]
    span = (min(s[0] for s in spans), max(s[1] for s in spans)) if spans else None
    skipped_topics = {t["topic"]: t.get("why", "") for t in log.topics if t.get("used_as") == "skipped"}
    would_drop = dict(log.skipped)
    if not len(log.poses):
        would_drop[NO_POSE_TRACK] = stats["outside_poses"]
    elif stats["outside_poses"]:
        would_drop[OUTSIDE_POSES] = stats["outside_poses"]
    unplaced = {s.name: missing_fields(s) for s in sensors if missing_fields(s)}
    return {
        "path": log.path,
        "format": log.format,
        "container": container_info(log_path),
        "reader": plugin.name,
        "reader_description": plugin.description,
        "span": list(span) if span else None,
        "duration": (span[1] - span[0]) if span else None,
        "reading_count": log.reading_count,
        "topics": log.topics,
        "sensors": [_sensor_doc(s, n) for s, n in zip(sensors, stats["per_sensor"])],
        "unplaced_sensors": unplaced,
        "pose_source": log.pose_source,
        "frame": log.frame,
        "poses": len(log.poses),
        "pose_span": list(log.poses.span) if len(log.poses) else None,
        "skipped": would_drop,
        "skipped_topics": skipped_topics,
        "config": cfg_path,
        "reordered": log.reordered,
        "scans": stats["scans"],
        "params": log.params,
        "params_used": params_used(log.params, sensors),
        "time_stamps": log.time_stamps,
        "warnings": [*log.warnings, *track_warnings(log.poses)],
    }


def params_used(params: dict, sensors: list[Sensor]) -> dict:
    """The log's own parameters (``Log.params``) that a sensor's value comes from."""
    said = " ".join(str(v) for s in sensors for v in s.source.values())
    return {k: v for k, v in params.items() if f"PARAM {k} " in said}


def method_docs() -> list[dict]:
    """Each calculus of ``METHODS``: summary, references to the papers, sensor models, presets, layers,
    how its maps combine, and its parameters with defaults (``{model or "*": value}`` where a
    default depends on the sensor model) and references."""
    docs = []
    for name, calc in METHODS.items():
        docs.append(
            {
                "name": name,
                "summary": calc.summary,
                "references": calc.references,
                "order_dependent": calc.order_dependent,
                "order_dependent_models": list(calc.order_dependent_models),
                "models": list(calc.models),
                "combining": calc.combining or f"none: {calc.no_combining}",
                "presets": dict(calc.presets),
                "layers": calc.layers_doc,
                "parameters": [
                    {
                        "name": p.name,
                        "default": p.default
                        if not isinstance(p.default, dict)
                        else {k or "*": v for k, v in p.default.items()},
                        "reference": p.reference,
                        "doc": p.doc,
                    }
                    for p in calc.params
                ],
            }
        )
    return docs


def _num(v, unit="") -> str:
    return "?" if v is None else f"{v:.4g}{unit}"


#: The parts of a 3-D mount :func:`describe_text` says where they are not 0.
SOLID = ("z", "roll", "pitch")


def _solid_text(s: dict) -> str:
    """``", z 0.3 m, roll 180 deg (3.142 rad)"``: a mount's height, roll and pitch, those not 0."""
    parts = [f"z {_num(s['z'], ' m')}" if s.get("z") else ""]
    parts += [f"{k} {_angle(s[k])}" for k in ("roll", "pitch") if s.get(k)]
    return "".join(f", {p}" for p in parts if p)


def _angle(v) -> str:
    return "?" if v is None else f"{math.degrees(v):.4g} deg ({v:.4g} rad)"


def container_text(c: dict) -> str:
    """:func:`~certgrid.readers.roscontainer.container_info`'s dict as one line."""
    said = [c["container"]]
    if c.get("version") is not None:
        newer = " (newer than the reader knows: read through its storage files)" if c.get("newer_than_known") else ""
        said.append(f"version {c['version']}{newer}")
    if c.get("profile") is not None:
        said.append(f"profile {c['profile'] or 'none'}")
    if c.get("storage"):
        said.append(f"storage {c['storage']}")
    compression = c.get("compression")
    if compression is not None:
        kinds = ", ".join(compression) if isinstance(compression, list) else compression
        mode = f" per {c['compression_mode']}" if c.get("compression_mode") not in (None, "none") else ""
        said.append(f"compression {kinds or 'none'}{mode}")
    if c.get("indexed") is False:
        said.append("no summary (read by streaming)")
    said.append("finalised" if c.get("finalised") else "never finalised")
    return ", ".join(said)


def describe_text(d: dict, *, reason: Callable[[str], str] = str, source: Callable[[str], str] = str) -> str:
    """:func:`describe_log`'s dict as text, one fact a line.

    Parameters
    ----------
    d : dict
        What :func:`describe_log` returns.
    reason, source : callable, optional
        Say a reason readings are left out (``d["skipped"]``, a topic's ``why``) and where a sensor's
        value came from (``Sensor.source``) the caller's way (the command line: parameters as its
        options); default as the library says them.
    """

    def where(s: dict, *keys) -> str:
        found = sorted({source(s["source"].get(k, "default")) for k in keys if k in s})
        return f"  [{'; '.join(found)}]" if found else ""

    out = [f"log: {d['path']}", f"format: {d['format']} (reader {d['reader']}: {d['reader_description']})"]
    if d.get("container"):
        out.append(f"container: {container_text(d['container'])}")
    if d["span"]:
        out.append(f"time span: {d['span'][0]:.3f} .. {d['span'][1]:.3f} s (duration {d['duration']:.3f} s)")
    else:
        out.append("time span: no readings or poses")
    out.append(f"readings: {d['reading_count'] if d['reading_count'] is not None else 'unknown'}")
    out.append(f"topics ({len(d['topics'])}):")
    for t in d["topics"]:
        use = t.get("used_as", "?")
        more = f" ({t['readings']} readings)" if "readings" in t else ""
        why = f": {reason(t['why'])}" if t.get("why") else ""
        zero = f"; {t['stamp_zero']} with a zero stamp (log time used)" if t.get("stamp_zero") else ""
        count = f"{t['count']} message{'' if t['count'] == 1 else 's'}"
        out.append(f"  {t['topic']}  {t['type']}  {count} -> {use}{more}{why}{zero}")
    out.append(f"sensors ({len(d['sensors'])}):")
    for s in sorted(d["sensors"], key=lambda s: _natural(s["name"])):
        at = ", ".join(f"{k} {s[k]}" for k in ("topic", "frame_id") if k in s)
        out.append(
            f"  {s['name']}: {s.get('kind', 'kind unknown')}, {s['readings']} readings" + (f" ({at})" if at else "")
        )
        if all(k in s for k in ("x", "y", "yaw")):
            mount = f"x {_num(s['x'], ' m')}, y {_num(s['y'], ' m')}, yaw {_angle(s['yaw'])}"
            solid = _solid_text(s)
            out.append(f"    mount: {mount}{solid}" + where(s, "x", "y", "yaw", *(k for k in SOLID if s.get(k))))
        else:
            out.append("    mount: unknown")
        if s.get("z_min") is not None or s.get("z_max") is not None:
            band = f"{_num(s.get('z_min'), ' m') if s.get('z_min') is not None else '-inf'} .. "
            band += _num(s.get("z_max"), " m") if s.get("z_max") is not None else "inf"
            out.append(f"    height band: {band} (robot frame)" + where(s, "z_min", "z_max"))
        out.append(f"    lobe: half-angle {_angle(s.get('half_angle'))}" + where(s, "half_angle"))
        span = f"{_num(s.get('min_range'), ' m')} .. {_num(s.get('max_range'), ' m')}"
        out.append(f"    range: {span}" + where(s, "min_range", "max_range"))
        if s["missing"]:
            out.append(
                f"    cannot be placed: missing {', '.join(s['missing'])} "
                f"(add a [sensors.{toml_key(s['name'])}] table to the config)"
            )
    if d["params"]:
        used = ", ".join(f"{k} {v}" for k, v in d["params_used"].items()) or "none"
        out.append(f"log parameters: {len(d['params'])}; used: {used}")
    out.append(f"scans: {d['scans']:,} (distinct reading times)")
    if d["time_stamps"]:
        out.append(f"time stamps: unusable ({d['time_stamps']['problem']}): {d['time_stamps']['repair']}")
    if d["pose_source"] and d["pose_span"]:
        ps = d["pose_span"]
        out.append(f"pose source: {d['pose_source']}, {d['poses']} poses, {ps[0]:.3f} .. {ps[1]:.3f} s")
        if d.get("frame"):
            out.append(f"frame: {d['frame']} (the map's)")
    else:
        out.append("pose source: none (the log has no usable pose topic or line)")
    out.append(f"config: {d['config'] or 'none'}")
    if d["skipped"] or d["skipped_topics"]:
        out.append("skipped:")
        out.extend(f"  {n} {reason(why)}" for why, n in d["skipped"].items())
        out.extend(f"  topic {topic}: {reason(why)}" for topic, why in d["skipped_topics"].items())
    else:
        out.append("skipped: nothing")
    if d.get("reordered"):
        out.append(f"reordered: {d['reordered']} readings after a clock jump back, sorted into time order")
    out.extend(f"warning: {w}" for w in d["warnings"] if not w.startswith("time stamps unusable"))
    return "\n".join(out)


def _natural(name: str) -> list:
    """A sort key that orders ``sonar2`` before ``sonar10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def methods_text(docs: list[dict], *, option: Callable[[str], str] = str) -> str:
    """:func:`method_docs`' list as text: each calculus's summary, references, models, presets,
    layers, map combining and parameters.  ``option`` says a parameter's name (``preset``) the
    caller's way (the command line: ``--preset``); default as the library names it."""
    out, no_presets = [], f"none ({option('preset')} has no effect)"
    for m in docs:
        presets = "; ".join(f"{k}: " + ", ".join(f"{a}={b}" for a, b in v.items()) for k, v in m["presets"].items())
        out += [
            f"{m['name']}: {m['summary']}",
            f"  references: {m['references']}",
            f"  order-dependent: {'yes' if m['order_dependent'] else 'no'}"
            + "".join(f" (yes with model {k})" for k in m.get("order_dependent_models", ())),
            f"  sensor models: {', '.join(m['models']) or 'its paper’s own (see the references)'}",
            f"  presets: {presets or no_presets}",
            f"  layers: {', '.join(m['layers'])}",
            f"  map combining: {m['combining']}",
            f"  parameters ([method.{m['name']}] in the config):"
            if m["parameters"]
            else "  parameters: none (the paper's constants)",
        ]
        for p in m["parameters"]:
            d = p["default"]
            d = ", ".join(f"{k}: {v}" for k, v in d.items()) if isinstance(d, dict) else d
            out.append(f"    {p['name']} = {d}  ({p['doc']}; {p['reference']})")
    return "\n".join(out)


def bench_text(rows: list[dict]) -> str:
    """:func:`certgrid.fusion.bench.bench_methods`' rows as text: each calculus's speed against the
    bincount floor, against bayes and against [Ivanjko09]'s Table 1, its memory, then whether
    each target of :func:`~certgrid.fusion.bench.targets` is met."""
    out = []
    if rows and rows[0].get("cpu"):
        flags = ", ".join(rows[0]["cpu_flags"] or ["flags unknown"])
        out.append(f"machine: {rows[0]['cpu']} ({flags}), {rows[0]['cpus']} CPUs, numpy {rows[0]['numpy']}")
    for r in rows:
        out.append(
            f"{r['method']}: {r['readings_used']} sonar readings, {r['cell_updates']} cell updates "
            f"on {r['grid_cells']} cells (the 6 m x 27 m corridor at 10 cm)"
        )
        out.append(
            f"  integrate {r['integrate_s']:.3f} s: {r['readings_per_s']:,.0f} readings/s, "
            f"{r['cell_updates_per_s']:,.0f} cell updates/s; {r['ratio_to_bayes']:.2f} x bayes's time"
        )
        seed = (
            f"[Ivanjko09] Table 1: {r['table1_ms_per_16_readings']} ms, measured by its authors on a 2.4 GHz Pentium IV"
            if r["table1_ms_per_16_readings"]
            else "not in [Ivanjko09] Table 1"
        )
        out.append(
            f"  update time {r['ms_per_16_readings']:.4f} ms per set of 16 readings, "
            f"{r['us_per_reading']:.2f} us per reading ({seed})"
        )
        out.append(f"  bare np.bincount of the same pairs {r['bincount_s']:.4f} s; ratio {r['ratio_to_bincount']:.2f}")
        out.append(
            f"  against a bincount of only the {r['footprint_cells']} pairs with a nonzero update: "
            f"ratio {r['ratio_to_bincount_of_footprint']:.2f}"
        )
        t1 = f"[Ivanjko09] Table 1: {r['table1_kb']} kB" if r["table1_kb"] else "not in [Ivanjko09] Table 1"
        out.append(
            f"  memory {r['bytes_per_cell']} B/cell = {r['kb_for_table1_grid']:.1f} kB for [Ivanjko09]'s "
            f"6 m x 27 m corridor at 10 cm ({t1})"
        )
    for t in targets(rows):
        out.append(
            f"{t['method']} / bayes = {t['ratio_to_bayes']:.2f} (target {t['target']}): "
            f"{'met' if t['met'] else 'NOT met'}"
        )
    return "\n".join(out)

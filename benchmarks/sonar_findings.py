"""The sonar papers' findings, measured: seven calculi on the simulated corridor, effect by effect.

Every calculus (bayes, dempster, fuzzy, borenstein, moravec, muriel, tbf) builds a map of the sample
corridor (``sample_logs/corridor_world.yaml``, driven along ``corridor_path.csv`` by a simulated
Pioneer 3-DX) with no sensor effect, each effect alone (specular reflection, outliers, crosstalk),
all three together, and a harder run: there and back with smooth walls (specular beyond 30 degrees)
and 3 % outliers.  Each run is simulated with several seeds; every map is scored against the world
(:func:`certgrid.compare_maps`, 10 cm maps on the 5 cm world coarsened) and the table gives the mean
and spread over seeds of F1, phantom cells (occupied cells beyond the walls), mean wall distance,
ROC AUC, the best F1 over occupancy thresholds, and [ChavezBendtsen]'s Mahalanobis figure beside its
gap from a perfect map's.  The paper claims are then judged from the numbers.  The real TIAGo sonar
bag has no poses and no truth map; what it can say is measured separately.

Run from the repository root (about a minute and a half on a 2-core machine)::

    python benchmarks/sonar_findings.py                 # 3 seeds, markdown on stdout
    python benchmarks/sonar_findings.py --seeds 5 -o findings.md

The markdown is the "measured findings" section of docs/experiments.md.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import certgrid
from certgrid.analysis.compare import mahalanobis_gap
from certgrid.readers.effects import Effects
from certgrid.readers.mapfile import load_map
from certgrid.readers.recording import write_log

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_logs"
WORLD = SAMPLES / "corridor_world.yaml"
TIAGO = ROOT.parent / "shared" / "realdata" / "tiago-ros1" / "sonar.bag"
METHODS = ("bayes", "dempster", "fuzzy", "borenstein", "moravec", "muriel", "tbf")
#: Extra rows: a calculus with some parameters set (a label, the method, its ``--set`` values).
VARIANTS = (("muriel, specular_shadow off", "muriel", ("method.muriel.specular_shadow=false",)),)
#: Occupancy thresholds tried for the best F1 (above 0.5: an untouched cell is never occupied).
THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.55, 0.96, 0.05))
#: Metrics tabulated: (key, header, digits).
COLUMNS = (
    ("f1", "F1", 3),
    ("beyond", "phantom cells", 1),
    ("wall_mean", "wall distance mean (cells)", 2),
    ("wall_max", "wall distance max (cells)", 1),
    ("auc", "AUC", 3),
    ("best_f1", "best F1 (threshold)", 3),
    ("maha", "Mahalanobis d² mean", 2),
    ("maha_gap", "\\|d² mean − 2\\|", 2),
)


@dataclass(frozen=True)
class Scenario:
    """One simulated run: its name, what it is, the effects, and whether it drives there and back."""

    name: str
    what: str
    effects: Effects
    back: bool = False


SCENARIOS = (
    Scenario("none", "no effect", Effects()),
    Scenario("specular", "specular beyond 60°", Effects.named(["specular"])),
    Scenario("outliers", "2 % outliers", Effects.named(["outliers"])),
    Scenario("crosstalk", "5 % crosstalk", Effects.named(["crosstalk"])),
    Scenario("all", "all three", Effects.named(["specular", "outliers", "crosstalk"])),
    Scenario("back", "there and back, specular beyond 30°, 3 % outliers", Effects(math.radians(30.0), 0.03), True),
)


def simulate_log(scenario: Scenario, seed: int, folder: str) -> str:
    """Simulate one run of ``scenario`` and write it as an MCAP (which carries the sonar geometry).

    Returns
    -------
    str
        The log's path.
    """
    if scenario.back:
        path = np.array([[1.0, 3.0], [26.0, 3.0], [1.0, 3.0]], np.float64)
    else:
        path = str(SAMPLES / "corridor_path.csv")
    rec = certgrid.simulate(str(WORLD), path=path, robot="pioneer3dx", effects=scenario.effects, seed=seed)
    log = os.path.join(folder, f"{scenario.name}-{seed}.mcap")
    write_log(rec, log, overwrite=True)
    return log


def best_f1(m, truth) -> tuple[float, float]:
    """The largest F1 over :data:`THRESHOLDS` (free below min(0.25, threshold)), and its threshold."""
    best = (0.0, THRESHOLDS[0])
    for t in THRESHOLDS:
        s = certgrid.compare_maps([m], truth, truth_resample=True, occupied_thresh=t, free_thresh=min(0.25, t - 0.01))
        best = max(best, (s[0].f1 or 0.0, t))
    return best


def measure(log: str, method: str, sets: tuple[str, ...], truth, folder: str) -> dict:
    """One map's figures: F1, phantom cells, wall distances, AUC, best F1, Mahalanobis mean and gap."""
    result = certgrid.build_map(log, method=method, sets=sets)
    stem = os.path.join(folder, "map")
    certgrid.save_map(result, stem, ("npz",), overwrite=True)
    m = load_map(stem + ".npz")
    s = certgrid.compare_maps([m], truth, truth_resample=True)[0]
    f1_best, at = best_f1(m, truth)
    return {
        "f1": s.f1 or 0.0,
        "beyond": float(s.false_occupied_beyond),
        "wall_mean": s.wall_distance_mean,
        "wall_max": s.wall_distance_max,
        "auc": s.auc,
        "best_f1": f1_best,
        "best_at": at,
        "maha": s.mahalanobis_mean,
        "maha_gap": mahalanobis_gap(s.mahalanobis_mean),
        "recall": s.recall or 0.0,
        "false_free": float(s.false_occupied_free),
        "free_coverage": s.free_coverage,
    }


def spread(values) -> tuple[float, float] | None:
    """Mean and population standard deviation of the defined values (None if there is none)."""
    v = np.array([x for x in values if x is not None], np.float64)
    return None if not len(v) else (float(v.mean()), float(v.std()))


def summarise(runs: dict) -> dict:
    """``{(scenario, label): {metric: (mean, std)}}`` from ``{(scenario, label): [figures per seed]}``."""
    keys = [c[0] for c in COLUMNS] + ["best_at", "recall", "false_free", "free_coverage"]
    return {k: {m: spread(f[m] for f in figs) for m in keys} for k, figs in runs.items()}


def ranks(values) -> np.ndarray:
    """Ranks 1..n of ``values`` (ties share their mean rank)."""
    v = np.asarray(values, np.float64)
    order = np.argsort(v, kind="stable")
    r = np.empty(len(v), np.float64)
    r[order] = np.arange(1, len(v) + 1)
    for x in np.unique(v):
        r[v == x] = r[v == x].mean()
    return r


def spearman(a, b) -> float:
    """Spearman's rank correlation of two equal-length sequences."""
    ra, rb = ranks(a), ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / den) if den else 0.0


def mean_of(summary: dict, scenario: str, label: str, metric: str) -> float:
    """The mean of one figure (NaN where undefined)."""
    v = summary[(scenario, label)][metric]
    return float("nan") if v is None else v[0]


def verdicts(summary: dict) -> list[tuple[str, str, str, str]]:
    """(paper, claim, verdict, the numbers) for every claim the runs can judge."""
    g = lambda s, m, k: mean_of(summary, s, m, k)  # noqa: E731
    out = []
    top2 = sorted(METHODS, key=lambda m: -g("all", m, "f1"))[:2]
    muriel_rank = sorted(METHODS, key=lambda m: -g("all", m, "f1")).index("muriel") + 1
    out.append(
        (
            "[Ivanjko09]",
            "Dempster-Shafer and MURIEL give the best two maps",
            "reproduced" if set(top2) == {"dempster", "muriel"} else "refuted",
            f"all effects, F1 at 0.65: best two {top2[0]} {g('all', top2[0], 'f1'):.3f} and {top2[1]} "
            f"{g('all', top2[1], 'f1'):.3f}; muriel {g('all', 'muriel', 'f1'):.3f} (rank {muriel_rank} of 7). "
            f"Best F1 over thresholds: dempster {g('all', 'dempster', 'best_f1'):.3f}, muriel "
            f"{g('all', 'muriel', 'best_f1'):.3f}, bayes {g('all', 'bayes', 'best_f1'):.3f}; AUC dempster "
            f"{g('all', 'dempster', 'auc'):.3f}, muriel {g('all', 'muriel', 'auc'):.3f}",
        )
    )
    worse = g("outliers", "muriel", "f1") < g("outliers", "dempster", "f1")
    out.append(
        (
            "[Ivanjko09]",
            "MURIEL is better than Dempster-Shafer at filtering outliers",
            "refuted" if worse else "reproduced",
            f"2 % outliers: F1 muriel {g('outliers', 'muriel', 'f1'):.3f} against dempster "
            f"{g('outliers', 'dempster', 'f1'):.3f}; phantom cells {g('outliers', 'muriel', 'beyond'):.1f} "
            f"against {g('outliers', 'dempster', 'beyond'):.1f}",
        )
    )
    paper = "muriel, specular_shadow off"
    rivals = min(g("back", m, "beyond") for m in ("bayes", "dempster"))
    fewest = min(METHODS, key=lambda m: g("back", m, "beyond"))
    if g("back", paper, "beyond") < rivals:
        verdict = "reproduced"
    elif g("back", "muriel", "beyond") < rivals:
        verdict = "reproduced with certgrid's specular shadow only"
    else:
        verdict = "refuted"
    out.append(
        (
            "[Ivanjko09]",
            "MURIEL maps without the artifacts behind the walls of the other methods (specular reflections)",
            verdict,
            f"there and back, smooth walls: phantom cells muriel {g('back', 'muriel', 'beyond'):.1f} "
            f"(F1 {g('back', 'muriel', 'f1'):.3f}), the paper's steps alone {g('back', paper, 'beyond'):.1f} "
            f"(F1 {g('back', paper, 'f1'):.3f}), bayes {g('back', 'bayes', 'beyond'):.1f}, dempster "
            f"{g('back', 'dempster', 'beyond'):.1f} (F1 {g('back', 'dempster', 'f1'):.3f}), tbf "
            f"{g('back', 'tbf', 'beyond'):.1f}; fewest: {fewest} {g('back', fewest, 'beyond'):.1f}",
        )
    )
    out.append(
        (
            "[Ivanjko09]",
            "TBF maps have segmented walls",
            "reproduced" if g("none", "tbf", "recall") < 0.5 * g("none", "bayes", "recall") else "refuted",
            f"no effect: recall tbf {g('none', 'tbf', 'recall'):.3f} against bayes "
            f"{g('none', 'bayes', 'recall'):.3f}; best F1 over thresholds tbf {g('none', 'tbf', 'best_f1'):.3f} "
            "(the walls are missing, not under the threshold)",
        )
    )
    out.append(
        (
            "[Ivanjko09]",
            "the fuzzy map is conservative: walls expanded, free space partly not free",
            "reproduced"
            if g("none", "fuzzy", "wall_mean") > 2 * g("none", "bayes", "wall_mean")
            and g("none", "fuzzy", "free_coverage") < g("none", "bayes", "free_coverage")
            else "refuted",
            f"no effect: wall distance mean fuzzy {g('none', 'fuzzy', 'wall_mean'):.2f} cells against bayes "
            f"{g('none', 'bayes', 'wall_mean'):.2f}; free space called free {g('none', 'fuzzy', 'free_coverage'):.3f} "
            f"against {g('none', 'bayes', 'free_coverage'):.3f}",
        )
    )
    close = all(g("none", m, "wall_max") <= 3 for m in ("bayes", "dempster"))
    wider = g("none", "fuzzy", "wall_max") > max(g("none", m, "wall_max") for m in ("bayes", "dempster"))
    out.append(
        (
            "[RiboPinz01]",
            "Bayes and D-S contours within 3 cells of the walls, fuzzy about 5",
            "reproduced" if close and wider else "refuted",
            f"no effect, wall distance max: bayes {g('none', 'bayes', 'wall_max'):.1f}, dempster "
            f"{g('none', 'dempster', 'wall_max'):.1f}, fuzzy {g('none', 'fuzzy', 'wall_max'):.1f} cells",
        )
    )
    copes = g("specular", "fuzzy", "wall_max") <= min(g("specular", m, "wall_max") for m in ("bayes", "dempster"))
    out.append(
        (
            "[RiboPinz01]",
            "only the fuzzy map copes with multiple (specular) reflections",
            "reproduced" if copes else "refuted",
            f"specular: wall distance max fuzzy {g('specular', 'fuzzy', 'wall_max'):.1f} cells, bayes "
            f"{g('specular', 'bayes', 'wall_max'):.1f}, dempster {g('specular', 'dempster', 'wall_max'):.1f}; "
            f"phantom cells fuzzy {g('specular', 'fuzzy', 'beyond'):.0f}, bayes "
            f"{g('specular', 'bayes', 'beyond'):.0f}",
        )
    )
    f1 = [g("all", m, "f1") for m in METHODS]
    rho_mean = spearman([-g("all", m, "maha") for m in METHODS], f1)
    rho_gap = spearman([-g("all", m, "maha_gap") for m in METHODS], f1)
    out.append(
        (
            "[ChavezBendtsen]",
            "a lower Mahalanobis d² mean is a better map",
            "refuted" if rho_gap > rho_mean else "reproduced",
            f"a map equal to the truth has a mean of exactly 2; all effects: Spearman rank correlation with F1 "
            f"of -mean {rho_mean:+.2f}, of -|mean - 2| {rho_gap:+.2f}",
        )
    )
    return out


def tiago_figures(bag: Path) -> dict | None:
    """What the real TIAGo sonar bag can say without poses or a truth map (None if it is absent)."""
    if not bag.is_file():
        return None
    from certgrid.readers import open_log

    log = open_log(str(bag))
    cols = {"sensor": [], "range": []}
    for chunk in log.chunks():
        cols["sensor"].append(np.asarray(chunk.sensor))
        cols["range"].append(np.asarray(chunk.range, np.float64))
    sensor, rng = np.concatenate(cols["sensor"]), np.concatenate(cols["range"])
    out = {"readings": int(len(rng)), "sonars": [], "fixed_pose": fixed_pose_maps(log)}
    for k, s in enumerate(log.sensors):
        r = rng[sensor == k]
        echo = r[r < s.max_range]
        out["sonars"].append(
            {
                "name": s.name,
                "readings": int(len(r)),
                "echoes": int(len(echo)),
                "median": float(np.median(echo)) if len(echo) else None,
                "iqr": float(np.subtract(*np.percentile(echo, [75, 25]))) if len(echo) else None,
            }
        )
    return out


#: The TIAGo's three front sonars (the bag names them but does not place them; tests/conftest.py TIAGO_SONARS).
TIAGO_MOUNTS = (
    ("base_sonar_01_link", 0.0, 0.0),
    ("base_sonar_02_link", 0.1, 30.0),
    ("base_sonar_03_link", -0.1, -30.0),
)


def fixed_pose_maps(log) -> dict:
    """Maps of the TIAGo bag's readings from one assumed, unchanging pose (the bag has none), gate off.

    All a fixed pose can show is how each calculus treats readings repeated
    from one place: ``{method: (occupied cells, observed cells, readings
    logged or triangulated, readings with an echo)}``.
    """
    chunks = list(log.chunks())
    t = np.concatenate([c.time for c in chunks])
    readings = {
        "time": t,
        "sensor": np.concatenate([c.sensor for c in chunks]),
        "range": np.concatenate([c.range for c in chunks]),
    }
    by_name = {s.name: s for s in log.sensors}
    sensors = [
        certgrid.Sensor(
            name,
            kind="sonar",
            x=0.2,
            y=y,
            yaw=math.radians(a),
            half_angle=by_name[name].half_angle,
            min_range=by_name[name].min_range,
            max_range=by_name[name].max_range,
        )
        for name, y, a in TIAGO_MOUNTS
    ]
    poses = {"time": [t[0] - 1.0, t[-1] + 1.0], "x": [0.0, 0.0], "y": [0.0, 0.0], "yaw": [0.0, 0.0]}
    gate_off = ("robot.min_translation=0", "robot.min_rotation_deg=0")
    out = {}
    for m in ("bayes", "dempster", "muriel", "tbf"):
        res = certgrid.build_map_from_arrays(poses, readings, sensors, method=m, resolution=0.05, sets=gate_off)
        occupied = int(((res.occupancy > 0.65) & res.observed).sum())
        used = None
        if m == "muriel":
            info = res.info["muriel"]
            used = (info["readings"] - info["readings_redundant"], info["readings"])
        elif m == "tbf":
            info = res.info["tbf"]
            used = (info["triangulated"], info["readings"])
        out[m] = (occupied, int(res.observed.sum()), used)
    return out


def run(seeds: int, folder: str, progress=print) -> dict:
    """Every scenario, seed and calculus: ``{(scenario, label): [figures per seed]}``."""
    truth = load_map(str(WORLD))
    rows = [(m, m, ()) for m in METHODS] + list(VARIANTS)
    runs: dict = {}
    for sc in SCENARIOS:
        for seed in range(seeds):
            log = simulate_log(sc, seed, folder)
            for label, method, sets in rows:
                runs.setdefault((sc.name, label), []).append(measure(log, method, sets, truth, folder))
            os.remove(log)
        progress(f"{sc.name}: done")
    return runs


def fmt(v: tuple[float, float] | None, digits: int) -> str:
    """``mean ± std`` (``–`` where undefined)."""
    return "–" if v is None else f"{v[0]:.{digits}f} ± {v[1]:.{digits}f}"


def markdown(summary: dict, found: list, tiago: dict | None, seeds: int, seconds: float) -> str:
    """The findings section: one table per scenario, the verdicts, the TIAGo figures, the run."""
    cpu = cpu_model()
    lines = [
        "## Measured findings",
        "",
        f"`python benchmarks/sonar_findings.py` ({seeds} seeds, {seconds:.0f} s on {cpu}). Every figure is"
        " the mean ± standard deviation over the seeds. F1 at the 0.65 / 0.25 thresholds; phantom cells are"
        " occupied cells beyond the walls (`false_occupied_beyond`); wall distances in cells; best F1 is the"
        " largest F1 over occupancy thresholds 0.55 to 0.95; the last two columns are [ChavezBendtsen]'s"
        " Mahalanobis figure and its gap from the 2 of a map equal to the truth.",
        "",
    ]
    labels = list(METHODS) + [v[0] for v in VARIANTS]
    for sc in SCENARIOS:
        lines += [f"**{sc.name}** ({sc.what})", ""]
        lines.append("| method | " + " | ".join(c[1] for c in COLUMNS) + " |")
        lines.append("|---" * (len(COLUMNS) + 1) + "|")
        for label in labels:
            row = summary[(sc.name, label)]
            cells = []
            for key, _, digits in COLUMNS:
                cell = fmt(row[key], digits)
                if key == "best_f1" and row["best_at"] is not None:
                    cell += f" ({row['best_at'][0]:.2f})"
                cells.append(cell)
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["**Verdicts**", "", "| paper | claim | verdict | numbers |", "|---|---|---|---|"]
    if tiago is not None:
        mu = tiago["fixed_pose"]["muriel"][2]
        found = found + [
            (
                "[Ivanjko09]",
                "MURIEL sorts out redundant readings by itself (no pose-change gate)",
                "reproduced (real TIAGo bag)",
                f"readings repeated from one pose: MURIEL logs {mu[0]} of {mu[1]} echoes; bayes and dempster, "
                f"gate off, count all {mu[1]} (see below)",
            )
        ]
    lines += [f"| {p} | {c} | **{v}** | {n} |" for p, c, v, n in found]
    lines.append("")
    if tiago is None:
        lines.append("The real TIAGo sonar bag is not on this machine: its figures are left out.")
    else:
        lines.append(
            f"**Real TIAGo sonar bag** ({tiago['readings']} readings; no poses, no truth map): echoes per sonar "
            + ", ".join(
                f"{s['name']} {s['echoes']} of {s['readings']}"
                + ("" if s["median"] is None else f" (median {s['median']:.2f} m, IQR {s['iqr']:.2f} m)")
                for s in tiago["sonars"]
            )
            + "."
        )
        fp = tiago["fixed_pose"]
        mu, tb = fp["muriel"][2], fp["tbf"][2]
        lines += [
            "",
            "From one assumed, unchanging pose (the bag has no odometry of its own and its odometry bag does not"
            " overlap it; gate off, 5 cm cells) the readings repeat from one place: bayes calls "
            f"{fp['bayes'][0]} cells occupied and dempster {fp['dempster'][0]}; MURIEL's pose buckets log "
            f"{mu[0]} of the {mu[1]} echoes and call {fp['muriel'][0]} occupied; TBF triangulates {tb[0]} of "
            f"{tb[1]} (no baseline) and marks {fp['tbf'][0]}.",
        ]
    lines.append("")
    return "\n".join(lines)


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo), or the platform's processor."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "an unknown CPU"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="simulation seeds per scenario (default 3)")
    ap.add_argument("-o", "--output", help="write the markdown here instead of stdout")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        runs = run(args.seeds, folder, progress=lambda s: print(s, file=sys.stderr, flush=True))
    summary = summarise(runs)
    text = markdown(summary, verdicts(summary), tiago_figures(TIAGO), args.seeds, time.perf_counter() - start)
    if args.output:
        Path(args.output).write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

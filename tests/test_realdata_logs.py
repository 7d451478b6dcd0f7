"""Every real log in ``../shared/realdata/`` builds with no option, and its map can be trusted as far
as can be checked without a hand-made truth.

The CARMEN logs (Radish: ``radish/``, ``radish-intel/``) are built with ``BuildOptions()`` (what
``certgrid build LOG`` does) and checked for: every scan of the log integrated; the PARAM lines'
values used; the summary's numbers adding up; a map whose occupied cells lie on thin structures
(most have an occupied neighbour); and, for the logs whose time stamps cannot order the scans,
the map equal to the one of the same log with its stamps rewritten in file order.  Each test
skips, with the reason, where the folder is absent.
"""

from __future__ import annotations

import gzip
import json
import re

import numpy as np
import pytest
from conftest import REALDATA

from certgrid.fusion.build import BuildOptions, build_log

RADISH = sorted((REALDATA / "radish").glob("*.log.gz")) + sorted((REALDATA / "radish-intel").glob("*.log.gz"))
#: Logs whose time stamps cannot order their scans, and what the reader says about them.
BROKEN_STAMPS = {
    "belgioioso-corrected.log.gz": "1 distinct value for 395 scans",
    "orebro-corrected.log.gz": "1 distinct value for 237 scans",
}  # intel's stamps step back at 4 of 910 scans: clock jumps, sorted (clock_jumps), not unusable stamps
SCANS = {
    "belgioioso-corrected.log.gz": 395,
    "orebro-corrected.log.gz": 237,
    "freiburg-079-corrected.log.gz": 4791,
    "seattle-corrected.log.gz": 241,
    "edmonton-corrected.log.gz": 340,
    "intel-corrected.log.gz": 910,
}

needs_realdata = pytest.mark.skipif(
    not RADISH, reason=f"real data {REALDATA} not present (../shared/realdata is not part of the repo)"
)


def log_id(path) -> str:
    return path.name.removesuffix("-corrected.log.gz")


def flaser_lines(path) -> list[list[str]]:
    with gzip.open(path, "rt") as f:
        return [line.split() for line in f if line.startswith("FLASER")]


def rewritten_in_file_order(path, out) -> str:
    """The log with every FLASER line's two time stamps rewritten: scan k at 1000 + 0.25 k s."""
    with gzip.open(path, "rt") as f, open(out, "w") as g:
        k = 0
        for line in f:
            if line.startswith("FLASER"):
                tokens = line.split()
                tokens[-3] = tokens[-1] = f"{1000 + 0.25 * k:.2f}"
                line = " ".join(tokens) + "\n"
                k += 1
            g.write(line)
    return str(out)


_built: dict = {}


def built(path):
    """The default map of ``path`` (built once per test session)."""
    if path not in _built:
        _built[path] = build_log(str(path), BuildOptions())
    return _built[path]


@needs_realdata
@pytest.mark.parametrize("path", [p for p in RADISH if p.name in BROKEN_STAMPS], ids=log_id)
def test_broken_stamps_give_the_map_of_stamps_in_file_order(path, tmp_path):
    result = built(path)
    assert result.info["time_stamps"]["problem"] == BROKEN_STAMPS[path.name]
    assert any(w.startswith("time stamps unusable") for w in result.info["warnings"])
    fixed = build_log(rewritten_in_file_order(path, tmp_path / "fixed.log"), BuildOptions())
    assert fixed.info["time_stamps"] is None
    assert fixed.grid == result.grid
    np.testing.assert_array_equal(fixed.occupancy, result.occupancy)


@needs_realdata
@pytest.mark.parametrize("path", RADISH, ids=log_id)
def test_default_build_integrates_every_scan_and_adds_up(path):
    result = built(path)
    r = result.info["readings"]
    lines = flaser_lines(path)
    assert len(lines) == SCANS[path.name]
    beams = sum(int(t[1]) for t in lines)
    # every beam read (no NaN or negative in these logs) and every one counted once
    assert r["total"] == beams
    assert r["used"] + sum(r["discarded"].values()) == r["total"]
    assert set(r["discarded"]) <= {"no return (at or beyond max range)"}
    assert result.info["reader"]["skipped"].get("NEFF lines (not used)") == len(lines)


@needs_realdata
@pytest.mark.parametrize("path", RADISH, ids=log_id)
def test_default_map_is_thin_structures(path):
    result = built(path)
    occupied = result.observed & (result.occupancy >= 0.65)
    n = int(occupied.sum())
    assert n > 1000
    padded = np.pad(occupied, 1)
    neighbours = sum(
        np.roll(np.roll(padded, dy, 0), dx, 1)[1:-1, 1:-1] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx
    )
    assert (occupied & (neighbours > 0)).sum() / n > 0.8


@needs_realdata
def test_param_values_are_used():
    by_name = {p.name: p for p in RADISH}
    for name, max_range, x in (
        ("belgioioso-corrected.log.gz", 80.0, -0.04),  # PARAM 80.99, capped at the SICK codes' 80 m
        ("freiburg-079-corrected.log.gz", 80.0, -0.04),
        ("edmonton-corrected.log.gz", 10.0, 0.0),
        ("orebro-corrected.log.gz", 32.6, 0.0),  # no PARAM: its 32.767 m no-return code
    ):
        if name in by_name:
            (s,) = built(by_name[name]).info["sensors"]
            assert (s["max_range"], s["x"]) == (pytest.approx(max_range), x), name


@needs_realdata
@pytest.mark.parametrize("path", RADISH, ids=log_id)
def test_info_shows_params_stamps_and_scans(path, run):
    res = run("info", path)
    assert res.exit_code == 0, res.stderr
    text = res.stdout
    assert f"scans: {SCANS[path.name]:,} (distinct reading times)" in text
    if path.name in BROKEN_STAMPS:
        assert f"time stamps: unusable ({BROKEN_STAMPS[path.name]}): each scan at its own pose, in file order" in text
    else:
        assert "time stamps: unusable" not in text
    if path.name == "belgioioso-corrected.log.gz":
        assert "used: robot_frontlaser_offset -0.04, robot_front_laser_max 80.99" in text
    res = run("info", path, "--json")
    doc = json.loads(res.stdout)
    assert doc["scans"] == SCANS[path.name]
    assert (doc["time_stamps"] or {}).get("problem") == BROKEN_STAMPS.get(path.name)


@needs_realdata
@pytest.mark.parametrize("path", RADISH, ids=log_id)
def test_summary_line_adds_up(path, run, tmp_path):
    res = run("build", path, "-f", "json", "-o", f"{tmp_path}/")
    assert res.exit_code == 0, res.stderr
    line = next(ln for ln in res.stderr.splitlines() if "readings used" in ln)
    used, total = (int(v) for v in re.search(r"(\d+) of (\d+) readings used", line).groups())
    dropped = line.split(" (dropped: ")[1].split("); ")[0] if " (dropped: " in line else ""
    counts = [int(n) for n in re.findall(r"(?:^|, )(\d+) ", dropped)]
    assert used + sum(counts) == total
    report = json.loads(next(tmp_path.glob("*.json")).read_text())
    assert report["readings"]["used"] == used and report["readings"]["total"] == total


TIAGO = REALDATA / "tiago-ros1"
needs_tiago = pytest.mark.skipif(
    not (TIAGO / "sonar.bag").exists(),
    reason=f"real data {TIAGO} not present (../shared/realdata is not part of the repo)",
)


@needs_tiago
@pytest.mark.parametrize(
    "bag, sensors",
    [("sonar.bag", [f"base_sonar_0{k}_link" for k in (1, 2, 3)]), ("scan_lidar.bag", ["base_laser_link"])],
)
def test_tiago_bags_without_tf_ask_for_the_mount(bag, sensors, run, tmp_path):
    """The bags hold no poses and no /tf: with no options, one line saying there are no poses (no config
    would make a map); with another recording's poses, one line naming the tables that place every sensor."""
    res = run("build", TIAGO / bag, "-o", f"{tmp_path}/")
    assert res.exit_code == 1
    (line,) = res.stderr.splitlines()
    assert "holds no robot poses" in line and "--poses LOG" in line
    res = run("build", TIAGO / bag, "--poses", TIAGO / "odometry.bag", "-o", f"{tmp_path}/")
    assert res.exit_code == 1
    (line,) = res.stderr.splitlines()
    assert all(f"'{s}'" in line and f"[sensors.{s}]" in line for s in sensors) and "x, y, yaw_deg" in line
    assert "--robot" not in line  # no preset has these sensors
    assert not list(tmp_path.iterdir())


@needs_tiago
def test_tiago_sonar_with_the_odometry_of_another_recording(run, tmp_path):
    config = tmp_path / "tiago.toml"
    config.write_text(
        "".join(f"[sensors.base_sonar_0{k}_link]\nx = 0.0\ny = 0.0\nyaw_deg = {60 * (k - 2)}\n" for k in (1, 2, 3))
    )
    res = run("build", TIAGO / "sonar.bag", "--poses", TIAGO / "odometry.bag", "-c", config, "-o", f"{tmp_path}/out/")
    assert res.exit_code == 1
    assert "no reading falls inside the pose track's time span" in res.stderr

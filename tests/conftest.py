import json
import math
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from certgrid.cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"

SAMPLES = ROOT / "sample_logs"
CORRIDOR = SAMPLES / "corridor.csv"
CORRIDOR_TOML = SAMPLES / "corridor.toml"
EFFECTS = SAMPLES / "corridor_effects.csv"
STEREO = SAMPLES / "corridor_stereo.csv"
TIAGO = REALDATA / "tiago-ros1"
#: The TIAGo's three front sonars, which its sonar bag names but does not place.
TIAGO_SONARS = "".join(
    f"[sensors.base_sonar_0{i}_link]\nx = 0.2\ny = {y}\nyaw_deg = {a}\n"
    for i, y, a in ((1, 0.0, 0), (2, 0.1, 30), (3, -0.1, -30))
)


def one_sonar(half_angle_deg: float = 12.5, max_range: float = 3.0) -> str:
    """A config table: one sonar ``s0`` at the robot's origin, looking along +x."""
    return (
        f'[sensors.s0]\nkind = "sonar"\nx = 0.0\ny = 0.0\nyaw_deg = 0.0\n'
        f"half_angle_deg = {half_angle_deg}\nmax_range = {max_range}\n"
    )


#: One sonar ``s0`` at the origin: 12.5 deg half-angle ([Ivanjko09]'s), 3 m range.
SONAR_TOML = one_sonar()
#: The robot's pose-change gate off: every pose is used, however little the robot moved.
GATE_OFF_TOML = "[robot]\nmin_translation = 0.0\nmin_rotation_deg = 0.0\n"
#: 25 cm cells, the gate off, one 15 deg sonar of 5 m: the small logs of the bad-input corpus and the fuzzer.
COARSE_SONAR_TOML = "[grid]\nresolution = 0.25\n" + GATE_OFF_TOML + one_sonar(15.0, 5.0)

MURPHY_TOML = """\
[grid]
resolution = 0.5
bounds = [-0.25, -5.25, 10.25, 5.25]   # xmin, ymin, xmax, ymax in metres
[robot]
min_translation = 0.0                  # pose-change gate off
min_rotation_deg = 0.0
[sensors.s0]
kind = "sonar"
x = 0.0
y = 0.0
yaw_deg = 0.0
half_angle_deg = 15.0
max_range = 10.0
model = "murphy"
[method.bayes]
prior = 0.5
tolerance = 0.5
max_occupied = 0.98
"""


@pytest.fixture
def run():
    """Invoke the CLI; returns click's Result (stdout and stderr apart)."""

    def invoke(*args, input=None):
        return CliRunner().invoke(cli, [str(a) for a in args], input=input, catch_exceptions=False)

    return invoke


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def files_in(folder: Path) -> list[str]:
    return sorted(os.listdir(folder)) if folder.exists() else []


def cell_value(arrays, x: float, y: float, key: str = "occupancy") -> float:
    """The value of the cell holding (x, y): ``arrays`` an NPZ map's path or its arrays as a mapping."""
    d = arrays if isinstance(arrays, Mapping) else np.load(arrays, allow_pickle=False)
    res, (ox, oy, _) = float(d["resolution"]), d["origin"]
    i, j = int(math.floor((y - oy) / res)), int(math.floor((x - ox) / res))
    return float(d[key][i, j])


def report_of(result) -> dict:
    """The JSON report ``certgrid build`` writes beside a map (default thresholds, no outputs)."""
    from certgrid.writers import Thresholds, report

    return json.loads(report.render(result, {}, Thresholds(), "trinary"))


def one_line(result) -> str:
    """The single line of a CLI result's stderr (and no traceback)."""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def one_line_error(result, *words, code=1):
    """Exit ``code``, one line on stderr, ``certgrid: ``-prefixed, holding ``words``, no traceback."""
    assert result.exit_code == code, (result.stdout, result.stderr)
    err = result.stderr
    assert err.startswith("certgrid: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


def no_temporaries(folder: Path) -> None:
    """No staged (dot-named) file is left in ``folder``."""
    assert [n for n in os.listdir(folder) if n.startswith(".")] == []


LASER_TOML = (
    '[grid]\nresolution = 0.1\n[sensors.front]\nkind = "laser"\nx = 0.1\ny = 0.0\nyaw_deg = 0.0\nmax_range = 6.0\n'
)


@pytest.fixture(scope="module")
def laser_log(tmp_path_factory):
    """A simulated laser run down the sample corridor (91 beams, 6 m), its config beside it."""
    folder = tmp_path_factory.mktemp("laser")
    (folder / "laser.toml").write_text(LASER_TOML)
    run = [sys.executable, "-m", "certgrid.cli.main", "simulate", str(SAMPLES / "corridor_world.yaml")]
    run += ["--path", str(SAMPLES / "corridor_path.csv"), "-c", str(folder / "laser.toml"), "--laser-beams", "91"]
    run += ["--rate", "2", "--seed", "0", "-q", "-o", str(folder / "laser.csv")]
    r = subprocess.run(run, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return folder / "laser.csv"

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from certgrid.cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"
SEEDS_DOC = "001_2163a588063012b5.txt"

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

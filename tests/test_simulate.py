"""certgrid simulate: ray casting, trajectory, determinism, the sample log, refusals."""
from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import runpy
import shlex
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from certgrid.cli.simulate import Echoes, drive, gaussian_noise, simulate
from certgrid.readers import open_log

SAMPLES = Path(__file__).resolve().parent.parent / "sample_logs"
RES = 0.05
SONAR3_MOUNT_X = 0.166  # p3dx.p: SonarUnit 3 166 27 10 (mm, mm, deg)


def write_world(folder, cells, *, origin=(-1.0, -1.0, 0.0), name="world"):
    """A trinary world from a bool wall grid ``cells`` (row 0 = lowest y)."""
    pixels = np.where(cells, 0, 254).astype(np.uint8)[::-1]
    Image.fromarray(pixels, mode="L").save(os.path.join(folder, f"{name}.pgm"))
    path = os.path.join(folder, f"{name}.yaml")
    with open(path, "w") as f:
        f.write(f"image: {name}.pgm\nresolution: {RES}\norigin: [{origin[0]}, {origin[1]}, {origin[2]}]\n"
                "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return path


def wall_world(folder, **kw):
    """4 m x 2 m of free space, a wall 2 cells thick whose face is 1.5 m ahead of (0, 0)."""
    cells = np.zeros((40, 80), dtype=bool)
    cells[:, 50:52] = True  # with origin x = -1: columns 50-51 cover x in [1.5, 1.6)
    return write_world(folder, cells, **kw)


def write_path(folder, points, name="path.csv"):
    path = os.path.join(folder, name)
    with open(path, "w") as f:
        f.write("x,y\n" + "".join(f"{x},{y}\n" for x, y in points))
    return path


def run(args):
    return CliRunner().invoke(simulate, [str(a) for a in args])


def readings(csv_text):
    """{time: {sensor: range}} and the pose rows of a simulated log."""
    by_time, poses = {}, []
    for row in csv.DictReader(io.StringIO(csv_text)):
        if row["sensor"]:
            by_time.setdefault(float(row["time"]), {})[row["sensor"]] = float(row["range"])
        else:
            poses.append((float(row["time"]), float(row["x"]), float(row["y"]), float(row["yaw"])))
    return by_time, poses


def sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def assert_one_line_error(result):
    assert result.exit_code == 1, result.output
    assert result.output.startswith("Error: ")
    assert result.output.strip().count("\n") == 0, result.output
    assert "Traceback" not in result.output


# --- ranges ------------------------------------------------------------------

def test_sonar3_facing_a_wall_reads_the_distance_minus_its_mount(tmp_path):
    world = wall_world(tmp_path)
    path = write_path(tmp_path, [(0.0, 0.0), (0.5, 0.0)])
    out = tmp_path / "out.csv"
    result = run([world, "--path", path, "--noise", 0, "-o", out])
    assert result.exit_code == 0, result.output
    by_time, poses = readings(out.read_text())
    assert poses[0] == (0.0, 0.0, 0.0, 0.0)
    first = by_time[0.0]
    expected = 1.5 - SONAR3_MOUNT_X  # the 0 deg ray of sonar 3's lobe (10 deg +- 12.5 deg)
    assert abs(first["sonar3"] - expected) < RES
    assert abs(first["sonar4"] - expected) < RES  # its mirror image
    # Sideways and backwards there is nothing within range: the sonar reports its maximum.
    assert first["sonar0"] == 5.0
    assert first["sonar12"] == 5.0
    # Driving towards the wall, the reading shrinks by the distance driven (0.4 m/s, 5 Hz).
    assert abs(by_time[1.0]["sonar3"] - (expected - 0.4)) < RES


def test_rotated_world_origin(tmp_path):
    # Grid x axis along world +y: cell (i, j) is at world (1 - v, -1 + u), u = (j + .5) res.
    # The wall's face is then at world y = 1.5; the robot at (0, 0) faces +y.
    world = wall_world(tmp_path, origin=(1.0, -1.0, math.pi / 2))
    path = write_path(tmp_path, [(0.0, 0.0), (0.0, 0.5)])
    out = tmp_path / "out.csv"
    result = run([world, "--path", path, "--noise", 0, "-o", out])
    assert result.exit_code == 0, result.output
    by_time, poses = readings(out.read_text())
    assert abs(poses[0][3] - math.pi / 2) < 1e-4
    assert abs(by_time[0.0]["sonar3"] - (1.5 - SONAR3_MOUNT_X)) < RES


def test_sensor_range_caps_the_reading(tmp_path):
    world = wall_world(tmp_path)
    path = write_path(tmp_path, [(0.0, 0.0), (0.5, 0.0)])
    out = tmp_path / "out.csv"
    assert run([world, "--path", path, "--noise", 0, "--sensor-range", 1.0, "-o", out]).exit_code == 0
    by_time, _ = readings(out.read_text())
    assert by_time[0.0]["sonar3"] == 1.0  # the wall is 1.33 m away: no echo within 1 m


def test_log_reads_back_with_the_csv_reader(tmp_path):
    world = wall_world(tmp_path)
    path = write_path(tmp_path, [(0.0, 0.0), (0.5, 0.0), (0.5, 0.5)])
    out = tmp_path / "out.csv"
    assert run([world, "--path", path, "-o", out]).exit_code == 0
    log = open_log(str(out))
    assert [s.name for s in log.sensors] == [f"sonar{i}" for i in range(16)]
    assert log.reading_count == 16 * len(log.poses)
    assert all(np.all(chunk.range <= 5.0) for chunk in log.chunks())


# --- trajectory and noise ------------------------------------------------------

def test_drive_turns_in_place_at_corners():
    traj = drive(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), speed=0.5, rate=2.0)
    # 2 s along x, a 90 deg turn at 60 deg/s (1.5 s), 2 s along y: 5.5 s, steps every 0.5 s.
    assert len(traj) == 12
    assert traj.time[-1] == 5.5
    k = {t: i for i, t in enumerate(traj.time.tolist())}
    assert (traj.x[k[1.0]], traj.y[k[1.0]], traj.yaw[k[1.0]]) == (0.5, 0.0, 0.0)
    assert (traj.x[k[2.5]], traj.y[k[2.5]]) == (1.0, 0.0)
    assert traj.yaw[k[2.5]] == pytest.approx(math.radians(30))  # 0.5 s into the turn
    assert traj.yaw[k[4.5]] == pytest.approx(math.pi / 2)
    assert traj.y[k[4.5]] == pytest.approx(0.5)


def test_gaussian_noise_is_relative_and_spares_max_readings():
    rng = np.random.default_rng(1)
    r = np.full((20000, 2), 2.0)
    r[:, 1] = 5.0
    echo = np.zeros_like(r, dtype=bool)
    echo[:, 0] = True
    out = gaussian_noise(Echoes(r, echo, 5.0), rng, sigma_rel=0.01)
    assert np.std(out.range[:, 0]) == pytest.approx(0.02, rel=0.05)
    assert np.mean(out.range[:, 0]) == pytest.approx(2.0, abs=1e-3)
    assert np.all(out.range[:, 1] == 5.0)


# --- determinism and the committed sample ----------------------------------------

def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    world = wall_world(tmp_path)
    path = write_path(tmp_path, [(0.0, 0.0), (0.8, 0.0)])
    outs = [tmp_path / f"{name}.csv" for name in ("a", "b", "c")]
    for out, seed in zip(outs, (0, 0, 1)):
        assert run([world, "--path", path, "--seed", seed, "-o", out]).exit_code == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    assert outs[0].read_bytes() != outs[2].read_bytes()


def documented_simulate_command():
    """The `certgrid simulate ...` line of sample_logs/make.sh, as arguments."""
    lines = [ln for ln in (SAMPLES / "make.sh").read_text().splitlines() if ln.startswith("certgrid simulate ")]
    assert len(lines) == 1
    return lines[0], shlex.split(lines[0])[2:]


def test_readme_documents_the_same_command():
    line, _ = documented_simulate_command()
    assert line in (SAMPLES / "README.md").read_text()


def test_sample_files_regenerate_byte_for_byte(tmp_path, monkeypatch):
    runpy.run_path(str(SAMPLES / "make_world.py"), run_name="make_world")["main"](str(tmp_path))
    for name in ("corridor_world.pgm", "corridor_world.yaml", "corridor_path.csv"):
        assert sha256(tmp_path / name) == sha256(SAMPLES / name), name
    _, args = documented_simulate_command()
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(simulate, args)
    assert result.exit_code == 0, result.output
    assert sha256(tmp_path / "corridor.csv") == sha256(SAMPLES / "corridor.csv")
    assert (SAMPLES / "corridor.csv").stat().st_size < 1_000_000


def test_sample_config_is_exact():
    assert (SAMPLES / "corridor.toml").read_text() == (
        '# Pioneer 3-DX with its 16-sonar ring (seed 002 §4), 10 cm cells.\n'
        '[grid]\nresolution = 0.1\n[robot]\npreset = "pioneer3dx"\n')


# --- refusals ------------------------------------------------------------------

def test_refuses_to_overwrite(tmp_path):
    world = wall_world(tmp_path)
    path = write_path(tmp_path, [(0.0, 0.0), (0.5, 0.0)])
    out = tmp_path / "out.csv"
    out.write_text("keep me\n")
    result = run([world, "--path", path, "-o", out])
    assert_one_line_error(result)
    assert "already exists (use --overwrite" in result.output
    assert out.read_text() == "keep me\n"
    assert run([world, "--path", path, "-o", out, "--overwrite"]).exit_code == 0
    assert out.read_text().startswith("time,x,y,yaw,sensor,range\n")


@pytest.mark.parametrize("yaml_text, message", [
    ("image: world.pgm\nresolution: 0.05\n", "missing keys origin, negate, occupied_thresh, free_thresh"),
    ("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
     "occupied_thresh: 0.65\nfree_thresh: 0.196\n", "image 'missing.pgm' not found"),
    ("{{{", "line 1: not valid YAML"),
])
def test_bad_world_file(tmp_path, yaml_text, message):
    (tmp_path / "bad.yaml").write_text(yaml_text)
    path = write_path(tmp_path, [(0.0, 0.0), (0.5, 0.0)])
    out = tmp_path / "out" / "log.csv"
    out.parent.mkdir()
    result = run([tmp_path / "bad.yaml", "--path", path, "-o", out])
    assert_one_line_error(result)
    assert f"{tmp_path / 'bad.yaml'}: {message}" in result.output
    assert os.listdir(out.parent) == []  # no output, no temporary file left behind


def test_missing_world_file(tmp_path):
    path = write_path(tmp_path, [(0.0, 0.0), (0.5, 0.0)])
    result = run([tmp_path / "none.yaml", "--path", path, "-o", tmp_path / "out.csv"])
    assert_one_line_error(result)
    assert "cannot read" in result.output
    assert not (tmp_path / "out.csv").exists()


def test_path_through_a_wall(tmp_path):
    world = wall_world(tmp_path)
    path = write_path(tmp_path, [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)])
    result = run([world, "--path", path, "-o", tmp_path / "out.csv"])
    assert_one_line_error(result)
    assert "lines 3-4: the path runs into a wall at (1.50, 0.00)" in result.output
    assert not (tmp_path / "out.csv").exists()


@pytest.mark.parametrize("text, message", [
    ("a,b\n1,2\n", "line 1: the header must name columns x and y"),
    ("x,y\n0,0\nzero,1\n", "line 3: x and y must be numbers"),
    ("x,y\n0,0\n0,0\n", "at least two different waypoints"),
])
def test_bad_path_file(tmp_path, text, message):
    world = wall_world(tmp_path)
    (tmp_path / "p.csv").write_text(text)
    result = run([world, "--path", tmp_path / "p.csv", "-o", tmp_path / "out.csv"])
    assert_one_line_error(result)
    assert message in result.output

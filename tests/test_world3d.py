"""3-D worlds, exact ray casting, truth voxels and the simulated depth camera and lidar."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import one_line_error

from certgrid.analysis.compare3d import compare3d, truth_voxels, voxel_keys
from certgrid.analysis.simulate3d import simulate3d_log
from certgrid.fusion.build3d import build_log_3d
from certgrid.readers import open_log
from certgrid.readers.base import InputError, Readings
from certgrid.readers.config import load_config
from certgrid.readers.driving import check_path
from certgrid.readers.mapfile import Map
from certgrid.readers.recording import write_log
from certgrid.readers.world3d import (
    DepthSpec,
    LidarSpec,
    box_world,
    cast_boxes,
    cast_from,
    cast_world,
    extruded_world,
    footprint,
    named_world,
    sensor_directions,
    simulate3d,
)
from certgrid.writers.voxels import read_voxel_npz

BOX = np.array([[1.0, -1.0, -1.0]]), np.array([[2.0, 1.0, 1.0]])  # x 1..2, y -1..1, z -1..1


def cast(origin, direction):
    return float(cast_boxes(*BOX, np.array([origin], float), np.array([direction], float))[0])


def test_a_ray_hits_the_near_face():
    assert cast([0, 0, 0], [1, 0, 0]) == 1.0
    # along (3, 4, 0) / 5 to the plane x = 3 of a box x 3..4: t = 3 / (3/5) = 5
    d = cast_boxes(np.array([[3.0, 0, -1]]), np.array([[4.0, 10, 1]]), np.zeros((1, 3)), np.array([[0.6, 0.8, 0.0]]))
    assert d[0] == pytest.approx(5.0, abs=1e-12)


def test_a_ray_misses():
    assert cast([0, 0, 0], [-1, 0, 0]) == math.inf  # the box is behind it
    assert cast([0, 5, 0], [1, 0, 0]) == math.inf  # parallel to the slab, outside it
    assert cast([0, 0, 0], [1, 2.01, 0]) == math.inf  # passes the corner (y = 2.01 > 1 at x = 1)


def test_a_ray_starting_inside_hits_at_zero():
    assert cast([1.5, 0, 0], [1, 0, 0]) == 0.0
    assert cast([1.5, 0, 0], [0, 0, -1]) == 0.0


def test_the_nearest_of_several_boxes_and_chunks(monkeypatch):
    lo = np.array([[5.0, -1, -1], [2.0, -1, -1], [-4.0, -1, -1]])
    hi = lo + [1, 2, 2]
    rng = np.random.default_rng(1)
    origin, direction = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    whole = cast_boxes(lo, hi, origin, direction)
    assert cast_boxes(lo, hi, [[0, 0, 0], [0, 0, 0]], [[1, 0, 0], [-1, 0, 0]]).tolist() == [2.0, 3.0]
    monkeypatch.setattr("certgrid.readers.world3d.CHUNK", 7)  # two rays a chunk
    np.testing.assert_array_equal(cast_boxes(lo, hi, origin, direction), whole)


@pytest.mark.parametrize("origin", [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.5, 1.0, 0.0], [1.5, 0.3, -1.0]])
def test_casting_from_one_origin_agrees_with_the_general_cast(origin, monkeypatch):
    """Outside, on a face, on an edge, inside: the same distances, also along the axes (d = 0, -0.0)."""
    lo = np.array([[1.0, -1, -1], [3.0, -2, -2], [-2.0, 0.5, -1]])
    hi = lo + [1, 2, 2]
    rng = np.random.default_rng(2)
    d = rng.normal(size=(400, 3))
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [-0.0, 1, -0.0]], float)
    d = np.vstack([d / np.linalg.norm(d, axis=1, keepdims=True), axes])
    monkeypatch.setattr("certgrid.readers.world3d.CHUNK", 64)
    general = cast_boxes(lo, hi, np.broadcast_to(origin, d.shape), d)
    np.testing.assert_array_equal(cast_from(lo, hi, np.array(origin), d), general)
    assert np.isfinite(general).sum() > 50


def test_max_range_cuts_returns():
    w = box_world([[1, -1, -1, 2, 1, 1]])
    assert cast_world(w, [[0, 0, 0]] * 2, [[1, 0, 0], [1, 0, 0]], max_range=0.5).tolist() == [math.inf] * 2
    assert cast_world(w, [[0, 0, 0]], [[1, 0, 0]], max_range=1.0).tolist() == [1.0]


def test_truth_voxels_of_one_box_by_hand():
    # box x 0..0.3, y 0..0.2, z 0..0.1 at 0.1 m: centres 0.05, 0.15, 0.25 x 0.05, 0.15 x 0.05 inside: 3 x 2 x 1
    w = box_world([[0, 0, 0, 0.3, 0.2, 0.1]])
    t = truth_voxels(w, 0.1, ([-0.1, -0.1, -0.1], [0.4, 0.3, 0.2]))
    # region: i -1..3 (5), j -1..2 (4), k -1..1 (3)
    assert len(t.index) == 60 and t.index.dtype == np.int32 and t.occupancy.dtype == np.float32
    assert int(t.occupancy.sum()) == 6
    occupied = {tuple(v) for v in t.index[t.occupancy == 1].tolist()}
    assert occupied == {(i, j, 0) for i in range(3) for j in range(2)}
    keys = voxel_keys(t.index)
    assert (np.diff(keys) > 0).all()  # C order of (k, j, i)
    assert t.index[0].tolist() == [-1, -1, -1] and t.index[1].tolist() == [0, -1, -1]


@pytest.mark.parametrize("name, resolution", [("room", 0.1), ("building", 1.0)])
def test_truth_voxels_are_the_centres_inside_a_box(name, resolution):
    w = named_world(name)
    t = truth_voxels(w, resolution)
    np.testing.assert_array_equal(t.occupancy == 1, w.inside((t.index + 0.5) * resolution))
    assert 0 < t.occupancy.mean() < 1


def test_truth_refuses_too_many_voxels():
    with pytest.raises(InputError, match="max_voxels"):
        truth_voxels(box_world([[0, 0, 0, 10, 10, 10]]), 0.01, max_voxels=1000)


def test_boxes_are_checked():
    with pytest.raises(InputError, match="minimum must be below"):
        box_world([[0, 0, 0, 1, -1, 1]])
    with pytest.raises(InputError, match="six numbers"):
        box_world([[0, 0, 0, 1]])


def test_the_building_is_big_enough_and_drivable():
    b = named_world("building")
    lo, hi = b.bounds
    assert (hi - lo >= [50, 50, 5]).all()
    assert len(b) > 100  # walls with doors, lintels, furniture, a floor
    check_path(footprint(b), b.path, list(range(len(b.path))), "building")  # never runs into a wall


def test_an_extruded_map():
    occ = np.array([[1, 1, 0, 1], [0, 0, 0, 0]], bool)
    m = Map(
        "m.yaml",
        "map_server",
        "map_server",
        occ * 1.0,
        np.ones_like(occ),
        0.5,
        (0.0, 0.0, 0.0),
        values=(occ * 100).astype(np.int8),
    )
    w = extruded_world(m, height=2.0)
    assert len(w) == 3  # two runs of row 0, the floor
    # rays along -y at z = 1 from y = 0.75: x 0.25 meets the run x 0..1 at y = 0.5; x 1.25 is over the
    # free cell; at z = 2.5 the ray passes over the 2 m wall
    d = cast_world(w, [[0.25, 0.75, 1.0], [1.25, 0.75, 1.0], [0.25, 0.75, 2.5]], [[0, -1, 0]] * 3)
    assert d.tolist() == [0.25, math.inf, math.inf]  # into the run x 0..1 at y 0.5; a gap; over the wall


def test_sensor_directions():
    d = sensor_directions(DepthSpec(width=5, height=3))
    assert d.shape == (15, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    assert d[7].tolist() == [1.0, 0.0, 0.0]  # centre pixel on the axis
    assert d[0, 1] > 0 and d[0, 2] > 0  # top-left pixel: left and up
    lidar = sensor_directions(LidarSpec(rings=3, steps=4, vfov=math.radians(30)))
    assert lidar.shape == (12, 3)
    assert np.allclose(lidar[6], [1, 0, 0])  # middle ring, azimuth 0 (step 2 of -pi + 2 pi j / 4)


WALL = box_world([[3, -5, -1, 3.5, 5, 3]], "wall")  # a wall whose face is the plane x = 3


def test_the_depth_cameras_centre_pixel_reads_the_wall_distance():
    cam = DepthSpec(width=5, height=3, x=0.1, z=0.5, pitch=0.0, max_range=10.0)
    rec = simulate3d(WALL, cam, path=[[0, 0], [1, 0]], speed=0.5, rate=1.0)
    assert len(rec) == 3  # x = 0, 0.5, 1
    assert rec.range[:, 7].tolist() == pytest.approx([2.9, 2.4, 1.9], abs=1e-12)
    assert rec.z[:, 7].tolist() == [0.0, 0.0, 0.0]
    assert rec.emit.all()


def test_a_pitched_camera_and_the_lidars_floor_ring():
    floor = box_world([[-20, -20, -1, 20, 20, 0]], "floor")
    cam = DepthSpec(width=5, height=3, z=0.5, x=0.0, pitch=math.radians(30.0), max_range=10.0)
    rec = simulate3d(floor, cam, path=[[0, 0], [1, 0]], speed=1.0, rate=1.0)
    # the axis, 30 deg down from 0.5 m, meets the floor 0.5 / sin 30 = 1 m along it: (1, 0, 0) in the sensor frame
    assert rec.range[0, 7] == pytest.approx(round(1.0, 4), abs=1e-12)
    lidar = LidarSpec(rings=3, steps=4, vfov=math.radians(30.0), z=0.8, max_range=10.0)
    rec = simulate3d(floor, lidar, path=[[0, 0], [1, 0]], speed=1.0, rate=1.0)
    down = 2  # ring 0 (-15 deg), azimuth 0
    assert rec.range[0, down] == pytest.approx(round(0.8 / math.tan(math.radians(15)), 4), abs=1e-12)
    assert rec.z[0, down] == pytest.approx(-0.8, abs=1e-12)
    assert not rec.emit[0, 4:].any()  # the level and upward rings see nothing: no-returns are dropped
    assert rec.reading_count == 2 * 4


def test_noise_is_seeded():
    cam = DepthSpec(width=5, height=3, pitch=0.0, max_range=10.0)
    a, b, c = (simulate3d(WALL, cam, path=[[0, 0], [1, 0]], noise=0.01, seed=s) for s in (1, 1, 2))
    assert np.array_equal(a.range, b.range) and not np.array_equal(a.range, c.range)
    assert abs(a.range[0, 7] - 2.9) < 5 * 0.01 * 2.9  # sigma 1 % of the distance


@pytest.mark.parametrize("name", ["run.mcap", "run.bag"])
def test_the_log_read_back_gives_the_same_points(tmp_path, name):
    rec = simulate3d("room", DepthSpec(width=9, height=7), noise=0.01, seed=3)
    write_log(rec, str(tmp_path / name))
    log = open_log(str(tmp_path / name))
    (s,) = log.sensors
    assert (s.kind, s.z, s.pitch) == ("points", 0.5, pytest.approx(math.radians(10.0)))
    r = Readings.joined(list(log.chunks()))
    k, c = np.nonzero(rec.emit)
    b = rec.column_bearing[c].astype(np.float64)
    want = np.stack([rec.range[k, c] * np.cos(b), rec.range[k, c] * np.sin(b), rec.z[k, c]], 1).astype(np.float32)
    got = np.stack([r.range * np.cos(r.bearing), r.range * np.sin(r.bearing), r.z], 1)
    assert len(r) == rec.reading_count == len(want)
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_array_equal(np.unique(r.time), rec.time)


def test_no_csv_for_a_3d_run(tmp_path):
    rec = simulate3d("room", DepthSpec(width=3, height=3))
    with pytest.raises(InputError, match="no point heights"):
        write_log(rec, str(tmp_path / "run.csv"))


def test_simulate3d_log_writes_the_truth_and_a_config_beside_the_log(tmp_path):
    rec, truth, written = simulate3d_log("room", str(tmp_path / "run.mcap"), sensor="lidar")
    assert written == [str(tmp_path / n) for n in ("run.mcap", "run-truth.npz", "run.toml")]
    back = read_voxel_npz(written[1])
    np.testing.assert_array_equal(back.index, truth.index)
    np.testing.assert_array_equal(back.occupancy, truth.occupancy)
    assert back.method == "truth" and back.resolution == 0.1
    (s,) = load_config(written[2], ()).sensors
    assert (s.name, s.max_range, s.z_min, s.z_max) == ("lidar", 10.0, 0.1, 2.0)


def test_a_noise_free_run_builds_the_truth(tmp_path):
    """Simulated, built in 3-D (the config beside the log gives the range), compared: the returns
    fall in the voxels the truth calls occupied, and the rays clear only free voxels."""
    _, truth, written = simulate3d_log("room", str(tmp_path / "run.mcap"), sensor="depth", noise=0.0)
    s = compare3d(build_log_3d(written[0]), truth)
    assert s["precision"] == 1.0 and s["accuracy"] > 0.999 and s["auc"] > 0.999
    assert s["voxels"]["true_occupied"] > 1000 and s["voxels"]["true_free"] > 5000


def test_the_command_line(run, tmp_path):
    out = tmp_path / "sim" / "room.mcap"
    result = run("simulate", "--world3d", "room", "-o", out)
    assert result.exit_code == 0, result.stderr
    assert out.stat().st_size < 400_000  # the test world's log stays small
    assert (tmp_path / "sim" / "room-truth.npz").exists()
    assert "room: simulated 26 poses" in result.stderr
    one_line_error(run("simulate", "--world3d", "nowhere", "-o", tmp_path / "x.mcap"), "--world3d", "nowhere")
    one_line_error(run("simulate", "--world3d", "room", "-o", tmp_path / "x.csv"), "no point heights")
    bad = run("simulate", "--world3d", "room", "--robot", "pioneer3dx", "-o", tmp_path / "y.mcap")
    assert bad.exit_code == 2 and "--robot" in bad.stderr


def test_sensor_options_are_checked():
    with pytest.raises(InputError, match="sensor.width"):
        simulate3d("room", DepthSpec(width=0))
    with pytest.raises(InputError, match="sensor.pitch"):
        simulate3d("room", DepthSpec(pitch=float("nan")))
    with pytest.raises(InputError, match="sensor3d"):
        simulate3d("room", "sonar")
    with pytest.raises(InputError, match="runs into a wall"):
        simulate3d("room", "depth", path=[[0.6, 1.2], [3.5, 1.2]])  # through the box
    with pytest.raises(InputError, match="more than"):
        simulate3d("room", dataclasses.replace(LidarSpec(), steps=1000), max_readings=1000)

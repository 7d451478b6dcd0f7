"""Outputs agree with each other and with map_server's loading rules."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import ROOT, write
from PIL import Image

from certgrid.readers.mapfile import load_map

SONAR = """\
[grid]
resolution = 0.1
bounds = [-0.5, -1.0, 3.5, 1.5]
[robot]
min_translation = 0.0
min_rotation_deg = 0.0
[sensors.s0]
kind = "sonar"
x = 0.0
y = 0.0
yaw_deg = 0.0
half_angle_deg = 12.5
max_range = 3.0
"""


def obstacle_log(path, n=8, ahead=1.05):
    """A robot at the origin facing +x; an obstacle `ahead` metres away, seen n times."""
    rows = ["time,x,y,yaw,sensor,range", "0,0,0,0,,", f"{n},0,0,0,,"]
    rows += [f"{k},,,,s0,{ahead}" for k in range(n)]
    return write(path, "\n".join(rows) + "\n")


def test_known_obstacle_lands_in_the_same_cell_everywhere(tmp_path, run):
    cfg = write(tmp_path / "o.toml", SONAR)
    log = obstacle_log(tmp_path / "o.csv")
    r = run("build", log, "--config", cfg, "-o", f"{tmp_path}/out/", "-q")
    assert r.exit_code == 0, r.output
    d = np.load(tmp_path / "out/o.npz", allow_pickle=False)
    res, (ox, oy, _) = float(d["resolution"]), d["origin"]
    # the obstacle at (1.05, 0.0) is in the cell whose centre is (1.05, 0.05)
    i, j = int(math.floor((0.0 - oy) / res)), int(math.floor((1.05 - ox) / res))
    occ = d["occupancy"]
    assert occ[i, j] == occ.max() and occ[i, j] > 0.65
    assert occ[i, j - 5] < 0.25  # free space 0.5 m before it
    m = load_map(str(tmp_path / "out/o.yaml"))
    assert m.resolution == pytest.approx(res) and m.origin[:2] == pytest.approx((ox, oy))
    assert m.values.shape == occ.shape
    assert m.values[i, j] == 100 and m.values[i, j - 5] == 0
    # map_server's reading gives exactly the classes certgrid meant, unknown included
    want = np.where(~d["observed"], -1, np.where(occ > 0.65, 100, np.where(occ < 0.25, 0, -1)))
    assert np.array_equal(m.values, want)
    assert (m.values == -1).sum() > 0
    png = np.asarray(Image.open(tmp_path / "out/o.png"))
    assert png[::-1][i, j] == round(255 * (1 - occ[i, j]))  # north up
    assert png[::-1][0, 0] == 128  # unobserved corner: mid-grey


def test_scale_mode_pixels_are_the_occupancy(tmp_path, run):
    cfg = write(tmp_path / "o.toml", SONAR)
    log = obstacle_log(tmp_path / "o.csv", n=1)
    r = run("build", log, "--config", cfg, "-o", f"{tmp_path}/out/", "--pgm-mode", "scale", "-f", "pgm,npz", "-q")
    assert r.exit_code == 0, r.output
    d = np.load(tmp_path / "out/o.npz", allow_pickle=False)
    pgm = np.asarray(Image.open(tmp_path / "out/o.pgm"))[::-1]
    obs = d["observed"]
    assert np.array_equal(pgm[obs], np.rint(255 * (1 - d["occupancy"][obs].astype(np.float64))).astype(np.uint8))
    assert np.all(pgm[~obs] == 205)


def test_sample_corridor_builds_a_map_of_its_world(tmp_path, run):
    """The corridor sample's walls come out occupied where the truth map has walls."""
    r = run("build", ROOT / "sample_logs/corridor.csv", "-o", f"{tmp_path}/", "-q")
    assert r.exit_code == 0, r.output
    built = load_map(str(tmp_path / "corridor.yaml"))
    truth = load_map(str(ROOT / "sample_logs/corridor_world.yaml"))
    # sample the truth at the centres of the built map's occupied and free cells
    ii, jj = np.nonzero(built.values == 100)
    fi, fj = np.nonzero(built.values == 0)

    def truth_at(i, j):
        x = built.origin[0] + (j + 0.5) * built.resolution
        y = built.origin[1] + (i + 0.5) * built.resolution
        ti = np.clip(np.floor((y - truth.origin[1]) / truth.resolution).astype(int), 0, truth.shape[0] - 1)
        tj = np.clip(np.floor((x - truth.origin[0]) / truth.resolution).astype(int), 0, truth.shape[1] - 1)
        return truth.values[ti, tj]

    # a wall cell of the truth within one built cell of each occupied cell
    near_wall = np.zeros(len(ii), bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            near_wall |= truth_at(ii + di, jj + dj) == 100
    assert len(ii) > 300 and near_wall.mean() > 0.9
    assert (truth_at(fi, fj) == 0).mean() > 0.97  # free cells are in the corridor


@pytest.mark.parametrize("stem", ["a: b", "c #d", "- e", "[f]", "{g}", "h'i\"j", "ü ñ", "plain_1.x"])
def test_yaml_names_its_image_whatever_the_stem(tmp_path, run, stem):
    """The YAML's image is a YAML string that reads back as the PGM's name (quoted where a plain
    scalar would not: ': ' and ' #' would cut it, a leading '-' or bracket would not be a string)."""
    import yaml

    cfg = write(tmp_path / "o.toml", SONAR)
    log = obstacle_log(tmp_path / "o.csv")
    (tmp_path / "out").mkdir()
    r = run("build", log, "--config", cfg, "-o", str(tmp_path / "out" / stem), "-f", "pgm", "-q")
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((tmp_path / "out" / f"{stem}.yaml").read_text(encoding="utf-8"))
    assert doc["image"] == f"{stem}.pgm"
    assert load_map(str(tmp_path / "out" / f"{stem}.yaml")).shape == (25, 40)


@pytest.mark.parametrize("occupied, free", [(0.1, 0.05), (0.196, 0.1), (0.9, 0.3)])
def test_unknown_survives_any_thresholds(tmp_path, run, occupied, free):
    """The YAML's thresholds decode the three greys whatever the classification thresholds were:
    free_thresh at most 0.196 and occupied_thresh at least 0.197 around grey 205 (p = 0.19608)."""
    cfg = write(tmp_path / "o.toml", SONAR)
    log = obstacle_log(tmp_path / "o.csv")
    r = run(
        "build",
        log,
        "--config",
        cfg,
        "-o",
        f"{tmp_path}/out/",
        "-q",
        "-f",
        "pgm,npz",
        "--occupied-thresh",
        occupied,
        "--free-thresh",
        free,
    )
    assert r.exit_code == 0, r.output
    d = np.load(tmp_path / "out/o.npz", allow_pickle=False)
    occ, seen = d["occupancy"], d["observed"]
    want = np.where(~seen, -1, np.where(occ > occupied, 100, np.where(occ < free, 0, -1)))
    assert np.array_equal(load_map(str(tmp_path / "out/o.yaml")).values, want)
    assert (want == -1).sum() > 0 and (want == 100).sum() > 0


def test_yaml_origin_without_float_noise_reloads_to_the_same_cells(tmp_path):
    """-23 * 0.1 is -2.3000000000000003: the YAML says -2.3, which places every cell as before (to 1e-9
    of a cell); an origin that needs its digits keeps them; numbers in exponent form are YAML floats
    (``1.0e-06``: PyYAML reads ``1e-06`` as a string)."""
    from certgrid.fusion.geometry import Grid
    from certgrid.fusion.types import MapResult
    from certgrid.readers.mapfile import lattice_offset
    from certgrid.writers import mapserver

    cases = (
        ((-23 * 0.1, -3 * 0.1, 0.1), "-2.3, -0.3, 0.0"),
        ((1e9 + 0.1, -0.35000000000000003, 0.05), "1000000000.1, -0.35, 0.0"),
        ((0.1234567, -1e-17, 1e-6), "0.1234567, 0.0, 0.0"),
    )
    for (ox, oy, res), origin in cases:
        h, w = 4, 6
        occ = np.zeros((h, w), np.float32)
        occ[1, 2] = 1.0
        result = MapResult(Grid(ox, oy, res, w, h), "bayes", occ, np.ones((h, w), bool))
        pgm, text = mapserver.render(result, "m.pgm", mapserver.Thresholds())
        (tmp_path / "m.pgm").write_bytes(pgm)
        (tmp_path / "m.yaml").write_bytes(text)
        m = load_map(str(tmp_path / "m.yaml"))
        assert f"origin: [{origin}]" in text.decode()
        assert res != 1e-6 or "resolution: 1.0e-06\n" in text.decode()
        assert abs(m.origin[0] - ox) <= 1e-9 * res and abs(m.origin[1] - oy) <= 1e-9 * res
        assert lattice_offset(m, dataclasses.replace(m, origin=(ox, oy, 0.0))) == (0, 0)
        cols, rows = np.meshgrid(np.arange(w), np.arange(h))
        xs, ys = ox + (cols + 0.5) * res, oy + (rows + 0.5) * res
        assert [m.cell_of(x, y) for x, y in zip(xs.ravel(), ys.ravel())] == list(zip(rows.ravel(), cols.ravel()))
        assert m.values[1, 2] == 100
    assert (
        "origin: [-2.3, -0.3, 0.0]"
        in mapserver.render(
            MapResult(
                Grid(-23 * 0.1, -3 * 0.1, 0.1, 1, 1), "bayes", np.zeros((1, 1), np.float32), np.ones((1, 1), bool)
            ),
            "m.pgm",
            mapserver.Thresholds(),
        )[1].decode()
    )


def test_layer_pictures_read_as_the_map_does(tmp_path, run):
    """--png-style layers: a layer whose high values mean free (m_empty) is white where high, one whose
    high values mean occupied (m_occupied) black, so both show the corridor white and its walls black,
    as the occupancy picture does; a legend strip below gives the range's ends."""
    from certgrid.fusion import METHODS
    from certgrid.writers.picture import LAYER_SENSE, LEGEND_HEIGHT

    r = run(
        "build",
        ROOT / "sample_logs/corridor.csv",
        "-m",
        "dempster",
        "-o",
        f"{tmp_path}/",
        "-q",
        "--png-style",
        "layers",
    )
    assert r.exit_code == 0, r.output
    d = np.load(tmp_path / "corridor.npz", allow_pickle=False)
    seen = d["observed"]
    h, w = seen.shape
    for name, flip in (("m_empty", False), ("m_occupied", True), ("m_unknown", True)):
        with Image.open(tmp_path / f"corridor.{name}.png") as im:
            px, text = np.asarray(im), dict(im.text)
        assert px.shape == (h + LEGEND_HEIGHT, max(w, 96))
        cells = px[:h][::-1]  # north up
        layer = d[name].astype(np.float64)  # the writer's arithmetic: float64, then rounded
        want = np.rint(255 * ((1 - layer) if flip else layer)).astype(np.uint8)
        assert np.array_equal(cells[seen], want[seen]) and (cells[~seen] == 128).all()
        assert text["certgrid:layer"] == name and text["certgrid:range"] == "0 1"
        bar = px[h + 4]  # the legend's shade, low end on the left
        assert (bar[2], bar[-3]) == ((0, 255) if not flip else (255, 0))
    free = seen & (d["occupancy"] < 0.25)
    with Image.open(tmp_path / "corridor.m_empty.png") as im:
        assert np.asarray(im)[:h][::-1][free].mean() > 200  # the free corridor is white, not black
    with Image.open(tmp_path / "corridor.png") as im:  # the occupancy picture is as it was
        occupancy = d["occupancy"].astype(np.float64)
        assert np.array_equal(np.asarray(im), np.where(seen, np.rint(255 * (1 - occupancy)), 128)[::-1])
    every = {name for calculus in METHODS.values() for name in calculus.layers_doc} | {"conflict"}
    assert every <= set(LAYER_SENSE), every - set(LAYER_SENSE)

"""A log's voxel grid: ``build_log_3d`` and ``certgrid build --3d`` on the sample stereo log."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import STEREO

from certgrid.fusion import kernel
from certgrid.fusion.build import build_log
from certgrid.fusion.build3d import build_log_3d
from certgrid.fusion.options import BuildOptions
from certgrid.readers.base import InputError


def test_build_log_3d_reports_what_it_did():
    vmap = build_log_3d(str(STEREO), BuildOptions(resolution=0.1))
    info = vmap.info
    assert info["method"] == "bayes" and info["kernel"] in ("compiled", "numpy")
    r, c = info["readings"], info["counts"]
    assert r["used"] + sum(r["discarded"].values()) == r["total"]
    assert c["rays"] == r["used"] and c["voxels"] == len(vmap.index) > 1000
    assert c["allocated"] == vmap.allocated == info["allocated"] and vmap.allocated % 512 == 0
    assert info["parameters"]["p_hit"] == 0.7 and info["inputs"][0]["sha256"]
    assert set(info["timings"]) >= {"read_s", "integrate_s", "build_s"}
    # the stereo points are returns: some voxels are surely occupied, many surely free
    assert (vmap.occupancy > 0.65).sum() > 100 and (vmap.occupancy < 0.25).sum() > 1000


def test_build_log_3d_both_kernels_give_the_same_map():
    maps = []
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            maps.append(build_log_3d(str(STEREO), BuildOptions(method="dempster", resolution=0.1)))
    assert np.array_equal(maps[0].index, maps[1].index)
    assert np.array_equal(maps[0].occupancy, maps[1].occupancy)


@pytest.mark.parametrize("method", ["moravec", "borenstein", "muriel", "tbf"])
def test_order_dependent_calculi_are_refused(method):
    with pytest.raises(InputError, match="3-D grid") as err:
        build_log_3d(str(STEREO), BuildOptions(method=method))
    assert err.value.param == "method"


def test_options_a_voxel_grid_does_not_take_are_refused():
    with pytest.raises(InputError, match="is for 2-D maps, not 3-D grids") as err:
        build_log_3d(str(STEREO), BuildOptions(bounds=(0, 0, 1, 1)))
    assert err.value.param == "bounds"


def certgrid(*args):
    return subprocess.run([sys.executable, "-m", "certgrid.cli.main", *args], capture_output=True, text=True)


def test_build_3d_command_writes_the_voxel_files(tmp_path):
    from certgrid.writers.voxels import read_voxel_npz

    run = certgrid("build", str(STEREO), "--3d", "-r", "0.1", "-o", str(tmp_path) + "/")
    assert run.returncode == 0, run.stderr
    stem = tmp_path / "corridor_stereo"
    for suffix in (".npz", ".bt", ".pgm", ".yaml", ".png", "-slices.png", ".json"):
        assert (tmp_path / f"corridor_stereo{suffix}").is_file(), suffix
    assert "3-D grid" in run.stderr and "voxels observed" in run.stderr
    back = read_voxel_npz(str(stem) + ".npz")
    direct = build_log_3d(str(STEREO), BuildOptions(resolution=0.1))
    assert np.array_equal(back.index, direct.index) and np.array_equal(back.occupancy, direct.occupancy)
    report = json.loads((tmp_path / "corridor_stereo.json").read_text())
    assert report["kind"] == "voxels" and report["voxels"]["observed"] == len(direct.index)
    assert str(stem) + ".bt" in report["outputs"]


def test_build_3d_command_errors_are_one_line(tmp_path):
    run = certgrid("build", str(STEREO), "--3d", "-m", "bayes,tbf", "-o", str(tmp_path) + "/")
    assert run.returncode == 2 and "--method tbf cannot build a 3-D grid" in run.stderr  # a usage error
    run = certgrid("build", str(STEREO), "--3d", "--fusion", "sensor", "-o", str(tmp_path) + "/")
    assert run.returncode == 2 and "--fusion is for 2-D maps" in run.stderr
    run = certgrid("build", str(STEREO), "--3d", "--max-cells", "1000", "-o", str(tmp_path) + "/")
    assert run.returncode == 1 and run.stderr.count("\n") == 1 and "--max-cells" in run.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_scanner_too_steep_for_the_plane_builds_a_3d_grid(laser_log, tmp_path):
    # the corridor's laser turned to scan a vertical plane (roll 90 deg): no map plane can take its
    # rays, but a voxel grid can, and its rays then rise and fall around the sensor's height
    config = tmp_path / "vertical.toml"
    config.write_text((laser_log.parent / "laser.toml").read_text() + "z = 0.5\nroll_deg = 90.0\n")
    options = BuildOptions(config_path=str(config), resolution=0.1)
    with pytest.raises(InputError, match="cannot be projected into the map plane"):
        build_log(str(laser_log), options)
    vmap = build_log_3d(str(laser_log), options)
    z = (vmap.index[:, 2] + 0.5) * vmap.resolution
    assert z.min() < -1.0 and z.max() > 2.0  # beams 6 m long up to 45 deg from level and beyond


def test_the_projection_keeps_the_config_s_height_band_and_the_report_says_it(tmp_path):
    # the simulated room's config keeps heights 0.1-2.0 m for 2-D maps: the floor (z < 0) is left out
    from PIL import Image

    assert certgrid("simulate", "--world3d", "room", "-q", "-o", str(tmp_path / "room.mcap")).returncode == 0
    run = certgrid("build", str(tmp_path / "room.mcap"), "--3d", "-o", str(tmp_path / "out") + "/")
    assert run.returncode == 0 and f"config {tmp_path / 'room.toml'}" in run.stderr
    report = json.loads((tmp_path / "out" / "room.json").read_text())
    assert report["band"] == [0.1, 2.0]
    pgm = np.array(Image.open(tmp_path / "out" / "room.pgm"))
    assert (pgm == 254).sum() > (pgm == 0).sum() > 0  # free floor space, walls and the box occupied
    run = certgrid(
        "build", str(tmp_path / "room.mcap"), "--3d", "--z-min", "-1", "-f", "pgm,json", "-o", f"{tmp_path}/all"
    )
    assert json.loads((tmp_path / "all.json").read_text())["band"] == [-1.0, 2.0]
    floor = np.array(Image.open(tmp_path / "all.pgm"))
    assert (floor == 0).sum() > (floor == 254).sum()  # the floor's voxels now in the band: all occupied


def test_a_voxel_map_where_a_2d_map_is_wanted_and_a_corrupt_one_say_so(tmp_path):
    assert certgrid("build", str(STEREO), "--3d", "-r", "0.2", "-f", "npz", "-o", f"{tmp_path}/v").returncode == 0
    run = certgrid("diff", f"{tmp_path}/v.npz", f"{tmp_path}/v.npz")
    assert run.returncode == 1 and "is a 3-D voxel map: this takes 2-D maps" in run.stderr
    (tmp_path / "bad.npz").write_bytes(b"not a zip at all")
    run = certgrid("compare", str(tmp_path / "bad.npz"), "--truth", f"{tmp_path}/v.npz")
    assert run.returncode == 1 and "bad.npz: is not a readable NPZ archive" in run.stderr

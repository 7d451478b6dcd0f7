"""The public Python API: ``import certgrid`` and the names it exports.

The examples of docs/api.md run here as they are printed, in a scratch folder holding a copy
of the sample logs.
"""

import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, SAMPLES

import certgrid

DOC = ROOT / "docs" / "api.md"


def test_every_exported_name_resolves():
    assert set(certgrid.__all__) == {"__version__", *certgrid._EXPORTS}
    for name in certgrid.__all__:
        assert getattr(certgrid, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        certgrid.nothing  # noqa: B018


def test_import_certgrid_imports_no_library_module():
    code = "import sys, certgrid; print(sorted(m for m in sys.modules if m.startswith(('certgrid.', 'numpy'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_build_map_is_the_map_certgrid_build_writes(tmp_path, run):
    log = ROOT / "sample_logs" / "corridor.csv"
    assert run("build", log, "--method", "fuzzy", "-f", "npz", "-q", "-o", tmp_path / "cli").exit_code == 0
    result = certgrid.build_map(log, method="fuzzy")
    written = certgrid.save_map(result, str(tmp_path / "api"), formats=("npz",))
    assert written == [str(tmp_path / "api.npz")]
    with np.load(tmp_path / "cli.npz") as cli, np.load(tmp_path / "api.npz") as api:
        assert set(cli.files) == set(api.files)
        for key in cli.files:
            np.testing.assert_array_equal(cli[key], api[key], err_msg=key)


def test_options_and_settings_combine():
    options = certgrid.BuildOptions(method="dempster", resolution=0.2)
    result = certgrid.build_map(ROOT / "sample_logs" / "corridor.csv", options=options, resolution=0.25)
    assert result.method == "dempster" and result.grid.resolution == 0.25


def test_a_bad_setting_is_an_input_error_naming_it():
    with pytest.raises(certgrid.InputError, match="resolution"):
        certgrid.build_map(ROOT / "sample_logs" / "corridor.csv", resolution=-1.0)


def doc_examples() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S) if DOC.exists() else []


@pytest.mark.skipif(not doc_examples(), reason="docs/api.md has no python example")
def test_the_examples_in_docs_api_run(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "sample_logs", tmp_path / "sample_logs")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    for block in doc_examples():  # one scope: later blocks use what earlier ones made
        exec(compile(block, str(DOC), "exec"), scope)


def test_arrays_may_be_given_as_named_columns():
    t = np.arange(50) * 0.1
    poses = {"time": t, "x": 1.0 + 0.2 * t, "y": np.full(50, 3.0), "yaw": np.zeros(50)}
    readings = {"time": t, "sensor": np.array(["sonar0"] * 50), "range": np.full(50, 1.5)}
    named = certgrid.build_map_from_arrays(poses, readings, robot="pioneer3dx")
    ordered = certgrid.build_map_from_arrays(
        [poses[k] for k in ("time", "x", "y", "yaw")],
        [readings[k] for k in ("time", "sensor", "range")],
        robot="pioneer3dx",
    )
    np.testing.assert_array_equal(named.occupancy, ordered.occupancy)
    assert named.observed.any()
    with pytest.raises(certgrid.InputError, match="poses: has no column 'yaw'"):
        certgrid.build_map_from_arrays({k: poses[k] for k in ("time", "x", "y")}, readings, robot="pioneer3dx")


def test_voxel_grids_through_the_api(tmp_path):
    # build, save, load and score a 3-D grid as build --3d and compare do
    import numpy as np

    from certgrid.fusion.build3d import build_log_3d
    from certgrid.fusion.options import BuildOptions

    vmap = certgrid.build_voxels(SAMPLES / "corridor_stereo.csv", resolution=0.2)
    direct = build_log_3d(str(SAMPLES / "corridor_stereo.csv"), BuildOptions(resolution=0.2))
    assert np.array_equal(vmap.index, direct.index) and np.array_equal(vmap.occupancy, direct.occupancy)
    written = certgrid.save_voxels(vmap, tmp_path / "s", ("npz", "json"))
    assert written == [str(tmp_path / f"s{x}") for x in (".npz", ".bt", ".json")]
    back = certgrid.load_voxels(tmp_path / "s.npz")
    assert np.array_equal(back.index, vmap.index) and np.array_equal(back.occupancy, vmap.occupancy)
    assert certgrid.compare_voxels(back, tmp_path / "s.npz")["accuracy"] == 1.0
    flipped = certgrid.VoxelMap(back.resolution, back.method, back.index, 1.0 - back.occupancy)
    assert certgrid.compare_voxels(flipped, back)["accuracy"] < 0.1  # every known voxel's class inverted
    with pytest.raises(certgrid.InputError, match="already exists"):
        certgrid.save_voxels(vmap, tmp_path / "s", ("npz",))

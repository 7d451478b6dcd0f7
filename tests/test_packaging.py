"""The built wheel holds every subpackage (setuptools' package-dir mapping)."""

import shutil
import subprocess
import sys
import zipfile
from importlib.metadata import version

import pytest
from conftest import ROOT

#: subpackage of certgrid -> its folder in the repository ("" is certgrid itself, the public API)
PACKAGES = {
    "": "api",
    "cli": "cli",
    "readers": "readers",
    "fusion": "fusion",
    "writers": "writers",
    "analysis": "analysis",
}


def test_wheel_contains_every_module(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(
        ROOT, src, ignore=shutil.ignore_patterns(".git", "build", "*.egg-info", "__pycache__", ".pytest_cache", "out")
    )
    pytest.importorskip("build", reason="the 'build' package is in the [test] extra")
    r = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path / "dist"), str(src)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("certgrid-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for package, folder in PACKAGES.items():
        for module in (ROOT / folder).rglob("*.py"):
            rel = module.relative_to(ROOT / folder).as_posix()
            inside = f"certgrid/{package}/{rel}" if package else f"certgrid/{rel}"
            assert inside in names, f"{folder}/{rel} missing from the wheel"
    assert not any(n.startswith(("tests/", "sample_logs/")) for n in names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "certgrid = certgrid.cli:run" in zipfile.ZipFile(wheel).read(entry).decode()
    assert wheel.name.startswith(f"certgrid-{version('certgrid')}-")

"""certgrid: certainty (occupancy) grid maps from robot logs.

The public Python API is what this module exports (see ``docs/api.md``)::

    import certgrid

    result = certgrid.build_map("sample_logs/corridor.csv", method="dempster")
    certgrid.save_map(result, "out/corridor", formats=("pgm", "npz"))
    m = certgrid.load_map("out/corridor.npz")

Names are imported when first used, and ``__version__`` read from the package metadata when
first asked for, so ``import certgrid`` (and the ``certgrid`` command, which imports it) stays quick.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: exported name -> the module that defines it
_EXPORTS = {
    "build_map": "certgrid._api",
    "build_map_from_arrays": "certgrid._api",
    "BuildOptions": "certgrid.fusion.options",
    "MapResult": "certgrid.fusion.types",
    "METHODS": "certgrid.fusion",
    "save_map": "certgrid.writers",
    "Thresholds": "certgrid.writers",
    "load_map": "certgrid.readers.mapfile",
    "Map": "certgrid.readers.mapfile",
    "Sensor": "certgrid.readers.base",
    "InputError": "certgrid.readers.base",
    "fuse_maps": "certgrid._api",
    "compare_maps": "certgrid.analysis.compare",
    "plan_path": "certgrid.analysis.plan",
    "match_maps": "certgrid.analysis.match",
    "diff_maps": "certgrid.analysis.diff",
    "explore": "certgrid.analysis.explore",
    "simulate": "certgrid.readers.simulate",
    "calibrate": "certgrid.analysis.calibrate",
    "build_voxels": "certgrid._api",
    "save_voxels": "certgrid._api",
    "load_voxels": "certgrid.writers.voxels",
    "compare_voxels": "certgrid.analysis.compare3d",
    "VoxelMap": "certgrid.fusion.types",
}

__all__ = [  # every name in _EXPORTS (a test checks)
    "__version__",
    "build_map",
    "build_map_from_arrays",
    "BuildOptions",
    "MapResult",
    "METHODS",
    "save_map",
    "Thresholds",
    "load_map",
    "Map",
    "Sensor",
    "InputError",
    "fuse_maps",
    "compare_maps",
    "plan_path",
    "match_maps",
    "diff_maps",
    "explore",
    "simulate",
    "calibrate",
    "build_voxels",
    "save_voxels",
    "load_voxels",
    "compare_voxels",
    "VoxelMap",
]


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("certgrid")
    except PackageNotFoundError:  # pragma: no cover - a source tree that is not installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        value = globals()["__version__"] = _version()
        return value
    if name not in _EXPORTS:
        raise AttributeError(f"module 'certgrid' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # imported once
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


if TYPE_CHECKING:  # what the lazy names are, for type checkers and editors
    from certgrid._api import build_map, build_map_from_arrays, build_voxels, fuse_maps, save_voxels
    from certgrid.analysis.compare import compare_maps
    from certgrid.analysis.compare3d import compare_voxels
    from certgrid.analysis.diff import diff_maps
    from certgrid.analysis.explore import explore
    from certgrid.analysis.match import match_maps
    from certgrid.analysis.plan import plan_path
    from certgrid.fusion import METHODS
    from certgrid.fusion.options import BuildOptions
    from certgrid.fusion.types import MapResult, VoxelMap
    from certgrid.readers.base import InputError, Sensor
    from certgrid.readers.mapfile import Map, load_map
    from certgrid.readers.simulate import simulate
    from certgrid.writers import Thresholds, save_map
    from certgrid.writers.voxels import load_voxels

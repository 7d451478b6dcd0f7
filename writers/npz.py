"""NPZ grids for numpy: ``np.load(path)`` works with ``allow_pickle=False``.

Arrays are ``[row, col]``, row 0 at the lowest y; cell (i, j) has its centre
at ``origin[0] + (j + 0.5) * resolution, origin[1] + (i + 0.5) * resolution``.
Keys: ``occupancy`` (float32 in [0, 1]), ``observed`` (bool), the
calculus's own layers, ``resolution`` (float64), ``origin`` (float64
[x, y, yaw]), ``method`` (str), ``parameters`` (str: the resolved
parameters as JSON, which ``certgrid fuse`` reads), and for a ``--fusion
sensor`` build each group's map under ``group/NAME/`` (its occupancy,
observed and layers).  The archive is written with a fixed
timestamp and key order, so the same map gives the same bytes (and
SHA-256) on every run.  :func:`certgrid.readers.mapfile.load_map` reads it
back, checking every member's header against its cell budget before any data
is decompressed.

Members are deflated at zlib level 1 (:data:`COMPRESS_LEVEL`): measured on the Intel log's maps
(docs/outputs.md), it writes two to three times faster than zlib's default level 6 for files
a quarter to two fifths larger; the arrays read back are the same at every level.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np

from certgrid.fusion.types import MapResult

_EPOCH = (1980, 1, 1, 0, 0, 0)
#: The zlib level NPZ members are deflated at (1: fastest; 6 is zlib's default, 9 its smallest).
COMPRESS_LEVEL = 1


def arrays(result: MapResult) -> dict[str, np.ndarray]:
    g = result.grid
    out = {"occupancy": result.occupancy.astype(np.float32), "observed": result.observed.astype(bool)}
    out.update(result.layers)
    out["resolution"] = np.array(g.resolution, np.float64)
    out["origin"] = np.array([g.origin_x, g.origin_y, 0.0], np.float64)
    out["method"] = np.array(result.method)
    out["parameters"] = np.array(json.dumps(result.info.get("parameters", {}), sort_keys=True))
    for name, part in result.groups.items():
        out[f"group/{name}/occupancy"] = part.occupancy.astype(np.float32)
        out[f"group/{name}/observed"] = part.observed.astype(bool)
        out.update({f"group/{name}/{k}": v for k, v in part.layers.items()})
    return out


#: Members of at least this many bytes are deflated straight from the array's memory (no copy of
#: the .npy bytes); smaller ones go through ``np.lib.format.write_array``.
STREAM_BYTES = 1 << 20


def _npy_header(array: np.ndarray) -> bytes:
    """The .npy header ``np.lib.format.write_array`` writes before a C-contiguous array's bytes."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, np.lib.format.header_data_from_array_1_0(array))
    return out.getvalue()


def _write_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, array: np.ndarray) -> None:
    """One ``.npy`` member: what ``zf.writestr(info, npy bytes, compresslevel=COMPRESS_LEVEL)`` writes,
    a large C-contiguous numeric array deflated from its own memory, in pieces."""
    if array.nbytes < STREAM_BYTES or not array.flags.c_contiguous or array.dtype.hasobject:
        data = io.BytesIO()
        np.lib.format.write_array(data, array, allow_pickle=False)
        zf.writestr(info, data.getvalue(), compresslevel=COMPRESS_LEVEL)
        return
    header = _npy_header(array)
    raw = array.reshape(-1).view(np.uint8)
    info.file_size = len(header) + raw.nbytes  # as writestr sets it: zip64 decided the same way
    info._compresslevel = COMPRESS_LEVEL  # what writestr(compresslevel=) sets
    with zf.open(info, mode="w") as member:
        member.write(header)
        for at in range(0, raw.nbytes, STREAM_BYTES * 4):
            member.write(memoryview(raw[at : at + STREAM_BYTES * 4]))


def npz_bytes(named: dict[str, np.ndarray]) -> bytes:
    """The archive of ``named`` arrays (``name.npy`` members, deflated at :data:`COMPRESS_LEVEL`,
    in the given order, with a fixed timestamp)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, array in named.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            _write_member(zf, info, np.asarray(array))
    return buf.getvalue()


def render(result: MapResult) -> bytes:
    return npz_bytes(arrays(result))


def render_snapshots(result: MapResult) -> bytes:
    """The time series of a ``--snapshot-every`` build: ``time`` (k,) seconds, ``occupancy``
    (k, rows, cols) float32 and ``observed`` (k, rows, cols) bool, with the map's geometry."""
    g = result.grid
    return npz_bytes(
        {
            "time": np.array([t for t, _ in result.snapshots], np.float64),
            "occupancy": np.stack([m.occupancy for _, m in result.snapshots]).astype(np.float32),
            "observed": np.stack([m.observed for _, m in result.snapshots]).astype(bool),
            "resolution": np.array(g.resolution, np.float64),
            "origin": np.array([g.origin_x, g.origin_y, 0.0], np.float64),
            "method": np.array(result.method),
        }
    )

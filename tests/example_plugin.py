"""An example reader plugin, as a third-party package would write one (docs/plugins.md).

The format: a ``.csv`` file whose first line is ``# example-log v1``, then rows of
``time,x,y,yaw,range`` (s, m, m, rad, m): the robot's pose and one laser ray straight ahead.
The built-in CSV reader would claim the file by its name (and refuse its first line), so the
plugin declares a priority above the built-ins' 0: it is asked first, reads the files that
start with its marker and declines every other.
"""

from __future__ import annotations

import numpy as np

from certgrid.readers import InputError, Log, ReaderPlugin, ReadOptions
from certgrid.readers.base import PoseTrack, Readings, Sensor

MARKER = b"# example-log v1"


def accepts(path: str, head: bytes) -> bool:
    """Only files that start with the marker; any other file is left to the other readers."""
    return head.startswith(MARKER)


def _rows(path: str) -> np.ndarray:
    """The data rows as an (n, 5) float64 array; a bad row is an InputError naming its line."""
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()[1:]
    rows = []
    for n, line in enumerate(lines, start=2):
        if not line.strip():
            continue
        try:
            row = [float(v) for v in line.split(",")]
        except ValueError:
            raise InputError(path, f"line {n}: not five numbers: {line!r}") from None
        if len(row) != 5:
            raise InputError(path, f"line {n}: {len(row)} values, not 5 (time,x,y,yaw,range)")
        rows.append(row)
    if not rows:
        raise InputError(path, "no data rows after the marker")
    return np.array(rows, dtype=np.float64)


def open_example(path: str, options: ReadOptions) -> Log:
    """The log: poses from every row, one reading a row from the laser ``ray``."""
    a = _rows(path)
    a = a[np.argsort(a[:, 0], kind="stable")]
    poses = PoseTrack(*(a[:, i].copy() for i in range(4)))
    sensor = Sensor(
        "ray", kind="laser", x=0.0, y=0.0, yaw=0.0, half_angle=0.0, max_range=10.0, source={"name": "plugin"}
    )

    def chunks():
        yield Readings.of(a[:, 0], np.zeros(len(a), np.int32), a[:, 4].astype(np.float32))

    return Log(
        path=path,
        format="example",
        sensors=[sensor],
        poses=poses,
        chunks=chunks,
        reading_count=len(a),
        pose_source="x, y, yaw of each row",
    )


PLUGIN = ReaderPlugin("example", accepts, open_example, "Example logs (# example-log v1)", priority=10)


def make_plugin() -> ReaderPlugin:
    """An entry point may name a callable that returns the plugin, too."""
    return PLUGIN


def broken() -> ReaderPlugin:
    """A plugin factory that fails: loading it is a warning, never a traceback."""
    raise RuntimeError("the example's factory always fails")


def exits() -> ReaderPlugin:
    """A plugin factory that calls ``sys.exit``: still only a warning."""
    raise SystemExit(3)

"""Maps read back from disk: certgrid NPZ maps and ROS map_server maps, as one :class:`Map`.

:func:`load_map` tells the two apart by content: a zip header is a certgrid NPZ (written
by :mod:`certgrid.writers.npz`, read here with ``allow_pickle=False``, never unpickled),
a ``.yaml`` / ``.yml`` file a map_server map.  Either becomes a :class:`Map`:
``occupancy`` as float64 in [0, 1] (``[row, col]``, row 0 at the lowest y),
``observed``, the origin ``(x, y, yaw)``, and the background certainty C_b of
[Moravec88] ("The Representation": the value every cell starts at, meaning "unknown"),
which unobserved cells hold.  An NPZ brings its calculus's layers and resolved
parameters; a map_server map its int8 cell values. :func:`lattice_offset` says whether
two maps share a cell lattice.

map_server maps follow map_server's documented rules (ROS 1 map_server wiki,
nav2 map_server), so a map means here what it means to ROS:

- YAML keys ``image, resolution, origin [x, y, yaw], negate, occupied_thresh,
  free_thresh`` are required, ``mode`` (``trinary``, ``scale`` or ``raw``) is
  optional and defaults to ``trinary``.
- A pixel's value ``v`` is the mean of its colour channels (0..255); in
  trinary mode an alpha channel is averaged in too, as both map_servers do.
  Its occupancy probability is ``p = (255 - v) / 255``, or ``p = v / 255``
  when ``negate`` is set.
- trinary: ``p > occupied_thresh`` -> 100, ``p < free_thresh`` -> 0, else -1.
- scale: a pixel that is not fully opaque -> -1; otherwise as trinary for
  100 and 0, and in between ``round(99 * (p - free) / (occ - free))``.
- raw: ``v`` itself (``negate`` is ignored); nav2 turns values above 100
  into -1, and so does this loader, since an int8 grid cannot hold them.
- The image's top row is the largest y: the grid is flipped so that row 0
  is the lowest y, as in nav_msgs/OccupancyGrid.

Where the two implementations differ from their documentation, the
documentation wins: ROS 1's code computes scale cells as
``1 + 98 * ratio`` (truncated), nav2's as ``rint(100 * ratio)``; the wiki
says ``99 * ratio``.  These differ by at most one percentage point.

Unlike map_server, the image must lie inside the YAML's folder: an absolute
path, or a relative one that escapes with ``..``, is refused, so that a map
file cannot make certgrid read an arbitrary file.

A certgrid NPZ holds ``occupancy`` (float in [0, 1] where ``observed``),
``observed`` (bool), ``resolution``, ``origin`` ``[x, y, yaw]``, ``method``,
optionally ``parameters`` (a JSON object) and the calculus's layers (arrays of
the occupancy's shape; other arrays, such as tbf's triangulation points, stay in
the file).  Every member's ``.npy`` header is checked before any of its data is
decompressed (:func:`check_members`): a grid of more than the cell budget ``max_cells``
is refused from its header, and a member is decompressed a chunk at a time, never past
the size its header states; every array is checked after.  A map_server image is refused
from its size in the header, over the same budget, before it is decoded.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import stat
import threading
import tokenize
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from .base import MAX_CELLS, MAX_COORD, InputError, ParamName, coord_problem

if TYPE_CHECKING:  # yaml and Pillow are imported where a map file is read, not by every build
    from PIL import Image

__all__ = [
    "Map",
    "load_map",
    "as_map",
    "lattice_offset",
    "LatticeError",
    "background_of",
    "check_geometry",
    "check_members",
    "decode_pixels",
    "CELL_TOL",
    "MIN_RESOLUTION",
    "MAX_CELLS",
    "MAX_LAYERS",
    "OCCUPIED",
    "FREE",
    "UNKNOWN",
]

#: Cell values of nav_msgs/OccupancyGrid, and the classes of :meth:`Map.classes`.
OCCUPIED, FREE, UNKNOWN = 100, 0, -1
#: An NPZ member other than the map's grids holds at most this many bytes per cell of the budget
#: (a string of 8 x max_cells bytes is as big as a float64 grid of the budget).
MAX_BYTES_PER_CELL = 8
#: An NPZ map holds at most this many calculus layers (muriel, the most, writes 7).
MAX_LAYERS = 16
#: A map_server YAML holds a few keys: refuse a file over this many bytes, or nested deeper.
MAX_YAML_BYTES = 1 << 20
MAX_YAML_DEPTH = 32
#: Members are decompressed this many bytes at a time.
CHUNK = 1 << 20
#: The finest cell a map may have (m): with coordinates within MAX_COORD, cell offsets between
#: maps then fit in int64.
MIN_RESOLUTION = 1e-6
#: Two maps share a cell lattice when every cell of one lies on a cell of the other to within this
#: fraction of a cell (:func:`lattice_offset`).  float64 origins of maps far from the map frame's
#: origin carry rounding of about 1e-6 cells at 1e10 cells; a map_server YAML written with a
#: shortened origin moves it by less than 1e-9 cells.
CELL_TOL = 1e-4
NPZ_MAGIC = b"PK\x03\x04"
YAML_SUFFIXES = (".yaml", ".yml")
MODES = ("trinary", "scale", "raw")
REQUIRED_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
#: Keys of every certgrid NPZ that are not layers.
NPZ_FIXED = ("occupancy", "observed", "resolution", "origin", "method", "parameters")


@dataclass(frozen=True, eq=False)
class Map:
    """One map read back from disk: a certgrid NPZ or a map_server map.

    Cell ``(i, j)`` (row, column; row 0 at the lowest y) has its centre at
    ``origin[:2] + R(yaw) ((j + 0.5) r, (i + 0.5) r)``, r the resolution.  Arrays are
    read-only.

    Attributes
    ----------
    path : str
        The file it was read from (the YAML of a map_server map).
    kind : {"npz", "map_server"}
    method : str
        The calculus that built it (an NPZ's ``method``), ``"map_server"`` for a
        map_server map.
    occupancy : ndarray of float64, shape (rows, cols)
        In [0, 1]; cells not ``observed`` hold ``background``.  A map_server cell
        of value v >= 0 is v / 100.
    observed : ndarray of bool, shape (rows, cols)
        Cells some reading updated (an NPZ's ``observed``); for a map_server map
        the cells of value >= 0.
    resolution : float
        Metres per cell.
    origin : tuple of float
        ``(x, y, yaw)`` of the lower-left corner of cell (0, 0); yaw (radians) is a
        counter-clockwise rotation of the grid.
    params : dict
        An NPZ's resolved parameters (``{}`` for a map_server map).
    background : float
        C_b: moravec's ``background``, bayes's ``prior``, else 0.5
        (:func:`background_of`).
    values : ndarray of int8, shape (rows, cols), or None
        nav_msgs/OccupancyGrid values: 100 occupied, 0 free, -1 unknown, 1..99 in
        between (scale mode): a map_server map's cells, or a map's classes after
        :meth:`classified`; None for an NPZ as read.
    layers : dict of str to ndarray
        An NPZ's calculus layers (the arrays of the occupancy's shape).
    """

    path: str
    kind: str
    method: str
    occupancy: np.ndarray
    observed: np.ndarray
    resolution: float
    origin: tuple[float, float, float]
    params: dict = field(default_factory=dict)
    background: float = 0.5
    values: np.ndarray | None = None
    layers: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupancy.shape

    def classes(self, occupied_thresh: float = 0.65, free_thresh: float = 0.25) -> np.ndarray:
        """int8 classes :data:`OCCUPIED` / :data:`FREE` / :data:`UNKNOWN` of every cell.

        With ``values`` (a map_server map): its own 100 and 0, anything else (-1,
        scale values 1..99) unknown.  Otherwise (an NPZ): observed cells above
        ``occupied_thresh`` occupied, below ``free_thresh`` free, as ``certgrid
        build`` writes its PGM; anything else unknown.
        """
        out = np.full(self.shape, UNKNOWN, np.int8)
        if self.values is not None:
            out[self.values == OCCUPIED] = OCCUPIED
            out[self.values == FREE] = FREE
        else:
            out[self.observed & (self.occupancy > occupied_thresh)] = OCCUPIED
            out[self.observed & (self.occupancy < free_thresh)] = FREE
        return out

    def classified(self, occupied_thresh: float = 0.65, free_thresh: float = 0.25) -> Map:
        """This map with ``values`` set to its :meth:`classes` (a map_server map's scale values
        1..99 become unknown), so that ``occupied`` and ``free`` follow those thresholds."""
        return replace(self, values=_frozen(self.classes(occupied_thresh, free_thresh)))

    @functools.cached_property
    def occupied(self) -> np.ndarray:
        """Cells of class :data:`OCCUPIED` (bool, read-only): a map_server map's 100s, an NPZ's
        observed cells above 0.65."""
        return _frozen(self.classes() == OCCUPIED)

    @functools.cached_property
    def free(self) -> np.ndarray:
        """Cells of class :data:`FREE`: a map_server map's 0s, an NPZ's observed cells below 0.25."""
        return _frozen(self.classes() == FREE)

    @property
    def unknown(self) -> np.ndarray:
        """Cells not observed (a map_server map's -1s).  Observed cells between the classes (scale
        values 1..99, an NPZ's occupancy between the thresholds) are in none of the three masks."""
        return ~self.observed

    def local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """World points as continuous (row, col) cell coordinates (cell (i, j) spans [i, i+1) x [j, j+1))."""
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = np.asarray(x, np.float64) - ox, np.asarray(y, np.float64) - oy
        return (-s * dx + c * dy) / self.resolution, (c * dx + s * dy) / self.resolution

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, col) of the cell holding world point (x, y), or None outside the map."""
        r, c = self.local(x, y)
        i, j = int(math.floor(float(r))), int(math.floor(float(c)))
        h, w = self.shape
        return (i, j) if 0 <= i < h and 0 <= j < w else None

    def centres(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres."""
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        u = (np.asarray(cols, np.float64) + 0.5) * self.resolution
        v = (np.asarray(rows, np.float64) + 0.5) * self.resolution
        return ox + c * u - s * v, oy + s * u + c * v

    @property
    def bounds_text(self) -> str:
        """The map's extent: its x and y ranges, or for a turned map its corners (a point inside
        the box of a turned map may lie outside the map)."""
        h, w = self.shape
        xs, ys = self.centres(np.array([-0.5, -0.5, h - 0.5, h - 0.5]), np.array([-0.5, w - 0.5, -0.5, w - 0.5]))
        if self.origin[2] == 0:
            return f"x {xs.min():g}..{xs.max():g}, y {ys.min():g}..{ys.max():g} m"
        corners = ", ".join(f"({x:g}, {y:g})" for x, y in zip(xs[[0, 1, 3, 2]], ys[[0, 1, 3, 2]]))
        return f"a map turned by {math.degrees(self.origin[2]):g} deg, corners {corners} m"


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def background_of(method: str, params: dict) -> float:
    """C_b: moravec's ``background``, bayes's ``prior``, else 0.5 (total ignorance, e.g. Dempster's
    pignistic m(O) + m(O,E)/2 of m(O,E) = 1)."""
    for key in ("background", "prior"):
        value = params.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and 0.0 <= value <= 1.0:
            return float(value)
    return 0.5


def check_geometry(path: str, origin, resolution: float, shape: tuple[int, int]) -> None:
    """An InputError unless the map lies within :data:`MAX_COORD` of the world's origin (its origin
    and its far corner: float64 cannot place a cell out there) with cells of at least
    :data:`MIN_RESOLUTION` (cell offsets between maps would overflow)."""
    if resolution < MIN_RESOLUTION:
        raise InputError(path, f"resolution {resolution:g} m is below {MIN_RESOLUTION:g} m")
    for value, axis in zip(origin[:2], "xy"):
        problem = coord_problem(float(value))
        if problem:
            raise InputError(path, f"origin {axis} {float(value):g} {problem}")
    size = max(shape) * resolution
    if size > MAX_COORD:
        raise InputError(path, f"spans {size:g} m ({max(shape)} cells of {resolution:g} m), beyond {MAX_COORD:g} m")


def load_map(path: str | os.PathLike, kind: str | None = None, *, max_cells: int = MAX_CELLS) -> Map:
    """Read a certgrid NPZ or a map_server map (YAML + PGM/PNG).

    Parameters
    ----------
    path : str or path-like
        An NPZ (told by its zip header, whatever its name), or a ``.yaml`` / ``.yml``
        file whose ``image`` is resolved against the YAML's folder and must stay
        inside it.
    kind : {"npz", "map_server"}, optional
        Only this kind of map: anything else is refused as not being one.
    max_cells : int, optional
        The cell budget [default: :data:`MAX_CELLS`]: an NPZ grid, or an image, of more
        cells is refused from its header before anything is decompressed or decoded.

    Returns
    -------
    Map

    Raises
    ------
    InputError
        One line naming the file: unreadable or not a regular file; neither kind of map;
        for a YAML, invalid YAML (aliases and anchors included), a missing key, a bad
        value, the image missing, outside the folder, not an image, or over
        ``max_cells`` pixels; for an NPZ, an archive that is not a certgrid map (a
        missing or malformed array, pickled objects, a grid over ``max_cells`` cells,
        a member whose data disagrees with its header); either, a map beyond
        :data:`MAX_COORD` or with cells finer than :data:`MIN_RESOLUTION`.
    """
    path = os.fspath(path)
    if isinstance(max_cells, bool) or not isinstance(max_cells, int) or max_cells < 1:
        raise InputError(ParamName("max_cells"), f"must be a whole number of at least 1, not {max_cells!r}")
    head = _head(path)
    if kind == "npz" and head != NPZ_MAGIC:
        raise InputError(path, "is not a certgrid map (not a readable NPZ archive: no zip header)")
    if head == NPZ_MAGIC and kind != "map_server":
        m = _load_npz(path, max_cells)
    elif path.lower().endswith(YAML_SUFFIXES) or kind == "map_server":
        m = _load_mapserver(path, max_cells)
    else:
        raise InputError(path, "is not a map: expected a certgrid .npz or a map_server .yaml (beside its image)")
    check_geometry(path, m.origin, m.resolution, m.shape)
    return m


def _head(path: str) -> bytes:
    """The file's first 4 bytes; an InputError if it cannot be read or is not a regular file (a FIFO
    would block, a device never end)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise InputError(path, "is not a regular file (a map is a file on disk)")
        with open(path, "rb") as f:
            return f.read(4)
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None


def as_map(m: Map | str | os.PathLike, kind: str | None = None, *, max_cells: int = MAX_CELLS) -> Map:
    """``m`` itself if it is a :class:`Map` (of ``kind``, if given), else the map :func:`load_map` reads
    from it (within ``max_cells``)."""
    if not isinstance(m, Map):
        return load_map(m, kind, max_cells=max_cells)
    if kind is not None and m.kind != kind:
        raise InputError(m.path, f"is a {m.kind} map, not a {kind} map")
    return m


# --- map_server maps ---------------------------------------------------------------------------


def _load_mapserver(path: str, max_cells: int = MAX_CELLS) -> Map:
    doc = _read_yaml(path)
    header = _parse_header(path, doc)
    total, count, alpha = _read_pixels(path, _image_path(path, doc["image"]), header["mode"], max_cells)
    cells = _decode_sums(
        total,
        count,
        alpha,
        mode=header["mode"],
        negate=header["negate"],
        occupied_thresh=header["occupied_thresh"],
        free_thresh=header["free_thresh"],
    )
    del total, alpha
    values = np.ascontiguousarray(cells[::-1])  # top image row = largest y
    del cells
    observed = values >= 0
    # v / 100 for cells of value v >= 0, 0.5 for -1: one table lookup, no float64 temporaries
    table = np.array([v / 100.0 if v >= 0 else 0.5 for v in range(-128, 128)], np.float64)
    occupancy = table[values.astype(np.int16) + 128] if values.size else np.zeros(values.shape, np.float64)
    return Map(
        path,
        "map_server",
        "map_server",
        _frozen(occupancy),
        _frozen(observed),
        header["resolution"],
        header["origin"],
        {},
        0.5,
        _frozen(values),
    )


def _number(where: str, key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(where, f"'{key}' must be a number, not {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(where, f"'{key}' must be finite, not {value}")
    return value


@functools.cache
def _map_yaml_loader():
    """A safe loader that refuses aliases and anchors (a "billion laughs" expands a few lines into
    billions of nodes) and nesting deeper than :data:`MAX_YAML_DEPTH`: a map_server YAML needs
    neither."""
    import yaml

    class MapYamlLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                raise yaml.composer.ComposerError(
                    None, None, "aliases and anchors (& and *) are not allowed in a map file", event.start_mark
                )
            self._depth = getattr(self, "_depth", 0) + 1
            try:
                if self._depth > MAX_YAML_DEPTH:
                    raise yaml.composer.ComposerError(
                        None, None, f"nested more than {MAX_YAML_DEPTH} deep", event.start_mark
                    )
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

    return MapYamlLoader


def _read_yaml(path: str) -> dict:
    try:
        with open(path, "rb") as f:
            text = f.read(MAX_YAML_BYTES + 1)
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None
    if len(text) > MAX_YAML_BYTES:
        raise InputError(path, f"is over {MAX_YAML_BYTES:,} bytes: not a map_server YAML file")
    import yaml

    try:
        doc = yaml.load(text, Loader=_map_yaml_loader())  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(err, "problem", None) or "invalid YAML"
        raise InputError(path, f"{where}not valid YAML ({problem})") from None
    if not isinstance(doc, dict):
        raise InputError(path, "not a map_server YAML file (expected keys image, resolution, origin, ...)")
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise InputError(path, f"missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    return doc


def _parse_header(path: str, doc: dict) -> dict:
    """Validated YAML values: mode, resolution, origin, negate, thresholds."""
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise InputError(path, f"'mode' must be one of {', '.join(MODES)}, not {mode!r}")
    resolution = _number(path, "resolution", doc["resolution"])
    if resolution <= 0:
        raise InputError(path, f"'resolution' must be positive, not {resolution}")
    origin = doc["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise InputError(path, f"'origin' must be [x, y, yaw], not {origin!r}")
    origin = tuple(_number(path, "origin", v) for v in origin)
    for value, axis in zip(origin[:2], "xy"):
        problem = coord_problem(value)
        if problem:
            raise InputError(path, f"'origin' {axis} {value:g} {problem}")
    negate = doc["negate"]
    if negate not in (0, 1) or isinstance(negate, float):  # 0, 1, true, false
        raise InputError(path, f"'negate' must be 0 or 1, not {negate!r}")
    occ = _number(path, "occupied_thresh", doc["occupied_thresh"])
    free = _number(path, "free_thresh", doc["free_thresh"])
    if not 0.0 <= free <= occ <= 1.0:
        raise InputError(
            path,
            f"thresholds must satisfy 0 <= free_thresh <= occupied_thresh <= 1 "
            f"(got free_thresh {free}, occupied_thresh {occ})",
        )
    if mode == "scale" and free == occ:
        raise InputError(path, "scale mode needs free_thresh < occupied_thresh")
    return {
        "mode": mode,
        "resolution": resolution,
        "origin": origin,
        "negate": bool(negate),
        "occupied_thresh": occ,
        "free_thresh": free,
    }


def _image_path(path: str, image) -> str:
    """The image's path, resolved against the YAML's folder and kept inside it."""
    if not isinstance(image, str) or not image.strip():
        raise InputError(path, f"'image' must be a file name, not {image!r}")
    if os.path.isabs(image):
        raise InputError(path, f"'image' must be a path relative to the YAML's folder, not {image!r}")
    folder = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    target = os.path.realpath(os.path.join(folder, image))
    if os.path.commonpath([folder, target]) != folder:
        raise InputError(path, f"'image' {image!r} is outside the YAML's folder")
    if not os.path.isfile(target):
        raise InputError(path, f"image {image!r} not found" + (" (it is a folder)" if os.path.isdir(target) else ""))
    return target


#: Pillow's decompression bomb limit is a module global: it is set to the budget while a map image is
#: opened, one image at a time.
_PILLOW_LIMIT = threading.Lock()


def _read_pixels(
    where: str, image_path: str, mode: str, max_cells: int = MAX_CELLS
) -> tuple[np.ndarray, int, np.ndarray | None]:
    """The image's channel sums (:func:`_channel_sums`), read after its size (from the header) is
    checked against ``max_cells``."""
    from PIL import Image, UnidentifiedImageError

    name = os.path.basename(image_path)
    try:
        with warnings.catch_warnings(), _PILLOW_LIMIT:
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the check below says it
            saved, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, max_cells
            try:
                im = Image.open(image_path)
            finally:
                Image.MAX_IMAGE_PIXELS = saved
        with im:
            w, h = im.size
            if w * h > max_cells:
                raise _too_many_pixels(where, name, f"is {w} x {h} pixels ({w * h:,})", max_cells)
            im.load()
            return _channel_sums(where, im, mode)
    except Image.DecompressionBombError as err:
        found = re.search(r"\((\d+) pixels\)", str(err))
        held = f"holds {int(found.group(1)):,} pixels" if found else "holds more pixels"
        raise _too_many_pixels(where, name, held, max_cells) from None
    except UnidentifiedImageError:
        raise InputError(where, f"{name!r} is not an image Pillow can read") from None
    except (OSError, ValueError, SyntaxError) as err:  # truncated or corrupt data
        raise InputError(where, f"cannot decode image {name!r} ({err})") from None


def _too_many_pixels(where: str, name: str, held: str, max_cells: int) -> InputError:
    return InputError(
        where,
        f"image {name!r} {held}, over the limit of {max_cells:,} cells (max_cells; a decompression bomb?)",
        params=("max_cells",),
    )


def _channel_sums(where: str, im: Image.Image, mode: str) -> tuple[np.ndarray, int, np.ndarray | None]:
    """The sum of each pixel's colour channels (and alpha in trinary mode, as both map_servers
    average it in), their count, and the alpha channel or None.

    Channels are taken one at a time as uint8 and summed in uint16 (never float64 of all channels):
    a grey image is its one channel.
    """
    if im.mode == "1":
        im = im.convert("L")
    elif im.mode == "P":
        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
    if im.mode not in ("L", "LA", "RGB", "RGBA"):
        raise InputError(where, f"image mode {im.mode} is not supported (use 8-bit grey, RGB or RGBA)")
    bands = im.getbands()
    alpha = np.asarray(im.getchannel("A"), dtype=np.uint8) if "A" in bands else None
    colours = [b for b in bands if b != "A"]
    if im.mode == "LA":
        colours = ["L", "L", "L"]  # grey as RGB, as map_server reads it
    if len(colours) == 1 and (alpha is None or mode != "trinary"):
        return np.asarray(im.getchannel(colours[0]), dtype=np.uint8), 1, alpha
    total = np.zeros((im.size[1], im.size[0]), np.uint16)
    for band in colours:
        total += np.asarray(im.getchannel(band), dtype=np.uint8)
    count = len(colours)
    if mode == "trinary" and alpha is not None:
        total += alpha
        count += 1
    return total, count, alpha


def decode_pixels(
    color: np.ndarray, alpha: np.ndarray | None, *, mode: str, negate: bool, occupied_thresh: float, free_thresh: float
) -> np.ndarray:
    """Occupancy values of image pixels, by map_server's rules, in image order.

    Parameters
    ----------
    color : ndarray of uint8, shape (rows, cols) or (rows, cols, 3)
        Grey values or RGB.
    alpha : ndarray of uint8, shape (rows, cols), or None
        The alpha channel, 255 opaque.
    mode : {"trinary", "scale", "raw"}
    negate : bool
    occupied_thresh, free_thresh : float

    Returns
    -------
    ndarray of int8, shape (rows, cols)
        Row 0 is the image's top row (not yet flipped).
    """
    chans = [color] if color.ndim == 2 else [color[:, :, k] for k in range(color.shape[2])]
    if mode == "trinary" and alpha is not None:  # both map_servers average alpha in
        chans.append(alpha)
    total = np.zeros(color.shape[:2], np.uint16)
    for chan in chans:
        total += chan.astype(np.uint8)
    rules = dict(mode=mode, negate=negate, occupied_thresh=occupied_thresh, free_thresh=free_thresh)
    return _decode_sums(total, len(chans), alpha, **rules)


def _decode_sums(
    total: np.ndarray,
    count: int,
    alpha: np.ndarray | None,
    *,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> np.ndarray:
    """:func:`decode_pixels` of pixels given as channel sums ``total`` of ``count`` channels: every
    possible sum is decoded once, into a table the pixels look up (int8, one byte a pixel)."""
    table = _value_table(count, mode, negate, occupied_thresh, free_thresh)
    out = table[total]
    if mode == "scale" and alpha is not None:
        out[alpha < 255] = UNKNOWN
    return out


def _value_table(count: int, mode: str, negate: bool, occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """int8 value of each channel sum 0 .. 255 ``count``: ``v`` is the sum / ``count``, the mean of
    the channels, as map_server takes it."""
    v = np.arange(255 * count + 1, dtype=np.float64) / count
    if mode == "raw":
        raw = np.rint(v)
        return np.where(raw <= OCCUPIED, raw, UNKNOWN).astype(np.int8)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    out = np.full(v.shape, UNKNOWN, dtype=np.int8)
    if mode == "scale":
        ratio = (p - free_thresh) / (occupied_thresh - free_thresh)
        out[:] = np.clip(np.rint(99.0 * ratio), 0, 99).astype(np.int8)
    out[p > occupied_thresh] = OCCUPIED
    out[p < free_thresh] = FREE
    return out


# --- certgrid NPZ maps -------------------------------------------------------------------------


@dataclass(frozen=True)
class Member:
    """One ``.npy`` member of an NPZ, as its header states it."""

    key: str
    info: zipfile.ZipInfo
    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype
    offset: int  # bytes of magic and header before the data

    @property
    def cells(self) -> int:
        return math.prod(self.shape)

    @property
    def nbytes(self) -> int:
        return self.cells * self.dtype.itemsize


def check_members(path: str, max_cells: int = MAX_CELLS, zf: zipfile.ZipFile | None = None) -> dict[str, Member]:
    """Every member's ``.npy`` header, checked before any array data is decompressed.

    Reads only each member's header (its first bytes): refuses a member compressed other than
    stored or deflated, one that is not ``.npy`` data, a header that does not parse, an object
    array (pickled objects), an array of more than ``max_cells`` cells or more than
    :data:`MAX_BYTES_PER_CELL` x ``max_cells`` bytes, and one whose bytes (shape x item size)
    differ from what the archive says the member holds (the reader never decompresses more).

    Returns
    -------
    dict of str to Member
        By key (the member's name without ``.npy``).

    Raises
    ------
    InputError
        Naming the file and the member; zip-level damage is the caller's to report.
    """
    if zf is None:
        with zipfile.ZipFile(path) as zf:
            return check_members(path, max_cells, zf)
    members = {}
    for info in zf.infolist():
        member = _member(path, zf, info)
        _check_member(path, member, max_cells)
        members[member.key] = member
    return members


def _member(path: str, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> Member:
    fmt = np.lib.format
    readers = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}
    key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise InputError(
            path,
            f"is not a certgrid map (not a readable NPZ archive: member '{key}' is compressed by method "
            f"{info.compress_type}, not stored or deflated)",
        )
    with zf.open(info) as f:
        try:
            version = fmt.read_magic(f)
            shape, fortran, dtype = readers.get(version, fmt.read_array_header_2_0)(f)
        except (ValueError, SyntaxError, tokenize.TokenError) as err:  # a garbled header dict
            raise InputError(path, f"member '{key}' is not a .npy array ({_header_problem(err)})") from None
        return Member(key, info, tuple(int(n) for n in shape), bool(fortran), dtype, f.tell())


def _check_member(path: str, m: Member, max_cells: int) -> None:
    if m.dtype.hasobject:
        raise InputError(path, "holds pickled objects; certgrid never loads those")
    if m.dtype.fields is not None or m.dtype.subdtype is not None:
        raise InputError(path, f"is not a certgrid map (member '{m.key}' is a structured array of {m.dtype})")
    if m.cells > max_cells:
        raise InputError(
            path,
            f"member '{m.key}' claims {m.cells:,} cells (shape {m.shape}), over the limit of {max_cells:,} "
            "cells (max_cells; a decompression bomb or a corrupt header)",
            params=("max_cells",),
        )
    if m.nbytes > MAX_BYTES_PER_CELL * max_cells:
        raise InputError(
            path,
            f"member '{m.key}' claims {m.nbytes:,} bytes, over the limit of {MAX_BYTES_PER_CELL} bytes a cell "
            f"of max_cells ({MAX_BYTES_PER_CELL * max_cells:,} bytes)",
            params=("max_cells",),
        )
    held = m.info.file_size - m.offset
    if m.nbytes != held:
        raise InputError(
            path,
            f"member '{m.key}' claims shape {m.shape} of {m.dtype} ({m.nbytes:,} bytes) "
            f"but holds {held:,} bytes: a corrupt archive",
        )


def _read_member(path: str, zf: zipfile.ZipFile, m: Member) -> np.ndarray:
    """The member's array, decompressed :data:`CHUNK` bytes at a time into an array of the size its
    (checked) header states: never more bytes than that (zipfile stops at the member's size and checks
    its CRC at the end)."""
    flat = np.empty(m.cells, m.dtype)
    buf = memoryview(flat.view(np.uint8)) if m.nbytes else memoryview(b"")
    with zf.open(m.info) as f:
        f.read(m.offset)
        done = 0
        while done < m.nbytes:
            data = f.read(min(CHUNK, m.nbytes - done))
            if not data:
                raise InputError(path, f"member '{m.key}' ends after {done:,} of its {m.nbytes:,} bytes")
            buf[done : done + len(data)] = data
            done += len(data)
        if f.read(1):  # also ends the member, so zipfile checks its CRC
            raise InputError(path, f"member '{m.key}' holds more than its header's {m.nbytes:,} bytes")
    if m.fortran:
        return flat.reshape(m.shape[::-1]).transpose()
    return flat.reshape(m.shape)


def _header_problem(err: BaseException) -> str:
    """What numpy says of a garbled .npy header, without the Python objects its parser quotes
    (``malformed node or string on line 1: <ast.Name object at 0x7f...>``)."""
    return re.sub(r"\s*:?\s*<[\w.]+ object at 0x[0-9a-f]+>", "", _first_line(err))


def _first_line(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    return text.splitlines()[0]


def _read_npz(path: str, max_cells: int = MAX_CELLS) -> dict[str, np.ndarray]:
    """The arrays a map needs: the fixed ones and the layers of the occupancy's shape (groups and
    other tables stay in the file, unread); an InputError for anything but sound numeric arrays."""
    try:
        with zipfile.ZipFile(path) as zf:
            members = check_members(path, max_cells, zf)
            missing = [k for k in NPZ_FIXED[:5] if k not in members]
            if missing and "index" in members and "format" in members:  # the voxel NPZ's members
                raise InputError(path, "is a 3-D voxel map: this takes 2-D maps (certgrid compare scores 3-D ones)")
            if missing:
                raise InputError(path, f"is not a certgrid map (no '{missing[0]}' array)")
            shape = members["occupancy"].shape
            layers = [k for k, m in members.items() if k not in NPZ_FIXED and not k.startswith("group/")]
            layers = [k for k in layers if members[k].shape == shape]
            if len(layers) > MAX_LAYERS:
                raise InputError(
                    path, f"is not a certgrid map ({len(layers)} layers of the map's shape, over {MAX_LAYERS})"
                )
            wanted = [k for k in members if k in NPZ_FIXED or k in layers]
            return {k: _read_member(path, zf, members[k]) for k in wanted}
    except InputError:
        raise
    except (OSError, zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError, RuntimeError) as err:
        raise InputError(path, f"is not a certgrid map (not a readable NPZ archive: {_first_line(err)})") from None
    except ValueError as err:
        raise InputError(path, f"is not a certgrid map ({_first_line(err)})") from None


def _load_npz(path: str, max_cells: int = MAX_CELLS) -> Map:
    def bad(why: str):
        return InputError(path, f"is not a certgrid map ({why})")

    data = _read_npz(path, max_cells)
    occupancy, observed = data["occupancy"], data["observed"]
    origin, resolution = data["origin"], data["resolution"]
    if occupancy.ndim != 2:
        raise bad(f"'occupancy' must be a 2-D grid, not of shape {occupancy.shape}")
    if observed.shape != occupancy.shape:
        raise bad(f"'observed' must be bool of shape {occupancy.shape}, not of shape {observed.shape}")
    if origin.shape != (3,) or resolution.shape != ():
        raise bad(
            f"'origin' must be [x, y, yaw] and 'resolution' one number, not of shapes "
            f"{origin.shape} and {resolution.shape}"
        )
    if occupancy.dtype.kind != "f" or observed.dtype != np.bool_ or min(occupancy.shape) == 0:
        raise bad(
            f"'occupancy' must be a non-empty float grid and 'observed' bool, not "
            f"{occupancy.dtype} and {observed.dtype}"
        )
    if origin.dtype.kind not in "iuf" or not np.all(np.isfinite(origin)):
        raise bad(f"'origin' must be 3 finite numbers, not {origin.dtype} {origin.tolist()}")
    if resolution.dtype.kind not in "iuf" or not math.isfinite(float(resolution)) or float(resolution) <= 0:
        raise bad(f"'resolution' must be a positive number, not {resolution.dtype} {resolution.tolist()}")
    if data["method"].shape != () or data["method"].dtype.kind != "U":
        raise bad(f"'method' must be a name, not {data['method'].dtype} of shape {data['method'].shape}")
    seen = occupancy[observed]
    if not np.all((seen >= 0) & (seen <= 1)):
        raise bad("'occupancy' of observed cells must lie in [0, 1]")
    try:
        params = json.loads(str(data["parameters"])) if "parameters" in data else {}
    except json.JSONDecodeError:
        raise InputError(path, "is not a certgrid map (its 'parameters' are not JSON)") from None
    if not isinstance(params, dict):
        raise bad(f"its 'parameters' must be a JSON object, not {type(params).__name__}")
    layers = {}
    for k, v in data.items():
        if k in NPZ_FIXED or v.shape != occupancy.shape:
            continue  # not a grid layer: a table (tbf's points), kept in the file only
        if v.dtype.kind not in "biuf":
            raise bad(f"layer '{k}' must hold numbers, not {v.dtype}")
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            raise bad(f"layer '{k}' must hold finite numbers, not NaN or infinity")
        layers[k] = _frozen(v)
    method = str(data["method"])
    background = background_of(method, params)
    observed = observed.astype(bool)
    occ = np.where(observed, np.clip(occupancy.astype(np.float64), 0.0, 1.0), background)
    return Map(
        path,
        "npz",
        method,
        _frozen(occ),
        _frozen(observed),
        float(resolution),
        (float(origin[0]), float(origin[1]), float(origin[2])),
        params,
        background,
        None,
        layers,
    )


# --- one cell lattice --------------------------------------------------------------------------


class LatticeError(InputError):
    """Two maps' cells do not line up; ``reason`` says how: ``"resolution"``, ``"yaw"`` or ``"origin"``."""

    def __init__(self, where: str, problem: str, reason: str):
        super().__init__(where, problem)
        self.reason = reason

    def __reduce__(self):
        return type(self), (self.where, self.problem, self.reason)


def lattice_offset(a, b, *, a_name: str | None = None, where: str | None = None) -> tuple[int, int]:
    """Where ``b``'s cells lie on ``a``'s: the (rows, cols) to add to a cell index of ``b`` to get
    ``a``'s index of the same cell.

    The maps share a cell lattice when every cell of ``b`` lies on a cell of ``a`` to
    :data:`CELL_TOL` of a cell: the resolutions differ by so little, and the yaws by so
    little, that ``b``'s farthest cell corner moves by less than that, and ``b``'s origin
    lies a whole number of ``a``'s cells from ``a``'s to within it.

    Parameters
    ----------
    a, b : Map
        Or anything with ``resolution``, ``origin`` (x, y, yaw), ``shape`` and ``path``.
    a_name : str, optional
        How the message calls ``a`` [default: its path].
    where : str, optional
        The input the error names [default: ``b``'s path].

    Raises
    ------
    LatticeError
        Naming ``b`` (or ``where``), with the resolutions, yaws or the offset in cells.
    """
    a_name = a.path if a_name is None else a_name
    where = b.path if where is None else where
    reach = max(1.0, math.hypot(*b.shape))  # b's farthest cell corner from its origin, in cells
    if abs(b.resolution / a.resolution - 1.0) * reach > CELL_TOL:
        rb, ra = _two(b.resolution, a.resolution)
        raise LatticeError(where, f"resolution {rb} m differs from {a_name}'s {ra} m", "resolution")
    turn = math.remainder(b.origin[2] - a.origin[2], math.tau)
    if abs(turn) * reach > CELL_TOL:
        yb, ya = _two(b.origin[2], a.origin[2])
        raise LatticeError(where, f"origin yaw {yb} differs from {a_name}'s {ya}", "yaw")
    ox, oy, yaw = a.origin
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = b.origin[0] - ox, b.origin[1] - oy
    offset = []
    for value, axis in (((-s * dx + c * dy) / a.resolution, "y"), ((c * dx + s * dy) / a.resolution, "x")):
        n = round(value)
        if abs(value - n) > CELL_TOL:
            raise LatticeError(
                where, f"origin is {value:.4f} cells from {a_name}'s in {axis}, not a whole number of cells", "origin"
            )
        offset.append(int(n))
    return offset[0], offset[1]


def _two(x: float, y: float) -> tuple[str, str]:
    """``x`` and ``y`` as short numbers, with the digits that tell them apart."""
    for digits in (6, 9, 12, 17):
        a, b = f"{x:.{digits}g}", f"{y:.{digits}g}"
        if a != b:
            return a, b
    return a, b

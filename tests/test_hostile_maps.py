"""Hostile map files: NPZ and image bombs, NPZ headers that lie, YAML alias trees.

Every bomb is made here, at test time, by streaming compressors (never a committed
blob), and read in a child process under an address-space limit (``RLIMIT_AS``) and a
time limit, through the map commands and through ``load_map``: the child exits 1 with
one line naming the file and the limit, no traceback, nothing written, within a few
hundred MB and a few seconds.
"""

from __future__ import annotations

import functools
import io
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from limited import assert_refused, run_child
from PIL import Image

from certgrid.readers.base import InputError
from certgrid.readers.mapfile import MAX_CELLS, load_map
from certgrid.writers.npz import npz_bytes

#: What a refused map bomb may cost at most (peak resident set of the child), and how long.
PEAK = 300 << 20
SECONDS = 10
#: A bomb of 20,000 x 20,000 float64 cells: 3.2 GB expanded, twice the child's memory.
SIDE = 20_000
PIECE = 1 << 20


def refused(child, path: Path, *words: str) -> str:
    """One line naming ``path`` and ``words``, exit 1, within :data:`PEAK` and :data:`SECONDS`."""
    return assert_refused(child, path, *words, peak=PEAK, seconds=SECONDS)


# --- NPZ archives written by hand, so that a member's data can be streamed or lie -------------


def npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


@functools.cache
def zeros_crc(header: bytes, zeros: int) -> int:
    crc, block = zlib.crc32(header), bytes(1 << 24)
    for _ in range(zeros // len(block)):
        crc = zlib.crc32(block, crc)
    return zlib.crc32(bytes(zeros % len(block)), crc)


def deflated_zeros(header: bytes, zeros: int) -> bytes:
    """Raw deflate of ``header`` and ``zeros`` zero bytes, from one compressed piece of zeros
    repeated (a full flush makes each piece stand alone): a second for gigabytes."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    out = [c.compress(header) + c.flush(zlib.Z_FULL_FLUSH)]
    piece = c.compress(bytes(PIECE)) + c.flush(zlib.Z_FULL_FLUSH)
    out += [piece] * (zeros // PIECE)
    out.append(c.compress(bytes(zeros % PIECE)) + c.flush())
    return b"".join(out)


def zip_bytes(members: list[tuple[str, bytes, int, int, int]]) -> bytes:
    """A zip of (name, deflated data, CRC-32, stated uncompressed size, method) members."""
    body, central = bytearray(), bytearray()
    for name, data, crc, size, method in members:
        raw = name.encode()
        fields = struct.pack("<HHHHHIIIHH", 20, 0, method, 0, 0x21, crc, len(data), size, len(raw), 0)
        central += b"PK\x01\x02" + struct.pack("<H", 20) + fields + struct.pack("<HHHII", 0, 0, 0, 0, len(body)) + raw
        body += b"PK\x03\x04" + fields + raw + data
    end = struct.pack("<HHHHIIH", 0, 0, len(members), len(members), len(central), len(body), 0)
    return bytes(body + central + b"PK\x05\x06" + end)


def small_members(shape: tuple[int, int]) -> list[tuple[str, bytes, int, int, int]]:
    """The members of a sound map but its occupancy, deflated."""
    arrays = {
        "observed.npy": np.zeros(shape, bool),
        "resolution.npy": np.array(0.1),
        "origin.npy": np.zeros(3),
        "method.npy": np.array("moravec"),
    }
    out = []
    for name, array in arrays.items():
        buf = io.BytesIO()
        np.lib.format.write_array(buf, array, allow_pickle=False)
        raw = buf.getvalue()
        c = zlib.compressobj(9, zlib.DEFLATED, -15)
        out.append((name, c.compress(raw) + c.flush(), zlib.crc32(raw), len(raw), 8))
    return out


def npz_bomb(path: Path, claimed: tuple[int, int], zeros: int, stated: int | None = None) -> Path:
    """A map whose occupancy's header claims ``claimed`` float64 cells, its deflated data
    ``zeros`` zero bytes, the zip stating ``stated`` uncompressed bytes [default: the true size]."""
    header = npy_header(claimed)
    data = deflated_zeros(header, zeros)
    size = len(header) + zeros if stated is None else stated
    observed = (1, 1) if claimed[0] * claimed[1] > 10**6 else claimed
    members = [("occupancy.npy", data, zeros_crc(header, zeros), size, 8), *small_members(observed)]
    path.write_bytes(zip_bytes(members))
    return path


@pytest.fixture(scope="module")
def bomb(tmp_path_factory) -> Path:
    """5 MB of deflated zeros that expand to 20,000 x 20,000 float64 cells (3.2 GB)."""
    path = npz_bomb(tmp_path_factory.mktemp("bomb") / "bomb.npz", (SIDE, SIDE), SIDE * SIDE * 8)
    assert path.stat().st_size < 5 << 20
    return path


LIMIT_WORDS = ("400,000,000 cells", f"over the limit of {MAX_CELLS:,} cells")


def test_npz_bomb_refused_by_explore(tmp_path, bomb):
    refused(run_child("cli", "explore", str(bomb)), bomb, *LIMIT_WORDS, "--max-cells")


def test_npz_bomb_refused_by_fuse(tmp_path, bomb):
    out = tmp_path / "out"
    refused(run_child("cli", "fuse", str(bomb), "-o", str(out / "x")), bomb, *LIMIT_WORDS)
    assert not out.exists() or not any(out.iterdir())


def test_npz_bomb_refused_by_load_map(tmp_path, bomb):
    refused(run_child("load", str(bomb)), bomb, *LIMIT_WORDS, "max_cells")


def test_npz_bomb_refused_in_process_quickly(bomb):
    start = time.monotonic()
    with pytest.raises(InputError, match="over the limit of 100,000,000 cells") as info:
        load_map(bomb)
    assert time.monotonic() - start < 1.0
    assert info.value.where == str(bomb) and info.value.params == ("max_cells",)


def test_header_that_lies_about_its_size_is_not_expanded(tmp_path):
    # the header claims 100 x 100 cells, the zip 3.2 GB, the data is 3.2 GB of zeros
    path = npz_bomb(tmp_path / "liar.npz", (100, 100), SIDE * SIDE * 8, stated=SIDE * SIDE * 8)
    refused(run_child("load", str(path)), path, "member 'occupancy' claims shape (100, 100)")


def test_data_longer_than_its_header_is_never_read(tmp_path):
    # header and zip agree on 100 x 100 cells; the deflated data goes on for 3.2 GB
    header = npy_header((100, 100))
    data = deflated_zeros(header, SIDE * SIDE * 8)
    size = len(header) + 100 * 100 * 8
    path = tmp_path / "long.npz"
    path.write_bytes(
        zip_bytes([("occupancy.npy", data, zeros_crc(header, 80_000), size, 8), *small_members((100, 100))])
    )
    child = run_child("load", str(path))
    assert child.returncode == 0 and child.stdout.strip() == "(100, 100)", child.stderr
    assert child.peak < PEAK and child.seconds < SECONDS


def test_max_cells_is_the_budget(tmp_path):
    grid = {"occupancy": np.zeros((30, 40), np.float32), "observed": np.ones((30, 40), bool)}
    grid.update(resolution=np.array(0.1), origin=np.zeros(3), method=np.array("moravec"))
    (tmp_path / "m.npz").write_bytes(npz_bytes(grid))
    with pytest.raises(InputError, match="claims 1,200 cells .* over the limit of 1,199 cells"):
        load_map(tmp_path / "m.npz", max_cells=1199)
    assert load_map(tmp_path / "m.npz", max_cells=1200).shape == (30, 40)


def test_bzip2_members_are_refused(tmp_path):
    header = npy_header((1, 1))
    members = [("occupancy.npy", b"", 0, len(header) + 8, 12), *small_members((1, 1))]
    (tmp_path / "m.npz").write_bytes(zip_bytes(members))
    with pytest.raises(InputError, match="compressed by method 12, not stored or deflated"):
        load_map(tmp_path / "m.npz")


# --- map_server images and YAML ----------------------------------------------------------------


def write_yaml(folder: Path, image: str, origin: str = "[0.0, 0.0, 0.0]") -> Path:
    text = f"image: {image}\nresolution: 0.05\norigin: {origin}\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    path = folder / "m.yaml"
    path.write_text(text)
    return path


def png_of_zeros(path: Path, width: int, height: int) -> Path:
    """An 8-bit grey PNG of zeros, its IDAT streamed row by row through zlib."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    c = zlib.compressobj(9)
    row = bytes(width + 1)  # filter byte 0 and the row
    pieces = [c.compress(row) for _ in range(height)]
    idat = b"".join([*pieces, c.flush()])
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def test_png_bomb_refused_before_decoding(tmp_path):
    png_of_zeros(tmp_path / "m.png", SIDE, SIDE)  # 400 Mpixel in about 400 KB
    yml = write_yaml(tmp_path, "m.png")
    words = ("image 'm.png' holds 400,000,000 pixels", f"over the limit of {MAX_CELLS:,} cells")
    refused(run_child("cli", "explore", str(yml)), yml, *words, "--max-cells")
    refused(run_child("load", str(yml)), yml, *words)


def test_png_just_over_the_budget_refused_by_its_size(tmp_path):
    png_of_zeros(tmp_path / "m.png", 12_000, 9_000)  # under twice the budget: certgrid's check, not Pillow's
    yml = write_yaml(tmp_path, "m.png")
    words = ("image 'm.png' is 12000 x 9000 pixels (108,000,000)", "over the limit of")
    refused(run_child("load", str(yml)), yml, *words)


def test_large_rgba_image_reads_in_bounded_memory(tmp_path):
    # 7,000 x 7,000 RGBA (49 Mpixel): the map holds 8 + 2 bytes a cell; decoding adds a few bytes a pixel
    Image.new("RGBA", (7000, 7000), (255, 255, 255, 255)).save(tmp_path / "m.png", compress_level=1)
    yml = write_yaml(tmp_path, "m.png")
    child = run_child("load", str(yml))
    assert child.returncode == 0 and child.stdout.strip() == "(7000, 7000)", child.stderr[-2000:]
    assert child.peak < 1100 << 20, f"peak {child.peak >> 20} MiB"


def billion_laughs() -> str:
    lines = ["a0: &a0 [0.0, 0.0, 0.0]"]
    lines += [f"a{k}: &a{k} [*a{k - 1}, *a{k - 1}, *a{k - 1}, *a{k - 1}, *a{k - 1}]" for k in range(1, 20)]
    return "\n".join(lines) + "\n"


def test_yaml_alias_tree_refused_at_once(tmp_path):
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "m.pgm")
    yml = write_yaml(tmp_path, "m.pgm", origin="*a19")
    yml.write_text(billion_laughs() + yml.read_text())
    words = ("not valid YAML", "aliases and anchors")
    refused(run_child("cli", "explore", str(yml)), yml, *words)
    with pytest.raises(InputError, match="line 1: not valid YAML \\(aliases and anchors") as info:
        load_map(yml)
    assert info.value.where == str(yml)


def test_yaml_nested_deep_refused(tmp_path):
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "m.pgm")
    yml = write_yaml(tmp_path, "m.pgm", origin="[" * 5000 + "]" * 5000)
    with pytest.raises(InputError, match="nested more than 32 deep"):
        load_map(yml)


def test_map_that_is_not_a_regular_file(tmp_path):
    import os

    fifo = tmp_path / "m.npz"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="is not a regular file"):
        load_map(fifo)


@pytest.mark.parametrize("command", ["compare", "diff", "match", "fuse"])
def test_every_map_command_reads_maps_within_max_cells(tmp_path, run, command):
    from conftest import SAMPLES

    world = SAMPLES / "corridor_world.yaml"  # 540 x 120 = 64,800 cells
    args = {
        "compare": ["compare", world, "--truth", world],
        "diff": ["diff", world, world],
        "match": ["match", world, world],
        "fuse": ["fuse", tmp_path / "m.npz", "-o", tmp_path / "f"],
    }[command]
    if command == "fuse":  # fuse reads certgrid NPZ maps only
        assert run("build", SAMPLES / "corridor.csv", "-f", "npz", "-q", "-o", tmp_path / "m").exit_code == 0
    result = run(*args, "--max-cells", 1000)
    assert result.exit_code == 1 and "over the limit of 1,000 cells" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr

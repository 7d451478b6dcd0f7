"""3-D maps as OctoMap binary trees (``.bt``): what ``octovis``, ``octomap_server`` and
``OcTree::readBinary`` load.

The file is OctoMap's ``AbstractOccupancyOcTree::writeBinaryConst`` output: five text lines
(``# Octomap OcTree binary file``, a comment, ``id OcTree``, ``size N`` with ``N`` the tree's
node count, ``res R``), ``data``, then the tree depth-first from the root
(``OccupancyOcTreeBase::writeBinaryNode``): each inner node as two bytes, two bits a child, the
first byte children 0-3 and the second 4-7, child ``c`` in bits ``2c, 2c + 1`` of its byte
(bit ``2c`` alone: a free leaf, ``2c + 1`` alone: occupied, both: an inner node, neither: no
such child), followed by its inner children in child order.  The tree is 16 levels deep; a
voxel's key is its index + 32768 on each axis, and a node's child ``c`` has the bits
``c = x + 2 y + 4 z`` of the keys' bit at that level.  Only classes are stored (the binary
format keeps none of the probabilities): a voxel is occupied when its occupancy is at least
``occupied`` (OctoMap's ``isNodeOccupied``), else free; unobserved voxels are not in the tree.
As OctoMap's ``writeBinary`` does, eight leaves of one class under one node are pruned into
that node.
"""

from __future__ import annotations

import numpy as np

from certgrid.fusion.types import VoxelMap
from certgrid.readers import atomic
from certgrid.readers.base import InputError

__all__ = ["HEADER", "DEPTH", "KEY_OFFSET", "bt_bytes", "write_bt"]

HEADER = "# Octomap OcTree binary file"
#: Levels of OctoMap's tree, and the key of the voxel at index 0 (tree_max_val).
DEPTH, KEY_OFFSET = 16, 32768
#: A child's two bits: free leaf, occupied leaf, inner node.
FREE, OCCUPIED, INNER = 1, 2, 3
ALL_FREE, ALL_OCCUPIED = 0x5555, 0xAAAA  # eight children, all free or all occupied leaves


def morton(keys: np.ndarray) -> np.ndarray:
    """uint64 codes of (m, 3) keys: level ``l``'s child digit ``x + 2 y + 4 z`` (the keys' bit
    ``16 - l``) in bits ``3 (16 - l)`` to ``3 (16 - l) + 2``, so that ``code >> 3`` is the parent."""
    keys = keys.astype(np.uint64)
    code = np.zeros(len(keys), np.uint64)
    for b in range(DEPTH):
        for axis in range(3):
            bit = (keys[:, axis] >> np.uint64(b)) & np.uint64(1)
            code |= bit << np.uint64(3 * b + axis)
    return code


def inner_nodes(codes: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tree's inner nodes, bottom up from sorted unique leaf ``codes`` (their ``state``:
    FREE or OCCUPIED): ``(level, code, pattern)`` arrays, ``pattern`` each node's 16 child
    bits; eight leaves of one class are pruned into their parent (which is then a leaf)."""
    levels, nodes, patterns = [], [], []
    for level in range(DEPTH, 0, -1):
        parent = codes >> np.uint64(3)
        child = (codes & np.uint64(7)).astype(np.int64)
        first = np.flatnonzero(np.r_[True, parent[1:] != parent[:-1]])
        bits = state.astype(np.int64) << (2 * child)
        pattern = np.add.reduceat(bits, first) if len(first) else np.zeros(0, np.int64)
        parent = parent[first]
        up = np.full(len(parent), INNER, np.int64)
        if level > 1:  # the root is never pruned: a tree has one
            up[pattern == ALL_FREE] = FREE
            up[pattern == ALL_OCCUPIED] = OCCUPIED
        inner = up == INNER
        levels.append(np.full(int(inner.sum()), level - 1, np.int64))
        nodes.append(parent[inner])
        patterns.append(pattern[inner])
        codes, state = parent, up
    return np.concatenate(levels), np.concatenate(nodes), np.concatenate(patterns)


def bt_bytes(vmap: VoxelMap, occupied: float = 0.5, where: str = "3-D map") -> bytes:
    """The ``.bt`` file of ``vmap`` (see the module docstring)."""
    keys = vmap.index.astype(np.int64) + KEY_OFFSET
    if len(keys) and (keys.min() < 0 or keys.max() >= 2 * KEY_OFFSET):
        raise InputError(
            where, f"reaches beyond OctoMap's {KEY_OFFSET:,} voxels either side of the origin (a coarser resolution)"
        )
    data = b""
    size = 0
    if len(keys):
        codes = morton(keys)
        order = np.argsort(codes, kind="stable")
        state = np.where(vmap.occupancy[order] >= occupied, OCCUPIED, FREE)
        level, code, pattern = inner_nodes(codes[order], state)
        # depth first, children in order: by the code padded to the leaves' level, a node before its own
        padded = code << (np.uint64(3) * (DEPTH - level).astype(np.uint64))
        first = np.lexsort((level, padded))
        pattern = pattern[first]
        two = np.empty((len(pattern), 2), np.uint8)
        two[:, 0] = pattern & 0xFF
        two[:, 1] = pattern >> 8
        data = two.tobytes()
        bits = pattern[:, None] >> (2 * np.arange(8))[None, :] & 3
        size = 1 + int((bits != 0).sum())  # the root and every child of an inner node
    head = (
        f"{HEADER}\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n"
        f"id OcTree\nsize {size}\nres {float(vmap.resolution)!r}\ndata\n"
    )
    return head.encode("ascii") + data


def write_bt(vmap: VoxelMap, path: str, occupied: float = 0.5, *, overwrite: bool = False) -> None:
    """Write ``vmap`` as an OctoMap ``.bt`` (all or nothing; an existing file only with ``overwrite``)."""
    atomic.write_outputs({path: bt_bytes(vmap, occupied, where=path)}, overwrite=overwrite)

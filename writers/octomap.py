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
#: How many children a node's 16 child bits name (two bits a child, nonzero: a child).
_PATTERNS = np.arange(1 << 16, dtype=np.int64)
_CHILDREN = sum((((_PATTERNS >> (2 * c)) & 3) != 0).astype(np.uint8) for c in range(8))


#: Magic masks spreading a 16-bit key's bits three apart (bit b to bit 3 b): five shift-and-mask steps.
_SPREAD = (
    (32, 0x1F00000000FFFF),
    (16, 0x1F0000FF0000FF),
    (8, 0x100F00F00F00F00F),
    (4, 0x10C30C30C30C30C3),
    (2, 0x1249249249249249),
)


def morton(index: np.ndarray) -> np.ndarray:
    """uint64 codes of (m, 3) voxel indices (keys ``index + KEY_OFFSET``): level ``l``'s child digit
    ``x + 2 y + 4 z`` (the keys' bit ``16 - l``) in bits ``3 (16 - l)`` to ``3 (16 - l) + 2``, so
    that ``code >> 3`` is the parent.  One axis at a time: two uint64 arrays, not (m, 3) of them."""
    code = np.zeros(len(index), np.uint64)
    for axis in range(3):
        x = (index[:, axis].astype(np.int64) + KEY_OFFSET).astype(np.uint64)
        for shift, mask in _SPREAD:
            x |= x << np.uint64(shift)
            x &= np.uint64(mask)
        x <<= np.uint64(axis)
        code |= x
    return code


def inner_nodes(codes: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tree's inner nodes, bottom up from sorted unique leaf ``codes`` (their ``state``:
    FREE or OCCUPIED): ``(level, code, pattern)`` arrays, ``pattern`` each node's 16 child
    bits; eight leaves of one class are pruned into their parent (which is then a leaf)."""
    levels, nodes, patterns = [], [], []
    for level in range(DEPTH, 0, -1):
        parent = codes >> np.uint64(3)
        child = (codes & np.uint64(7)).astype(np.int32)
        first = np.flatnonzero(np.r_[True, parent[1:] != parent[:-1]])
        bits = state.astype(np.int32) << (2 * child)  # 16 bits a node: int32 holds them
        del child
        pattern = np.add.reduceat(bits, first) if len(first) else np.zeros(0, np.int32)
        del bits
        parent = parent[first]
        up = np.full(len(parent), INNER, np.int64)
        if level > 1:  # the root is never pruned: a tree has one
            up[pattern == ALL_FREE] = FREE
            up[pattern == ALL_OCCUPIED] = OCCUPIED
        inner = up == INNER
        levels.append(np.full(int(inner.sum()), level - 1, np.int8))
        nodes.append(parent[inner])
        patterns.append(pattern[inner].astype(np.uint16))
        codes, state = parent, up
    return np.concatenate(levels), np.concatenate(nodes), np.concatenate(patterns)


def bt_bytes(vmap: VoxelMap, occupied: float = 0.5, where: str = "3-D map") -> bytes:
    """The ``.bt`` file of ``vmap`` (see the module docstring)."""
    index = vmap.index
    if len(index) and (int(index.min()) < -KEY_OFFSET or int(index.max()) >= KEY_OFFSET):
        raise InputError(
            where, f"reaches beyond OctoMap's {KEY_OFFSET:,} voxels either side of the origin (a coarser resolution)"
        )
    data = b""
    size = 0
    if len(index):
        codes = morton(index)
        order = np.argsort(codes, kind="stable")
        state = np.where(vmap.occupancy[order] >= occupied, np.uint8(OCCUPIED), np.uint8(FREE))
        codes = codes[order]
        del order
        level, code, pattern = inner_nodes(codes, state)
        # depth first, children in order: by the code padded to the leaves' level (48 bits), then the
        # level (4 bits), so a node comes before its own children: one uint64 key
        code <<= np.uint64(3) * (DEPTH - level).astype(np.uint64)
        code <<= np.uint64(4)
        code |= level.astype(np.uint64)
        pattern = pattern[np.argsort(code)]
        del code, level
        data = pattern.astype("<u2").tobytes()  # the first byte children 0-3, the second 4-7
        size = 1 + int(_CHILDREN[pattern].sum(dtype=np.int64))  # the root and every child of an inner node
    head = (
        f"{HEADER}\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n"
        f"id OcTree\nsize {size}\nres {float(vmap.resolution)!r}\ndata\n"
    )
    return head.encode("ascii") + data


def write_bt(vmap: VoxelMap, path: str, occupied: float = 0.5, *, overwrite: bool = False) -> None:
    """Write ``vmap`` as an OctoMap ``.bt`` (all or nothing; an existing file only with ``overwrite``)."""
    atomic.write_outputs({path: bt_bytes(vmap, occupied, where=path)}, overwrite=overwrite)

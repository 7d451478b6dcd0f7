"""Whether certgrid's optional compiled kernels run, and the compiled reader of text logs' numbers.

The kernels (``certgrid.fusion._raykernel``, ``_voxelkernel``, ``certgrid.readers._textkernel``)
are optional at install (docs/install.md): built where a C compiler exists, absent where none did.
Each gives what its numpy path gives (the reference: the same maps, the same readings).  They all
stand aside when the environment variable ``CERTGRID_NUMPY`` is ``1``, or inside
:func:`numpy_only` (tests run both ways in one process).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

try:
    from . import _textkernel
except ImportError:  # no compiler at install: numbers read by numpy
    _textkernel = None

#: The environment variable that makes certgrid run its numpy path.
ENV = "CERTGRID_NUMPY"

_forced: bool | None = None  # numpy_only's setting; None: the environment decides


def enabled() -> bool:
    """Whether compiled kernels may run now (not turned off by ``CERTGRID_NUMPY`` or :func:`numpy_only`)."""
    if _forced is not None:
        return not _forced
    return os.environ.get(ENV, "") != "1"


@contextmanager
def numpy_only(on: bool = True) -> Iterator[None]:
    """Run the numpy path (``on``) or the compiled kernels where available (not ``on``) inside the block."""
    global _forced
    before, _forced = _forced, bool(on)
    try:
        yield
    finally:
        _forced = before


def decimals(tokens: list[str], a: int, b: int) -> np.ndarray | None:
    """``tokens[a:b]`` as float64 where the compiled reader takes every one (plain decimals of at
    most 15 significant digits and an exponent within +-22, which one IEEE operation reads to the
    float ``float()`` gives: Clinger's fast path), else None: the caller reads them its own way,
    and that decides (an error names the token)."""
    if _textkernel is None or not enabled():
        return None
    out = np.empty(b - a, np.float64)
    return out if _textkernel.decimals(tokens, a, b, out) else None


def columns(texts: list[str], fields: tuple[int, ...]) -> np.ndarray | None:
    """The whitespace-separated fields numbered ``fields`` of each line of ``texts``, as float64 rows
    ``(len(texts), len(fields))``, where the compiled reader takes every one of them (as
    :func:`decimals` takes a token, and the line has them all), else None: the caller reads the lines
    its own way, and that decides."""
    if _textkernel is None or not enabled():
        return None
    out = np.empty((len(texts), len(fields)), np.float64)
    return out if _textkernel.columns(texts, tuple(fields), out) else None

"""PNG pictures: white free, black occupied, grey in between, north up.

Observed cells are drawn as 255 (1 - occupancy); cells no reading touched
are mid-grey (128), the grey of occupancy 0.5.
"""
from __future__ import annotations

import io

import numpy as np
from PIL import Image

from certgrid.fusion.types import MapResult

UNOBSERVED_GREY = 128


def grey(occupancy: np.ndarray, observed: np.ndarray) -> np.ndarray:
    g = np.rint(255.0 * (1.0 - np.clip(occupancy.astype(np.float64), 0.0, 1.0))).astype(np.uint8)
    g[~observed] = UNOBSERVED_GREY
    return np.ascontiguousarray(g[::-1])  # north up: top row = largest y


def png_bytes(pixels: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(pixels, mode="L").save(buf, format="PNG")
    return buf.getvalue()


def render(result: MapResult) -> bytes:
    return png_bytes(grey(result.occupancy, result.observed))

"""Stereo triangulation and its error: [ChavezBendtsen] §3.3, eq 4-6 (after Matthies and Shafer).

A point seen by a stereo pair is triangulated as the midpoint of the shortest segment between the
two cameras' rays (eq 4-5); the image points are normally distributed with covariances V_l, V_r,
so the point's covariance is W = J diag(V_l, V_r) J^T (eq 6), J the Jacobian of the triangulated
point with respect to the image points.  Here J is taken by central differences of eq 4-5 in
float64.  The rig is rectified: both cameras look along +Z with parallel axes, the left one at
X = -b/2 and the right one at X = +b/2 of the rig frame (X right, Y down, Z forward), so R = I
and T = (b, 0, 0), and a point's coordinates are relative to the rig's centre.  For a point
straight ahead at depth Z, to first order, sigma_Z = Z^2 / (f b) sigma_d with the disparity's
sigma_d = sqrt(2) sigma_px, and sigma_X = Z / (sqrt(2) f) sigma_px (the mean of two image points).
"""

from __future__ import annotations

import numpy as np

F64 = np.float64

#: Defaults of a ``covariance = "stereo"`` points sensor.  The paper calibrates its cameras (Matlab
#: Camera Calibration Toolbox) but prints no values: a 12 cm baseline and a 500 px focal length
#: (a 640 px wide image over about 65 degrees) are a common small stereo head's, and SIFT
#: key points are located to about half a pixel.
DEFAULT_BASELINE = 0.12
DEFAULT_FOCAL_PX = 500.0
DEFAULT_PIXEL_SIGMA = 0.5
#: Points further off the optical axis than this (rad) are taken at this bearing: a forward
#: stereo pair sees nothing at 90 degrees, where its projection is undefined.
MAX_BEARING = float(np.radians(85.0))
#: The central-difference step (px) of the Jacobian: its truncation error is ~1e-7 px^2 of the
#: third derivative, its rounding error ~1e-13 m/px.
STEP_PX = 1e-3


def rays(pixels: np.ndarray, focal_px: float) -> np.ndarray:
    """Image points (n, 2) in pixels from the principal point as ray directions (n, 3), [x/f, y/f, 1]."""
    p = np.asarray(pixels, F64)
    return np.concatenate([p / F64(focal_px), np.ones(p.shape[:-1] + (1,), F64)], axis=-1)


def triangulate(m_l: np.ndarray, m_r: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The midpoint M (n, 3) in the left camera's frame of two rays (n, 3), [ChavezBendtsen] eq 4-5.

    Eq 5 solves a m_l - b R^T m_r + c (m_l x R^T m_r) = T for (a, b, c); eq 4 gives
    M = a m_l + c/2 (m_l x R^T m_r).  ``R``, ``T`` place the right camera: a ray of the
    right camera from T along R^T m_r.
    """
    m_l = np.asarray(m_l, F64)
    w = np.asarray(m_r, F64) @ np.asarray(R, F64)  # rows: R^T m_r
    n = np.cross(m_l, w)
    A = np.stack([m_l, -w, n], axis=-1)  # columns m_l, -R^T m_r, m_l x R^T m_r
    rhs = np.broadcast_to(np.asarray(T, F64), m_l.shape)[..., None]
    a, _b, c = np.moveaxis(np.linalg.solve(A, rhs)[..., 0], -1, 0)
    return a[..., None] * m_l + 0.5 * c[..., None] * n


def rig_point(image: np.ndarray, baseline: float, focal_px: float) -> np.ndarray:
    """The rig-centred point (n, 3) of image points (n, 4) ``x_l, y_l, x_r, y_r`` (px) of the
    rectified rig (see the module docstring), by eq 4-5."""
    image = np.asarray(image, F64)
    R, T = np.eye(3), np.array([baseline, 0.0, 0.0])
    M = triangulate(rays(image[..., :2], focal_px), rays(image[..., 2:], focal_px), R, T)
    return M - np.array([baseline / 2, 0.0, 0.0])


def project(points: np.ndarray, baseline: float, focal_px: float) -> np.ndarray:
    """Image points (n, 4) ``x_l, y_l, x_r, y_r`` (px) of rig-centred points (n, 3) with Z > 0."""
    P = np.asarray(points, F64)
    X, Y, Z = P[..., 0], P[..., 1], P[..., 2]
    f, h = F64(focal_px), F64(baseline / 2)
    return np.stack([f * (X + h) / Z, f * Y / Z, f * (X - h) / Z, f * Y / Z], axis=-1)


def point_covariance(points: np.ndarray, *, baseline: float, focal_px: float, pixel_sigma: float) -> np.ndarray:
    """W (n, 3, 3) of rig-centred points (n, 3): [ChavezBendtsen] eq 6, W = J diag(V_l, V_r) J^T.

    V_l = V_r = pixel_sigma^2 I (px^2); J (n, 3, 4) = dM / d(x_l, y_l, x_r, y_r) of eq 4-5 by central
    differences at the points' own image points.
    """
    image = project(points, baseline, focal_px)
    step = np.eye(4, dtype=F64).reshape((4,) + (1,) * (image.ndim - 1) + (4,)) * STEP_PX  # (4, ..., 4)
    M = rig_point(np.stack([image + step, image - step]), baseline, focal_px)  # (2, 4, ..., 3): all in one solve
    J = np.moveaxis((M[0] - M[1]) / (2 * STEP_PX), 0, -1)  # (..., 3, 4)
    return (J * F64(pixel_sigma) ** 2) @ np.swapaxes(J, -1, -2)


def plane_covariance(
    rng: np.ndarray, bearing: np.ndarray, heading: np.ndarray, *, baseline: float, focal_px: float, pixel_sigma: float
) -> np.ndarray:
    """The map-plane covariance (n, 2, 2) of points at ``rng`` (m) and ``bearing`` (rad, left of the
    optical axis) from a stereo rig whose axis points along ``heading`` (rad) in the map.

    The point is Z = r cos(bearing) ahead of the rig and r sin(bearing) to its left (X = -that), in
    the plane of the two cameras; W's (X, Z) block (eq 6) is turned from (right, forward) into the
    map's (x, y).  Bearings are clipped to :data:`MAX_BEARING`.
    """
    b = np.clip(np.asarray(bearing, F64), -MAX_BEARING, MAX_BEARING)
    r = np.asarray(rng, F64)
    P = np.stack([-r * np.sin(b), np.zeros_like(r), r * np.cos(b)], axis=-1)
    W = point_covariance(P, baseline=baseline, focal_px=focal_px, pixel_sigma=pixel_sigma)
    # (forward, left) = (Z, -X): C = [[W_ZZ, -W_ZX], [-W_XZ, W_XX]]
    C = np.stack([np.stack([W[..., 2, 2], -W[..., 2, 0]], -1), np.stack([-W[..., 0, 2], W[..., 0, 0]], -1)], -2)
    c, s = np.cos(heading), np.sin(heading)
    Rh = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    return Rh @ C @ np.swapaxes(Rh, -1, -2)

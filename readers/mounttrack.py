"""Moving mounts: a sensor whose tf chain below the robot's base frame changes over the log.

A nodding or spinning laser hangs below the base frame by a /tf link that moves (``base_link ->
laser_tilt`` whose pitch oscillates).  Its mount is then a :class:`MountTrack`: the chain's
transforms over time (float64 times, translations and unit quaternions ``(x, y, z, w)``),
sampled at the messages of its densest moving link (the chain's other moving links
interpolated there, constant and static links composed as they are), and read at each
reading's measured time by :meth:`MountTrack.at`: linear in translation, spherical linear
(slerp) in rotation, never extrapolated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "moving_track",
    "MOUNT_FIELDS",
    "MountTrack",
    "quat_mul",
    "quat_matrices",
    "quat_yaw",
    "slerp",
    "moving_mount",
    "MOUNT_SPAN",
]

#: What readings of a moving-mount sensor outside its mount track's span are counted as.
MOUNT_SPAN = "outside moving mount span"


#: A sensor's mount fields: a config that sets any of them fixes the mount (no track is used).
MOUNT_FIELDS = ("x", "y", "yaw", "z", "roll", "pitch")
#: What the sources of a moving mount's fields say (:func:`~certgrid.readers.rossensors.moving_label`).
MOVING = ", moving ("


def moving_track(log, sensor):
    """The :class:`MountTrack` placing ``sensor`` of ``log`` (``Log.moving_mounts``), or None: none
    where the config gave any of its mount fields (a fixed mount the user chose wins)."""
    track = (getattr(log, "moving_mounts", None) or {}).get(sensor.name)
    if track is None or not all(MOVING in sensor.source.get(k, MOVING) for k in MOUNT_FIELDS):
        return None
    return track


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a b`` of float64 quaternions ``(x, y, z, w)`` (n, 4): ``b`` then ``a``."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def quat_matrices(q: np.ndarray) -> np.ndarray:
    """float64 rotations (n, 3, 3) of unit quaternions ``(x, y, z, w)`` (n, 4)."""
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def quat_yaw(yaw: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) of rotations about z by ``yaw`` (rad)."""
    h = np.asarray(yaw, np.float64) / 2
    zero = np.zeros(len(h))
    return np.stack([zero, zero, np.sin(h), np.cos(h)], axis=1)


def _unit(q: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(n > 0, q / np.where(n > 0, n, 1.0), np.array([0.0, 0.0, 0.0, 1.0]))


def slerp(q0: np.ndarray, q1: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions (n, 4) at fractions
    ``f`` (n,): ``q0 sin((1-f) a) / sin a + q1 sin(f a) / sin a``, ``cos a = |q0 . q1|`` (the
    shorter arc: ``q1`` negated where the dot is negative); nearly equal ones linearly."""
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    a = np.arccos(dot)
    s = np.sin(a)
    near = s < 1e-9
    safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1.0 - f, np.sin((1.0 - f) * a) / safe)
    w1 = np.where(near, f, np.sin(f * a) / safe)
    return _unit(w0[:, None] * q0 + w1[:, None] * q1)


@dataclass(frozen=True)
class MountTrack:
    """A sensor's (or a link's) transforms over time, in its parent (base) frame.

    ``time`` (n,) sorted, ``xyz`` (n, 3) translations, ``quat`` (n, 4) unit quaternions
    ``(x, y, z, w)``, all float64; ``moving`` names the chain's links that change
    (``"base_link -> laser"``), ``base`` the frame it hangs below.
    """

    time: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    moving: tuple = ()
    base: str = ""

    def __len__(self) -> int:
        return len(self.time)

    @property
    def span(self) -> tuple[float, float]:
        """First and last time."""
        return float(self.time[0]), float(self.time[-1])

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Translations (m, 3), unit quaternions (m, 4) at times ``t`` (linear, slerp) and which
        times lie within the span (the others get the nearest end's, to be dropped)."""
        t = np.asarray(t, np.float64)
        n = len(self.time)
        inside = (t >= self.time[0]) & (t <= self.time[-1]) if n else np.zeros(len(t), bool)
        if n < 2:
            k = np.zeros(len(t), np.int64)
            return self.xyz[k] if n else np.zeros((len(t), 3)), self.quat[k] if n else quat_yaw(t * 0), inside
        i = np.clip(np.searchsorted(self.time, t, side="right") - 1, 0, n - 2)
        dt = self.time[i + 1] - self.time[i]
        f = np.clip(np.where(dt > 0, (t - self.time[i]) / np.where(dt > 0, dt, 1.0), 0.0), 0.0, 1.0)
        xyz = self.xyz[i] + f[:, None] * (self.xyz[i + 1] - self.xyz[i])
        return xyz, slerp(self.quat[i], self.quat[i + 1], f), inside

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The mount at times ``t``: translations (m, 3), rotations (m, 3, 3), which lie inside."""
        xyz, q, inside = self.sample(t)
        return xyz, quat_matrices(q), inside


def _link_at(link, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A chain link (a :class:`MountTrack`, or a constant ``(parent, x, y, yaw, z, qx, qy, qz, qw)``)
    at ``times``: translations, quaternions, inside."""
    n = len(times)
    if isinstance(link, MountTrack):
        return link.sample(times)
    xyz = np.tile(np.array([link[1], link[2], link[4]], np.float64), (n, 1))
    q = _unit(np.tile(np.array(link[5:9], np.float64), (n, 1)))
    return xyz, q, np.ones(n, bool)


def moving_mount(fixed: dict, moving: dict, frame: str, bases: tuple[str, ...]) -> MountTrack | None:
    """The mount track of ``frame`` below one of ``bases`` where its chain has a moving link.

    Parameters
    ----------
    fixed : dict
        ``{child: (parent, x, y, yaw, z, qx, qy, qz, qw)}``: /tf_static links and /tf links that
        never change.
    moving : dict
        ``{child: (parent, MountTrack)}``: /tf links that change over the log.
    frame : str
        The sensor's frame.
    bases : tuple of str
        The base frames the chain may end at.

    Returns
    -------
    MountTrack or None
        ``T(t) = L1(t) L2(t) ... Lk(t)`` from the base down (translation ``t + R p``, rotation
        ``R q``), at the times of the densest moving link, kept where every moving link is
        inside its span; None if the chain reaches no base or moves nowhere.
    """
    chain, f, seen = [], frame, {frame}
    while f in moving or f in fixed:
        parent, link = moving[f] if f in moving else (fixed[f][0], fixed[f])
        chain.append((parent, f, link))
        if parent in bases:
            break
        if parent in seen:
            return None
        seen.add(parent)
        f = parent
    else:
        return None
    tracks = [(p, c, k) for p, c, k in chain if isinstance(k, MountTrack)]
    if not tracks:
        return None
    times = max((k for _p, _c, k in tracks), key=len).time
    keep = np.ones(len(times), bool)
    t, q = np.zeros((len(times), 3)), quat_yaw(np.zeros(len(times)))
    for _p, _c, link in reversed(chain):  # from the base down
        xyz, lq, inside = _link_at(link, times)
        keep &= inside
        t = t + np.einsum("nij,nj->ni", quat_matrices(q), xyz)
        q = _unit(quat_mul(q, lq))
    names = tuple(f"{p} -> {c}" for p, c, _k in reversed(tracks))
    return MountTrack(times[keep].copy(), t[keep], q[keep], names, chain[-1][0])

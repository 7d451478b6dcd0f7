"""TBF: triangulation-based fusion ([Ivanjko09] §3.6, eq 34-39).

Wijk and Christensen's triangulation-based fusion as [Ivanjko09]
[Ivanjko09] §3.6) describes it.  A single sonar reading
only says that an obstacle lies somewhere on the arc of its range across
the lobe; two readings from different poses that hit the same target have
arcs that cross at the target.  So the readings of the last ``window`` scans
are kept, and each reading of the newest scan searches them ("the window is
swept backwards") for triangulation partners:

1. **Partners**: a past reading b is a partner of a new reading a when their
   arcs (circles of radius r around each sensor) intersect at a point
   inside both lobes (angle from each sensor's axis at most its
   half-angle).  Candidates are found by the distance between the arcs'
   midpoints (each arc lies within its chord 2 r sin(beta/2) of its
   midpoint), through a spatial hash of the midpoints, so the search costs
   little more than the partners found.
2. **Triangulation point**: of a's partners, the best-conditioned one (the
   arcs crossing at the largest angle) gives the first estimate T0.  Every
   reading of the window whose arc passes through T0 within three standard
   deviations (its range error and T0's covariance along it) and whose lobe
   holds T0 supports the point; n_t is the number of supporting readings
   (triangulations with a), and T is refined by Gauss-Newton least squares
   on the ranges of a and its supporters.
3. **Covariance** P_T: each reading contributes its range model
   r ~ N(r, 0.01 r + 0.01 m) along its beam (eq 34) and its bearing model
   theta ~ U(-beta, beta), variance beta^2 / 3, across it (eq 35: beta =
   12.5 degrees for the Polaroid; certgrid uses each sensor's half-angle),
   P_T = (sum_k u_k u_k^T / s_k^2 + v_k v_k^T / (r_k^2 beta_k^2 / 3))^-1 at T
   (u_k the unit vector from sensor k to T, v_k its normal).
4. **Map** (eq 36-39): g starts at 0, every cell unoccupied (eq 36).  A point
   with sqrt(spectral radius of P_T) < ``max_sigma`` (0.1 m) updates the
   cells of its 3-sigma ellipse E, g := max(g, A |n_t| f) with
   f = exp(-d^T P_T^-1 d / 2) / (2 pi det P_T) (eq 38-39, d the cell centre
   minus T), and halves the cells of the line L from T to the sensor of its
   last supporting reading (a, the newest) that are outside E (eq 38).
5. **Outliers**: a reading that was nobody's partner and had none by the
   time it left the window is an outlier; outliers are counted
   (``info["tbf"]["outliers"]``) and otherwise discarded.

The updates are applied in time order (points in the order of their newest
reading): ``max`` and halving do not commute, so the map is
order-dependent.  Each update is x -> max(c x, m) (E: c = 1, m = A n_t f;
L: c = 1/2, m = 0), and two such maps compose into one,
max(c2 max(c1 x, m1), m2) = max(c1 c2 x, max(c2 m1, m2)), so a chunk's
updates are sorted by cell (time order kept) and folded
(:mod:`certgrid.fusion.folds`) — exactly the sequential result, in bulk.

Choices the paper leaves open, and certgrid's:

- **Scan**: [Ivanjko09] calls a window column "a complete scan of readings from
  all sonars".  A scan is a run of time stamps in which no sensor fires
  twice: it ends when a sensor that already fired in it fires again, so a
  ring that fires all at once, a ring that fires one sonar at a time and a
  laser scan (all beams at one time stamp) each make one scan per cycle.
  Readings of one scan are not partners of each other.
- **Window** = 25 scans (``window``; the seed: "25 sonar range readings
  samples").
- **eq 34's second argument** is read as the standard deviation:
  s = ``range_sigma_rel`` r + ``range_sigma_abs`` (0.01, 0.01 m).
- **Support gate**: three standard deviations, as the ellipse E.
- **A** = pi 1e-4 m^4 (``A``): a point with n_t = 1 at the covariance
  limit (P_T = (0.1 m)^2 I) peaks at g = 0.5, so every mapped point peaks
  at g >= 0.5 n_t.  A fixed A cannot keep g in [0, 1] (f grows without
  bound as P_T shrinks), so ``occupancy`` = min(1, g) and the
  ``certainty`` layer is g itself.  The paper's eq 39 has det(P_T) where a
  normal density has its square root; certgrid follows the print.
- **Observed**: the cells some mapped point's E or L touched; the rest
  stay unknown (g = 0 there is the paper's "assumed unoccupied", not an
  observation).
- **Laser and point beams** are narrow lobes: ``ray_half_angle_deg`` 0.5
  degree (half the 1 degree spacing of the Intel lab's SICK scans) for
  eq 35 and the lobe test.  No-return readings (``no_return = "clear"``)
  hold no target: they are not triangulated and not outliers (counted as
  ``no_return``).

NPZ: the ``certainty`` layer (g) and the table of every triangulation point
found (mapped or not): ``points_xy`` (n, 2) float64 metres, ``points_n``
(n,) int32 n_t, ``points_cov`` (n, 2, 2) float64 P_T in m^2,
``points_mapped`` (n,) bool (passed the 0.1 m gate), ``points_time`` (n,)
float64 the time of the newest reading.

Memory ([Ivanjko09]: OG + TP + PS): g (float32) and the observed mask per cell,
5 bytes; the points (TP) and the window of past readings (PS) are reported
in ``info["tbf"]`` (``points_bytes``, ``window_bytes``).
"""

from __future__ import annotations

import math

import numpy as np

from certgrid.readers.base import CONE_KINDS, Sensor

from .calculus import Calculus
from .folds import fold_runs, stable_order
from .geometry import Frame, ray_cells
from .types import Beams, MapResult, Param

F32 = np.float32
#: Three standard deviations: the ellipse E and the support gate (chi^2 of 2 dof is not used: the paper says 3 sigma).
GATE = 3.0
#: Two readings whose sensors are closer than this have no usable baseline.
MIN_BASELINE = 1e-3
#: Candidate pairs handled at once, and new readings triangulated against the window at once.
PAIR_BLOCK = 1 << 20
BATCH_READINGS = 16384

PARAMS = (
    Param(
        "window",
        25.0,
        "[Ivanjko09] §3.6",
        "scans kept in the sliding window (a whole number)",
        low=1,
        high=10000,
        whole=True,
    ),
    Param(
        "range_sigma_rel", 0.01, "[Ivanjko09] eq 34", "range standard deviation per metre of range", low=0.0, high=1.0
    ),
    Param(
        "range_sigma_abs", 0.01, "[Ivanjko09] eq 34", "range standard deviation at zero range (m)", low=1e-6, high=1.0
    ),
    Param(
        "max_sigma",
        0.1,
        "[Ivanjko09] §3.6 (sqrt(rho(P_T)) < 0.1 m)",
        "largest sqrt of P_T's spectral radius (m) of a point that updates the map",
        low=1e-4,
        high=10.0,
    ),
    Param("A", math.pi * 1e-4, "[Ivanjko09] eq 38 (A); certgrid's choice", "scale of eq 38 (m^4): A n_t f", low=0.0),
    Param(
        "ray_half_angle_deg",
        0.5,
        "certgrid: laser/points beams as narrow lobes",
        "laser/points: lobe half-angle for eq 35 and the lobe test",
        low=1e-3,
        high=45.0,
    ),
)


def compose_max_scale(first, second):
    """x -> max(c x, m) twice is one: max(c1 c2 x, max(c2 m1, m2)) (c >= 0)."""
    (c1, m1), (c2, m2) = first, second
    return c1 * c2, np.maximum(c2 * m1, m2)


def scan_numbers(time: np.ndarray, sensor: np.ndarray) -> np.ndarray:
    """Scan of each reading (0, 1, ...): a new scan starts at a time stamp where
    a sensor fires that already fired at an earlier time stamp of the scan."""
    n = len(time)
    if not n:
        return np.zeros(0, np.int64)
    new_t = np.ones(n, bool)
    new_t[1:] = time[1:] != time[:-1]
    starts = np.flatnonzero(new_t)
    group = np.cumsum(new_t) - 1
    order = np.lexsort((sensor, group))
    g_sorted, s_sorted = group[order], sensor[order]
    keep = np.ones(n, bool)
    keep[1:] = (g_sorted[1:] != g_sorted[:-1]) | (s_sorted[1:] != s_sorted[:-1])
    members: list[list[int]] = [[] for _ in range(len(starts))]
    for g, s in zip(g_sorted[keep].tolist(), s_sorted[keep].tolist()):
        members[g].append(s)
    scan = np.empty(len(starts), np.int64)
    current: set[int] = set()
    k = 0
    for g, ss in enumerate(members):
        if current.intersection(ss):
            k += 1
            current = set(ss)
        else:
            current.update(ss)
        scan[g] = k
    return scan[group]


def _inverse(a, b, c):
    """Inverse of symmetric 2 x 2 matrices [[a, b], [b, c]] and their determinants."""
    det = a * c - b * b
    return c / det, -b / det, a / det, det


def spectral_radius(a, b, c):
    """Largest eigenvalue of symmetric 2 x 2 matrices [[a, b], [b, c]]."""
    return 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)


class Readings:
    """Readings with a target (an echo), as parallel arrays, in scan order."""

    FIELDS = ("x", "y", "ux", "uy", "r", "beta", "sig", "scan", "time", "partner")

    def __init__(self, **arrays):
        for f in self.FIELDS:
            setattr(self, f, arrays[f])

    @classmethod
    def empty(cls) -> Readings:
        z = np.zeros(0)
        return cls(
            x=z, y=z, ux=z, uy=z, r=z, beta=z, sig=z, scan=np.zeros(0, np.int64), time=z, partner=np.zeros(0, bool)
        )

    def __len__(self) -> int:
        return len(self.x)

    def take(self, keep) -> Readings:
        return Readings(**{f: getattr(self, f)[keep] for f in self.FIELDS})

    @staticmethod
    def join(a: Readings, b: Readings) -> Readings:
        return Readings(**{f: np.concatenate([getattr(a, f), getattr(b, f)]) for f in Readings.FIELDS})

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in self.FIELDS)


class TBF(Calculus):
    """Triangulation-based fusion; see the module docstring."""

    name = "tbf"
    summary = "triangulation-based fusion: arcs of readings from different poses crossed into points"
    references = "[Ivanjko09] §3.6 eq 34-39 (Wijk and Christensen's TBF)"
    layers_doc = {
        "certainty": "float32 g >= 0 (eq 36-38; start 0); occupancy = min(1, g).  The NPZ also holds the "
        "triangulation points: points_xy (n, 2) m, points_n (n,) n_t, points_cov (n, 2, 2) "
        "P_T m^2, points_mapped (n,) bool, points_time (n,) s",
    }
    #: The table of triangulation points (NPZ arrays that are not grid layers).
    tables_doc = {
        "points_xy": "float64 (n, 2) position of each triangulation point T, metres",
        "points_n": "int32 (n,) n_t, the triangulations (supporting readings) of the point",
        "points_cov": "float64 (n, 2, 2) covariance P_T, m^2 (eq 34-35)",
        "points_mapped": "bool (n,) sqrt(spectral radius of P_T) < max_sigma: the point updated the map",
        "points_time": "float64 (n,) time of the point's newest reading, s",
    }
    models = ()
    params = PARAMS
    presets = {}
    order_dependent = True
    no_combining = (
        "[Ivanjko09] gives no rule; eq 38's max and halving depend on the order of the "
        "triangulation points, which finished maps no longer hold"
    )

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        size = frame.grid.width * frame.grid.height
        self.certainty = np.zeros(size, F32)  # g, eq 36
        self.touched = np.zeros(size, bool)
        p0 = params_by_sensor[0] if params_by_sensor else {p.name: p.default for p in PARAMS}
        self.settings = {
            "window": int(p0["window"]),
            "max_sigma": float(p0["max_sigma"]),
            "A": float(p0["A"]),
        }  # whole (its Param)
        cone = [s.kind in CONE_KINDS for s in sensors]
        self.sensor_consts = {
            "beta": np.array(
                [
                    s.half_angle if c and s.half_angle else math.radians(p["ray_half_angle_deg"])
                    for s, p, c in zip(sensors, params_by_sensor, cone)
                ],
                np.float64,
            ),
            "sig_rel": np.array([p["range_sigma_rel"] for p in params_by_sensor], np.float64),
            "sig_abs": np.array([p["range_sigma_abs"] for p in params_by_sensor], np.float64),
        }
        self.state = {"window": Readings.empty(), "pending": None, "scans": 0}
        self.points: list[dict[str, np.ndarray]] = []
        self.counts = {"readings": 0, "no_return": 0, "outliers": 0, "partnered": 0, "points": 0, "mapped": 0}

    @staticmethod
    def margin(sensor: Sensor, params: dict) -> float:
        return 0.0

    # -- readings into scans ---------------------------------------------------------
    def integrate(self, beams: Beams) -> None:
        """Complete scans are triangulated; the last scan of a chunk waits for the next chunk."""
        beams = Beams.joined([self.state["pending"], beams])
        if not len(beams):
            return
        scan = scan_numbers(beams.time, beams.sensor)
        done = scan < scan[-1]
        self.state["pending"] = beams.take(~done)
        if done.any():
            self._scans(beams.take(done), scan[done])

    def flush(self) -> None:
        pending = self.state["pending"]
        if pending is not None and len(pending):
            self.state["pending"] = None
            self._scans(pending, np.zeros(len(pending), np.int64))

    def _scans(self, beams: Beams, scan: np.ndarray) -> None:
        self.counts["readings"] += len(beams)
        echo = beams.occupied
        self.counts["no_return"] += int((~echo).sum())
        scan = scan + self.state["scans"]
        self.state["scans"] = int(scan[-1]) + 1
        e = beams.take(echo)
        scan = scan[echo]
        k = self.sensor_consts
        r = e.range.astype(np.float64)
        new = Readings(
            x=e.x,
            y=e.y,
            ux=np.cos(e.yaw),
            uy=np.sin(e.yaw),
            r=r,
            beta=k["beta"][e.sensor],
            sig=k["sig_rel"][e.sensor] * r + k["sig_abs"][e.sensor],
            scan=scan,
            time=e.time,
            partner=np.zeros(len(e), bool),
        )
        # new readings in batches of whole scans, each searched against the window before it
        cut = np.flatnonzero(np.diff(new.scan)) + 1
        bounds = np.r_[0, cut, len(new)]
        keep_scans = self.settings["window"] - 1  # with the next scan, the window's W columns
        lo = 0
        while lo < len(new):
            hi = int(bounds[np.searchsorted(bounds, lo + BATCH_READINGS, "right") - 1])
            hi = max(hi, int(bounds[np.searchsorted(bounds, lo, "right")]))  # at least one scan
            comb = Readings.join(self.state["window"], new.take(slice(lo, hi)))
            self._triangulate(comb, len(comb) - (hi - lo))
            stay = comb.scan > int(comb.scan[-1]) - keep_scans
            leaving = comb.take(~stay)
            self.counts["outliers"] += int((~leaving.partner).sum())
            self.counts["partnered"] += int(leaving.partner.sum())
            self.state["window"] = comb.take(stay)
            lo = hi

    # -- the window search -------------------------------------------------------------
    def _candidates(self, comb: Readings, first_new: int):
        """Blocks of (a, b) index pairs: a new, b of the ``window - 1`` scans before a's, arcs close enough.

        Each arc lies within its chord 2 r sin(beta / 2) of its midpoint, so
        two arcs can meet (or a supporter's arc pass within 3 sigma of a
        point on the other) only if their midpoints are within the sum of
        chords and 3 sigmas.  Midpoints are hashed into square bins at least
        that size, so only the 3 x 3 bins around a's and the scans of a's
        window are searched (binary search on (bin, scan) keys).
        """
        past = self.settings["window"] - 1
        if past < 1:
            return
        mx, my = comb.x + comb.r * comb.ux, comb.y + comb.r * comb.uy
        reach = 2.0 * comb.r * np.sin(0.5 * comb.beta) + GATE * comb.sig
        h = max(2.0 * float(reach.max()), self.frame.grid.resolution)
        bx = np.floor((mx - mx.min()) / h).astype(np.int64) + 1
        by = np.floor((my - my.min()) / h).astype(np.int64) + 1
        ny = int(by.max()) + 2
        s0 = comb.scan - comb.scan.min()
        scans = int(s0.max()) + 1
        key = (bx * ny + by) * scans + s0
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
        a_idx = np.arange(first_new, len(comb))
        lo_s = (np.maximum(s0[a_idx] - past, 0))[None, :]
        bins = (
            (bx[a_idx][None, :] + np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1])[:, None]) * ny
            + by[a_idx][None, :]
            + np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1])[:, None]
        )
        lo = np.searchsorted(sorted_key, (bins * scans + lo_s).ravel(), "left")
        hi = np.searchsorted(sorted_key, (bins * scans + s0[a_idx][None, :]).ravel(), "left")
        a_all = np.broadcast_to(a_idx[None, :], bins.shape).ravel()
        count = hi - lo
        keep = count > 0
        a_all, lo, count = a_all[keep], lo[keep], count[keep]
        if not len(count):
            return
        ends = np.cumsum(count)
        cuts = np.searchsorted(ends, np.arange(PAIR_BLOCK, int(ends[-1]), PAIR_BLOCK), "right")
        # the window's midpoints in (bin, scan) order: each a's candidates are runs of consecutive entries
        sx, sy, sr = (v[order].astype(F32) for v in (mx, my, reach))
        ax, ay, ar = (v[a_all].astype(F32) for v in (mx, my, reach))
        for u, v in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(count)].tolist()):
            c = count[u:v]
            if not len(c):
                continue
            start = np.cumsum(c) - c
            pos = np.arange(int(c.sum())) + np.repeat(lo[u:v] - start, c)  # index into the sorted window
            dx = sx[pos] - np.repeat(ax[u:v], c)
            dy = sy[pos] - np.repeat(ay[u:v], c)
            r2 = sr[pos] + np.repeat(ar[u:v], c)
            close = np.flatnonzero(dx * dx + dy * dy <= r2 * r2)
            owner = np.searchsorted(np.cumsum(c), close, "right")
            yield a_all[u:v][owner], order[pos[close]]

    @staticmethod
    def _intersections(comb: Readings, a: np.ndarray, b: np.ndarray):
        """Arc intersection of each pair inside both lobes: (valid, Tx, Ty, conditioning)."""
        valid = np.zeros(len(a), bool)
        tx, ty, cond = np.zeros(len(a)), np.zeros(len(a)), np.full(len(a), -1.0)
        dx, dy = comb.x[b] - comb.x[a], comb.y[b] - comb.y[a]
        d = np.hypot(dx, dy)
        ra, rb = comb.r[a], comb.r[b]
        meet = np.flatnonzero((d > MIN_BASELINE) & (d <= ra + rb) & (d >= np.abs(ra - rb)))  # circles cross
        a, b, dx, dy, d, ra, rb = a[meet], b[meet], dx[meet], dy[meet], d[meet], ra[meet], rb[meet]
        ex, ey = dx / d, dy / d
        along = (ra * ra - rb * rb + d * d) / (2 * d)
        h = np.sqrt(np.maximum(ra * ra - along * along, 0.0))
        qx, qy = comb.x[a] + along * ex, comb.y[a] + along * ey
        px_, py_ = np.zeros(len(a)), np.zeros(len(a))
        margin = np.full(len(a), -np.inf)
        for sign in (1.0, -1.0):  # the two crossings; keep the one deepest inside both lobes
            px, py = qx - sign * h * ey, qy + sign * h * ex
            ca = ((px - comb.x[a]) * comb.ux[a] + (py - comb.y[a]) * comb.uy[a]) / ra - np.cos(comb.beta[a])
            cb = ((px - comb.x[b]) * comb.ux[b] + (py - comb.y[b]) * comb.uy[b]) / rb - np.cos(comb.beta[b])
            m = np.minimum(ca, cb)
            take = m > np.maximum(margin, -1e-12)
            px_, py_ = np.where(take, px, px_), np.where(take, py, py_)
            margin = np.where(take, m, margin)
        inside = margin >= -1e-12
        va_x, va_y = (px_ - comb.x[a]) / ra, (py_ - comb.y[a]) / ra
        vb_x, vb_y = (px_ - comb.x[b]) / rb, (py_ - comb.y[b]) / rb
        k = meet[inside]
        valid[k] = True
        tx[k], ty[k] = px_[inside], py_[inside]
        cond[k] = np.abs(va_x * vb_y - va_y * vb_x)[inside]  # sin of the crossing angle
        return valid, tx, ty, cond

    @staticmethod
    def _information(comb: Readings, k: np.ndarray, tx: np.ndarray, ty: np.ndarray):
        """Each reading's information about a point at (tx, ty) (eq 34-35), and its range residual."""
        dx, dy = tx - comb.x[k], ty - comb.y[k]
        dist = np.maximum(np.hypot(dx, dy), 1e-9)
        ux, uy = dx / dist, dy / dist
        wr = 1.0 / comb.sig[k] ** 2
        wt = 3.0 / (comb.r[k] * comb.beta[k]) ** 2
        return (
            wr * ux * ux + wt * uy * uy,
            (wr - wt) * ux * uy,
            wr * uy * uy + wt * ux * ux,
            wr,
            ux,
            uy,
            comb.r[k] - dist,
        )

    def _triangulate(self, comb: Readings, first_new: int) -> None:
        # 1. partners: every candidate pair with a valid arc intersection
        pa, pb, px, py, pc = [], [], [], [], []
        cand_a, cand_b = [], []
        for a, b in self._candidates(comb, first_new):
            valid, tx, ty, cond = self._intersections(comb, a, b)
            cand_a.append(a)
            cand_b.append(b)
            pa.append(a[valid]), pb.append(b[valid]), px.append(tx[valid]), py.append(ty[valid])
            pc.append(cond[valid])
        if not pa:
            return
        pa, pb, px, py, pc = (np.concatenate(x) for x in (pa, pb, px, py, pc))
        cand_a, cand_b = np.concatenate(cand_a), np.concatenate(cand_b)
        comb.partner[pa] = True
        comb.partner[pb] = True
        if not len(pa):
            return
        # 2. the first estimate T0: the best-conditioned partner of each new reading
        order = np.lexsort((-pc, pa))
        first = np.ones(len(order), bool)
        first[1:] = pa[order][1:] != pa[order][:-1]
        seed = order[first]
        owner = pa[seed]  # new readings that have a point
        slot = np.full(len(comb), -1, np.int64)
        slot[owner] = np.arange(len(owner))
        t0x, t0y = px[seed], py[seed]
        ia, ib = owner, pb[seed]
        A1 = self._information(comb, ia, t0x, t0y)
        B1 = self._information(comb, ib, t0x, t0y)
        p_a, p_b, p_c, _ = _inverse(A1[0] + B1[0], A1[1] + B1[1], A1[2] + B1[2])  # P0
        # support: window readings whose arc passes through T0 (3 sigma) with T0 in their lobe
        has = slot[cand_a] >= 0
        sa, sb = cand_a[has], cand_b[has]
        j = slot[sa]
        dx, dy = t0x[j] - comb.x[sb], t0y[j] - comb.y[sb]
        dist = np.maximum(np.hypot(dx, dy), 1e-9)
        ux, uy = dx / dist, dy / dist
        var = comb.sig[sb] ** 2 + ux * ux * p_a[j] + 2 * ux * uy * p_b[j] + uy * uy * p_c[j]
        res = comb.r[sb] - dist
        in_lobe = dx * comb.ux[sb] + dy * comb.uy[sb] >= dist * np.cos(comb.beta[sb])
        support = (res * res <= GATE * GATE * var) & in_lobe
        sj, sb = j[support], sb[support]
        comb.partner[sb] = True
        n_t = np.bincount(sj, minlength=len(owner))
        # 3. refine T on the ranges of a and its supporters (Gauss-Newton), P_T at T
        members_j = np.concatenate([np.arange(len(owner)), sj])
        members_k = np.concatenate([owner, sb])
        tx, ty = t0x.copy(), t0y.copy()
        for it in range(3):
            a_, b_, c_, wr, ux, uy, res = self._information(comb, members_k, tx[members_j], ty[members_j])
            H = [np.bincount(members_j, v, len(owner)) for v in (a_, b_, c_)]
            if it == 2:
                break
            gx = np.bincount(members_j, wr * ux * res, len(owner))
            gy = np.bincount(members_j, wr * uy * res, len(owner))
            ia_, ib_, ic_, _ = _inverse(*H)
            # res = r - |T - S| falls by s when T moves s along u: the step is H^-1 sum(w u res)
            tx = tx + ia_ * gx + ib_ * gy
            ty = ty + ib_ * gx + ic_ * gy
        cxx, cxy, cyy, det = _inverse(*H)
        mapped = np.sqrt(spectral_radius(cxx, cxy, cyy)) < self.settings["max_sigma"]
        mapped &= np.isfinite(det) & (det > 0)
        self.points.append(
            {
                "x": tx,
                "y": ty,
                "n": n_t.astype(np.int32),
                "cxx": cxx,
                "cxy": cxy,
                "cyy": cyy,
                "mapped": mapped,
                "time": comb.time[owner],
            }
        )
        self.counts["points"] += len(owner)
        self.counts["mapped"] += int(mapped.sum())
        if mapped.any():
            m = np.flatnonzero(mapped)  # in the order of their newest reading: time order
            self._update(tx[m], ty[m], n_t[m], cxx[m], cxy[m], cyy[m], comb.x[owner[m]], comb.y[owner[m]])

    # -- eq 38-39 -------------------------------------------------------------------
    def _update(self, tx, ty, n_t, cxx, cxy, cyy, sx, sy) -> None:
        """g := max(g, A |n_t| f) on each point's 3-sigma ellipse E, g := g / 2 on L outside E, in order."""
        g = self.frame.grid
        res = g.resolution
        K = int(math.ceil(GATE * self.settings["max_sigma"] / res)) + 1
        di, dj = (a.ravel() for a in np.meshgrid(np.arange(-K, K + 1), np.arange(-K, K + 1), indexing="ij"))
        iinv_a, iinv_b, iinv_c, _ = _inverse(cxx, cxy, cyy)
        det = cxx * cyy - cxy * cxy
        peak = self.settings["A"] * np.abs(n_t) / (2 * math.pi * det)  # eq 39 as printed: det, not its root
        cells, maps_c, maps_m, seq = [], [], [], []
        block = max(1, (1 << 20) // len(di))
        for a in range(0, len(tx), block):
            sl = slice(a, a + block)
            n = len(tx[sl])
            ci = np.floor((ty[sl] - g.origin_y) / res).astype(np.int64)
            cj = np.floor((tx[sl] - g.origin_x) / res).astype(np.int64)
            row = ci[:, None] + di[None, :]
            col = cj[:, None] + dj[None, :]
            ex = g.origin_x + (col + 0.5) * res - tx[sl][:, None]
            ey = g.origin_y + (row + 0.5) * res - ty[sl][:, None]
            m2 = ex * ex * iinv_a[sl][:, None] + 2 * ex * ey * iinv_b[sl][:, None] + ey * ey * iinv_c[sl][:, None]
            inside = (m2 <= GATE * GATE) & (row >= 0) & (row < g.height) & (col >= 0) & (col < g.width)
            point = np.broadcast_to(np.arange(a, a + n)[:, None], inside.shape)[inside]
            cells.append((row * g.width + col)[inside])
            maps_c.append(np.ones(len(point)))
            maps_m.append((peak[sl][:, None] * np.exp(-0.5 * m2))[inside])
            seq.append(point)
        # L: the line from T to the sensor of the newest supporting reading, outside E
        ray, cell, _ = ray_cells(g, tx, ty, sx, sy)
        lx = g.origin_x + (cell % g.width + 0.5) * res - tx[ray]
        ly = g.origin_y + (cell // g.width + 0.5) * res - ty[ray]
        m2 = lx * lx * iinv_a[ray] + 2 * lx * ly * iinv_b[ray] + ly * ly * iinv_c[ray]
        out = m2 > GATE * GATE
        cells.append(cell[out])
        maps_c.append(np.full(int(out.sum()), 0.5))
        maps_m.append(np.zeros(int(out.sum())))
        seq.append(ray[out])
        cell, c, mm, point = (np.concatenate(x) for x in (cells, maps_c, maps_m, seq))
        # time order: by point, then folded per cell
        order = np.argsort(point, kind="stable")
        cell, c, mm = cell[order], c[order], mm[order]
        by_cell = stable_order(cell)
        cells_u, c_u, m_u = fold_runs(cell[by_cell], (c[by_cell], mm[by_cell]), compose_max_scale)
        self.certainty[cells_u] = np.maximum(c_u * self.certainty[cells_u], m_u).astype(F32)
        self.touched[cells_u] = True
        self.cell_updates += len(cell)
        self.footprint_cells += len(cell)

    def add_footprint(self, cells: np.ndarray, t: float, x: float, y: float) -> None:
        """Cells under the robot's body are halved, g := g / 2: eq 38's update of the cells of the
        line L from a point to its sensor, the free space TBF knows of (g starts at 0, so a cell
        only the robot covered stays 0 and is observed)."""
        self.certainty[cells] = (self.certainty[cells] * F32(0.5)).astype(F32)
        self.touched[cells] = True
        self.cell_updates += len(cells)
        self.footprint_cells += len(cells)

    # -- the map --------------------------------------------------------------------
    def point_table(self) -> dict[str, np.ndarray]:
        if not self.points:
            z = np.zeros(0)
            return {
                "points_xy": np.zeros((0, 2)),
                "points_n": np.zeros(0, np.int32),
                "points_cov": np.zeros((0, 2, 2)),
                "points_mapped": np.zeros(0, bool),
                "points_time": z,
            }
        p = {k: np.concatenate([q[k] for q in self.points]) for k in self.points[0]}
        cov = np.stack([np.stack([p["cxx"], p["cxy"]], -1), np.stack([p["cxy"], p["cyy"]], -1)], -2)
        return {
            "points_xy": np.stack([p["x"], p["y"]], -1),
            "points_n": p["n"],
            "points_cov": cov,
            "points_mapped": p["mapped"],
            "points_time": p["time"],
        }

    def result(self) -> MapResult:
        self.flush()
        shape = self.frame.grid.shape
        certainty = self.certainty.reshape(shape).copy()
        occupancy = np.minimum(certainty, F32(1)).astype(F32)
        table = self.point_table()
        window = self.state["window"]
        pending_outliers = int((~window.partner).sum())
        info = {
            "tbf": {
                "readings": int(self.counts["readings"]),
                "no_return": int(self.counts["no_return"]),
                "outliers": int(self.counts["outliers"]) + pending_outliers,
                "triangulated": int(self.counts["partnered"] + window.partner.sum()),
                "points": int(self.counts["points"]),
                "points_mapped": int(self.counts["mapped"]),
                "window_scans": self.settings["window"],
                "points_bytes": int(sum(a.nbytes for a in table.values())),
                "window_bytes": int(window.nbytes),
            }
        }
        info["outliers"] = info["tbf"]["outliers"]
        return MapResult(
            self.frame.grid,
            self.name,
            occupancy,
            self.touched.reshape(shape).copy(),
            {"certainty": certainty, **table},
            info=info,
            ranges={"certainty": (0.0, 1.0)},
        )

"""MURIEL: MUltiple Representation, Independent Evidence Log ([Ivanjko09] §3.5, eq 30-33).

Konolige's method as [Ivanjko09] [Ivanjko09] §3.5) describes
it.  Each reading is split, cell by cell, into a *surface* hypothesis (the
echo came from this cell) and a *freespace* hypothesis (the beam passed it),
and each cell keeps a log of the poses it was seen from, its *pose
buckets*, so that a reading from where an earlier one stood adds nothing.
The five steps of §3.5, and where they happen:

1. **Pose buckets** (``integrate``): a reading's pose relative to a cell is
   the cell-to-sensor distance, in one of C_r range classes, and the
   cell-to-sensor direction, in one of C_a angle classes; a cell keeps one
   bit per (hypothesis, range class, angle class).  A (reading, cell) pair
   whose bit is already set is redundant and skipped; the first reading
   (in time order) to fill a bucket is the one logged.  This replaces the
   pose-change gate (§4.1: "such a check is not necessary in case of the
   MURIEL mapping method").
2. **Surface log-likelihood** (``integrate``): each surface pair adds
   ln(p(R | C_i) / p(R | not C_i)) to ``surface_llr``, with eq 30

       p(R | C_i) = alpha(rho) / (2 pi delta(rho) sigma) exp(-theta^2 / 2 sigma^2)
                    exp(-(R - rho)^2 / 2 delta(rho)^2) + F

   and p(R | not C_i) = F: with C_i empty, another obstacle in the cone
   (the F the paper adds "to indicate existence of more than one obstacle")
   gave the echo.  So the term is ln(1 + p_gauss / F); delta(rho) = 0.01 +
   0.015 rho (eq 32), alpha(rho) = 0.6 (1 - min(1, 0.25 rho)) (eq 33).
3. **Specularity** (``result``): the surface an occupied cell would hold
   faces the directions its surface buckets were heard from (their axial
   mean).  Each freespace bucket is a freespace reading through the cell
   from a known direction; its incidence angle psi on that surface gives
   its specularity s(psi), the probability that the beam glanced off and
   returned nothing although the cell is occupied.
4. **Freespace log-likelihood** (``integrate``, discounted in ``result``):
   each freespace pair adds ln(P(no echo before R | C_i) / P(no echo before
   R | not C_i)) to ``freespace_llr``, eq 31,

       P(rho not< R | Q) = 1 - int_0^R int_{-pi}^{pi} p(rho = x | Q) dtheta dx,

   with eq 30 as p: the Gaussian part integrates to q = alpha(rho)
   Phi((R - rho) / delta(rho)) (Phi the normal distribution function), the
   F part to the same f for Q = C_i and Q = not C_i.  F is a rate (echoes
   per metre and radian; f = 4.4 over a 1 m lobe with the default F), so
   the chance of no spurious echo is exp(-f), a Poisson process, not 1 - f.
   The echo sources are independent, so P(no echo | C_i) = (1 - q) exp(-f)
   (eq 31's 1 - q - f is its first order), P(no echo | not C_i) = exp(-f),
   and the term is
   ln(1 - q): F cancels.  In ``result`` each freespace reading's share of
   the sum is discounted by (1 - s(psi)) of its bucket.
5. **Final odds** (``result``): log_odds = (1 - specular_shadow)
   surface_llr + (1 - specular_discount) freespace_llr from prior odds 1
   (p = 0.5); occupancy is the logistic of log_odds.

Eq 30-31 are approximated with a lookup table, as the paper suggests: one
float32 table per grid resolution over rho (5 mm steps, 0-4 m) and R - rho
(5 mm steps, -0.3 to 0.45 m) holding the surface part alpha / (2 pi
delta_eff) exp(-(R - rho)^2 / 2 delta_eff^2) on the surface side of the
range and minus q before it (numpy has no erf: the table is built once with
``math.erf``).  Per pair only the reading's lobe factor
exp(-theta^2 / 2 sigma^2) / (sigma F) is applied on top.

Choices the paper leaves open, and certgrid's:

- **Bucket counts**: C_a = 32 angle classes (11.25 degrees: about the 10
  degrees of the paper's rotation gate, §4.1, and under half the 25 degree
  Polaroid lobe) and C_r = 8 range classes of 0.5 m over 0-4 m (alpha of
  eq 33 is 0 from 4 m on, so nothing farther is logged).  One bit per
  bucket: 2 x 8 x 32 bits = 64 bytes per cell (the paper kept 2-byte integer
  flags, its Table 1's 24,000 kB).
- **F** = 10 per metre per radian (``F``).  The paper calls it small and
  gives no value.  certgrid takes the density of an echo from *another*
  obstacle on the same arc: a reflector anywhere in the lobe at the range,
  alpha / (sqrt(2 pi) delta_eff 2 theta0), which is 10.8 at 1 m (the
  middle of the 0.3-3 m sonar range, 10 cm cells).  Then one reading on the
  axis weighs "the echo came from this cell" against "from elsewhere on
  the arc": about 1.2 nats at 0.5 m, 1.0 at 1 m, 0.4 at 2.6 m, against
  -0.7 to -0.2 for a freespace reading.  With a tiny F (0.075, 10 % of
  readings spread over 3 m and the lobe) one surface reading outweighs
  seven freespace readings and every arc of a sonar seeing a wall
  obliquely stays in the map: on the sample corridor 3,812 cells of free
  space are called occupied, against 592 with F = 10 and 588 for bayes.
- **sigma** (eq 30's "angular sonar lobe width") = ``lobe_sigma`` (0.5) x
  the sensor's half-angle: the half-angle is 2 sigma, so 95 % of the
  angular Gaussian lies inside the footprint, which is cut at the
  half-angle.
- **Eq 30 per cell**: a 10 cm cell is wider than delta (1-6 cm), so the
  range Gaussian is convolved with the cell's radial extent, approximated
  by delta_eff^2 = delta^2 + res^2 / 12; without it an arc falling between
  two cell centres would be lost.  The surface side of a reading is
  R - rho < 2 delta_eff, out to 3.5 delta_eff beyond R; nearer cells are
  freespace.
- **Eq 31's theta integral** runs over the whole lobe, so the freespace
  evidence is the same across the lobe: an obstacle anywhere in it nearer
  than R would have been heard with probability alpha(rho).
- **Specularity function**: s(psi) = 1 / (1 + exp(-(psi - 25 deg) / 5 deg))
  (``specular_angle_deg``, ``specular_width_deg``), psi the incidence angle
  from the surface normal folded to [0, 90] degrees (a wall has two
  faces).  Within the 12.5 degree half-lobe an echo is diffuse (s = 0.08
  at 12.5 degrees); the normal is known only to an angle class (11.25
  degrees), so the rise is centred one class beyond the half-lobe; at 40
  degrees and more a beam glances off (s > 0.95).  s is scaled by the
  concentration of the surface directions (mean resultant length of the
  doubled angles): a post or a corner heard from all around has no single
  facet to mirror a beam.  A cell with no surface bucket has no surface:
  its freespace evidence counts fully.
- **Shares of a sum**: the exact sums are kept per cell (the paper's 3 OG)
  and the buckets say which readings made them; a bucket's share of its
  sum is taken as that of one reading at the centre of its range class
  (-ln(1 - alpha) for freespace, alpha for surface).
- **Specular shadow** (``specular_shadow``, on by default; certgrid's
  extension of step 3): a beam that glanced off a surface came back, if at
  all, along a bent path, and its echo is logged as a surface *behind*
  that surface along the sensor axis — a mirror image of the room builds
  up behind every smooth wall.  The paper's steps discount only the
  freespace evidence; certgrid applies the same diffuse/specular model to
  the surface buckets: walking from the cell back to each surface
  bucket's sensor position, a crossed cell w that holds a surface (the
  paper's steps give it occupancy of at least ``SURFACE_HELD``, 0.65, the
  maps' occupied threshold) with incidence psi mirrors the reading with
  probability concentration_w x s(psi); cells on the cell's own surface
  line (within 1.5 cells along w's normal) do not count.  Only held
  surfaces mirror: a cell at the fringe of an arc holds a trace of surface
  evidence (occupancy near 0.5, one surface bucket, concentration 1), and
  weighted by their occupancy such cells in front of every wall would
  shadow the wall itself (on the sample corridor with all three effects,
  three seeds: F1 0.239 weighted, 0.290 held only, 0.306 without the
  shadow).
  On the sample corridor driven there and back with specular walls
  (``certgrid simulate --effects specular,outliers --specular-angle 30``,
  docs/experiments.md) the shadow takes the cells called occupied behind
  the walls from 57 to 5 (bayes: 12), at F1 0.255 against 0.293 for the
  paper's steps alone (bayes 0.454).  Set it to false for the paper's
  steps alone.
- **Laser and point beams** are narrow lobes (``ray_half_angle_deg`` 0.5
  degree, half the 1 degree spacing of the Intel lab's SICK scans): a lobe
  narrower than a cell lies in the cells its axis crosses, so those
  (exact traversal, :func:`~certgrid.fusion.geometry.ray_cells`, out to
  4 m where alpha ends) are its footprint, each at theta = 0.  A no-return
  beam (``no_return = "clear"``) is freespace only.

Pose-change gate: MURIEL's buckets do the gate's work per cell, and more
finely, so it should run with the gate off (``gate = false`` in each
sonar's ``[sensors.NAME]`` table, or ``min_translation = 0`` and
``min_rotation_deg = 0`` in ``[robot]``).  With the gate on it still
works, on fewer readings.

Memory: three float32 per cell (``surface_llr``, ``freespace_llr`` and the
final ``log_odds``: the paper's 3 OG) and 64 bytes of bucket bits, 76 bytes
per cell: 19 x a float32 Bayes grid ([Ivanjko09] Table 1: 379 x).

Order: the first reading in a bucket is the one logged, so the map depends
on the order of the readings; they are applied in time order.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from certgrid.readers.base import CONE_KINDS, Sensor

from .calculus import Calculus
from .geometry import Frame, ray_cells
from .types import Beams, MapResult, Param

F32 = np.float32

#: C_r range classes of RANGE_CLASS_M metres over [0, ALPHA_REACH), C_a angle classes (one uint32 word).
RANGE_CLASSES = 8
ANGLE_CLASSES = 32
ALPHA_REACH = 4.0  # eq 33: alpha(rho) = 0 for rho >= 4 m
RANGE_CLASS_M = ALPHA_REACH / RANGE_CLASSES
WORDS = 2 * RANGE_CLASSES  # per cell: surface words (one per range class), then freespace words
#: Lookup table steps: rho in [0, 4) m and z = R - rho in [-Z_BEYOND, Z_BEFORE) m, STEP apart.
STEP = 0.005
Z_BEYOND = 0.3
Z_BEFORE = 0.45
ROWS = int(round(ALPHA_REACH / STEP))
COLS = int(round((Z_BEYOND + Z_BEFORE) / STEP))
ROWS_PER_CLASS = int(round(RANGE_CLASS_M / STEP))
#: Cells within this many cells of a surface line (along its normal) are on that surface: it does not shadow them.
OWN_SURFACE = 1.5
#: Occupancy (after steps 3-5) from which a cell holds a surface that can mirror a beam: the maps' occupied threshold.
SURFACE_HELD = 0.65
#: Readings handled per pass: buckets are deduplicated within a pass, then set before the next.
PASS_READINGS = 8192

PARAMS = (
    Param(
        "F",
        10.0,
        "[Ivanjko09] eq 30-31 (F); certgrid's choice, see the docstring",
        "density of echoes from other obstacles in the cone, per metre per radian",
        low=1e-6,
        high=1000.0,
    ),
    Param(
        "lobe_sigma",
        0.5,
        "[Ivanjko09] eq 30 (sigma)",
        "sigma of eq 30's angular Gaussian as a fraction of the lobe half-angle",
        low=0.05,
        high=4.0,
    ),
    Param(
        "specular_angle_deg",
        25.0,
        "[Ivanjko09] §3.5 step 3; certgrid's choice",
        "incidence angle (from the surface normal) at which a beam is specular with probability 0.5",
        low=0.0,
        high=90.0,
    ),
    Param(
        "specular_width_deg",
        5.0,
        "[Ivanjko09] §3.5 step 3; certgrid's choice",
        "width (degrees) of the logistic rise of the specularity",
        low=0.01,
        high=90.0,
    ),
    Param(
        "specular_shadow",
        True,
        "[Ivanjko09] §3.5 (diffuse/specular model); certgrid's extension",
        "discount surface evidence logged behind a surface a reading would have glanced off",
        bool,
    ),
    Param(
        "ray_half_angle_deg",
        0.5,
        "certgrid: laser/points beams as narrow lobes",
        "laser/points: half-angle of the narrow lobe (its sigma in eq 30)",
        low=1e-3,
        high=10.0,
    ),
)


def delta(rho):
    """delta(rho) = 0.01 + 0.015 rho, metres: range error growing with distance ([Ivanjko09] eq 32)."""
    return 0.01 + 0.015 * rho


def alpha(rho):
    """alpha(rho) = 0.6 (1 - min(1, 0.25 rho)): detection attenuation ([Ivanjko09] eq 33)."""
    return 0.6 * (1.0 - np.minimum(1.0, 0.25 * np.asarray(rho, np.float64)))


def normal_cdf(z):
    """Phi(z), the standard normal distribution function (exact, via math.erf)."""
    return 0.5 * (1.0 + np.vectorize(math.erf, otypes=[np.float64])(np.asarray(z, np.float64) / math.sqrt(2.0)))


def surface_part(rho, z, resolution):
    """alpha(rho) / (2 pi delta_eff) exp(-z^2 / 2 delta_eff^2): eq 30's range factor, per cell.

    ``z`` = R - rho; delta_eff^2 = delta^2 + resolution^2 / 12 (the range
    Gaussian convolved with the cell's radial extent).  Times
    exp(-theta^2 / 2 sigma^2) / sigma it is eq 30 without F.
    References: [Ivanjko09] eq 30, 32, 33.
    """
    de = np.sqrt(delta(rho) ** 2 + resolution * resolution / 12.0)
    return alpha(rho) / (2 * math.pi * de) * np.exp(-np.square(z) / (2 * de * de))


def freespace_part(rho, z):
    """alpha(rho) Phi(z / delta(rho)): eq 31's integral of eq 30 (without F) out to R = rho + z.

    The probability that an occupied cell at rho would have echoed before R.
    References: [Ivanjko09] eq 30-33.
    """
    return alpha(rho) * normal_cdf(z / delta(rho))


def in_surface(rho, z, resolution):
    """True where a cell is on the surface side of a reading: within 2 delta_eff of R, or beyond."""
    return z < 2.0 * np.sqrt(delta(rho) ** 2 + resolution * resolution / 12.0)


@lru_cache(maxsize=8)
def lookup_table(resolution: float) -> np.ndarray:
    """Eq 30-31 tabulated (the paper's lookup table): a flat float32 table ``ROWS x COLS``.

    Row ``floor(rho / STEP)``, column ``floor((R - rho + Z_BEYOND) / STEP)``;
    the value is the surface part (> 0) on the surface side of the reading,
    minus the freespace part (< 0) before it, 0 where alpha is 0 and more
    than 3.5 delta_eff beyond the range (where the Gaussian has fallen under
    0.2 % of its peak: such a cell gets no evidence, so it logs no bucket).
    Values are taken at the centre of each bin.
    """
    rho = (np.arange(ROWS) + 0.5) * STEP
    z = (np.arange(COLS) + 0.5) * STEP - Z_BEYOND
    rr, zz = np.meshgrid(rho, z, indexing="ij")
    table = np.where(in_surface(rr, zz, resolution), surface_part(rr, zz, resolution), -freespace_part(rr, zz))
    # beyond 3.5 delta_eff behind the range the Gaussian is under 0.2 % of its peak: no evidence, no bucket
    de = np.sqrt(delta(rr) ** 2 + resolution * resolution / 12.0)
    table[zz < -3.5 * de] = 0.0
    return np.ascontiguousarray(table.ravel(), F32)


@lru_cache(maxsize=1)
def angle_class_directions() -> np.ndarray:
    """Cell-to-sensor direction (radians, [-pi, pi)) at the centre of each angle class."""
    return (np.arange(ANGLE_CLASSES) + 0.5) * (2 * math.pi / ANGLE_CLASSES) - math.pi


def range_class_weights() -> np.ndarray:
    """Freespace evidence -ln(1 - alpha(rho)) of one reading at the centre of each range class."""
    return -np.log1p(-alpha((np.arange(RANGE_CLASSES) + 0.5) * RANGE_CLASS_M))


def specularity(psi, angle_deg: float, width_deg: float):
    """s(psi) = 1 / (1 + exp(-(psi - psi_c) / w)): probability a beam at incidence psi glances off.

    certgrid's choice for [Ivanjko09] §3.5 step 3 (see the module docstring).
    """
    return 0.5 + 0.5 * np.tanh((np.degrees(psi) - angle_deg) / (2.0 * width_deg))


def mirror_strength(first, concentration):
    """How strongly each cell could have mirrored a beam: its concentration where it holds a surface.

    A cell holds a surface where the paper's steps 3-5 alone give it
    occupancy of at least ``SURFACE_HELD`` (log-odds ``first``); elsewhere it
    mirrors nothing.  Cells at the fringe of an arc carry a trace of surface
    evidence (log-odds near 0, one surface bucket, concentration 1): weighted
    by their occupancy (about 0.5) they would shadow the real wall behind
    them at every oblique incidence.
    """
    held = np.asarray(first, np.float64) >= math.log(SURFACE_HELD / (1.0 - SURFACE_HELD))
    return np.where(held, np.asarray(concentration, np.float64), 0.0)


def incidence(direction, normal):
    """Angle between a beam direction and a surface normal, folded to [0, pi/2] (a surface has two faces)."""
    d = np.mod(np.asarray(direction) - np.asarray(normal), math.pi)
    return np.minimum(d, math.pi - d)


def angle_class(direction):
    """Angle class of a cell-to-sensor direction (radians, any turn)."""
    k = np.floor((np.asarray(direction) + math.pi) * (ANGLE_CLASSES / (2 * math.pi))).astype(np.int64)
    return k % ANGLE_CLASSES


class Muriel(Calculus):
    """Konolige's MURIEL: pose buckets, surface/freespace evidence, specularity; see the module docstring."""

    name = "muriel"
    summary = "MURIEL: pose buckets skip redundant readings; surface and specularity-discounted freespace evidence"
    references = "[Ivanjko09] §3.5 eq 30-33 (Konolige's MURIEL); §4.1 (no pose-change gate needed)"
    layers_doc = {
        "log_odds": (
            "float32 final log-odds: (1 - specular_shadow) surface_llr + (1 - specular_discount) freespace_llr (step 5)"
        ),
        "surface_llr": "float32 sum of the surface log-likelihood ratios, eq 30 (step 2)",
        "freespace_llr": "float32 sum of the freespace log-likelihood ratios, eq 31 (step 4, before the discount)",
        "specular_discount": "float32 share of the freespace evidence discounted as specular (step 3)",
        "specular_shadow": "float32 share of the surface evidence discounted as logged behind a specular surface",
        "surface_buckets": "uint8 pose buckets (range and angle classes) that logged a surface reading",
        "freespace_buckets": "uint8 pose buckets that logged a freespace reading",
    }
    models = ()
    params = PARAMS
    presets = {}
    order_dependent = True
    no_combining = (
        "[Ivanjko09] gives no rule; a cell's final odds need its pose buckets and all its "
        "freespace readings together (steps 3-5), which a finished map no longer holds"
    )

    def __init__(self, frame: Frame, sensors: list[Sensor], params_by_sensor: list[dict]):
        super().__init__(frame, sensors, params_by_sensor)
        size = frame.size
        self.surface_llr = np.zeros(size, F32)
        self.freespace_llr = np.zeros(size, F32)
        self.log_odds = np.zeros(size, F32)
        # the pose buckets: per cell 8 surface words then 8 freespace words, bit a of word r = bucket (r, a)
        self.buckets = np.zeros(size, dtype=[("bits", "<u4", (WORDS,))])
        self.table = {"V": lookup_table(float(frame.grid.resolution))}  # not per cell: kept out of the count
        self.counts = {"pairs": 0, "redundant_pairs": 0, "readings": 0, "readings_redundant": 0}
        cone = np.array([s.kind in CONE_KINDS for s in sensors], bool)
        half = np.array(
            [
                s.half_angle if c and s.half_angle else math.radians(p["ray_half_angle_deg"])
                for s, p, c in zip(sensors, params_by_sensor, cone)
            ],
            np.float64,
        )
        sigma = half * np.array([p["lobe_sigma"] for p in params_by_sensor], np.float64)
        F = np.array([p["F"] for p in params_by_sensor], np.float64)
        self.sensor_consts = {
            "cone": cone,
            "half": half.astype(F32),
            "inv_2sigma2": (1.0 / (2.0 * sigma * sigma)).astype(F32),
            "k_surface": (1.0 / (sigma * F)).astype(F32),  # eq 30: divided by sigma, over F
        }
        p0 = params_by_sensor[0] if params_by_sensor else {"specular_angle_deg": 25.0, "specular_width_deg": 5.0}
        self.specular = (float(p0["specular_angle_deg"]), float(p0["specular_width_deg"]))
        self.shadow = bool(p0.get("specular_shadow", True))

    @property
    def bits(self) -> np.ndarray:
        """The bucket words as a ``(cells, 16)`` uint32 view."""
        return self.buckets["bits"]

    @staticmethod
    def margin(sensor: Sensor, params: dict) -> float:
        return Z_BEYOND

    # -- steps 1, 2 and 4: log the readings -----------------------------------------
    def lookup(self, rho: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(table row, table value) of cells at ``rho`` from a reading of range ``R`` (broadcast)."""
        iq = np.minimum((rho * F32(1 / STEP)).astype(np.int32), ROWS - 1)
        jq = np.clip(((R - rho + F32(Z_BEYOND)) * F32(1 / STEP)).astype(np.int32), 0, COLS - 1)
        return iq, self.table["V"][iq * COLS + jq]

    def integrate(self, beams: Beams) -> None:
        for a in range(0, len(beams), PASS_READINGS):
            self._pass(beams.take(slice(a, min(len(beams), a + PASS_READINGS))))

    def _pairs(self, beams: Beams):
        """(reading, padded cell, theta, table value, range row) of every pair with evidence."""
        cone = self.sensor_consts["cone"][beams.sensor]
        out = []

        c_idx = np.flatnonzero(cone)
        if len(c_idx):
            sub = beams.take(c_idx)
            for _sensor, _p, blk, R, occupied in self.cone_footprints(sub):
                self.cell_updates += blk.rho.size
                half = F32(self.sensor_consts["half"][sub.sensor[blk.reading[0]]])
                rho, theta = blk.rho, blk.theta
                inside = (np.abs(theta) <= half) & (rho < F32(ALPHA_REACH))
                iq, v = self.lookup(rho, R)
                keep = inside & (v != 0) & ((v < 0) | (occupied > 0))
                sel = np.flatnonzero(keep)
                m = rho.shape[1]
                row = sel // m
                out.append(
                    (
                        c_idx[blk.reading[row]],
                        blk.cell.ravel()[sel],
                        theta.ravel()[sel],
                        v.ravel()[sel],
                        iq.ravel()[sel],
                    )
                )
        r_idx = np.flatnonzero(~cone)
        if len(r_idx):
            b = beams.take(r_idx)
            g = self.frame.grid
            occupied = b.occupied
            length = np.minimum(np.where(occupied, b.range.astype(np.float64) + Z_BEYOND, b.range), ALPHA_REACH)
            c, s = np.cos(b.yaw), np.sin(b.yaw)
            ray, cell, _ = ray_cells(g, b.x, b.y, b.x + length * c, b.y + length * s)
            self.cell_updates += len(cell)
            cx = g.origin_x + (cell % g.width + 0.5) * g.resolution
            cy = g.origin_y + (cell // g.width + 0.5) * g.resolution
            rho = np.maximum(0.0, (cx - b.x[ray]) * c[ray] + (cy - b.y[ray]) * s[ray]).astype(F32)
            R = b.range[ray]
            iq, v = self.lookup(rho, R)
            keep = (rho < F32(ALPHA_REACH)) & (v != 0) & ((v < 0) | occupied[ray])
            out.append(
                (r_idx[ray[keep]], self.frame.padded(cell[keep]), np.zeros(int(keep.sum()), F32), v[keep], iq[keep])
            )
        if not out:
            return None
        return [np.concatenate(parts) for parts in zip(*out)]

    def _pass(self, beams: Beams) -> None:
        n = len(beams)
        self.counts["readings"] += n
        pairs = self._pairs(beams)
        if pairs is None or not len(pairs[0]):
            self.counts["readings_redundant"] += n
            return
        reading, cell, theta, v, iq = pairs
        surface = v > 0
        # step 1: the pose bucket of each pair, seen from the cell
        a = angle_class(beams.yaw[reading] + theta + math.pi)  # cell-to-sensor direction
        word = cell * WORDS + np.where(surface, 0, RANGE_CLASSES) + iq // ROWS_PER_CLASS
        flat = self.bits.reshape(-1)
        new = ((flat[word] >> a.astype(np.uint32)) & 1) == 0
        self.counts["pairs"] += len(word)
        # within the pass the earliest reading of a bucket wins
        key = (word[new] * ANGLE_CLASSES + a[new]) * n + reading[new]
        order = np.argsort(key)
        key = key[order] // n
        first = np.ones(len(key), bool)
        first[1:] = key[1:] != key[:-1]
        win = np.flatnonzero(new)[order[first]]
        self.counts["redundant_pairs"] += len(word) - len(win)
        reading, cell, theta, v, surface, word, a = (x[win] for x in (reading, cell, theta, v, surface, word, a))
        k = self.sensor_consts
        s = beams.sensor[reading]
        lam = np.empty(len(win), F32)
        # step 2: ln((p_gauss + F) / F) = ln(1 + p_gauss / F), eq 30
        sv = surface
        lam[sv] = np.log1p(v[sv] * np.exp(-theta[sv] * theta[sv] * k["inv_2sigma2"][s[sv]]) * k["k_surface"][s[sv]])
        # step 4: ln((1 - q) exp(-f) / exp(-f)) = ln(1 - q), eq 31 with independent echo sources
        fv = ~sv
        lam[fv] = np.log1p(v[fv])
        np.add.at(self.surface_llr, cell[sv], lam[sv])
        np.add.at(self.freespace_llr, cell[fv], lam[fv])
        np.add.at(flat, word, (np.uint32(1) << a.astype(np.uint32)))  # distinct new bits: add is or
        self.footprint_cells += len(win)
        self.counts["readings_redundant"] += n - len(np.unique(reading))

    def add_footprint(self, cells: np.ndarray, t: float, x: float, y: float) -> None:
        """Cells under the robot's body as freespace readings from its centre (steps 1 and 4): a
        cell at distance rho from the centre adds ln(1 - alpha(rho)) to ``freespace_llr`` (eq 31
        with the echo certainly beyond the cell, Phi = 1; eq 33's alpha), once per pose bucket:
        the range class of rho, the angle class of the cell-to-centre direction (a cell at the
        centre: direction 0).  A robot back where it stood adds nothing, as a redundant reading."""
        g = self.frame.grid
        cx = g.origin_x + (cells % g.width + 0.5) * g.resolution
        cy = g.origin_y + (cells // g.width + 0.5) * g.resolution
        rho = np.hypot(x - cx, y - cy)
        a = angle_class(np.arctan2(y - cy, x - cx))
        padded = self.frame.padded(cells)
        r_class = np.minimum((rho / RANGE_CLASS_M).astype(np.int64), RANGE_CLASSES - 1)
        word = padded * WORDS + RANGE_CLASSES + r_class
        flat = self.bits.reshape(-1)
        new = ((flat[word] >> a.astype(np.uint32)) & 1) == 0
        np.add.at(self.freespace_llr, padded[new], np.log1p(-alpha(rho[new])).astype(F32))
        flat[word[new]] |= np.uint32(1) << a[new].astype(np.uint32)  # one word per cell: no repeats
        self.cell_updates += len(cells)
        self.footprint_cells += int(new.sum())

    # -- steps 3 and 5: specularity and final odds ----------------------------------
    def unpack(self, cells: np.ndarray) -> np.ndarray:
        """Bucket bits of ``cells`` as ``(n, 2, C_r, C_a)`` uint8: [surface, freespace][range class][angle class]."""
        words = np.ascontiguousarray(self.bits[cells], "<u4")
        return np.unpackbits(words.view(np.uint8), axis=1, bitorder="little").reshape(
            len(cells), 2, RANGE_CLASSES, ANGLE_CLASSES
        )

    def surfaces(self, cells: np.ndarray):
        """Per cell: surface normal (axial, radians), its concentration, and the freespace discount.

        Step 3: the surface an occupied cell would hold faces the directions
        its surface buckets were heard from (their axial mean); each
        freespace bucket's incidence angle on it gives its specularity.
        Step 4: the share of the freespace evidence discounted, each bucket
        weighted by a typical freespace reading of its range class.
        """
        normal = np.zeros(len(cells))
        concentration = np.zeros(len(cells))
        share = np.zeros(len(cells))
        phi = angle_class_directions()
        w_r = range_class_weights()
        c2, s2 = np.cos(2 * phi), np.sin(2 * phi)
        for a in range(0, len(cells), 32768):
            part = slice(a, a + 32768)
            bits = self.unpack(cells[part])
            seen = bits[:, 0].sum(axis=1, dtype=np.float64)  # surface buckets per angle class
            through = np.tensordot(bits[:, 1], w_r, axes=([1], [0]))  # freespace weight per angle class
            total = seen.sum(axis=1)
            C, S = seen @ c2, seen @ s2
            nu = 0.5 * np.arctan2(S, C)
            conc = np.where(total > 0, np.hypot(C, S) / np.maximum(total, 1.0), 0.0)
            spec = conc[:, None] * specularity(incidence(phi[None, :], nu[:, None]), *self.specular)
            weight = through.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                share[part] = np.where(weight > 0, (through * spec).sum(axis=1) / weight, 0.0)
            normal[part], concentration[part] = nu, conc
        return normal, concentration, share

    def shadows(self, cells: np.ndarray, blocker: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Share of each cell's surface evidence logged behind a specular surface (step 3, surface readings).

        For every surface bucket (r, a) of a cell, the cells between it and
        the bucket's sensor position (direction of class a, distance of the
        centre of class r) are walked (exact traversal); a crossed cell w
        with ``blocker`` strength b_w (:func:`mirror_strength`: the
        concentration of its surface directions where it holds a surface,
        else 0) and surface normal nu_w would have
        mirrored that reading with probability b_w s(psi), psi the walk's
        incidence on it.  Cells on the cell's own surface line (within 1.5
        cells of it along nu_w) are not blockers: an oblique wall does not
        shadow itself.  A bucket's shadow is its largest such probability;
        the cell's share is the alpha-weighted mean over its surface buckets.
        """
        g = self.frame.grid
        out = np.zeros(len(cells))
        if not len(cells):
            return out
        phi = angle_class_directions()
        rho_c = (np.arange(RANGE_CLASSES) + 0.5) * RANGE_CLASS_M
        w_r = alpha(rho_c)
        pw = self.frame.shape[1]
        pad = self.frame.pad
        res = g.resolution
        for a in range(0, len(cells), 8192):
            part = cells[a : a + 8192]
            bits = self.unpack(part)[:, 0]  # surface buckets
            c_idx, r, k = np.nonzero(bits)
            row, col = part[c_idx] // pw - pad, part[c_idx] % pw - pad
            cx = g.origin_x + (col + 0.5) * res
            cy = g.origin_y + (row + 0.5) * res
            ex = cx + rho_c[r] * np.cos(phi[k])
            ey = cy + rho_c[r] * np.sin(phi[k])
            walk, cell, _ = ray_cells(g, cx, cy, ex, ey)
            wp = (cell // g.width + pad) * pw + (cell % g.width + pad)  # padded index of the crossed cell
            b = blocker[wp]
            hit = np.flatnonzero(b > 0)
            walk, cell, wp, b = walk[hit], cell[hit], wp[hit], b[hit]
            nu = normal[wp]
            dx = g.origin_x + (cell % g.width + 0.5) * res - cx[walk]
            dy = g.origin_y + (cell // g.width + 0.5) * res - cy[walk]
            off_line = np.abs(dx * np.cos(nu) + dy * np.sin(nu)) > OWN_SURFACE * res
            q = np.where(off_line, b * specularity(incidence(phi[k[walk]], nu), *self.specular), 0.0)
            shadow = np.zeros(len(c_idx))
            np.maximum.at(shadow, walk, q)
            w = w_r[r]
            out[a : a + 8192] = np.bincount(c_idx, w * shadow, len(part)) / np.maximum(
                np.bincount(c_idx, w, len(part)), 1e-12
            )
        return out

    def result(self) -> MapResult:
        touched = np.flatnonzero(self.bits.any(axis=1))
        size = self.frame.size
        normal, blocker = np.zeros(size), np.zeros(size)
        discount, shadow = np.zeros(size, F32), np.zeros(size, F32)
        normal[touched], conc, discount[touched] = self.surfaces(touched)
        first = self.surface_llr + (F32(1) - discount) * self.freespace_llr  # steps 3-5 as the paper has them
        if self.shadow:
            blocker[touched] = mirror_strength(first[touched], conc)
            candidates = touched[first[touched] > 0]  # only evidence for a surface can be shadowed
            shadow[candidates] = self.shadows(candidates, blocker, normal)
        self.log_odds[:] = (F32(1) - shadow) * self.surface_llr + (F32(1) - discount) * self.freespace_llr
        crop = lambda a: np.ascontiguousarray(self.frame.crop(a))  # noqa: E731
        log_odds = crop(self.log_odds)
        occupancy = (F32(0.5) + F32(0.5) * np.tanh(F32(0.5) * log_odds)).astype(F32)
        bits = self.bits.reshape(self.frame.shape + (WORDS,))
        p = self.frame.pad
        g = self.frame.grid
        bits = bits[p : p + g.height, p : p + g.width]
        n_surface = np.unpackbits(np.ascontiguousarray(bits[..., :RANGE_CLASSES], "<u4").view(np.uint8), axis=-1).sum(
            axis=-1, dtype=np.uint16
        )
        n_free = np.unpackbits(np.ascontiguousarray(bits[..., RANGE_CLASSES:], "<u4").view(np.uint8), axis=-1).sum(
            axis=-1, dtype=np.uint16
        )
        observed = (n_surface + n_free) > 0
        shown = float(np.log(99.0))
        info = {
            "muriel": {
                "pairs": int(self.counts["pairs"]),
                "redundant_pairs": int(self.counts["redundant_pairs"]),
                "readings": int(self.counts["readings"]),
                "readings_redundant": int(self.counts["readings_redundant"]),
                "range_classes": RANGE_CLASSES,
                "angle_classes": ANGLE_CLASSES,
                "bucket_bytes_per_cell": int(self.buckets.itemsize),
            }
        }
        return MapResult(
            g,
            self.name,
            occupancy,
            observed,
            {
                "log_odds": log_odds,
                "surface_llr": crop(self.surface_llr),
                "freespace_llr": crop(self.freespace_llr),
                "specular_discount": crop(discount),
                "specular_shadow": crop(shadow),
                "surface_buckets": np.minimum(n_surface, 255).astype(np.uint8),
                "freespace_buckets": np.minimum(n_free, 255).astype(np.uint8),
            },
            info=info,
            ranges={
                "log_odds": (-shown, shown),
                "surface_llr": (0.0, 20.0),
                "freespace_llr": (-20.0, 0.0),
                "surface_buckets": (0, 32),
                "freespace_buckets": (0, 32),
            },
        )

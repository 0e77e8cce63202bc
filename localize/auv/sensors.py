"""Sensor models of the AUV filters: object-level semantic (detections) and geometric (range scan).

Both follow the core's protocol ``log_likelihood(states (N, 3), observation) -> (N,)`` and are
vectorized over particles, observations and map elements (no per-particle Python loop). Both keep
only the map elements that can matter to the current cloud (inside its bounding box grown by the
sensor's reach), so their costs compare fairly. For the scan the cull is exact (a beam is no longer
than ``max_range``); for the objects it is an approximation: an object beyond ``max_range + 4
soft_range`` of the box, whose detection probability is then below 2 % of ``p_detect``, is dropped
with its small missed term (under 2e-3 nats in the tests).

Object model (after Maurelli et al. 2019): for a particle x, detection k (class c_k, range r_k,
bearing b_k) and map object j (class c_j, expected range r_j(x), bearing b_j(x))

    log l_kj = log v_j(x) + log C[c_j, c_k] + log N(r_k - r_j; sigma_r) + log N(b_k - b_j; sigma_b)

with v_j the probability that j is detected (p_detect times a soft field-of-view / range window),
gated at ``gate_sigma`` on each residual. Detections and objects are associated one to one per
particle, greedily (the best remaining pair first, vectorized over particles): a detection scores
log l_kj when that beats the clutter density, and log lambda_c otherwise (observed-but-unmatched
penalty; lambda_c = clutter_rate / (range window x fov x number of classes): false alarms are
uniform in range, bearing and class). Every object that is expected but not associated adds
log(1 - v_j(x)) (expected-but-unseen penalty). Occlusion is not modelled: an object hidden behind
another counts as missed (with ``detector.occlusion`` on, the model is then pessimistic there).

Scan model (Thrun et al., Probabilistic Robotics, beam model): per beam
p(z | z*) = w_hit N(z; z*, sigma) + w_random / max_range + w_max [z = max_range], z* by analytic ray
casting against the same circles and segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from localize.auv.detector import Detections, confusion_matrix, range_bearing
from localize.auv.raycast import DEFAULT_CHUNK, cast_rays
from localize.auv.world import CLASSES, Catalog, Primitives
from localize.schema import ConfigError

_LOG_2PI = math.log(2 * math.pi)


def _log_normal(res: np.ndarray, sigma: float) -> np.ndarray:
    return -0.5 * (res / sigma) ** 2 - math.log(sigma) - 0.5 * _LOG_2PI


def _log_sigmoid(x: np.ndarray) -> np.ndarray:
    return -np.logaddexp(0.0, -x)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _cloud_box(states: np.ndarray, grow: float) -> tuple[float, float, float, float]:
    lo = states[:, :2].min(axis=0) - grow
    hi = states[:, :2].max(axis=0) + grow
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


# --------------------------------------------------------------------------- object-level model
@dataclass
class ObjectLikelihoodConfig:
    """The object model's belief about the detector, and its association parameters."""

    fov_deg: float = 120.0  # what the filter assumes of the detector (see detector.*)
    min_range: float = 0.5  # m
    max_range: float = 15.0  # m
    p_detect: float = 0.9
    p_correct_class: float = 0.85  # confusion matrix diagonal the likelihood assumes, the rest spread evenly (compare detector.p_correct_class)
    sigma_range: float = 0.15  # m
    sigma_bearing_deg: float = 1.5  # degrees
    gate_sigma: float = 4.0  # association gate on each residual, in standard deviations
    clutter_rate: float = 0.1  # false alarms per scan: sets the observed-but-unmatched penalty
    soft_range: float = 0.2  # m, width of the soft edge of the range window
    soft_bearing_deg: float = 1.0  # width of the soft edge of the field of view
    temperature: float = 1.0  # log-likelihood is divided by this (>= 1 tempers over-confidence)

    def validate(self) -> None:
        if not 0 < self.fov_deg <= 360:
            raise ConfigError(f"objects.fov_deg: got {self.fov_deg}, expected (0, 360]")
        if not 0 <= self.min_range < self.max_range:
            raise ConfigError(f"objects.min_range/max_range: got [{self.min_range}, {self.max_range}], expected 0 <= min < max")
        if not 0 < self.p_detect < 1:
            raise ConfigError(f"objects.p_detect: got {self.p_detect}, expected (0, 1) (1 would make a missed detection impossible)")
        if not 0 < self.p_correct_class <= 1:
            raise ConfigError(f"objects.p_correct_class: got {self.p_correct_class}, expected (0, 1]")
        for k in ("sigma_range", "sigma_bearing_deg", "gate_sigma", "clutter_rate", "soft_range", "soft_bearing_deg"):
            if getattr(self, k) <= 0:
                raise ConfigError(f"objects.{k}: got {getattr(self, k)}, expected > 0")
        if self.temperature <= 0:
            raise ConfigError(f"objects.temperature: got {self.temperature}, expected > 0")


class ObjectSensorModel:
    """Object-level semantic likelihood of :class:`Detections` against a :class:`Catalog`."""

    def __init__(self, catalog: Catalog, cfg: ObjectLikelihoodConfig | None = None):
        self.catalog = catalog
        self.cfg = cfg or ObjectLikelihoodConfig()
        self.cfg.validate()
        c = self.cfg
        conf = confusion_matrix(len(CLASSES), c.p_correct_class)
        with np.errstate(divide="ignore"):
            self.log_confusion = np.log(conf)  # [c_map, c_obs]
        # clutter intensity per unit of range x bearing x class (the detector draws false alarms
        # uniformly in all three), so that it compares with a matched term's class probability
        self.log_clutter = math.log(c.clutter_rate / ((c.max_range - c.min_range) * math.radians(c.fov_deg)
                                                      * len(CLASSES)))
        self.sigma_b = math.radians(c.sigma_bearing_deg)
        self.half_fov = math.radians(c.fov_deg) / 2
        self.soft_b = math.radians(c.soft_bearing_deg)

    def log_visibility(self, r: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """log v and log(1 - v) of the detection probability v for ranges / bearings (any shape)."""
        c = self.cfg
        log_v = (math.log(c.p_detect) + _log_sigmoid((c.max_range - r) / c.soft_range)
                 + _log_sigmoid((r - c.min_range) / c.soft_range))
        if c.fov_deg < 360:  # all round: no field-of-view edge (else |b| = pi would halve v)
            log_v = log_v + _log_sigmoid((self.half_fov - np.abs(b)) / self.soft_b)
        return log_v, np.log1p(-np.exp(log_v))

    def nearby(self, states: np.ndarray) -> np.ndarray:
        """(J,) indices of the objects within sensor reach of the cloud's bounding box."""
        x0, y0, x1, y1 = _cloud_box(states, self.cfg.max_range + 4 * self.cfg.soft_range)
        xy = self.catalog.xy
        return np.nonzero((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))[0]

    def log_likelihood(self, states: np.ndarray, det: Detections) -> np.ndarray:
        """(N,) log p(detections | pose) for states (N, 3)."""
        c = self.cfg
        n = states.shape[0]
        idx = self.nearby(states)
        k = len(det)
        if idx.size == 0:
            return np.full(n, k * self.log_clutter / c.temperature)
        r, b = range_bearing(states, self.catalog.xy[idx])  # (N, J)
        log_v, log_miss = self.log_visibility(r, b)
        ll = np.zeros(n)
        assoc = np.zeros(r.shape, bool)
        if k:
            dr = det.range[None, :, None] - r[:, None, :]  # (N, K, J)
            db = _wrap(det.bearing[None, :, None] - b[:, None, :])
            lc = self.log_confusion[self.catalog.cls[idx]][:, det.cls].T  # (K, J)
            m = lc[None] + _log_normal(dr, c.sigma_range) + _log_normal(db, self.sigma_b) + log_v[:, None, :]
            gated = (np.abs(dr) <= c.gate_sigma * c.sigma_range) & (np.abs(db) <= c.gate_sigma * self.sigma_b)
            # associating detection k with object j replaces k's clutter term and j's missed-object
            # term by the match: a pair pays off when m - log(1 - v_j) beats clutter
            g = m - log_miss[:, None, :]
            g = np.where(gated & (g > self.log_clutter), g, -np.inf)
            ll += k * self.log_clutter
            ll, assoc = _associate(g, ll, self.log_clutter)
        ll += log_miss.sum(axis=1)  # every object missed, less what the association took back
        return ll / c.temperature


def _associate(m: np.ndarray, ll: np.ndarray, log_clutter: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy one-to-one association per particle of K detections with J objects.

    m : (N, K, J) association gains (the match log-likelihood less the object's missed term), -inf
    where a pair is gated out or no better than clutter; ll : (N,) starting from every detection as
    clutter. Each round takes every particle's best
    remaining pair, swaps that detection's clutter term for it and removes the detection's row and
    the object's column, so no object explains two detections. At most min(K, J) rounds, each
    vectorized over particles. Returns ll and which objects were associated (N, J).
    """
    n, k, j = m.shape
    m = m.copy()
    rows = np.arange(n)
    assoc = np.zeros((n, j), bool)
    for _ in range(min(k, j)):
        flat = m.reshape(n, k * j)
        pick = flat.argmax(axis=1)
        val = flat[rows, pick]
        ok = np.isfinite(val)
        if not ok.any():
            break
        r, kk, jj = rows[ok], pick[ok] // j, pick[ok] % j
        ll[r] += val[ok] - log_clutter
        assoc[r, jj] = True
        m[r, kk, :] = -np.inf
        m[r, :, jj] = -np.inf
    return ll, assoc


# --------------------------------------------------------------------------- geometric baseline
@dataclass
class ScannerConfig:
    """A simulated range scanner (e.g. a mechanically scanned or multibeam sonar)."""

    n_beams: int = 48  # ranges per scan
    fov_deg: float = 120.0  # the scanner's field of view (deg); 360: beams evenly around, else evenly over +-fov/2
    max_range: float = 15.0  # m, reading of a beam that hits nothing
    sigma_range: float = 0.1  # m
    p_random: float = 0.02  # a beam returns a uniform random range
    p_dropout: float = 0.02  # a beam returns max_range

    def validate(self) -> None:
        if self.n_beams < 1:
            raise ConfigError(f"scanner.n_beams: got {self.n_beams}, expected >= 1")
        if not 0 < self.fov_deg <= 360:
            raise ConfigError(f"scanner.fov_deg: got {self.fov_deg}, expected (0, 360]")
        if self.max_range <= 0 or self.sigma_range < 0:
            raise ConfigError("scanner.max_range must be > 0 and scanner.sigma_range >= 0")
        if not (0 <= self.p_random and 0 <= self.p_dropout and self.p_random + self.p_dropout <= 1):
            raise ConfigError("scanner.p_random/p_dropout: expected >= 0 with a sum <= 1")

    def beam_angles(self) -> np.ndarray:
        """(M,) beam directions relative to forward (rad, clockwise +)."""
        if self.fov_deg >= 360:
            return -np.pi + 2 * np.pi * np.arange(self.n_beams) / self.n_beams
        h = math.radians(self.fov_deg) / 2
        return np.linspace(-h, h, self.n_beams) if self.n_beams > 1 else np.zeros(1)


class RangeScanner:
    """Simulates a scan (M,) of ranges (m) from a true pose by analytic ray casting."""

    def __init__(self, prims: Primitives, cfg: ScannerConfig | None = None):
        self.prims = prims
        self.cfg = cfg or ScannerConfig()
        self.cfg.validate()
        self.angles = self.cfg.beam_angles()

    def expected(self, states: np.ndarray, prims: Primitives | None = None, chunk: int = DEFAULT_CHUNK) -> np.ndarray:
        """(N, M) noise-free ranges from poses (N, 3)."""
        return cast_rays(states[:, :2], states[:, 2:3] + self.angles[None], self.prims if prims is None else prims,
                         self.cfg.max_range, chunk)

    def scan(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        c = self.cfg
        z = self.expected(np.asarray(pose, float)[None])[0]
        hit = z < c.max_range
        z = np.where(hit, np.clip(z + c.sigma_range * rng.standard_normal(z.size), 0.0, c.max_range), z)
        u = rng.random(z.size)
        z = np.where(u < c.p_random, rng.uniform(0.0, c.max_range, z.size), z)
        return np.where((u >= c.p_random) & (u < c.p_random + c.p_dropout), c.max_range, z)


@dataclass
class ScanLikelihoodConfig:
    """Per-beam mixture likelihood of the geometric baseline."""

    sigma_range: float = 0.15  # m
    w_hit: float = 0.9  # mixture weight of the Gaussian around the expected range
    w_random: float = 0.05  # uniform over [0, max_range]
    w_max: float = 0.05  # point mass at max_range
    max_tolerance: float = 1e-6  # m: a reading >= max_range - this counts as a max-range return
    temperature: float = 1.0  # log-likelihood is divided by this
    chunk: int = DEFAULT_CHUNK  # particles x beams x primitives per ray-casting block

    def validate(self) -> None:
        if self.sigma_range <= 0 or self.temperature <= 0 or self.max_tolerance < 0:
            raise ConfigError("scan.sigma_range and scan.temperature must be > 0, scan.max_tolerance >= 0")
        ws = (self.w_hit, self.w_random, self.w_max)
        if min(ws) < 0 or abs(sum(ws) - 1) > 1e-9 or self.w_random <= 0:
            raise ConfigError(f"scan.w_hit/w_random/w_max: got {ws}, expected >= 0 summing to 1 with w_random > 0")
        if self.chunk < 1:
            raise ConfigError(f"scan.chunk: got {self.chunk}, expected >= 1")


class ScanSensorModel:
    """Geometric likelihood of a scan (M,) of ranges against the catalog's primitives."""

    def __init__(self, scanner: RangeScanner, cfg: ScanLikelihoodConfig | None = None):
        self.scanner = scanner
        self.cfg = cfg or ScanLikelihoodConfig()
        self.cfg.validate()
        p = scanner.prims
        self._cbox = np.concatenate([p.circles[:, :2] - p.circles[:, 2:3], p.circles[:, :2] + p.circles[:, 2:3]], 1)
        s = p.segments
        self._sbox = np.stack([np.minimum(s[:, 0], s[:, 2]), np.minimum(s[:, 1], s[:, 3]),
                               np.maximum(s[:, 0], s[:, 2]), np.maximum(s[:, 1], s[:, 3])], 1)

    def nearby(self, states: np.ndarray) -> Primitives:
        """The primitives whose bounding box meets the cloud's bounding box grown by max_range."""
        x0, y0, x1, y1 = _cloud_box(states, self.scanner.cfg.max_range)

        def meets(bx: np.ndarray) -> np.ndarray:
            return (bx[:, 2] >= x0) & (bx[:, 0] <= x1) & (bx[:, 3] >= y0) & (bx[:, 1] <= y1)

        p = self.scanner.prims
        c, s = meets(self._cbox), meets(self._sbox)
        return Primitives(p.circles[c], p.circle_obj[c], p.segments[s], p.segment_obj[s])

    def log_likelihood(self, states: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """(N,) log p(scan | pose) for states (N, 3) and a scan (M,) of ranges (m)."""
        c = self.cfg
        rmax = self.scanner.cfg.max_range
        z_exp = self.scanner.expected(states, self.nearby(states), c.chunk)  # (N, M)
        z = np.asarray(ranges, float)[None, :]
        is_max = (z >= rmax - c.max_tolerance).astype(float)
        p = (c.w_hit * np.exp(_log_normal(z - z_exp, c.sigma_range)) + c.w_random / rmax + c.w_max * is_max)
        return np.log(p).sum(axis=1) / c.temperature

"""Run SWA-PF over a flight: map fit, initialization, one filter step per frame, outputs.

``Localizer`` wires the pieces (distance map, observation sampling, sensor, motion, filter,
initial/recovery sampler); ``OnlineLocalizer`` runs one frame at a time with the convergence monitor and
the track search (a live stream), and ``localize_flight`` drives it over a flight's label frames and telemetry.
Telemetry row k carries the motion from frame k to frame k+1 (velocities of row k over
dt = t[k+1] - t[k], the convention of :func:`localize.camera.integrate_odometry`).
"""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from localize.camera import integrate_odometry
from localize.compass import CompassSensorModel
from localize.estimate import OdometryConsistency
from localize.filter import ParticleFilter, StepResult, temper
from localize.formats import Camera, SemanticMap, Telemetry, Trajectory, wrap_angle
from localize.motion import Control, MotionModel
from localize.particles import ParticleSet
from localize.resample import systematic
from localize.swapf.config import LocalizeConfig
from localize.swapf.convergence import ConvergenceMonitor
from localize.swapf.descriptor import RingIndex
from localize.swapf.distance_map import DistanceMap
from localize.swapf.labelfit import chance_xy, label_fit
from localize.swapf.observation import (SemanticObservation, check_label_frame, class_coefficients, make_observation,
                                        precision_from_confusion, read_confusion)
from localize.swapf.search import TrackSearch
from localize.swapf.sensor import SemanticSensorModel
from localize.taxonomy import IGNORE, mapping_lut


@dataclass
class FrameRecord:
    """Per-frame diagnostics (the rows of diagnostics.csv)."""

    frame: int
    t: float
    ess: float
    particles: int
    resampled: bool
    injected: int  # particles from recovery, reseeding, exploration around an unconfirmed estimate or re-localization
    converged: bool
    spread_m: float
    evidence: float  # the look-alike evidence (nats, convergence.evidence_decay EMA)
    window_margin: float  # the multi-frame margin (nats) on frames where it was computed, else NaN
    search_margin: float  # the track search's best-track margin (nats) on frames it scored, else NaN
    cluster_weight: float
    n_clusters: int
    degenerate: bool
    predict_only: bool
    step_ms: float
    #: the labels' fit at the estimate (kappa against chance, :mod:`localize.swapf.labelfit`) on the converged
    #: frames it was measured on (every convergence.label_fit_every-th), else NaN
    label_fit: float = float("nan")
    #: confirmed by the look-alike test but reported not converged: the labels barely fit the map there
    #: (convergence.label_fit_withhold)
    label_fit_withheld: bool = False
    #: the std (m) added to x and y for the estimate's disagreement with its own recent, dead-reckoned past
    #: (convergence.consistency_frames; :class:`localize.estimate.OdometryConsistency`), in std_xy and the ellipse
    consistency_m: float = 0.0


@dataclass
class LocalizationResult:
    trajectory: Trajectory
    records: list[FrameRecord]
    covariances: np.ndarray  # (T, 4, 4)
    snapshots: dict[int, np.ndarray] = field(default_factory=dict)  # frame -> (M, 4) particles
    fit_seconds: float = 0.0
    total_seconds: float = 0.0
    #: per map class: the samples' coefficient (class_alpha x reliability) and the reliability it came from
    class_coefficients: dict[str, float] = field(default_factory=dict)
    class_reliability: dict[str, float] = field(default_factory=dict)
    #: whether the exhaustive track search ran (search.enabled needs a measured altitude: off without one)
    track_search: bool = False


def check_setup(smap: SemanticMap, cfg: LocalizeConfig, map_name: Optional[str] = None
                ) -> tuple[np.ndarray, dict[str, float], np.ndarray]:
    """What a config needs of a map, checked without fitting anything (a pipeline runs it before its long
    stages): the class mapping, the reliability from ``observation.confusion``, the per-class coefficients,
    ``init.margin_m`` and the start prior. ``map_name``: the map's file, which the mapping's error names.
    Returns (UAV -> map class lookup, reliability, coefficients)."""
    lut = mapping_lut(cfg.uav_classes, smap.classes, cfg.mapping, source="config mapping (UAV class -> map class)"
                      + (f" against the classes of {map_name}" if map_name else ""))
    oc = cfg.observation
    reliability = dict(oc.class_reliability)
    if oc.confusion:
        names, cm = read_confusion(oc.confusion)
        resolved = {n: (smap.classes[lut[i]] if lut[i] != IGNORE else None) for i, n in enumerate(cfg.uav_classes)}
        prior = None
        if oc.confusion_prior == "map":  # the flight's area: the map's known pixels
            counts = np.bincount(smap.labels[smap.labels != IGNORE].ravel(), minlength=len(smap.classes))[:len(smap.classes)]
            prior = counts / max(1, counts.sum())
        reliability = precision_from_confusion(names, cm, resolved, smap.classes, source=str(oc.confusion), prior=prior)
    alpha = class_coefficients(oc, smap.classes, cfg.sensor.floor, reliability)
    counted = sorted({smap.classes[c] for c in lut[lut != IGNORE] if alpha[c] > 0})
    if not counted:  # every frame would be a predict-only step, without a word
        raise ValueError("mapping / observation: no UAV class maps to a map class whose samples weigh anything (the "
                         "mapping sends every class to null, or class_alpha / the class reliability is 0 for every "
                         "mapped class); expected at least one class that counts")
    h, w = smap.labels.shape
    if 2 * cfg.init.margin_m >= min(h, w) * smap.meters_per_pixel:
        raise ValueError(f"init.margin_m: got {cfg.init.margin_m} m, expected less than half the map's smaller side "
                         f"({0.5 * min(h, w) * smap.meters_per_pixel:g} m)")
    start_position(smap, cfg.init)
    return lut, reliability, alpha


class Localizer:
    """SWA-PF on one semantic map for one camera."""

    def __init__(self, smap: SemanticMap, cam: Camera, cfg: LocalizeConfig, rng: np.random.Generator,
                 has_alt: bool = False):
        cfg.validate()
        self.smap, self.cam, self.cfg, self.rng = smap, cam, cfg, rng
        self.lut, self.reliability, self.alpha = check_setup(smap, cfg)
        self.use_alt = has_alt and cfg.use_telemetry_alt
        #: the start prior (init.start_*): its position in map metres (init.start_xy_m or init.start_lonlat) or
        #: None; it holds until the first confirmation (``prior_active``); ``_start_disp`` is the flight since
        #: the start as odometry gives it, (x, y, yaw) from a start at the origin with yaw 0, and
        #: ``_start_var`` the variances (m^2 per axis, rad^2) the motion model's noise adds to it on the way
        self.start_xy = start_position(smap, cfg.init)
        self.prior_active = cfg.init.has_start_prior
        self._start_disp = np.zeros(3)
        self._start_var = np.zeros(2)
        self._ids_checked = 0  # the first label frames are checked for ids past the UAV classes
        alt_max = cfg.motion.alt_max
        # pad the distance planes by the largest footprint radius so the hot loop rarely bounds-checks
        half_diag_px = 0.5 * math.hypot(cam.width, cam.height)
        pad = int(math.ceil(half_diag_px * float(cam.meters_per_pixel(alt_max)) / smap.meters_per_pixel)) + 2
        pad = min(pad, 1024)
        self._chance: Optional[np.ndarray] = None  # the label-fit check's fixed poses (labelfit.chance_xy), made at first use
        self.dmap = DistanceMap.fit(smap, cfg.sensor.distance_cap_px, pad,
                                    with_labels=cfg.sensor.likelihood == "gaussian" and cfg.sensor.reverse_weight > 0)
        self.sensor = SemanticSensorModel(self.dmap, cam, cfg.sensor)
        sensors = {"semantic": self.sensor}
        if cfg.use_compass:
            sensors["compass"] = CompassSensorModel(cfg.compass_sigma_deg)
        self.motion = MotionModel(cfg.motion)
        self.pf = ParticleFilter(self.motion, sensors, cfg.filter, rng, angle_dim=3, sampler=self._recovery_sampler)
        self._class_pixels_cache: Optional[list[np.ndarray]] = None  # built on first use (init.mode central)
        self._alt_now: Optional[float] = None
        self._heading_now: Optional[float] = None  # this frame's compass heading (use_compass), for log_likelihood
        self._last_mapped: Optional[np.ndarray] = None
        self._ring_scores: Optional[tuple] = None  # (mapped frame, key, best, layer): _ring_positions' last scores
        self._rivals: Optional[np.ndarray] = None  # the best look-alikes of the last probe (convergence.probe_rivals)
        self._rival_ref: Optional[np.ndarray] = None  # the estimate when they were kept
        #: the map classes a frame can show (those the mapping produces): the ring descriptor's and the
        #: reverse term's classes
        self._mapped_classes = np.zeros(len(smap.classes), bool)
        self._mapped_classes[np.unique(self.lut[self.lut != IGNORE])] = True
        self.rings: Optional[RingIndex] = None
        if cfg.init.mode == "rings":
            t0 = time.perf_counter()
            self.rings = RingIndex.fit(smap, cfg.init.grid_m, cfg.init.ring_edges_m, self._mapped_classes)
            self.rings_fit_seconds = time.perf_counter() - t0
        #: the exhaustive track search (search.enabled, with a measured altitude: it sets the frame's scale)
        self.search: Optional[TrackSearch] = None
        self.search_fit_seconds = 0.0
        if cfg.search.enabled and not self.use_alt:
            warnings.warn("search.enabled: the track search needs a measured altitude (an 'alt' column in the "
                          "telemetry and use_telemetry_alt: true), which sets each frame's scale on the map; it is "
                          "off for this flight", stacklevel=2)
        if cfg.search.enabled and self.use_alt:
            t0 = time.perf_counter()
            sc = cfg.sensor
            self.search = TrackSearch(self.dmap, self.sensor.gsd_per_alt, sc.floor, sc.out_of_map_cost, sc.temperature,
                                      cfg.search)
            self.search_fit_seconds = time.perf_counter() - t0

    # ------------------------------------------------------------------ sampling poses
    @property
    def _class_pixels(self) -> list[np.ndarray]:
        """Flat pixel indices of each map class (for the central-class initialization)."""
        if self._class_pixels_cache is None:
            flat = self.smap.labels.ravel()
            self._class_pixels_cache = [np.flatnonzero(flat == c).astype(np.int32) for c in range(len(self.smap.classes))]
        return self._class_pixels_cache

    @property
    def fit_seconds(self) -> float:
        return self.dmap.fit_seconds + getattr(self, "rings_fit_seconds", 0.0) + self.search_fit_seconds

    def _alt_layers(self) -> np.ndarray:
        lo, hi = self.cfg.motion.alt_min, self.cfg.motion.alt_max
        L = self.cfg.init.alt_layers
        return lo + (np.arange(L) + 0.5) * (hi - lo) / L

    def sample_poses(self, n: int, rng: np.random.Generator, obs: Optional[SemanticObservation]) -> np.ndarray:
        """n poses (n, 4): semantic-aligned positions (or uniform), uniform yaw, layered or measured altitude."""
        ic = self.cfg.init
        mc = self.cfg.motion
        mpp = self.smap.meters_per_pixel
        h, w = self.smap.labels.shape
        lo, hi = mc.alt_min, mc.alt_max
        measured = self.use_alt and self._alt_now is not None
        layer_h = (hi - lo) / ic.alt_layers
        if measured:
            alt = self._alt_now + mc.sigma_alt_meas * rng.standard_normal(n)
        else:
            alt = lo + (np.arange(n) % ic.alt_layers + rng.random(n)) * layer_h
        n_sem = int(round(ic.semantic_fraction * n)) if obs is not None else 0
        xy = np.empty((n, 2))
        if n_sem and ic.mode == "rings" and self._last_mapped is not None:
            xy[:n_sem], alt_sem = self._ring_positions(n_sem, rng, measured)
            if alt_sem is not None:
                alt[:n_sem] = alt_sem + (rng.random(n_sem) - 0.5) * layer_h
        elif n_sem and ic.mode == "central" and obs.central_class >= 0 and self._class_pixels[obs.central_class].size:
            pool = self._class_pixels[obs.central_class]
            pick = pool[rng.integers(0, pool.size, n_sem)]
            r, c = np.divmod(pick.astype(np.int64), w)
            xy[:n_sem, 0] = (c + rng.random(n_sem)) * mpp
            xy[:n_sem, 1] = (r + rng.random(n_sem)) * mpp
        else:
            n_sem = 0
        m = ic.margin_m
        xy[n_sem:, 0] = rng.uniform(m, w * mpp - m, n - n_sem)
        xy[n_sem:, 1] = rng.uniform(m, h * mpp - m, n - n_sem)
        yaw = rng.uniform(-np.pi, np.pi, n)
        # the prior range bounds an estimated altitude; a measured one stays as measured (as in the motion model)
        alt = np.maximum(alt, 1.0) if measured else np.clip(alt, lo, hi)
        out = np.column_stack([xy, alt, yaw])
        return out[rng.permutation(n)]

    def _ring_positions(self, n: int, rng: np.random.Generator, measured: bool, alt: Optional[float] = None):
        """Positions from the best ring-descriptor matches; with unknown altitude, per-cell best layer."""
        if alt is not None:
            alts, measured = np.array([alt]), True
        else:
            alts = np.array([self._alt_now]) if measured else self._alt_layers()
        # scored once per frame and set of altitudes: the probes, the reseeding and the search of one frame
        # ask again, and each pass is over the whole map's grid (its cost grows with the map's area)
        key = (tuple(float(a) for a in alts), self._mapped_classes.tobytes())
        c = self._ring_scores
        if c is not None and c[0] is self._last_mapped and c[1] == key:
            best, best_layer = c[2], c[3]
        else:
            descs = [self.rings.frame_descriptor(self._last_mapped, self.cam, float(a)) for a in alts]
            best, best_layer = self.rings.best_score(np.stack([d[0] for d in descs]), np.stack([d[1] for d in descs]),
                                                     self._mapped_classes)
            self._ring_scores = (self._last_mapped, key, best, best_layer)
        if not np.isfinite(best).any():  # frame too small at every altitude: fall back to uniform
            w_m, h_m = self.rings.map_shape_m
            return np.column_stack([rng.uniform(0, w_m, n), rng.uniform(0, h_m, n)]), None
        ic = self.cfg.init
        xy = self.rings.sample(n, best, rng, ic.top_fraction, ic.focus, ic.focus_fraction)
        if measured:
            return xy, None
        cw, ch = self.rings.cell_m
        r = np.minimum((xy[:, 1] / ch).astype(int), best.shape[0] - 1)
        c = np.minimum((xy[:, 0] / cw).astype(int), best.shape[1] - 1)
        return xy, alts[best_layer[r, c]]

    def relocalize(self, obs: SemanticObservation, keep_weight: float = 0.5) -> int:
        """Lost: pool the current particles (prior weight ``keep_weight``) with oversample x N fresh
        candidates (the rest): ``convergence.relocalize_rival_fraction`` of them around the kept
        look-alikes that just beat the estimate, the others from ``fresh_poses`` (yaw-searched and
        proposal poses, as when reseeding); weigh the pool on this frame (tempered), resample N. Returns
        how many of the N are fresh candidates.

        A principled global re-localization after a kidnapping: the old hypothesis is kept, not
        discarded, so a false alarm costs little.
        """
        n = self.pf.particles.n
        m = n * self.cfg.init.oversample
        rivals = self._rivals  # the look-alikes that just beat the estimate: candidates first of all
        self.reset_rivals()
        self.adapt_likelihood(None)  # broad likelihood again (AMCL's averages restart): the cloud is about to spread
        cand = self.fresh_poses(m, self.rng, obs)
        cc = self.cfg.convergence
        if rivals is not None and rivals.shape[0] and cc.relocalize_rival_fraction > 0:
            # that fraction of the candidates spread around the rivals (in front of fresh_poses' searched share)
            k = max(1, int(cc.relocalize_rival_fraction * m) // rivals.shape[0])
            near = self._jittered(np.repeat(rivals, k, axis=0), cc.relocalize_rival_xy_m, cc.relocalize_rival_yaw_deg)
            cand[: near.shape[0]] = near
        # the cloud as predicted for this frame, before the filter weighed it with this frame: so the
        # likelihood below counts once for old and new particles alike
        old = self.pf.predicted if self.pf.predicted is not None else self.pf.particles
        states = np.vstack([old.states, cand])
        prior = np.concatenate([np.log(keep_weight) + old.log_w, np.full(m, np.log1p(-keep_weight) - np.log(m))])
        ll = self.log_likelihood(states, obs)
        if self.cfg.filter.tempering_ess > 0:
            ll = ll * temper(prior, ll, self.cfg.filter.tempering_ess * n / states.shape[0])
        lw = prior + ll
        w = np.exp(lw - lw.max())
        idx = systematic(w / w.sum(), n, self.rng)
        self.pf.particles = ParticleSet.uniform(states[idx])
        return int((idx >= old.n).sum())  # the fresh candidates kept (the diagnostics' 'injected')

    def label_fit(self, pose: np.ndarray, obs: SemanticObservation, tol_px: float) -> float:
        """How much better than chance the frame's labels agree with the map at ``pose``
        (:func:`localize.swapf.labelfit.label_fit`; its fixed chance poses made once)."""
        if self._chance is None:
            self._chance = chance_xy(self.dmap)
        return label_fit(self.dmap, self.sensor.gsd_per_alt, pose, obs, tol_px, self._chance)

    def estimate_fit(self, est, obs: SemanticObservation) -> float:
        """The log-likelihood of this frame at the estimate: the best of its mean and the 16 heaviest
        particles within ``convergence.probe_exclusion_m`` of it (17 poses: cheap enough for every frame).

        Only particles near the estimate: a heavy particle of another cluster is a look-alike (the probe
        counts it as one), and its fit would hide the estimate's own drop (a kidnapping)."""
        p = self.pf.particles
        near = np.flatnonzero(np.hypot(p.states[:, 0] - est.mean[0], p.states[:, 1] - est.mean[1])
                              <= self.cfg.convergence.probe_exclusion_m)
        top = p.states[near[np.argsort(p.log_w[near])[-16:]]]
        return float(self.log_likelihood(np.vstack([est.mean[None], top]), obs).max())

    def probe_margin(self, est, obs: SemanticObservation, rng: np.random.Generator) -> tuple[float, float]:
        """(margin, fit): log-likelihood margin (nats) of the estimate over the best look-alike pose
        elsewhere, and the estimate's own log-likelihood."""
        cc = self.cfg.convergence
        alt = float(est.mean[2])
        h, w = self.smap.labels.shape
        mpp = self.smap.meters_per_pixel
        measured = self.use_alt and self._alt_now is not None
        if self.prior_active and self.start_xy is not None:
            # the start prior holds: a look-alike is a rival only where the vehicle can be
            pp = self.prior_poses(cc.probe_positions, rng, obs)
            xy, alts = pp[:, :2], np.full(pp.shape[0], alt)
            if not measured:
                xy, alts = np.vstack([xy, xy]), np.concatenate([alts, pp[:, 2]])
        elif self.rings is not None and self._last_mapped is not None:
            xy, _ = self._ring_positions(cc.probe_positions, rng, True, alt=alt)
            alts = np.full(xy.shape[0], alt)
            if not measured:
                # altitude unknown: a look-alike may see the frame at another scale (a low, small
                # footprint elsewhere): probe as many places again, each at its best-matching layer
                xy2, alt2 = self._ring_positions(cc.probe_positions, rng, False)
                xy = np.vstack([xy, xy2])
                alts = np.concatenate([alts, alt2 if alt2 is not None else np.full(xy2.shape[0], alt)])
        else:
            xy = np.column_stack([rng.uniform(0, w * mpp, cc.probe_positions), rng.uniform(0, h * mpp, cc.probe_positions)])
            alts = np.full(xy.shape[0], alt)
        far = np.hypot(xy[:, 0] - est.mean[0], xy[:, 1] - est.mean[1]) > cc.probe_exclusion_m
        xy, alts = xy[far], alts[far]
        p = self.pf.particles
        fit = self.estimate_fit(est, obs)
        probes = _yaw_grid(xy, alts, cc.probe_yaws, rng)
        # the filter's own hypotheses elsewhere (other clusters) are locally refined look-alikes
        away = np.flatnonzero(np.hypot(p.states[:, 0] - est.mean[0], p.states[:, 1] - est.mean[1]) > cc.probe_exclusion_m)
        if away.size:
            probes = np.vstack([probes, p.states[rng.choice(away, size=min(away.size, cc.probe_own), replace=False)]])
        rivals = self._moved_rivals(est)
        if rivals is not None:
            far_r = np.hypot(rivals[:, 0] - est.mean[0], rivals[:, 1] - est.mean[1]) > cc.probe_exclusion_m
            probes = np.vstack([probes, rivals[far_r]])
        if probes.shape[0] == 0:  # every look-alike is the estimate itself
            return float("inf"), fit
        ll = self.log_likelihood(probes, obs)
        if cc.probe_rivals > 0:
            # the best look-alikes stay probes, moved with the estimate's motion: a rival found once
            # keeps being compared, instead of depending on this frame's random draw
            self._rivals = probes[np.argsort(ll)[-cc.probe_rivals:]].copy()
            self._rival_ref = est.mean.copy()
        return fit - float(ll.max()), fit

    def inject_around(self, centres: np.ndarray, fraction: float, sd_xy_m: float, sd_yaw_deg: float,
                      weight: float) -> int:
        """Replace ``fraction`` of the particles by poses spread around ``centres`` (M, 4) (Gaussian
        position and yaw noise, the centres' altitude), holding total prior weight ``weight``; the rest
        are resampled from the current weights and hold the remainder. Returns how many were drawn.

        The filter's next frames decide between the cloud and the injected hypotheses.
        """
        p = self.pf.particles
        n = p.n
        k = int(round(fraction * n))
        if k < 1 or centres.shape[0] == 0 or k >= n:
            return 0
        new = self._jittered(centres[self.rng.integers(0, centres.shape[0], k)], sd_xy_m, sd_yaw_deg)
        keep = p.states[systematic(p.weights, n - k, self.rng)]
        log_w = np.concatenate([np.full(n - k, np.log1p(-weight) - np.log(n - k)), np.full(k, np.log(weight) - np.log(k))])
        self.pf.particles = ParticleSet(np.ascontiguousarray(np.vstack([keep, new])), log_w)
        return k

    def _jittered(self, poses: np.ndarray, sd_xy_m: float, sd_yaw_deg: float) -> np.ndarray:
        """A copy of ``poses`` (M, 4) with Gaussian position and yaw noise (altitude kept)."""
        out = poses.copy()
        out[:, :2] += self.rng.normal(0.0, sd_xy_m, (out.shape[0], 2))
        out[:, 3] = wrap_angle(out[:, 3] + self.rng.normal(0.0, math.radians(sd_yaw_deg), out.shape[0]))
        return out

    def _moved_rivals(self, est) -> Optional[np.ndarray]:
        """The kept rivals moved by the estimate's displacement since they were kept, each in its own
        heading (the same body-frame motion), or None."""
        if self._rivals is None:
            return None
        return self.move_like(self._rivals, self._rival_ref, est.mean)

    def move_like(self, poses: np.ndarray, ref: np.ndarray, now: np.ndarray) -> np.ndarray:
        """``poses`` (M, 4) moved as the estimate moved from ``ref`` to ``now`` (4,), each in its own
        heading: the same body-frame displacement, yaw change and altitude change (also backwards in
        time, with ``now`` an earlier estimate)."""
        d = now[:2] - ref[:2]
        rot = poses[:, 3] - ref[3]
        out = poses.copy()
        out[:, 0] += np.cos(rot) * d[0] - np.sin(rot) * d[1]
        out[:, 1] += np.sin(rot) * d[0] + np.cos(rot) * d[1]
        a = out[:, 2] + now[2] - ref[2]
        out[:, 2] = np.maximum(a, 1.0) if self.use_alt else np.clip(a, self.cfg.motion.alt_min, self.cfg.motion.alt_max)
        out[:, 3] = wrap_angle(out[:, 3] + (now[3] - ref[3]))
        return out

    def log_likelihood(self, states: np.ndarray, obs: SemanticObservation) -> np.ndarray:
        """(N,) log-likelihood of ``states`` on this frame, as the filter's step weighs them: the semantic
        term, plus the compass's when ``use_compass`` (so that the localizer's own proposals, probes and
        re-localizations do not spend particles, or count look-alikes, at headings the compass rules out)."""
        ll = self.sensor.log_likelihood(states, obs)
        compass = self.pf.sensors.get("compass")
        if compass is not None and self._heading_now is not None:
            ll = ll + compass.log_likelihood(states, self._heading_now)
        return ll

    def refine(self, poses: np.ndarray, obs: SemanticObservation, n: int, sd_xy_m: float, sd_yaw_deg: float) -> np.ndarray:
        """Each of ``poses`` (M, 4) replaced by the best of itself and ``n`` jittered copies on ``obs``
        (a probe's yaw step is coarse; a look-alike is judged at its best nearby pose)."""
        if n < 1 or poses.shape[0] == 0:
            return poses
        m = poses.shape[0]
        # (m, n + 1): each pose, then its n jittered copies
        cand = np.concatenate([poses[:, None], self._jittered(np.repeat(poses, n, axis=0), sd_xy_m, sd_yaw_deg).reshape(m, n, 4)], 1)
        ll = self.log_likelihood(cand.reshape(-1, 4), obs).reshape(m, n + 1)
        return cand[np.arange(m), ll.argmax(1)]

    def rivals(self) -> Optional[np.ndarray]:
        """The look-alikes kept by the last probe (M, 4), as they were on that frame, or None."""
        return self._rivals

    def reset_rivals(self) -> None:
        """Forget the kept look-alikes (the estimate jumped or spread: its motion no longer moves them)."""
        self._rivals = None

    def adapt_likelihood(self, spread_m: Optional[float]) -> float:
        """Set the likelihood's width from the cloud's spread (coarse to fine, ``SemanticSensorModel.adapt``).

        A new width puts the log-likelihood on another scale, so AMCL's averages (``filter.recovery``)
        start again: compared across widths, a sharper likelihood would read as a lost vehicle.
        """
        before = self.sensor.sigma
        sigma = self.sensor.adapt(spread_m)
        if sigma != before:
            self.pf.reset_recovery()
        return sigma

    def _recovery_sampler(self, n, rng, observations):
        """Fresh poses for the filter's injection (reseeding while spread, AMCL recovery)."""
        return self.fresh_poses(n, rng, observations.get("semantic"))

    def fresh_poses(self, n: int, rng: np.random.Generator, obs: Optional[SemanticObservation]) -> np.ndarray:
        """n fresh poses (n, 4) for the start, reseeding, recovery and re-localization: the last share
        ``convergence.reseed_search_fraction`` around yaw-searched candidates (``searched_poses``), the
        rest from the proposal (``sample_poses``); while the start prior holds, mostly where it puts the
        vehicle (``_with_prior``)."""
        if self.prior_active:
            return self._with_prior(self._map_fresh_poses(n, rng, obs), rng, obs)
        return self._map_fresh_poses(n, rng, obs)

    def _map_fresh_poses(self, n: int, rng: np.random.Generator, obs: Optional[SemanticObservation]) -> np.ndarray:
        out = self.sample_poses(n, rng, obs)
        cc = self.cfg.convergence
        k = int(round(cc.reseed_search_fraction * n))
        if k and obs is not None and cc.reseed_search_positions > 0:
            best = self.searched_poses(obs, rng, cc.reseed_search_positions, cc.reseed_search_best)
            if best is not None:
                out[n - k:] = self._jittered(best[rng.integers(0, best.shape[0], k)], cc.relocalize_rival_xy_m,
                                             cc.relocalize_rival_yaw_deg)
        return out

    def searched_poses(self, obs: SemanticObservation, rng: np.random.Generator, n_positions: int,
                       n_best: int) -> Optional[np.ndarray]:
        """The ``n_best`` poses (n_best, 4) of ``n_positions`` ring-proposal places x ``probe_yaws`` yaws on
        this frame, each refined locally (``window_refine``); None without the ring index.

        The proposal ranks places by yaw-free ring statistics; the yaw search then finds which of them
        the frame fits, and at what heading."""
        if self.rings is None or self._last_mapped is None:
            return None
        measured = self.use_alt and self._alt_now is not None
        xy, alt = self._ring_positions(n_positions, rng, measured)
        if alt is not None:
            alts = alt
        elif measured:
            alts = np.full(xy.shape[0], self._alt_now)
        else:  # altitude unknown and no usable ring match (uniform places): every layer in turn
            layers = self._alt_layers()
            alts = layers[np.arange(xy.shape[0]) % layers.size]
        return self._yaw_searched(xy, alts, obs, rng, n_best)

    def _yaw_searched(self, xy: np.ndarray, alts: np.ndarray, obs: SemanticObservation, rng: np.random.Generator,
                      n_best: int) -> np.ndarray:
        """The ``n_best`` poses of places ``xy`` (M, 2) at ``alts`` x ``probe_yaws`` yaws on this frame, each
        refined locally (``window_refine``)."""
        cc = self.cfg.convergence
        cand = _yaw_grid(xy, alts, cc.probe_yaws, rng)
        ll = self.log_likelihood(cand, obs)
        best = cand[np.argsort(ll)[-n_best:]]
        return self.refine(best, obs, cc.window_refine, cc.window_refine_xy_m, cc.window_refine_yaw_deg)

    # ------------------------------------------------------------------ observations
    def observe(self, uav_labels: np.ndarray) -> Optional[SemanticObservation]:
        check_label_frame(uav_labels, self.cam)
        if self._ids_checked < 3:
            # the first frames: ids past the UAV classes (and not 255) count as unknown, which a wrong
            # class list or a segmenter of another taxonomy would do to every frame, silently
            self._ids_checked += 1
            n = len(self.cfg.uav_classes)
            odd = uav_labels[(uav_labels >= n) & (uav_labels != IGNORE)]
            if odd.size:
                self._ids_checked = 3
                warnings.warn(f"label frame: {odd.size} pixel(s) hold ids {sorted(set(np.unique(odd).tolist()))[:6]} "
                              f"past the {n} UAV classes {list(self.cfg.uav_classes)} (0..{n - 1}, 255 = unknown): "
                              "they count as unknown", stacklevel=2)
        self._last_mapped = self.lut[uav_labels] if self.rings is not None else None
        return make_observation(uav_labels, self.lut, len(self.smap.classes), self.cam, self.cfg.observation,
                                self.rng, self.smap.classes, self._mapped_classes if self.sensor.uses_reverse else None,
                                self.alpha)

    def start(self, uav_labels: np.ndarray, alt: Optional[float] = None) -> SemanticObservation | None:
        """Initialize from the first frame: oversampled candidates weighed by it, resampled to N."""
        self._alt_now = alt
        obs = self.observe(uav_labels)
        n = self.cfg.filter.n_particles
        m = n * self.cfg.init.oversample
        cand = self.sample_poses(m, self.rng, obs)
        if self.prior_active:
            cand = self._with_prior(cand, self.rng, obs)
        if obs is not None:  # weigh the first frame (also at oversample 1: plain SIR, N from N)
            ll = self.log_likelihood(cand, obs)
            lw0 = np.full(m, -np.log(m))
            if self.cfg.filter.tempering_ess > 0:
                ll = ll * temper(lw0, ll, self.cfg.filter.tempering_ess * n / m)
            w = np.exp(ll - ll.max())
            prior = cand
            cand = cand[self.pf.resample_fn(w / w.sum(), n, self.rng)]  # filter.resampler (systematic by default)
            self.pf.initialize(cand[:n] if cand.shape[0] > n else cand)
            # the cloud before this frame weighed it: a re-localization on this very frame pools that, not
            # the cloud just drawn by this frame's likelihood (which would count the frame twice for it)
            self.pf.predicted = ParticleSet.uniform(prior)
            return obs
        self.pf.initialize(cand[:n] if cand.shape[0] > n else cand)
        return obs

    def move_start(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        """Carry the flight since the start over one telemetry step (the start prior's dead reckoning),
        and widen the prior by the noise the motion model gives that step: the odometry drifts, so a
        start some minutes back says less about where the vehicle is now."""
        if self.prior_active:
            d = self._start_disp
            xs, ys, ws = integrate_odometry(d[0], d[1], d[2], [vx], [vy], [yaw_rate], [dt])
            d[:] = xs[1], ys[1], ws[1]
            s_xy, s_yaw = self.cfg.motion.step_sigmas(math.hypot(vx, vy), dt)
            self._start_var += (s_xy * s_xy, s_yaw * s_yaw)

    def prior_sigmas(self) -> tuple[float, float]:
        """The start prior's position std (m, per axis) and heading std (rad) now: the configured
        ``init.start_sigma_m`` / ``start_sigma_yaw_deg`` and the motion noise since the start, in
        quadrature (the heading's drift then turns the whole displacement: a slight overstatement)."""
        ic = self.cfg.init
        return (math.sqrt(ic.start_sigma_m ** 2 + self._start_var[0]),
                math.sqrt(math.radians(ic.start_sigma_yaw_deg) ** 2 + self._start_var[1]))

    def prior_poses(self, n: int, rng: np.random.Generator, obs: Optional[SemanticObservation]) -> np.ndarray:
        """n poses (n, 4) where the start prior puts the vehicle now: start poses drawn from the prior
        (Gaussian position, a Gaussian or uniform heading), each carried to now by the odometry since the
        start in its own heading; altitudes as ``sample_poses`` draws them. With a heading prior alone, the
        positions are ``sample_poses``' and the headings the prior's turned by the odometry."""
        ic = self.cfg.init
        sd_xy, sd_yaw = self.prior_sigmas()
        out = self.sample_poses(n, rng, None if self.start_xy is not None else obs)
        if ic.start_yaw_deg is not None:
            out[:, 3] = math.radians(ic.start_yaw_deg) + sd_yaw * rng.standard_normal(n)
        dx, dy, dpsi = self._start_disp
        if self.start_xy is not None:
            x0 = self.start_xy + sd_xy * rng.standard_normal((n, 2))
            c, s = np.cos(out[:, 3]), np.sin(out[:, 3])
            w_m, h_m = self.smap.extent_m
            out[:, 0] = np.clip(x0[:, 0] + c * dx - s * dy, 0.0, np.nextafter(w_m, 0.0))
            out[:, 1] = np.clip(x0[:, 1] + s * dx + c * dy, 0.0, np.nextafter(h_m, 0.0))
        out[:, 3] = wrap_angle(out[:, 3] + dpsi)
        return out

    def search_log_prior(self) -> Optional[np.ndarray]:
        """The start prior over the track search's hypotheses anchored now (yaw_bins, hg, wg), as log
        probabilities up to a constant; None when no prior holds. A hypothesis (a cell and a heading) implies a
        start: the odometry since the start undone in its heading. The prior is the mixture the fresh poses
        are drawn from: ``start_fraction`` the start's Gaussians (position; heading when given), the rest
        uniform over the map and all headings."""
        s, ic = self.search, self.cfg.init
        if s is None or not self.prior_active:
            return None
        w_m, h_m = self.smap.extent_m
        log_area, log_turn = math.log(w_m * h_m), math.log(2 * math.pi)
        dx, dy, dpsi = self._start_disp
        sd_xy, sd_yaw = self.prior_sigmas()
        xc = (np.arange(s.wg) + 0.5) * s.cell_m
        yc = (np.arange(s.hg) + 0.5) * s.cell_m
        f = ic.start_fraction
        log_out = (math.log1p(-f) if f < 1 else -math.inf) - log_area - log_turn
        out = np.empty((s.yaw0.size, s.hg, s.wg))
        for j, yaw_now in enumerate(s.yaw0):
            yaw_start = yaw_now - dpsi
            if self.start_xy is not None:
                c, sn = math.cos(yaw_start), math.sin(yaw_start)
                sx, sy = xc - (c * dx - sn * dy) - self.start_xy[0], yc - (sn * dx + c * dy) - self.start_xy[1]
                sig2 = sd_xy * sd_xy
                log_in = -(sx[None, :] ** 2 + sy[:, None] ** 2) / (2 * sig2) - math.log(2 * math.pi * sig2)
            else:
                log_in = np.full((s.hg, s.wg), -log_area)
            if ic.start_yaw_deg is not None:
                e = float(wrap_angle(yaw_start - math.radians(ic.start_yaw_deg)))
                log_in = log_in - e * e / (2 * sd_yaw * sd_yaw) - math.log(math.sqrt(2 * math.pi) * sd_yaw)
            else:
                log_in = log_in - log_turn
            out[j] = np.logaddexp(math.log(f) + log_in, log_out)
        return out - out.max()

    def _prior_near(self, k: int, rng: np.random.Generator, obs: Optional[SemanticObservation]) -> np.ndarray:
        """k poses (k, 4) where the start prior puts the vehicle: half of them (with a start position and a
        frame) around the best of a yaw search at prior places, as ``searched_poses`` does over the map,
        the rest ``prior_poses``."""
        cc = self.cfg.convergence
        near = self.prior_poses(k, rng, obs)
        ks = k // 2 if obs is not None and cc.reseed_search_positions > 0 and self.start_xy is not None else 0
        if ks:
            places = self.prior_poses(cc.reseed_search_positions, rng, obs)
            best = self._yaw_searched(places[:, :2], places[:, 2], obs, rng, cc.reseed_search_best)
            near[:ks] = self._jittered(best[rng.integers(0, best.shape[0], ks)], cc.relocalize_rival_xy_m,
                                       cc.relocalize_rival_yaw_deg)
        return near

    def _with_prior(self, poses: np.ndarray, rng: np.random.Generator, obs: Optional[SemanticObservation]) -> np.ndarray:
        """``poses`` (n, 4) drawn over the map, ``init.start_fraction`` of them replaced by ``_prior_near``
        poses (in place; the order shuffled). The rest keep a wrong prior from trapping the filter."""
        n = poses.shape[0]
        k = int(round(self.cfg.init.start_fraction * n))
        if k:
            poses[:k] = self._prior_near(k, rng, obs)
        return poses[rng.permutation(n)]


def start_position(smap: SemanticMap, ic, section: str = "init") -> Optional[np.ndarray]:
    """``init.start_xy_m`` / ``init.start_lonlat`` as map metres (2,), checked to lie on the map; or None.
    ``section``: how errors name the init section (``swapf run``: the config file's ``localize.init``)."""
    if ic.start_lonlat is not None:
        from localize.geojson import from_lonlat, is_georeferenced

        if not is_georeferenced(smap):
            raise ValueError(f"{section}.start_lonlat: {ic.start_lonlat}, but the map is not georeferenced (no crs and "
                             f"geotransform in its sidecar); give the start in map metres, {section}.start_xy_m [x, y]")
        try:
            xy = np.array(from_lonlat(smap, *ic.start_lonlat))
        except ImportError:
            raise ValueError(f"{section}.start_lonlat: converting WGS84 degrees to the map's crs needs pyproj "
                             f"(pip install -e '.[geo]'); or give the start in map metres, {section}.start_xy_m") from None
        where, key = f"(lon, lat) {ic.start_lonlat} = map (x, y) ({xy[0]:.1f}, {xy[1]:.1f}) m", f"{section}.start_lonlat"
    elif ic.start_xy_m is not None:
        xy = np.array(ic.start_xy_m, float)
        where, key = f"{ic.start_xy_m}", f"{section}.start_xy_m"
    else:
        return None
    w_m, h_m = smap.extent_m
    if not (0 <= xy[0] <= w_m and 0 <= xy[1] <= h_m):
        raise ValueError(f"{key}: {where} is off the map, expected x in [0, {w_m:g}] and y in [0, {h_m:g}] m "
                         "(x right, y down from the map's top-left corner)")
    return xy


@dataclass
class FramePose:
    """One frame's output of :class:`OnlineLocalizer`: the pose, its uncertainty and the diagnostics."""

    frame: int
    pose: np.ndarray  # (4,) x, y (m, map frame), alt (m), yaw (rad)
    std_xy: float  # m, the position's standard deviation (the cluster's covariance with its floor and consistency term)
    converged: bool  # the confirmed verdict (the look-alike test, and the search's veto when it runs)
    cov: np.ndarray  # (4, 4)
    record: FrameRecord


class OnlineLocalizer:
    """SWA-PF one frame at a time, for a live stream (what :func:`localize_flight` runs per frame).

    ``step`` takes each frame's labels with that frame's telemetry row: its time, its body velocities
    and yaw rate (the motion from this frame to the next, so they move the particles at the *next*
    step), its altitude (used when ``has_alt``) and compass yaw (with ``use_compass``). A live system,
    which has the odometry since the previous frame when a frame arrives, passes that as
    ``motion=(vx, vy, yaw_rate)`` instead: the same trajectory, no frame of lag. The same seed and
    inputs give exactly :func:`localize_flight`'s trajectory. ``localizer.pf.particles`` is the cloud
    after the last step.
    """

    def __init__(self, smap: SemanticMap, cam: Camera, cfg: LocalizeConfig, seed: int | np.random.Generator,
                 has_alt: bool = False):
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.cfg, self.cam = cfg, cam
        self.localizer = Localizer(smap, cam, cfg, rng, has_alt=has_alt)
        self.monitor = ConvergenceMonitor(self.localizer, cfg.convergence, rng, track_search=self.localizer.search is not None)
        self._consistency = OdometryConsistency(cfg.convergence.consistency_frames, cfg.convergence.probe_exclusion_m)
        self._prev: Optional[tuple[float, float, float, float]] = None  # the last frame's t, vx, vy, yaw_rate
        self._res: Optional[StepResult] = None
        self._inject: Optional[float] = None
        self._was_converged = False
        self._warned_alt = False
        self._edge_frames = 0  # converged frames in a row whose estimated altitude sits at a bound of its range
        self._warned_edge = False
        self._fit_frames = 0  # the converged stretch's frames with labels so far (every label_fit_every-th is measured)
        self._fits: deque = deque(maxlen=LABEL_FIT_WINDOW)  # the converged stretch's last label-fit measurements
        self._warned_fit = False
        self._fit_off = False  # the tolerance reaches the distance cap: the check is off (said once)
        self.frames = 0

    def _check_altitude_range(self, alt: float, converged: bool) -> None:
        """Without a measured altitude the particles stay in motion.alt_min-alt_max: a flight outside that range
        is matched at the nearest bound, at the wrong scale, and can be confirmed at a wrong place (60 m
        flown, 100 m estimated: 13-29 m off). An estimate that sits at a bound (within 0.5 % of the range)
        for ALT_EDGE_FRAMES converged frames in a row warns, once per flight; a flight just inside the range
        warns too, which the message allows for."""
        m = self.cfg.motion
        edge = 0.005 * (m.alt_max - m.alt_min)
        at = None if not converged else "alt_min" if alt <= m.alt_min + edge else "alt_max" if alt >= m.alt_max - edge else None
        self._edge_frames = self._edge_frames + 1 if at else 0
        if self._edge_frames == ALT_EDGE_FRAMES and not self._warned_edge:
            self._warned_edge = True
            warnings.warn(f"the estimated altitude has sat at motion.{at} ({getattr(m, at):g} m) for {ALT_EDGE_FRAMES} "
                          "converged frames: without an alt column the altitude is kept in motion.alt_min-alt_max "
                          f"[{m.alt_min:g}, {m.alt_max:g}] m, so the flight may be outside that range (or just inside it) and the "
                          "estimate at the wrong scale and place; widen the range (or give the altitude)",
                          stacklevel=3)

    @property
    def _fit_low(self) -> bool:
        """The median of the converged stretch's last LABEL_FIT_WINDOW label-fit measurements (at least
        LABEL_FIT_MIN_CHECKS) is below convergence.label_fit_min: the warning's condition, which
        label_fit_withhold reads."""
        return (len(self._fits) >= LABEL_FIT_MIN_CHECKS
                and float(np.median(self._fits)) < self.cfg.convergence.label_fit_min)

    def _check_label_fit(self, e, obs, converged: bool, frame: int, new_place: bool = False) -> float:
        """The labels' fit at a converged estimate, every label_fit_every-th frame of a converged stretch from
        its first (NaN on the others); warns, once per flight, the first time :attr:`_fit_low` holds. (A quicker
        rule for withholding, the median of the last 3, also withheld right poses a few metres off in bland
        stretches of the accuracy scenes, where their fit read 0.07-0.13: benchmarks/results/swapf_label_fit.md,
        its notes.)
        ``new_place``: the estimate re-localized or jumped to another track, so a stretch starts over (the
        old place's measurements would mask a new wrong one's, or condemn a right one)."""
        cc, loc = self.cfg.convergence, self.localizer
        if not converged or new_place:
            self._fits.clear()
            self._fit_frames = 0
        if not converged or obs is None or cc.label_fit_min <= 0 or self._fit_off:
            return float("nan")
        tol_px = cc.label_fit_tol_m / loc.dmap.meters_per_pixel
        if tol_px >= loc.dmap.cap:  # every distance is capped below it: every sample would agree, whatever its class
            self._fit_off = True
            warnings.warn(f"convergence.label_fit_tol_m ({cc.label_fit_tol_m:g} m) is {tol_px:.0f} map pixels at "
                          f"{loc.dmap.meters_per_pixel:g} m/px, at least sensor.distance_cap_px ({loc.dmap.cap}): the label-"
                          "fit check cannot tell a fit from a misfit and is off; lower label_fit_tol_m (or raise the cap)",
                          stacklevel=3)
            return float("nan")
        self._fit_frames += 1
        if (self._fit_frames - 1) % cc.label_fit_every:
            return float("nan")
        fit = loc.label_fit(e.mean, obs, tol_px)
        if math.isfinite(fit):
            self._fits.append(fit)
        if self._fit_low and not self._warned_fit:
            med = float(np.median(self._fits))
            self._warned_fit = True
            claim = ("these frames are reported not converged while that median stays below convergence.label_fit_min "
                     f"({cc.label_fit_min:g}), which sets this check (label_fit_withhold: false keeps the claim)"
                     if cc.label_fit_withhold and cc.enabled else f"convergence.label_fit_min ({cc.label_fit_min:g}) sets this check")
            shown = f"{med:.2f}" if round(med, 2) < cc.label_fit_min else f"{med:.3f}"  # not '0.20' under a min of 0.2
            warnings.warn(f"at the confirmed poses the label frames barely fit the map: {shown} above chance (the median "
                          f"of the last {len(self._fits)} measurements, at frame {frame}; 1 = every sample agrees, 0 = no "
                          "better than anywhere on the map; labels that suit the imagery give about 0.6 at right poses), "
                          "so the confirmed pose may be wrong: the segmenter may not suit this imagery (compare its labels "
                          "with the video, e.g. swapf run's label mosaic) or the map may not show this place; "
                          + claim, stacklevel=3)
        return fit

    def step(self, labels: Optional[np.ndarray], t: float, vx: float = 0.0, vy: float = 0.0, yaw_rate: float = 0.0,
             alt: Optional[float] = None, yaw: Optional[float] = None, frame: Optional[int] = None,
             motion: Optional[tuple[float, float, float]] = None) -> FramePose:
        """One frame: ``labels`` (H, W) uint8 UAV class ids (None: no labels, a predict-only step) at time
        ``t`` (s, increasing); vx forward, vy right (m/s) and yaw_rate (rad/s) from this frame to the next;
        ``alt`` (m) this frame's measured altitude; ``yaw`` (rad) its compass heading. ``motion``: (vx, vy,
        yaw_rate) from the previous frame to this one (live odometry), used for this step instead of the
        previous call's vx, vy, yaw_rate (ignored on the first frame)."""
        loc, monitor, cfg = self.localizer, self.monitor, self.cfg
        frame = self.frames if frame is None else int(frame)
        given = {"t": t, "vx": vx, "vy": vy, "yaw_rate": yaw_rate, "alt": alt if loc.use_alt else None,
                 "yaw": yaw if cfg.use_compass else None}  # what this step uses
        if motion is not None:
            if len(motion) != 3:
                raise ValueError(f"frame {frame}: motion {motion!r}, expected (vx, vy, yaw_rate)")
            given.update({"motion vx": motion[0], "motion vy": motion[1], "motion yaw_rate": motion[2]})
        bad = [k for k, v in given.items() if v is not None and not math.isfinite(float(v))]
        if bad:  # a NaN would turn the whole cloud into NaN poses, reported as a pose
            raise ValueError(f"frame {frame}: {', '.join(f'{k} = {given[k]}' for k in bad)}, expected finite numbers")
        if given["alt"] is not None and not float(given["alt"]) > 0:  # as read_telemetry: above the ground
            raise ValueError(f"frame {frame}: alt = {given['alt']}, expected a positive altitude above ground (m)")
        t0 = time.perf_counter()
        if loc.use_alt and alt is None:
            raise ValueError(f"frame {frame}: alt is None, but the localizer was made with has_alt=True "
                             "(and use_telemetry_alt): give every frame's measured altitude")
        if cfg.use_compass and yaw is None:
            raise ValueError(f"frame {frame}: yaw is None, but the config has use_compass: true (a compass "
                             "heading for every frame)")
        if alt is not None and not loc.use_alt and not self._warned_alt:
            self._warned_alt = True
            warnings.warn("OnlineLocalizer.step: alt given, but the localizer was made with has_alt=False (or the "
                          "config has use_telemetry_alt: false): the altitude is estimated and the given one is not "
                          "used; make it with has_alt=True to use it", stacklevel=2)
        alt = float(alt) if loc.use_alt else None
        loc._heading_now = float(yaw) if cfg.use_compass else None
        if self._prev is None:
            if labels is None:
                labels = np.full((self.cam.height, self.cam.width), IGNORE, np.uint8)
            obs = loc.start(labels, alt)
            res = _initial_result(loc, obs)
        else:
            t_prev, pvx, pvy, pyr = self._prev
            if motion is not None:
                pvx, pvy, pyr = (float(v) for v in motion)
            if not t > t_prev:
                raise ValueError(f"frame {frame}: t = {t} s, expected later than the last frame's {t_prev} s")
            u = Control(pvx, pvy, pyr, alt)
            dt = float(t - t_prev)
            loc._alt_now = alt
            prev_e = self._res.estimate
            # coarse to fine; broad again right after a re-localization (the pooled cloud is spread)
            loc.adapt_likelihood(prev_e.spread_m if prev_e.n_clusters >= 1 and not monitor.relocalized else None)
            obs = loc.observe(labels) if labels is not None else None
            observations = {"semantic": obs}
            if cfg.use_compass:
                observations["compass"] = float(yaw)
            loc.move_start(u.vx, u.vy, u.yaw_rate, dt)  # before the step: its fresh poses are this frame's
            res = loc.pf.step(u, dt, observations, inject=self._inject)
            monitor.move(u.vx, u.vy, u.yaw_rate, dt)
            self._consistency.move(u.vx, u.vy, u.yaw_rate, dt)
            if loc.search is not None:
                loc.search.move(u.vx, u.vy, u.yaw_rate, dt)
        e = res.estimate
        converged, self._inject = monitor.update(e, obs)
        if monitor.relocalized:
            # the cloud was just pooled with fresh candidates and resampled: this frame's pose is the new
            # cloud's
            e = res.estimate = loc.pf.estimate(loc.pf.rng)
        search_margin, searched_in = float("nan"), 0
        if loc.search is not None:
            search_margin, searched_in, converged = _search_step(loc, monitor, e, obs, alt, converged,
                                                                 self._was_converged)
            if loc.search.active and cfg.search.replaces_reseed:
                self._inject = None
        if converged and not _on_map(loc.smap, e.mean):
            # the frame's centre off the map: its view is mostly ground the map does not show, and a look-alike
            # test over the map cannot vouch for it (a map narrower than the footprint confirmed poses 20-50 m
            # off, beyond its edge). The pose is still given; the claim is not
            converged = False
        if not loc.use_alt:
            self._check_altitude_range(float(e.mean[2]), converged)
        fit = self._check_label_fit(e, obs, converged, frame, new_place=monitor.relocalized or monitor.jumped)
        if converged:
            loc.prior_active = False  # confirmed: from now on the start prior is history (kidnaps are searched map-wide)
        self._was_converged = converged  # the search's verdict (its veto reads it), before the labels' fit below
        # (convergence.enabled false: converged is the cluster test alone, as documented; the warning still says it)
        withheld = converged and self._fit_low and cfg.convergence.label_fit_withhold and cfg.convergence.enabled
        if withheld:
            # the look-alike test confirmed a place the labels barely fit: claimed as not converged, the pose
            # still given (benchmarks/results/swapf_label_fit.md: right poses' medians 0.6-0.7, 5 % of single
            # measurements under 0.3-0.4; the wrong places a poorly trained segmenter's labels were confirmed on 0.1-0.2)
            converged = False
        extra = self._consistency.update(e.mean, e.converged, restart=monitor.relocalized)
        cov = e.cov.copy()
        cov[0, 0] += extra
        cov[1, 1] += extra
        self._res = res
        self._prev = (float(t), float(vx), float(vy), float(yaw_rate))
        self.frames += 1
        record = FrameRecord(frame, float(t), res.ess, res.n_particles, res.resampled,
                             res.injected + monitor.explored + searched_in + monitor.relocalized_fresh,
                             converged, e.spread_m, monitor.evidence,
                             float("nan") if monitor.window_margin is None else monitor.window_margin,
                             search_margin, e.weight, e.n_clusters, res.degenerate, res.predict_only,
                             (time.perf_counter() - t0) * 1e3, fit, bool(withheld), math.sqrt(extra))
        std_xy = float(np.sqrt(0.5 * (cov[0, 0] + cov[1, 1])))
        return FramePose(frame, np.array(e.mean, float), std_xy, bool(converged), cov, record)


ALT_EDGE_FRAMES = 5  # converged frames in a row with the altitude at a bound of its range before the warning
LABEL_FIT_WINDOW = 10  # the label-fit warning looks at the median of this many last measurements
LABEL_FIT_MIN_CHECKS = 5  # ... once there are at least this many


def _on_map(smap: SemanticMap, pose) -> bool:
    """Whether the pose's x, y (the frame's centre) lie on the map's extent."""
    w, h = smap.extent_m
    return 0.0 <= float(pose[0]) <= w and 0.0 <= float(pose[1]) <= h


def localize_flight(
    smap: SemanticMap,
    cam: Camera,
    frames: Iterable[tuple[int, Optional[np.ndarray]]],
    tel: Telemetry,
    cfg: LocalizeConfig,
    seed: int,
    progress: Optional[Callable[[int], None]] = None,
) -> LocalizationResult:
    """Localize a whole flight (:class:`OnlineLocalizer` over its frames).

    frames : iterable of (frame index, (H, W) uint8 UAV label frame or None), in telemetry order; a
        telemetry row without a frame after the first one (skipped, or after the last) is a predict-only
        step, so its motion is kept and it gets a pose (rows before the first frame get none: NaN)
    tel : telemetry with one row per frame (same frame indices)
    seed : the same seed gives the same trajectory
    """
    t_start = time.perf_counter()
    tel.check()
    rng = np.random.default_rng(seed)
    if cfg.use_compass and tel.yaw is None:
        raise ValueError("config use_compass: true, but the telemetry has no yaw column (the compass); "
                         "add one or set use_compass: false")
    snap_rng = rng.spawn(1)[0]  # the plot's snapshots draw from their own stream: they never change the trajectory
    online = OnlineLocalizer(smap, cam, cfg, rng, has_alt=tel.alt is not None)
    loc = online.localizer
    row_of = {int(f): i for i, f in enumerate(tel.frame)}
    n_frames = len(tel)
    out = {k: np.full(n_frames, np.nan) for k in ("x", "y", "alt", "yaw", "std")}
    conv = np.zeros(n_frames, bool)
    covs = np.full((n_frames, 4, 4), np.nan)
    records: list[FrameRecord] = []
    snap_at: Optional[set] = None  # spread over the rows the filter steps: from its first frame on (set there)
    snapshots: dict[int, np.ndarray] = {}

    def every_row():
        """(row, frame, labels) for every telemetry row from the first frame on: the given frames, None for
        the rows they skip."""
        last = -1
        for frame, labels in frames:
            i = row_of.get(int(frame))
            if i is None:
                raise ValueError(f"label frame {frame}: no telemetry row with that frame index (telemetry frames "
                                 f"{int(tel.frame[0])}..{int(tel.frame[-1])}, {n_frames} rows)")
            if i <= last:
                raise ValueError(f"label frame {frame} after frame {int(tel.frame[last])}: expected the frames in "
                                 "telemetry order, each once")
            # the rows it skips since the last frame (not those before the first: the filter starts on a frame)
            for j in range(last + 1 if last >= 0 else i, i):
                yield j, int(tel.frame[j]), None
            yield i, int(frame), labels
            last = i
        for j in range(last + 1, n_frames):
            yield j, int(tel.frame[j]), None

    for i, frame, labels in every_row():
        if snap_at is None:
            snap_at = (set(np.unique(np.linspace(i, n_frames - 1, cfg.snapshot_frames).astype(int)).tolist())
                       if cfg.snapshot_frames else set())
        r = online.step(labels, float(tel.t[i]), float(tel.vx[i]), float(tel.vy[i]), float(tel.yaw_rate[i]),
                        float(tel.alt[i]) if loc.use_alt else None,  # (use_telemetry_alt: false leaves it out)
                        float(tel.yaw[i]) if cfg.use_compass else None, frame=int(frame))
        out["x"][i], out["y"][i], out["alt"][i], out["yaw"][i] = r.pose
        out["std"][i] = r.std_xy
        conv[i] = r.converged
        covs[i] = r.cov
        if i in snap_at:
            p = loc.pf.particles
            take = systematic(p.weights, min(cfg.snapshot_particles, p.n), snap_rng)
            snapshots[int(frame)] = p.states[take].copy()
        records.append(r.record)
        if progress is not None:
            progress(1)
    traj = Trajectory(tel.frame.copy(), out["x"], out["y"], out["alt"], out["yaw"], tel.t.copy(), out["std"], conv)
    return LocalizationResult(traj, records, covs, snapshots, loc.fit_seconds, time.perf_counter() - t_start,
                              {c: float(a) for c, a in zip(smap.classes, loc.alpha)}, dict(loc.reliability),
                              loc.search is not None)


def _search_step(loc: Localizer, monitor: ConvergenceMonitor, e, obs, alt: Optional[float],
                 converged: bool, was_converged: bool) -> tuple[float, int, bool]:
    """One frame of the exhaustive track search (after the filter's step and the convergence test).

    The search scores its frames whether or not the estimate is confirmed (every
    ``search.every_confirmed`` frames while the monitor confirms it), so that when a confirmation is
    lost (a changed stretch of the map, a run of bad labels) the true track keeps the lead it earned
    before, and a look-alike that fits a few frames better does not pull the cloud away. The rate
    follows the monitor's verdict, before the veto: a stretch the veto withholds is scored at the
    slower rate too. Deliberately: following the final verdict instead (scoring such stretches 3x as
    often) cost the held-out flights' true frames 4 points of Recall@10m (86.0 -> 81.8 %) and two more
    wrong runs (``benchmarks/results/pipeline_demo_heldout.md``, thirtieth session): each scored frame
    can point the cloud at the search's best track, and on a segmented map that track is sometimes
    wrong. A re-localization (the look-alike test found the vehicle lost) starts it afresh: the old
    evidence is about the old place. Re-anchors every ``search.window_frames`` frames.

    The search covers every place and heading; the monitor's look-alike test only the rivals it
    probed, so its margin is an upper bound. Hence (``search.veto``): an estimate the monitor newly
    confirms (one that just jumped to another track counts as new) is not confirmed unless the
    search's best track (that of the last scored frame, where it is now) ends within
    ``convergence.probe_exclusion_m`` of it with a lead of
    ``search.veto_margin_nats`` or more, and a confirmed estimate loses its confirmation when the best
    track ends farther away with ``search.margin_nats`` or more. Right after a re-localization
    restarted the search, a new confirmation also waits for its first scored track (at the flight's
    start the monitor's own verdict stands until then). While the estimate is unconfirmed and the
    best track beats every track ending elsewhere by ``search.margin_nats``: a
    compact estimate within ``search.agree_m`` of it is confirmed when the monitor's look-alike evidence
    is at least ``search.confirm_evidence_nats``; an estimate farther than
    ``convergence.probe_exclusion_m`` has ``search.inject_fraction`` of its particles redrawn around it.
    Such an estimate is also shown the best track before its margin is clear, when that track has
    stayed in one place for ``search.window_frames / search.every`` scored frames and the estimate's
    own track trails it by ``search.lead_nats``, until an estimate is confirmed after the search's
    (re)start: the filter then weighs a far better place than the one it holds, and its own likelihood
    decides between them. Returns (margin or NaN, particles injected, converged).
    """
    s, sc = loc.search, loc.cfg.search
    excl = loc.cfg.convergence.probe_exclusion_m
    if monitor.jumped:  # another track won: confirmed again at once, it is a new confirmation all the same
        was_converged = False
    if alt is None:
        s.stop()
        return float("nan"), 0, converged
    if s.active and s.age >= sc.window_frames:
        s.regrid()
    if was_converged and s.active:
        s.confirmed = True  # (before a restart below clears it)
    if not s.active or monitor.relocalized:
        s.start(loc.search_log_prior())
        s.after_relocalization = monitor.relocalized
    # the rate follows the monitor's verdict, before the veto below (see the docstring: measured)
    scored = s.add(obs, alt, sc.every_confirmed if converged else sc.every) and s.frames >= sc.min_frames
    if scored:
        s.keep_best(excl)
    if s.last_best is None:
        if converged and sc.veto and not was_converged and s.after_relocalization:
            # just restarted by a re-localization, the search has not scored a track yet: nothing
            # backs a new confirmation. The filter was found lost and its cloud pooled with the
            # look-alike test's own rivals, where that test is least able to tell them apart
            monitor.withhold()
            converged = False
        return float("nan"), 0, converged
    pose, margin = s.last_best  # that track where it is now
    off = math.hypot(*(pose[:2] - e.mean[:2]))
    new_unbacked = not was_converged and (off > excl or margin < sc.veto_margin_nats)
    if converged and sc.veto and (new_unbacked or (off > excl and scored and margin >= sc.margin_nats)):
        monitor.withhold()  # the whole map has a better track elsewhere: the look-alike test missed it
        converged = False
    if not scored:
        return float("nan"), 0, converged
    if converged:
        return margin, 0, converged
    if margin < sc.margin_nats:
        # the search cannot tell its best track from every other yet, but the estimate may still be far
        # behind it: then the filter is shown the better place (search.lead_nats), if that place has
        # stayed the best for a whole window's scored frames (a new leader can be a few bad frames' work)
        # and no estimate was confirmed since the search (re)started (see SearchConfig.lead_nats)
        if (sc.lead_nats is None or s.confirmed or off <= excl or s.streak < sc.window_frames // sc.every
                or not s.lead_over(e.mean[:2], sc.agree_m) >= sc.lead_nats):
            return margin, 0, converged
    elif off <= sc.agree_m and e.converged:
        if monitor.evidence < sc.confirm_evidence_nats:
            return margin, 0, False  # the filter's own look-alike test does not agree (yet)
        monitor.confirm()
        return margin, 0, True
    if off <= excl:
        return margin, 0, False  # near it: the filter's finer likelihood places the estimate
    yaw_sd = 0.5 * 360.0 / sc.yaw_bins
    n_in = loc.inject_around(pose[None], sc.inject_fraction, s.cell_m, yaw_sd, sc.inject_weight)
    loc.reset_rivals()
    return margin, n_in, False


def _yaw_grid(xy: np.ndarray, alts: np.ndarray, n_yaws: int, rng: np.random.Generator) -> np.ndarray:
    """Poses (M n_yaws, 4): each place (M, 2) at its altitude and ``n_yaws`` evenly spaced yaws (a random offset)."""
    yaws = rng.uniform(0, 2 * np.pi) + np.arange(n_yaws) * (2 * np.pi / n_yaws)
    out = np.column_stack([np.repeat(xy, n_yaws, axis=0), np.repeat(alts, n_yaws), np.tile(yaws, xy.shape[0])])
    out[:, 3] = wrap_angle(out[:, 3])
    return out


def _initial_result(loc: Localizer, obs) -> StepResult:
    p = loc.pf.particles
    return StepResult(loc.pf.estimate(loc.pf.rng), p.ess, p.n, True, 0, False, obs is None, 0.0)

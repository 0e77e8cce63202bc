"""Pose estimation from a weighted particle cloud: heaviest DBSCAN cluster, circular yaw mean.

The cloud is clustered on x, y in metres only (never mixed units). To keep a step cheap, clustering
runs on a weighted subsample drawn by systematic resampling, and is skipped when the whole cloud is
already compact (unimodal). The cluster with the most weight wins: the estimator never looks at
ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from localize.camera import odometry_step
from localize.resample import systematic
from localize.schema import ConfigError

CHI2_2DOF_95 = 5.991464547107979


@dataclass
class EstimatorConfig:
    eps_m: float = 15.0  # DBSCAN neighbourhood radius, metres
    min_samples: int = 5  # DBSCAN core-point count (on the subsample)
    subsample: int = 400  # particles drawn by weight for clustering
    compact_m: float = 10.0  # skip clustering when the cloud's RMS radius is below this
    #: converged: the chosen cluster's neighbourhood (its extent + eps_m) has an RMS std per axis below
    #: this (m) ...
    converge_spread_m: float = 10.0
    #: ... and holds at least this share of the weight (a mode beside it counts)
    converge_weight: float = 0.7
    cov_floor_m: float = 2.0  # std added in quadrature to the cluster's (map resolution, bias)

    def validate(self) -> None:
        if self.eps_m <= 0 or self.compact_m < 0 or self.converge_spread_m <= 0:
            raise ConfigError("estimator: eps_m and converge_spread_m must be > 0, compact_m >= 0")
        if not 0 < self.converge_weight <= 1:
            raise ConfigError(f"estimator.converge_weight: got {self.converge_weight}, expected (0, 1]")
        if self.subsample < self.min_samples or self.min_samples < 1:
            raise ConfigError("estimator: expected 1 <= min_samples <= subsample")
        if not self.cov_floor_m > 0:  # a one-pose cluster would have a singular covariance (no ellipse, no std_xy)
            raise ConfigError(f"estimator.cov_floor_m: got {self.cov_floor_m}, expected > 0 (metres)")


@dataclass
class Estimate:
    """The estimated pose (D,), its covariance (D, D), and how much of the cloud supports it. The covariance
    is the chosen cluster's once the estimate is converged (compact and heavy), else the whole cloud's
    second moment about the pose; the floor is added to x and y in both cases."""

    mean: np.ndarray
    cov: np.ndarray
    weight: float  # fraction of the weight in the chosen cluster
    spread_m: float  # RMS std per axis of x, y in the chosen cluster's neighbourhood (without the floor)
    n_clusters: int
    converged: bool

    @property
    def std_xy(self) -> float:
        """RMS per-axis position standard deviation (m), floor included."""
        return float(np.sqrt(0.5 * (self.cov[0, 0] + self.cov[1, 1])))

    def contains(self, xy: np.ndarray, chi2: float = CHI2_2DOF_95) -> bool:
        """Whether the point lies inside the confidence ellipse of the x, y covariance."""
        e = np.asarray(xy, float) - self.mean[:2]
        return float(e @ np.linalg.solve(self.cov[:2, :2], e)) <= chi2


def weighted_stats_numpy(states: np.ndarray, w: np.ndarray, angle_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (circular for ``angle_dim``) and covariance (angle residuals wrapped); numpy reference."""
    w = w / w.sum()
    mean = w @ states
    a = states[:, angle_dim]
    mean[angle_dim] = np.arctan2(w @ np.sin(a), w @ np.cos(a))
    r = states - mean
    r[:, angle_dim] = (r[:, angle_dim] + np.pi) % (2 * np.pi) - np.pi
    cov = (r * w[:, None]).T @ r
    return mean, cov


@numba.njit(cache=True, nogil=True)
def _weighted_stats_numba(states, w, angle_dim):  # pragma: no cover - jitted
    n, d = states.shape
    sw = 0.0
    mean = np.zeros(d)
    sa = 0.0
    ca = 0.0
    for i in range(n):
        wi = w[i]
        sw += wi
        for k in range(d):
            mean[k] += wi * states[i, k]
        a = states[i, angle_dim]
        sa += wi * math.sin(a)
        ca += wi * math.cos(a)
    for k in range(d):
        mean[k] /= sw
    mean[angle_dim] = math.atan2(sa, ca)
    cov = np.zeros((d, d))
    r = np.empty(d)
    two_pi = 2.0 * math.pi
    for i in range(n):
        wi = w[i] / sw
        for k in range(d):
            r[k] = states[i, k] - mean[k]
        t = r[angle_dim] + math.pi
        r[angle_dim] = t - two_pi * math.floor(t / two_pi) - math.pi
        for k in range(d):
            for m in range(k, d):
                cov[k, m] += wi * r[k] * r[m]
    for k in range(d):
        for m in range(k):
            cov[k, m] = cov[m, k]
    return mean, cov


def weighted_stats(states: np.ndarray, w: np.ndarray, angle_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (circular for ``angle_dim``) and covariance (angle residuals wrapped).

    One fused pass per moment (numba), several times cheaper than :func:`weighted_stats_numpy` at
    N = 40,000, where numpy's temporaries made the estimate a large part of a step.
    """
    if np.ndim(states) != 2 or not 0 <= angle_dim < np.shape(states)[1] or np.shape(w) != np.shape(states)[:1]:
        # the jitted loop indexes unchecked: a column or weight beyond the arrays would be read silently
        raise ValueError(f"states {np.shape(states)}, weights {np.shape(w)}, angle_dim {angle_dim}: expected (N, D) states, "
                         "(N,) weights and 0 <= angle_dim < D")
    return _weighted_stats_numba(np.ascontiguousarray(states, np.float64), np.ascontiguousarray(w, np.float64),
                                 int(angle_dim))


def estimate_pose(
    states: np.ndarray, weights: np.ndarray, angle_dim: int, cfg: EstimatorConfig, rng: np.random.Generator
) -> Estimate:
    """Estimate the pose from particles (N, D) with normalized weights (N,)."""
    mean, cov = weighted_stats(states, weights, angle_dim)
    mean_all, cov_all = mean, cov
    radius = float(np.sqrt(cov[0, 0] + cov[1, 1]))
    n_clusters = 1
    w_cluster = 1.0
    guard_cov, w_guard = cov, 1.0  # the chosen cluster's neighbourhood: what convergence is judged on
    if radius > cfg.compact_m and states.shape[0] > cfg.min_samples:
        from sklearn.cluster import DBSCAN

        m = min(cfg.subsample, states.shape[0])
        idx = systematic(weights, m, rng)
        xy = states[idx, :2]
        labels = DBSCAN(eps=cfg.eps_m, min_samples=cfg.min_samples).fit(xy).labels_
        valid = labels >= 0
        if valid.any():
            counts = np.bincount(labels[valid])
            n_clusters = int(len(counts))
            best = int(np.argmax(counts))
            members = idx[labels == best]
            # The pose: the particles whose nearest subsample point is a member, within eps. The
            # members' bounding disc (their extent + eps) would swallow a neighbouring mode that DBSCAN
            # kept apart (two parallel roads) and put the mean between them. Convergence is judged on
            # that disc, though: a second mode beside the cluster keeps the estimate unconverged.
            from scipy.spatial import cKDTree

            centre = states[members, :2].mean(axis=0)
            reach = np.sqrt(((states[members, :2] - centre) ** 2).sum(1)).max() + cfg.eps_m
            cand = np.nonzero(((states[:, :2] - centre) ** 2).sum(1) <= reach * reach)[0]
            w_guard = float(weights[cand].sum())
            if w_guard > 0:
                _, guard_cov = weighted_stats(states[cand], weights[cand], angle_dim)
            dist, near = cKDTree(xy).query(states[cand, :2], k=1, distance_upper_bound=cfg.eps_m)
            hit = np.isfinite(dist)
            hit[hit] = labels[near[hit]] == best
            sel = np.zeros(states.shape[0], bool)
            sel[cand[hit]] = True
            w_cluster = float(weights[sel].sum())
            if w_cluster > 0:
                mean, cov = weighted_stats(states[sel], weights[sel], angle_dim)
        else:
            n_clusters = 0
            w_cluster = w_guard = 0.0
    spread = float(np.sqrt(0.5 * (guard_cov[0, 0] + guard_cov[1, 1])))
    converged = n_clusters >= 1 and w_guard >= cfg.converge_weight and spread <= cfg.converge_spread_m
    if not converged:
        # the pose is one cluster's, but the cloud has not settled on it: its uncertainty is the whole cloud's
        # spread about that pose (cov_all + the offset of the cloud's mean), not the cluster's own (a cluster
        # of 1 % of the weight reported a 10 m std, 40-260 m off)
        d = np.asarray(mean_all, float) - np.asarray(mean, float)
        d[angle_dim] = (d[angle_dim] + math.pi) % (2.0 * math.pi) - math.pi
        cov = cov_all + np.outer(d, d)
    cov = cov.copy()
    cov[0, 0] += cfg.cov_floor_m**2
    cov[1, 1] += cfg.cov_floor_m**2
    return Estimate(mean, cov, w_cluster, spread, n_clusters, bool(converged))


class OdometryConsistency:
    """A covariance term for what the cloud's spread cannot see: how far the estimate has moved against the
    odometry over its last ``frames`` compact frames.

    The chosen cluster's spread says how sharply this frame's likelihood pins the pose, not whether the
    observations are biased: a stretch of misread label frames drags a tight cloud 10-17 m off the truth with
    a 3 m spread (benchmarks/results/pipeline_demo.md, its notes). If the frames agreed with one another, the
    estimates of the last few frames, each carried to now by the odometry (noise-free, the kinematics of
    :func:`localize.camera.odometry_step`), would land on the present one; their mean squared offset per
    axis is added to the x and y variance (adaptive covariance matching, from the filter's own innovations).
    The kept estimates are one hypothesis's: the window starts over on a frame whose estimate is not compact,
    on a re-localization, and when the estimate lands more than ``jump_m`` from the newest kept one (another
    cluster won). Only the reported covariance changes, never the particles. What it sees is movement against
    the odometry: an offset that stays put once the drag stops fades out of the window after ``frames`` frames.
    """

    def __init__(self, frames: int, jump_m: float, yaw_dim: int = 3):
        self.frames, self.jump_m, self.yaw_dim = int(frames), float(jump_m), int(yaw_dim)
        self._pose = np.empty((0, 3))  # (x, y, yaw) of the kept estimates, carried to the present frame

    def reset(self) -> None:
        self._pose = np.empty((0, 3))

    def move(self, vx: float, vy: float, yaw_rate: float, dt: float) -> None:
        """Carry the kept estimates over one telemetry step (vx forward, vy right, m/s; yaw_rate rad/s)."""
        p = self._pose
        if len(p):
            p[:, 0], p[:, 1], p[:, 2] = odometry_step(p[:, 0], p[:, 1], p[:, 2], vx, vy, yaw_rate, dt)

    def update(self, mean: np.ndarray, compact: bool, restart: bool = False) -> float:
        """The variance (m^2, per axis) to add to this frame's estimate ``mean`` (x, y first, yaw at
        ``yaw_dim``); then keeps it (when ``compact``) for the next frames. ``restart``: the cloud was
        re-localized, so the kept estimates are another hypothesis's."""
        if self.frames <= 0:
            return 0.0
        xy = np.asarray(mean[:2], float)
        if restart or not compact or (len(self._pose) and float(np.hypot(*(self._pose[-1, :2] - xy))) > self.jump_m):
            self.reset()
        var = float(np.mean((self._pose[:, :2] - xy) ** 2)) if len(self._pose) else 0.0
        if compact:
            row = np.array([[xy[0], xy[1], float(mean[self.yaw_dim])]])
            self._pose = np.concatenate([self._pose, row])[-self.frames:]
        return var

"""A simulated object detector (e.g. on forward-looking sonar): class, range and bearing per object.

An object (its catalog centre) is detectable from pose (x, y, yaw) when its range lies in
[min_range, max_range] and its bearing (from forward, positive clockwise / to the right) lies within
+-fov/2; with ``occlusion`` it must also be visible (the line of sight crosses no other object).
A detectable object is reported with probability ``p_detect``, with its class drawn from the row of
the confusion matrix, and Gaussian range and bearing noise; Poisson clutter (false alarms, uniform in
the field of view, random class) is added on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from localize.auv.raycast import cast_rays
from localize.auv.world import CLASSES, Catalog
from localize.camera import map_to_body
from localize.schema import ConfigError


@dataclass
class DetectorConfig:
    fov_deg: float = 120.0  # full horizontal field of view
    min_range: float = 0.5  # m
    max_range: float = 15.0  # m
    p_detect: float = 0.9  # probability that a visible object is reported
    p_correct_class: float = 0.85  # confusion diagonal; the rest is spread evenly over the other classes
    sigma_range: float = 0.1  # m
    sigma_bearing_deg: float = 1.0  # degrees
    clutter_rate: float = 0.1  # mean number of false alarms per scan (Poisson)
    occlusion: bool = False  # objects hidden behind other structures are not reported

    def validate(self) -> None:
        if not 0 < self.fov_deg <= 360:
            raise ConfigError(f"detector.fov_deg: got {self.fov_deg}, expected (0, 360]")
        if not 0 <= self.min_range < self.max_range:
            raise ConfigError(f"detector.min_range/max_range: got [{self.min_range}, {self.max_range}], expected 0 <= min < max")
        if not 0 < self.p_detect <= 1:
            raise ConfigError(f"detector.p_detect: got {self.p_detect}, expected (0, 1]")
        if not 0 < self.p_correct_class <= 1:
            raise ConfigError(f"detector.p_correct_class: got {self.p_correct_class}, expected (0, 1]")
        if self.sigma_range < 0 or self.sigma_bearing_deg < 0 or self.clutter_rate < 0:
            raise ConfigError("detector.sigma_range, sigma_bearing_deg and clutter_rate must be >= 0")


@dataclass
class Detections:
    """Objects seen in one scan: cls (K,) int64 observed class, range (K,) m, bearing (K,) rad."""

    cls: np.ndarray
    range: np.ndarray
    bearing: np.ndarray

    def __len__(self) -> int:
        return int(self.cls.shape[0])


def confusion_matrix(n_classes: int, p_correct: float) -> np.ndarray:
    """(n, n) row-stochastic matrix p(c_obs = col | c_true = row): p_correct on the diagonal."""
    if n_classes == 1:
        return np.ones((1, 1))
    off = (1.0 - p_correct) / (n_classes - 1)
    return np.full((n_classes, n_classes), off) + np.eye(n_classes) * (p_correct - off)


def range_bearing(states: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range (N, J) m and bearing (N, J) rad (from forward, clockwise +) of points xy (J, 2) from poses (N, 3)."""
    u, v = map_to_body(states[:, 0:1], states[:, 1:2], states[:, 2:3], xy[None, :, 0], xy[None, :, 1])
    return np.hypot(u, v), np.arctan2(u, v)


class ObjectDetector:
    """Simulates :class:`Detections` of a catalog's objects from a true pose."""

    def __init__(self, catalog: Catalog, cfg: DetectorConfig | None = None):
        self.catalog = catalog
        self.cfg = cfg or DetectorConfig()
        self.cfg.validate()
        self.confusion = confusion_matrix(len(CLASSES), self.cfg.p_correct_class)
        self._prims = catalog.primitives() if self.cfg.occlusion else None

    def visible(self, pose: np.ndarray) -> np.ndarray:
        """(K,) bool: objects in the field of view and range (and not occluded) from pose (3,)."""
        c = self.cfg
        r, b = range_bearing(np.asarray(pose, float)[None], self.catalog.xy)
        r, b = r[0], b[0]
        vis = (r >= c.min_range) & (r <= c.max_range) & (np.abs(b) <= math.radians(c.fov_deg) / 2)
        if c.occlusion:
            for j in np.nonzero(vis)[0]:
                others = self._prims.select(np.arange(len(self.catalog)) != j)
                d = cast_rays(np.asarray(pose[:2], float)[None], np.array([[pose[2] + b[j]]]), others, c.max_range)
                vis[j] = d[0, 0] >= r[j]
        return vis

    def detect(self, pose: np.ndarray, rng: np.random.Generator) -> Detections:
        """One scan from the true pose (3,): x, y (m), yaw (rad)."""
        c = self.cfg
        pose = np.asarray(pose, float)
        r, b = range_bearing(pose[None], self.catalog.xy)
        vis = self.visible(pose)
        seen = vis & (rng.random(vis.shape[0]) < c.p_detect)
        idx = np.nonzero(seen)[0]
        true_cls = self.catalog.cls[idx]
        cdf = np.cumsum(self.confusion[true_cls], axis=1)
        obs_cls = np.minimum((rng.random(idx.size)[:, None] > cdf).sum(1), len(CLASSES) - 1)
        rng_m = r[0, idx] + c.sigma_range * rng.standard_normal(idx.size)
        brg = b[0, idx] + math.radians(c.sigma_bearing_deg) * rng.standard_normal(idx.size)
        n_fa = int(rng.poisson(c.clutter_rate))
        half = math.radians(c.fov_deg) / 2
        fa_r = rng.uniform(c.min_range, c.max_range, n_fa)
        fa_b = rng.uniform(-half, half, n_fa)
        fa_c = rng.integers(0, len(CLASSES), n_fa)
        cls = np.concatenate([obs_cls, fa_c]).astype(np.int64)
        rng_m = np.maximum(np.concatenate([rng_m, fa_r]), 0.0)
        brg = (np.concatenate([brg, fa_b]) + np.pi) % (2 * np.pi) - np.pi
        return Detections(cls, rng_m, brg)

"""Do the frame's labels fit the map at the estimate better than anywhere else? (an absolute check)

The look-alike test (:mod:`localize.swapf.convergence`) is relative: the estimate must beat other places.
Labels that do not suit the imagery (a segmenter of another domain, a poorly trained one) fit the map
nowhere, and some place still wins, consistently enough to be confirmed. The agreement here is absolute:
the share of a frame's samples whose class lies within a tolerance of their projected point on the map,
as Cohen's kappa against the same share at fixed poses spread over the map (the chance level):
1 = every sample agrees, 0 = no better than anywhere on the map.
"""

from __future__ import annotations

import numpy as np

from localize.swapf.distance_map import OFF_MAP, DistanceMap
from localize.swapf.kernels import pose_terms
from localize.swapf.observation import SemanticObservation

#: the chance level's poses: a GRID x GRID lattice over the map, each at one of these headings in turn
GRID = 12
CHANCE_HEADINGS = 8


def chance_xy(dmap: DistanceMap) -> np.ndarray:
    """(GRID^2, 3) x, y (m) and yaw (rad) of the fixed poses the chance level is measured at: cell centres of
    a lattice over the map, the headings cycling, so the check draws nothing from the filter's random stream."""
    h, w = dmap.shape
    mpp = dmap.meters_per_pixel
    gx, gy = np.meshgrid((np.arange(GRID) + 0.5) * w * mpp / GRID, (np.arange(GRID) + 0.5) * h * mpp / GRID)
    yaw = (np.arange(GRID * GRID) % CHANCE_HEADINGS) * (2 * np.pi / CHANCE_HEADINGS) - np.pi
    return np.column_stack([gx.ravel(), gy.ravel(), yaw])


#: a pose whose samples fall on the map less than this share of them is not scored (its view is mostly
#: ground the map does not show: a right pose by the map's edge would read as a poor fit)
MIN_ON_MAP = 0.5


def agreement(dmap: DistanceMap, gsd_per_alt: float, states: np.ndarray, obs: SemanticObservation,
              tol_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pose (states (N, 4): x, y, alt, yaw): the share of the frame's samples on the map whose map class
    lies within ``tol_px`` map pixels of their projected point (NaN with none on the map), and the share
    of samples on the map. Samples off the map say nothing either way: the ground there is not mapped."""
    px, py, a, b = pose_terms(np.asarray(states, float), gsd_per_alt, 1.0 / dmap.meters_per_pixel, dmap.pad, 0)
    _, hp, wp = dmap.dist.shape
    col = px[:, None] + a[:, None] * obs.u[None] + b[:, None] * obs.v[None]
    row = py[:, None] + b[:, None] * obs.u[None] - a[:, None] * obs.v[None]
    inside = (col >= 0) & (col < wp) & (row >= 0) & (row < hp)
    ci = np.where(inside, col, 0).astype(np.int64)
    ri = np.where(inside, row, 0).astype(np.int64)
    d = np.where(inside, dmap.dist.reshape(-1)[obs.cls.astype(np.int64)[None] * (hp * wp) + ri * wp + ci], OFF_MAP)
    on = d != OFF_MAP  # the padding (and the slack columns) hold OFF_MAP: off the map
    n_on = on.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = ((d <= tol_px) & on).sum(axis=1) / n_on
    return np.where(n_on > 0, share, np.nan), n_on / obs.k


def label_fit(dmap: DistanceMap, gsd_per_alt: float, pose: np.ndarray, obs: SemanticObservation, tol_px: float,
              chance: np.ndarray) -> float:
    """Cohen's kappa of the agreement at ``pose`` (x, y, alt, yaw) against its mean at the ``chance`` poses
    (:func:`chance_xy`, at the pose's altitude), each over its samples on the map and counted only with at
    least MIN_ON_MAP of them there; NaN when the pose has fewer, or the chance level is total agreement."""
    states = np.empty((1 + chance.shape[0], 4))
    states[0] = pose
    states[1:, :2], states[1:, 2], states[1:, 3] = chance[:, :2], pose[2], chance[:, 2]
    a, on = agreement(dmap, gsd_per_alt, states, obs, tol_px)
    ok = on[1:] >= MIN_ON_MAP
    if on[0] < MIN_ON_MAP or not ok.any():
        return float("nan")
    base = float(a[1:][ok].mean())
    return float("nan") if base >= 1.0 else (float(a[0]) - base) / (1.0 - base)

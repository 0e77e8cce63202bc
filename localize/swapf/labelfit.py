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


def agreement(dmap: DistanceMap, gsd_per_alt: float, states: np.ndarray, obs: SemanticObservation,
              tol_px: float) -> np.ndarray:
    """(N,) share of the frame's samples whose map class lies within ``tol_px`` map pixels of their projected
    point at each pose (states (N, 4): x, y, alt, yaw); a sample off the map does not agree."""
    px, py, a, b = pose_terms(np.asarray(states, float), gsd_per_alt, 1.0 / dmap.meters_per_pixel, dmap.pad, 0)
    _, hp, wp = dmap.dist.shape
    col = px[:, None] + a[:, None] * obs.u[None] + b[:, None] * obs.v[None]
    row = py[:, None] + b[:, None] * obs.u[None] - a[:, None] * obs.v[None]
    inside = (col >= 0) & (col < wp) & (row >= 0) & (row < hp)
    ci = np.where(inside, col, 0).astype(np.int64)
    ri = np.where(inside, row, 0).astype(np.int64)
    d = np.where(inside, dmap.dist.reshape(-1)[obs.cls.astype(np.int64)[None] * (hp * wp) + ri * wp + ci], OFF_MAP)
    return ((d <= tol_px) & (d != OFF_MAP)).mean(axis=1)


def label_fit(dmap: DistanceMap, gsd_per_alt: float, pose: np.ndarray, obs: SemanticObservation, tol_px: float,
              chance: np.ndarray) -> float:
    """Cohen's kappa of the agreement at ``pose`` (x, y, alt, yaw) against its mean at the ``chance`` poses
    (:func:`chance_xy`, at the pose's altitude); NaN when the chance level is already total agreement."""
    states = np.empty((1 + chance.shape[0], 4))
    states[0] = pose
    states[1:, :2], states[1:, 2], states[1:, 3] = chance[:, :2], pose[2], chance[:, 2]
    a = agreement(dmap, gsd_per_alt, states, obs, tol_px)
    base = float(a[1:].mean())
    return float("nan") if base >= 1.0 else (float(a[0]) - base) / (1.0 - base)

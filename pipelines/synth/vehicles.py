"""Vehicles on the roads of any semantic map, as vector rectangles in map metres.

Vehicles are kept as vectors (not burnt into the map) so the renderer draws them crisply at the
frame's resolution and the localizer's map never contains them (a real satellite map would not
show today's cars either).
"""

from __future__ import annotations

import numpy as np
import cv2

from localize.formats import SemanticMap

#: columns of a vehicle table
VEHICLE_COLUMNS = ("x", "y", "heading", "length", "width")


def place_vehicles(smap: SemanticMap, rng: np.random.Generator, density: float = 1.0,
                   m2_per_vehicle: float = 250.0, class_name: str = "road") -> np.ndarray:
    """Scatter cars (and a few trucks) on the map's road pixels, aligned with the road.

    Parameters
    ----------
    smap : any map with a ``road`` class
    rng : numpy Generator
    density : multiplies the count (``road area / m2_per_vehicle``); 0 gives no vehicles
    m2_per_vehicle : road area per vehicle at density 1

    Returns
    -------
    (N, 5) float64: x, y (m, centre), heading (rad, yaw convention: long axis along
    (sin h, -cos h)), length, width (m). Vehicles sit at least 1.5 m inside the road edge; the
    heading follows the road (perpendicular to the gradient of the distance to the road edge).
    """
    if density <= 0 or class_name not in smap.classes:
        return np.zeros((0, 5))
    mpp = smap.meters_per_pixel
    road = (smap.labels == smap.classes.index(class_name)).astype(np.uint8)
    dist = cv2.distanceTransform(road, cv2.DIST_L2, 5) * mpp
    ok = (dist >= 1.5) & (dist <= 4.5)
    rows, cols = np.nonzero(ok)
    if len(rows) == 0:
        return np.zeros((0, 5))
    n = int(round(road.sum() * mpp * mpp / m2_per_vehicle * density))
    n = min(n, len(rows))
    pick = rng.choice(len(rows), size=n, replace=False)
    r, c = rows[pick], cols[pick]
    x, y = (c + 0.5) * mpp + rng.uniform(-0.5, 0.5, n) * mpp, (r + 0.5) * mpp + rng.uniform(-0.5, 0.5, n) * mpp
    # thin out overlaps: at most one vehicle per 7 m cell
    cell = np.floor(x / 7.0).astype(np.int64) * 1_000_003 + np.floor(y / 7.0).astype(np.int64)
    _, first = np.unique(cell, return_index=True)
    first = np.sort(first)
    r, c, x, y = r[first], c[first], x[first], y[first]
    n = len(first)
    sm = cv2.GaussianBlur(dist.astype(np.float32), (0, 0), 1.5)
    gy, gx = np.gradient(sm)
    dx, dy = -gy[r, c], gx[r, c]  # road direction: perpendicular to the distance gradient
    heading = np.arctan2(dx, -dy) + np.pi * (rng.random(n) < 0.5)
    truck = rng.random(n) < 0.08
    length = np.where(truck, rng.uniform(8.0, 12.0, n), rng.uniform(4.0, 5.2, n))
    width = np.where(truck, rng.uniform(2.4, 2.6, n), rng.uniform(1.7, 2.0, n))
    return np.stack([x, y, heading, length, width], 1)


def vehicle_polygons(vehicles: np.ndarray) -> np.ndarray:
    """(N, 5) vehicle table -> (N, 4, 2) corners in map metres."""
    v = np.asarray(vehicles, float).reshape(-1, 5)
    x, y, h, L, Wd = v.T
    f = np.stack([np.sin(h), -np.cos(h)], 1)  # long axis
    rt = np.stack([np.cos(h), np.sin(h)], 1)
    c = np.stack([x, y], 1)
    a, b = (L / 2)[:, None] * f, (Wd / 2)[:, None] * rt
    return np.stack([c + a + b, c + a - b, c - a - b, c - a + b], 1)

"""Camera and pose geometry: the one implementation of the conventions in the README.

A pose is (x, y, alt, yaw): x, y in metres from the map's top-left corner (x right, y down), alt in
metres above ground, yaw in radians, clockwise on the map image, 0 = image up points to map up.
forward = (sin yaw, -cos yaw), right = (cos yaw, sin yaw).
UAV pixel (i, j) sees the ground point pose + u right + v forward with
u = (j + 0.5 - W/2) s, v = (H/2 - i - 0.5) s, s = 2 alt tan(hfov/2) / W.
"""

from __future__ import annotations

import numpy as np

from localize.formats import Camera


def unit_offsets(cam: Camera, rows: np.ndarray | None = None, cols: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame ground offsets (u right, v forward) per metre of ground sampling distance.

    With ``rows``/``cols`` (pixel indices) returns offsets of those pixels; otherwise of the whole
    frame as (H, W) arrays. Multiply by ``cam.meters_per_pixel(alt)`` to get metres.
    """
    if rows is None or cols is None:
        cols, rows = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    u = np.asarray(cols, dtype=np.float64) + 0.5 - cam.width / 2.0
    v = cam.height / 2.0 - np.asarray(rows, dtype=np.float64) - 0.5
    return u, v


def body_to_map(x, y, yaw, u, v):
    """Ground point of body offsets (u right, v forward, metres) seen from (x, y, yaw), in map metres."""
    c, s = np.cos(yaw), np.sin(yaw)
    return x + u * c + v * s, y + u * s - v * c


def map_to_body(x, y, yaw, X, Y):
    """Inverse of :func:`body_to_map`: map point (X, Y) -> body offsets (u right, v forward)."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = X - x, Y - y
    return dx * c + dy * s, dx * s - dy * c


def metres_to_pixel(X, Y, mpp: float):
    """Map metres -> fractional pixel coordinates (col, row); pixel centres sit at integer + 0.5 m/px."""
    return np.asarray(X) / mpp - 0.5, np.asarray(Y) / mpp - 0.5


def pixel_to_metres(col, row, mpp: float):
    """Pixel (col, row) -> metres of its centre."""
    return (np.asarray(col) + 0.5) * mpp, (np.asarray(row) + 0.5) * mpp


def odometry_step(x, y, yaw, vx, vy, yaw_rate, dt):
    """One noise-free telemetry step (scalars or arrays of poses): move dt (vx forward + vy right) at the
    current yaw, then turn by yaw_rate dt. Returns (x, y, yaw)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return x + dt * (vx * s + vy * c), y + dt * (-vx * c + vy * s), yaw + yaw_rate * dt


def integrate_odometry(x0: float, y0: float, yaw0: float, vx, vy, yaw_rate, dt):
    """Dead-reckon (x, y, yaw) from body velocities; step k uses the velocities of row k over dt[k].

    Returns arrays of length len(dt) + 1 starting at the initial pose. The vehicle moves
    dt (vx forward + vy right) at the current yaw, then turns by yaw_rate dt.
    """
    n = len(dt)
    xs, ys, ws = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    xs[0], ys[0], ws[0] = x0, y0, yaw0
    for k in range(n):
        xs[k + 1], ys[k + 1], ws[k + 1] = odometry_step(xs[k], ys[k], ws[k], vx[k], vy[k], yaw_rate[k], dt[k])
    return xs, ys, ws

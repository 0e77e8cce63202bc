"""Smooth UAV tracks inside a map, their ground truth, and noisy telemetry.

Track: a unicycle at constant ground speed whose turn rate follows a random schedule of straight
legs, turns (30-150 deg) and full loops, steering back towards the map centre whenever a look-ahead
point would leave the *safe box* (the map shrunk by the camera footprint's half-diagonal at the
highest altitude, plus a margin). Altitude is fixed or a smooth profile within (lo, hi). Yaw is
the track heading (``yaw_mode='track'``), constant (``'fixed'``), or the heading plus a slowly
varying crab angle up to +-60 deg (``'free'``).

Telemetry row convention (the contract with the localizer): **row k describes the motion from
frame k to frame k+1.** ``vx[k], vy[k]`` are the mean body velocities over dt[k] = t[k+1] - t[k]
expressed in the body frame of pose k, and ``yaw_rate[k] = wrap(yaw[k+1] - yaw[k]) / dt[k]``, so
``localize.camera.integrate_odometry`` from gt pose k with row k reproduces gt pose k+1 exactly
when the noise is zero. The last row (no next frame) repeats the previous row's values.
``alt[k]`` and the compass ``yaw[k]`` are measurements at frame k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Optional

import numpy as np

from localize.camera import map_to_body
from localize.formats import Camera, SemanticMap, Telemetry, Trajectory, wrap_angle


@dataclass(frozen=True)
class TelemetryNoise:
    """Named strengths of the telemetry errors (all zero = exact telemetry).

    vel_sigma : white noise on vx, vy per row (m/s)
    vel_bias_sigma : std of a constant per-flight bias on vx, vy (m/s)
    vel_scale_sigma : std of a constant per-flight scale-factor error on vx, vy (fraction)
    yaw_rate_sigma : white noise on yaw_rate (rad/s)
    yaw_rate_bias_sigma : std of a constant gyro bias (rad/s)
    alt_sigma : white noise on the alt column (m)
    alt_bias_sigma : std of a constant altimeter bias (m)
    compass_sigma_deg : white noise on the compass yaw column (deg)
    compass_bias_deg : std of a constant compass bias (deg)
    t_jitter : std of the timestamp jitter (s; t stays strictly increasing)
    """

    vel_sigma: float = 0.0
    vel_bias_sigma: float = 0.0
    vel_scale_sigma: float = 0.0
    yaw_rate_sigma: float = 0.0
    yaw_rate_bias_sigma: float = 0.0
    alt_sigma: float = 0.0
    alt_bias_sigma: float = 0.0
    compass_sigma_deg: float = 0.0
    compass_bias_deg: float = 0.0
    t_jitter: float = 0.0

    @classmethod
    def preset(cls, name: str) -> "TelemetryNoise":
        """``none``, ``low``, ``medium`` (default of the CLI), ``high``."""
        if name not in TELEMETRY_PRESETS:
            raise ValueError(f"unknown telemetry noise preset {name!r}; expected one of {sorted(TELEMETRY_PRESETS)}")
        return TELEMETRY_PRESETS[name]

    def scaled(self, k: float) -> "TelemetryNoise":
        return replace(self, **{f.name: getattr(self, f.name) * k for f in fields(self)})


_MEDIUM = TelemetryNoise(vel_sigma=0.3, vel_bias_sigma=0.1, vel_scale_sigma=0.01, yaw_rate_sigma=0.005,
                         yaw_rate_bias_sigma=0.002, alt_sigma=2.0, alt_bias_sigma=1.0,
                         compass_sigma_deg=2.0, compass_bias_deg=1.0, t_jitter=0.002)
TELEMETRY_PRESETS = {"none": TelemetryNoise(), "low": _MEDIUM.scaled(0.3), "medium": _MEDIUM, "high": _MEDIUM.scaled(3.0)}


def footprint_radius(camera: Camera, alt: float) -> float:
    """Half-diagonal of the camera's ground footprint at ``alt`` (m)."""
    s = float(camera.meters_per_pixel(alt))
    return 0.5 * s * math.hypot(camera.width, camera.height)


def make_track(world_map: SemanticMap, n_frames: int, rng: np.random.Generator, altitude=200.0,
               fps: float = 1.0, speed: float = 12.0, yaw_mode: str = "track",
               camera: Optional[Camera] = None, margin_m: float = 20.0) -> Trajectory:
    """Ground-truth poses of a smooth flight (see the module docstring).

    Parameters
    ----------
    world_map : the map the flight must stay over (its extent in metres)
    n_frames : number of frames (>= 2)
    rng : numpy Generator
    altitude : fixed altitude (m) or (lo, hi) for a smooth variable profile
    fps : frame rate (Hz); frames are 1/fps apart
    speed : ground speed (m/s)
    yaw_mode : 'track' | 'fixed' | 'free'
    camera : used for the footprint margin (default 512x512, 60 deg)
    margin_m : extra margin beyond the footprint (m)

    Returns
    -------
    Trajectory with frame, x, y (m), alt (m), yaw (rad, wrapped to [-pi, pi)), t (s, k / fps)
    """
    if n_frames < 2:
        raise ValueError(f"n_frames={n_frames}, expected >= 2")
    if yaw_mode not in ("track", "fixed", "free"):
        raise ValueError(f"yaw_mode={yaw_mode!r}, expected 'track', 'fixed' or 'free'")
    camera = camera or Camera(512, 512, 60.0)
    if np.ndim(altitude) == 0:
        lo = hi = float(altitude)
    else:
        lo, hi = (float(a) for a in altitude)
        if not 0 < lo <= hi:
            raise ValueError(f"altitude range {altitude!r}, expected 0 < lo <= hi (m)")
    Wm, Hm = world_map.extent_m
    m = footprint_radius(camera, hi) + margin_m
    box = np.array([m, m, Wm - m, Hm - m])
    if box[2] - box[0] < 50 or box[3] - box[1] < 50:
        raise ValueError(
            f"map of {Wm:.0f} x {Hm:.0f} m is too small for a flight at up to {hi:.0f} m altitude: the camera "
            f"footprint needs a margin of {m:.0f} m on each side; lower the altitude or use a larger map")
    sub = 10
    dt = 1.0 / fps / sub
    n = (n_frames - 1) * sub + 1
    w_max = max(speed / (0.25 * min(box[2] - box[0], box[3] - box[1])), 0.06)
    p = np.array([rng.uniform(box[0] + 0.25 * (box[2] - box[0]), box[2] - 0.25 * (box[2] - box[0])),
                  rng.uniform(box[1] + 0.25 * (box[3] - box[1]), box[3] - 0.25 * (box[3] - box[1]))])
    th = rng.uniform(-math.pi, math.pi)
    xs, ys, hs = np.empty(n), np.empty(n), np.empty(n)
    seg_left, seg_w = 0.0, 0.0
    ctr = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    look = 2.0 * speed / w_max
    for k in range(n):
        xs[k], ys[k], hs[k] = p[0], p[1], th
        if seg_left <= 0:  # next segment of the schedule
            kind = rng.choice(["straight", "turn", "loop"], p=[0.55, 0.4, 0.05])
            if kind == "straight":
                seg_w, seg_left = 0.0, rng.uniform(15, 60)
            else:
                w = rng.uniform(0.5, 1.0) * w_max * rng.choice([-1, 1])
                ang = 2 * math.pi if kind == "loop" else math.radians(rng.uniform(30, 150))
                seg_w, seg_left = w, ang / abs(w)
        fwd = np.array([math.sin(th), -math.cos(th)])
        ahead = p + look * fwd
        w = seg_w
        if not (box[0] < ahead[0] < box[2] and box[1] < ahead[1] < box[3]):
            to_c = ctr - p
            cross = fwd[0] * to_c[1] - fwd[1] * to_c[0]  # > 0: centre is to the right (clockwise)
            w = w_max if cross >= 0 else -w_max
            seg_left = 0.0
        th = th + w * dt
        p = p + speed * dt * np.array([math.sin(th), -math.cos(th)])
        p = np.clip(p, box[:2], box[2:])
        seg_left -= dt
    idx = np.arange(0, n, sub)
    x, y, heading = xs[idx], ys[idx], hs[idx]
    t = np.arange(n_frames) / fps
    if hi > lo:
        T = t[-1] if t[-1] > 0 else 1.0
        ph = rng.uniform(0, 2 * math.pi, 2)
        prof = 0.65 * np.sin(2 * math.pi * t / T * rng.uniform(0.7, 1.5) + ph[0]) + 0.35 * np.sin(2 * math.pi * t / T * rng.uniform(2, 4) + ph[1])
        alt = lo + (hi - lo) * (0.5 + 0.5 * prof)
    else:
        alt = np.full(n_frames, lo)
    if yaw_mode == "track":
        yaw = heading
    elif yaw_mode == "fixed":
        yaw = np.full(n_frames, rng.uniform(-math.pi, math.pi))
    else:
        T = max(t[-1], 1.0)
        yaw = heading + math.radians(60) * np.sin(2 * math.pi * t / T * rng.uniform(1, 3) + rng.uniform(0, 6))
    return Trajectory(np.arange(n_frames), x, y, alt, wrap_angle(yaw), t=t)


def telemetry_from_gt(gt: Trajectory, noise: TelemetryNoise = TelemetryNoise(), rng: Optional[np.random.Generator] = None,
                      with_alt: bool = True, with_compass: bool = False) -> Telemetry:
    """Telemetry whose row k moves gt pose k to gt pose k+1 (see the module docstring), plus noise.

    Parameters
    ----------
    gt : ground truth with ``t`` (s); without ``t``, frames are 1 s apart
    noise : named noise strengths; rng : numpy Generator (needed unless the noise is all zero)
    with_alt : include the ``alt`` column (measured altitude); with_compass : include ``yaw``
    """
    n = len(gt)
    t = np.asarray(gt.t if gt.t is not None else gt.frame.astype(float), float)
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError("ground-truth times must be strictly increasing")
    vy, vx = map_to_body(gt.x[:-1], gt.y[:-1], gt.yaw[:-1], gt.x[1:], gt.y[1:])  # (right, forward)
    vx, vy = vx / dt, vy / dt
    wr = wrap_angle(np.diff(gt.yaw)) / dt
    vx, vy, wr = (np.append(a, a[-1]) for a in (vx, vy, wr))
    alt = np.asarray(gt.alt, float).copy()
    yaw = np.asarray(gt.yaw, float).copy()
    t_out = t.copy()
    if any(getattr(noise, f.name) for f in fields(noise)):
        if rng is None:
            raise ValueError("telemetry noise needs an rng (numpy Generator)")
        sc = 1.0 + rng.normal(0, noise.vel_scale_sigma)
        bx, by = rng.normal(0, noise.vel_bias_sigma, 2)
        vx = vx * sc + bx + rng.normal(0, noise.vel_sigma, n)
        vy = vy * sc + by + rng.normal(0, noise.vel_sigma, n)
        wr = wr + rng.normal(0, noise.yaw_rate_bias_sigma) + rng.normal(0, noise.yaw_rate_sigma, n)
        alt = alt + rng.normal(0, noise.alt_bias_sigma) + rng.normal(0, noise.alt_sigma, n)
        yaw = yaw + math.radians(1) * (rng.normal(0, noise.compass_bias_deg) + rng.normal(0, noise.compass_sigma_deg, n))
        if noise.t_jitter > 0 and n > 1:
            jit = np.clip(rng.normal(0, noise.t_jitter, n), -0.25 * dt.min(), 0.25 * dt.min())
            jit[0] = 0.0  # the flight starts at t[0]
            t_out = t + jit
    alt = np.maximum(alt, 1.0)
    return Telemetry(np.asarray(gt.frame), t_out, vx, vy, wr, alt if with_alt else None,
                     wrap_angle(yaw) if with_compass else None)


def make_flight(world_map: SemanticMap, n_frames: int, seed: int | np.random.Generator = 0, altitude=200.0, fps: float = 1.0,
                speed: float = 12.0, yaw_mode: str = "track", camera: Optional[Camera] = None,
                telemetry_noise: TelemetryNoise | str = "medium", with_alt: bool = True,
                with_compass: bool = False, margin_m: float = 20.0) -> tuple[Trajectory, Telemetry]:
    """A seeded flight over ``world_map``: (ground truth, telemetry). Same seed -> identical flight.

    ``altitude`` is a number (fixed, m) or (lo, hi) for a variable profile; ``telemetry_noise`` a
    :class:`TelemetryNoise` or a preset name (none, low, medium, high). The track and the noise use
    independent streams of ``numpy.random.default_rng(seed)``, so changing the noise keeps the track
    (``seed`` an int, or a Generator whose two spawned children they are).
    """
    if isinstance(seed, np.random.Generator):
        r_track, r_noise = seed.spawn(2)
    else:
        r_track, r_noise = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    gt = make_track(world_map, n_frames, r_track, altitude, fps, speed, yaw_mode, camera, margin_m)
    noise = TelemetryNoise.preset(telemetry_noise) if isinstance(telemetry_noise, str) else telemetry_noise
    tel = telemetry_from_gt(gt, noise, r_noise, with_alt=with_alt, with_compass=with_compass)
    return gt, tel

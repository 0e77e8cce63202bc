"""Motion models: body-velocity + yaw-rate kinematics with zero-mean noise that grows with dt.

State layouts: UAV ``(N, 4)`` = x, y, alt, yaw; planar (AUV) ``(N, 3)`` = x, y, yaw. Metres and
radians, map frame of the README (x right, y down, yaw clockwise, forward = (sin yaw, -cos yaw)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from localize.schema import ConfigError


@dataclass
class Control:
    """Odometry over one step: vx forward, vy right (m/s), yaw_rate (rad/s); alt (m) if measured."""

    vx: float
    vy: float
    yaw_rate: float
    alt: Optional[float] = None


@dataclass
class MotionConfig:
    """Noise of the kinematic model (all standard deviations, zero mean).

    The displacement noise is sigma_v_* per m/s of velocity error times dt, so a step after a
    telemetry gap (large dt) spreads the particles more; the random-walk terms scale with sqrt(dt).
    """

    sigma_v: float = 0.4  # m/s, absolute velocity noise
    sigma_v_frac: float = 0.03  # fraction of |v| (odometry scale error)
    sigma_yaw_rate: float = 0.01  # rad/s
    sigma_xy_walk: float = 0.3  # m/sqrt(s), diffusion that keeps the cloud diverse
    sigma_yaw_walk: float = 0.005  # rad/sqrt(s)
    sigma_alt_walk: float = 0.06  # 1/sqrt(s), relative (log-normal) altitude random walk when alt is
    #   not measured: the image scale, what the camera sees of altitude, changes by a fraction
    sigma_alt_meas: float = 2.0  # m, altimeter noise when the telemetry has alt
    alt_min: float = 100.0  # m, altitude range kept by the random walk
    alt_max: float = 600.0

    def validate(self) -> None:
        for k, v in vars(self).items():
            if k.startswith("sigma") and v < 0:
                raise ConfigError(f"motion.{k}: got {v}, expected a standard deviation >= 0")
        if not 0 < self.alt_min < self.alt_max:
            raise ConfigError(f"motion.alt_min/alt_max: got [{self.alt_min}, {self.alt_max}], expected 0 < alt_min < alt_max (an empty altitude range)")


class MotionModel:
    """Propagates particles with noisy body-frame odometry.

    ``propagate(states, u, dt, rng)`` returns new states; ``states`` may be (N, 4) (UAV) or (N, 3)
    (planar). Each particle draws its own velocity and yaw-rate error (so odometry errors show up
    as spread, not as a bias), then the pose moves dt (vx forward + vy right) at its yaw and turns
    by yaw_rate dt, as in the README's conventions.
    """

    def __init__(self, cfg: MotionConfig | None = None):
        self.cfg = cfg or MotionConfig()
        self.cfg.validate()

    def propagate(self, states: np.ndarray, u: Control, dt: float, rng: np.random.Generator) -> np.ndarray:
        c = self.cfg
        n, d = states.shape
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        yaw_i = 3 if d == 4 else 2
        speed = np.hypot(u.vx, u.vy)
        sv = c.sigma_v + c.sigma_v_frac * speed
        vx = u.vx + sv * rng.standard_normal(n)
        vy = u.vy + sv * rng.standard_normal(n)
        yaw = states[:, yaw_i]
        s, co = np.sin(yaw), np.cos(yaw)
        out = states.copy()
        walk = c.sigma_xy_walk * np.sqrt(dt)
        out[:, 0] += dt * (vx * s + vy * co) + walk * rng.standard_normal(n)
        out[:, 1] += dt * (-vx * co + vy * s) + walk * rng.standard_normal(n)
        wr = u.yaw_rate + c.sigma_yaw_rate * rng.standard_normal(n)
        out[:, yaw_i] = yaw + wr * dt + c.sigma_yaw_walk * np.sqrt(dt) * rng.standard_normal(n)
        out[:, yaw_i] = (out[:, yaw_i] + np.pi) % (2 * np.pi) - np.pi
        if d == 4:
            if u.alt is not None:
                out[:, 2] = u.alt + c.sigma_alt_meas * rng.standard_normal(n)
            else:
                out[:, 2] *= np.exp(c.sigma_alt_walk * np.sqrt(dt) * rng.standard_normal(n))
            np.clip(out[:, 2], c.alt_min, c.alt_max, out=out[:, 2])
        return out

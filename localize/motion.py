"""Motion models: body-velocity + yaw-rate kinematics with zero-mean noise that grows with dt.

State layouts: UAV ``(N, 4)`` = x, y, alt, yaw; planar (AUV) ``(N, 3)`` = x, y, yaw. Metres and
radians, map frame of the README (x right, y down, yaw clockwise, forward = (sin yaw, -cos yaw)).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Optional

import numba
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
    alt_max: float = 600.0  # m

    def step_sigmas(self, speed: float, dt: float) -> tuple[float, float]:
        """Per-axis position std (m) and yaw std (rad) that one step of ``dt`` at ``speed`` (m/s) adds:
        the velocity error over dt plus the walks (independent zero-mean Gaussians, so in quadrature)."""
        sv = self.sigma_v + self.sigma_v_frac * speed
        return (math.sqrt((dt * sv) ** 2 + self.sigma_xy_walk ** 2 * dt),
                math.sqrt((dt * self.sigma_yaw_rate) ** 2 + self.sigma_yaw_walk ** 2 * dt))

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
        self._alt_checked = False  # the first step without a measured altitude checks the states' range

    @staticmethod
    def yaw_dim(d: int) -> int:
        """The yaw column of (N, d) states: 3 for x, y, alt, yaw; 2 for planar x, y, yaw."""
        return 3 if d == 4 else 2

    def propagate(self, states: np.ndarray, u: Control, dt: float, rng: np.random.Generator) -> np.ndarray:
        c = self.cfg
        states = np.asarray(states)
        if states.ndim != 2 or states.shape[1] not in (3, 4):
            # the jitted kernel indexes columns 0..3 unchecked: any other width reads and writes out of bounds
            raise ValueError(f"states have shape {states.shape}, expected (N, 4) x, y, alt, yaw (UAV) "
                             "or (N, 3) x, y, yaw (planar)")
        n, d = states.shape
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        yaw_i = self.yaw_dim(d)
        # The velocity error (isotropic in the body frame, so isotropic in the map frame whatever the
        # yaw) and the position walk are independent zero-mean Gaussians: one draw per axis with the
        # combined std is the same distribution with half the draws; likewise yaw-rate error + yaw walk.
        s_xy, s_yaw = c.step_sigmas(float(np.hypot(u.vx, u.vy)), float(dt))
        z = rng.standard_normal((4 if d == 4 else 3, n), dtype=np.float32)  # float32: half the cost of the draw
        alt_mode = 0 if d != 4 else (1 if u.alt is not None else 2)
        if alt_mode == 2 and not self._alt_checked:
            self._alt_checked = True
            alt = states[:, 2]
            if np.any((alt < c.alt_min) | (alt > c.alt_max)):
                warnings.warn(f"altitudes {float(alt.min()):g}-{float(alt.max()):g} m lie outside motion.alt_min/"
                              f"alt_max [{c.alt_min:g}, {c.alt_max:g}] m: without a measured altitude the random walk "
                              "keeps them in that range, so this step moves them there (set MotionConfig(alt_min=..., "
                              "alt_max=...) to cover the flight)", stacklevel=2)
        alt_sigma = c.sigma_alt_meas if alt_mode == 1 else c.sigma_alt_walk * np.sqrt(dt)
        return _move(np.ascontiguousarray(states, np.float64), z, float(u.vx), float(u.vy), float(u.yaw_rate), float(dt),
                     s_xy, s_yaw, yaw_i, alt_mode, float(u.alt or 0.0), float(alt_sigma), float(c.alt_min), float(c.alt_max))


@numba.njit(cache=True, nogil=True, parallel=True)
def _move(states, z, vx, vy, yaw_rate, dt, s_xy, s_yaw, yaw_i, alt_mode, alt, alt_sigma, alt_min, alt_max):  # pragma: no cover - jitted
    """One fused pass of the kinematics (numpy would make a temporary per operation)."""
    out = states.copy()
    two_pi = 2.0 * math.pi
    for i in numba.prange(states.shape[0]):
        yaw = states[i, yaw_i]
        s = math.sin(yaw)
        co = math.cos(yaw)
        out[i, 0] += dt * (vx * s + vy * co) + s_xy * z[0, i]
        out[i, 1] += dt * (vy * s - vx * co) + s_xy * z[1, i]
        t = yaw + yaw_rate * dt + s_yaw * z[2, i] + math.pi
        out[i, yaw_i] = t - two_pi * math.floor(t / two_pi) - math.pi
        if alt_mode == 1:  # measured: the telemetry's altitude, whatever the prior range (floored at 1 m)
            out[i, 2] = max(alt + alt_sigma * z[3, i], 1.0)
        elif alt_mode == 2:  # estimated: a random walk kept in [alt_min, alt_max]
            out[i, 2] = min(max(states[i, 2] * math.exp(alt_sigma * z[3, i]), alt_min), alt_max)
    return out

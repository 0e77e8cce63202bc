"""A compass heading as a measurement: von Mises likelihood on the yaw dimension."""

from __future__ import annotations

import math

import numpy as np


class CompassSensorModel:
    """log p(heading | state) = kappa cos(yaw - heading), kappa = 1 / sigma^2 (von Mises)."""

    def __init__(self, sigma_deg: float, angle_dim: int = 3):
        if sigma_deg <= 0:
            raise ValueError(f"compass sigma must be > 0 degrees, got {sigma_deg}")
        self.kappa = 1.0 / math.radians(sigma_deg) ** 2
        self.angle_dim = angle_dim

    def log_likelihood(self, states: np.ndarray, heading: float) -> np.ndarray:
        return self.kappa * (np.cos(states[:, self.angle_dim] - heading) - 1.0)

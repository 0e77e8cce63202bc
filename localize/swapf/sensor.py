"""The SWA-PF sensor model: semantic consistency of a label frame with the map, per particle.

Two likelihoods share the kernel (see :mod:`localize.swapf.kernels`):

- ``gaussian`` (ours, the default): per sample the capped distance d (metres) to the nearest map
  pixel of the sample's class costs min(d^2 / (2 sigma^2), floor); the weighted mean cost E
  (weights: alpha x centre field, summing to 1) gives log p = -temperature * E. The floor bounds
  what a single wrong pixel (segmentation error, changed map) can cost; the temperature is the
  effective number of independent samples.
- ``published``: the published SWA-PF code's weight = const / E^2 with E the summed
  (centre- and alpha-weighted) pixel distances plus a constant: log p = -2 log(E + published_eps).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np

from localize.formats import Camera
from localize.schema import ConfigError
from localize.swapf.distance_map import DistanceMap
from localize.swapf.kernels import KERNELS, CostCurve, Reverse
from localize.swapf.observation import SemanticObservation


@dataclass
class SemanticSensorConfig:
    #: gaussian: ours, tempered exp(-d^2 / 2 sigma^2) with a floor (log domain); published: the published code's
    #: const / E^2 (benchmarks/results/swapf_accuracy.md compares them)
    likelihood: Literal["gaussian", "published"] = "gaussian"
    distance_cap_px: int = 100  # distance maps are capped here (published code: 100 px)
    sigma_m: float = 6.0  # gaussian: distance scale once converged, metres
    sigma_max_m: float = 30.0  # gaussian: distance scale while the cloud is spread (coarse to fine)
    sigma_spread_factor: float = 1.0  # sigma = clip(factor x cloud spread, sigma_m, sigma_max_m)
    floor: float = 4.0  # gaussian: cap on one sample's cost, in units of d^2 / (2 sigma^2)
    temperature: float = 40.0  # gaussian: effective number of independent samples
    #: cost of a sample off the map; default: the most a sample on the map can cost (gaussian: the floor, or
    #: less where the capped distance cannot reach it: a fine map or a broad sigma; published: the cap)
    out_of_map_cost: Optional[float] = None
    published_eps: float = 1.0  # published: the constant added to E
    kernel: Literal["numba", "numpy"] = "numba"  # the hot loop: numba (parallel) or the plain numpy reference
    #: gaussian: weight of the reverse term (the map checked against the frame: where the map shows
    #: class c under a sample, the frame should show c near it; same sigma and floor). 0 = off
    reverse_weight: float = 0.0
    yaw_bins: int = 0  # 0: continuous yaw; >= 36: quantize yaw to this many bins (the paper uses 100 of 3.6 deg)

    def validate(self) -> None:
        if self.likelihood not in ("gaussian", "published") or self.kernel not in KERNELS:
            raise ConfigError(f"sensor.likelihood / sensor.kernel: got {self.likelihood!r} / {self.kernel!r}, expected "
                              f"'gaussian' or 'published' / one of {sorted(KERNELS)}")
        if not 1 <= self.distance_cap_px <= 254:
            raise ConfigError(f"sensor.distance_cap_px: got {self.distance_cap_px}, expected 1..254")
        if self.sigma_m <= 0 or self.floor <= 0 or self.temperature <= 0:
            raise ConfigError("sensor.sigma_m, sensor.floor and sensor.temperature must be > 0")
        if self.sigma_max_m < self.sigma_m:
            raise ConfigError(f"sensor.sigma_max_m: got {self.sigma_max_m}, expected >= sigma_m ({self.sigma_m})")
        if self.sigma_spread_factor < 0:
            raise ConfigError(f"sensor.sigma_spread_factor: got {self.sigma_spread_factor}, expected >= 0")
        if self.yaw_bins < 0 or 0 < self.yaw_bins < 36:  # 1 bin threw the heading away (a run never converged)
            raise ConfigError(f"sensor.yaw_bins: got {self.yaw_bins}, expected 0 (continuous) or at least 36 (bins of "
                              "10 deg or finer; the paper uses 100)")
        if self.out_of_map_cost is not None and not self.out_of_map_cost >= 0:
            raise ConfigError(f"sensor.out_of_map_cost: got {self.out_of_map_cost}, expected null or >= 0 "
                              "(off the map must not be cheaper than on it)")
        if self.reverse_weight < 0:
            raise ConfigError(f"sensor.reverse_weight: got {self.reverse_weight}, expected >= 0 (0 = off)")
        if self.reverse_weight > 0 and self.likelihood != "gaussian":
            raise ConfigError("sensor.reverse_weight: the reverse term belongs to the gaussian likelihood; "
                              f"got likelihood {self.likelihood!r} (set reverse_weight: 0)")
        if self.published_eps <= 0:
            raise ConfigError("sensor.published_eps must be > 0")


class SemanticSensorModel:
    """``log_likelihood(states (N, 4), obs) -> (N,)`` against a fitted :class:`DistanceMap`."""

    def __init__(self, dmap: DistanceMap, cam: Camera, cfg: SemanticSensorConfig):
        cfg.validate()
        if dmap.cap != cfg.distance_cap_px:
            raise ValueError(f"distance map capped at {dmap.cap} px but sensor.distance_cap_px is {cfg.distance_cap_px}")
        self.dmap, self.cam, self.cfg = dmap, cam, cfg
        if cfg.reverse_weight > 0 and dmap.labels is None:
            raise ValueError("sensor.reverse_weight > 0 needs the map's label plane (DistanceMap.fit(..., with_labels=True))")
        self.gsd_per_alt = float(cam.meters_per_pixel(1.0))
        self.inv_mpp = 1.0 / dmap.meters_per_pixel
        cap_m = dmap.cap * dmap.meters_per_pixel
        if cfg.likelihood == "gaussian" and cap_m < cfg.sigma_m:
            import warnings

            # every distance beyond the cap costs the same: a cap under one sigma leaves the frames almost
            # no information (a run with a 2 px cap on a 1 m/px map never converged)
            warnings.warn(f"sensor.distance_cap_px: {dmap.cap} px = {cap_m:g} m on this map, under sensor.sigma_m "
                          f"({cfg.sigma_m:g} m): every distance is capped and the frames say almost nothing; expected "
                          f"a cap of at least {int(np.ceil(cfg.sigma_m / dmap.meters_per_pixel))} px", stacklevel=2)
        self.sigma = cfg.sigma_max_m if cfg.likelihood == "gaussian" else cfg.sigma_m
        self._build_curve()
        self._kernel = KERNELS[cfg.kernel]

    def _build_curve(self) -> None:
        """The per-sample cost of a capped pixel distance (:class:`CostCurve`) for the current sigma."""
        cfg = self.cfg
        if cfg.likelihood == "gaussian":
            self.curve = CostCurve.gaussian(self.dmap.meters_per_pixel**2 / (2 * self.sigma**2), cfg.floor, self.dmap.cap,
                                            cfg.out_of_map_cost)
        else:  # the summed pixel distance itself (distances never exceed the cap)
            oom = float(self.dmap.cap) if cfg.out_of_map_cost is None else cfg.out_of_map_cost
            self.curve = CostCurve(0.0, 1.0, float(self.dmap.cap), oom)

    def adapt(self, spread_m: Optional[float]) -> float:
        """Coarse to fine: sigma = clip(factor x spread, sigma_m, sigma_max_m); None = fully spread.

        A broad likelihood while the particles are far apart keeps near-miss particles alive (no
        collapse onto a lucky wrong pose); it sharpens as the cloud tightens and broadens again
        after a recovery re-spreads it. Returns the sigma in use.
        """
        cfg = self.cfg
        if cfg.likelihood != "gaussian":
            return self.sigma
        target = cfg.sigma_max_m if spread_m is None else cfg.sigma_spread_factor * spread_m
        sigma = float(min(cfg.sigma_max_m, max(cfg.sigma_m, target)))
        if sigma != self.sigma:
            self.sigma = sigma
            self._build_curve()
        return sigma

    @property
    def uses_reverse(self) -> bool:
        """Whether observations need the reverse term's table (``make_observation(reverse=...)``)."""
        return self.cfg.likelihood == "gaussian" and self.cfg.reverse_weight > 0

    def cost(self, states: np.ndarray, obs: SemanticObservation) -> np.ndarray:
        """Weighted mean per-sample cost (N,) of each particle."""
        rev = None
        if self.uses_reverse and obs.rev2 is not None:
            rev = Reverse(self.dmap.labels, obs.rev2, 1.0 / (2 * self.sigma**2), self.cfg.floor, self.cfg.reverse_weight)
        return self._kernel(
            states, obs.u, obs.v, obs.cls, obs.w, self.dmap.dist, self.curve, self.gsd_per_alt, self.inv_mpp,
            self.dmap.pad, self.cfg.yaw_bins, rev=rev,
        )

    def log_likelihood(self, states: np.ndarray, obs: SemanticObservation) -> np.ndarray:
        e = self.cost(states, obs)
        if self.cfg.likelihood == "gaussian":
            return -self.cfg.temperature * e
        return -2.0 * np.log(e * obs.k + self.cfg.published_eps)

"""The particle filter: weight update, resampling, population size, recovery and estimation.

Model and algorithm are separate (as in Chopin's ``particles`` and nav2 AMCL): a motion model with
``propagate(states, u, dt, rng)``, sensor models with ``log_likelihood(states, observation) -> (N,)``
and an injection sampler ``sampler(n, rng, observations) -> (n, D)`` for recovery. The filter owns
everything else and is stepped one frame at a time; each step returns a :class:`StepResult` with the
diagnostics.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Mapping, Optional, Protocol

import numpy as np

from localize.estimate import Estimate, EstimatorConfig, estimate_pose
from localize.particles import ParticleSet, ess, logsumexp, normalize_log_weights
from localize.resample import RESAMPLERS, get_resampler
from localize.schema import ConfigError


class SensorModel(Protocol):
    def log_likelihood(self, states: np.ndarray, observation: Any) -> np.ndarray: ...


Sampler = Callable[[int, np.random.Generator, Mapping[str, Any]], np.ndarray]


@dataclass
class FilterConfig:
    """The filter's algorithmic settings (all named, no magic numbers)."""

    n_particles: int = 5000  # initial (and for 'kld' the maximum) population
    resampler: str = "systematic"  # or stratified, residual, multinomial
    ess_threshold: float = 0.5  # resample when ESS < ess_threshold * N
    tempering_ess: float = 0.0  # > 0: adaptive tempering, apply beta * log-likelihood with the largest
    #                             beta <= 1 that keeps ESS >= tempering_ess * N (no collapse on one frame)
    population: Literal["fixed", "decay", "kld"] = "fixed"  # the population schedule: fixed N, the paper's decay, AMCL's KLD sampling
    n_min: int = 1000  # floor of the 'decay' and 'kld' schedules
    decay: float = 0.8  # 'decay': N <- max(n_min, decay N) at each resampling (published SWA-PF)
    kld_err: float = 0.05  # 'kld': bound on the KL divergence (AMCL pf_err)
    kld_z: float = 2.326  # 'kld': upper standard-normal quantile (p = 0.99)
    kld_bin_xy: float = 5.0  # 'kld': histogram bin size, metres
    kld_bin_yaw_deg: float = 10.0  # 'kld': yaw bin, degrees
    kld_bin_alt: float = 20.0  # 'kld': altitude bin, metres
    recovery: bool = True  # augmented MCL random-pose injection
    alpha_slow: float = 0.02  # AMCL's averages of the likelihood (ROS defaults 0.001 / 0.1 are tuned
    alpha_fast: float = 0.2  # for laser rates; frames come at ~1 Hz)
    inject_max: float = 0.3  # cap on the injected fraction per step
    inject_min: float = 0.01  # injection below this fraction is skipped
    inject_weight: Optional[float] = None  # total prior weight of injected particles; None: their share of
    #   the population (AMCL). A small value (Mixture-MCL's view: a kidnapping is a priori unlikely) lets
    #   injected hypotheses win only when the data favour them by more than log(1 / inject_weight)
    inject_weigh: bool = False  # weigh the injected particles on the frame that triggered them, as the pool
    #   (1 - w) cloud + w fresh (w = inject_weight, or their share): a fresh pose that explains the frame
    #   better than the cloud takes its weight at once, one that does not takes almost none. Off in SWA-PF's
    #   defaults: one frame decides, and over open land a chance match then won (swapf_accuracy.md)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def validate(self) -> None:
        if self.n_particles < 1:
            raise ConfigError(f"filter.n_particles: got {self.n_particles}, expected >= 1")
        if self.resampler not in RESAMPLERS:
            raise ConfigError(f"filter.resampler: got {self.resampler!r}, expected one of {sorted(RESAMPLERS)}")
        if self.population not in ("fixed", "decay", "kld"):  # YAML is checked by its type; Python callers here
            raise ConfigError(f"filter.population: got {self.population!r}, expected 'fixed', 'decay' or 'kld'")
        if not 0 <= self.tempering_ess < 1:
            raise ConfigError(f"filter.tempering_ess: got {self.tempering_ess}, expected [0, 1)")
        if not 0 <= self.ess_threshold <= 1:
            raise ConfigError(f"filter.ess_threshold: got {self.ess_threshold}, expected [0, 1]")
        if self.tempering_ess > 0 and self.ess_threshold <= self.tempering_ess:
            # tempering leaves the ESS at about tempering_ess x N: at or above the threshold nothing is
            # ever resampled, the next frame finds no beta > 0 and every later frame is ignored
            raise ConfigError(f"filter.ess_threshold: got {self.ess_threshold}, expected more than filter.tempering_ess "
                              f"({self.tempering_ess}) so that a tempered step is followed by resampling")
        if not 0 < self.decay <= 1:
            raise ConfigError(f"filter.decay: got {self.decay}, expected (0, 1]")
        if self.population != "fixed" and not 1 <= self.n_min <= self.n_particles:
            raise ConfigError(f"filter.n_min: got {self.n_min}, expected 1 <= n_min <= n_particles ({self.n_particles})")
        if self.recovery and not 0 < self.alpha_slow < self.alpha_fast <= 1:
            raise ConfigError(
                f"filter.alpha_slow/alpha_fast: got {self.alpha_slow} / {self.alpha_fast}, expected 0 < alpha_slow < alpha_fast <= 1"
            )
        if self.inject_weight is not None and not 0 < self.inject_weight < 1:
            raise ConfigError(f"filter.inject_weight: got {self.inject_weight}, expected null or (0, 1)")
        if not 0 <= self.inject_min <= self.inject_max <= 1:
            raise ConfigError("filter.inject_min/inject_max: expected 0 <= inject_min <= inject_max <= 1")
        if self.kld_err <= 0 or self.kld_z <= 0:
            raise ConfigError("filter.kld_err and filter.kld_z must be > 0")
        for name in ("kld_bin_xy", "kld_bin_yaw_deg", "kld_bin_alt"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"filter.{name}: got {getattr(self, name)}, expected a positive bin size")
        self.estimator.validate()


@dataclass
class StepResult:
    """Diagnostics of one step (ESS before resampling)."""

    estimate: Estimate
    ess: float
    n_particles: int
    resampled: bool
    injected: int
    degenerate: bool  # all weights were -inf / NaN (reset to uniform), or some +inf (they share the weight)
    predict_only: bool  # no informative observation this step
    log_likelihood: float  # log of the weighted mean likelihood (AMCL's w_avg)
    beta: float = 1.0  # tempering exponent applied to this step's log-likelihood


def temper(log_w: np.ndarray, ll: np.ndarray, min_ess_frac: float, iters: int = 30, rtol: float = 1e-3) -> float:
    """Largest beta in (0, 1] with ESS(log_w + beta ll) >= min_ess_frac N (bisection).

    The bisection assumes the ESS falls as beta grows, which holds from uniform prior weights; from
    uneven ones (e.g. injected particles with a small prior weight) the ESS can first rise, and the beta
    found is then one that meets the target, not necessarily the largest.

    Adaptive tempering as in SMC samplers (Jasra et al. 2011; ``particles.AdaptiveTempering``). The
    bisection stops once beta is bracketed to ``rtol`` (relative): finer brackets change nothing a
    filter can see, and each probe is a pass over all N weights.
    """
    n = log_w.shape[0]
    target = min_ess_frac * n
    log_w = np.where(np.isnan(log_w), -np.inf, log_w)  # NaN counts as -inf (ess would be NaN at every beta)
    finite = np.isfinite(ll)
    if not finite.any():
        return 1.0
    # an impossible particle (-inf) stays impossible at every beta > 0: the ESS cannot exceed what the
    # possible ones hold, so the target is min_ess_frac of that (a target above it drove beta to ~0,
    # throwing the frame away for nothing)
    if not finite.all():  # the target is a share of what the possible particles hold
        target = min(target, min_ess_frac * ess(np.where(finite, log_w, -np.inf)))
        ll = np.where(finite, ll, -np.inf)  # (+inf and NaN too: normalize_log_weights flags those)

    def ess_at(b):
        return ess(log_w + b * ll)

    if ess_at(1.0) >= target:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if ess_at(mid) >= target:
            lo = mid
        else:
            hi = mid
        if lo > 0 and hi - lo <= rtol * lo:
            break
    return max(lo, 1e-6)


def kld_limit(k: int, err: float, z: float) -> int:
    """Particles needed for k occupied bins (Fox 2003's bound, as AMCL's ``pf_resample_limit`` computes it
    for k > 1). For k <= 1 this returns 1 (AMCL: its maximum), so a cloud in one bin shrinks to the
    configured minimum, as Fox's bound says."""
    if k <= 1:
        return 1
    a = 2.0 / (9.0 * (k - 1))
    return int(math.ceil((k - 1) / (2.0 * err) * (1.0 - a + math.sqrt(a) * z) ** 3))


class ParticleFilter:
    """A generic SIR particle filter over states (N, D) with one angle dimension."""

    def __init__(
        self,
        motion,
        sensors: Mapping[str, SensorModel],
        cfg: FilterConfig,
        rng: np.random.Generator,
        angle_dim: int,
        sampler: Optional[Sampler] = None,
    ):
        cfg.validate()
        if cfg.recovery and sampler is None:
            raise ValueError("cfg.recovery is true (the default: AMCL's random-pose injection), which needs "
                             "sampler(n, rng, observations) -> (n, D) random poses; pass one, or set recovery=False")
        self.motion, self.sensors, self.cfg, self.rng = motion, dict(sensors), cfg, rng
        self.angle_dim = angle_dim
        self.sampler = sampler
        self.resample_fn = get_resampler(cfg.resampler)
        self.particles: Optional[ParticleSet] = None
        #: the last step's predicted cloud with its weights before that step's update (for a caller that
        #: re-weighs it with the same observation, e.g. SWA-PF's re-localization pool)
        self.predicted: Optional[ParticleSet] = None
        #: AMCL's short- and long-term averages of the cloud's likelihood, for the current set of sensors
        self.log_w_slow: Optional[float] = None
        self.log_w_fast: Optional[float] = None
        self._recovery_key: Optional[frozenset] = None  # the sensors those averages are of
        self._recovery_avgs: dict[frozenset, tuple[Optional[float], Optional[float]]] = {}  # of other sensor sets
        self._n0: Optional[int] = None  # the population initialize() was given (population: fixed keeps it)
        self._warned_nan = False  # a sensor's NaN log-likelihoods were reported (once per initialize)

    # ------------------------------------------------------------------ state
    def initialize(self, states: np.ndarray) -> None:
        """Start from ``states`` (N, D), equally weighted."""
        states = np.asarray(states)
        if states.ndim != 2 or states.shape[0] < 1 or not 2 <= self.angle_dim < states.shape[1]:
            raise ValueError(f"states have shape {states.shape} with angle_dim {self.angle_dim}: expected (N, D) "
                             "poses, x and y in columns 0 and 1 and the angle in column angle_dim (2 <= angle_dim < D)")
        yaw_dim = getattr(self.motion, "yaw_dim", None)  # the motion model's own yaw column, where it says
        if yaw_dim is not None and yaw_dim(states.shape[1]) != self.angle_dim:
            raise ValueError(f"angle_dim {self.angle_dim}, but the motion model turns column {yaw_dim(states.shape[1])} "
                             f"of (N, {states.shape[1]}) states: the estimate would average the wrong column as an angle")
        self._warned_nan = False
        self.particles = ParticleSet.uniform(states)
        self.predicted = None
        self._n0 = states.shape[0]
        self.reset_recovery()

    def reset_recovery(self) -> None:
        """Forget AMCL's likelihood averages (all sensor sets): after an injection, or when a sensor's
        likelihood changes scale, old and new values would not compare."""
        self.log_w_slow = self.log_w_fast = None
        self._recovery_key = None
        self._recovery_avgs.clear()

    def estimate(self, rng: Optional[np.random.Generator] = None) -> Estimate:
        """The current cloud's pose estimate.

        Clustering a spread cloud draws a weighted subsample: from ``rng`` when given, else from a
        fresh fixed-seed generator, so that a caller who only looks (a live display between steps)
        leaves the filter's random stream, and so its trajectory, as it was."""
        p = self._require()
        return estimate_pose(p.states, p.weights, self.angle_dim, self.cfg.estimator,
                             np.random.default_rng(0) if rng is None else rng)

    def _require(self) -> ParticleSet:
        if self.particles is None:
            raise RuntimeError("call initialize() before using the filter")
        return self.particles

    # ------------------------------------------------------------------ one step
    def step(self, u, dt: float, observations: Mapping[str, Any], inject: Optional[float] = None) -> StepResult:
        """Predict, weigh, estimate, resample. ``inject`` overrides the recovery fraction this step
        (a caller with its own lost-detection, e.g. SWA-PF's look-alike test, decides)."""
        p = self._require()
        cfg = self.cfg
        states = self.motion.propagate(p.states, u, dt, self.rng)
        log_w = p.log_w
        self.predicted = ParticleSet(states, log_w)
        active = {k: o for k, o in observations.items() if o is not None}
        unknown = sorted(set(active) - set(self.sensors))
        if unknown:
            raise KeyError(f"observations for unknown sensor(s) {unknown}; sensors are {sorted(self.sensors)}")
        predict_only = not active
        degenerate = False
        beta = 1.0
        log_lik = 0.0
        log_z = -np.inf  # log sum w_i p(z|x_i)^beta: the cloud's (tempered) evidence, for weighing injections
        if not predict_only:
            ll = np.zeros(states.shape[0])
            for name, obs in active.items():
                term = self.sensors[name].log_likelihood(states, obs)
                if np.shape(term) != ll.shape:  # a scalar or (N, 1) would broadcast silently
                    raise ValueError(f"sensor {name!r}: log_likelihood returned shape {np.shape(term)}, expected "
                                     f"({ll.shape[0]},): one log-likelihood per particle")
                nan = np.isnan(term)
                if nan.any() and not self._warned_nan:  # weighed as -inf: say so once, not every step
                    self._warned_nan = True
                    warnings.warn(f"sensor {name!r}: log_likelihood returned NaN for {int(nan.sum())} of {nan.size} "
                                  "particles; they are weighed as impossible (-inf), here and on later steps",
                                  stacklevel=2)
                ll += term
            # log sum w_i p(z|x_i) (w normalized), before tempering: the recovery averages follow how
            # well the cloud explains the frame, not a power of it that changes every frame
            log_lik = logsumexp(log_w + ll)
            if cfg.tempering_ess > 0:
                beta = temper(log_w, ll, cfg.tempering_ess)
                ll = beta * ll
            log_z = logsumexp(log_w + ll)
            log_w, degenerate = normalize_log_weights(log_w + ll)
            if not degenerate:
                self._update_recovery(log_lik, frozenset(active))
        n = states.shape[0]
        e = ess(log_w)
        inject_frac = self._inject_fraction() if (not predict_only and not degenerate) else 0.0
        if inject is not None and not predict_only:  # the caller decides, on a degenerate step too
            inject_frac = float(min(max(inject, 0.0), 1.0))
        elif degenerate and cfg.recovery:
            inject_frac = cfg.inject_max
        if inject_frac < cfg.inject_min:
            inject_frac = 0.0  # below the floor nothing is injected, whatever triggers the resampling
        if inject_frac > 0 and self.sampler is not None and round(inject_frac * self._planned_size(n)) == 0:
            inject_frac = 0.0  # too few particles for one injected pose: no resampling for nothing
        resampled = False
        injected = 0
        est_particles = ParticleSet(states, log_w)
        estimate = estimate_pose(states, np.exp(log_w), self.angle_dim, cfg.estimator, self.rng)
        if not predict_only and (e < cfg.ess_threshold * n or inject_frac > 0):
            states, log_w, injected = self._resample(est_particles, inject_frac, active, beta, log_z)
            resampled = True
            if injected:  # as AMCL: reset the averages so injection does not spiral into randomness
                self.reset_recovery()
        self.particles = ParticleSet(states, log_w)
        return StepResult(estimate, e, states.shape[0], resampled, injected, degenerate, predict_only, float(log_lik), beta)

    # ------------------------------------------------------------------ internals
    def _update_recovery(self, log_lik: float, sensors: frozenset = frozenset()) -> None:
        """AMCL's averages, one pair per set of sensors weighing the frame: a frame weighed by the compass
        alone (no labels) has a log-likelihood near 0 against a semantic frame's -200, and folded into the
        same averages it would lift w_fast above w_slow and, as it decays, inject into a cloud that tracks."""
        if not self.cfg.recovery or not np.isfinite(log_lik):
            return
        if sensors != self._recovery_key:
            if self._recovery_key is not None:
                self._recovery_avgs[self._recovery_key] = (self.log_w_slow, self.log_w_fast)
            self.log_w_slow, self.log_w_fast = self._recovery_avgs.pop(sensors, (None, None))
            self._recovery_key = sensors
        if self.log_w_slow is None:
            self.log_w_slow = self.log_w_fast = log_lik
            return
        a_s, a_f = self.cfg.alpha_slow, self.cfg.alpha_fast
        self.log_w_slow = float(np.logaddexp(np.log1p(-a_s) + self.log_w_slow, np.log(a_s) + log_lik))
        self.log_w_fast = float(np.logaddexp(np.log1p(-a_f) + self.log_w_fast, np.log(a_f) + log_lik))

    def _inject_fraction(self) -> float:
        if not self.cfg.recovery or self.log_w_slow is None:
            return 0.0
        frac = 1.0 - math.exp(min(0.0, self.log_w_fast - self.log_w_slow))
        return float(min(self.cfg.inject_max, max(0.0, frac)))

    def _planned_size(self, n: int) -> int:
        """The population after a resampling of n particles (KLD: its upper bound)."""
        cfg = self.cfg
        if cfg.population == "fixed":
            return self._n0 or cfg.n_particles
        if cfg.population == "decay":
            return max(cfg.n_min, int(cfg.decay * n))
        return cfg.n_particles

    def _target_size(self, states: np.ndarray, weights: np.ndarray) -> tuple[int, Optional[np.ndarray]]:
        cfg = self.cfg
        if cfg.population != "kld":  # fixed (initialize()'s size) or decay: the planned size itself
            return self._planned_size(states.shape[0]), None
        # KLD: draw up to n_particles in random order, stop when the bin count's limit is reached
        idx = self.resample_fn(weights, cfg.n_particles, self.rng)
        idx = idx[self.rng.permutation(idx.size)]
        s = states[idx]
        keys = [np.floor(s[:, 0] / cfg.kld_bin_xy), np.floor(s[:, 1] / cfg.kld_bin_xy),
                np.floor(s[:, self.angle_dim] / math.radians(cfg.kld_bin_yaw_deg))]
        if states.shape[1] == 4:
            keys.append(np.floor(s[:, 2] / cfg.kld_bin_alt))
        codes = np.unique(np.stack(keys, 1).astype(np.int64), axis=0, return_inverse=True)[1].ravel()
        order = np.arange(codes.size)
        # position at which each bin is first seen -> occupied-bin count after each prefix
        seen_at = np.full(codes.max() + 1, codes.size)
        np.minimum.at(seen_at, codes, order)
        k_prefix = np.cumsum(np.bincount(seen_at, minlength=codes.size)[: codes.size])
        ks, inv = np.unique(k_prefix, return_inverse=True)
        need = np.array([kld_limit(int(k), cfg.kld_err, cfg.kld_z) for k in ks])[inv]
        ok = np.nonzero(order + 1 >= np.maximum(need, cfg.n_min))[0]
        m = int(ok[0] + 1) if ok.size else cfg.n_particles
        return m, idx[:m]

    def _resample(self, p: ParticleSet, inject_frac: float, observations, beta: float = 1.0,
                  log_z: float = -np.inf) -> tuple[np.ndarray, np.ndarray, int]:
        """Resampled states, their log-weights (uniform, or with injected particles down-weighted, or
        weighed on ``observations``: ``inject_weigh``) and the number of injected particles."""
        weights = p.weights
        n_out, pre = self._target_size(p.states, weights)
        n_inject = int(round(inject_frac * n_out)) if self.sampler is not None else 0
        n_keep = n_out - n_inject
        if pre is not None:
            idx = pre[:n_keep]
        else:
            idx = self.resample_fn(weights, n_keep, self.rng)
        states = p.states[idx]
        log_w = np.full(n_out, -np.log(n_out))
        if n_inject > 0:
            fresh = self.sampler(n_inject, self.rng, observations)
            states = np.concatenate([states, fresh], axis=0)
            iw = self.cfg.inject_weight
            if self.cfg.inject_weigh and np.isfinite(log_z) and n_keep > 0:
                log_w = self._weigh_injected(fresh, observations, beta, log_z, n_keep, n_inject)
            elif iw is not None and n_keep > 0:
                log_w[:n_keep] = np.log1p(-iw) - np.log(n_keep)
                log_w[n_keep:] = np.log(iw) - np.log(n_inject)
        return np.ascontiguousarray(states), log_w, n_inject

    def _weigh_injected(self, fresh: np.ndarray, observations, beta: float, log_z: float, n_keep: int,
                        n_inject: int) -> np.ndarray:
        """Log-weights (n_keep + n_inject,) of the pool: prior mass 1 - w on the cloud, whose evidence on this
        frame is ``log_z``, and w / n_inject on each fresh pose times its (tempered) likelihood, normalized."""
        w = self.cfg.inject_weight if self.cfg.inject_weight is not None else n_inject / (n_keep + n_inject)
        ll = np.zeros(fresh.shape[0])
        for name, obs in observations.items():
            ll += self.sensors[name].log_likelihood(fresh, obs)
        ll = np.where(np.isnan(ll), -np.inf, ll)  # NaN counts as -inf, as in the weight update
        log_fresh = math.log(w) - math.log(n_inject) + beta * ll
        log_cloud = math.log1p(-w) + log_z
        total = float(np.logaddexp(log_cloud, logsumexp(log_fresh)))
        out = np.empty(n_keep + n_inject)
        out[:n_keep] = log_cloud - total - math.log(n_keep)
        out[n_keep:] = log_fresh - total
        return out

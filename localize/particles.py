"""Log-weight arithmetic and the particle set: poses and log-weights in one object."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def logsumexp(a: np.ndarray) -> float:
    """Stable log(sum(exp(a))); -inf when every entry is -inf; NaN entries count as -inf."""
    a = np.where(np.isnan(a), -np.inf, a)
    m = np.max(a) if a.size else -np.inf
    if not np.isfinite(m):
        return float(m) if m == np.inf else -np.inf
    return float(m + np.log(np.sum(np.exp(a - m))))


def normalize_log_weights(log_w: np.ndarray) -> tuple[np.ndarray, bool]:
    """Normalize so that logsumexp(log_w) = 0.

    Returns (normalized log-weights, degenerate). Degenerate means every weight was -inf or NaN, or
    some were +inf: in the first case the weights are reset to uniform, as AMCL does, instead of
    dividing by zero; in the second the +inf entries share the weight equally (NaN counts as -inf).
    """
    n = log_w.shape[0]
    clean = np.where(np.isnan(log_w), -np.inf, log_w)
    if np.any(clean == np.inf):
        pos = clean == np.inf
        out = np.where(pos, -np.log(pos.sum()), -np.inf)
        return out, True
    total = logsumexp(clean)
    if not np.isfinite(total):
        return np.full(n, -np.log(n)), True
    return clean - total, False


def ess(log_w: np.ndarray) -> float:
    """Effective sample size (sum w)^2 / sum(w^2) of log-weights, normalized or not (= 1 / sum(w^2)
    once normalized). One exponential per particle: adaptive tempering calls it ~30 times a step.
    NaN when no weight is finite and positive (every entry -inf, or a NaN / +inf among them)."""
    a = np.asarray(log_w, dtype=float)
    m = a.max() if a.size else -np.inf
    if not np.isfinite(m):
        return float("nan")
    w = np.exp(a - m)
    s = w.sum()
    return float(s * s / np.dot(w, w))


@dataclass
class ParticleSet:
    """N particles: states (N, D) float64 and normalized log-weights (N,) float64."""

    states: np.ndarray
    log_w: np.ndarray

    @classmethod
    def uniform(cls, states: np.ndarray) -> "ParticleSet":
        n = states.shape[0]
        return cls(np.ascontiguousarray(states, dtype=np.float64), np.full(n, -np.log(n)))

    @property
    def n(self) -> int:
        return self.states.shape[0]

    @property
    def weights(self) -> np.ndarray:
        """Normalized linear weights (N,)."""
        return np.exp(self.log_w - logsumexp(self.log_w))

    @property
    def ess(self) -> float:
        return ess(self.log_w)

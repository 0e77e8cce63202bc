"""Resampling schemes behind a name-keyed registry.

Each takes normalized weights (N,) and a count, and returns int64 indices. All are unbiased: the
expected number of copies of particle i is n_out * w_i.
"""

from __future__ import annotations

from typing import Callable

import numpy as np


def _from_cdf(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    cdf = np.cumsum(weights)
    cdf /= cdf[-1]  # rounding (or weights not summing to 1) spread over all, not handed to the last particle
    return np.minimum(np.searchsorted(cdf, u, side="right"), len(weights) - 1).astype(np.int64)


def systematic(weights: np.ndarray, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """One uniform offset, n_out evenly spaced points: lowest variance of the four, O(N)."""
    u = (rng.random() + np.arange(n_out)) / n_out
    return _from_cdf(weights, u)


def stratified(weights: np.ndarray, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """One uniform draw in each of n_out equal strata."""
    u = (rng.random(n_out) + np.arange(n_out)) / n_out
    return _from_cdf(weights, u)


def multinomial(weights: np.ndarray, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """n_out independent draws (highest variance; the textbook reference)."""
    return _from_cdf(weights, np.sort(rng.random(n_out)))


def residual(weights: np.ndarray, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """floor(n_out w_i) deterministic copies, the remainder drawn multinomially from the residuals."""
    counts = np.floor(n_out * weights).astype(np.int64)
    rest = n_out - int(counts.sum())
    idx = np.repeat(np.arange(len(weights)), counts)
    if rest > 0:
        r = n_out * weights - counts
        r = r / r.sum()
        idx = np.concatenate([idx, multinomial(r, rest, rng)])
    return idx


RESAMPLERS: dict[str, Callable[[np.ndarray, int, np.random.Generator], np.ndarray]] = {
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
    "multinomial": multinomial,
}


def get_resampler(name: str):
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise ValueError(f"unknown resampler {name!r}; available: {sorted(RESAMPLERS)}") from None

"""Summaries over seeds: mean with a Student-t 95% interval, a bootstrap interval, and Wilson's for rates."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# scipy.special's quantile functions rather than scipy.stats': the same values, and importing
# scipy.stats costs a CLI run about a second and a half more.
from scipy import special as _special


def mean_ci_along(values: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high) over axis 0 (seeds): the Student-t interval of the mean, for every column
    at once; the interval is the mean itself for one seed."""
    x = np.asarray(values, dtype=np.float64)
    mean = np.mean(x, axis=0)
    n = x.shape[0]
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = _special.stdtrit(n - 1, 0.5 + level / 2) * np.std(x, axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): the t-interval of the mean over seeds; (x, x, x) for one seed."""
    mean, low, high = mean_ci_along(np.asarray(values, dtype=np.float64).reshape(-1), level)
    return float(mean), float(low), float(high)


def bootstrap_ci(
    values: Sequence[float], level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """(mean, low, high): the percentile bootstrap interval of the mean (fixed seed: reproducible)."""
    x = np.asarray(values, dtype=np.float64)
    mean = float(np.mean(x))
    if x.size < 2:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = rng.choice(x, size=(resamples, x.size), replace=True).mean(axis=1)
    low, high = np.quantile(means, [0.5 - level / 2, 0.5 + level / 2])
    return mean, float(low), float(high)


def wilson_ci(successes: int, trials: int, level: float = 0.95) -> tuple[float, float, float]:
    """(rate, low, high): Wilson's score interval for a proportion."""
    if trials == 0:
        return float("nan"), float("nan"), float("nan")
    z = float(_special.ndtri(0.5 + level / 2))
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return p, max(0.0, centre - half), min(1.0, centre + half)


def format_ci(mean: float, low: float, high: float, digits: int = 3) -> str:
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"

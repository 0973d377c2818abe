"""Summaries over seeds: mean with a Student-t 95% interval, bootstrap intervals (of a mean, of a
difference of two means), and Wilson's for rates."""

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
    low, high = np.quantile(_resampled_means(x, resamples, rng), [0.5 - level / 2, 0.5 + level / 2])
    return mean, float(low), float(high)


def bootstrap_difference_ci(
    a: Sequence[float], b: Sequence[float], level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """(mean(a) - mean(b), low, high): the two-sample percentile bootstrap interval of the difference
    of the means, each sample resampled on its own (seeds are independent runs: nothing pairs seed i
    of a with seed i of b); fixed seed, reproducible."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    difference = float(np.mean(x) - np.mean(y))
    if x.size < 2 and y.size < 2:
        return difference, difference, difference
    rng = np.random.default_rng(seed)
    differences = _resampled_means(x, resamples, rng) - _resampled_means(y, resamples, rng)
    low, high = np.quantile(differences, [0.5 - level / 2, 0.5 + level / 2])
    return difference, float(low), float(high)


def _resampled_means(x: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """[resamples] means of `x` resampled with replacement."""
    return rng.choice(x, size=(resamples, x.size), replace=True).mean(axis=1)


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

"""Per-seed values at a run's end (`final_values`: final return, p(optimal arm), converged, stuck, final
evaluation return) and their summaries over seeds (`summarize`: means and rates with 95% intervals)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ppo_jax.io.results import CONVERGED_THRESHOLD, final_eval_return, final_return
from ppo_jax.io.stats import bootstrap_ci, wilson_ci


def final_values(metrics: Mapping[str, np.ndarray], window: int) -> dict[str, np.ndarray]:
    """Per-seed values [S] at the end of a run: the final return (ppo_jax.io.results.final_return
    over the last `window` iterations); for discrete bandits p(optimal arm) and whether the run
    converged (p >= 0.95) or got stuck (mass >= 0.95 on the ~0.5 arms); the final eval return
    (ppo_jax.io.results.final_eval_return) where the run was evaluated."""
    out: dict[str, np.ndarray] = {}
    if "episode_return" in metrics:
        out["final_return"] = final_return(metrics, window)
    if "p_optimal" in metrics:
        p = np.asarray(metrics["p_optimal"], np.float64)[:, -1]
        out["p_optimal"] = p
        out["converged"] = p >= CONVERGED_THRESHOLD
        if "p_half" in metrics:
            out["stuck"] = np.asarray(metrics["p_half"], np.float64)[:, -1] >= CONVERGED_THRESHOLD
    evaluated = final_eval_return(metrics)
    if evaluated is not None:
        out["final_eval_return"] = evaluated[0]
    return out


def summarize(values: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Mean and 95% percentile-bootstrap CI of each per-seed value; rate and Wilson CI of each flag."""
    out: dict[str, Any] = {}
    for name, v in values.items():
        v = np.asarray(v)
        if v.dtype == bool:
            rate, low, high = wilson_ci(int(v.sum()), len(v))
            out[f"{name}_rate"] = rate
            out[f"{name}_rate_ci95"] = [low, high]
        else:
            finite = v[np.isfinite(v)]
            mean, low, high = bootstrap_ci(finite) if finite.size else (float("nan"),) * 3
            out[name] = mean
            out[f"{name}_ci95"] = [low, high]
    return out

"""Writing a run's files (config, per-seed metrics as npz and CSV, summary) atomically, and loading them.

Every file is written under a temporary name in the same folder and renamed into place, so a
reader sees either the whole previous file or the whole new one, never a half-written one.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ppo_jax.io.atomic import atomic_write
from ppo_jax.io.stats import mean_ci, wilson_ci

CONVERGED_THRESHOLD = 0.95  # p(optimal arm) at the end of a run that counts as converged (the paper's)


def scalar_metric_names(metrics: Mapping[str, np.ndarray]) -> list[str]:
    """Metrics with one value per seed per iteration ([S, I]); the rest (policy tables) go to npz only."""
    return [k for k, v in metrics.items() if np.ndim(v) == 2]


def write_metrics(out_dir: Path, metrics: Mapping[str, np.ndarray], seeds: list[int], batch_size: int) -> None:
    out_dir = Path(out_dir)
    arrays = {k: np.asarray(v) for k, v in metrics.items()}
    arrays["seed"] = np.asarray(seeds)
    atomic_write(out_dir / "metrics.npz", lambda f: np.savez_compressed(f, **arrays), binary=True)

    names = scalar_metric_names(metrics)
    iterations = np.asarray(metrics[names[0]]).shape[1]

    def write_csv(f):
        writer = csv.writer(f)
        writer.writerow(["seed", "iteration", "env_steps", *names])
        columns = [np.asarray(metrics[n]) for n in names]
        for s, seed in enumerate(seeds):
            for i in range(iterations):
                writer.writerow([seed, i + 1, (i + 1) * batch_size, *(_fmt(c[s, i]) for c in columns)])

    atomic_write(out_dir / "metrics.csv", write_csv)


def _fmt(v: Any) -> str:
    v = v.item() if hasattr(v, "item") else v
    return repr(v) if isinstance(v, float) else str(v)


def summarize(env_name: str, config: Any, metrics: Mapping[str, np.ndarray], seeds: list[int],
              timing: Mapping[str, Any], diverged: Mapping[int, int] | None = None) -> dict[str, Any]:
    """The run's `summary.json`: per-seed final values and their mean with a 95% interval.

    `diverged` ({seed: first iteration with a NaN/Inf}) leaves those seeds out of the means and
    rates (their per-seed values stay listed, non-finite ones as null) and lists them. The
    values are those of the last iteration in `metrics`, which is short of `config.iterations`
    for a run that stopped early (`iterations_done` says how far it got)."""
    diverged = dict(diverged or {})
    healthy = np.array([s not in diverged for s in seeds], bool)
    final_return = np.asarray(metrics["episode_return"])[:, -1]
    summary: dict[str, Any] = {
        "env": env_name,
        "objective": config.objective,
        "policy": config.policy,
        "seeds": list(seeds),
        "iterations": config.iterations,
        "iterations_done": int(np.asarray(metrics["episode_return"]).shape[1]),
        "env_steps": config.env_steps,
        "final_return": final_return.tolist(),
        "final_return_mean_ci95": list(mean_ci(final_return[healthy])) if healthy.any() else [None] * 3,
        **timing,
    }
    if "eval_return" in metrics:
        # The newest evaluation of each seed (evaluations sit at chunk ends; NaN in between).
        evals = np.asarray(metrics["eval_return"], np.float64)
        measured = np.isfinite(evals)
        if measured.any():
            last = evals.shape[1] - 1 - int(np.argmax(measured.any(axis=0)[::-1]))
            final_eval = evals[:, last]
            summary["eval_iteration"] = last + 1
            summary["final_eval_return"] = final_eval.tolist()
            summary["final_eval_return_mean_ci95"] = (list(mean_ci(final_eval[healthy])) if healthy.any()
                                                      else [None] * 3)
    if diverged:
        summary["diverged_seeds"] = sorted(diverged)
        summary["diverged_at_iteration"] = {str(seed): int(diverged[seed]) for seed in sorted(diverged)}
    if "p_optimal" in metrics:
        p = np.asarray(metrics["p_optimal"])[:, -1]
        summary["p_optimal"] = p.tolist()
        if healthy.any():
            p = p[healthy]
            converged = int(np.sum(p >= CONVERGED_THRESHOLD))
            summary["converged_fraction"] = converged / len(p)
            summary["converged_fraction_ci95"] = list(wilson_ci(converged, len(p)))
            if "p_half" in metrics:
                half = np.asarray(metrics["p_half"])[:, -1][healthy]
                summary["stuck_fraction"] = int(np.sum(half >= CONVERGED_THRESHOLD)) / len(p)
    return summary


def load_run(run_dir: Path) -> dict[str, Any]:
    """{'config': ..., 'summary': ..., 'metrics': {name: [S, I, ...] array}} of a run folder."""
    run_dir = Path(run_dir)
    with np.load(run_dir / "metrics.npz") as data:
        metrics = {k: data[k] for k in data.files}
    return {
        "config": json.loads((run_dir / "config.json").read_text()),
        "summary": json.loads((run_dir / "summary.json").read_text()),
        "metrics": metrics,
    }


def csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return buf.getvalue()

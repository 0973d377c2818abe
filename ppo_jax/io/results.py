"""A run's results: per-seed metrics as npz and CSV, the final values that summary.json reports, and loading a run back.

The final return of a run is `final_return(metrics, window)`: per seed, the mean episode return
over the last `window` iterations (window 1: the last iteration's). The train command reports the
last iteration's (window 1); the MuJoCo experiments average the last 10, as training returns are
noisy from one iteration to the next. Every summary that reports a final return records its
window. The final eval return is `final_eval_return(metrics)`: every seed's deterministic
evaluation at the newest iteration that was evaluated. Files go through ppo_jax.io.atomic (a
reader never sees a half-written one); their names are ppo_jax.io.run_folder's.
"""

from __future__ import annotations

import csv
import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ppo_jax.core import advantage_histogram
from ppo_jax.core.config import ConfigError
from ppo_jax.io import run_folder
from ppo_jax.io.atomic import atomic_write
from ppo_jax.io.stats import bootstrap_ci, wilson_ci

CONVERGED_THRESHOLD = 0.95  # p(optimal arm) at the end of a run that counts as converged (the paper's)


def scalar_metric_names(metrics: Mapping[str, np.ndarray]) -> list[str]:
    """Metrics with one value per seed per iteration ([S, I]); the rest (policy tables, the
    advantage histogram) go to npz only."""
    return [k for k, v in metrics.items() if np.ndim(v) == 2]


def with_bin_edges(metrics: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`metrics` as arrays, plus the advantage histogram's bin edges where it is recorded
    (ppo_jax.core.advantage_histogram: `advantage_hist_edges` beside `advantage_hist`), so that a
    metrics file says what its counts count."""
    arrays = {k: np.asarray(v) for k, v in metrics.items()}
    if advantage_histogram.METRIC in arrays:
        arrays[advantage_histogram.EDGES_NAME] = advantage_histogram.EDGES
    return arrays


def without_bin_edges(arrays: Mapping[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    """`arrays` read from a metrics file without the advantage histogram's edges (`with_bin_edges`),
    which must be advantage_histogram.EDGES, the bins every reader of the metric assumes
    (ConfigError otherwise; `where` names the file)."""
    out = dict(arrays)
    edges = out.pop(advantage_histogram.EDGES_NAME, None)
    if edges is not None and not np.array_equal(edges, advantage_histogram.EDGES):
        raise ConfigError(
            f"{where} counts advantages over other bins ({advantage_histogram.EDGES_NAME} "
            f"{np.asarray(edges).tolist()}); allowed: the bins of ppo_jax.core.advantage_histogram.EDGES"
        )
    return out


def write_metrics(out_dir: Path, metrics: Mapping[str, np.ndarray], seeds: list[int], batch_size: int) -> None:
    out_dir = Path(out_dir)
    arrays = with_bin_edges(metrics)
    arrays["seed"] = np.asarray(seeds)
    atomic_write(out_dir / run_folder.METRICS_NPZ, lambda f: np.savez_compressed(f, **arrays), binary=True)

    names = scalar_metric_names(metrics)
    iterations = np.asarray(metrics[names[0]]).shape[1]

    def write_csv(f):
        writer = csv.writer(f)
        writer.writerow(["seed", "iteration", "env_steps", *names])
        columns = [np.asarray(metrics[n]) for n in names]
        for s, seed in enumerate(seeds):
            for i in range(iterations):
                writer.writerow([seed, i + 1, (i + 1) * batch_size, *(_fmt(c[s, i]) for c in columns)])

    atomic_write(out_dir / run_folder.METRICS_CSV, write_csv)


def _fmt(v: Any) -> str:
    v = v.item() if hasattr(v, "item") else v
    return repr(v) if isinstance(v, float) else str(v)


def final_return(metrics: Mapping[str, np.ndarray], window: int) -> np.ndarray:
    """Per seed [S] (float64): the mean of `episode_return` ([S, I]) over the last `window`
    iterations, or over all of them for a run shorter than that; window 1 is the last iteration's."""
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise ValueError(f"window={window!r} is invalid; allowed: an integer >= 1")
    return np.asarray(metrics["episode_return"], np.float64)[:, -window:].mean(axis=1)


def final_eval_return(metrics: Mapping[str, np.ndarray]) -> tuple[np.ndarray, int] | None:
    """(every seed's `eval_return` at the newest evaluated iteration [S], that iteration, 1-based),
    or None where the run made no evaluation. Evaluations sit at chunk ends with NaN in between;
    all seeds are evaluated at the same iterations, so a seed that is not finite there (one that
    diverged) keeps its NaN rather than moving the others to an older evaluation."""
    if "eval_return" not in metrics:
        return None
    evals = np.asarray(metrics["eval_return"], np.float64)
    evaluated = np.flatnonzero(np.isfinite(evals).any(axis=0))
    if evaluated.size == 0:
        return None
    return evals[:, evaluated[-1]], int(evaluated[-1]) + 1


def summarize(
    env_name: str,
    config: Any,
    metrics: Mapping[str, np.ndarray],
    seeds: list[int],
    timing: Mapping[str, Any],
    diverged: Mapping[int, int] | None = None,
    window: int = 1,
) -> dict[str, Any]:
    """The run's `summary.json`: per-seed final values and their mean with a 95% interval: the
    percentile bootstrap's (ppo_jax.io.stats.bootstrap_ci), inside the seeds' range, for returns;
    Wilson's for the converged fraction.

    `diverged` ({seed: first iteration with a NaN/Inf}) leaves those seeds out of the means and
    rates (their per-seed values stay listed, non-finite ones as null) and lists them. The final
    return is `final_return(metrics, window)` (recorded as `final_return_window`); the other values
    are those of the last iteration in `metrics`, which is short of `config.iterations` for a run
    that stopped early (`iterations_done` says how far it got)."""
    diverged = dict(diverged or {})
    healthy = np.array([s not in diverged for s in seeds], bool)
    returns = final_return(metrics, window)
    summary: dict[str, Any] = {
        "env": env_name,
        "objective": config.objective,
        "policy": config.policy,
        "seeds": list(seeds),
        "iterations": config.iterations,
        "iterations_done": int(np.asarray(metrics["episode_return"]).shape[1]),
        "env_steps": config.env_steps,
        "final_return": returns.tolist(),
        "final_return_mean_ci95": list(bootstrap_ci(returns[healthy])) if healthy.any() else [None] * 3,
        "final_return_window": window,
        **timing,
    }
    evaluated = final_eval_return(metrics)
    if evaluated is not None:
        final_eval, iteration = evaluated
        summary["eval_iteration"] = iteration
        summary["final_eval_return"] = final_eval.tolist()
        summary["final_eval_return_mean_ci95"] = (
            list(bootstrap_ci(final_eval[healthy])) if healthy.any() else [None] * 3
        )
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
    """{'config': ..., 'summary': ..., 'metrics': {name: [S, I, ...] array, and `seed` and
    `advantage_hist_edges` as metrics.npz holds them}} of a run folder; raises
    run_folder.RunFolderError (one line) for a folder that is not a run or holds no results yet."""
    run_dir = Path(run_dir)
    config = run_folder.read_config(run_dir)
    where = repr(str(run_dir))
    try:
        summary = json.loads((run_dir / run_folder.SUMMARY).read_text())
        with np.load(run_dir / run_folder.METRICS_NPZ) as data:
            metrics = {k: data[k] for k in data.files}
    except FileNotFoundError as err:
        raise run_folder.RunFolderError(
            f"{where} has no results ({Path(err.filename or '?').name} is missing: the "
            "run is still going, or stopped before its first chunk ended); "
            f"{run_folder.ALLOWED}"
        ) from None
    except (OSError, UnicodeDecodeError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise run_folder.RunFolderError(
            f"{where}: its results are unreadable ({type(err).__name__}: {err}); {run_folder.ALLOWED}"
        ) from None
    return {"config": config, "summary": summary, "metrics": metrics}


def csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return buf.getvalue()

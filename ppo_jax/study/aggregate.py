"""Scores aggregated across tasks with rliable: IQM and mean of per-task normalised scores, and the
probability of improvement of one variant over another, each with a stratified-bootstrap 95% CI.

Input is per-seed final returns as `{variant: [runs, tasks] array}` (the same task order for every
variant). Tasks differ in scale by orders of magnitude, so scores are first normalised per task;
the paper gives no reference (random / expert) scores, so the bounds are the compared runs' own
minimum and maximum per task (`task_bounds`). rliable (an optional dependency: the `report` extra)
is imported inside the functions that use it, so importing this module stays cheap.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from ppo_jax.core.config import ConfigError
from ppo_jax.study.report import fmt_ci

CONFIDENCE = 0.95


def _validated(scores: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """float64 copies of `scores`; one-line ConfigError on an empty table, a non-[runs, tasks] array,
    a shape unlike the first variant's, or a non-finite score."""
    if not scores:
        raise ConfigError("scores: no variants given; expected {variant: [runs, tasks] array}")
    out, shape, first = {}, None, None
    for name, values in scores.items():
        x = np.asarray(values, dtype=np.float64)
        if x.ndim != 2 or 0 in x.shape:
            raise ConfigError(f"scores[{name!r}]: shape {x.shape}; expected a non-empty [runs, tasks] array")
        if shape is None:
            shape, first = x.shape, name
        elif x.shape != shape:
            raise ConfigError(
                f"scores[{name!r}]: shape {x.shape}, unlike {first!r}'s {shape}; variants need equal runs x tasks"
            )
        if not np.all(np.isfinite(x)):
            run, task = np.argwhere(~np.isfinite(x))[0]
            raise ConfigError(
                f"scores[{name!r}]: {x[run, task]} at run {run}, task {task}; scores must be finite (no NaN or inf)"
            )
        out[name] = x
    return out


def task_bounds(raw: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) per task: the minimum and maximum over every variant's runs of that task.

    Min-max normalisation over the compared runs: the paper has no reference scores (random or
    expert returns per task), so 0 is the worst and 1 the best run of that task among those compared;
    the normalised numbers therefore change when variants are added or removed. A task whose runs
    all scored the same gets high = low + 1, so that it normalises to 0 for every run (a tie)."""
    pooled = np.concatenate(list(_validated(raw).values()), axis=0)
    low, high = pooled.min(axis=0), pooled.max(axis=0)
    return low, np.where(high > low, high, low + 1.0)


def normalize_scores(raw: Mapping[str, Any], low: Any, high: Any) -> dict[str, np.ndarray]:
    """(x - low_j) / (high_j - low_j) for every score x of task j, per variant."""
    scores = _validated(raw)
    tasks = next(iter(scores.values())).shape[1]
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if low.shape != (tasks,) or high.shape != (tasks,):
        raise ConfigError(f"task bounds: shapes {low.shape} and {high.shape}; expected ({tasks},), one per task")
    if not np.all(high > low):
        j = int(np.argmin(high > low))
        raise ConfigError(f"task bounds: high {high[j]} <= low {low[j]} for task {j}; need high > low")
    return {name: (x - low) / (high - low) for name, x in scores.items()}


def _rliable() -> tuple[Any, Any]:
    try:
        from rliable import library, metrics  # optional: the report extra
    except ImportError as err:
        raise ImportError(f"aggregate scores need rliable ({err}): pip install -e '.[report]'") from err
    return library, metrics


@contextlib.contextmanager
def _numpy_global_seed(seed: int) -> Iterator[None]:
    """Seeds NumPy's global RNG for the block and puts its previous state back afterwards.

    rliable 1.2's bootstrap classes draw their resampling indices with `np.random.choice` (the global
    RNG): the `random_state` it passes on to arch is not used for them (and arch >= 7 deprecates that
    argument), so seeding the global RNG is the only way to make the intervals reproducible. The
    caller's global RNG state is restored, so nothing outside sees the seed."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _interval(ci: np.ndarray, i: int = 0) -> list[float]:
    return [float(ci[0, i]), float(ci[1, i])]


def aggregate_scores(normalized: Mapping[str, Any], reps: int = 2000, seed: int = 0) -> dict[str, dict[str, Any]]:
    """{variant: {"iqm", "iqm_ci95", "mean", "mean_ci95"}} of normalised [runs, tasks] scores.

    IQM: the 25%-trimmed mean of all runs x tasks pooled (rliable's `aggregate_iqm`); mean: the mean
    over tasks of the per-task mean over runs (`aggregate_mean`). CIs: percentile intervals of
    rliable's stratified bootstrap (runs resampled within each task), `reps` resamples; each variant
    is bootstrapped under `seed` on its own, so its interval does not depend on the other variants."""
    scores = _validated(normalized)
    library, metrics = _rliable()
    both = lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])
    out = {}
    for name, x in scores.items():
        with _numpy_global_seed(seed):
            point, ci = library.get_interval_estimates({name: x}, both, reps=reps, confidence_interval_size=CONFIDENCE)
        out[name] = {
            "iqm": float(point[name][0]),
            "iqm_ci95": _interval(ci[name], 0),
            "mean": float(point[name][1]),
            "mean_ci95": _interval(ci[name], 1),
        }
    return out


def _checked_pairs(scores: Mapping[str, np.ndarray], pairs: Sequence[tuple[str, str]]) -> list[tuple[str, str]]:
    out = []
    for pair in pairs:
        if len(pair) != 2 or any(v not in scores for v in pair):
            raise ConfigError(f"pair {tuple(pair)!r}: expected (X, Y), two of the variants {', '.join(scores)}")
        out.append((str(pair[0]), str(pair[1])))
    return out


def probability_of_improvement(
    normalized: Mapping[str, Any], pairs: Sequence[tuple[str, str]], reps: int = 2000, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """{"X vs Y": {"p", "ci95"}}: P(X > Y), the chance that a random run of X beats a random run of Y
    on the same task (ties count half), averaged over tasks (rliable's `probability_of_improvement`,
    a Mann-Whitney U per task). CI: rliable's stratified independent bootstrap (the runs of X and of
    Y resampled apart, within each task), `reps` resamples under `seed`, each pair on its own."""
    scores = _validated(normalized)
    checked = _checked_pairs(scores, pairs)
    library, metrics = _rliable()
    out = {}
    for x, y in checked:
        key = f"{x} vs {y}"
        with _numpy_global_seed(seed):
            point, ci = library.get_interval_estimates(
                {key: [scores[x], scores[y]]},
                metrics.probability_of_improvement,
                reps=reps,
                confidence_interval_size=CONFIDENCE,
            )
        out[key] = {"p": float(point[key]), "ci95": _interval(np.asarray(ci[key]).reshape(2, 1))}
    return out


def aggregate_table(
    raw: Mapping[str, Any],
    pairs: Sequence[tuple[str, str]],
    tasks: Sequence[str] | None = None,
    reps: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """Raw [runs, tasks] final returns -> one JSON-able dict: the per-task bounds used to normalise
    (`task_bounds`), the aggregates per variant and the probability of improvement per pair.
    `tasks` names the columns (for the record; default task0, task1, ...)."""
    scores = _validated(raw)
    _checked_pairs(scores, pairs)  # before the bootstrap of the aggregates, not after it
    runs, count = next(iter(scores.values())).shape
    names = [str(t) for t in tasks] if tasks is not None else [f"task{j}" for j in range(count)]
    if len(names) != count:
        raise ConfigError(f"tasks: {len(names)} names for {count} task columns")
    low, high = task_bounds(scores)
    normalized = normalize_scores(scores, low, high)
    return {
        "normalization": "min-max per task over all compared runs (no reference scores)",
        "tasks": names,
        "low": [float(v) for v in low],
        "high": [float(v) for v in high],
        "runs": runs,
        "bootstrap": {"method": "stratified, percentile", "reps": reps, "seed": seed, "confidence": CONFIDENCE},
        "aggregates": aggregate_scores(normalized, reps=reps, seed=seed),
        "probability_of_improvement": probability_of_improvement(normalized, pairs, reps=reps, seed=seed),
    }


def format_markdown(table: Mapping[str, Any], digits: int = 3) -> str:
    """Two markdown tables for report.md: IQM and mean per variant; P(X > Y) per pair; 95% CIs."""
    boot = table["bootstrap"]
    lines = [
        f"Scores normalised per task: {table['normalization']}; {len(table['tasks'])} tasks "
        f"({', '.join(table['tasks'])}), {table['runs']} runs each. 95% CIs: {boot['method']} bootstrap, "
        f"{boot['reps']} resamples.",
        "",
        "| variant | IQM (95% CI) | mean (95% CI) |",
        "|---|---|---|",
    ]
    for name, a in table["aggregates"].items():
        iqm, mean = fmt_ci(a["iqm"], a["iqm_ci95"], digits), fmt_ci(a["mean"], a["mean_ci95"], digits)
        lines.append(f"| {name} | {iqm} | {mean} |")
    lines += ["", "| X vs Y | P(X > Y) (95% CI) |", "|---|---|"]
    for key, p in table["probability_of_improvement"].items():
        lines.append(f"| {key} | {fmt_ci(p['p'], p['ci95'], digits)} |")
    lines.append("")
    return "\n".join(lines)

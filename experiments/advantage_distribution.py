"""Normalised advantages early in training, with and without reward scaling: the paper's last figure and its reading.

Reads the metric `advantage_hist` (ppo_jax.core.advantage_histogram: each iteration's z-scored
advantages counted over 42 fixed bins) of a reward-scaling comparison, configurations labelled
`scaling` = return-std / constant / none per `task` (experiments.reward_scaling, and the
mujoco-appendix's share of it). The paper aggregates "normalized advantage values from step 0, 10,
20, ..., 100": here the iterations at 0-based indices 0, 10, ..., 100 of the metric (1-based
iterations 1, 11, ..., 101; iteration 1's batch comes from the initial policy and value net), those
the runs did (`aggregated_iterations`: a --quick run of 3 iterations has index 0 alone), their
counts summed per seed and pooled over seeds.

How far a distribution is from a unit normal's (`distance_from_normal`) is the total-variation
distance between the pooled histogram's bin shares and N(0, 1)'s over the same bins, in [0, 1]:
a z-scored distribution has mean 0 and std 1, so what sets it apart from N(0, 1) is its shape,
bumps (several modes, spikes where rewards dominate) and an off-centre mass (skew). Skew and
excess kurtosis (`shape`) are those of the histogram's density within [-5, 5]
(scipy.stats.rv_histogram), beside the share beyond +-5 that they leave out.

How bumpy a distribution is (`bumpiness`) reads the paper's own words: its hypothesis is that the
distributions are "bumpy" before scaling, "dominated by the reward values", and "smoother" after.
The distance from N(0, 1) also grows when scaling narrows the distribution to one sharp peak, which
is smooth; bumpiness does not: it is 0 for one mode with an inflection either side, however narrow,
wide or skewed, and grows with every shoulder or further mode, as the total variation of the
histogram's slope. Pooled over the paper's iterations, the appendix's histograms without scaling
have shoulders, not second modes, so a count of modes (the total variation of the histogram itself)
would read them all as smooth.

The paper's reading, checked (`claims`), in both readings, each its own verdict:

- on Humanoid, Walker and Hopper, scaling "centers and smooths" the distribution: the distance
  from N(0, 1), and the bumpiness, with return-std scaling are below those without (95% bootstrap
  CI over seeds of the difference below 0: agrees; above 0: differs; else not resolved);
- "the three tasks where scaling changes the return most are the ones where it changes the
  distribution most": per task the return change is abs(mean final return with return-std - without)
  over the task's score range (experiments.mjx_sweep.score_range), the distribution change the
  total-variation distance between the two pooled histograms; the claim compares the top three
  tasks of each. Seeds are resampled within each configuration (the same seeds for a
  configuration's return and histogram, as they come from the same runs); the claim agrees if the
  two top-three sets are the same in at least 95% of the replicates, differs if in at most 5%, and
  is not resolved otherwise. With fewer than the paper's eight tasks measured it is not measured:
  the top three of a subset are not the paper's.
"""

from __future__ import annotations

import dataclasses
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import bootstrap, norm, rv_histogram

from experiments.bandit_plots import pyplot, save
from experiments.mjx_sweep import PAPER_TASKS
from ppo_jax.core import advantage_histogram as H
from ppo_jax.study.report import Claim, fmt_ci
from ppo_jax.study.sweep import Configuration, SweepResult
from ppo_jax.study.tasks import final_returns, iterations_done, score_range, tasks_of

LABEL = "scaling"
WITH, WITHOUT, CONSTANT = "return-std", "none", "constant"
SCALINGS = (WITH, CONSTANT, WITHOUT)  # drawing and table order
PAPER_ITERATIONS = tuple(range(0, 101, 10))  # 0-based, the paper's "step 0, 10, ..., 100"
TOP = 3
RESAMPLES = 1000
AGREE_SHARE = 0.95  # the share of bootstrap replicates with the same top three that agrees (1 - it: differs)
FILENAME = "advantage_distribution.png"


def aggregated_iterations(done: int) -> list[int]:
    """The 0-based iterations of PAPER_ITERATIONS that a run of `done` iterations has."""
    return [i for i in PAPER_ITERATIONS if i < done]


def iterations_text(indices: Sequence[int]) -> str:
    if list(indices) == list(PAPER_ITERATIONS):
        return "0, 10, ..., 100"
    return ", ".join(str(i) for i in indices) or "none"


def normal_shares() -> np.ndarray:
    """[BINS] N(0, 1)'s probability of each bin of advantage_histogram.EDGES."""
    return np.diff(norm.cdf(H.EDGES))


def shares(counts: np.ndarray) -> np.ndarray:
    """Bin shares of histograms [..., BINS] (counts or shares)."""
    counts = np.asarray(counts, np.float64)
    return counts / counts.sum(axis=-1, keepdims=True)


def total_variation(a: np.ndarray, b: np.ndarray) -> Any:
    """Half the L1 distance between histograms' bin shares ([..., BINS] each, broadcast): a float for
    two histograms, an array for batches of them."""
    distance = 0.5 * np.abs(shares(a) - shares(b)).sum(axis=-1)
    return float(distance) if np.ndim(distance) == 0 else distance


def distance_from_normal(counts: np.ndarray) -> Any:
    return total_variation(counts, normal_shares())


def bumpiness(counts: np.ndarray) -> Any:
    """How far histograms [..., BINS] within [-LIMIT, LIMIT] are from one smooth mode: the total
    variation of their slope (the differences from bin to bin, from and back to 0 beyond the edges)
    over twice the slope's range, less 1. A histogram whose slope rises to one maximum and falls to
    one minimum, one mode with an inflection either side (a normal's, a skewed or a narrow one),
    has 0; a shoulder or a further mode turns the slope back once more and adds that turn's depth
    over the slope's range (two equal modes with an empty bin between them: 1). A float for one
    histogram, an array for batches."""
    inner = shares(counts)[..., 1:-1]
    zero = np.zeros_like(inner[..., :1])
    slope = np.diff(np.concatenate([zero, inner, zero], axis=-1), axis=-1)
    travel = np.abs(np.diff(np.concatenate([zero, slope, zero], axis=-1), axis=-1)).sum(axis=-1)
    value = travel / (2 * (slope.max(axis=-1) - slope.min(axis=-1))) - 1
    return float(value) if np.ndim(value) == 0 else value


def shape(counts: np.ndarray) -> dict[str, float]:
    """Skew and excess kurtosis of the histogram's density within [-LIMIT, LIMIT] (the overflow bins
    left out), and the share of the counts beyond +-LIMIT."""
    counts = np.asarray(counts, np.float64)
    inner = counts[1:-1]
    beyond = float((counts[0] + counts[-1]) / counts.sum())
    if not inner.sum():
        return {"skew": float("nan"), "excess_kurtosis": float("nan"), "beyond": beyond}
    skew, kurtosis = rv_histogram((inner, H.INNER_EDGES), density=False).stats(moments="sk")
    return {"skew": float(skew), "excess_kurtosis": float(kurtosis), "beyond": beyond}


# ---- a comparison's histograms ---------------------------------------------------------------------


def recorded(result: SweepResult, c: Configuration) -> bool:
    return H.METRIC in result.metrics[c.name]


def task_iterations(result: SweepResult, task: str) -> list[int]:
    """The iterations aggregated on `task`: those every configuration of it did."""
    return aggregated_iterations(min(iterations_done(result, c) for c in result.select(task=task)))


def seed_counts(result: SweepResult, c: Configuration, iterations: Sequence[int]) -> np.ndarray:
    """[seeds, BINS]: each seed's counts summed over `iterations` (0-based)."""
    return np.asarray(result.metrics[c.name][H.METRIC], np.int64)[:, list(iterations)].sum(axis=1)


def by_scaling(result: SweepResult, task: str) -> dict[str, Configuration]:
    """scaling -> the task's configuration, for those that recorded the histogram."""
    return {c.labels[LABEL]: c for c in result.select(task=task) if LABEL in c.labels and recorded(result, c)}


def measured_tasks(result: SweepResult) -> list[str]:
    """The tasks on which both return-std and none recorded the histogram."""
    return [t for t in tasks_of(result) if {WITH, WITHOUT} <= set(by_scaling(result, t))]


def _bootstrap(samples: Sequence[int], statistic: Any) -> Any:
    """scipy.stats.bootstrap over seeds: each of `samples` (a configuration's seed count) resampled
    on its own, `statistic(*index arrays)` computed on a batch of replicates at once (index arrays
    [..., seeds]; it returns [...]). Seeds go in as their indices, as scipy resamples 1-D data and a
    statistic here reads a seed's whole histogram and its return."""
    return bootstrap(
        tuple(np.arange(n, dtype=np.float64) for n in samples),
        lambda *idx, axis: statistic(*(np.moveaxis(i, axis, -1).astype(np.int64) for i in idx)),
        vectorized=True,
        paired=False,
        n_resamples=RESAMPLES,
        method="percentile",
        random_state=np.random.default_rng(0),
    )


def pooled(counts: np.ndarray, picks: np.ndarray) -> np.ndarray:
    """[..., BINS]: the histograms pooled over the seeds `picks` ([..., seeds] indices into `counts`)."""
    return counts[picks].sum(axis=-2)


def measure_ci(counts: np.ndarray, measure: Any = distance_from_normal) -> tuple[float, float, float]:
    """(`measure` of the pooled `counts` [seeds, BINS], its 95% bootstrap CI over seeds); the
    distance from N(0, 1) by default."""
    point = measure(counts.sum(axis=0))
    if counts.shape[0] < 2:
        return point, float("nan"), float("nan")
    ci = _bootstrap([counts.shape[0]], lambda i: measure(pooled(counts, i))).confidence_interval
    return point, float(ci.low), float(ci.high)


def task_rows(result: SweepResult, task: str) -> list[dict[str, Any]]:
    """One row per scaling recorded on `task`: seeds, the distance from N(0, 1) with its CI, the shape,
    and the distance to the histogram without scaling."""
    configurations, iterations = by_scaling(result, task), task_iterations(result, task)
    pooled_without = None
    if WITHOUT in configurations:
        pooled_without = seed_counts(result, configurations[WITHOUT], iterations).sum(axis=0)
    rows = []
    for scaling in SCALINGS:
        if scaling not in configurations:
            continue
        counts = seed_counts(result, configurations[scaling], iterations)
        pooled = counts.sum(axis=0)
        rows.append(
            {
                "task": task,
                "scaling": scaling,
                "seeds": counts.shape[0],
                "iterations": iterations,
                "pooled": pooled,
                "distance": measure_ci(counts),
                "bumpiness": measure_ci(counts, bumpiness),
                **shape(pooled),
                "to_none": None if pooled_without is None else total_variation(pooled, pooled_without),
            }
        )
    return rows


# ---- claims ------------------------------------------------------------------------------------------

CENTRES_RULE = (
    "d = total-variation distance of the pooled histogram (iterations {iterations}) from N(0, 1)'s over "
    "the same 42 bins; agrees if the 95% bootstrap CI over seeds of d(return-std) - d(none) lies below 0, "
    "differs if above 0, else -"
)
SMOOTHS_RULE = (
    "b = bumpiness of the pooled histogram (iterations {iterations}) within [-5, 5]: the total variation of "
    "its slope over twice the slope's range, less 1 (0: one mode with an inflection either side; a shoulder or "
    "a further mode adds its turn's depth over the range); agrees if the 95% bootstrap CI over seeds of "
    "b(return-std) - b(none) lies below 0, differs if above 0, else -"
)
RANKING_RULE = (
    f"return change: abs(mean final return, return-std - none) / the task's score range; distribution change: "
    f"total-variation distance between the two pooled histograms; agrees if the top-{TOP} sets are the same "
    f"in >= {AGREE_SHARE:.0%} of {RESAMPLES} bootstrap replicates (seeds resampled per configuration), differs "
    f"if in <= {1 - AGREE_SHARE:.0%}, else -; needs all {len(PAPER_TASKS)} of the paper's tasks"
)
RANKING_WHAT = f"the {TOP} tasks where return-std scaling changes the final return most vs the advantage distribution"
# The two readings of "centres and smooths", each a claim per task: (what, the paper's words, symbol,
# measure, rule).
READINGS = (
    (
        "normalised advantages, return-std vs none",
        "scaling centres and smooths the distribution (nearer N(0, 1))",
        "d from N(0, 1)",
        distance_from_normal,
        CENTRES_RULE,
    ),
    (
        "normalised advantages' bumpiness, return-std vs none",
        'bumpy without scaling, "smoother" with it',
        "b",
        bumpiness,
        SMOOTHS_RULE,
    ),
)


def claims(result: SweepResult, paper_tasks: Sequence[str]) -> list[Claim]:
    """The paper's reading as claims: scaling centres and smooths the distribution on each of
    `paper_tasks` measured (the three where it says scaling matters most), read as nearness to
    N(0, 1) and as bumpiness, and the ranking claim."""
    measured = measured_tasks(result)
    out = []
    for task in paper_tasks:
        if task in measured:
            centres, smooths = (_scaling_claim(result, task, *reading) for reading in READINGS)
            out += [_parted(result, task, centres, smooths), smooths]
    out.append(_ranking_claim(result, measured, paper_tasks))
    return out


def _parted(result: SweepResult, task: str, centres: Claim, smooths: Claim) -> Claim:
    """The distance's claim, with why where it differs and the bumpiness beside it agrees."""
    if centres.agrees is not False or smooths.agrees is not True:
        return centres
    kurtosis = {row["scaling"]: row["excess_kurtosis"] for row in task_rows(result, task)}
    return dataclasses.replace(
        centres,
        note=f"The bumpiness claim beside it agrees: with scaling the distribution is one sharper peak (excess "
        f"kurtosis {kurtosis[WITH]:.2f} with, {kurtosis[WITHOUT]:.2f} without), farther from N(0, 1) and smoother.",
    )


def _scaling_claim(result: SweepResult, task: str, what: str, paper: str, symbol: str, measure, rule: str) -> Claim:
    """`measure` of return-std's pooled histogram against none's on `task`: agrees where it is lower."""
    configurations, iterations = by_scaling(result, task), task_iterations(result, task)
    a = seed_counts(result, configurations[WITH], iterations)
    b = seed_counts(result, configurations[WITHOUT], iterations)
    ma, mb = measure_ci(a, measure), measure_ci(b, measure)
    difference = measure(a.sum(axis=0)) - measure(b.sum(axis=0))
    agrees, tolerance = None, rule.format(iterations=iterations_text(iterations))
    if min(len(a), len(b)) >= 2:
        difference_of = lambda i, j: measure(pooled(a, i)) - measure(pooled(b, j))
        ci = _bootstrap([len(a), len(b)], difference_of).confidence_interval
        low, high = float(ci.low), float(ci.high)
        agrees = True if high < 0 else False if low > 0 else None
    else:
        low = high = float("nan")
        tolerance += "; no verdict: fewer than 2 seeds"
    measured = (
        f"{symbol}: {fmt_ci(ma[0], ma[1:])} with vs {fmt_ci(mb[0], mb[1:])} without; "
        f"difference {fmt_ci(difference, (low, high))}"
    )
    return Claim(f"{task}: {what}", paper, measured, agrees, tolerance)


def _ranking_claim(result: SweepResult, measured: Sequence[str], paper_tasks: Sequence[str]) -> Claim:
    paper = f"the same {TOP}: {', '.join(paper_tasks)}"
    missing = [t for t in PAPER_TASKS if t not in measured]
    if missing:
        so_far = f"{len(measured)} so far" + (f" ({', '.join(measured)})" if measured else "")
        return Claim(
            RANKING_WHAT,
            paper,
            f"not measured: needs all {len(PAPER_TASKS)} of the paper's tasks with the advantage histogram, {so_far}",
            None,
            RANKING_RULE,
        )
    changes = task_changes(result, measured)
    top_return, top_distribution = _top(changes, "return_change"), _top(changes, "distribution_change")
    shared = len(set(top_return) & set(top_distribution))
    seeds = [len(c.seeds) for t in measured for c in (by_scaling(result, t)[WITH], by_scaling(result, t)[WITHOUT])]
    measured_text = (
        f"top {TOP} by return change: {', '.join(top_return)}; by distribution change: "
        f"{', '.join(top_distribution)} ({shared} of {TOP} shared)"
    )
    if min(seeds) < 2:
        return Claim(RANKING_WHAT, paper, measured_text, None, RANKING_RULE + "; no verdict: fewer than 2 seeds")
    share = float(np.mean(_same_top_replicates(result, measured)))
    agrees = True if share >= AGREE_SHARE else False if share <= 1 - AGREE_SHARE else None
    return Claim(
        RANKING_WHAT,
        paper,
        f"{measured_text}; the same sets in {share:.0%} of {RESAMPLES} replicates",
        agrees,
        RANKING_RULE,
    )


def task_changes(result: SweepResult, tasks: Sequence[str]) -> dict[str, dict[str, float]]:
    """task -> {return_change, distribution_change} (see the module docstring)."""
    inputs = _change_inputs(result, tasks)
    return {task: {k: float(v) for k, v in _changes(*inputs[task]).items()} for task in tasks}


def _change_inputs(result: SweepResult, tasks: Sequence[str]) -> dict[str, tuple]:
    """task -> (return-std's and none's per-seed final returns, the task's score range, their per-seed
    counts): what the changes are computed from, read once for every bootstrap replicate."""
    out = {}
    for task in tasks:
        configurations, iterations = by_scaling(result, task), task_iterations(result, task)
        a, b = configurations[WITH], configurations[WITHOUT]
        upto = min(iterations_done(result, a), iterations_done(result, b))
        out[task] = (
            final_returns(result, a, upto),
            final_returns(result, b, upto),
            score_range(result, task, upto),
            seed_counts(result, a, iterations),
            seed_counts(result, b, iterations),
        )
    return out


def _changes(returns_a, returns_b, scale, counts_a, counts_b, picks=None) -> dict[str, Any]:
    """The two changes of one task; `picks` (return-std's and none's seed indices, [..., seeds]
    each) resamples the seeds, giving arrays [...]."""
    if picks is None:
        picks = (np.arange(len(returns_a)), np.arange(len(returns_b)))
    i, j = picks
    change = np.abs(returns_a[i].mean(axis=-1) - returns_b[j].mean(axis=-1))
    return {
        "return_change": change / scale if scale > 0 else np.full_like(change, np.nan),
        "distribution_change": total_variation(pooled(counts_a, i), pooled(counts_b, j)),
    }


def _top(changes: Mapping[str, Mapping[str, float]], key: str) -> list[str]:
    """The TOP tasks of largest `key` (NaN last), largest first."""
    return sorted(changes, key=lambda t: -np.nan_to_num(changes[t][key], nan=-np.inf))[:TOP]


def _top_sets(values: np.ndarray) -> np.ndarray:
    """[..., tasks] values -> [..., TOP]: the indices of the TOP largest (NaN last), sorted."""
    order = np.argsort(-np.nan_to_num(values, nan=-np.inf), axis=-1, kind="stable")
    return np.sort(order[..., :TOP], axis=-1)


def _same_top_replicates(result: SweepResult, tasks: Sequence[str]) -> np.ndarray:
    """Per bootstrap replicate, 1 where the top-TOP sets by return and by distribution change agree."""
    inputs = _change_inputs(result, tasks)

    def same(*idx: np.ndarray) -> np.ndarray:
        changes = [_changes(*inputs[t], picks=(idx[2 * k], idx[2 * k + 1])) for k, t in enumerate(tasks)]
        by_return = _top_sets(np.stack([c["return_change"] for c in changes], axis=-1))
        by_distribution = _top_sets(np.stack([c["distribution_change"] for c in changes], axis=-1))
        return np.all(by_return == by_distribution, axis=-1).astype(np.float64)

    samples = [len(inputs[t][k]) for t in tasks for k in (0, 1)]
    return _bootstrap(samples, same).bootstrap_distribution


# ---- the figure and the report's tables --------------------------------------------------------------


def figure(result: SweepResult, out: Path, title: str) -> list[Path]:
    """One panel per measured task: the pooled histograms' densities over [-5, 5] for each scaling,
    N(0, 1)'s density dashed; nothing when no task recorded the histogram."""
    tasks = [t for t in tasks_of(result) if by_scaling(result, t)]
    if not tasks:
        return []
    plt = pyplot()
    cols = min(4, len(tasks))
    grid_rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(grid_rows, cols, figsize=(4.2 * cols, 3.3 * grid_rows), squeeze=False)
    edges, width = H.INNER_EDGES, H.BIN_WIDTH
    # With and without scaling filled, as the paper sets them against each other; constant as a line.
    colors, filled = {WITH: "C0", CONSTANT: "C2", WITHOUT: "C3"}, (WITH, WITHOUT)
    iterations = set()
    for ax, task in zip(axes.flat, tasks):
        for row in task_rows(result, task):
            iterations.add(tuple(row["iterations"]))
            density = shares(row["pooled"])[1:-1] / width
            color = colors[row["scaling"]]
            if row["scaling"] in filled:
                ax.stairs(density, edges, fill=True, color=color, alpha=0.3, lw=0)
            beyond = f", {row['beyond']:.1%} beyond ±5" if row["beyond"] >= 0.001 else ""
            ax.stairs(
                density,
                edges,
                color=color,
                lw=1.2,
                label=f"{row['scaling']}: d={row['distance'][0]:.2f}, b={row['bumpiness'][0]:.2f}{beyond}",
            )
        x = np.linspace(-H.LIMIT, H.LIMIT, 401)
        ax.plot(x, norm.pdf(x), "k--", lw=1.0, label="N(0, 1)")
        ax.set(title=task, xlabel="normalised advantage", ylabel="density", xlim=(-H.LIMIT, H.LIMIT))
        ax.legend(loc="upper left", fontsize=6, framealpha=0.8)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    which = "; ".join(iterations_text(i) for i in sorted(iterations))
    full = (
        f"{title}: normalised advantages over iterations {which} (0-based), pooled over seeds; d: distance from "
        "N(0, 1), b: bumpiness (0: one smooth mode)"
    )
    fig.suptitle(textwrap.fill(full, int(11 * 4.2 * cols)), fontsize=10)
    return [save(fig, Path(out) / FILENAME)]


def report_section(result: SweepResult) -> str:
    """Markdown: per task and scaling the distribution's numbers, then per task the two changes."""
    tasks = [t for t in tasks_of(result) if by_scaling(result, t)]
    lines = ["## Normalised advantages in the first 100 iterations", ""]
    if not tasks:
        return "\n".join(lines + ["Not measured: these runs recorded no advantage histogram (advantage_hist).", ""])
    lines += [
        "The advantages' z-scores counted over 42 bins (ppo_jax.core.advantage_histogram) at the 0-based "
        "iterations 0, 10, ..., 100 that the runs did, pooled over seeds. d: total-variation distance of the "
        "pooled histogram from N(0, 1)'s over the same bins [95% bootstrap CI over seeds]; b: its bumpiness "
        "(the total variation of its slope within [-5, 5] over twice the slope's range, less 1: 0 for one mode "
        "with an inflection either side, more for every shoulder or further mode) [95% CI]; skew and excess "
        "kurtosis of the histogram within [-5, 5]; to none: its distance to the histogram without scaling. "
        "Return change: abs(mean final return with return-std - without) over the task's score range.",
        "",
        "| task | scaling | seeds | iterations | d from N(0, 1) | b (bumpiness) | skew | excess kurtosis | beyond ±5 "
        "| to none |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in tasks:
        for row in task_rows(result, task):
            to_none = "-" if row["to_none"] is None else f"{row['to_none']:.3f}"
            lines.append(
                f"| {task} | {row['scaling']} | {row['seeds']} | {iterations_text(row['iterations'])} | "
                f"{fmt_ci(row['distance'][0], row['distance'][1:], 3)} | "
                f"{fmt_ci(row['bumpiness'][0], row['bumpiness'][1:], 3)} | {row['skew']:.2f} | "
                f"{row['excess_kurtosis']:.2f} | {row['beyond']:.2%} | {to_none} |"
            )
    measured = measured_tasks(result)
    if measured:
        changes = task_changes(result, measured)
        lines += [
            "",
            "| task | return change (share of the score range) | distribution change (return-std to none) |",
            "|---|---|---|",
        ]
        lines += [
            f"| {t} | {changes[t]['return_change']:.3f} | {changes[t]['distribution_change']:.3f} |" for t in measured
        ]
    return "\n".join(lines) + "\n"

"""experiments.advantage_distribution: the numbers of the advantage-distribution figure and the verdicts of its claims.

Every sweep here is built by hand (nothing compiled): per seed and iteration, `advantage_hist`
counts drawn from known bin shares (a unit normal's, or a two-bump mixture), and final returns as
in tests/test_mjx_claim_verdicts.py (a curve from 0 that holds its final value over the last
FINAL_WINDOW iterations, so a task's score range is its best mean final return).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from experiments import advantage_distribution as A
from experiments import reward_scaling
from experiments.mjx_sweep import FINAL_WINDOW, PAPER_TASKS
from ppo_jax.core import advantage_histogram as H
from ppo_jax.core.config import PPOConfig
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult

ITERATIONS = 120  # past the paper's iteration 100, and >= 50: not a quick run
BATCH = 2048
SEEDS = 6
MATTERS = reward_scaling.SCALING_MATTERS_MOST


def bin_shares(components) -> np.ndarray:
    """[BINS] shares of a mixture of normals, [(weight, mean, std)], over advantage_histogram.EDGES."""
    return sum(w * np.diff(stats.norm.cdf(H.EDGES, m, s)) for w, m, s in components)


SMOOTH = bin_shares([(1.0, 0.0, 1.0)])
BUMPY = bin_shares([(0.5, -0.95, 0.3), (0.5, 0.95, 0.3)])  # two spikes, about mean 0 and std 1
SLIGHTLY_BUMPY = 0.9 * SMOOTH + 0.1 * BUMPY


def histograms(shares, rng, iterations: int = ITERATIONS) -> np.ndarray:
    return rng.multinomial(BATCH, shares / shares.sum(), size=(SEEDS, iterations)).astype(np.int32)


def returns(final: float, rng, iterations: int = ITERATIONS) -> np.ndarray:
    out = np.zeros((SEEDS, iterations))
    out[:, -FINAL_WINDOW:] = (final + rng.normal(scale=0.02 * final, size=SEEDS))[:, None]
    return out


def sweep(runs, iterations: int = ITERATIONS, with_histogram: bool = True) -> SweepResult:
    """{(task, scaling): (bin shares, final return)} -> a SweepResult of those runs."""
    rng = np.random.default_rng(0)
    configurations, metrics = [], {}
    for (task, scaling), (shares, final) in runs.items():
        name = f"{task}_{scaling}"
        config = PPOConfig(iterations=iterations)
        configurations.append(
            Configuration(name, {"task": task, "scaling": scaling}, task, {}, config, tuple(range(SEEDS)))
        )
        metrics[name] = {"episode_return": returns(final, rng, iterations)}
        if with_histogram:
            metrics[name][H.METRIC] = histograms(shares, rng, iterations)
    return SweepResult(Sweep("test", tuple(configurations), final_window=FINAL_WINDOW), metrics, {})


def paper_like(bumpy_without=MATTERS, gains=MATTERS, tasks=PAPER_TASKS) -> SweepResult:
    """Return-std scaling smooth everywhere; without it bumpy on `bumpy_without`, slightly bumpy
    elsewhere; scaling more than doubles the return on `gains` and changes it little elsewhere."""
    runs = {}
    for task in tasks:
        without = BUMPY if task in bumpy_without else SLIGHTLY_BUMPY
        runs[(task, "return-std")] = (SMOOTH, 1000.0)
        runs[(task, "constant")] = (SMOOTH, 990.0)
        runs[(task, "none")] = (without, 400.0 if task in gains else 960.0)
    return sweep(runs)


# ---- the numbers ----------------------------------------------------------------------------------


def test_the_paper_iterations_are_0_10_to_100_clamped_to_what_a_run_did():
    assert A.aggregated_iterations(489) == list(range(0, 101, 10))
    assert A.aggregated_iterations(100) == list(range(0, 91, 10))  # index 100 is the 101st iteration
    assert A.aggregated_iterations(3) == [0]  # --quick
    assert A.iterations_text(A.aggregated_iterations(489)) == "0, 10, ..., 100"


def test_seed_counts_sum_exactly_the_aggregated_iterations():
    # Iteration i puts all its samples in bin i % BINS: the sum over 0, 10, ... names which were taken.
    hist = np.zeros((2, ITERATIONS, H.BINS), np.int32)
    hist[:, np.arange(ITERATIONS), np.arange(ITERATIONS) % H.BINS] = 7
    result = sweep({("hopper", "none"): (SMOOTH, 1.0)})
    result.metrics["hopper_none"][H.METRIC] = hist
    (c,) = result.sweep.configurations
    counts = A.seed_counts(result, c, A.task_iterations(result, "hopper"))
    expected = np.zeros(H.BINS, np.int64)
    np.add.at(expected, np.arange(0, 101, 10) % H.BINS, 7)
    np.testing.assert_array_equal(counts, np.stack([expected] * 2))


def test_distances_are_total_variation_from_the_normals_bin_shares():
    np.testing.assert_allclose(A.normal_shares().sum(), 1.0)
    assert A.distance_from_normal(A.normal_shares() * 1e6) == pytest.approx(0.0, abs=1e-12)
    one_bin, other_bin = np.eye(H.BINS)[10], np.eye(H.BINS)[30]
    assert A.total_variation(one_bin, other_bin) == pytest.approx(1.0)
    # All the mass in [0, 0.25): N(0, 1) has 1 - P(bin) elsewhere.
    assert A.distance_from_normal(np.eye(H.BINS)[21]) == pytest.approx(1 - A.normal_shares()[21])


def test_shape_is_the_skew_and_excess_kurtosis_of_the_histograms_density_within_the_inner_bins():
    # A z-scored Gamma(4) sample (skew 1): the histogram's moments are the sample's within [-5, 5],
    # up to the bins' width (which adds w^2 / 12 to the variance).
    z = (np.random.default_rng(1).gamma(4.0, size=400_000) - 4.0) / 2.0
    counts, _ = np.histogram(z, H.EDGES)
    inner = z[(z >= -5) & (z < 5)]
    got = A.shape(counts)
    assert got["skew"] == pytest.approx(stats.skew(inner), abs=0.03) and got["skew"] > 0.9
    assert got["excess_kurtosis"] == pytest.approx(stats.kurtosis(inner), abs=0.06)
    assert got["beyond"] == pytest.approx(np.mean(np.abs(z) >= 5), abs=1e-9)
    symmetric = A.shape(A.normal_shares() * 1e6)
    assert symmetric["skew"] == pytest.approx(0.0, abs=1e-9) and abs(symmetric["excess_kurtosis"]) < 0.05


def test_bumpiness_is_zero_for_one_smooth_mode_and_each_shoulder_or_mode_adds_its_turn():
    inner = lambda *values: np.concatenate([[0.0], values, np.zeros(H.BINS - 2 - len(values)), [0.0]])
    # One mode with an inflection either side, whatever its width or skew: 0 (exact bin shares).
    assert A.bumpiness(A.normal_shares()) == pytest.approx(0.0, abs=1e-12)
    skewed = np.diff(stats.skewnorm.cdf(H.EDGES, 4.0, loc=-0.7, scale=1.2))  # skew 0.78
    assert A.bumpiness(skewed) == pytest.approx(0.0, abs=1e-12)
    assert A.bumpiness(bin_shares([(1.0, 0.0, 0.4)])) == pytest.approx(0.0, abs=1e-12)  # a spike
    # Two equal modes with an empty bin between: slopes 1, -1, 1, -1 travel 8 over twice the range 2.
    assert A.bumpiness(inner(1, 0, 1)) == pytest.approx(1.0)
    # A dip to half the peak: slopes 2, -1, 1, -2 travel 12 over 2 x 4.
    assert A.bumpiness(inner(2, 1, 2)) == pytest.approx(0.5)
    # A shoulder (one mode, the rise pausing at 2): slopes 1, 1, 0, 2, -2, -1, -1 travel 10 over 2 x 4.
    assert A.bumpiness(inner(1, 2, 2, 4, 2, 1)) == pytest.approx(0.25)
    # The overflow bins (beyond +-5) are not part of the shape.
    overflow = inner(1, 2, 1)
    overflow[0] = overflow[-1] = 5.0
    assert A.bumpiness(overflow) == pytest.approx(0.0)
    # Batches: one value per histogram.
    np.testing.assert_allclose(A.bumpiness(np.stack([inner(1, 0, 1), inner(2, 1, 2)])), [1.0, 0.5])
    assert A.bumpiness(BUMPY) > 0.8  # two spikes, a near-empty dip between
    # The small spikes sit at the normal's inflections, steepening its slope without turning it back.
    assert A.bumpiness(SLIGHTLY_BUMPY) == pytest.approx(0.0, abs=1e-12)


# ---- the claims -------------------------------------------------------------------------------------


def distribution_claims(result: SweepResult) -> dict:
    return {c.what: c for c in A.claims(result, MATTERS)}


def test_smoothed_where_the_return_changes_most_agrees_with_the_paper():
    claims = distribution_claims(paper_like())
    for task in MATTERS:
        centres = claims[f"{task}: normalised advantages, return-std vs none"]
        assert centres.agrees is True, centres
        assert "iterations 0, 10, ..., 100" in centres.tolerance
        smooths = claims[f"{task}: normalised advantages' bumpiness, return-std vs none"]
        assert smooths.agrees is True, smooths
    ranking = claims[A.RANKING_WHAT]
    assert ranking.agrees is True, ranking
    texts = [t for c in claims.values() for t in (c.what, c.paper, c.measured, c.tolerance)]
    assert not any("|" in t for t in texts)  # each is a cell of report.md's table
    assert ranking.measured.endswith(f"the same sets in 100% of {A.RESAMPLES} replicates")
    for task in MATTERS:
        assert task in ranking.measured.split(";")[0]


def test_the_distribution_changing_most_on_other_tasks_differs():
    claims = distribution_claims(paper_like(bumpy_without=("swimmer", "reacher", "halfcheetah")))
    ranking = claims[A.RANKING_WHAT]
    assert ranking.agrees is False and "(0 of 3 shared)" in ranking.measured, ranking
    # Where scaling leaves a slightly bumpy distribution, the CI still resolves that it is nearer N(0, 1).
    assert all(claims[f"{t}: normalised advantages, return-std vs none"].agrees is True for t in MATTERS)


def test_scaling_that_makes_the_distribution_bumpier_differs():
    runs = {
        (t, s): (BUMPY if s == "return-std" else SMOOTH, 1000.0) for t in ("hopper",) for s in ("return-std", "none")
    }
    claims = distribution_claims(sweep(runs))
    centres = claims["hopper: normalised advantages, return-std vs none"]
    assert centres.agrees is False, centres
    assert claims["hopper: normalised advantages' bumpiness, return-std vs none"].agrees is False


def test_a_peaked_single_mode_is_far_from_the_normal_but_not_bumpy():
    """Scaling that narrows the distribution to one sharp peak (as Walker2d's and Hopper's runs do)
    moves it away from N(0, 1), which the distance reads as "differs", and leaves it with one mode:
    the two readings of "centres and smooths" part here."""
    runs = {("hopper", "return-std"): (bin_shares([(1.0, 0.0, 0.6)]), 1000.0), ("hopper", "none"): (SMOOTH, 400.0)}
    result = sweep(runs)
    assert distribution_claims(result)["hopper: normalised advantages, return-std vs none"].agrees is False
    for c in result.sweep.configurations:  # one mode each, up to the sampled counts' wiggles
        pooled = A.seed_counts(result, c, A.task_iterations(result, "hopper")).sum(axis=0)
        assert abs(A.bumpiness(pooled)) < 0.05, c.name


def test_where_scaling_leaves_one_sharper_peak_of_a_shouldered_distribution_the_readings_part_and_say_why():
    shouldered = bin_shares([(0.8, -0.3, 0.8), (0.2, 1.3, 0.35)])  # a second bump on the right flank
    runs = {("hopper", "return-std"): (bin_shares([(1.0, 0.0, 0.6)]), 1000.0), ("hopper", "none"): (shouldered, 400.0)}
    claims = distribution_claims(sweep(runs))
    centres = claims["hopper: normalised advantages, return-std vs none"]
    smooths = claims["hopper: normalised advantages' bumpiness, return-std vs none"]
    assert (centres.agrees, smooths.agrees) == (False, True)
    assert centres.note.startswith("The bumpiness claim beside it agrees: with scaling the distribution is one sharper")
    assert smooths.note == ""


@pytest.mark.parametrize("tasks", [PAPER_TASKS[:7], ("inverted-pendulum",)])
def test_with_fewer_than_the_papers_eight_tasks_the_ranking_is_not_measured(tasks):
    ranking = distribution_claims(paper_like(tasks=tasks))[A.RANKING_WHAT]
    assert ranking.agrees is None and ranking.measured.startswith("not measured"), ranking
    assert f"{len(tasks)} so far" in ranking.measured


def test_runs_without_the_histogram_are_not_measured_and_draw_nothing(tmp_path):
    result = sweep({(t, s): (SMOOTH, 1.0) for t in PAPER_TASKS for s in ("return-std", "none")}, with_histogram=False)
    (ranking,) = A.claims(result, MATTERS)
    assert ranking.agrees is None and "0 so far" in ranking.measured
    assert A.figure(result, tmp_path, "t") == [] and "Not measured" in A.report_section(result)


def test_reward_scaling_reports_the_distribution_claims_figure_and_table(tmp_path):
    pytest.importorskip("matplotlib")
    result = paper_like(tasks=("hopper", "swimmer"))  # two panels: drawing is most of this test's time
    whats = [c.what for c in reward_scaling.claims(result)]
    assert A.RANKING_WHAT in whats and "hopper: normalised advantages, return-std vs none" in whats
    drawn = reward_scaling.figures(result, tmp_path)
    assert [p.name for p in drawn] == ["reward_scaling.png", A.FILENAME] and all(p.exists() for p in drawn)
    section = reward_scaling.report_sections(result, tmp_path)
    assert section.count("| hopper | ") == 4  # three scalings, and the changes' row
    assert "| hopper | return-std | 6 | 0, 10, ..., 100 |" in section

"""ppo_jax.study.aggregate against hand computations on a small fixed table: 2 variants x 4 runs x 3 tasks."""

import json

import numpy as np
import pytest

from ppo_jax.core.config import ConfigError
from ppo_jax.study.aggregate import (
    aggregate_scores,
    aggregate_table,
    format_markdown,
    normalize_scores,
    probability_of_improvement,
    task_bounds,
)

REPS = 200  # bootstrap resamples: enough for an interval, few enough for a fast test

# Three tasks on unlike scales (hundreds, small negatives, thousands), with ties across variants.
RAW = {
    "a": np.array([[100, -5, 1000], [200, -3, 3000], [300, -8, 2000], [400, -1, 5000]], float),
    "b": np.array([[0, -10, 1000], [100, -2, 2000], [200, -6, 1000], [500, -4, 4000]], float),
}
# Bounds over both variants' runs: task 0 in [0, 500], task 1 in [-10, -1], task 2 in [1000, 5000].
NORMALIZED = {
    "a": np.array([[0.2, 5 / 9, 0.0], [0.4, 7 / 9, 0.5], [0.6, 2 / 9, 0.25], [0.8, 1.0, 1.0]]),
    "b": np.array([[0.0, 0.0, 0.0], [0.2, 8 / 9, 0.25], [0.4, 4 / 9, 0.0], [1.0, 6 / 9, 0.75]]),
}


def hand_iqm(x):
    """Mean of the middle half of all scores pooled: drop the lowest and highest quarter (12 -> 6)."""
    pooled = sorted(np.asarray(x).ravel().tolist())
    cut = len(pooled) // 4
    middle = pooled[cut : len(pooled) - cut]
    return sum(middle) / len(middle)


def hand_poi(x, y):
    """Mean over tasks of the Mann-Whitney statistic: mean over run pairs of [x > y] + 0.5 [x == y]."""
    per_task = []
    for j in range(x.shape[1]):
        wins = [float(xi > yj) + 0.5 * float(xi == yj) for xi in x[:, j] for yj in y[:, j]]
        per_task.append(sum(wins) / len(wins))
    return sum(per_task) / len(per_task)


def test_task_bounds_and_normalization_match_hand_values():
    low, high = task_bounds(RAW)
    np.testing.assert_array_equal(low, [0, -10, 1000])
    np.testing.assert_array_equal(high, [500, -1, 5000])
    normalized = normalize_scores(RAW, low, high)
    for name in RAW:
        np.testing.assert_allclose(normalized[name], NORMALIZED[name], rtol=0, atol=1e-12)


def test_a_task_whose_runs_all_tie_normalizes_to_zero():
    raw = {"a": np.array([[1.0, 7.0], [3.0, 7.0]]), "b": np.array([[2.0, 7.0], [5.0, 7.0]])}
    low, high = task_bounds(raw)
    normalized = normalize_scores(raw, low, high)
    np.testing.assert_array_equal(normalized["a"], [[0.0, 0.0], [0.5, 0.0]])
    np.testing.assert_array_equal(normalized["b"], [[0.25, 0.0], [1.0, 0.0]])


def test_iqm_and_mean_point_estimates_match_hand_computation():
    out = aggregate_scores(NORMALIZED, reps=REPS)
    # By hand from the sorted values: a's middle six are 0.25, 0.4, 0.5, 5/9, 0.6, 7/9.
    assert out["a"]["iqm"] == pytest.approx(37 / 72, abs=1e-12)
    assert out["b"]["iqm"] == pytest.approx(353 / 1080, abs=1e-12)
    for name in NORMALIZED:
        assert out[name]["iqm"] == pytest.approx(hand_iqm(NORMALIZED[name]), abs=1e-12)
    # Mean over tasks of the mean over runs (equal runs per task: the mean of all twelve).
    assert out["a"]["mean"] == pytest.approx(227 / 432, abs=1e-12)
    assert out["b"]["mean"] == pytest.approx(23 / 60, abs=1e-12)


def test_probability_of_improvement_matches_the_per_task_mann_whitney_average():
    out = probability_of_improvement(NORMALIZED, [("a", "b"), ("b", "a")], reps=REPS)
    # Per task 10/16, 10/16 and 10.5/16 (two ties with 1000 and one with 2000 in task 2).
    assert hand_poi(NORMALIZED["a"], NORMALIZED["b"]) == pytest.approx(61 / 96, abs=1e-12)
    assert out["a vs b"]["p"] == pytest.approx(61 / 96, abs=1e-12)
    assert out["b vs a"]["p"] == pytest.approx(1 - 61 / 96, abs=1e-12)
    # Monotone per task: the raw scores give the same probability as the normalised ones.
    assert probability_of_improvement(RAW, [("a", "b")], reps=REPS)["a vs b"]["p"] == pytest.approx(61 / 96)


def test_intervals_contain_the_estimate_are_seeded_and_leave_the_global_rng_alone():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = (
        aggregate_scores(NORMALIZED, reps=REPS, seed=0),
        probability_of_improvement(NORMALIZED, [("a", "b")], reps=REPS, seed=0),
    )
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    np.random.seed(999)  # another global state: the intervals must not depend on it
    again = (
        aggregate_scores(NORMALIZED, reps=REPS, seed=0),
        probability_of_improvement(NORMALIZED, [("a", "b")], reps=REPS, seed=0),
    )
    assert again == first
    other = aggregate_scores(NORMALIZED, reps=REPS, seed=1)
    assert other != first[0]
    aggregates, poi = first
    for name, a in aggregates.items():
        for metric in ("iqm", "mean"):
            low, high = a[f"{metric}_ci95"]
            assert 0.0 <= low < a[metric] < high <= 1.0, (name, metric, a)
    low, high = poi["a vs b"]["ci95"]
    assert 0.0 <= low < poi["a vs b"]["p"] < high <= 1.0


def test_aggregate_table_is_jsonable_and_formats_as_markdown():
    table = aggregate_table(RAW, [("a", "b")], tasks=["t0", "t1", "t2"], reps=REPS)
    assert json.loads(json.dumps(table)) == table
    assert table["low"] == [0.0, -10.0, 1000.0] and table["high"] == [500.0, -1.0, 5000.0]
    assert table["aggregates"]["a"]["iqm"] == pytest.approx(37 / 72)
    assert table["probability_of_improvement"]["a vs b"]["p"] == pytest.approx(61 / 96)
    text = format_markdown(table)
    a, p = table["aggregates"]["a"], table["probability_of_improvement"]["a vs b"]
    assert f"| a | {37 / 72:.3f} [{a['iqm_ci95'][0]:.3f}, {a['iqm_ci95'][1]:.3f}] | {227 / 432:.3f} [" in text
    assert f"| a vs b | {61 / 96:.3f} [{p['ci95'][0]:.3f}, {p['ci95'][1]:.3f}] |" in text


@pytest.mark.parametrize(
    "bad, named",
    [
        ({**RAW, "b": np.where(RAW["b"] == 200, np.nan, RAW["b"])}, "'b'"),
        ({**RAW, "b": RAW["b"][:, :2]}, "'b'"),
        ({**RAW, "b": RAW["b"][:3]}, "'b'"),
        ({"a": RAW["a"].ravel()}, "'a'"),
    ],
    ids=["nan", "fewer-tasks", "fewer-runs", "not-2d"],
)
def test_bad_scores_are_refused_in_one_line(bad, named):
    for call in (
        lambda: task_bounds(bad),
        lambda: aggregate_scores(bad, reps=REPS),
        lambda: aggregate_table(bad, [], reps=REPS),
    ):
        with pytest.raises(ConfigError) as err:
            call()
        assert named in str(err.value) and "\n" not in str(err.value)


def test_unknown_variant_in_a_pair_is_refused():
    with pytest.raises(ConfigError, match="'c'"):
        probability_of_improvement(NORMALIZED, [("a", "c")], reps=REPS)

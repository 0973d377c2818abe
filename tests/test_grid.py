"""A grid over seeds (ppo_jax.run.grid): every grid point runs the same seeds, the keys and the
Hyperparams aligned run by run, a summary per point over its seeds, and bad input in one line.
Nothing here trains (tests/test_train.py runs the README's grid)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import envs
import ppo_jax
from ppo_jax.core.config import ConfigError
from ppo_jax.io.stats import bootstrap_ci


@pytest.fixture(scope="module")
def runs():
    config = envs.get_spec("discrete-bandit").default_config().replace(objective="kl-reverse")
    grid = ppo_jax.Hyperparams.grid(config, lr=[0.1, 0.03, 0.01], kl_beta=[1.0, 3.0])  # 6 points
    return ppo_jax.grid_runs(grid, seeds=[4, 7, 9, 11])


def test_every_point_runs_the_same_seeds_and_its_own_values(runs):
    assert runs.points == 6 and runs.seeds == (4, 7, 9, 11)
    keys = jax.random.key_data(runs.keys)
    seed_keys = jax.random.key_data(ppo_jax.seed_keys([4, 7, 9, 11]))
    assert keys.shape[0] == 24 and all(np.array_equal(keys[4 * p : 4 * p + 4], seed_keys) for p in range(6))
    for name in ("lr", "kl_beta", "clip_eps", "entropy_coef"):
        np.testing.assert_array_equal(np.asarray(getattr(runs.hparams, name)), np.repeat(getattr(runs.grid, name), 4))
    assert sorted(runs.swept()) == ["kl_beta", "lr"]


def test_the_summary_is_each_points_mean_and_bootstrap_interval_over_its_seeds(runs):
    values = np.arange(24, dtype=np.float64) ** 1.5 / 100  # run r's value, point-major
    values[5] = np.nan  # a diverged seed of point 1
    summary = runs.summary(values)
    assert [(s["lr"], s["kl_beta"]) for s in summary] == [
        (0.1, 1.0),
        (0.1, 3.0),
        (0.03, 1.0),
        (0.03, 3.0),
        (0.01, 1.0),
        (0.01, 3.0),
    ]
    for p, s in enumerate(summary):
        own = values[4 * p : 4 * p + 4]
        own = own[np.isfinite(own)]
        mean, low, high = bootstrap_ci(own)
        assert (s["mean"], s["ci95"], s["seeds"]) == (mean, [low, high], len(own))
        assert own.min() <= low <= mean <= high <= own.max()
    assert summary[1]["excluded"] == 1 and summary[0]["excluded"] == 0


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.from_config(config), range(3)), ("one run's values",)),
        (lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.grid(config, lr=[0.1]), []), ("seeds=[]",)),
        (
            lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.grid(config, lr=[0.1]), [1, 1]),
            ("seeds=[1, 1]", "distinct"),
        ),
        (lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.grid(config, lr=[0.1]), [-1]), ("seeds=[-1]",)),
        (lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.grid(config, lr=[0.1]), 5), ("seeds=5", "range(5)")),
        (
            lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.grid(config, lr=[0.1, 0.2]), range(2)).summary(
                np.zeros(3)
            ),
            ("shape (3,)", "4 rows"),
        ),
        (
            lambda config: ppo_jax.grid_runs(ppo_jax.Hyperparams.grid(config, lr=[0.1, 0.2]), range(2)).summary(
                np.zeros((4, 5))
            ),
            ("(4, 5)", "one number per run"),
        ),
    ],
)
def test_bad_input_is_one_line(make, words):
    config = envs.get_spec("discrete-bandit").default_config()
    with pytest.raises(ConfigError) as err:
        make(config)
    message = str(err.value)
    assert "\n" not in message and "allowed" in message, message
    for word in words:
        assert word in message, (word, message)

"""Evaluation between chunks: deterministic actions on envs of its own, checked against closed forms.

On the noiseless double-peak bandit the return of the deterministic action is the reward
function at the policy's mean, so an evaluation must reproduce r(mean) to float precision; on the
discrete bandit it is the mean of the arm the policy ranks first, under the run's own arm draw.
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scan_evaluation import scan_over_the_limit

import envs
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.distributions import make_family
from ppo_jax.core.environment import initial_state
from ppo_jax.core.evaluation import episode_limit, make_evaluate
from ppo_jax.core.spaces import Box
from ppo_jax.run.options import RunOptions
from ppo_jax.run.runner import run_seeds

SEEDS = [0, 1, 2]


def double_peak(a):
    a = np.clip(a, -5.0, 5.0)
    return 1.1 * np.exp(-1.2 * (a + 2.0) ** 2) + 0.9 * np.exp(-0.9 * (a - 1.0) ** 2)


def _config(name, **changes):
    return envs.get_spec(name).default_config().replace(**changes)


@pytest.fixture(scope="module")
def gaussian_runs():
    env = envs.make("double-peak", noise=0.0)
    base = _config("double-peak", iterations=6, batch_size=64, minibatches=4, epochs=2)
    with_eval = run_seeds(base.replace(eval_envs=4), env, SEEDS, options=RunOptions(chunk=3))
    without = run_seeds(base, env, SEEDS, options=RunOptions(chunk=3))
    return with_eval, without


def test_deterministic_eval_is_the_reward_at_the_policy_mean(gaussian_runs):
    result, _ = gaussian_runs
    evals = result.metrics["eval_return"]
    assert evals.shape == (len(SEEDS), 6)
    # Evaluated after each chunk of 3 iterations, with the parameters the chunk ended on.
    assert np.all(np.isnan(evals[:, [0, 1, 3, 4]]))
    for it in (2, 5):
        expected = double_peak(result.metrics["policy_mean"][:, it])
        np.testing.assert_allclose(evals[:, it], expected, rtol=1e-5, atol=1e-6)
    assert np.all(result.metrics["eval_length"][:, [2, 5]] == 1.0)  # a bandit episode is one step


def test_evaluation_does_not_change_training(gaussian_runs):
    with_eval, without = gaussian_runs
    assert set(with_eval.metrics) - set(without.metrics) == {"eval_return", "eval_length"}
    for name, value in without.metrics.items():
        np.testing.assert_array_equal(with_eval.metrics[name], value, err_msg=name)


def test_an_evaluation_compiled_beside_the_first_chunks_gives_the_same_run(gaussian_runs, monkeypatch):
    # The GPU's order (the chunks start before the evaluation's program is ready; the first
    # evaluation waits for it), forced on the CPU: the same programs, so the same numbers, bit for bit.
    # Its compile held back until 1 s after the first evaluation is asked for, so that the run waits
    # for it with the chunk done: that wait counts as compile time, not run time (six bandit
    # iterations run in milliseconds).
    import threading

    from ppo_jax.run import programs

    monkeypatch.setattr(programs, "_evaluation_compiles_beside_the_run", lambda: True)
    compile_evaluation, release = programs._compile_evaluation, threading.Event()

    def held_back(*args):
        release.wait(timeout=120)
        return compile_evaluation(*args)

    monkeypatch.setattr(programs, "_compile_evaluation", held_back)
    deferrals = []

    class Recorded(programs._Deferred):
        def __call__(self, *args):
            deferrals.append(args)
            if len(deferrals) == 1:
                threading.Timer(1.0, release.set).start()
            return super().__call__(*args)

    monkeypatch.setattr(programs, "_Deferred", Recorded)
    env = envs.make("double-peak", noise=0.0)
    config = _config("double-peak", iterations=6, batch_size=64, minibatches=4, epochs=2, eval_envs=4)
    deferred = run_seeds(config, env, SEEDS, options=RunOptions(chunk=3))
    expected, _ = gaussian_runs
    assert set(deferred.metrics) == set(expected.metrics)
    for name, value in expected.metrics.items():
        np.testing.assert_array_equal(deferred.metrics[name], value, err_msg=name)
    assert len(deferrals) == 2  # two evaluations, deferred
    waited = deferred.compile_breakdown["eval_wait"]
    assert waited >= 1.0 and deferred.run_seconds < waited and deferred.compile_seconds > waited


def test_discrete_eval_pays_the_mean_of_the_arm_ranked_first():
    env = envs.make("discrete-bandit", num_actions=10, noise=0.0)
    config = _config("discrete-bandit", iterations=4, eval_envs=3)
    result = run_seeds(config, env, SEEDS, options=RunOptions(chunk=4))
    logits = np.asarray(result.state.params["policy"]["params"]["logits"])  # [S, 10]
    means = np.asarray(result.state.env_state.task["means"])[:, 0]  # [S, 10]
    expected = means[np.arange(len(SEEDS)), logits.argmax(axis=-1)]
    np.testing.assert_allclose(result.metrics["eval_return"][:, -1], expected, rtol=1e-6)


def test_stochastic_eval_samples_and_deterministic_does_not():
    import jax

    env = envs.make("double-peak", noise=0.0)
    config = _config("double-peak", iterations=1)
    params = {"params": {"loc": np.array([0.3], np.float32), "log_scale": np.array([0.0], np.float32)}}
    from ppo_jax.core.normalization import init_stats

    stats = init_stats((1,))
    det = make_evaluate(config, env, 256)(params, stats, (), jax.random.key(0))
    sto = make_evaluate(config, env, 256, deterministic=False)(params, stats, (), jax.random.key(0))
    np.testing.assert_allclose(np.asarray(det["episode_return"]), double_peak(0.3), rtol=1e-6)
    returns = np.asarray(sto["episode_return"])
    # N(0.3, 1) actions: the mean reward over 256 draws is E[r(a)] (about 0.64 by quadrature), not r(0.3).
    grid = np.linspace(-8, 8, 20001)
    expected = np.sum(double_peak(grid) * np.exp(-0.5 * (grid - 0.3) ** 2)) / np.sum(np.exp(-0.5 * (grid - 0.3) ** 2))
    assert abs(returns.mean() - expected) < 4 * returns.std() / np.sqrt(256)
    assert returns.std() > 0.1


def test_episode_limit_is_the_configs_then_the_envs():
    assert episode_limit(_config("double-peak"), envs.make("double-peak")) == 1
    assert episode_limit(_config("double-peak", max_episode_steps=7), envs.make("double-peak")) == 7


# ---- the loop: it stops when every episode has ended, and reports what a scan over the limit would ----


@dataclasses.dataclass(frozen=True)
class Walk:
    """A multi-step JAX env of the test's own: x moves by the action plus N(0, 0.3^2) noise drawn from the
    env's key and the episode ends (terminated) once |x| > 1; the reward is 1 - x^2 per step."""

    observation_size: int = 1
    action_space: Any = Box(low=(-0.3,), high=(0.3,))
    max_episode_steps: int = 200

    def reset(self, key, task=None):
        key, start = jax.random.split(key)
        return initial_state(jax.random.uniform(start, (1,), minval=-0.5, maxval=0.5), key, ())

    def step(self, state, action):
        key, noise = jax.random.split(state.key)
        x = state.obs + action + 0.3 * jax.random.normal(noise, (1,))
        return state.replace(
            obs=x, reward=(1.0 - x[0] ** 2).astype(jnp.float32), terminated=jnp.abs(x[0]) > 1.0, final_obs=x, key=key
        )


@pytest.mark.parametrize("deterministic", [True, False])
def test_the_evaluation_stops_when_every_episode_has_ended_and_reports_what_the_whole_limit_would(deterministic):
    from ppo_jax.core.networks import make_networks
    from ppo_jax.core.normalization import init_stats

    env = Walk()
    config = PPOConfig(policy="gaussian", network="mlp", hidden_sizes=(8,))
    policy = make_networks(config, make_family(config, env.action_space)).policy
    params = policy.init(jax.random.key(3), jnp.zeros((1,)))
    stats = init_stats((1,))
    new = jax.jit(make_evaluate(config, env, 64, deterministic))(params, stats, (), jax.random.key(5))
    old = jax.jit(scan_over_the_limit(config, env, 64, deterministic, 200))(params, stats, (), jax.random.key(5))
    lengths = np.asarray(old["episode_length"])
    assert lengths.min() < 10 < 20 < lengths.max() < 200  # episodes end at many times, all before the limit
    np.testing.assert_array_equal(np.asarray(new["episode_length"]), lengths)
    np.testing.assert_allclose(np.asarray(new["episode_return"]), np.asarray(old["episode_return"]), rtol=1e-6)
    assert int(new["steps"]) == lengths.max()  # the loop stopped with the last episode

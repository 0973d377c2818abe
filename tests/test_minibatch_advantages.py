"""`MinibatchAdvantages` (recompute_advantages) with Brax's estimator: L + 1 value-net rows per unroll.

The next values come from the unroll's own values and one bootstrap value
(`next_values_of_unroll`); these tests hold them to V(next_obs) at every step, the computation it
replaces, on unrolls with terminations and truncations (float32, to 1e-6).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core import distributions as D
from ppo_jax.core.advantage_modes import MinibatchAdvantages, split_into_unrolls
from ppo_jax.core.advantages import estimate
from ppo_jax.core.config import PRESETS, PPOConfig
from ppo_jax.core.environment import Box, Env, initial_state
from ppo_jax.core.networks import make_networks
from ppo_jax.core.rollout import Transition

T, N, L, D_OBS = 12, 6, 4, 5
TOLERANCE = dict(rtol=1e-6, atol=1e-6)


def _config(estimator):
    return PPOConfig(
        batch_size=T * N,
        num_envs=N,
        minibatches=2,
        unroll_length=L,
        recompute_advantages=True,
        advantage_estimator=estimator,
        gamma=0.97,
        hidden_sizes=(16,),
        value_hidden_sizes=(32, 32),
    )


def _rollout(seed):
    """A rollout as the trainer stores it: next_obs[t] is obs[t + 1] except where step t ended an
    episode (there the final observation, and obs[t + 1] the next episode's first)."""
    rng = np.random.default_rng(seed)
    terminated = rng.random((T, N)) < 0.15
    truncated = (rng.random((T, N)) < 0.15) & ~terminated
    obs = np.zeros((T + 1, N, D_OBS), np.float32)
    obs[0] = rng.normal(size=(N, D_OBS))
    next_obs = np.zeros((T, N, D_OBS), np.float32)
    for t in range(T):
        next_obs[t] = obs[t] + rng.normal(scale=0.3, size=(N, D_OBS))
        done = terminated[t] | truncated[t]
        obs[t + 1] = np.where(done[:, None], rng.normal(size=(N, D_OBS)), next_obs[t])
    zeros = jnp.zeros((T, N))
    tr = Transition(
        obs=jnp.asarray(obs[:T]),
        raw_obs=jnp.asarray(obs[:T]),
        sample=jnp.zeros((T, N, 1)),
        log_prob=zeros,
        dist_params={"loc": jnp.zeros((T, N, 1))},
        reward=jnp.asarray(rng.normal(size=(T, N)), jnp.float32),
        raw_reward=zeros,
        terminated=jnp.asarray(terminated),
        truncated=jnp.asarray(truncated),
        next_obs=jnp.asarray(next_obs),
        done=jnp.asarray(terminated | truncated),
        completed_return=zeros,
    )
    return tr


def _value_net(config, seed):
    family = D.make_family(config, Box((-1.0,), (1.0,)))
    networks = make_networks(config, family)
    return networks.value, networks.init(jax.random.PRNGKey(seed), D_OBS)["value"]


def _with_v_of_every_next_obs(config, value, params, tr):
    """The replaced computation: V(next_obs) at every step of every unroll."""
    unrolls = {
        name: split_into_unrolls(getattr(tr, name), L)
        for name in ("obs", "next_obs", "reward", "terminated", "truncated")
    }
    values = value.apply(params, unrolls["obs"])
    next_values = value.apply(params, unrolls["next_obs"])
    time_major = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
    names = ("reward", "terminated", "truncated")
    r, term, trunc = (time_major(unrolls[n]) for n in names)
    adv, ret = estimate(
        config.advantage_estimator,
        r,
        time_major(values),
        time_major(next_values),
        term,
        trunc,
        config.gamma,
        config.gae_lambda,
    )
    return time_major(adv), time_major(ret)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_brax_estimator_from_l_plus_1_values_equals_v_of_every_next_observation(seed):
    config = _config("brax")
    value, params = _value_net(config, seed)
    tr = _rollout(seed)
    assert np.any(np.asarray(tr.terminated)) and np.any(np.asarray(tr.truncated))
    mode = MinibatchAdvantages(config, value)
    batch, _ = mode.batch(params, tr)
    # One next observation per unroll (its last step's), not one per step.
    assert "next_obs" not in batch and batch["bootstrap_obs"].shape == (T // L * N, D_OBS)
    np.testing.assert_array_equal(
        np.asarray(batch["bootstrap_obs"]), np.asarray(split_into_unrolls(tr.next_obs, L)[:, -1])
    )
    advantages, returns, _ = mode.targets(params, value.apply(params, batch["obs"]), batch)
    expected_advantages, expected_returns = _with_v_of_every_next_obs(config, value, params, tr)
    np.testing.assert_allclose(np.asarray(advantages), np.asarray(expected_advantages), **TOLERANCE)
    np.testing.assert_allclose(np.asarray(returns), np.asarray(expected_returns), **TOLERANCE)


def test_the_unrolls_episode_ends_are_where_the_shortcut_would_differ():
    """The test data can catch a wrong shortcut: shifted values stand in for V(next_obs) only
    where no episode ended (GAE, which reads them at truncations, would change), and a shift by
    the wrong row changes Brax's estimator too. GAE keeps V(next_obs) at every step."""
    from ppo_jax.core.advantage_modes import next_values_of_unroll

    tr = _rollout(0)
    for estimator in ("gae", "brax"):
        config = _config(estimator)
        value, params = _value_net(config, 0)
        unrolls = {
            n: split_into_unrolls(getattr(tr, n), L) for n in ("obs", "next_obs", "reward", "terminated", "truncated")
        }
        values = value.apply(params, unrolls["obs"])
        bootstrap = value.apply(params, unrolls["next_obs"][:, -1])
        shifted = next_values_of_unroll(values, bootstrap)
        wrong = jnp.concatenate([values[:, :1], values[:, :-1]], axis=1)  # V(obs_{t-1}): off by one
        tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        rest = (tm(unrolls["terminated"]), tm(unrolls["truncated"]), config.gamma, config.gae_lambda)
        run = lambda nv: np.asarray(estimate(estimator, tm(unrolls["reward"]), tm(values), tm(nv), *rest)[0])  # noqa: E731
        reference = np.asarray(tm(_with_v_of_every_next_obs(config, value, params, tr)[0]))
        assert np.abs(run(wrong) - reference).max() > 1e-3
        if estimator == "gae":
            assert np.abs(run(shifted) - reference).max() > 1e-3
            batch, _ = MinibatchAdvantages(config, value).batch(params, tr)
            assert batch["next_obs"].shape == (T // L * N, L, D_OBS) and "bootstrap_obs" not in batch
        else:
            np.testing.assert_allclose(run(shifted), reference, **TOLERANCE)


@dataclasses.dataclass(frozen=True)
class Wander(Env):
    """x moves by the action plus noise; |x_0| > 1.5 terminates; reset draws x ~ N(0, 0.5^2)."""

    observation_size = 2
    action_space = Box((-1.0, -1.0), (1.0, 1.0))

    def reset(self, key, task=None):
        key, x_key = jax.random.split(key)
        x = 0.5 * jax.random.normal(x_key, (2,))
        return initial_state(x, key, (), x)

    def step(self, state, action):
        key, noise_key = jax.random.split(state.key)
        x = state.inner + 0.3 * action + 0.3 * jax.random.normal(noise_key, (2,))
        return state.replace(
            obs=x,
            reward=1.0 - jnp.sum(x**2),
            terminated=jnp.abs(x[0]) > 1.5,
            truncated=jnp.zeros((), bool),
            final_obs=x,
            inner=x,
            key=key,
        )


@pytest.mark.slow
def test_the_brax_preset_trains_as_with_v_of_every_next_observation(monkeypatch):
    """Two iterations of the Brax preset (episodes cut at 7 steps, terminations of their own):
    the parameters after training with L + 1 value rows per unroll are those with 2L."""
    import ppo_jax

    config = PPOConfig(**PRESETS["brax"]).replace(
        iterations=2, batch_size=16 * 10, num_envs=16, minibatches=4, max_episode_steps=7, eval_envs=0
    )
    key = jax.random.PRNGKey(0)
    params, episodes = {}, {}
    for shortcut in (True, False):
        monkeypatch.setattr(MinibatchAdvantages, "bootstraps_once_per_unroll", property(lambda self: shortcut))
        trainer = ppo_jax.make_trainer(config, Wander())
        state, metrics = jax.jit(trainer.train)(key)
        params[shortcut] = jax.tree_util.tree_leaves(state.params)
        episodes[shortcut] = np.asarray(metrics["episodes"])
    assert episodes[True].min() > 0
    for new, old in zip(params[True], params[False]):
        np.testing.assert_allclose(np.asarray(new), np.asarray(old), rtol=1e-5, atol=1e-6)

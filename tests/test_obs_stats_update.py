"""When an iteration's observations enter the running statistics (`obs_stats_update`).

"after-sgd": the update trains on the observations as the rollout normalised them (with the
statistics of the iteration's start) and the statistics take them afterwards. "before-sgd"
(Brax's `training_step`: `running_statistics.update` before its SGD epochs, whose loss normalises
the raw observations): the update trains on the rollout's observations, and the next observations
it bootstraps from, normalised with the statistics that already include this rollout, while the
log-probs it divides by stay the rollout's. A small env of the test's own, whose observations sit
far from 0 with a spread unlike 1 (so the two normalisations differ) and whose episodes are cut
at 3 steps (so next observations are bootstrapped from).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.environment import Box, Env, initial_state
from ppo_jax.core.normalization import normalize_obs, update_stats
from ppo_jax.core.train import make_trainer


@dataclasses.dataclass(frozen=True)
class Offset(Env):
    """obs = 4 + 1.5 x, x ~ N(0, 1)^2 at reset; a step adds a tenth of the action to x; reward -|x|^2.
    (Its observations stay inside the normaliser's clip of 10 before any update.)"""

    observation_size = 2
    action_space = Box((-1.0,), (1.0,))
    max_episode_steps = 3

    def reset(self, key, task=None):
        key, x_key = jax.random.split(key)
        x = jax.random.normal(x_key, (2,))
        return initial_state(4.0 + 1.5 * x, key, (), {"x": x})

    def step(self, state, action):
        x = state.inner["x"] + 0.1 * action[0]
        obs = 4.0 + 1.5 * x
        return state.replace(
            obs=obs,
            reward=-jnp.sum(x**2),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            final_obs=obs,
            inner={"x": x},
        )


BASE = PPOConfig(
    network="mlp",
    hidden_sizes=(8,),
    iterations=2,
    batch_size=48,
    num_envs=8,
    minibatches=2,
    epochs=2,
    lr=1e-2,
    normalize_observations=True,
)
# GAE once over the rollout (next_obs in the batch), and Brax's per-minibatch estimator over unrolls
# of 2 (one bootstrap observation per unroll, some of them not truncated).
ADVANTAGES = {
    "gae": {},
    "brax": dict(unroll_length=2, recompute_advantages=True, advantage_estimator="brax"),
}


def _first_iteration(config):
    trainer = make_trainer(config, Offset())
    state = jax.jit(trainer.init)(jax.random.key(3))
    after, _ = jax.jit(lambda s: trainer.run(s, 1))(state)
    return trainer, state, after


def _rollout(trainer, state):
    """The first iteration's rollout, with its next observations normalised (by the starting statistics)."""
    _, unroll_key, _ = jax.random.split(state.key, 3)
    # next_obs normalised, with the starting statistics
    after_sgd = dataclasses.replace(trainer, config=trainer.config.replace(obs_stats_update="after-sgd"))
    _, _, tr = after_sgd.rollout(state, unroll_key)
    return tr


def _reference(trainer, state):
    """The first iteration's parameters, composed from the trainer's own pieces in Brax's order:
    unroll, merge the statistics, normalise the rollout again with them, update."""
    config = trainer.config
    _, _, update_key = jax.random.split(state.key, 3)
    tr = _rollout(trainer, state)
    # Before any update the statistics are the identity (and no observation reaches the clip), so
    # the rollout's next_obs are the raw ones.
    assert float(state.obs_stats.count) == 0
    np.testing.assert_array_equal(np.asarray(tr.obs), np.asarray(tr.raw_obs))
    assert float(np.max(np.abs(np.asarray(tr.next_obs)))) < config.obs_clip
    merged = update_stats(state.obs_stats, tr.raw_obs)
    tr = tr._replace(
        obs=normalize_obs(merged, tr.raw_obs, config.obs_clip),
        next_obs=normalize_obs(merged, tr.next_obs, config.obs_clip),
    )
    batch, _ = trainer.advantages.batch(state.params["value"], tr)
    params, _, _ = trainer._update(state.params, state.opt_state, batch, state.hparams, update_key)
    return params, merged


@pytest.mark.parametrize("advantages", sorted(ADVANTAGES))
def test_before_sgd_trains_on_the_rollout_normalised_with_the_merged_statistics(advantages):
    config = BASE.replace(obs_stats_update="before-sgd", **ADVANTAGES[advantages])
    trainer, state, after = _first_iteration(config)
    expected, merged = _reference(trainer, state)
    for got, want in zip(jax.tree_util.tree_leaves(after.params), jax.tree_util.tree_leaves(expected), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(after.obs_stats.mean), np.asarray(merged.mean), rtol=1e-6)  # jit vs eager
    # The other order, from the same start, trains on other inputs: its parameters are not these.
    _, _, other = _first_iteration(config.replace(obs_stats_update="after-sgd"))
    moved = max(
        float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        for a, b in zip(jax.tree_util.tree_leaves(other.params), jax.tree_util.tree_leaves(expected), strict=True)
    )
    assert moved > 1e-3, moved


def test_both_orders_merge_the_rollout_into_the_statistics_alike():
    # The first rollout is the same in both orders (it acts with the starting statistics), so the
    # merged statistics are too: its 48 observations' mean and variance, as NumPy computes them.
    stats = {}
    for order in ("after-sgd", "before-sgd"):
        trainer, state, after = _first_iteration(BASE.replace(obs_stats_update=order))
        stats[order] = after.obs_stats
    raw = np.asarray(_rollout(trainer, state).raw_obs).reshape(-1, 2)
    a, b = stats["after-sgd"], stats["before-sgd"]
    assert float(a.count) == float(b.count) == BASE.batch_size == raw.shape[0]
    np.testing.assert_array_equal(np.asarray(a.mean), np.asarray(b.mean))
    np.testing.assert_array_equal(np.asarray(a.m2), np.asarray(b.m2))
    np.testing.assert_allclose(np.asarray(a.mean), raw.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(a.var), raw.var(0), rtol=1e-4)
    assert np.all(raw.mean(0) > 2.0)  # far from z-scored: the two orders normalise differently


def test_the_brax_preset_updates_the_statistics_before_the_sgd_and_the_paper_preset_after():
    assert envs.get_spec("ant").default_config("brax").obs_stats_update == "before-sgd"
    assert envs.get_spec("hopper").default_config("paper").obs_stats_update == "after-sgd"
    assert PPOConfig().obs_stats_update == "after-sgd"

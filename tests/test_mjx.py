"""A tiny MJX scene trained on the CPU: the plumbing of envs.mjx through the trainer (two seeds vmapped).

Slow on a CPU (XLA compiles MJX's physics: about a minute), so one init and one training program serve every check.
"""

import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

import jax  # noqa: E402

import envs  # noqa: E402
import ppo_jax  # noqa: E402
from ppo_jax.runner import compiler_options  # noqa: E402

ITERATIONS = 3


@pytest.fixture(scope="module")
def run():
    env = envs.make("inverted-pendulum", episode_length=8)
    config = envs.get_spec("inverted-pendulum").default_config().replace(
        policy="beta", iterations=ITERATIONS, batch_size=32, num_envs=4, minibatches=2, epochs=2)
    trainer = ppo_jax.make_trainer(config, env)
    keys = ppo_jax.seed_keys([0, 1])
    # Jitted with the runner's CPU options: an un-jitted vmap(init) alone took ~45 s op by op.
    options = compiler_options()
    initial = jax.jit(jax.vmap(trainer.init)).lower(keys).compile(options)(keys)
    train_chunk = jax.jit(jax.vmap(lambda s: trainer.run(s, ITERATIONS))).lower(initial).compile(options)
    state, metrics = train_chunk(initial)
    return initial, config, state, jax.device_get(metrics)


def test_action_space_comes_from_the_model_control_range():
    assert envs.make("inverted-pendulum").action_space.low == (-3.0,)
    assert envs.make("humanoid").action_space.high == (0.4,) * 17


def test_metrics_have_seed_and_iteration_axes_and_are_finite(run):
    _, _, _, metrics = run
    for name, value in metrics.items():
        assert value.shape[:2] == (2, ITERATIONS), name
        assert np.all(np.isfinite(value)), name


def test_training_changes_the_policy_and_episodes_end(run):
    initial, config, state, metrics = run
    moved = jax.tree_util.tree_map(lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b)))),
                                   initial.params, state.params)
    assert all(v > 0 for v in jax.tree_util.tree_leaves(moved))  # every layer, policy and value, learned
    assert np.max(np.abs(metrics["kl_old_new"])) > 1e-6
    assert np.all(metrics["value_loss"] > 0)
    # 8 steps per episode at most (the limit), 8 steps per env per iteration: every env ends one.
    assert np.all(metrics["episodes"] >= config.num_envs)
    assert np.all(metrics["episode_return"] <= 8.0 + 1e-6)  # inverted pendulum pays 1 per step
    assert not np.allclose(metrics["episode_return"][0], metrics["episode_return"][1])


def test_observation_statistics_are_updated(run):
    _, config, state, _ = run
    assert np.allclose(np.asarray(state.obs_stats.count), ITERATIONS * config.batch_size)
    assert np.all(np.asarray(state.obs_stats.m2) > 0)  # every observation dimension varied


@pytest.mark.parametrize("name", ["ant", "humanoid"])
def test_a_step_keeps_the_state_signature_though_brax_writes_floats_into_its_metrics(name):
    # brax's Ant and Humanoid `state.metrics.update(...)` Python floats into the state they are
    # given; traced abstractly (no compile) the step must still give back reset's types exactly.
    import jax.numpy as jnp

    env = envs.make(name)
    state = jax.eval_shape(env.reset, jax.random.key(0))
    after = jax.eval_shape(env.step, state, jnp.zeros(len(env.action_space.low)))
    assert jax.tree_util.tree_structure(after) == jax.tree_util.tree_structure(state)
    same = jax.tree_util.tree_map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype), after, state)
    assert all(jax.tree_util.tree_leaves(same))

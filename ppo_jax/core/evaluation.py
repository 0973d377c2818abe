"""Evaluation: one whole episode per env of a policy on environments of its own, apart from training.

`make_evaluate(config, env, num_envs)` gives a pure, jit-able

    evaluate(policy_params, obs_stats, task, key, policy=None)
        -> {"episode_return": [num_envs], "episode_length": [num_envs], "steps": the loop's steps}

For a packed program of several families (`policies`, ppo_jax.core.packing), `policy_params` are the
union of theirs and `policy` is the run's code (`Hyperparams.policy`): each run acts as its family.

Each eval env starts from a fresh reset (with the run's `task`, so a bandit is evaluated on the
arms it was trained on) and runs until its episode ends (terminated, or truncated at the episode
limit); rewards after the end are masked out, as Brax's evaluator does. Actions are the family's
deterministic ones by default (Gaussian mean, Beta mean, the most probable bin or arm) mapped to
the environment's action space by `ppo_jax.core.acting.act`, the rollout's own pipeline;
`deterministic=False` samples instead. Training state is not touched: evaluation has its own keys
and its own env states.

What it costs is the episodes' own steps, not the episode limit's: the loop stops once every
episode has ended, and an env whose episode has ended waits at its start state for the others.
Stepping it on from its terminal state (a fallen pole against its joint limit, a humanoid on the
floor) would be wasted work that is not cheap: under `vmap`, MJX's constraint solver iterates until
the slowest env of the batch converges, so one terminal state can drive every env's step to the
solver's caps. Step t's key is the t-th of `steps` keys split from the evaluation's key whatever
the loop's length, so the results are those of a scan over the whole episode limit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from ppo_jax.core import distributions as D
from ppo_jax.core.acting import act
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.environment import AutoReset, run_task
from ppo_jax.core.networks import make_networks
from ppo_jax.core.normalization import RunningStats

Evaluate = Callable[..., dict[str, jax.Array]]


def episode_limit(config: PPOConfig, env: Any) -> int:
    """Steps an evaluation runs at most: the episode limit (the config's, else the env's); bandits' one step."""
    limit = config.max_episode_steps or getattr(env, "max_episode_steps", None)
    return int(limit) if limit else 1


def make_evaluate(
    config: PPOConfig,
    env: Any,
    num_envs: int,
    deterministic: bool = True,
    max_steps: int | None = None,
    policies: Sequence[str] | None = None,
) -> Evaluate:
    families = D.make_families(config, env.action_space, policies)
    policy_apply = make_networks(config, families).policy.apply
    inner = env.env if isinstance(env, AutoReset) else env
    steps = max_steps or episode_limit(config, env)

    def evaluate(
        policy_params: Any, obs_stats: RunningStats, task: Any, key: jax.Array, policy: jax.Array | None = None
    ) -> dict[str, jax.Array]:
        family = D.chosen(families, policy)
        reset_key, act_key = jax.random.split(key)
        starts = jax.vmap(lambda k: inner.reset(k, task))(jax.random.split(reset_key, num_envs))
        step_keys = jax.random.split(act_key, steps)

        def running(carry) -> jax.Array:
            t, _, _, _, alive = carry
            return jnp.logical_and(t < steps, jnp.any(alive))

        def step(carry):
            t, state, total, length, alive = carry
            action = act(config, family, policy_apply, policy_params, obs_stats, state.obs, step_keys[t], deterministic)
            after = jax.vmap(inner.step)(state, action)
            total = total + jnp.where(alive, after.reward, 0.0)
            length = length + alive.astype(jnp.int32)
            alive = alive & ~after.terminated & ~after.truncated
            return (
                t + 1,
                jax.tree_util.tree_map(lambda s, a: _where_env(alive, a, s), starts, after),
                total,
                length,
                alive,
            )

        carry = (
            jnp.zeros((), jnp.int32),
            starts,
            jnp.zeros(num_envs, jnp.float32),
            jnp.zeros(num_envs, jnp.int32),
            jnp.ones(num_envs, bool),
        )
        steps_run, _, total, length, _ = jax.lax.while_loop(running, step, carry)
        return {"episode_return": total, "episode_length": length, "steps": steps_run}

    return evaluate


def _where_env(alive: jax.Array, new: jax.Array, start: jax.Array) -> jax.Array:
    """`new` for the envs still alive, `start` for the others ([num_envs, ...] arrays)."""
    return jnp.where(alive.reshape(alive.shape + (1,) * (new.ndim - 1)), new, start)


def evaluate_train_state(evaluate: Evaluate, state: Any, key: jax.Array) -> dict[str, jax.Array]:
    """`evaluate` on one seed's TrainState: its current policy (of its family), observation
    statistics and run's task."""
    return evaluate(state.params["policy"], state.obs_stats, run_task(state.env_state), key, state.hparams.policy)

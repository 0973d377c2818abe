"""One unroll of a seed's parallel environments under `lax.scan`, time-major ([T, N, ...]).

The policy acts through `ppo_jax.core.acting.decide`, as evaluation and saved policies do; each
step keeps the normalised observation, dist params and sample it returns, with the sample's
log-prob. The observations are normalised with the statistics in force at the start of the
iteration; those same normalised observations are what the update trains on, so the stored
log-probabilities and the recomputed ones agree exactly at the first minibatch step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from envs.base import State
from ppo_jax.core import distributions as D
from ppo_jax.core.acting import decide, normalized
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.normalization import ReturnScaler, RunningStats, scale_by_return_std
from ppo_jax.core.scan import scan


class Transition(NamedTuple):
    obs: jax.Array  # normalised observation acted on
    raw_obs: jax.Array  # the same, before normalisation (for the running statistics)
    sample: jax.Array  # what the family's log_prob takes (action, or index)
    log_prob: jax.Array  # log pi_old(sample | obs)
    dist_params: Any  # pi_old's parameters at obs (for the closed-form KLs)
    reward: jax.Array  # reward used for learning (after any scaling)
    raw_reward: jax.Array  # reward as the environment gave it
    terminated: jax.Array
    truncated: jax.Array
    next_obs: jax.Array  # normalised observation the step reached (before auto-reset)
    done: jax.Array
    completed_return: jax.Array  # return of the episode that ended at this step (0 if none)


def unroll(
    config: PPOConfig,
    env: Any,
    family: D.Family,
    policy_apply: Callable,
    policy_params: Any,
    env_state: State,
    obs_stats: RunningStats,
    scaler: ReturnScaler,
    key: jax.Array,
) -> tuple[State, ReturnScaler, Transition]:
    """Runs `config.steps_per_env` steps of the vmapped envs; returns the new env state and the
    batch of transitions [T, N, ...]."""

    def step(carry, step_key):
        env_state, scaler = carry
        acted = decide(
            config, family, policy_apply, policy_params, obs_stats, env_state.obs, step_key, deterministic=False
        )
        log_prob = family.log_prob(acted.dist_params, acted.sample)
        next_state = jax.vmap(env.step)(env_state, acted.action)
        raw_reward = next_state.reward
        if config.reward_scaling == "return-std":
            scaler, reward = scale_by_return_std(scaler, raw_reward, next_state.done, config.gamma, config.reward_clip)
        elif config.reward_scaling == "constant":
            reward = raw_reward * config.reward_scale
        else:
            reward = raw_reward
        transition = Transition(
            obs=acted.obs,
            raw_obs=env_state.obs,
            sample=acted.sample,
            log_prob=log_prob,
            dist_params=acted.dist_params,
            reward=reward,
            raw_reward=raw_reward,
            terminated=next_state.terminated,
            truncated=next_state.truncated,
            next_obs=normalized(config, obs_stats, next_state.final_obs),
            done=next_state.done,
            completed_return=next_state.completed_return,
        )
        return (next_state, scaler), transition

    keys = jax.random.split(key, config.steps_per_env)
    (env_state, scaler), batch = scan(step, (env_state, scaler), keys)
    return env_state, scaler, batch

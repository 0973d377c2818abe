"""One unroll of a seed's parallel environments under `lax.scan`, time-major ([T, N, ...]).

The policy acts through `ppo_jax.core.acting.decide`, as evaluation and saved policies do; each
step keeps the normalised observation, dist params and sample it returns, with the sample's
log-prob. The observations are normalised with the statistics in force at the start of the
iteration. Under `obs_stats_update="after-sgd"` those same normalised observations are what the
update trains on, so the stored log-probabilities and the recomputed ones agree exactly at the
first minibatch step; under "before-sgd" (Brax's) `next_obs` stays raw and the iteration
normalises both with the statistics updated by this rollout (ppo_jax.core.train).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ppo_jax.core import distributions as D
from ppo_jax.core.acting import decide, normalized
from ppo_jax.core.config import PPOConfig, is_choice
from ppo_jax.core.environment import State
from ppo_jax.core.hyperparams import Hyperparams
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
    next_obs: jax.Array  # observation the step reached (before auto-reset): normalised, raw under "before-sgd"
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
    hp: Hyperparams,
    reward_scalings: tuple[str, ...],
) -> tuple[State, ReturnScaler, Transition]:
    """Runs `config.steps_per_env` steps of the vmapped envs; returns the new env state and the
    batch of transitions [T, N, ...]. Rewards are scaled by the scheme of `reward_scalings` (the
    program's: one, fixed at trace time, or several, selected by `hp.reward_scaling`)."""

    def step(carry, step_key):
        env_state, scaler = carry
        acted = decide(
            config, family, policy_apply, policy_params, obs_stats, env_state.obs, step_key, deterministic=False
        )
        log_prob = family.log_prob(acted.dist_params, acted.sample)
        next_state = jax.vmap(env.step)(env_state, acted.action)
        raw_reward = next_state.reward
        scaler, reward = scaled_reward(config, reward_scalings, hp, scaler, raw_reward, next_state.done)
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
            next_obs=(
                next_state.final_obs
                if config.trains_on_merged_stats
                else normalized(config, obs_stats, next_state.final_obs)
            ),
            done=next_state.done,
            completed_return=next_state.completed_return,
        )
        return (next_state, scaler), transition

    # This unroll's fresh starts ("pool" reset mode: ppo_jax.core.environment.AutoReset); a no-op otherwise.
    env_state = jax.vmap(env.refresh_start)(env_state)
    keys = jax.random.split(key, config.steps_per_env)
    (env_state, scaler), batch = scan(step, (env_state, scaler), keys)
    return env_state, scaler, batch


def scaled_reward(
    config: PPOConfig,
    reward_scalings: tuple[str, ...],
    hp: Hyperparams,
    scaler: ReturnScaler,
    raw_reward: jax.Array,
    done: jax.Array,
) -> tuple[ReturnScaler, jax.Array]:
    """The reward to learn from under each scheme of `reward_scalings`, and the return scaler after it."""
    outcomes = {}
    for scheme in reward_scalings:
        if scheme == "return-std":
            outcomes[scheme] = scale_by_return_std(scaler, raw_reward, done, config.gamma, config.reward_clip)
        elif scheme == "constant":
            outcomes[scheme] = (scaler, raw_reward * hp.reward_scale)
        else:
            outcomes[scheme] = (scaler, raw_reward)
    if len(outcomes) == 1:
        return next(iter(outcomes.values()))
    # The scaler state is selected too, so that a run not scaling by the return's std keeps the
    # untouched scaler it would have alone.
    chosen = [is_choice(hp.reward_scaling, "reward_scaling", s) for s in reward_scalings]
    return jax.tree_util.tree_map(
        lambda *options: jnp.select(chosen[:-1], options[:-1], options[-1]), *outcomes.values()
    )

"""Acting: from an environment observation to the policy's distribution, its sample and the env action.

One pipeline serves training's rollout, evaluation and a saved `Policy`, so that all three act
exactly alike (bit for bit, given the same parameters, statistics and key):

    obs -> normalized(config, obs_stats, obs)           z-scored and clipped (config.normalize_observations)
        -> policy_apply(policy_params, obs)             the family's parameters ("dist params")
        -> choose(family, dist_params, key, deterministic)   a sample, or the family's deterministic one
        -> family.env_action(sample)                    the action in the environment's action space

`decide(...)` runs the whole pipeline and returns every intermediate (`Decision`: the normalised
observation, the dist params, the sample, the env action), so the rollout stores what it needs
from one pass; `act(...)` is its env action alone and `policy_distribution(...)` its dist params.
Under `jax.jit` the parts a caller does not use are not computed. All functions are pure;
`config` and `family` are static, `policy_apply` is a flax `Module.apply` (or any function of
(params, obs) to the family's parameter dict), and every array may carry leading batch axes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from ppo_jax.core import distributions as D
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.normalization import RunningStats, normalize_obs

PolicyApply = Callable[[Any, jax.Array], D.Params]


class Decision(NamedTuple):
    obs: jax.Array  # the observation the policy saw (normalised when the config says so)
    dist_params: D.Params  # the family's parameters at obs
    sample: jax.Array  # what the family's log_prob takes (a sample, or the deterministic one)
    action: jax.Array  # family.env_action(sample): what the environment steps with


def normalized(config: PPOConfig, obs_stats: RunningStats, obs: jax.Array) -> jax.Array:
    """The observation as the policy sees it: z-scored with `obs_stats` and clipped to
    +-config.obs_clip (unless None) when config.normalize_observations, else unchanged."""
    return normalize_obs(obs_stats, obs, config.obs_clip) if config.normalize_observations else obs


def policy_distribution(
    config: PPOConfig, policy_apply: PolicyApply, policy_params: Any, obs_stats: RunningStats, obs: jax.Array
) -> D.Params:
    """The family's parameters (e.g. logits, or loc and log_scale) at the raw observation `obs`."""
    return policy_apply(policy_params, normalized(config, obs_stats, obs))


def choose(family: D.Family, dist_params: D.Params, key: jax.Array | None, deterministic: bool) -> jax.Array:
    """The family's deterministic sample (Gaussian/Beta mean, most probable bin or arm) if
    `deterministic`, else one drawn with `key` (ValueError when it is None)."""
    if deterministic:
        return family.deterministic(dist_params)
    if key is None:
        raise ValueError("a stochastic action needs a PRNG key: act(obs, key, deterministic=False)")
    return D.sample(family, dist_params, key)


def decide(
    config: PPOConfig,
    family: D.Family,
    policy_apply: PolicyApply,
    policy_params: Any,
    obs_stats: RunningStats,
    obs: jax.Array,
    key: jax.Array | None,
    deterministic: bool,
) -> Decision:
    """The whole pipeline at the raw observation `obs`, every intermediate kept (see the module docstring)."""
    seen = normalized(config, obs_stats, obs)
    dist_params = policy_apply(policy_params, seen)
    sample = choose(family, dist_params, key, deterministic)
    return Decision(seen, dist_params, sample, family.env_action(sample))


def act(
    config: PPOConfig,
    family: D.Family,
    policy_apply: PolicyApply,
    policy_params: Any,
    obs_stats: RunningStats,
    obs: jax.Array,
    key: jax.Array | None = None,
    deterministic: bool = True,
) -> jax.Array:
    """The env action at the raw observation `obs`: deterministic by default; `key` is needed only to sample."""
    return decide(config, family, policy_apply, policy_params, obs_stats, obs, key, deterministic).action

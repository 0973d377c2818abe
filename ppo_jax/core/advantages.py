"""Advantage estimates: GAE with termination and truncation kept apart, the batch-mean baseline, normalisation.

Arrays are time-major, [T, N]. `next_values[t]` is V of the observation step t reached (its
`final_obs`, before any auto-reset), so a truncated step bootstraps from where it really ended
while a terminated one does not bootstrap at all; either way the recursion stops at an episode end.
With `segment=L` the recursion also restarts every L steps, bootstrapping from the value there:
Brax's PPO computes GAE over each unroll of `unroll_length` steps, and `--preset brax` matches it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ppo_jax.core.scan import scan

SHORT_RECURSION = 16  # steps up to which `gae` unrolls its recursion


def gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float,
    gae_lambda: float,
    segment: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Returns (advantages, value targets), each [T, N]."""
    not_terminal = 1.0 - terminated.astype(rewards.dtype)
    stops = jnp.logical_or(terminated, truncated)
    if segment is not None:
        segment_ends = (jnp.arange(rewards.shape[0]) + 1) % segment == 0
        stops = jnp.logical_or(stops, segment_ends.reshape((-1,) + (1,) * (rewards.ndim - 1)))
    continues = 1.0 - stops.astype(rewards.dtype)
    deltas = rewards + gamma * not_terminal * next_values - values

    def backward(carry, x):
        delta, cont = x
        advantage = delta + gamma * gae_lambda * cont * carry
        return advantage, advantage

    # A short recursion (the per-minibatch GAE over unrolls of 5) runs unrolled: as a loop, each of
    # its few steps would be separate small kernels, 128 minibatches x L times per iteration.
    _, advantages = scan(
        backward,
        jnp.zeros_like(deltas[0]),
        (deltas, continues),
        reverse=True,
        unroll=rewards.shape[0] <= SHORT_RECURSION,
    )
    return advantages, advantages + values


def batch_mean_advantages(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array, gamma: float) -> jax.Array:
    """Discounted reward-to-go within the rollout minus its batch mean: the paper's bandit baseline
    (for one-step episodes this is reward minus the batch's mean reward)."""
    zeros = jnp.zeros_like(rewards)
    returns, _ = gae(rewards, zeros, zeros, terminated, truncated, gamma, 1.0)
    return returns - jnp.mean(returns)


def normalize(advantages: jax.Array, eps: float = 1e-8) -> jax.Array:
    return (advantages - jnp.mean(advantages)) / (jnp.std(advantages) + eps)

"""Advantage estimates and value targets (`estimate`: GAE, or Brax's), the batch-mean baseline, normalisation.

Arrays are time-major, [T, N]. `next_values[t]` is V of the observation step t reached (its
`final_obs`, before any auto-reset). Two estimators (`config.advantage_estimator`), each returning
(advantages, value targets):

- "gae" (`gae`): GAE with termination and truncation kept apart: a truncated step bootstraps from
  where it really ended, a terminated one does not bootstrap at all; either way the recursion
  stops at an episode end. The value target is advantage + V.
- "brax" (`brax_gae`): what Brax's PPO loss computes (brax.training.agents.ppo.losses.compute_gae).
  A truncated step is dropped: its delta, its advantage and its target's correction are 0 (its
  target is V itself), so the step before it bootstraps from V of the truncated step's state. The
  targets are the lambda-returns vs_t, and the policy's advantage is the one-step
  r_t + gamma (1 - terminal_t) vs_{t+1} - V(s_t), with V(next obs) in place of vs_{t+1} at the
  last step (Brax's bootstrap value): its tail is discounted by gamma, GAE's by gamma * lambda.

With `segment=L` either recursion also restarts every L steps, bootstrapping from the value there:
Brax's PPO estimates over each unroll of `unroll_length` steps, and `--preset brax` matches it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ppo_jax.core.scan import scan

SHORT_RECURSION = 16  # steps up to which `gae` and `brax_gae` unroll their recursions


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
    advantages = _backward_sum(deltas, continues, gamma * gae_lambda)
    return advantages, advantages + values


def _backward_sum(deltas: jax.Array, continues: jax.Array, decay: float) -> jax.Array:
    """x_t = delta_t + decay * continues_t * x_{t+1} (x_T = 0), over the leading time axis: the
    lambda-discounted sum of TD errors that both estimators share."""

    def backward(carry, x):
        delta, cont = x
        acc = delta + decay * cont * carry
        return acc, acc

    # A short recursion (the per-minibatch GAE over unrolls of 5) runs unrolled: as a loop, each of
    # its few steps would be separate small kernels, 128 minibatches x L times per iteration.
    _, out = scan(
        backward,
        jnp.zeros_like(deltas[0]),
        (deltas, continues),
        reverse=True,
        unroll=deltas.shape[0] <= SHORT_RECURSION,
    )
    return out


def brax_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float,
    gae_lambda: float,
    segment: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Brax's compute_gae on our arguments: returns (advantages, lambda-return targets vs), each [T, N].

    Brax's `values_t_plus_1` (the next step's V, or the bootstrap value at the end) is
    `next_values` here: the two agree wherever Brax uses it (at an episode end it is multiplied by
    1 - termination or masked by the truncation), and `next_values` also bootstraps each segment."""
    dtype = rewards.dtype
    not_terminal = 1.0 - terminated.astype(dtype)
    kept = 1.0 - truncated.astype(dtype)  # Brax's truncation mask
    # Where vs_{t+1} is not the next row's: the end of the rollout and of every segment.
    ends = jnp.arange(rewards.shape[0]) == rewards.shape[0] - 1
    if segment is not None:
        ends = jnp.logical_or(ends, (jnp.arange(rewards.shape[0]) + 1) % segment == 0)
    ends = ends.reshape((-1,) + (1,) * (rewards.ndim - 1))
    continues = not_terminal * kept * (1.0 - ends.astype(dtype))
    deltas = (rewards + gamma * not_terminal * next_values - values) * kept
    vs = _backward_sum(deltas, continues, gamma * gae_lambda) + values
    vs_next = jnp.where(ends, next_values, jnp.concatenate([vs[1:], vs[-1:]], axis=0))
    advantages = (rewards + gamma * not_terminal * vs_next - values) * kept
    return advantages, vs


ESTIMATORS = {"gae": gae, "brax": brax_gae}  # config.ADVANTAGE_ESTIMATORS, by name


def estimate(
    estimator: str,
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float,
    gae_lambda: float,
    segment: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(advantages, value targets), each [T, N], by the estimator named `estimator` (static):
    "gae" is `gae` itself, "brax" `brax_gae` (see the module docstring)."""
    return ESTIMATORS[estimator](rewards, values, next_values, terminated, truncated, gamma, gae_lambda, segment)


def batch_mean_advantages(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array, gamma: float) -> jax.Array:
    """Discounted reward-to-go within the rollout minus its batch mean: the paper's bandit baseline
    (for one-step episodes this is reward minus the batch's mean reward)."""
    zeros = jnp.zeros_like(rewards)
    returns, _ = gae(rewards, zeros, zeros, terminated, truncated, gamma, 1.0)
    return returns - jnp.mean(returns)


def normalize(advantages: jax.Array, eps: float = 1e-8) -> jax.Array:
    return (advantages - jnp.mean(advantages)) / (jnp.std(advantages) + eps)

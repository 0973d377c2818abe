"""Running observation statistics and reward scaling (constant, or by the running std of the return).

Written by hand rather than taken from `brax.training.acme.running_statistics`: importing that
module pulls in MuJoCo (a slower start-up, and its warnings) for runs that are pure bandits, and
its state is tied to brax's pmap-era API. The merge is the parallel-variance (Chan et al.) update.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class RunningStats(NamedTuple):
    count: jax.Array  # scalar float32 (a float, so that 1e9 samples do not overflow int32)
    mean: jax.Array
    m2: jax.Array  # sum of squared deviations from the mean

    @property
    def var(self) -> jax.Array:
        return self.m2 / jnp.maximum(self.count, 1.0)


def init_stats(shape: tuple[int, ...]) -> RunningStats:
    return RunningStats(jnp.zeros((), jnp.float32), jnp.zeros(shape, jnp.float32), jnp.zeros(shape, jnp.float32))


def update_stats(stats: RunningStats, batch: jax.Array) -> RunningStats:
    """Merges a batch [..., *shape] (all leading axes are samples) into the statistics."""
    shape = stats.mean.shape
    x = batch.reshape((-1,) + shape).astype(jnp.float32)
    n = jnp.asarray(x.shape[0], jnp.float32)
    batch_mean = jnp.mean(x, axis=0)
    batch_m2 = jnp.sum((x - batch_mean) ** 2, axis=0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.m2 + batch_m2 + delta**2 * stats.count * n / total
    return RunningStats(total, mean, m2)


def normalize_obs(stats: RunningStats, obs: jax.Array, clip: float | None, eps: float = 1e-8) -> jax.Array:
    """z-score with the running statistics, clipped to +-clip (None: unclipped); the identity before
    any update."""
    std = jnp.where(stats.count > 0, jnp.sqrt(stats.var + eps), 1.0)
    z = (obs - stats.mean) / std
    return z if clip is None else jnp.clip(z, -clip, clip)


class ReturnScaler(NamedTuple):
    """Per-env running discounted return and the running statistics of its value."""

    returns: jax.Array  # [N]
    stats: RunningStats  # over scalars


def init_return_scaler(num_envs: int) -> ReturnScaler:
    return ReturnScaler(jnp.zeros((num_envs,), jnp.float32), init_stats(()))


def scale_by_return_std(
    scaler: ReturnScaler, reward: jax.Array, done: jax.Array, gamma: float, clip: float, eps: float = 1e-8
) -> tuple[ReturnScaler, jax.Array]:
    """Divides rewards [N] by the running std of the discounted return (as the paper's code, and
    gym's NormalizeReward), clipped to +-clip; the return restarts after an episode end."""
    returns = scaler.returns * gamma + reward
    stats = update_stats(scaler.stats, returns)
    scaled = jnp.clip(reward / jnp.sqrt(stats.var + eps), -clip, clip)
    returns = jnp.where(done, 0.0, returns)
    return ReturnScaler(returns, stats), scaled

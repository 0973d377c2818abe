"""Where the update's advantages and value targets come from (`config.recompute_advantages`), and so what its batch is.

Two modes, one object each, chosen once per trainer by `advantage_mode(config, networks)`:

- `RolloutAdvantages` (recompute_advantages=False): advantages and value targets are computed
  once over the whole rollout (with the rollout's value net, restarting every unroll_length steps
  when it is set; or the batch-mean baseline) and stored in the batch, which is flat: one row per
  sample [T * N, ...].
- `MinibatchAdvantages` (recompute_advantages=True, Brax's PPO): the batch is whole unrolls
  [T / L * N, L, ...] (L = unroll_length), and each minibatch's loss estimates over each of its
  unrolls with the value net of that moment, as Brax's loss does. With Brax's estimator the value
  net runs on L + 1 observations per unroll, as Brax's does (`next_values_of_unroll`).

Both estimate with `ppo_jax.core.advantages.estimate(config.advantage_estimator, ...)`: GAE, or
Brax's estimator.

Each mode has the same two pure functions:

    batch(value_params, transitions) -> (batch, metrics)     the update's batch (leading axis: what
                                                            minibatches are shuffled from) and the
                                                            advantage metrics known at that point
    targets(value_params, values, minibatch) -> (advantages, returns, metrics)
                                                            for the loss, before any normalisation,
                                                            and the advantage metrics known there

`value_params` is None without a value net; `values` is V(minibatch obs) under `value_params`
(None without a value net). The metrics, {advantage_mean, advantage_std} of the un-normalised
advantages and, with config.advantage_histogram, `advantage_hist` (ppo_jax.core.advantage_histogram:
counts of their z-score), come from exactly one of the two (the rollout's, or each minibatch's
own: the trainer averages the means and stds over the minibatches and sums the first epoch's
counts), so the trainer merges both without asking which mode it runs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from ppo_jax.core import advantage_histogram
from ppo_jax.core.advantages import batch_mean_advantages, estimate
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.networks import Networks
from ppo_jax.core.rollout import Transition

Batch = dict[str, Any]
Metrics = dict[str, jax.Array]


def split_into_unrolls(x: jax.Array, length: int) -> jax.Array:
    """[T, N, ...] -> [T/length * N, length, ...]: each row one env's `length` consecutive steps."""
    x = x.reshape((x.shape[0] // length, length) + x.shape[1:])
    x = jnp.swapaxes(x, 1, 2)
    return x.reshape((-1, length) + x.shape[3:])


def next_values_of_unroll(values: jax.Array, bootstrap: jax.Array) -> jax.Array:
    """[B, L] values of the observations each step of an unroll reached, from the unroll's own
    `values` ([B, L], V(obs_t)) and `bootstrap` ([B], V(next_obs_{L-1})): V(obs_{t+1}) for t < L - 1.

    Exact where no episode ended at step t: then next_obs_t is obs_{t+1}, both normalised with the
    statistics of the same iteration (ppo_jax.core.rollout.unroll). Where one ended, next_obs_t is
    the final observation and obs_{t+1} the next episode's first, so this is not V(next_obs_t);
    Brax's estimator never reads it there (x (1 - terminated) at a termination, masked at a
    truncation), GAE does at a truncation."""
    return jnp.concatenate([values[:, 1:], bootstrap[:, None]], axis=1)


def advantage_metrics(advantages: jax.Array, histogram: bool) -> Metrics:
    """The mean and std of `advantages` and, with `histogram`, the counts of their z-score."""
    out = {"advantage_mean": jnp.mean(advantages), "advantage_std": jnp.std(advantages)}
    if histogram:
        out[advantage_histogram.METRIC] = advantage_histogram.normalized_counts(advantages)
    return out


def _acted(tr: Transition) -> Batch:
    """What both modes' batches hold of the rollout's acting: the policy's inputs and pi_old."""
    return {"obs": tr.obs, "sample": tr.sample, "log_prob": tr.log_prob, "dist_params": tr.dist_params}


@dataclasses.dataclass(frozen=True)
class RolloutAdvantages:
    config: PPOConfig
    value: nn.Module | None  # None: the batch-mean baseline

    def batch(self, value_params: Any, tr: Transition) -> tuple[Batch, Metrics]:
        config = self.config
        if self.value is not None:
            values = self.value.apply(value_params, tr.obs)
            next_values = self.value.apply(value_params, tr.next_obs)
            advantages, returns = estimate(
                config.advantage_estimator,
                tr.reward,
                values,
                next_values,
                tr.terminated,
                tr.truncated,
                config.gamma,
                config.gae_lambda,
                config.unroll_length,
            )
        else:
            values = returns = jnp.zeros_like(tr.reward)
            advantages = batch_mean_advantages(tr.reward, tr.terminated, tr.truncated, config.gamma)
        batch = dict(_acted(tr), values=values, advantages=advantages, returns=returns)
        flat = lambda x: x.reshape((config.batch_size,) + x.shape[2:])  # noqa: E731  [T, N, ...] -> [T*N, ...]
        return jax.tree_util.tree_map(flat, batch), advantage_metrics(advantages, config.advantage_histogram)

    def targets(self, value_params: Any, values: jax.Array | None, mb: Batch) -> tuple[jax.Array, jax.Array, Metrics]:
        del value_params, values
        return mb["advantages"], mb["returns"], {}


@dataclasses.dataclass(frozen=True)
class MinibatchAdvantages:
    """Advantages per minibatch of whole unrolls, with the value net of that moment.

    The value of what each step reached: with Brax's estimator `next_values_of_unroll`, V of the
    unroll's L observations (which the loss computes anyway) and of its last next observation, so
    L + 1 value-net rows per unroll instead of 2L, and the batch keeps one next observation per
    unroll ("bootstrap_obs") instead of L, a fifth of it to shuffle at L = 5. The advantages and
    targets equal those from V(next_obs) at every step, up to float32 rounding of the value net on
    a batch of another shape (tests/test_minibatch_advantages.py). GAE bootstraps a truncated step
    from V of its final observation, which no other row holds, so it keeps V(next_obs) at every
    step ("next_obs"): a where over the L steps would need those values at every step anyway."""

    config: PPOConfig
    value: nn.Module

    @property
    def bootstraps_once_per_unroll(self) -> bool:
        """Whether the next values come from the unroll's own values (`next_values_of_unroll`)."""
        return self.config.advantage_estimator == "brax"

    def batch(self, value_params: Any, tr: Transition) -> tuple[Batch, Metrics]:
        batch = _acted(tr)
        # The losses compute every advantage; the rollout's own values would only feed metrics
        # (and value clipping): two value-net passes over the whole batch saved per iteration.
        if self.config.clip_value:
            batch["values"] = self.value.apply(value_params, tr.obs)
        batch.update(reward=tr.reward, terminated=tr.terminated, truncated=tr.truncated)
        length = self.config.unroll_length
        batch = jax.tree_util.tree_map(lambda x: split_into_unrolls(x, length), batch)
        next_obs = split_into_unrolls(tr.next_obs, length)
        if self.bootstraps_once_per_unroll:
            batch["bootstrap_obs"] = next_obs[:, -1]
        else:
            batch["next_obs"] = next_obs
        return batch, {}

    def targets(self, value_params: Any, values: jax.Array, mb: Batch) -> tuple[jax.Array, jax.Array, Metrics]:
        """Advantages and value targets of a minibatch of unrolls ([B, L]) under the current value
        net (`values` its V(obs)), each unroll on its own, held constant for the gradient (as
        Brax's loss does)."""
        config = self.config
        if self.bootstraps_once_per_unroll:
            next_values = next_values_of_unroll(values, self.value.apply(value_params, mb["bootstrap_obs"]))
        else:
            next_values = self.value.apply(value_params, mb["next_obs"])
        time_major = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        advantages, returns = estimate(
            config.advantage_estimator,
            *(time_major(x) for x in (mb["reward"], values, next_values, mb["terminated"], mb["truncated"])),
            config.gamma,
            config.gae_lambda,
        )
        advantages, returns = jax.lax.stop_gradient((time_major(advantages), time_major(returns)))
        return advantages, returns, advantage_metrics(advantages, config.advantage_histogram)


AdvantageMode = RolloutAdvantages | MinibatchAdvantages


def advantage_mode(config: PPOConfig, networks: Networks) -> AdvantageMode:
    """The mode `config.recompute_advantages` names (validation guarantees it a value net when True)."""
    if config.recompute_advantages:
        return MinibatchAdvantages(config, networks.value)
    return RolloutAdvantages(config, networks.value)

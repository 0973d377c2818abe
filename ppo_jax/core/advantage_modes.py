"""Where the update's advantages and value targets come from (`config.recompute_advantages`), and so what its batch is.

Two modes, one object each, chosen once per trainer by `advantage_mode(config, networks)`:

- `RolloutAdvantages` (recompute_advantages=False): advantages and value targets are computed
  once over the whole rollout (with the rollout's value net, restarting every unroll_length steps
  when it is set; or the batch-mean baseline) and stored in the batch, which is flat: one row per
  sample [T * N, ...].
- `MinibatchAdvantages` (recompute_advantages=True, Brax's PPO): the batch is whole unrolls
  [T / L * N, L, ...] (L = unroll_length), and each minibatch's loss estimates over each of its
  unrolls with the value net of that moment, as Brax's loss does.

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
advantages, come from exactly one of the two (the rollout's, or the mean over minibatches of
each minibatch's own), so the trainer merges both without asking which mode it runs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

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


def advantage_metrics(advantages: jax.Array) -> Metrics:
    return {"advantage_mean": jnp.mean(advantages), "advantage_std": jnp.std(advantages)}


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
        return jax.tree_util.tree_map(flat, batch), advantage_metrics(advantages)

    def targets(self, value_params: Any, values: jax.Array | None, mb: Batch) -> tuple[jax.Array, jax.Array, Metrics]:
        del value_params, values
        return mb["advantages"], mb["returns"], {}


@dataclasses.dataclass(frozen=True)
class MinibatchAdvantages:
    config: PPOConfig
    value: nn.Module

    def batch(self, value_params: Any, tr: Transition) -> tuple[Batch, Metrics]:
        batch = _acted(tr)
        # The losses compute every advantage; the rollout's own values would only feed metrics
        # (and value clipping): two value-net passes over the whole batch saved per iteration.
        if self.config.clip_value:
            batch["values"] = self.value.apply(value_params, tr.obs)
        batch.update(reward=tr.reward, terminated=tr.terminated, truncated=tr.truncated, next_obs=tr.next_obs)
        length = self.config.unroll_length
        return jax.tree_util.tree_map(lambda x: split_into_unrolls(x, length), batch), {}

    def targets(self, value_params: Any, values: jax.Array, mb: Batch) -> tuple[jax.Array, jax.Array, Metrics]:
        """Advantages and value targets of a minibatch of unrolls ([B, L]) under the current value
        net (`values` its V(obs)), each unroll on its own, held constant for the gradient (as
        Brax's loss does)."""
        config = self.config
        next_values = self.value.apply(value_params, mb["next_obs"])
        time_major = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
        advantages, returns = estimate(
            config.advantage_estimator,
            *(time_major(x) for x in (mb["reward"], values, next_values, mb["terminated"], mb["truncated"])),
            config.gamma,
            config.gae_lambda,
        )
        advantages, returns = jax.lax.stop_gradient((time_major(advantages), time_major(returns)))
        return advantages, returns, advantage_metrics(advantages)


AdvantageMode = RolloutAdvantages | MinibatchAdvantages


def advantage_mode(config: PPOConfig, networks: Networks) -> AdvantageMode:
    """The mode `config.recompute_advantages` names (validation guarantees it a value net when True)."""
    if config.recompute_advantages:
        return MinibatchAdvantages(config, networks.value)
    return RolloutAdvantages(config, networks.value)

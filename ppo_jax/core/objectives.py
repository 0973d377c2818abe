"""Surrogate objectives as pure functions of one minibatch (returned as losses: lower is better).

With r = pi_theta(a|s) / pi_old(a|s) and advantages A:
- `clip`:       E[min(r A, clip(r, 1 - eps, 1 + eps) A)]
- `kl-forward`: E[r A] - beta KL(pi_old || pi_theta)
- `kl-reverse`: E[r A] - beta KL(pi_theta || pi_old)
- `none`:       E[r A]
The KL terms are the closed-form per-state KLs averaged over the minibatch's states. `SURROGATES`
maps each of ppo_jax.core.config.OBJECTIVES to its function (checked at import: every name has
one), so a static choice in the config selects code at trace time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ppo_jax.core.config import OBJECTIVES


class SurrogateInputs(NamedTuple):
    log_ratio: jax.Array  # [B] log pi_theta(a|s) - log pi_old(a|s)
    advantages: jax.Array  # [B]
    # [B], or [] for a state-independent policy (one distribution, so one KL for every state)
    kl_old_new: jax.Array  # KL(pi_old(.|s) || pi_theta(.|s))  (forward)
    kl_new_old: jax.Array  # KL(pi_theta(.|s) || pi_old(.|s))  (reverse)


def _clip(x: SurrogateInputs, clip_eps: jax.Array, kl_beta: jax.Array) -> jax.Array:
    del kl_beta
    ratio = jnp.exp(x.log_ratio)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return -jnp.mean(jnp.minimum(ratio * x.advantages, clipped * x.advantages))


def _kl_forward(x: SurrogateInputs, clip_eps: jax.Array, kl_beta: jax.Array) -> jax.Array:
    del clip_eps
    return -jnp.mean(jnp.exp(x.log_ratio) * x.advantages) + kl_beta * jnp.mean(x.kl_old_new)


def _kl_reverse(x: SurrogateInputs, clip_eps: jax.Array, kl_beta: jax.Array) -> jax.Array:
    del clip_eps
    return -jnp.mean(jnp.exp(x.log_ratio) * x.advantages) + kl_beta * jnp.mean(x.kl_new_old)


def _unregularised(x: SurrogateInputs, clip_eps: jax.Array, kl_beta: jax.Array) -> jax.Array:
    del clip_eps, kl_beta
    return -jnp.mean(jnp.exp(x.log_ratio) * x.advantages)


Surrogate = Callable[[SurrogateInputs, jax.Array, jax.Array], jax.Array]

_BY_NAME: dict[str, Surrogate] = {
    "clip": _clip,
    "kl-forward": _kl_forward,
    "kl-reverse": _kl_reverse,
    "none": _unregularised,
}
if set(_BY_NAME) != set(OBJECTIVES):
    raise ImportError(f"the surrogates ({', '.join(_BY_NAME)}) are not the objectives ({', '.join(OBJECTIVES)})")
SURROGATES: dict[str, Surrogate] = {name: _BY_NAME[name] for name in OBJECTIVES}


def surrogate_loss(objective: str, inputs: SurrogateInputs, clip_eps: jax.Array, kl_beta: jax.Array) -> jax.Array:
    """The negated surrogate objective `objective` (a static string) of one minibatch."""
    return SURROGATES[objective](inputs, clip_eps, kl_beta)


def clip_fraction(log_ratio: jax.Array, clip_eps: jax.Array) -> jax.Array:
    """Share of samples whose ratio lies outside (1 - eps, 1 + eps)."""
    return jnp.mean((jnp.abs(jnp.exp(log_ratio) - 1.0) > clip_eps).astype(jnp.float32))


def value_loss(
    values: jax.Array, old_values: jax.Array, returns: jax.Array, clip_value: bool, value_clip_eps: float
) -> jax.Array:
    """0.5 E[(V - R)^2]; with `clip_value`, the PPO2 pessimistic max over the clipped prediction."""
    unclipped = (values - returns) ** 2
    if not clip_value:
        return 0.5 * jnp.mean(unclipped)
    clipped = old_values + jnp.clip(values - old_values, -value_clip_eps, value_clip_eps)
    return 0.5 * jnp.mean(jnp.maximum(unclipped, (clipped - returns) ** 2))

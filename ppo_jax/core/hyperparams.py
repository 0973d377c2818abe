"""The per-run values of a program (`Hyperparams`), a pytree `jax.vmap` maps over.

Its fields are ppo_jax.core.config.PACKED, derived from PPOConfig's declarations: the sweepable
floats (SWEEPABLE: lr, clip_eps, kl_beta, entropy_coef, value_coef, value_clip_eps, reward_scale)
and the choices that a packed program carries per run as data (ppo_jax.core.packing): the
objective, the policy family and the reward-scaling scheme as their codes (`choice_index`), and
advantage normalisation as a flag. A program built for one configuration ignores the choices (its
code is the config's, fixed at trace time); a packed one selects by them. The loss, the rollout and
the optimiser read every packed value from here, never from the config.

A `Hyperparams` holds either one run's values (every field a scalar) or a batch of runs' (every
field an [n] array, one row per run), so that

    grid = Hyperparams.from_config(config, lr=jnp.array([0.1, 0.03, 0.01, 0.003]))
    state, metrics = jax.vmap(trainer.train)(ppo_jax.seed_keys(range(4)), grid)

trains four runs in one program, run i with lr[i] and the config's other values.
`Hyperparams.grid(config, lr=[...], clip_eps=[...])` is the Cartesian product of several value
lists as one such batch. Bad values are a one-line `ConfigError` before anything is traced, and so
is a sweep of a float the config's training does not read (kl_beta under the clip objective,
clip_eps under a KL penalty, reward_scale without constant reward scaling, value_coef without a
value net): its runs would all be one run. To give every grid point several seeds, see
ppo_jax.run.grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.core.config import (
    CHOICES_OF,
    PACKED,
    PACKED_CHOICES,
    SWEEPABLE,
    ConfigError,
    PPOConfig,
    choice_index,
    unread_floats,
)

_ALLOWED_VALUE = "a number, or a 1-d array of values (one per run)"

# One jax.Array field per PACKED name: float32 for a float, int32 (its code) for a named choice,
# bool for a flag.
_Fields = NamedTuple("_Fields", [(name, jax.Array) for name in PACKED])


class Hyperparams(_Fields):
    """What the runs of one program may differ in (vmap over a batch of these)."""

    __slots__ = ()

    @classmethod
    def from_config(cls, config: PPOConfig, **changes: Any) -> Hyperparams:
        """The config's values with `changes` (field name -> a number, or a 1-d array of values).

        With no array among them every field is a scalar (one run). Otherwise the arrays (the swept
        fields) must share one length n and the other fields are broadcast to [n]: a batch of n runs
        for `jax.vmap`. Raises ConfigError for an unknown field, an array of rank > 1, an empty one,
        or swept arrays of different lengths."""
        _check_names(changes)
        values = {name: _as_values(name, changes.get(name, getattr(config, name))) for name in SWEEPABLE}
        values.update(_choices(config))
        lengths = {name: v.shape[0] for name, v in values.items() if v.ndim == 1}
        if not lengths:
            return cls(**values)
        first, n = next(iter(lengths.items()))
        for name, length in lengths.items():
            if length != n:
                raise ConfigError(
                    f"{name} has {length} values but {first} has {n}; allowed: every swept field "
                    f"with {n} values (one per run), or a number"
                )
        _check_read(config, {name: values[name] for name in lengths})
        return cls(**{name: jnp.broadcast_to(v, (n,)) for name, v in values.items()})

    @classmethod
    def stack(cls, runs: Sequence[Hyperparams]) -> Hyperparams:
        """Single runs' values (scalar fields, e.g. `from_config` of several configurations) as one
        batch: row i is `runs[i]`."""
        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)

    @classmethod
    def grid(cls, config: PPOConfig, **values: Any) -> Hyperparams:
        """Every combination of the given value lists as one batch of runs (for `jax.vmap`).

        `values` maps field names to 1-d value lists (swept) or numbers (held fixed); fields not
        given take the config's value. Every field of the result is [n] with n the product of the
        lists' lengths (1 when no list is given). Rows run through the swept fields in the order
        of `SWEEPABLE` (lr, clip_eps, kl_beta, entropy_coef, value_coef, value_clip_eps,
        reward_scale), whatever the keyword order, the last swept field varying fastest (as
        `itertools.product`): row i takes field k's value `np.unravel_index(i, lengths)[k]`.
        E.g. `grid(config, clip_eps=[0.1, 0.2], lr=[1e-3, 3e-4, 1e-4])` gives
        lr = [1e-3, 1e-3, 3e-4, 3e-4, 1e-4, 1e-4] and clip_eps = [0.1, 0.2, 0.1, 0.2, 0.1, 0.2].
        Raises ConfigError as `from_config` does."""
        _check_names(values)
        given = {name: _as_values(name, values[name]) for name in SWEEPABLE if name in values}
        swept = [name for name, v in given.items() if v.ndim == 1]
        columns = jnp.meshgrid(*(given[name] for name in swept), indexing="ij")
        given.update({name: column.ravel() for name, column in zip(swept, columns, strict=True)})
        batch = cls.from_config(config, **given)
        return batch if swept else jax.tree_util.tree_map(lambda x: x[None], batch)


def _choices(config: PPOConfig) -> dict[str, jax.Array]:
    """The config's per-run choices as the codes a packed program selects by: a flag as itself, a
    named choice as its `choice_index`."""
    codes = {}
    for name in PACKED_CHOICES:
        value = getattr(config, name)
        flag = CHOICES_OF[name] == (False, True)
        codes[name] = jnp.asarray(value, bool) if flag else jnp.asarray(choice_index(name, value), jnp.int32)
    return codes


def _check_read(config: PPOConfig, swept: dict[str, jax.Array]) -> None:
    """ConfigError for a swept field (name -> its values) of more than one value that `config` does
    not read. Values traced under jit cannot be counted and pass."""
    unread = unread_floats(config)
    for name, values in swept.items():
        if name not in unread or isinstance(values, jax.core.Tracer):
            continue
        count = len(set(np.asarray(values).tolist()))
        if count > 1:
            read = [n for n in SWEEPABLE if n not in unread]
            raise ConfigError(
                f"{name} is swept ({count} values) but {unread[name]}: runs that differ only in it are one run; "
                f"allowed: a sweep of {', '.join(read)}, or a config that reads {name}"
            )


def _check_names(changes: dict[str, Any]) -> None:
    unknown = sorted(set(changes) - set(SWEEPABLE))
    if unknown:
        raise ConfigError(f"{unknown[0]!r} is not a sweepable hyperparameter; allowed: {', '.join(SWEEPABLE)}")


def _as_values(name: str, value: Any) -> jax.Array:
    """`value` as float32: a scalar, or a non-empty 1-d array of one value per run."""
    try:
        values = jnp.asarray(value, jnp.float32)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}={value!r} is not numeric; allowed: {_ALLOWED_VALUE}") from None
    if values.ndim > 1:
        raise ConfigError(f"{name} has shape {tuple(values.shape)} (rank {values.ndim}); allowed: {_ALLOWED_VALUE}")
    if values.ndim == 1 and values.shape[0] == 0:
        raise ConfigError(f"{name} has 0 values; allowed: {_ALLOWED_VALUE}, at least one")
    return values

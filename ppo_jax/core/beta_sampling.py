"""Beta(alpha, beta) samples for alpha, beta >= 1, batch-wide and loop-free, exact but for an event of p ~ 2e-16.

Written by hand because the library sampler is the bottleneck of a Beta policy: distrax's Beta
draws through `jax.random.beta` -> `jax.random.gamma`, whose rejection loop runs per element (a
`while_loop` under `vmap`, with a key split per element per round), so that a Beta rollout step
costs many times a Gaussian one on a CPU and a GPU alike.

Here Gamma(a) for a >= 1 is Marsaglia and Tsang's method (ACM TOMS 26(3), 2000): d = a - 1/3,
c = 1/sqrt(9d), propose v = (1 + c x)^3 with x ~ N(0, 1), accept when
log u < x^2/2 + d - d v + d log v (u ~ U(0, 1)); the sample is d v, and each element keeps its
first accepted proposal. Its acceptance rate is at least 0.95 for every a >= 1, so `ROUNDS` = 3
proposals per element for the whole batch accept all but ~1e-4 of the elements; those (up to
`slots`, at least 32 and 1 in 512 of the batch) are gathered and get `EXTRA_ROUNDS` = 9 more
proposals each. An element still without one (all 12 rejected: probability <= 0.05^12 ~ 2e-16;
or more than `slots` needing the second tier: far rarer at these sizes) takes d, the proposal at
x = 0, near the Gamma's median. So the samples are exact but for an event of probability about
2e-16 per element, far below float32's resolution of any probability. Then
Beta(alpha, beta) = X / (X + Y) with X ~ Gamma(alpha), Y ~ Gamma(beta). The Beta policy's
parameterisation (softplus + 1) guarantees alpha, beta >= 1; smaller shapes are not supported.

There is deliberately no redraw loop (a data-dependent `lax.while_loop` until every element has
accepted): inside the rollout's scan, XLA:GPU evaluates such a loop's predicate on the host and
waits for it at every env step (jax-ml/jax#2491), which makes a Beta run several times slower
than a Gaussian one on a GPU, while a fixed number of rounds keeps the step free of host syncs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

ROUNDS = 3  # proposals for every element; P(an element rejects all 3) <= 0.05^3 ~ 1.2e-4
EXTRA_ROUNDS = 9  # more proposals for each element that rejected all of its first ROUNDS


def _proposals(key: jax.Array, d: jax.Array, c: jax.Array, rounds: int) -> tuple[jax.Array, jax.Array]:
    normal_key, uniform_key = jax.random.split(key)
    shape = (rounds,) + d.shape
    x = jax.random.normal(normal_key, shape, d.dtype)
    u = jax.random.uniform(uniform_key, shape, d.dtype, minval=jnp.finfo(d.dtype).tiny)
    v = (1.0 + c * x) ** 3
    safe_v = jnp.where(v > 0, v, 1.0)
    accept = (v > 0) & (jnp.log(u) < 0.5 * x * x + d - d * safe_v + d * jnp.log(safe_v))
    return d * safe_v, accept


def _first_accepted(values: jax.Array, accept: jax.Array, fallback: jax.Array) -> tuple[jax.Array, jax.Array]:
    first = jnp.take_along_axis(values, jnp.argmax(accept, axis=0)[None], axis=0)[0]
    found = jnp.any(accept, axis=0)
    return jnp.where(found, first, fallback), found


def gamma_at_least_one(
    key: jax.Array, a: jax.Array, rounds: int = ROUNDS, extra_rounds: int = EXTRA_ROUNDS, slots: int | None = None
) -> jax.Array:
    """Gamma(a, 1) samples of a's shape, for every a >= 1 (see the module docstring): `rounds`
    proposals for every element, `extra_rounds` more for up to `slots` elements that had none
    accepted (default: at least 32, and 1 in 512 of the batch), else d = a - 1/3."""
    d = jnp.ravel(a) - 1.0 / 3.0
    c = 1.0 / jnp.sqrt(9.0 * d)
    n = d.shape[0]
    slots = min(n, max(32, n // 512) if slots is None else slots)
    first_key, extra_key = jax.random.split(key)
    value, found = _first_accepted(*_proposals(first_key, d, c, rounds), d)
    if slots and extra_rounds:
        rows = jnp.nonzero(~found, size=slots, fill_value=n)[0]  # n: an unused slot, dropped below
        safe = jnp.minimum(rows, n - 1)
        extra, _ = _first_accepted(*_proposals(extra_key, d[safe], c[safe], extra_rounds), d[safe])
        value = value.at[rows].set(extra, mode="drop")
    return value.reshape(jnp.shape(a))


def beta_at_least_one(key: jax.Array, alpha: jax.Array, beta: jax.Array) -> jax.Array:
    """Exact Beta(alpha, beta) samples in (0, 1) for alpha, beta >= 1 (broadcast together)."""
    alpha, beta = jnp.broadcast_arrays(alpha, beta)
    key_a, key_b = jax.random.split(key)
    x = gamma_at_least_one(key_a, alpha)
    y = gamma_at_least_one(key_b, beta)
    return x / (x + y)

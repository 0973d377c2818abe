"""Exact Beta(alpha, beta) samples for alpha, beta >= 1, vectorised over the whole batch at once.

Written by hand because the library sampler is the bottleneck of a Beta policy: distrax's Beta
draws through `jax.random.beta` -> `jax.random.gamma`, whose rejection loop runs per element (a
`while_loop` under `vmap`, with a key split per element per round). Measured on the CPU: 9.4 ms
per step for a [320, 17] batch (10 Humanoid seeds x 32 envs) against 0.16 ms for a Gaussian, and
on an H100 the paper preset's Humanoid ran 4x slower per iteration with Beta than with Gaussian.

Here Gamma(a) for a >= 1 is Marsaglia and Tsang's method (ACM TOMS 26(3), 2000): d = a - 1/3,
c = 1/sqrt(9d), propose v = (1 + c x)^3 with x ~ N(0, 1), accept when
log u < x^2/2 + d - d v + d log v (u ~ U(0, 1)); the sample is d v. Its acceptance rate is at least
0.95 for every a >= 1, so `ROUNDS` proposals for every element at once accept nearly all of them,
and a loop over the whole batch (not per element) redraws the rare rest. Each element keeps its
first accepted proposal, so the result is exact rejection sampling, not an approximation. Then
Beta(alpha, beta) = X / (X + Y) with X ~ Gamma(alpha), Y ~ Gamma(beta). The Beta policy's
parameterisation (softplus + 1) guarantees alpha, beta >= 1; smaller shapes are not supported.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

ROUNDS = 4   # proposals per element drawn at once; P(an element rejects all 4) <= 0.05^4 ~ 6e-6


def _proposals(key: jax.Array, d: jax.Array, c: jax.Array, rounds: int) -> tuple[jax.Array, jax.Array]:
    normal_key, uniform_key = jax.random.split(key)
    shape = (rounds,) + d.shape
    x = jax.random.normal(normal_key, shape, d.dtype)
    u = jax.random.uniform(uniform_key, shape, d.dtype, minval=jnp.finfo(d.dtype).tiny)
    v = (1.0 + c * x) ** 3
    safe_v = jnp.where(v > 0, v, 1.0)
    accept = (v > 0) & (jnp.log(u) < 0.5 * x * x + d - d * safe_v + d * jnp.log(safe_v))
    return d * safe_v, accept


def _first_accepted(values: jax.Array, accept: jax.Array) -> tuple[jax.Array, jax.Array]:
    index = jnp.argmax(accept, axis=0)
    return jnp.take_along_axis(values, index[None], axis=0)[0], jnp.any(accept, axis=0)


def gamma_at_least_one(key: jax.Array, a: jax.Array, rounds: int = ROUNDS) -> jax.Array:
    """Exact Gamma(a, 1) samples of a's shape, for every a >= 1."""
    d = a - 1.0 / 3.0
    c = 1.0 / jnp.sqrt(9.0 * d)
    key, first_key = jax.random.split(key)
    value, done = _first_accepted(*_proposals(first_key, d, c, rounds))

    def redraw(carry):
        key, value, done = carry
        key, round_key = jax.random.split(key)
        new, accept = _first_accepted(*_proposals(round_key, d, c, 1))
        take = accept & ~done
        return key, jnp.where(take, new, value), done | take

    _, value, _ = jax.lax.while_loop(lambda carry: ~jnp.all(carry[2]), redraw, (key, value, done))
    return value


def beta_at_least_one(key: jax.Array, alpha: jax.Array, beta: jax.Array) -> jax.Array:
    """Exact Beta(alpha, beta) samples in (0, 1) for alpha, beta >= 1 (broadcast together)."""
    alpha, beta = jnp.broadcast_arrays(alpha, beta)
    key_a, key_b = jax.random.split(key)
    x = gamma_at_least_one(key_a, alpha)
    y = gamma_at_least_one(key_b, beta)
    return x / (x + y)

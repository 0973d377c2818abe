"""`permutation(key, n)`: the integers `jax.random.permutation(key, n)` gives, sorted faster on the CPU.

JAX's permutation draws 32 random bits per element and sorts (bits, index) pairs: a sort of two
operands, which XLA's CPU backend runs through its generic comparator. Over the single-peak bandit's
512 samples, redrawn every epoch, that sort is most of a Gaussian PPO iteration on a CPU. Its result
is the stable argsort of the bits. Two sorts of one operand each give the same argsort, and XLA's
CPU sort runs those on its fast path. They form a least-significant-digit radix sort: by the bits'
low 16 bits, then stably by their high 16 bits, with each element's position packed into the low
half of every sorted word. No library offers this sort, so it is written here.

`lax.platform_dependent` keeps JAX's own sort on every other backend. Sizes above 2^16, whose
positions need more than 16 bits, use JAX's sort everywhere.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

MAX_RADIX_SIZE = 2**16  # a position must fit in the low 16 bits of a sorted word

_LOW_HALF = np.uint32(0xFFFF)
_HIGH_HALF = np.uint32(0xFFFF0000)


def sorting_rounds(n: int) -> int:
    """How many sorts by fresh random bits jax.random.permutation makes for n elements: enough
    that 32-bit keys rarely collide in every round (1 up to n = 1625, then 2)."""
    return int(np.ceil(3 * np.log(max(1, n)) / np.log(np.iinfo(np.uint32).max)))


def stable_argsort_uint32(bits: jax.Array) -> jax.Array:
    """The stable argsort (ties in index order) of 1-D uint32 `bits` of at most 2^16 elements, as int32."""
    position = jnp.arange(bits.shape[0], dtype=jnp.uint32)
    # Each word holds a 16-bit digit of the key above a 16-bit position. Words are unique, so a plain
    # sort of them orders by digit, then by position: a stable sort by the digit.
    by_low = jnp.sort((bits << 16) | position) & _LOW_HALF
    by_high = jnp.sort((bits[by_low] & _HIGH_HALF) | position) & _LOW_HALF
    return by_low[by_high].astype(jnp.int32)


def permutation(key: jax.Array, n: int) -> jax.Array:
    """A random permutation of 0..n-1 (int32), equal to `jax.random.permutation(key, n)`."""

    def jax_sort(key: jax.Array) -> jax.Array:
        return jax.random.permutation(key, n)

    if n > MAX_RADIX_SIZE:
        return jax_sort(key)

    def radix_sort(key: jax.Array) -> jax.Array:
        # JAX's rounds exactly: split, draw 32 bits per element, reorder by their stable argsort.
        order = jnp.arange(n)
        for _ in range(sorting_rounds(n)):
            key, subkey = jax.random.split(key)
            order = order[stable_argsort_uint32(jax.random.bits(subkey, (n,), jnp.uint32))]
        return order

    return lax.platform_dependent(key, cpu=radix_sort, default=jax_sort)

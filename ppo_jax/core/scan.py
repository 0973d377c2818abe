"""`lax.scan` that calls the body directly when the loop has one step.

The bandit set-ups have loops of length one (one step per episode, one minibatch); as `while`
loops they still cost XLA compile time on the CPU (a sizeable share of a bandit program's
compile), and a direct call computes the same values.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax


def scan(
    f: Callable[[Any, Any], tuple[Any, Any]],
    init: Any,
    xs: Any = None,
    length: int | None = None,
    reverse: bool = False,
    unroll: int | bool = 1,
) -> tuple[Any, Any]:
    steps = length if length is not None else jax.tree_util.tree_leaves(xs)[0].shape[0]
    if steps != 1:
        return jax.lax.scan(f, init, xs, length=length, reverse=reverse, unroll=unroll)
    carry, y = f(init, None if xs is None else jax.tree_util.tree_map(lambda a: a[0], xs))
    return carry, jax.tree_util.tree_map(lambda a: a[None], y)

"""The distribution of an iteration's normalised advantages: counts over fixed bins (the metric `advantage_hist`).

What is counted is the z-score (`ppo_jax.core.advantages.normalize`) of the advantages the update
computes:

- advantages once over the rollout (recompute_advantages=False, the paper's set-up): the z-score
  over the iteration's whole batch of T * N samples. The loss normalises per minibatch; the
  batch's z-score is the one distribution the iteration has (every epoch's minibatches are
  permutations of it), and is what the paper's figure aggregates.
- advantages per minibatch (recompute_advantages=True, Brax's PPO): each minibatch's own
  z-score, as its loss normalises it, counted over the first epoch's minibatches (each sample
  once): no one value net computes the whole batch's advantages there.

The z-score is counted whether or not the loss normalises (normalize_advantages, packed per
run): without normalisation the histogram is the shape of the advantages the loss sees, not
their scale, which `advantage_mean` and `advantage_std` give. So the metric means the same in
every run of a packed program, and costs no select.

The bins (`EDGES`) are fixed: 40 of width 0.25 over [-5, 5] and two overflow bins, (-inf, -5)
and [5, inf]; bin k holds EDGES[k] <= z < EDGES[k + 1], as numpy.histogram counts with these
edges (its last bin also holds +inf). Counts are int32 and sum to the batch size (less any NaN,
which no bin counts). Every edge is a multiple of 0.25, exact in float32, so a float32 z-score
lands in the same bin as numpy puts it.

JAX is imported inside the functions: the readers of the files (ppo_jax.io, the experiments'
figures and reports) take the bins from here without it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

METRIC = "advantage_hist"  # [seeds, iterations, BINS] in metrics.npz
EDGES_NAME = "advantage_hist_edges"  # EDGES, written beside the metric in metrics.npz files
LIMIT = 5.0  # the inner bins cover [-LIMIT, LIMIT]
BIN_WIDTH = 0.25
INNER_EDGES = np.linspace(-LIMIT, LIMIT, int(round(2 * LIMIT / BIN_WIDTH)) + 1)
EDGES = np.concatenate([[-np.inf], INNER_EDGES, [np.inf]])
BINS = len(EDGES) - 1


def counts(z: Any) -> Any:
    """[BINS] int32: how many entries of `z` (any shape) fall in each bin of EDGES.

    Counted as differences of "how many are at or above each inner edge": a reduction with no
    scatter, so its integer sums are the same whatever order a device adds them in."""
    import jax.numpy as jnp  # deferred: JAX (the file readers take EDGES without it)

    z = z.reshape(-1)
    inner = jnp.asarray(INNER_EDGES, z.dtype)
    at_or_above = jnp.sum(z[:, None] >= inner[None, :], axis=0, dtype=jnp.int32)
    counted = jnp.sum(~jnp.isnan(z), dtype=jnp.int32)  # NaN is at or above no edge, and in no bin
    cumulative = jnp.concatenate([counted[None], at_or_above, jnp.zeros((1,), jnp.int32)])
    return cumulative[:-1] - cumulative[1:]


def normalized_counts(advantages: Any) -> Any:
    """`counts` of the z-score of `advantages` over all its entries."""
    from ppo_jax.core.advantages import normalize  # deferred: JAX, as above

    return counts(normalize(advantages))

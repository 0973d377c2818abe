"""The advantage histogram's counting (ppo_jax.core.advantage_histogram): numpy.histogram's counts over the same edges.

What a run records is checked on programs other modules compile anyway: tests/test_train.py (the
batch's z-scores against numpy, per-minibatch counts, the metric on and off bit for bit) and
tests/test_packing.py (the z-score with advantage normalisation off).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core import advantage_histogram as H
from ppo_jax.core.advantages import normalize


def test_the_bins_are_forty_of_a_quarter_over_plus_minus_five_and_two_overflow_bins():
    assert H.BINS == 42 and H.EDGES[0] == -np.inf and H.EDGES[-1] == np.inf
    np.testing.assert_array_equal(np.diff(H.EDGES[1:-1]), 0.25)
    assert (H.EDGES[1], H.EDGES[-2]) == (-5.0, 5.0)
    np.testing.assert_array_equal(H.EDGES.astype(np.float32), H.EDGES)  # exact in float32


def test_counts_are_numpy_histograms_counts_edges_and_infinities_included():
    rng = np.random.default_rng(0)
    # Spread past the overflow edges, every edge itself (a value on an edge counts in the bin above
    # it), the float32 just below each edge, and both infinities. Not the one below 0: a denormal,
    # which XLA's CPU code flushes to 0 (a z-score that small counts as 0).
    edges = H.INNER_EDGES.astype(np.float32)
    below = np.nextafter(edges[edges != 0], np.float32(-np.inf))
    z = np.concatenate([rng.normal(scale=2.5, size=3000), edges, below, [np.inf, -np.inf, 9.0, -9.0, 0.0]]).astype(
        np.float32
    )
    got = np.asarray(jax.jit(H.counts)(jnp.asarray(z.reshape(2, -1))))  # any shape: flattened
    expected, _ = np.histogram(z, H.EDGES)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, expected)
    assert got[0] > 0 and got[-1] > 0  # both overflow bins in use
    with_nan = np.asarray(H.counts(jnp.asarray(np.append(z, np.nan))))
    np.testing.assert_array_equal(with_nan, expected)  # NaN is in no bin, as numpy leaves it out


def test_normalized_counts_count_the_losss_z_score():
    a = jnp.asarray(np.random.default_rng(1).gamma(0.5, 3.0, size=(16, 8)), jnp.float32)  # skewed, not z-scored
    expected, _ = np.histogram(np.asarray(normalize(a)), H.EDGES)
    np.testing.assert_array_equal(np.asarray(H.normalized_counts(a)), expected)


def test_metrics_files_carry_the_edges_and_a_reader_refuses_other_bins():
    from ppo_jax.core.config import ConfigError
    from ppo_jax.io.results import with_bin_edges, without_bin_edges

    metrics = {"episode_return": np.zeros((2, 3)), H.METRIC: np.zeros((2, 3, H.BINS), np.int32)}
    written = with_bin_edges(metrics)
    np.testing.assert_array_equal(written[H.EDGES_NAME], H.EDGES)
    assert H.EDGES_NAME not in with_bin_edges({"episode_return": np.zeros((2, 3))})  # no histogram, no edges
    assert sorted(without_bin_edges(written, "metrics/x.npz")) == sorted(metrics)
    other = dict(written, **{H.EDGES_NAME: np.linspace(-3.0, 3.0, H.BINS + 1)})
    with pytest.raises(ConfigError, match=r"^metrics/x.npz counts advantages over other bins .*allowed: ") as err:
        without_bin_edges(other, "metrics/x.npz")
    assert "\n" not in str(err.value)

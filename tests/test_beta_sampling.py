"""The hand-written Beta sampler against scipy: exact in distribution (Kolmogorov-Smirnov), for the
shapes a Beta policy produces (alpha, beta >= 1), including the batch-wide redraw loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from ppo_jax.beta_sampling import beta_at_least_one, gamma_at_least_one

N = 100_000


@pytest.mark.parametrize("alpha, beta", [(1.0, 1.0), (1.0, 5.0), (2.5, 1.3), (1.69, 1.69), (50.0, 80.0)])
def test_beta_samples_follow_scipys_beta(alpha, beta):
    x = np.asarray(beta_at_least_one(jax.random.key(3), jnp.full(N, alpha), jnp.full(N, beta)))
    assert np.all((x > 0) & (x < 1))
    # A wrong sampler (e.g. Gamma(a) with a - 1/3 off, or X/(X+Y) with swapped shapes) gives p << 1e-6 at this N.
    assert stats.kstest(x, stats.beta(alpha, beta).cdf).pvalue > 1e-3


@pytest.mark.parametrize("rounds", [1, 4])
@pytest.mark.parametrize("shape", [1.0, 3.7, 400.0])
def test_gamma_samples_follow_scipys_gamma_whatever_the_rounds(shape, rounds):
    # rounds=1 leaves ~5% of the elements to the redraw loop: it must not bias them.
    g = np.asarray(gamma_at_least_one(jax.random.key(5), jnp.full(N, shape), rounds))
    assert stats.kstest(g, stats.gamma(shape).cdf).pvalue > 1e-3


def test_each_element_has_its_own_shape():
    alpha = jnp.tile(jnp.array([1.0, 9.0]), N // 2)
    x = np.asarray(beta_at_least_one(jax.random.key(0), alpha, jnp.ones_like(alpha)))
    np.testing.assert_allclose([x[0::2].mean(), x[1::2].mean()], [0.5, 0.9], atol=0.01)

"""The hand-written Beta sampler against scipy: exact in distribution (Kolmogorov-Smirnov), for the
shapes a Beta policy produces (alpha, beta >= 1), including its second tier of proposals for the
elements whose first ones were all rejected, and its fallback when even those are."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from ppo_jax.core.beta_sampling import beta_at_least_one, gamma_at_least_one

N = 100_000


@pytest.mark.parametrize("alpha, beta", [(1.0, 1.0), (1.0, 5.0), (2.5, 1.3), (1.69, 1.69), (50.0, 80.0)])
def test_beta_samples_follow_scipys_beta(alpha, beta):
    x = np.asarray(beta_at_least_one(jax.random.key(3), jnp.full(N, alpha), jnp.full(N, beta)))
    assert np.all((x > 0) & (x < 1))
    # A wrong sampler (e.g. Gamma(a) with a - 1/3 off, or X/(X+Y) with swapped shapes) gives p << 1e-6 at this N.
    assert stats.kstest(x, stats.beta(alpha, beta).cdf).pvalue > 1e-3


@pytest.mark.parametrize("shape", [1.0, 3.7, 400.0])
def test_gamma_samples_follow_scipys_gamma(shape):
    g = np.asarray(gamma_at_least_one(jax.random.key(5), jnp.full(N, shape)))
    assert stats.kstest(g, stats.gamma(shape).cdf).pvalue > 1e-3


@pytest.mark.parametrize("shape", [1.0, 3.7])
def test_the_second_tier_does_not_bias_the_elements_it_redraws(shape):
    # (At shape 1 the acceptance rate is lowest, ~95%, so the tier matters most there.)
    # One first proposal leaves ~5% of the elements (5,000) to the second tier; with a slot for each
    # and its 9 proposals, the result must still be exactly Gamma(shape).
    g = np.asarray(gamma_at_least_one(jax.random.key(6), jnp.full(N, shape), rounds=1, slots=N))
    assert stats.kstest(g, stats.gamma(shape).cdf).pvalue > 1e-3
    if shape == 1.0:  # without the second tier those ~5% take the fallback d: a biased sample
        biased = np.asarray(gamma_at_least_one(jax.random.key(6), jnp.full(N, shape), rounds=1, extra_rounds=0))
        assert stats.kstest(biased, stats.gamma(shape).cdf).pvalue < 1e-6


def test_only_elements_that_reject_every_proposal_fall_back():
    shape, n = 1.0, 400_000
    d = np.float32(shape) - np.float32(1.0 / 3.0)  # the fallback, as the sampler computes it
    g = np.asarray(gamma_at_least_one(jax.random.key(7), jnp.full(n, shape), rounds=1, extra_rounds=1, slots=n))
    fell_back = np.mean(g == d)
    # Marsaglia-Tsang accepts ~95.1% of proposals at shape 1: two rejections in a row ~0.0024.
    reject = np.mean(
        np.asarray(gamma_at_least_one(jax.random.key(8), jnp.full(n, shape), rounds=1, extra_rounds=0)) == d
    )
    assert 0.03 < reject < 0.07
    np.testing.assert_allclose(fell_back, reject**2, rtol=0.15)


def test_each_element_has_its_own_shape():
    alpha = jnp.tile(jnp.array([1.0, 9.0]), N // 2)
    x = np.asarray(beta_at_least_one(jax.random.key(0), alpha, jnp.ones_like(alpha)))
    np.testing.assert_allclose([x[0::2].mean(), x[1::2].mean()], [0.5, 0.9], atol=0.01)


def test_elements_beyond_the_slots_fall_back_and_the_rest_are_redrawn():
    shape, n = 1.0, 100_000
    d = np.float32(shape) - np.float32(1.0 / 3.0)
    key = jax.random.key(9)  # the same key: the same first-tier rejections in both calls
    failed = np.sum(np.asarray(gamma_at_least_one(key, jnp.full(n, shape), rounds=1, extra_rounds=0)) == d)
    g = np.asarray(gamma_at_least_one(key, jnp.full(n, shape), rounds=1, slots=10))
    assert failed > 1000 and np.sum(g == d) == failed - 10

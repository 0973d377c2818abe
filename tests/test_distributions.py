"""Policy families checked against independent references: scipy.stats densities and entropies,
scipy numerical integration / exact sums for the closed-form KLs, and Monte-Carlo KL estimates from
the families' own samplers (whose log-densities are again evaluated with scipy / numpy)."""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, stats

from ppo_jax.core import distributions as D
from ppo_jax.core.config import ConfigError, PPOConfig
from ppo_jax.core.spaces import Box, Discrete

MC_SAMPLES = 200_000


def _family(policy: str, space, **config):
    return D.make_family(PPOConfig(policy=policy, **config), space)


def _jnp(params: dict) -> dict:
    return {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}


def _softplus(z):
    return np.logaddexp(0.0, np.asarray(z, np.float64))


def _log_softmax(logits):
    logits = np.asarray(logits, np.float64)
    return logits - np.logaddexp.reduce(logits, axis=-1, keepdims=True)


def _broadcast(params: dict, n: int) -> dict:
    return {k: jnp.broadcast_to(jnp.asarray(v, jnp.float32), (n,) + np.shape(v)) for k, v in params.items()}


def _assert_mc(estimate_samples: np.ndarray, exact: float, n_se: float = 4.0):
    """The sample mean of per-sample log-ratios lies within a few standard errors of `exact`."""
    mean = float(np.mean(estimate_samples))
    se = float(np.std(estimate_samples)) / math.sqrt(len(estimate_samples))
    assert abs(mean - exact) < n_se * se + 1e-4, (mean, exact, se)


# ---------------------------------------------------------------------------------------------
# Gaussian (diagonal)
# ---------------------------------------------------------------------------------------------

G_LOW, G_HIGH = (-1.0, -2.0, -0.5), (1.0, 2.0, 0.5)
G_P = {"loc": np.array([0.3, -0.5, 1.1]), "log_scale": np.array([-0.4, 0.2, -1.0])}
G_Q = {"loc": np.array([-0.2, 0.4, 0.9]), "log_scale": np.array([0.3, -0.6, -0.2])}


@pytest.fixture(scope="module")
def gaussian():
    return _family("gaussian", Box(G_LOW, G_HIGH))


def test_gaussian_log_prob_and_entropy_vs_scipy(gaussian):
    rng = np.random.default_rng(0)
    loc = rng.normal(size=(2, 5, 3))
    log_scale = rng.normal(scale=0.5, size=(2, 5, 3))
    x = rng.normal(size=(2, 5, 3)) * 2.0
    params = _jnp({"loc": loc, "log_scale": log_scale})
    got = np.asarray(gaussian.log_prob(params, jnp.asarray(x, jnp.float32)))
    ref = stats.norm.logpdf(x, loc=loc, scale=np.exp(log_scale)).sum(-1)
    assert got.shape == (2, 5)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-4)

    got_h = np.asarray(gaussian.entropy(params))
    ref_h = stats.norm.entropy(loc=loc, scale=np.exp(log_scale)).sum(-1)
    assert got_h.shape == (2, 5)
    np.testing.assert_allclose(got_h, ref_h, rtol=1e-5, atol=1e-5)


def _gauss_kl_quad(p, q):
    total = 0.0
    for i in range(len(p["loc"])):
        mp, sp = p["loc"][i], math.exp(p["log_scale"][i])
        mq, sq = q["loc"][i], math.exp(q["log_scale"][i])
        f = lambda x: stats.norm.pdf(x, mp, sp) * (stats.norm.logpdf(x, mp, sp) - stats.norm.logpdf(x, mq, sq))
        val, _ = integrate.quad(f, mp - 30 * sp, mp + 30 * sp, limit=200, epsabs=1e-11)
        total += val
    return total


def test_gaussian_kl_both_directions_vs_quadrature(gaussian):
    ref_pq, ref_qp = _gauss_kl_quad(G_P, G_Q), _gauss_kl_quad(G_Q, G_P)
    assert abs(ref_pq - ref_qp) > 0.1  # an asymmetric pair: swapping the direction must show
    got_pq = float(D.kl(gaussian, _jnp(G_P), _jnp(G_Q)))
    got_qp = float(D.kl(gaussian, _jnp(G_Q), _jnp(G_P)))
    np.testing.assert_allclose(got_pq, ref_pq, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got_qp, ref_qp, rtol=1e-4, atol=1e-5)
    assert abs(got_pq - got_qp) > 0.1


def test_gaussian_kl_vs_monte_carlo(gaussian):
    key = jax.random.PRNGKey(1)
    x = np.asarray(D.sample(gaussian, _broadcast(G_P, MC_SAMPLES), key), np.float64)
    assert x.shape == (MC_SAMPLES, 3)
    # the sampler's moments are those of p
    np.testing.assert_allclose(x.mean(0), G_P["loc"], atol=5 * np.exp(G_P["log_scale"]).max() / math.sqrt(MC_SAMPLES))
    np.testing.assert_allclose(x.std(0), np.exp(G_P["log_scale"]), rtol=1e-2)
    llr = (
        stats.norm.logpdf(x, G_P["loc"], np.exp(G_P["log_scale"]))
        - stats.norm.logpdf(x, G_Q["loc"], np.exp(G_Q["log_scale"]))
    ).sum(-1)
    _assert_mc(llr, float(D.kl(gaussian, _jnp(G_P), _jnp(G_Q))))


def test_gaussian_env_action_clips_to_bounds():
    space = Box(G_LOW, G_HIGH)
    clipped = _family("gaussian", space, clip_actions=True)
    raw = _family("gaussian", space, clip_actions=False)
    a = jnp.asarray([[3.0, -5.0, 0.2], [-1.5, 1.0, 0.7]])
    np.testing.assert_allclose(np.asarray(clipped.env_action(a)), [[1.0, -2.0, 0.2], [-1.0, 1.0, 0.5]])
    np.testing.assert_allclose(np.asarray(raw.env_action(a)), np.asarray(a))


# ---------------------------------------------------------------------------------------------
# Gaussian, tanh-squashed into the box (a = l + (r - l)(tanh(u) + 1)/2) and/or softplus scale
# ---------------------------------------------------------------------------------------------


def _squash_np(u, low, high):
    return low + (high - low) * (np.tanh(u) + 1.0) / 2.0


def _squashed_log_density_np(a, loc, std, low, high):
    """log p(a) of a = f(u), u ~ N(loc, std^2), by change of variables in float64 (for scipy's quad)."""
    x = 2.0 * (a - low) / (high - low) - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):  # -inf/nan where a rounds onto a bound
        u = np.arctanh(x)
        log_du_da = -np.log((high - low) / 2.0) - np.log((1.0 - x) * (1.0 + x))
        return stats.norm.logpdf(u, loc, std) + log_du_da


def _squashed_entropy_quad(loc, std, low, high):
    """-int p(a) log p(a) da over (low, high), split at the images of loc + k std so that quad finds
    the mass however close to a bound it sits."""
    f = lambda a: -math.exp(lp) * lp if np.isfinite(lp := _squashed_log_density_np(a, loc, std, low, high)) else 0.0
    points = sorted({float(_squash_np(loc + k * std, low, high)) for k in np.arange(-8, 8.5, 0.5)} - {low, high})
    with warnings.catch_warnings():
        # A wide std piles mass within 1e-8 of a bound, which quad flags; its value still agrees
        # with the same entropy integrated in u (checked: to 1e-12 for these cases).
        warnings.simplefilter("ignore", integrate.IntegrationWarning)
        val, _ = integrate.quad(f, low, high, points=points, limit=1000, epsabs=1e-12, epsrel=1e-10)
    return val


SQUASH_CASES = [(0.0, 0.3), (0.5, 1.0), (-1.0, 0.694), (2.0, 1.5), (-0.3, 0.05)]


@pytest.mark.parametrize("bounds", [(-0.4, 0.4), (-3.0, 1.0)])
@pytest.mark.parametrize("loc,std", SQUASH_CASES)
def test_squashed_entropy_vs_quadrature_in_action_space(bounds, loc, std):
    low, high = bounds
    family = _family("gaussian", Box((low,), (high,)), tanh_squash=True)
    got = float(family.entropy(_jnp({"loc": [loc], "log_scale": [math.log(std)]})))
    ref = _squashed_entropy_quad(loc, std, low, high)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    # Not the entropy of u: the squash moves it by E[log|da/du|] (by far more than the tolerance here).
    assert abs(got - stats.norm.entropy(loc, std)) > 0.05


def test_squashed_entropy_sums_over_dimensions_and_batches():
    low, high = (-0.4, -3.0, 0.0), (0.4, 1.0, 5.0)
    family = _family("gaussian", Box(low, high), tanh_squash=True, gaussian_scale="softplus")
    loc = np.array([[0.0, 2.0, -1.0], [0.5, -0.3, 0.1]])
    raw = np.array([[-1.0, 1.2, 0.0], [0.3, -3.0, 2.0]])
    std = _softplus(raw) + 1e-3
    got = np.asarray(family.entropy(_jnp({"loc": loc, "scale_raw": raw})))
    ref = [sum(_squashed_entropy_quad(loc[b, i], std[b, i], low[i], high[i]) for i in range(3)) for b in range(2)]
    assert got.shape == (2,)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)


def test_squashed_log_prob_is_the_change_of_variables_density_and_finite_far_out():
    low, high = np.array([-3.0, -0.4]), np.array([1.0, 0.4])
    family = _family("gaussian", Box(tuple(low), tuple(high)), tanh_squash=True)
    loc, log_scale = np.array([0.4, -1.0]), np.array([0.2, -0.5])
    u = np.array([[0.3, -0.7], [12.0, -12.0], [-15.0, 9.0], [0.0, 0.0]])
    got = np.asarray(family.log_prob(_jnp({"loc": loc, "log_scale": log_scale}), jnp.asarray(u, jnp.float32)))
    # log|da/du| = log((r - l)/2) + log(1 - tanh(u)^2) = log((r - l)/2) - 2 log cosh(u), in float64.
    log_det = np.log((high - low) / 2.0) - 2.0 * np.log(np.cosh(u))
    ref = (stats.norm.logpdf(u, loc, np.exp(log_scale)) - log_det).sum(-1)
    assert np.all(np.isfinite(got))  # float32 tanh(12)^2 is 1: a naive log(1 - tanh^2) is -inf
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-3)


def test_squashed_log_prob_and_entropy_agree_by_monte_carlo():
    family = _family("gaussian", Box((-3.0, -0.4), (1.0, 0.4)), tanh_squash=True, gaussian_scale="softplus")
    params = {"loc": np.array([1.5, -0.2]), "scale_raw": np.array([0.8, -0.5])}
    u = D.sample(family, _broadcast(params, MC_SAMPLES), jax.random.PRNGKey(7))
    neg_log_p = -np.asarray(family.log_prob(_broadcast(params, MC_SAMPLES), u), np.float64)
    _assert_mc(neg_log_p, float(family.entropy(_jnp(params))))


def test_squashed_env_action_is_the_affine_tanh_map_inside_the_box():
    low, high = (-3.0, -0.4, 2.0), (1.0, 0.4, 2.5)
    rng = np.random.default_rng(3)
    u = np.concatenate([rng.normal(scale=4.0, size=(200, 3)), [[30.0, -30.0, 0.0]]]).astype(np.float32)
    for clip_actions in (True, False):  # clip_actions is moot once squashed
        family = _family("gaussian", Box(low, high), tanh_squash=True, clip_actions=clip_actions)
        a = np.asarray(family.env_action(jnp.asarray(u)))
        assert np.all(a >= np.float32(low)) and np.all(a <= np.float32(high))  # the bounds as float32 holds them
        np.testing.assert_allclose(a, _squash_np(u.astype(np.float64), np.array(low), np.array(high)), atol=1e-6)
        np.testing.assert_allclose(a[-1], [1.0, -0.4, 2.25], atol=1e-6)
        params = _jnp({"loc": [0.7, -2.0, 0.1], "log_scale": [0.0, 0.0, 0.0]})
        np.testing.assert_allclose(
            np.asarray(family.env_action(family.deterministic(params))),
            _squash_np(np.array([0.7, -2.0, 0.1]), np.array(low), np.array(high)),
            atol=1e-6,
        )


def test_softplus_scale_params_std_log_prob_and_entropy():
    family = _family("gaussian", Box(G_LOW, G_HIGH), gaussian_scale="softplus")
    assert family.param_shapes() == {"loc": (3,), "scale_raw": (3,)}
    assert _family("gaussian", Box(G_LOW, G_HIGH)).param_shapes() == {"loc": (3,), "log_scale": (3,)}
    raw = np.array([-8.0, 0.0, 2.5])
    std = np.logaddexp(0.0, raw) + 1e-3
    params = _jnp({"loc": [0.3, -0.5, 1.1], "scale_raw": raw})
    np.testing.assert_allclose(np.asarray(family.stddev(params)), std, rtol=1e-6)
    np.testing.assert_allclose(float(family.stddev(_jnp({"loc": [0.0], "scale_raw": [0.0]}))[0]), 0.6941472, rtol=1e-6)
    x = np.array([0.1, 0.2, -0.4])
    np.testing.assert_allclose(
        float(family.log_prob(params, jnp.asarray(x, jnp.float32))),
        stats.norm.logpdf(x, [0.3, -0.5, 1.1], std).sum(),
        rtol=1e-5,
    )
    np.testing.assert_allclose(float(family.entropy(params)), stats.norm.entropy(scale=std).sum(), rtol=1e-5)


@pytest.mark.parametrize("tanh_squash", [False, True])
def test_softplus_kl_is_the_gaussian_closed_form_in_u(tanh_squash):
    family = _family("gaussian", Box(G_LOW, G_HIGH), gaussian_scale="softplus", tanh_squash=tanh_squash)
    p = {"loc": np.array([0.3, -0.5, 1.1]), "scale_raw": np.array([-0.4, 0.2, -1.0])}
    q = {"loc": np.array([-0.2, 0.4, 0.9]), "scale_raw": np.array([0.3, -0.6, -2.0])}
    sp, sq = _softplus(p["scale_raw"]) + 1e-3, _softplus(q["scale_raw"]) + 1e-3
    # KL(N(mp, sp^2) || N(mq, sq^2)) = log(sq/sp) + (sp^2 + (mp - mq)^2) / (2 sq^2) - 1/2, per dimension;
    # the squash is a bijection, so KL between the squashed distributions is the same.
    ref = np.sum(np.log(sq / sp) + (sp**2 + (p["loc"] - q["loc"]) ** 2) / (2 * sq**2) - 0.5)
    np.testing.assert_allclose(float(D.kl(family, _jnp(p), _jnp(q))), ref, rtol=1e-5)
    # ... and the Monte-Carlo KL from the family's own (squashed, if so) log-probabilities agrees.
    u = D.sample(family, _broadcast(p, MC_SAMPLES), jax.random.PRNGKey(2))
    llr = np.asarray(
        family.log_prob(_broadcast(p, MC_SAMPLES), u) - family.log_prob(_broadcast(q, MC_SAMPLES), u), np.float64
    )
    _assert_mc(llr, ref)


def test_config_rejects_an_unknown_gaussian_scale():
    with pytest.raises(ConfigError, match="gaussian_scale='tanh' is not known; allowed: exp, softplus"):
        PPOConfig(gaussian_scale="tanh").validate()
    with pytest.raises(ConfigError, match="tanh_squash"):
        PPOConfig(tanh_squash="yes").validate()


# ---------------------------------------------------------------------------------------------
# Beta on [l, r], alpha = softplus(z) + 1
# ---------------------------------------------------------------------------------------------

B_LOW, B_HIGH = (-1.5, -5.0), (1.5, 5.0)
B_P = {"alpha_raw": np.array([0.7, -1.2]), "beta_raw": np.array([1.5, 0.3])}
B_Q = {"alpha_raw": np.array([-0.5, 2.0]), "beta_raw": np.array([-1.0, 0.1])}


@pytest.fixture(scope="module")
def beta():
    return _family("beta", Box(B_LOW, B_HIGH))


def _beta_ab(params):
    return _softplus(params["alpha_raw"]) + 1.0, _softplus(params["beta_raw"]) + 1.0


def _beta_scipy(params):
    a, b = _beta_ab(params)
    low, high = np.asarray(B_LOW), np.asarray(B_HIGH)
    return stats.beta(a, b, loc=low, scale=high - low)


def test_beta_log_prob_and_entropy_vs_scipy(beta):
    rng = np.random.default_rng(2)
    alpha_raw = rng.normal(size=(4, 3, 2))
    beta_raw = rng.normal(size=(4, 3, 2))
    low, high = np.asarray(B_LOW), np.asarray(B_HIGH)
    x = low + (high - low) * rng.uniform(0.02, 0.98, size=(4, 3, 2))
    params = _jnp({"alpha_raw": alpha_raw, "beta_raw": beta_raw})
    a, b = _softplus(alpha_raw) + 1.0, _softplus(beta_raw) + 1.0
    got = np.asarray(beta.log_prob(params, jnp.asarray(x, jnp.float32)))
    ref = stats.beta.logpdf(x, a, b, loc=low, scale=high - low).sum(-1)
    assert got.shape == (4, 3)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)

    got_h = np.asarray(beta.entropy(params))
    ref_h = stats.beta.entropy(a, b, loc=low, scale=high - low).sum(-1)
    assert got_h.shape == (4, 3)
    np.testing.assert_allclose(got_h, ref_h, rtol=1e-4, atol=1e-4)


def _beta_kl_quad(p, q):
    ap, bp = _beta_ab(p)
    aq, bq = _beta_ab(q)
    total = 0.0
    for i in range(len(ap)):
        low, width = B_LOW[i], B_HIGH[i] - B_LOW[i]

        def f(x, i=i):
            dens = stats.beta.pdf(x, ap[i], bp[i], loc=low, scale=width)
            if dens == 0.0:
                return 0.0
            return dens * (
                stats.beta.logpdf(x, ap[i], bp[i], loc=low, scale=width)
                - stats.beta.logpdf(x, aq[i], bq[i], loc=low, scale=width)
            )

        val, _ = integrate.quad(f, B_LOW[i], B_HIGH[i], limit=200, epsabs=1e-11)
        total += val
    return total


def test_beta_kl_both_directions_vs_quadrature(beta):
    ref_pq, ref_qp = _beta_kl_quad(B_P, B_Q), _beta_kl_quad(B_Q, B_P)
    assert abs(ref_pq - ref_qp) > 0.05
    got_pq = float(D.kl(beta, _jnp(B_P), _jnp(B_Q)))
    got_qp = float(D.kl(beta, _jnp(B_Q), _jnp(B_P)))
    np.testing.assert_allclose(got_pq, ref_pq, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got_qp, ref_qp, rtol=1e-4, atol=1e-5)
    assert abs(got_pq - got_qp) > 0.05


def test_beta_samples_in_bounds_and_kl_vs_monte_carlo(beta):
    key = jax.random.PRNGKey(3)
    x = np.asarray(D.sample(beta, _broadcast(B_P, MC_SAMPLES), key), np.float64)
    assert x.shape == (MC_SAMPLES, 2)
    assert np.all(x >= np.asarray(B_LOW)) and np.all(x <= np.asarray(B_HIGH))
    p = _beta_scipy(B_P)
    np.testing.assert_allclose(x.mean(0), p.mean(), atol=5 * p.std().max() / math.sqrt(MC_SAMPLES))
    # evaluate at interior points only (a float32 sample could in principle round onto a bound)
    low, high = np.asarray(B_LOW), np.asarray(B_HIGH)
    x = np.clip(x, low + 1e-9 * (high - low), high - 1e-9 * (high - low))
    llr = (p.logpdf(x) - _beta_scipy(B_Q).logpdf(x)).sum(-1)
    _assert_mc(llr, float(D.kl(beta, _jnp(B_P), _jnp(B_Q))))


def test_beta_log_prob_finite_at_the_bounds(beta):
    params = _jnp(B_P)
    at_low = float(beta.log_prob(params, jnp.asarray(B_LOW, jnp.float32)))
    at_high = float(beta.log_prob(params, jnp.asarray(B_HIGH, jnp.float32)))
    assert np.isfinite(at_low) and np.isfinite(at_high)
    # the value is that of the density at the clipped unit coordinate BETA_EPS / 1 - BETA_EPS
    a, b = _beta_ab(B_P)
    log_width = np.log(np.asarray(B_HIGH) - np.asarray(B_LOW)).sum()
    eps = D.BETA_EPS
    ref_low = stats.beta.logpdf(eps, a, b).sum() - log_width
    ref_high = stats.beta.logpdf(1 - eps, a, b).sum() - log_width
    np.testing.assert_allclose(at_low, ref_low, rtol=2e-3)
    np.testing.assert_allclose(at_high, ref_high, rtol=2e-3)
    # mixed: one coordinate on a bound, one inside
    mixed = float(beta.log_prob(params, jnp.asarray([B_LOW[0], 0.0], jnp.float32)))
    assert np.isfinite(mixed)


def test_beta_bias_minus_four_is_near_uniform(beta):
    fill = D.initial_fill(beta, PPOConfig(policy="beta", beta_bias_init=-4.0))
    params = {k: jnp.full(shape, fill[k], jnp.float32) for k, shape in beta.param_shapes().items()}
    alpha, b = (np.asarray(c) for c in beta.concentrations(params))
    expected = math.log1p(math.exp(-4.0)) + 1.0
    assert abs(expected - 1.018) < 5e-4
    np.testing.assert_allclose(alpha, expected, rtol=1e-6)
    np.testing.assert_allclose(b, expected, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# Softmax (categorical)
# ---------------------------------------------------------------------------------------------

S_P = {"logits": np.array([0.5, -1.0, 2.0, 0.1, -0.3])}
S_Q = {"logits": np.array([-0.2, 0.8, 0.0, 1.5, -2.0])}


@pytest.fixture(scope="module")
def softmax():
    return _family("softmax", Discrete(5))


def _cat_kl(lp, lq):
    lp, lq = _log_softmax(lp), _log_softmax(lq)
    return float(np.sum(np.exp(lp) * (lp - lq), axis=-1).sum())


def test_softmax_log_prob_and_entropy_vs_numpy(softmax):
    rng = np.random.default_rng(4)
    logits = rng.normal(scale=1.5, size=(3, 4, 5))
    a = rng.integers(0, 5, size=(3, 4))
    params = _jnp({"logits": logits})
    logp = _log_softmax(logits)
    got = np.asarray(softmax.log_prob(params, jnp.asarray(a)))
    ref = np.take_along_axis(logp, a[..., None], axis=-1)[..., 0]
    assert got.shape == (3, 4)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    got_h = np.asarray(softmax.entropy(params))
    ref_h = -np.sum(np.exp(logp) * logp, axis=-1)
    np.testing.assert_allclose(got_h, ref_h, rtol=1e-5, atol=1e-5)


def test_softmax_kl_both_directions_exact(softmax):
    ref_pq, ref_qp = _cat_kl(S_P["logits"], S_Q["logits"]), _cat_kl(S_Q["logits"], S_P["logits"])
    assert abs(ref_pq - ref_qp) > 0.05
    np.testing.assert_allclose(float(D.kl(softmax, _jnp(S_P), _jnp(S_Q))), ref_pq, rtol=1e-5)
    np.testing.assert_allclose(float(D.kl(softmax, _jnp(S_Q), _jnp(S_P))), ref_qp, rtol=1e-5)


def test_softmax_kl_vs_monte_carlo(softmax):
    a = np.asarray(D.sample(softmax, _broadcast(S_P, MC_SAMPLES), jax.random.PRNGKey(5)))
    assert a.shape == (MC_SAMPLES,) and a.min() >= 0 and a.max() <= 4
    lp, lq = _log_softmax(S_P["logits"]), _log_softmax(S_Q["logits"])
    freq = np.bincount(a, minlength=5) / MC_SAMPLES
    np.testing.assert_allclose(freq, np.exp(lp), atol=5e-3)
    _assert_mc(lp[a] - lq[a], float(D.kl(softmax, _jnp(S_P), _jnp(S_Q))))


@pytest.mark.parametrize("k", [2, 10, 37])
def test_softmax_draws_the_same_arms_with_absent_arms_appended(k):
    """A k-arm softmax and its logits padded to 100 arms with the absent arms' logit draw the same
    arm for every sample of a batch: what lets a k-arm bandit inside a program of 100 arms act
    as it does alone (ppo_jax.study.sweep). It rests on JAX's PRNG giving arm j's noise for
    sample i the same place in the stream whatever the arm count, which this checks."""
    from envs.bandits import ABSENT_LOGIT

    logits = np.random.default_rng(k).normal(size=(64, k)).astype(np.float32)
    padded = np.concatenate([logits, np.full((64, 100 - k), ABSENT_LOGIT, np.float32)], axis=1)
    small, large = _family("softmax", Discrete(k)), _family("softmax", Discrete(100))
    for seed in range(3):
        key = jax.random.key(seed)
        alone = np.asarray(small.sample({"logits": jnp.asarray(logits)}, key))
        inside = np.asarray(large.sample({"logits": jnp.asarray(padded)}, key))
        np.testing.assert_array_equal(alone, inside)
        assert len(np.unique(alone)) > 1


# ---------------------------------------------------------------------------------------------
# Discretized (independent categorical per dimension over a uniform grid)
# ---------------------------------------------------------------------------------------------

DZ_LOW, DZ_HIGH, DZ_BINS = (-1.5, -1.0), (1.5, 3.0), 6
_rng = np.random.default_rng(6)
DZ_P = {"logits": _rng.normal(scale=1.2, size=(2, DZ_BINS))}
DZ_Q = {"logits": _rng.normal(scale=1.2, size=(2, DZ_BINS))}


@pytest.fixture(scope="module")
def discretized():
    return _family("discretized", Box(DZ_LOW, DZ_HIGH), discrete_bins=DZ_BINS)


def test_discretized_log_prob_and_entropy_vs_numpy(discretized):
    rng = np.random.default_rng(7)
    logits = rng.normal(scale=1.5, size=(3, 4, 2, DZ_BINS))
    a = rng.integers(0, DZ_BINS, size=(3, 4, 2))
    params = _jnp({"logits": logits})
    logp = _log_softmax(logits)
    got = np.asarray(discretized.log_prob(params, jnp.asarray(a)))
    ref = np.take_along_axis(logp, a[..., None], axis=-1)[..., 0].sum(-1)
    assert got.shape == (3, 4)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    got_h = np.asarray(discretized.entropy(params))
    ref_h = -np.sum(np.exp(logp) * logp, axis=(-1, -2))
    assert got_h.shape == (3, 4)
    np.testing.assert_allclose(got_h, ref_h, rtol=1e-5, atol=1e-5)


def test_discretized_kl_both_directions_exact(discretized):
    ref_pq, ref_qp = _cat_kl(DZ_P["logits"], DZ_Q["logits"]), _cat_kl(DZ_Q["logits"], DZ_P["logits"])
    assert abs(ref_pq - ref_qp) > 0.05
    got_pq = float(D.kl(discretized, _jnp(DZ_P), _jnp(DZ_Q)))
    got_qp = float(D.kl(discretized, _jnp(DZ_Q), _jnp(DZ_P)))
    np.testing.assert_allclose(got_pq, ref_pq, rtol=1e-5)
    np.testing.assert_allclose(got_qp, ref_qp, rtol=1e-5)


def test_discretized_kl_vs_monte_carlo(discretized):
    a = np.asarray(D.sample(discretized, _broadcast(DZ_P, MC_SAMPLES), jax.random.PRNGKey(8)))
    assert a.shape == (MC_SAMPLES, 2) and a.min() >= 0 and a.max() < DZ_BINS
    lp, lq = _log_softmax(DZ_P["logits"]), _log_softmax(DZ_Q["logits"])
    dims = np.arange(2)
    llr = (lp[dims, a] - lq[dims, a]).sum(-1)
    _assert_mc(llr, float(D.kl(discretized, _jnp(DZ_P), _jnp(DZ_Q))))


def test_discretized_paper_grid_and_env_action():
    fam = _family("discretized", Box((-1.5,), (1.5,)), discrete_bins=31)
    grid = np.asarray(fam.grid)
    assert grid.shape == (1, 31)
    np.testing.assert_allclose(np.diff(grid[0]), 0.1, atol=1e-6)
    np.testing.assert_allclose(grid[0], -1.5 + 0.1 * np.arange(31), atol=1e-6)
    idx = jnp.asarray([[0], [15], [30], [7]])
    np.testing.assert_allclose(np.asarray(fam.env_action(idx))[:, 0], [-1.5, 0.0, 1.5, -0.8], atol=1e-6)


def test_discretized_env_action_per_dimension(discretized):
    # grid per dim: linspace(low_d, high_d, 6)
    ref_grid = np.stack([np.linspace(lo, hi, DZ_BINS) for lo, hi in zip(DZ_LOW, DZ_HIGH)])
    np.testing.assert_allclose(np.asarray(discretized.grid), ref_grid, atol=1e-6)
    idx = np.array([[0, 5], [5, 0], [2, 3]])
    got = np.asarray(discretized.env_action(jnp.asarray(idx)))
    ref = np.stack([ref_grid[0, idx[:, 0]], ref_grid[1, idx[:, 1]]], axis=-1)
    np.testing.assert_allclose(got, ref, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# make_family validation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["beta", "gaussian", "discretized"])
def test_continuous_family_on_discrete_space_is_config_error(policy):
    with pytest.raises(ConfigError):
        D.make_family(PPOConfig(policy=policy), Discrete(5))


def test_softmax_on_box_is_config_error():
    with pytest.raises(ConfigError):
        D.make_family(PPOConfig(policy="softmax"), Box((-1.0,), (1.0,)))


def test_make_family_types():
    assert isinstance(D.make_family(PPOConfig(policy="softmax"), Discrete(5)), D.Softmax)
    box = Box((-1.0,), (1.0,))
    assert isinstance(D.make_family(PPOConfig(policy="gaussian"), box), D.Gaussian)
    assert isinstance(D.make_family(PPOConfig(policy="beta"), box), D.Beta)
    fam = D.make_family(PPOConfig(policy="discretized", discrete_bins=31), box)
    assert isinstance(fam, D.Discretized) and fam.bins == 31


# ---- several families in one program ------------------------------------------------------------


def test_chosen_acts_as_the_family_its_code_names_and_gives_the_others_zero_gradients():
    from ppo_jax.core.config import choice_index

    space = Box((-1.5, -1.0), (1.5, 2.0))
    families = D.make_families(
        PPOConfig(beta_bias_init=-1.0, discrete_bins=7), space, ("gaussian", "beta", "discretized")
    )
    assert [f.name for f in families] == ["gaussian", "beta", "discretized"]
    shapes = D.union_shapes(families)
    assert shapes == {"loc": (2,), "log_scale": (2,), "alpha_raw": (2,), "beta_raw": (2,), "logits": (2, 7)}
    rng = np.random.default_rng(0)
    p, q = ({k: jnp.asarray(rng.normal(size=(5, *s)), jnp.float32) for k, s in shapes.items()} for _ in range(2))
    key = jax.random.key(4)
    for family in families:
        own = set(family.param_shapes())
        chosen = D.chosen(families, jnp.int32(choice_index("policy", family.name)))
        sample = chosen.sample(p, key)
        assert sorted(sample) == ["beta", "discretized", "gaussian"]
        np.testing.assert_array_equal(sample[family.name], family.sample(p, key))  # the key it draws with alone
        for got, alone in (
            (chosen.env_action(sample), family.env_action(sample[family.name])),
            (chosen.env_action(chosen.deterministic(p)), family.env_action(family.deterministic(p))),
            (chosen.log_prob(q, sample), family.log_prob(q, sample[family.name])),
            (chosen.entropy(p), family.entropy(p)),
            (D.kl(chosen, p, q), D.kl(family, p, q)),
        ):
            np.testing.assert_array_equal(got, alone)

        def loss(params, view):
            return jnp.sum(
                view.log_prob(params, sample if view is chosen else sample[family.name]) + view.entropy(params)
            )

        grads = jax.grad(loss)(p, chosen)
        own_grads = jax.grad(loss)({k: p[k] for k in own}, family)
        for name, grad in grads.items():
            if name in own:
                np.testing.assert_array_equal(grad, own_grads[name])
            else:
                np.testing.assert_array_equal(grad, 0.0)
    assert D.chosen(families[:1], None) is families[0]  # one family: fixed at trace time
    with pytest.raises(ValueError, match="needs each run's code"):
        D.chosen(families, None)


def test_every_policy_of_the_config_has_its_family_in_its_order():
    from ppo_jax.core.config import CONTINUOUS_POLICIES, POLICIES

    assert tuple(D.FAMILIES) == POLICIES
    box = Box((-1.0,), (1.0,))
    for name in CONTINUOUS_POLICIES:
        family = D.make_family(PPOConfig(policy=name), box)
        assert type(family) is D.FAMILIES[name] and family.name == name

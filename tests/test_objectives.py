"""Surrogate objectives against the paper's per-sample gradient weighting (appendix, "Gradients
interpreted as weighting of examples"), plus clip_fraction and value_loss on hand-computed numbers.

grad L = E_old[ w(x) r(x) A(x) grad log pi_theta(x) ] with
    none:        w = 1
    clip:        w = 1{r in (1-eps, 1+eps) or sign(r-1) != sign(A)}
    kl-reverse:  w = 1 - (beta/A) log(pi_theta/pi_old)
    kl-forward:  w = 1 + (beta/A) (pi_old/pi_theta - 1)
The losses are the negated objectives, so their gradients carry the opposite sign.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core import distributions as D
from ppo_jax.core import objectives as O
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.spaces import Discrete

EPS = 0.2
BETA = 0.7


# ---------------------------------------------------------------------------------------------
# clip / none: d loss / d log_ratio_i = -(1/B) w_i r_i A_i
# ---------------------------------------------------------------------------------------------

# (ratio, advantage, clip weight)
CASES = [
    (1.05, 0.7, 1.0),  # inside the trust region, A > 0
    (0.90, -0.5, 1.0),  # inside, A < 0
    (1.50, 1.3, 0.0),  # above, A > 0: clipped, no gradient
    (1.40, -0.8, 1.0),  # above, A < 0: sign(r-1) != sign(A), gradient kept
    (0.60, 0.9, 1.0),  # below, A > 0: gradient kept
    (0.70, -1.1, 0.0),  # below, A < 0: clipped, no gradient
]
RATIO = np.array([c[0] for c in CASES])
ADV = np.array([c[1] for c in CASES])
CLIP_W = np.array([c[2] for c in CASES])


def _grad_wrt_log_ratio(objective: str, log_ratio: np.ndarray, adv: np.ndarray) -> np.ndarray:
    zeros = jnp.zeros(len(adv), jnp.float32)

    def loss(lr):
        inputs = O.SurrogateInputs(lr, jnp.asarray(adv, jnp.float32), zeros, zeros)
        return O.surrogate_loss(objective, inputs, jnp.float32(EPS), jnp.float32(BETA))

    return np.asarray(jax.grad(loss)(jnp.asarray(log_ratio, jnp.float32)))


@pytest.mark.parametrize("objective, weights", [("none", np.ones(len(CASES))), ("clip", CLIP_W)])
def test_per_sample_gradient_weighting_clip_and_none(objective, weights):
    got = _grad_wrt_log_ratio(objective, np.log(RATIO), ADV)
    expected = -(1.0 / len(CASES)) * weights * RATIO * ADV
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-7)


def test_clip_loss_value():
    zeros = jnp.zeros(len(CASES))
    inputs = O.SurrogateInputs(jnp.asarray(np.log(RATIO), jnp.float32), jnp.asarray(ADV, jnp.float32), zeros, zeros)
    got = float(O.surrogate_loss("clip", inputs, jnp.float32(EPS), jnp.float32(BETA)))
    clipped = np.clip(RATIO, 1 - EPS, 1 + EPS)
    expected = -np.mean(np.minimum(RATIO * ADV, clipped * ADV))
    np.testing.assert_allclose(got, expected, rtol=1e-5)


@pytest.mark.parametrize(
    "objective, forward_coef, reverse_coef",
    [("kl-forward", BETA, 0.0), ("kl-reverse", 0.0, BETA), ("none", 0.0, 0.0), ("clip", 0.0, 0.0)],
)
def test_kl_inputs_are_used_in_the_right_direction(objective, forward_coef, reverse_coef):
    """d loss / d kl_old_new_i = beta/B only for kl-forward, d loss / d kl_new_old_i only for kl-reverse."""
    b = 4
    lr = jnp.asarray([0.1, -0.2, 0.05, 0.3], jnp.float32)
    adv = jnp.asarray([1.0, -0.5, 0.3, 0.8], jnp.float32)

    def loss(kl_fwd, kl_rev):
        return O.surrogate_loss(
            objective, O.SurrogateInputs(lr, adv, kl_fwd, kl_rev), jnp.float32(EPS), jnp.float32(BETA)
        )

    kl0 = jnp.asarray([0.2, 0.1, 0.4, 0.3], jnp.float32)
    g_fwd, g_rev = jax.grad(loss, argnums=(0, 1))(kl0, kl0 * 1.5)
    np.testing.assert_allclose(np.asarray(g_fwd), forward_coef / b, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.asarray(g_rev), reverse_coef / b, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# All four objectives through a softmax policy over K arms, on an exact-expectation minibatch
# ---------------------------------------------------------------------------------------------

K = 4
PI_OLD = np.array([1.0, 2.0, 3.0, 2.0]) / 8.0
ARMS = np.array([0, 1, 1, 2, 2, 2, 3, 3])  # each arm exactly as often as pi_old says
# advantages (nonzero: the table divides by A); the ratio per arm at THETA is [1.58, 0.71, 1.06, 0.91]
ADVANTAGES = np.array([1.0, 0.8, -0.6, 0.5, -1.2, 0.9, -0.4, 1.1])
THETA_OLD = np.log(PI_OLD)
THETA = THETA_OLD + np.array([0.45, -0.35, 0.05, -0.1])


@pytest.fixture(scope="module")
def family():
    return D.make_family(PPOConfig(policy="softmax"), Discrete(K))


def _project_grad(family, objective: str, theta: np.ndarray) -> np.ndarray:
    """jax.grad of the project's policy loss, assembled as ppo_jax/core/train.py `_loss` does
    (without advantage normalisation), w.r.t. the logits theta shared by all samples."""
    b = len(ARMS)
    old = {"logits": jnp.broadcast_to(jnp.asarray(THETA_OLD, jnp.float32), (b, K))}
    old_log_prob = jnp.asarray(np.log(PI_OLD[ARMS]), jnp.float32)
    samples = jnp.asarray(ARMS)
    adv = jnp.asarray(ADVANTAGES, jnp.float32)

    def loss(th):
        new = {"logits": jnp.broadcast_to(th, (b, K))}
        inputs = O.SurrogateInputs(
            log_ratio=family.log_prob(new, samples) - old_log_prob,
            advantages=adv,
            kl_old_new=D.kl(family, old, new),
            kl_new_old=D.kl(family, new, old),
        )
        return O.surrogate_loss(objective, inputs, jnp.float32(EPS), jnp.float32(BETA))

    return np.asarray(jax.grad(loss)(jnp.asarray(theta, jnp.float32)), np.float64)


def _table_grad(objective: str, theta: np.ndarray) -> np.ndarray:
    """-mean_i[w_i r_i A_i grad log pi_theta(x_i)] with the paper's weights, in float64 NumPy."""
    pi = np.exp(theta - np.logaddexp.reduce(theta))
    r = pi[ARMS] / PI_OLD[ARMS]
    a = ADVANTAGES
    if objective == "none":
        w = np.ones_like(a)
    elif objective == "clip":
        inside = (r > 1 - EPS) & (r < 1 + EPS)
        w = (inside | (np.sign(r - 1) != np.sign(a))).astype(float)
    elif objective == "kl-reverse":
        w = 1.0 - (BETA / a) * np.log(r)
    elif objective == "kl-forward":
        w = 1.0 + (BETA / a) * (PI_OLD[ARMS] / pi[ARMS] - 1.0)
    else:
        raise ValueError(objective)
    score = np.eye(K)[ARMS] - pi[None, :]  # grad_theta log softmax(theta)[x]
    return -np.mean((w * r * a)[:, None] * score, axis=0)


def test_batch_is_an_exact_expectation_and_covers_clip_cases():
    np.testing.assert_allclose(np.bincount(ARMS, minlength=K) / len(ARMS), PI_OLD)
    pi = np.exp(THETA) / np.exp(THETA).sum()
    r = pi / PI_OLD
    assert r[0] > 1 + EPS and r[1] < 1 - EPS and abs(r[2] - 1) < EPS and abs(r[3] - 1) < EPS
    assert not np.allclose(THETA, THETA_OLD)


@pytest.mark.parametrize("objective", ["none", "clip", "kl-reverse", "kl-forward"])
def test_softmax_gradient_matches_paper_weighting(family, objective):
    got = _project_grad(family, objective, THETA)
    expected = _table_grad(objective, THETA)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)


def test_forward_and_reverse_gradients_differ(family):
    fwd = _project_grad(family, "kl-forward", THETA)
    rev = _project_grad(family, "kl-reverse", THETA)
    # the references differ by much more than the tolerance used above, so a swap would fail
    ref_diff = _table_grad("kl-forward", THETA) - _table_grad("kl-reverse", THETA)
    assert np.abs(ref_diff).max() > 3e-3  # second order in theta - theta_old, still 1000x the atol
    assert np.abs(fwd - rev).max() > 3e-3
    np.testing.assert_allclose(fwd - rev, ref_diff, rtol=1e-3, atol=1e-5)


def test_kl_objectives_reduce_to_unregularised_at_theta_old(family):
    """At theta = theta_old both KL gradients vanish, so all weights are 1 (the table's normalisation)."""
    none = _project_grad(family, "none", THETA_OLD)
    for objective in ("kl-forward", "kl-reverse", "clip"):
        np.testing.assert_allclose(_project_grad(family, objective, THETA_OLD), none, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# clip_fraction and value_loss
# ---------------------------------------------------------------------------------------------


def test_clip_fraction_known_vector():
    ratios = np.array([1.0, 1.1, 1.25, 0.7, 0.85, 1.5, 0.95, 0.5])  # outside (0.8, 1.2): 1.25, 0.7, 1.5, 0.5
    got = float(O.clip_fraction(jnp.asarray(np.log(ratios), jnp.float32), jnp.float32(0.2)))
    assert got == pytest.approx(0.5, abs=1e-7)
    got = float(O.clip_fraction(jnp.asarray(np.log(ratios), jnp.float32), jnp.float32(0.4)))
    assert got == pytest.approx(2 / 8, abs=1e-7)  # only 1.5 and 0.5


VALUES = np.array([1.0, 2.0, -0.5, 0.3])
OLD_VALUES = np.array([0.9, 2.5, -0.5, 0.0])
RETURNS = np.array([1.5, 1.0, 0.5, 0.0])


def test_value_loss_unclipped():
    # squared errors: 0.25, 1.0, 1.0, 0.09 -> mean 0.585 -> times 0.5
    got = float(O.value_loss(jnp.asarray(VALUES), jnp.asarray(OLD_VALUES), jnp.asarray(RETURNS), False, 0.2))
    assert got == pytest.approx(0.2925, rel=1e-6)


def test_value_loss_clipped():
    # clipped predictions: 1.0 (inside), 2.3, -0.5, 0.2; their squared errors 0.25, 1.69, 1.0, 0.04
    # pessimistic max with the unclipped 0.25, 1.0, 1.0, 0.09: 0.25, 1.69, 1.0, 0.09 -> mean 0.7575 -> times 0.5
    got = float(O.value_loss(jnp.asarray(VALUES), jnp.asarray(OLD_VALUES), jnp.asarray(RETURNS), True, 0.2))
    assert got == pytest.approx(0.37875, rel=1e-6)


def test_every_objective_of_the_config_has_its_surrogate_in_its_order():
    from ppo_jax.core.config import OBJECTIVES

    assert tuple(O.SURROGATES) == OBJECTIVES

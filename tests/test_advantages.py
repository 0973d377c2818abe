"""GAE against a plain NumPy double loop, bootstrapping at truncation vs termination on hand-computed
numbers, the batch-mean baseline and advantage normalisation."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core import advantages as adv

T, N = 7, 3
GAMMA, LAMBDA = 0.9, 0.8


def _gae_reference(rewards, values, next_values, terminated, truncated, gamma, lam):
    """The GAE definition, written out with Python loops over envs and (backwards) over time."""
    t_len, n = rewards.shape
    a = np.zeros((t_len, n))
    for j in range(n):
        following = 0.0  # A_{t+1}; zero past the end of the rollout
        for t in reversed(range(t_len)):
            term = 1.0 if terminated[t, j] else 0.0
            done = 1.0 if (terminated[t, j] or truncated[t, j]) else 0.0
            delta = rewards[t, j] + gamma * (1.0 - term) * next_values[t, j] - values[t, j]
            following = delta + gamma * lam * (1.0 - done) * following
            a[t, j] = following
    return a, a + values


def _random_rollout():
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(T, N))
    values = rng.normal(size=(T, N))
    next_values = rng.normal(size=(T, N))
    terminated = np.zeros((T, N), bool)
    truncated = np.zeros((T, N), bool)
    terminated[2, 0] = True
    terminated[5, 1] = True
    truncated[3, 2] = True
    truncated[6, 0] = True
    terminated[1, 2] = truncated[1, 2] = True  # both flags at once: no bootstrap, recursion stops
    return rewards, values, next_values, terminated, truncated


@pytest.mark.parametrize("short_recursion", [0, adv.SHORT_RECURSION])
def test_gae_matches_numpy_loop(short_recursion, monkeypatch):
    """Both ways `gae` runs its recursion: as a loop (0: never unrolled) and unrolled (T = 7 steps)."""
    monkeypatch.setattr(adv, "SHORT_RECURSION", short_recursion)
    rewards, values, next_values, terminated, truncated = _random_rollout()
    got_a, got_ret = adv.gae(
        jnp.asarray(rewards, jnp.float32),
        jnp.asarray(values, jnp.float32),
        jnp.asarray(next_values, jnp.float32),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        GAMMA,
        LAMBDA,
    )
    ref_a, ref_ret = _gae_reference(rewards, values, next_values, terminated, truncated, GAMMA, LAMBDA)
    assert got_a.shape == (T, N) and got_ret.shape == (T, N)
    np.testing.assert_allclose(np.asarray(got_a), ref_a, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(got_ret), ref_ret, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("segment", [1, 2, 4])
def test_gae_in_segments_is_gae_of_each_segment_on_its_own(segment):
    """Brax's GAE over unrolls: each segment of `segment` steps is its own rollout, bootstrapped
    from the value after its last step (the reference runs on each slice separately)."""
    rewards, values, next_values, terminated, truncated = _random_rollout()
    got_a, got_ret = adv.gae(
        jnp.asarray(rewards, jnp.float32),
        jnp.asarray(values, jnp.float32),
        jnp.asarray(next_values, jnp.float32),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        GAMMA,
        LAMBDA,
        segment=segment,
    )
    pieces = [
        _gae_reference(
            *(x[t : t + segment] for x in (rewards, values, next_values, terminated, truncated)), GAMMA, LAMBDA
        )
        for t in range(0, T, segment)
    ]
    np.testing.assert_allclose(np.asarray(got_a), np.concatenate([a for a, _ in pieces]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(got_ret), np.concatenate([r for _, r in pieces]), rtol=1e-5, atol=1e-5)
    whole, _ = _gae_reference(rewards, values, next_values, terminated, truncated, GAMMA, LAMBDA)
    assert np.abs(np.asarray(got_a) - whole).max() > 1e-2  # the cut changes the estimate


def test_gae_reference_is_not_trivial():
    """Guard for the test above: the episode ends change the answer (so ignoring them would fail)."""
    rewards, values, next_values, terminated, truncated = _random_rollout()
    none = np.zeros_like(terminated)
    with_ends, _ = _gae_reference(rewards, values, next_values, terminated, truncated, GAMMA, LAMBDA)
    trunc_as_term, _ = _gae_reference(rewards, values, next_values, terminated | truncated, none, GAMMA, LAMBDA)
    no_ends, _ = _gae_reference(rewards, values, next_values, none, none, GAMMA, LAMBDA)
    assert np.abs(with_ends - no_ends).max() > 0.1
    assert np.abs(with_ends - trunc_as_term).max() > 0.1


def test_truncation_bootstraps_termination_does_not():
    # Two envs, two steps, gamma = 0.5, lambda = 0.5 (gamma * lambda = 0.25).
    # env 0 is truncated at t=0, env 1 terminated at t=0; both run on at t=1 (not done).
    rewards = np.array([[1.0, 1.0], [2.0, 2.0]])
    values = np.array([[0.5, 0.5], [1.0, 1.0]])
    next_values = np.array([[4.0, 4.0], [3.0, 3.0]])
    terminated = np.array([[False, True], [False, False]])
    truncated = np.array([[True, False], [False, False]])
    a, ret = adv.gae(
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        0.5,
        0.5,
    )
    a, ret = np.asarray(a), np.asarray(ret)
    # t=1 (both): delta = 2 + 0.5 * 3 - 1 = 2.5, nothing after it -> A = 2.5
    # t=0 env 0 (truncated): delta = 1 + 0.5 * 4 - 0.5 = 2.5; recursion stops -> A = 2.5
    # t=0 env 1 (terminated): delta = 1 + 0 - 0.5 = 0.5; recursion stops -> A = 0.5
    np.testing.assert_allclose(a, [[2.5, 0.5], [2.5, 2.5]], rtol=1e-6)
    np.testing.assert_allclose(ret, [[3.0, 1.0], [3.5, 3.5]], rtol=1e-6)


def test_gae_recursion_continues_within_an_episode():
    # one env, no episode end: A_1 = 2 + 0.5*3 - 1 = 2.5; A_0 = (1 + 0.5*4 - 0.5) + 0.25 * 2.5 = 3.125
    a, _ = adv.gae(
        jnp.asarray([[1.0], [2.0]]),
        jnp.asarray([[0.5], [1.0]]),
        jnp.asarray([[4.0], [3.0]]),
        jnp.zeros((2, 1), bool),
        jnp.zeros((2, 1), bool),
        0.5,
        0.5,
    )
    np.testing.assert_allclose(np.asarray(a)[:, 0], [3.125, 2.5], rtol=1e-6)


@pytest.mark.parametrize("flag", ["terminated", "truncated"])
def test_batch_mean_advantages_one_step_episodes(flag):
    rng = np.random.default_rng(1)
    rewards = rng.normal(loc=2.0, size=(4, 5))
    done = jnp.ones((4, 5), bool)
    not_done = jnp.zeros((4, 5), bool)
    term, trunc = (done, not_done) if flag == "terminated" else (not_done, done)
    got = np.asarray(adv.batch_mean_advantages(jnp.asarray(rewards, jnp.float32), term, trunc, 0.99))
    np.testing.assert_allclose(got, rewards - rewards.mean(), rtol=1e-5, atol=1e-5)


def test_batch_mean_advantages_multi_step_reward_to_go():
    # one env, episode of 2 steps then one of 1 step; gamma = 0.5
    rewards = np.array([[1.0], [2.0], [4.0]])
    terminated = np.array([[False], [True], [True]])
    got = np.asarray(
        adv.batch_mean_advantages(jnp.asarray(rewards), jnp.asarray(terminated), jnp.zeros((3, 1), bool), 0.5)
    )
    to_go = np.array([[1.0 + 0.5 * 2.0], [2.0], [4.0]])
    np.testing.assert_allclose(got, to_go - to_go.mean(), rtol=1e-6)


def test_normalize_mean_zero_std_one():
    x = np.random.default_rng(2).normal(loc=3.0, scale=5.0, size=(64,))
    z = np.asarray(adv.normalize(jnp.asarray(x, jnp.float32)))
    assert abs(z.mean()) < 1e-5
    assert abs(z.std() - 1.0) < 1e-5
    np.testing.assert_allclose(z, (x - x.mean()) / x.std(), rtol=1e-4, atol=1e-5)


# ---- the estimator switch: "gae" is `gae` itself, "brax" is Brax's compute_gae ----------------------


def _consistent_unroll(seed: int, t_len: int = 5, n: int = 16):
    """A random unroll as a trainer records it: `next_values[t]` is V of the observation step t
    reached, so where step t did not end an episode it is V(obs[t+1]) = values[t+1]; where it did,
    it is V of the final observation (another number: obs[t+1] is the next episode's first). Every
    kind of step occurs, also at the last one: terminations, truncations, both in one env."""
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(t_len, n)).astype(np.float32)
    values = rng.normal(size=(t_len, n)).astype(np.float32)
    bootstrap = rng.normal(size=(n,)).astype(np.float32)
    kind = rng.choice(3, size=(t_len, n), p=[0.6, 0.2, 0.2])  # 0 runs on, 1 terminated, 2 truncated
    kind[-1, :3] = (0, 1, 2)
    kind[:, 3] = np.resize([2, 0, 1, 0, 2], t_len)  # a truncation at the start, then both kinds
    terminated, truncated = kind == 1, kind == 2
    next_values = np.concatenate([values[1:], bootstrap[None]], axis=0)
    ends = terminated | truncated
    next_values[ends] = rng.normal(size=int(ends.sum())).astype(np.float32)
    return rewards, values, next_values, terminated, truncated


def _brax_compute_gae(rewards, values, next_values, terminated, truncated, gamma, lam):
    """brax.training.agents.ppo.losses.compute_gae on our arguments: (advantages, vs). Its
    bootstrap value is V of the last step's next observation; its own `values[t+1]` comes from
    `values`, so the agreement also checks that our next_values may stand in for it."""
    from brax.training.agents.ppo.losses import compute_gae

    vs, advantages = compute_gae(
        truncation=jnp.asarray(truncated, jnp.float32),
        termination=jnp.asarray(terminated, jnp.float32),
        rewards=jnp.asarray(rewards),
        values=jnp.asarray(values),
        bootstrap_value=jnp.asarray(next_values[-1]),
        lambda_=lam,
        discount=gamma,
    )
    return np.asarray(advantages), np.asarray(vs)


def _estimate(estimator, rollout, gamma=0.97, lam=0.95, segment=None):
    rewards, values, next_values, terminated, truncated = rollout
    a, targets = adv.estimate(
        estimator,
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        gamma,
        lam,
        segment,
    )
    return np.asarray(a), np.asarray(targets)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("short_recursion", [0, adv.SHORT_RECURSION])
def test_brax_estimator_is_braxs_compute_gae(seed, short_recursion, monkeypatch):
    """Both the policy's advantages and the value targets, looped and unrolled."""
    monkeypatch.setattr(adv, "SHORT_RECURSION", short_recursion)
    rollout = _consistent_unroll(seed)
    got_a, got_vs = _estimate("brax", rollout)
    ref_a, ref_vs = _brax_compute_gae(*rollout, 0.97, 0.95)
    assert got_a.shape == got_vs.shape == (5, 16)
    np.testing.assert_allclose(got_a, ref_a, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got_vs, ref_vs, rtol=1e-5, atol=1e-6)
    # What sets it apart from GAE: a truncated step is dropped (advantage 0, target V itself), and
    # the advantage is not vs - V.
    truncated, values = rollout[4], rollout[1]
    assert np.all(got_a[truncated] == 0.0) and np.array_equal(got_vs[truncated], values[truncated])
    gae_a, gae_targets = _estimate("gae", rollout)
    assert np.abs(got_a - gae_a).max() > 0.05 and np.abs(got_vs - gae_targets).max() > 0.05
    assert np.abs(got_a - (got_vs - values)).max() > 0.05


@pytest.mark.parametrize("segment", [1, 2, 3])
def test_brax_estimator_in_segments_is_compute_gae_of_each_unroll(segment):
    """`segment=L` (the rollout-wide estimate with unroll_length) is Brax's loss on each unroll of
    L steps, bootstrapped from V of the observation its last step reached."""
    rollout = _consistent_unroll(3, t_len=6)
    got_a, got_vs = _estimate("brax", rollout, segment=segment)
    pieces = [_brax_compute_gae(*(x[t : t + segment] for x in rollout), 0.97, 0.95) for t in range(0, 6, segment)]
    np.testing.assert_allclose(got_a, np.concatenate([a for a, _ in pieces]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got_vs, np.concatenate([v for _, v in pieces]), rtol=1e-5, atol=1e-6)
    whole, _ = _estimate("brax", rollout)
    assert np.abs(got_a - whole).max() > 1e-2  # the cut changes the estimate


@pytest.mark.parametrize("segment", [None, 2])
def test_gae_estimator_is_gae_bit_for_bit(segment):
    rollout = _consistent_unroll(4, t_len=6)
    args = [jnp.asarray(x) for x in rollout]
    for got, want in zip(
        adv.estimate("gae", *args, 0.97, 0.95, segment), adv.gae(*args, 0.97, 0.95, segment=segment), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_estimators_are_the_configs_choices():
    from ppo_jax.core.config import ADVANTAGE_ESTIMATORS, ConfigError, PPOConfig

    assert tuple(adv.ESTIMATORS) == ADVANTAGE_ESTIMATORS
    assert PPOConfig().advantage_estimator == "gae"
    with pytest.raises(ConfigError, match=r"^advantage_estimator='vtrace' is not known; allowed: gae, brax$"):
        PPOConfig(advantage_estimator="vtrace").validate()

"""The bandit environments (reward definitions, the discrete-bandit recipe) and AutoReset."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import ppo_jax
from envs.bandits import ARM_HALF, ARM_OPTIMAL, ARM_ZERO
from ppo_jax.core.environment import AutoReset, Box, Env, initial_state


def _rewards(env, actions, key=0):
    """Reward of one step from a fresh reset, one reset key per action (vmapped)."""

    @jax.jit
    def rewards(actions, key):
        keys = jax.random.split(key, actions.shape[0])
        task = env.sample_task(jax.random.fold_in(key, 1))
        states = jax.vmap(lambda k: env.reset(k, task))(keys)
        return jax.vmap(env.step)(states, actions).reward

    return np.asarray(rewards(jnp.asarray(actions), jax.random.key(key)))


# ---- single peak -----------------------------------------------------------------------------


def test_single_peak_mean_reward_is_the_open_interval():
    env = envs.make("single-peak", noise=0.0)
    inside = [-0.99, -0.95, -0.9, -0.85, -0.81]
    outside = [-1.5, -1.2, -1.01, -1.0, -0.8, -0.79, -0.5, 0.0, 0.9, 1.5]
    a = np.array(inside + outside, np.float32)[:, None]
    r = _rewards(env, a)
    np.testing.assert_array_equal(r, np.array([1.0] * len(inside) + [0.0] * len(outside), np.float32))
    np.testing.assert_array_equal(np.asarray(env.mean_reward(jnp.asarray(a))), r)
    assert env.action_space == Box((-1.5,), (1.5,))


def test_single_peak_noise_std():
    env = envs.make("single-peak", noise=0.1)
    n = 4000
    # Many independent episodes ...
    r_inside = _rewards(env, np.full((n, 1), -0.9, np.float32))
    r_outside = _rewards(env, np.full((n, 1), 0.5, np.float32), key=7)
    for r, mean in ((r_inside, 1.0), (r_outside, 0.0)):
        assert abs(r.mean() - mean) < 0.01
        assert 0.09 < r.std() < 0.11
    # ... and many successive steps of one environment: the key advances, the noise is fresh.
    state = env.reset(jax.random.key(3))

    def body(s, _):
        s = env.step(s, jnp.array([-0.9]))
        return s, s.reward

    _, seq = jax.lax.scan(body, state, None, length=n)
    seq = np.asarray(seq)
    assert len(np.unique(seq)) > 0.99 * n  # float32 rounding near 1.0 allows a few ties
    assert abs(seq.mean() - 1.0) < 0.01
    assert 0.09 < seq.std() < 0.11
    assert abs(np.corrcoef(seq[:-1], seq[1:])[0, 1]) < 0.1


def test_bandit_step_is_one_step_episode():
    env = envs.make("single-peak")
    s = env.step(env.reset(jax.random.key(0)), jnp.array([0.0]))
    assert bool(s.terminated) and not bool(s.truncated)
    assert s.reward.dtype == jnp.float32


# ---- double peak -----------------------------------------------------------------------------


def test_double_peak_formula():
    env = envs.make("double-peak", noise=0.0)
    a = np.array([-5.0, -3.0, -2.0, -1.5, -0.5, 0.0, 1.0, 2.0, 4.9], np.float32)
    expected = 1.1 * np.exp(-1.2 * (a + 2.0) ** 2) + 0.9 * np.exp(-0.9 * (a - 1.0) ** 2)
    r = _rewards(env, a[:, None])
    np.testing.assert_allclose(r, expected, rtol=1e-5, atol=1e-6)
    # The global peak is at -2 (about 1.1), the local one at +1 (about 0.9).
    assert abs(r[2] - 1.1) < 1e-3 and abs(r[6] - 0.9) < 1e-3
    assert env.action_space == Box((-5.0,), (5.0,))


# ---- discrete bandit ---------------------------------------------------------------------------

N = 100


@pytest.fixture(scope="module")
def tasks():
    env = envs.make("discrete-bandit", num_actions=N)
    keys = jax.random.split(jax.random.key(42), 40)
    t = jax.jit(jax.vmap(env.sample_task))(keys)
    return np.asarray(t["means"]), np.asarray(t["group"])


def test_discrete_bandit_groups(tasks):
    means, group = tasks
    assert means.shape == (40, N) and group.shape == (40, N)
    for m, g in zip(means, group):
        assert np.sum(m == 1.0) == 1
        assert np.sum(g == ARM_OPTIMAL) == 1
        assert np.argmax(m) == np.flatnonzero(g == ARM_OPTIMAL)[0]
        assert np.sum(g == ARM_HALF) == N // 2 - 1
        assert np.sum(g == ARM_ZERO) == N - N // 2
        # 5 standard deviations around each group's centre.
        assert np.all(np.abs(m[g == ARM_HALF] - 0.5) < 0.5)
        assert np.all(np.abs(m[g == ARM_ZERO]) < 0.5)


def test_discrete_bandit_means_statistics(tasks):
    means, group = tasks
    half = means[group == ARM_HALF]
    zero = means[group == ARM_ZERO]
    assert abs(half.mean() - 0.5) < 0.01 and 0.09 < half.std() < 0.11
    assert abs(zero.mean()) < 0.01 and 0.09 < zero.std() < 0.11


def test_discrete_bandit_optimal_arm_is_permuted(tasks):
    means, _ = tasks
    best = np.argmax(means, axis=1)
    assert len(set(best.tolist())) >= 20  # 40 draws out of 100 positions
    # The half arms are not stuck in the first positions either.
    _, group = tasks
    assert np.mean(group[:, : N // 2] == ARM_HALF) < 0.7

    env = envs.make("discrete-bandit", num_actions=N, permute=False)
    for seed in range(3):
        t = jax.jit(env.sample_task)(jax.random.key(seed))
        m, g = np.asarray(t["means"]), np.asarray(t["group"])
        assert np.argmax(m) == 0 and m[0] == 1.0 and g[0] == ARM_OPTIMAL
        assert np.all(g[1 : N // 2] == ARM_HALF) and np.all(g[N // 2 :] == ARM_ZERO)


def test_discrete_bandit_reward_is_the_arm_mean():
    env = envs.make("discrete-bandit", num_actions=10, noise=0.0)

    @jax.jit
    def run(key):
        task = env.sample_task(key)
        states = jax.vmap(lambda k: env.reset(k, task))(jax.random.split(key, 10))
        return task, jax.vmap(env.step)(states, jnp.arange(10)).reward

    task, r = run(jax.random.key(5))
    np.testing.assert_array_equal(np.asarray(r), np.asarray(task["means"]))


def test_discrete_bandit_policy_metrics():
    env = envs.make("discrete-bandit", num_actions=10, permute=False)
    task = env.sample_task(jax.random.key(0))
    # permute=False: arm 0 optimal, arms 1..4 half, 5..9 zero.
    probs = jnp.array([0.3, 0.1, 0.1, 0.1, 0.1, 0.06, 0.06, 0.06, 0.06, 0.06])
    out = env.policy_metrics(task, probs)
    assert out["p_optimal"] == pytest.approx(0.3, abs=1e-6)
    assert out["p_half"] == pytest.approx(0.4, abs=1e-6)

    # Permuted task: the metrics follow the arms, not their positions; batched probs work too.
    env = envs.make("discrete-bandit", num_actions=10)
    task = env.sample_task(jax.random.key(11))
    group = np.asarray(task["group"])
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(10), size=3).astype(np.float32)
    out = env.policy_metrics(task, jnp.asarray(p))
    np.testing.assert_allclose(np.asarray(out["p_optimal"]), p[:, group == ARM_OPTIMAL].sum(1), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out["p_half"]), p[:, group == ARM_HALF].sum(1), rtol=1e-5)
    one_hot = jax.nn.one_hot(int(np.argmax(np.asarray(task["means"]))), 10)
    assert env.policy_metrics(task, one_hot)["p_optimal"] == pytest.approx(1.0)


# ---- AutoReset ---------------------------------------------------------------------------------


def test_autoreset_bandit_one_step():
    env = AutoReset(envs.make("contextual-bandit", noise=0.0))
    assert env.observation_size == 4 and env.action_space.n == 10
    state = env.reset(jax.random.key(0))
    best = np.asarray(state.task["best"])
    context = int(np.argmax(np.asarray(state.obs)))
    s1 = env.step(state, jnp.asarray(best[context]))
    assert bool(s1.terminated) and not bool(s1.truncated) and bool(s1.done)
    np.testing.assert_array_equal(np.asarray(s1.final_obs), np.asarray(state.obs))
    assert float(s1.reward) == 1.0
    assert float(s1.completed_return) == 1.0 and int(s1.completed_length) == 1
    assert float(s1.episode_return) == 0.0 and int(s1.episode_length) == 0
    obs = np.asarray(s1.obs)
    assert obs.shape == (4,) and obs.sum() == 1.0 and set(obs.tolist()) <= {0.0, 1.0}
    np.testing.assert_array_equal(np.asarray(s1.task["best"]), best)  # the task is kept
    assert not np.array_equal(jax.random.key_data(s1.key), jax.random.key_data(state.key))


def test_autoreset_contextual_fresh_contexts():
    env = AutoReset(envs.make("contextual-bandit", num_contexts=4, noise=0.0))
    steps = 400
    state = env.reset(jax.random.key(1))
    best = state.task["best"]

    def body(s, _):
        action = best[jnp.argmax(s.obs)]  # the right arm for the context shown
        nxt = env.step(s, action)
        return nxt, (s.obs, nxt.final_obs, nxt.obs, nxt.reward, nxt.completed_return, nxt.done)

    _, (before, final, after, reward, completed, done) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps))(
        state
    )
    before, final, after = map(np.asarray, (before, final, after))
    np.testing.assert_array_equal(final, before)  # final_obs: what the step acted on
    np.testing.assert_array_equal(after[:-1], before[1:])  # the next step acts on the fresh obs
    assert np.all(np.asarray(done))
    # Acting on the shown context is always right: rewards come from that context, not a stale one.
    np.testing.assert_array_equal(np.asarray(reward), np.ones(steps, np.float32))
    np.testing.assert_array_equal(np.asarray(completed), np.ones(steps, np.float32))
    contexts = np.argmax(after, axis=1)
    counts = np.bincount(contexts, minlength=4)
    assert np.all(counts > 0.15 * steps), counts  # every context appears, about uniformly
    assert np.mean(contexts[1:] != contexts[:-1]) > 0.6  # fresh draws, not a repeated first state


class Counter(Env):
    """obs = [t]; reward t+1 for the step from t; terminates when t reaches `terminate_at` (if set)."""

    observation_size = 1
    action_space = Box((-1.0,), (1.0,))

    def __init__(self, terminate_at=None):
        self.terminate_at = terminate_at

    def reset(self, key, task=None):
        return initial_state(jnp.zeros((1,), jnp.float32), key, task if task is not None else ())

    def step(self, state, action):
        t = state.obs + 1.0
        terminated = jnp.zeros((), bool) if self.terminate_at is None else t[0] >= self.terminate_at
        return state.replace(
            obs=t,
            reward=(state.obs[0] + 1.0).astype(jnp.float32),
            terminated=terminated,
            truncated=jnp.zeros((), bool),
            final_obs=t,
        )


def _run(env, steps):
    s = env.reset(jax.random.key(0))
    out = []
    for _ in range(steps):
        s = env.step(s, jnp.zeros((1,)))
        out.append(s)
    return out


def test_autoreset_time_limit():
    env = AutoReset(Counter(), max_episode_steps=3)
    out = _run(env, 9)
    truncated = [bool(s.truncated) for s in out]
    assert truncated == [False, False, True] * 3
    assert not any(bool(s.terminated) for s in out)
    assert [float(s.obs[0]) for s in out] == [1, 2, 0] * 3
    assert [float(s.final_obs[0]) for s in out] == [1, 2, 3] * 3
    assert [int(s.episode_length) for s in out] == [1, 2, 0] * 3
    assert [float(s.episode_return) for s in out] == [1, 3, 0] * 3
    assert [float(s.completed_return) for s in out] == [0, 0, 6] * 3  # 1 + 2 + 3
    assert [int(s.completed_length) for s in out] == [0, 0, 3] * 3
    assert [float(s.reward) for s in out] == [1, 2, 3] * 3


def test_autoreset_without_limit_never_resets():
    out = _run(AutoReset(Counter()), 5)
    assert not any(bool(s.done) for s in out)
    assert float(out[-1].obs[0]) == 5 and int(out[-1].episode_length) == 5
    assert float(out[-1].episode_return) == 15


@pytest.mark.parametrize("terminate_at,limit", [(3, 3), (2, 5)])
def test_autoreset_termination_is_not_truncation(terminate_at, limit):
    env = AutoReset(Counter(terminate_at=terminate_at), max_episode_steps=limit)
    out = _run(env, 2 * terminate_at)
    terminated = [bool(s.terminated) for s in out]
    assert terminated == ([False] * (terminate_at - 1) + [True]) * 2
    assert not any(bool(s.truncated) for s in out)
    ends = [s for s in out if bool(s.done)]
    assert all(float(s.completed_return) == terminate_at * (terminate_at + 1) / 2 for s in ends)
    assert all(float(s.obs[0]) == 0 and float(s.final_obs[0]) == terminate_at for s in ends)


# ---- parameter validation -----------------------------------------------------------------------


def test_env_parameter_validation():
    assert ppo_jax.ConfigError is envs.registry.ConfigError
    with pytest.raises(ppo_jax.ConfigError, match="num_actions"):
        envs.make("discrete-bandit", num_actions=1)
    # From Python the messages spell parameters as Python does (no CLI `env.` prefix).
    with pytest.raises(ppo_jax.ConfigError, match="^unknown parameter .bogus. of discrete-bandit; allowed: num_"):
        envs.make("discrete-bandit", bogus=3)
    with pytest.raises(ppo_jax.ConfigError, match=r"'peak' of single-peak \(did you mean 'peak_low'\?\)"):
        envs.make("single-peak", peak=-1.0)
    with pytest.raises(ppo_jax.ConfigError, match="low"):
        envs.make("single-peak", low=1.0, high=1.0)
    with pytest.raises(ppo_jax.ConfigError, match="low"):
        envs.make("single-peak", low=2.0, high=1.0)
    with pytest.raises(ppo_jax.ConfigError, match="noise"):
        envs.make("double-peak", noise=-0.1)
    for name in ("single-peak", "double-peak", "discrete-bandit", "contextual-bandit"):
        for bad in (float("inf"), float("nan")):  # inf passes a bare ">= 0" check
            with pytest.raises(ppo_jax.ConfigError, match=f"^{name}: noise=.*finite"):
                envs.make(name, noise=bad)
    with pytest.raises(ppo_jax.ConfigError, match="low"):
        envs.make("single-peak", low=-float("inf"))
    with pytest.raises(ppo_jax.ConfigError, match="nope"):
        envs.make("nope")
    with pytest.raises(ppo_jax.ConfigError, match="num_actions"):
        envs.registry.make_from_text("discrete-bandit", {"num_actions": "1"})
    # Valid parameters do take effect.
    env = envs.make("discrete-bandit", num_actions=7, noise=0.0)
    assert env.action_space.n == 7 and env.noise == 0.0
    assert dataclasses.replace(env, num_actions=2).action_space.n == 2


def test_the_reset_key_waits_for_the_step_but_is_the_same_key_unless_the_reward_is_nan():
    from ppo_jax.core.environment import _once_computed

    key = jax.random.key(7)
    same = _once_computed(key, jnp.float32(-3.5))
    np.testing.assert_array_equal(jax.random.key_data(same), jax.random.key_data(key))
    nan = _once_computed(key, jnp.float32(jnp.nan))
    assert not np.array_equal(jax.random.key_data(nan), jax.random.key_data(key))
    # In the program the reset is computed from the step's reward (a real data dependency), so
    # XLA cannot run the two side by side (see ppo_jax.core.environment._once_computed).
    env = AutoReset(envs.make("discrete-bandit", num_actions=4))
    jaxpr = str(jax.make_jaxpr(env.step)(env.reset(jax.random.key(0)), jnp.int32(1)))
    assert re.search(r"= ne (\w+) \1\b", jaxpr) and " xor " in jaxpr, jaxpr

"""How AutoReset restarts a finished episode (`reset_mode`): "fresh", "pool", "first".

A small env of our own stands in for MJX: its reset draws a random state from its key, and an
action above 0.5 ends its episode, so each test chooses which envs finish at which step.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from ppo_jax.core.config import ConfigError, PPOConfig, apply_overrides
from ppo_jax.core.environment import AutoReset, Box, Env, Start, initial_state


@dataclasses.dataclass(frozen=True)
class Drift(Env):
    """reset: x ~ N(0, 1)^3 from the key; a step adds the action to x; an action > 0.5 terminates."""

    observation_size = 3
    action_space = Box((-1.0,), (1.0,))

    def reset(self, key, task=None):
        key, x_key = jax.random.split(key)
        x = jax.random.normal(x_key, (3,))
        return initial_state(x, key, (), {"x": x, "steps": jnp.zeros((), jnp.int32)})

    def step(self, state, action):
        x = state.inner["x"] + action[0]
        return state.replace(
            obs=x,
            reward=jnp.sum(x),
            terminated=action[0] > 0.5,
            truncated=jnp.zeros((), bool),
            final_obs=x,
            inner={"x": x, "steps": state.inner["steps"] + 1},
        )


N = 5


def _actions(finishing):
    """[N, 1] actions: 1.0 (ends the episode) for the envs in `finishing`, 0.1 for the others."""
    return jnp.where(jnp.isin(jnp.arange(N), jnp.asarray(finishing)), 1.0, 0.1)[:, None]


def _reset(env, seed=0):
    return jax.vmap(env.reset)(jax.random.split(jax.random.key(seed), N))


def _same_start(state, i, start):
    """Env i of the batch `state` holds exactly `start`'s env i (observation and simulator state)."""
    np.testing.assert_array_equal(np.asarray(state.obs[i]), np.asarray(start.obs[i]))
    np.testing.assert_array_equal(np.asarray(state.inner["x"][i]), np.asarray(start.inner["x"][i]))
    np.testing.assert_array_equal(np.asarray(state.inner["steps"][i]), np.asarray(start.inner["steps"][i]))


def test_first_restarts_every_episode_exactly_from_the_cached_first_state():
    env = AutoReset(Drift(), max_episode_steps=4, reset_mode="first")
    first = _reset(env)
    step = jax.jit(jax.vmap(env.step))
    state, ends = first, {"terminated": 0, "truncated": 0}
    for t in range(7):
        before, state = state, step(state, _actions([t % N]))
        done = np.asarray(state.done)
        ends["terminated"] += int(np.sum(state.terminated))
        ends["truncated"] += int(np.sum(state.truncated))
        for i in range(N):
            reached = np.asarray(before.inner["x"][i]) + float(_actions([t % N])[i, 0])
            np.testing.assert_allclose(np.asarray(state.final_obs[i]), reached, rtol=1e-6)
            if done[i]:
                _same_start(state, i, first)
            else:
                np.testing.assert_allclose(np.asarray(state.obs[i]), reached, rtol=1e-6)
        _same_start(state.start, slice(None), first)  # the cache itself never moves
    assert ends["terminated"] > 0 and ends["truncated"] > 0  # both kinds of episode end were restarted

    # The check above tells the modes apart: a fresh reset restarts elsewhere.
    fresh = AutoReset(Drift(), reset_mode="fresh")
    after = jax.vmap(fresh.step)(_reset(fresh), _actions([0]))
    assert not np.allclose(np.asarray(after.obs[0]), np.asarray(first.obs[0]))


def test_pool_gives_each_finished_env_a_fresh_reset_of_its_own_drawn_once_per_unroll():
    env = AutoReset(Drift(), reset_mode="pool")
    state = _reset(env)
    refreshed = jax.jit(jax.vmap(env.refresh_start))(state)
    # The pool: env i's entry is Drift().reset(k_i) for a new key k_i split from the env's own.
    splits = jax.vmap(jax.random.split)(state.key)
    pool = jax.vmap(lambda k: Drift().reset(k))(splits[:, 1])
    _same_start(refreshed.start, slice(None), pool)
    np.testing.assert_array_equal(
        np.asarray(jax.random.key_data(refreshed.key)), np.asarray(jax.random.key_data(splits[:, 0]))
    )
    np.testing.assert_array_equal(np.asarray(refreshed.obs), np.asarray(state.obs))  # the running episodes go on

    step = jax.jit(jax.vmap(env.step))
    after = step(refreshed, _actions([0, 1, 3]))  # three envs finish at the same step
    np.testing.assert_array_equal(np.asarray(after.done), [True, True, False, True, False])
    for i in (0, 1, 3):
        _same_start(after, i, pool)
    starts = np.asarray(after.obs)[[0, 1, 3]]
    assert len({tuple(row) for row in starts.round(6)}) == 3  # distinct envs start apart
    assert not np.allclose(starts, np.asarray(state.obs)[[0, 1, 3]])  # and not from their first states

    # Until the next unroll's refresh an env restarts from its entry again; the refresh redraws it.
    again = step(after, _actions([0]))
    _same_start(again, 0, pool)
    redrawn = jax.vmap(env.refresh_start)(again)
    assert not np.allclose(np.asarray(redrawn.start.obs), np.asarray(pool.obs))


def test_fresh_is_the_default_and_adds_nothing_to_the_state():
    plain, fresh = Drift(), AutoReset(Drift())
    assert fresh.reset_mode == "fresh" and PPOConfig().reset_mode == "fresh"
    key = jax.random.key(3)
    assert jax.tree_util.tree_structure(fresh.reset(key)) == jax.tree_util.tree_structure(plain.reset(key))
    state = fresh.reset(key)
    assert fresh.refresh_start(state) is state
    for mode in ("first", "pool"):
        assert isinstance(AutoReset(Drift(), reset_mode=mode).reset(key).start, Start)


@pytest.mark.parametrize("mode", ["fresh", "pool", "first"])
def test_every_mode_runs_the_one_step_bandits(mode):
    """A contextual bandit's episode is one step, so every env restarts at every step: "first"
    keeps each env's first context, "pool" one context per env per unroll, "fresh" a new one."""
    env = AutoReset(envs.make("contextual-bandit", num_contexts=16, noise=0.0), reset_mode=mode)
    task = env.sample_task(jax.random.key(0))
    n = 32
    state = jax.vmap(lambda k: env.reset(k, task))(jax.random.split(jax.random.key(1), n))
    step = jax.jit(jax.vmap(env.step))
    contexts = [np.asarray(state.obs).argmax(-1)]
    for t in range(4):
        if t % 2 == 0:  # the start of an unroll of two steps
            state = jax.vmap(env.refresh_start)(state)
        state = step(state, jnp.zeros((n,), jnp.int32))
        assert np.all(np.asarray(state.done))
        contexts.append(np.asarray(state.obs).argmax(-1))
    changed = [bool(np.any(a != b)) for a, b in zip(contexts, contexts[1:])]
    expected = {"fresh": [True] * 4, "first": [False] * 4, "pool": [True, False, True, False]}[mode]
    assert changed == expected


def test_an_unknown_reset_mode_is_refused_in_one_line():
    with pytest.raises(ConfigError, match=r"reset_mode='cached' is not known; allowed: fresh, pool, first"):
        PPOConfig(reset_mode="cached").validate()
    with pytest.raises(ConfigError, match=r"reset_mode='cached' is not known"):
        AutoReset(Drift(), reset_mode="cached")
    assert apply_overrides(PPOConfig(), {"reset_mode": "first"}).validate().reset_mode == "first"
    with pytest.raises(ValueError, match="AutoReset.reset"):
        AutoReset(Drift(), reset_mode="first").step(Drift().reset(jax.random.key(0)), jnp.zeros((1,)))


def test_bench_rows_name_their_reset_mode_and_set_reaches_the_raw_and_trainer_rows(monkeypatch, tmp_path):
    from ppo_jax.cli.main import main
    from ppo_jax.run import bench

    row = bench.raw_stepping(Drift(), 4, 3, repeats=1, auto_reset=True, reset_mode="pool")
    assert row["reset_mode"] == "pool" and row["steps_per_second"] > 0
    assert bench.raw_stepping(Drift(), 4, 3, repeats=1)["reset_mode"] is None
    table = dict(zip(bench.TABLE_HEADER, bench.format_table([row])[0]))
    assert table["reset"] == "pool"

    asked = []

    def raw(env, num_envs, steps, repeats, auto_reset=False, episode_steps=None, reset_mode="fresh"):
        asked.append(("raw", auto_reset, reset_mode))
        return {"what": "raw stepping", "envs": num_envs, "steps_per_second": 1.0, "reset_mode": None}

    def ours(config, env, seeds, chunks, eval_envs):
        asked.append(("ours", config.reset_mode))
        return {"what": "ppo-jax trainer", "seeds": seeds, "envs_per_seed": 16, "steps_per_second": 1.0}

    monkeypatch.setattr(bench, "raw_stepping", raw)
    monkeypatch.setattr(bench, "trainer_throughput", ours)
    out = tmp_path / "bench"
    args = ["bench", "double-peak", "--envs", "16", "--steps", "64", "--set", "reset_mode=first", "--out", str(out)]
    assert main(args) == 0
    assert asked == [("raw", False, "fresh"), ("raw", True, "first"), ("ours", "first")]
    assert json.loads((out / "bench.json").read_text())["configs"][0]["reset_mode"] == "first"


@pytest.mark.slow
def test_the_trainer_restarts_episodes_as_its_config_says():
    """Two iterations of the trainer: under "first" every env's cached start is still its first
    state, under "pool" each unroll redrew it."""
    import ppo_jax

    config = PPOConfig(iterations=2, batch_size=16, num_envs=4, minibatches=2, epochs=1, hidden_sizes=(8,))
    for mode in ("first", "pool"):
        trainer = ppo_jax.make_trainer(config.replace(reset_mode=mode), Drift())
        assert trainer.env.reset_mode == mode
        init = trainer.init(jax.random.key(0))
        state, _ = jax.jit(lambda s: trainer.run(s, 2))(init)
        kept = np.allclose(np.asarray(state.env_state.start.obs), np.asarray(init.env_state.start.obs))
        assert kept == (mode == "first")

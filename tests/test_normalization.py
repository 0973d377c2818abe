"""Running statistics, observation normalisation and return-std reward scaling against NumPy."""

from __future__ import annotations

import re
import typing

import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core import normalization as nz


def test_update_stats_merged_equals_concatenation():
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=5.0, scale=3.0, size=s) for s in [(5, 3), (17, 3), (2, 4, 3), (1, 3)]]
    stats = nz.init_stats((3,))
    for b in batches:
        stats = nz.update_stats(stats, jnp.asarray(b, jnp.float32))
    flat = np.concatenate([b.reshape(-1, 3) for b in batches])
    assert float(stats.count) == flat.shape[0] == 31
    np.testing.assert_allclose(np.asarray(stats.mean), flat.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(stats.var), flat.var(0), rtol=1e-4)


def test_update_stats_scalar_shape():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(4,)), rng.normal(loc=-2.0, size=(6,))
    stats = nz.update_stats(nz.update_stats(nz.init_stats(()), jnp.asarray(a)), jnp.asarray(b))
    both = np.concatenate([a, b])
    np.testing.assert_allclose(float(stats.mean), both.mean(), rtol=1e-5)
    np.testing.assert_allclose(float(stats.var), both.var(), rtol=1e-4)


def test_normalize_obs_identity_before_any_update():
    obs = jnp.asarray([[0.3, -2.0, 7.5], [-9.9, 0.0, 1.0]], jnp.float32)
    got = np.asarray(nz.normalize_obs(nz.init_stats((3,)), obs, clip=10.0))
    np.testing.assert_allclose(got, np.asarray(obs), rtol=0, atol=0)


def test_normalize_obs_zscore_and_clip():
    rng = np.random.default_rng(2)
    data = rng.normal(loc=[1.0, -3.0], scale=[2.0, 0.5], size=(50, 2))
    stats = nz.update_stats(nz.init_stats((2,)), jnp.asarray(data, jnp.float32))
    obs = np.array([[2.0, -3.2], [1000.0, -1000.0], [1.0, -3.0]])
    clip = 5.0
    got = np.asarray(nz.normalize_obs(stats, jnp.asarray(obs, jnp.float32), clip=clip))
    ref = np.clip((obs - data.mean(0)) / np.sqrt(data.var(0) + 1e-8), -clip, clip)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(got[1], [clip, -clip])  # clipped exactly at +-clip


def _scale_reference(rewards, dones, gamma, clip, eps=1e-8):
    """gym NormalizeReward: running discounted return per env, std over every return seen so far."""
    n = rewards.shape[1]
    ret = np.zeros(n)
    seen = []
    out = []
    for r, d in zip(rewards, dones):
        ret = ret * gamma + r
        seen.extend(ret.tolist())
        var = np.var(np.asarray(seen))
        out.append(np.clip(r / np.sqrt(var + eps), -clip, clip))
        ret = np.where(d, 0.0, ret)
    return np.asarray(out), ret, np.asarray(seen)


def test_scale_by_return_std_matches_numpy():
    rewards = np.array([[1.0, 0.5], [2.0, -1.0], [0.5, 3.0], [-1.0, 1.0], [4.0, 0.2], [0.3, 0.1]])
    dones = np.zeros(rewards.shape, bool)
    dones[2, 0] = True  # env 0's return restarts after step 2
    dones[3, 1] = True  # env 1's after step 3
    gamma, clip = 0.9, 2.0
    scaler = nz.init_return_scaler(2)
    got = []
    for r, d in zip(rewards, dones):
        scaler, scaled = nz.scale_by_return_std(scaler, jnp.asarray(r, jnp.float32), jnp.asarray(d), gamma, clip)
        got.append(np.asarray(scaled))
    ref, ref_ret, seen = _scale_reference(rewards, dones, gamma, clip)
    np.testing.assert_allclose(np.stack(got), ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(scaler.returns), ref_ret, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(scaler.stats.count), len(seen))
    np.testing.assert_allclose(float(scaler.stats.var), np.var(seen), rtol=1e-4)
    # the restart matters: without it the answer would differ
    no_restart, _, _ = _scale_reference(rewards, np.zeros_like(dones), gamma, clip)
    assert np.abs(no_restart - ref).max() > 1e-2
    # and the clip binds somewhere in this sequence
    assert np.any(np.abs(ref) == clip)


def test_unclipped_normalize_obs_equals_braxs_running_statistics():
    # The Brax preset's normaliser (obs_clip=None) against brax's own, over three batches: features
    # from 1e-2 to 1e3 in scale, and observations 50 and 1000 standard deviations out, which Brax
    # passes through and a clip at 10 would not. The two differ only in the std's floor (ours
    # sqrt(var + 1e-8), Brax's sqrt(var) clipped to [1e-6, 1e6]): below 5e-5 relative at these scales.
    from brax.training.acme import running_statistics

    rng = np.random.default_rng(3)
    scale = np.array([1e-2, 1.0, 30.0, 1e3])
    batches = [rng.normal(loc=[0.5, -2.0, 10.0, 0.0], scale=scale, size=(n, 4)) for n in (64, 256, 32)]
    ours = nz.init_stats((4,))
    theirs = running_statistics.init_state(jnp.zeros((4,), jnp.float32))
    for b in batches:
        ours = nz.update_stats(ours, jnp.asarray(b, jnp.float32))
        theirs = running_statistics.update(theirs, jnp.asarray(b, jnp.float32))
    mean = np.concatenate(batches).mean(0)
    obs = np.stack([batches[-1][0], mean + 50 * scale, mean - 1000 * scale]).astype(np.float32)
    got = np.asarray(nz.normalize_obs(ours, jnp.asarray(obs), clip=None))
    want = np.asarray(running_statistics.normalize(jnp.asarray(obs), theirs))
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-4)
    assert np.abs(got[1:]).min() > 40 and np.abs(got[2]).min() > 800  # unclipped (in sample stds)
    clipped = np.asarray(nz.normalize_obs(ours, jnp.asarray(obs), clip=10.0))
    assert np.abs(clipped[1:]).max() == 10.0


def test_obs_clip_none_is_the_brax_preset_and_a_set_value():
    from ppo_jax.core.config import PRESETS, ConfigError, PPOConfig, parse_value

    assert PRESETS["brax"]["obs_clip"] is None and PRESETS["paper"]["obs_clip"] == 10.0
    hint = typing.get_type_hints(PPOConfig)["obs_clip"]
    assert parse_value("obs_clip", "none", hint) is None and parse_value("obs_clip", "5", hint) == 5.0
    for bad in (0.0, -1.0, float("nan")):
        line = f"obs_clip={bad} is invalid; allowed: a finite number > 0, or none"
        with pytest.raises(ConfigError, match=re.escape(line)):
            PPOConfig(normalize_observations=True, obs_clip=bad).validate()

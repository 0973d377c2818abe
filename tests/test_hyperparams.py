"""The per-run values of a program (ppo_jax.core.hyperparams.Hyperparams): its fields are the
settings PPOConfig declares packed, it is a pytree that keeps its type through flatten, vmap and
jit, and a choice travels as the code `choice_index` gives it. Nothing here compiles a trainer."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core.config import CHOICES_OF, PACKED, PACKED_CHOICES, SWEEPABLE, ConfigError, PPOConfig, choice_index
from ppo_jax.core.hyperparams import Hyperparams


def test_its_fields_are_the_packed_settings_in_their_order():
    assert Hyperparams._fields == PACKED == SWEEPABLE + PACKED_CHOICES
    declared = {f.name for f in dataclasses.fields(PPOConfig) if f.metadata.get("packed")}
    assert set(Hyperparams._fields) == declared


def test_a_batch_keeps_its_type_through_flatten_vmap_and_jit():
    batch = Hyperparams.from_config(PPOConfig(), lr=[0.1, 0.03, 0.01])
    leaves, tree = jax.tree_util.tree_flatten(batch)
    assert len(leaves) == len(PACKED)
    again = jax.tree_util.tree_unflatten(tree, leaves)
    assert type(again) is Hyperparams and again._fields == batch._fields
    paths = [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(batch)[0]]
    assert paths == [f".{name}" for name in PACKED]
    doubled = jax.vmap(lambda hp: hp._replace(lr=hp.lr * 2))(batch)
    assert type(doubled) is Hyperparams
    np.testing.assert_allclose(np.asarray(doubled.lr), [0.2, 0.06, 0.02], rtol=1e-6)
    assert type(jax.jit(lambda hp: hp)(batch)) is Hyperparams


def test_floats_are_float32_choices_their_codes_and_a_flag_itself():
    config = PPOConfig(objective="kl-reverse", policy="beta", reward_scaling="constant", normalize_advantages=False)
    hp = Hyperparams.from_config(config)
    for name in SWEEPABLE:
        assert hp[PACKED.index(name)].dtype == jnp.float32
        assert float(getattr(hp, name)) == pytest.approx(getattr(config, name), rel=1e-6)
    for name in PACKED_CHOICES:
        code = np.asarray(getattr(hp, name))
        if CHOICES_OF[name] == (False, True):
            assert code.dtype == np.bool_ and bool(code) is getattr(config, name)
        else:
            assert code.dtype == np.int32 and int(code) == choice_index(name, getattr(config, name))
            assert CHOICES_OF[name][int(code)] == getattr(config, name)


def test_the_value_coefficients_are_swept_as_the_other_floats():
    grid = Hyperparams.grid(PPOConfig(clip_value=True), value_coef=[0.5, 1.0], value_clip_eps=[0.1, 0.2])
    np.testing.assert_allclose(np.asarray(grid.value_coef), [0.5, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(np.asarray(grid.value_clip_eps), [0.1, 0.2, 0.1, 0.2], rtol=1e-6)
    with pytest.raises(ConfigError) as err:
        Hyperparams.grid(PPOConfig(network="tabular", baseline="batch-mean"), value_coef=[0.5, 1.0])
    message = str(err.value)
    assert "\n" not in message and "value_coef" in message and "no value loss" in message, message
    with pytest.raises(ConfigError) as err:
        Hyperparams.grid(PPOConfig(), value_clip_eps=[0.1, 0.2])
    assert "clip_value=false" in str(err.value)

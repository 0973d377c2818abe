"""The run configuration from Python (ppo_jax.core.config): numpy and JAX scalars taken as the Python
values they hold, unknown keys named with their closest match, and the type descriptions `--help`
prints. Nothing here compiles."""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from ppo_jax.core.config import CHOICES_OF, ConfigError, PPOConfig, _describe, describe_fields


def test_numpy_and_jax_scalars_become_the_python_values_they_hold():
    plain = PPOConfig().replace(epochs=5, lr=0.1, clip_eps=0.3, normalize_observations=True, num_envs=8)
    plain = plain.replace(batch_size=64, hidden_sizes=(32, 32), policy="beta")
    given = PPOConfig().replace(
        epochs=np.int64(5),
        lr=np.float32(0.1),
        clip_eps=jnp.float32(0.3),
        normalize_observations=np.bool_(True),
        num_envs=np.int32(8),
        batch_size=jnp.asarray(64),
        hidden_sizes=np.array([32, 32]),
        policy=np.str_("beta"),
    )
    assert given == plain and hash(given) == hash(plain)
    for name in ("epochs", "lr", "clip_eps", "normalize_observations", "num_envs", "batch_size", "policy"):
        assert type(getattr(given, name)) is type(getattr(plain, name)), name
    assert [type(h) for h in given.hidden_sizes] == [int, int]
    # float32 scalars become the shortest decimal of the same float32, not 0.10000000149011612.
    assert given.lr == 0.1 and np.float32(given.lr) == np.float32(0.1)
    assert json.loads(given.to_json()) == json.loads(plain.to_json())
    given.validate()
    # The constructor converts alike, and float64 (a float subclass) ends as a float too.
    assert type(PPOConfig(lr=np.float64(0.5)).lr) is float and PPOConfig(epochs=np.uint8(3)).epochs == 3


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(epochs=np.float64(5.5)), "epochs=5.5 has the wrong type; allowed: an integer"),
        (dict(lr=np.array([0.1, 0.2])), "lr=array([0.1, 0.2]) has the wrong type; allowed: a number"),
        (dict(normalize_observations=np.int64(1)), "normalize_observations=1 has the wrong type; allowed: true/false"),
        (dict(hidden_sizes=[64, 6.5]), "hidden_sizes=(64, 6.5) has the wrong type"),
    ],
)
def test_a_scalar_of_the_wrong_kind_is_still_refused_in_one_line(changes, message):
    with pytest.raises(ConfigError) as info:
        PPOConfig().replace(**changes).validate()
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_an_unknown_key_is_one_line_naming_it_and_its_closest_match():
    with pytest.raises(ConfigError) as info:
        PPOConfig().replace(clipeps=0.1)
    message = str(info.value)
    assert message.startswith("unknown config key 'clipeps' (did you mean 'clip_eps'?); allowed: objective, policy")
    assert "\n" not in message
    with pytest.raises(ConfigError, match=r"^unknown config key 'zzz'; allowed: objective"):
        PPOConfig().replace(zzz=1)
    with pytest.raises(ConfigError, match=r"unknown config key 'learning_rate'"):
        PPOConfig.from_dict({"learning_rate": 0.1})


def test_types_read_as_english():
    described = {key: kind for key, kind, _ in describe_fields(PPOConfig())}
    # A layer size is an integer >= 1: the help says so, in the words its errors use (tests/test_cli.py).
    assert described["hidden_sizes"] == "a comma-separated list of integers >= 1, e.g. 64,64"
    assert described["value_hidden_sizes"] == "a comma-separated list of integers >= 1, e.g. 256,256, or none"
    assert described["lr"] == "a number" and described["num_envs"] == "an integer or none"
    assert _describe(tuple[float, ...]) == "a comma-separated list of numbers"


def test_the_lists_of_settings_derive_from_the_fields_declarations():
    from ppo_jax.core import config as C
    from ppo_jax.core import packing

    fields = dataclasses.fields(PPOConfig)
    floats = [f.name for f in fields if f.metadata.get("packed") and "choices" not in f.metadata]
    assert list(C.SWEEPABLE) == floats
    assert {"lr", "clip_eps", "kl_beta", "entropy_coef", "value_coef", "reward_scale"} <= set(C.SWEEPABLE)
    assert C.PACKED == C.SWEEPABLE + C.PACKED_CHOICES and packing.PACKED is C.PACKED
    assert set(C.PACKED_CHOICES) == {"objective", "policy", "reward_scaling", "normalize_advantages"}
    assert C.CHOICES_OF["objective"] is C.OBJECTIVES and C.CHOICES_OF["policy"] is C.POLICIES
    assert C.CHOICES_OF["reward_scaling"] is C.REWARD_SCALINGS and C.CHOICES_OF["network"] is C.NETWORKS
    # Packing serves exactly the packed choices, each in its names' order.
    served = [f.metadata["setting"] for f in dataclasses.fields(packing.Packing)]
    assert sorted(served) == sorted(C.PACKED_CHOICES)


@pytest.mark.parametrize("name", list(CHOICES_OF))
def test_every_choice_is_validated_from_its_declared_names(name):
    names = CHOICES_OF[name]
    if names == (False, True):
        with pytest.raises(ConfigError, match=f"{name}=.*wrong type"):
            PPOConfig().replace(**{name: "maybe"}).validate()
        return
    with pytest.raises(ConfigError) as err:
        PPOConfig().replace(**{name: "no-such-name"}).validate()
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{name}='no-such-name' is not known; allowed: ")
    assert message.endswith(", ".join(names))


def test_a_choice_and_its_code_are_one_pair():
    from ppo_jax.core.config import choice_index, is_choice

    for name, names in CHOICES_OF.items():
        for value in names:
            code = choice_index(name, value)
            assert names[code] == value and is_choice(code, name, value)
            assert not any(is_choice(code, name, other) for other in names if other != value)
    codes = np.array([choice_index("objective", o) for o in ("kl-reverse", "clip")], np.int32)
    assert is_choice(codes, "objective", "clip").tolist() == [False, True]
    with pytest.raises(ConfigError, match="objective='ppo' is not known; allowed: clip, kl-forward"):
        choice_index("objective", "ppo")


@pytest.mark.parametrize(
    "changes, unread",
    [
        (dict(network="tabular", baseline="batch-mean"), {"value_coef", "value_clip_eps"}),
        (dict(baseline="value", clip_value=False), {"value_clip_eps"}),
        (dict(baseline="value", clip_value=True), set()),
    ],
)
def test_the_value_coefficients_are_unread_without_a_value_loss(changes, unread):
    from ppo_jax.core.config import unread_floats

    found = unread_floats(PPOConfig(reward_scaling="constant").replace(**changes))
    assert {"value_coef", "value_clip_eps"} & set(found) == unread

"""CLI names -> environment classes (imported on demand) and each one's default (paper) PPO settings."""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

from ppo_jax.core.config import PRESETS, ConfigError, PPOConfig, apply_overrides

# The paper's set-up for the constructed environments (appendix "Experimental setups" and the
# authors' code): tabular policies, advantage = reward - batch mean, normalised per minibatch.
_BANDIT = dict(
    network="tabular",
    baseline="batch-mean",
    normalize_advantages=True,
    gamma=1.0,
    gae_lambda=1.0,
    beta_bias_init=-4.0,
    lr=0.1,
    epochs=10,
    adam_eps=1e-8,
)


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    name: str
    target: str  # "module:Class"; the class's dataclass fields are the env parameters
    description: str
    ppo_defaults: Mapping[str, Any]
    presets: tuple[str, ...] = ()  # names in ppo_jax.core.config.PRESETS that apply (MJX tasks)
    # The task's own keys under every preset (the policy family). A preset starts from PPOConfig's
    # defaults plus these, not from `ppo_defaults`: those are the paper preset's, and its keys that
    # the Brax preset leaves unset (value_lr=2e-5) would otherwise leak into it.
    preset_base: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def env_class(self) -> type:
        module, cls = self.target.split(":")
        return getattr(importlib.import_module(module), cls)

    def default_params(self) -> Any:
        return self.env_class()()

    def default_config(self, preset: str | None = None) -> PPOConfig:
        if preset is None:
            return PPOConfig(**self.ppo_defaults)
        if preset not in self.presets:
            allowed = ", ".join(self.presets) if self.presets else "none (the defaults are the paper's set-up)"
            raise ConfigError(f"--preset {preset!r} does not apply to {self.name}; allowed: {allowed}")
        return PPOConfig(**dict(self.preset_base, **PRESETS[preset]))


ENVS: dict[str, EnvSpec] = {
    spec.name: spec
    for spec in [
        EnvSpec(
            "single-peak",
            "envs.bandits:SinglePeak",
            "reward 1 on (-1.0, -0.8), 0 elsewhere, noise N(0, 0.1^2); failure mode 1",
            dict(_BANDIT, policy="gaussian", iterations=100, batch_size=512, minibatches=16),
        ),
        EnvSpec(
            "double-peak",
            "envs.bandits:DoublePeak",
            "peaks 1.1 at a=-2 and 0.9 at a=+1, noise N(0, 0.1^2); failure mode 2",
            dict(_BANDIT, policy="gaussian", iterations=100, batch_size=512, minibatches=16, epochs=20),
        ),
        EnvSpec(
            "discrete-bandit",
            "envs.bandits:DiscreteBandit",
            "n arms: one pays 1.0, ~n/2 pay ~0.5, the rest ~0; failure mode 3",
            dict(_BANDIT, policy="softmax", iterations=50, batch_size=32, minibatches=1),
        ),
        EnvSpec(
            "contextual-bandit",
            "envs.bandits:ContextualBandit",
            "one-hot context, the optimal arm depends on it (needs an MLP policy)",
            dict(
                policy="softmax",
                network="mlp",
                baseline="value",
                iterations=100,
                batch_size=256,
                minibatches=4,
                epochs=4,
                lr=3e-3,
                gamma=1.0,
                gae_lambda=1.0,
            ),
        ),
    ]
}

# The paper's eight MuJoCo tasks (and ant) on MJX; defaults: the paper preset, Gaussian policy.
_MJX_TASK = dict(policy="gaussian")  # what every preset of an MJX task adds to the preset itself
for _name, _cls, _what in [
    ("walker2d", "Walker2d", "Walker2d, MJX (brax)"),
    ("humanoid", "Humanoid", "Humanoid, MJX (brax); actions [-0.4, 0.4]"),
    ("swimmer", "MJXSwimmer", "Swimmer on brax's model, built here on MJX (brax's has no MJX backend)"),
    ("hopper", "Hopper", "Hopper, MJX (brax)"),
    ("halfcheetah", "HalfCheetah", "HalfCheetah, MJX (brax)"),
    ("inverted-pendulum", "InvertedPendulum", "InvertedPendulum, MJX (brax); actions [-3, 3]"),
    ("reacher", "Reacher", "Reacher, MJX (brax)"),
    ("inverted-double-pendulum", "InvertedDoublePendulum", "InvertedDoublePendulum, MJX (brax)"),
    ("ant", "Ant", "Ant, MJX (brax); not in the paper, Brax's speed benchmark"),
]:
    ENVS[_name] = EnvSpec(
        _name,
        f"envs.mjx:{_cls}",
        _what,
        dict(PRESETS["paper"], **_MJX_TASK),
        presets=("paper", "brax"),
        preset_base=_MJX_TASK,
    )


def get_spec(name: str) -> EnvSpec:
    """The spec of `name`: one of ENVS, or `playground:TASK` (a MuJoCo Playground suite task, an
    optional extra; checked here without importing Playground)."""
    if isinstance(name, str) and name.startswith("playground:"):
        return _playground_spec(name.split(":", 1)[1])
    if name not in ENVS:
        raise ConfigError(
            f"unknown environment {name!r}; allowed: {', '.join(ENVS)}, or playground:TASK (see `ppo-jax envs`)"
        )
    return ENVS[name]


def _playground_spec(task: str) -> EnvSpec:
    from envs import playground

    playground.check_task(task)
    # Playground's suite tasks are MJX scenes like the paper's: the same presets and defaults.
    return EnvSpec(
        f"playground:{task}",
        f"envs.playground:{task}",
        f"MuJoCo Playground {task} (DeepMind Control Suite on MJX)",
        dict(PRESETS["paper"], **_MJX_TASK),
        presets=("paper", "brax"),
        preset_base=_MJX_TASK,
    )


def make(name: str, **params: Any) -> Any:
    """The environment `name` with its parameters (e.g. `make('discrete-bandit', num_actions=10)`).

    Bad parameters raise ConfigError (the classes check themselves in `__post_init__`)."""
    spec = get_spec(name)
    env = spec.env_class()()
    fields = {f.name for f in dataclasses.fields(env)}
    for key in params:
        if key not in fields:
            raise ConfigError(
                f"unknown key 'env.{key}' for {name}; allowed: " + ", ".join(f"env.{f}" for f in sorted(fields))
            )
    return dataclasses.replace(env, **params)


def make_from_text(name: str, overrides: Mapping[str, str]) -> Any:
    """As `make`, with parameter values given as text (from `--set env.KEY=VALUE`)."""
    return apply_overrides(get_spec(name).env_class()(), overrides, prefix="env.")

"""CLI names -> environment classes (imported on demand) and each one's default (paper) PPO settings.

The built-in environments are in `ENVS`. An environment of one's own gets a name with
`register(name, entry_point, kwargs=..., ppo_defaults=...)` (in the process that uses it), or, for
every process, with an entry point in the group `ppo_jax.envs` of an installed package's metadata
(read lazily by `get_spec`, the first time a name is not found):

    [project.entry-points."ppo_jax.envs"]
    target = "my_package.envs:TARGET_SPEC"    # an EnvSpec, or the environment class itself

Every run folder records its environment's entry point (config.json and policy.json:
`env_entry_point`), so a later process that never registered the name rebuilds the environment
from it (`spec_for_run`): `ppo-jax eval`, `render` and `load_policy` serve such a run as long as
the module is importable there.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import importlib.metadata
import re
from collections.abc import Mapping
from typing import Any

from ppo_jax.core.config import PRESETS, ConfigError, PPOConfig, apply_overrides, unknown_key_error
from ppo_jax.core.spaces import Discrete

ENTRY_POINT_GROUP = "ppo_jax.envs"
_TARGET = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")
# Classes registered as objects rather than by module path (e.g. defined in a notebook, whose
# module `__main__` a later process cannot import): found here by their target first.
_CLASSES: dict[str, type] = {}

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
    """What an environment's name stands for.

    - `name`: the name (`ppo-jax train NAME`, `envs.make(NAME)`, config.json's `env`).
    - `target`: `"module:Class"`, the environment's class: a frozen dataclass whose fields are its
      parameters (`--set env.KEY=VALUE`, `envs.make(NAME, KEY=VALUE)`). Recorded in every run
      folder, so that another process finds the class again.
    - `description`: one line for `ppo-jax envs`.
    - `ppo_defaults`: the PPOConfig keys `ppo-jax train NAME` starts from (`default_config()`);
      without a `policy`, the policy is softmax for a Discrete action space, else gaussian.
    - `presets`: names in ppo_jax.core.config.PRESETS that apply (`--preset`; the MJX tasks').
    - `preset_base`: what every preset adds to its own keys (the MJX tasks' policy family).
    - `kwargs`: parameter values that replace the class's defaults (`register(..., kwargs=...)`).
    """

    name: str
    target: str
    description: str
    ppo_defaults: Mapping[str, Any]
    presets: tuple[str, ...] = ()
    # A preset starts from PPOConfig's defaults plus these, not from `ppo_defaults`: those are the
    # paper preset's, and its keys that the Brax preset leaves unset (value_lr=2e-5) would
    # otherwise leak into it.
    preset_base: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def env_class(self) -> type:
        if self.target in _CLASSES:
            return _CLASSES[self.target]
        module, attr = self.target.split(":")
        found: Any = importlib.import_module(module)
        for part in attr.split("."):
            found = getattr(found, part)
        return found

    def default_params(self) -> Any:
        return self.env_class()(**self.kwargs)

    def default_config(self, preset: str | None = None) -> PPOConfig:
        if preset is None:
            defaults = dict(self.ppo_defaults)
            if "policy" not in defaults:
                discrete = isinstance(self.default_params().action_space, Discrete)
                defaults["policy"] = "softmax" if discrete else "gaussian"
            return PPOConfig(**defaults)
        if preset not in self.presets:
            allowed = ", ".join(self.presets) if self.presets else "none (the defaults are the paper's set-up)"
            raise ConfigError(f"preset {preset!r} does not apply to {self.name}; allowed: {allowed}")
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


BUILTIN = frozenset(ENVS)


def get_spec(name: str) -> EnvSpec:
    """The spec of `name`: one of ENVS (built in, or registered), `playground:TASK` (a MuJoCo
    Playground suite task, an optional extra; checked here without importing Playground), or an
    entry point of the group `ppo_jax.envs` (loaded now, then kept in ENVS)."""
    if isinstance(name, str) and name.startswith("playground:"):
        return _playground_spec(name.split(":", 1)[1])
    if name not in ENVS and isinstance(name, str):
        _load_entry_point(name)
    if name not in ENVS:
        close = f" (did you mean {found[0]!r}?)" if (found := _close(name)) else ""
        raise ConfigError(
            f"unknown environment {name!r}{close}; allowed: {', '.join(ENVS)}, or playground:TASK "
            "(see `ppo-jax envs`), or one registered with envs.register"
        )
    return ENVS[name]


def _close(name: Any) -> list[str]:
    return difflib.get_close_matches(name, list(ENVS), n=1) if isinstance(name, str) else []


def _playground_spec(task: str) -> EnvSpec:
    from envs import playground  # deferred: JAX (this module is read before JAX is imported)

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


# ---- registering environments of one's own ----------------------------------------------------------


def register(
    name: str,
    entry_point: str | type,
    kwargs: Mapping[str, Any] | None = None,
    ppo_defaults: Mapping[str, Any] | None = None,
    description: str | None = None,
) -> EnvSpec:
    """Gives an environment class a name, as gymnasium's `register(id, entry_point, kwargs)`:
    `ppo-jax`'s commands and `envs.make(name)` find it, and every run folder of it records its
    entry point. Returns the spec (also in ENVS).

    `entry_point` is the class as `"module:Class"` or the class itself (a frozen dataclass whose
    fields are its parameters); `kwargs` replace some of its defaults; `ppo_defaults` are the
    PPOConfig keys its runs start from (`EnvSpec.default_config`). Registering a name again
    replaces the earlier registration (a notebook cell run twice); the built-in names are refused.
    Everything is checked now (the class is imported and built with `kwargs`, the defaults are
    validated against its action space): a ConfigError names the first bad value."""
    if not (isinstance(name, str) and name and name == name.strip() and not any(c.isspace() for c in name)):
        raise ConfigError(f"environment name {name!r} is invalid; allowed: a non-empty name without spaces")
    if name in BUILTIN or name.startswith("playground:"):
        raise ConfigError(f"environment name {name!r} is built in; allowed: another name")
    if isinstance(entry_point, type):
        target = f"{entry_point.__module__}:{entry_point.__qualname__}"
        _CLASSES[target] = entry_point
    elif isinstance(entry_point, str) and _TARGET.match(entry_point):
        target = entry_point
    else:
        raise ConfigError(
            f"entry_point={entry_point!r} of {name!r} is invalid; allowed: 'module:Class' or the class itself"
        )
    spec = EnvSpec(
        name,
        target,
        description if description is not None else f"registered: {target}",
        dict(ppo_defaults or {}),
        kwargs=dict(kwargs or {}),
    )
    check_spec(spec)
    ENVS[name] = spec
    return spec


def check_spec(spec: EnvSpec) -> None:
    """ConfigError unless `spec`'s class imports, is a dataclass, builds with its kwargs, and its
    PPO defaults are PPOConfig keys that serve its action space."""
    from ppo_jax.core.distributions import make_family  # deferred: JAX (as above)

    try:
        cls = spec.env_class()
    except (ImportError, AttributeError, ValueError) as err:
        raise ConfigError(
            f"environment {spec.name!r}: its entry point {spec.target!r} cannot be imported "
            f"({type(err).__name__}: {err}); allowed: a 'module:Class' importable here (on the Python path)"
        ) from None
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise ConfigError(
            f"environment {spec.name!r}: {spec.target} is not a dataclass; "
            "allowed: a frozen dataclass whose fields are its parameters"
        )
    fields = [f.name for f in dataclasses.fields(cls)]
    for key in spec.kwargs:
        if key not in fields:
            raise unknown_key_error(key, fields, "parameter", of=spec.name)
    config_keys = [f.name for f in dataclasses.fields(PPOConfig)]
    for key in spec.ppo_defaults:
        if key not in config_keys:
            raise unknown_key_error(key, config_keys, "ppo_defaults key", of=spec.name)
    try:
        env = spec.default_params()
    except TypeError as err:  # e.g. a field without a default
        raise ConfigError(
            f"environment {spec.name!r}: {spec.target} cannot be built from kwargs={dict(spec.kwargs)!r} ({err}); "
            "allowed: a default for every field, or the missing ones in kwargs"
        ) from None
    for attribute in ("observation_size", "action_space", "reset", "step"):
        if not hasattr(env, attribute):
            raise ConfigError(
                f"environment {spec.name!r} ({spec.target}) has no {attribute}; allowed: an environment "
                "with observation_size, action_space, reset and step (docs/environments.md)"
            )
    try:
        make_family(spec.default_config().validate(), env.action_space)
    except ConfigError as err:
        raise ConfigError(f"environment {spec.name!r}: ppo_defaults: {err}") from None


def _load_entry_point(name: str) -> None:
    """Registers the entry point `name` of the group ENTRY_POINT_GROUP, if an installed package
    declares one; its object is an EnvSpec (of that name) or an environment class."""
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if entry.name == name:
            _register_entry_point(entry)
            return


def _register_entry_point(entry: Any) -> EnvSpec:
    try:
        loaded = entry.load()
    except Exception as err:  # a plugin's import may fail in any way: one line naming it
        raise ConfigError(
            f"environment {entry.name!r}: the entry point {entry.value!r} ({ENTRY_POINT_GROUP}) fails to load "
            f"({type(err).__name__}: {err}); allowed: an importable EnvSpec or environment class"
        ) from None
    if isinstance(loaded, EnvSpec):
        if loaded.name != entry.name:
            raise ConfigError(
                f"entry point {entry.name!r} ({ENTRY_POINT_GROUP}) holds the EnvSpec of {loaded.name!r}; "
                "allowed: an EnvSpec of the entry point's own name"
            )
        check_spec(loaded)
        ENVS[entry.name] = loaded
        return loaded
    return register(entry.name, entry.value if isinstance(loaded, type) else loaded)


def entry_point_errors() -> list[str]:
    """Registers every entry point of ENTRY_POINT_GROUP not yet in ENVS (for `ppo-jax envs`);
    returns the one-line errors of those that fail to load."""
    errors = []
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if entry.name not in ENVS:
            try:
                _register_entry_point(entry)
            except ConfigError as err:
                errors.append(str(err))
    return errors


def spec_for_run(name: str, target: str | None) -> EnvSpec:
    """The spec of a recorded run's environment `name` whose class the run recorded as `target`
    (None in folders written before it was recorded): `get_spec(name)`, or, where this process
    has not registered the name, `target` registered now under it."""
    try:
        spec = get_spec(name)
    except ConfigError:
        if target is None or not isinstance(name, str) or name.startswith("playground:"):
            raise
        return register(name, target, description=f"recorded in a run folder: {target}")
    if target is not None and spec.target != target:
        raise ConfigError(
            f"environment {name!r} was recorded as {target}, but {spec.target} has that name here; "
            "allowed: the class the run was trained with (register it under that name)"
        )
    return spec


def make(name: str, **params: Any) -> Any:
    """The environment `name` with its parameters (e.g. `make('discrete-bandit', num_actions=10)`).

    Bad parameters raise ConfigError (the classes check themselves in `__post_init__`)."""
    spec = get_spec(name)
    env = spec.default_params()
    fields = [f.name for f in dataclasses.fields(env)]
    for key in params:
        if key not in fields:
            raise unknown_key_error(key, fields, "parameter", of=name)
    return dataclasses.replace(env, **params)


def make_from_text(name: str, overrides: Mapping[str, str]) -> Any:
    """As `make`, with parameter values given as text (from `--set env.KEY=VALUE`)."""
    return apply_overrides(get_spec(name).default_params(), overrides, prefix="env.")

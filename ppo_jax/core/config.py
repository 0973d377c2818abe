"""The static run configuration: a frozen, hashable dataclass, its validation, and `--set` parsing.

Every setting is declared once, as a field of `PPOConfig`; a field's metadata says whether it is a
choice among names (`choice`) and whether a program carries it per run as data ("packed":
`packed_float`, `packed_choice`, `packed_flag`). Everything else that lists settings is derived from
those declarations: `SWEEPABLE` (the packed floats, which the trainer reads from a `Hyperparams`
pytree so that `jax.vmap` can map over them), `PACKED_CHOICES` (the objective, the policy family,
reward scaling and advantage normalisation, which a packed program selects by:
ppo_jax.core.packing), `PACKED` (both), `CHOICES_OF` (each choice's names), and the fields of
ppo_jax.core.hyperparams.Hyperparams. A choice travels in a program as its index among its names:
`choice_index` makes that code and `is_choice` reads it.

This module imports no JAX: the CLI validates input with it before anything is imported or compiled.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import operator
import types
import typing
from collections.abc import Mapping
from typing import Any

OBJECTIVES = ("clip", "kl-forward", "kl-reverse", "none")
POLICIES = ("gaussian", "beta", "softmax", "discretized")
DISCRETE_POLICIES = ("softmax",)
CONTINUOUS_POLICIES = tuple(p for p in POLICIES if p not in DISCRETE_POLICIES)
NETWORKS = ("tabular", "mlp")
REWARD_SCALINGS = ("none", "constant", "return-std")
BASELINES = ("value", "batch-mean")
ACTIVATIONS = ("tanh", "relu", "swish")
GAUSSIAN_SCALES = ("exp", "softplus")  # std = exp(log_scale), or softplus(scale_raw) + 1e-3 (Brax's)
# How advantages and value targets are estimated (ppo_jax.core.advantages.estimate): "gae", or
# "brax", what Brax's PPO loss computes (its compute_gae: truncated steps dropped, a one-step
# advantage on the lambda-return of the next step).
ADVANTAGE_ESTIMATORS = ("gae", "brax")
# Seeds one command accepts, `ppo-jax train` and `ppo-jax experiment` alike (a key each, in one
# vmapped batch per program).
MAX_SEEDS = 2**20
# Weight initialisers of the MLPs (ppo_jax.core.networks): "orthogonal" (the paper's code: gain
# sqrt 2, policy heads 0.01, value head 1), or "lecun_uniform" (Brax's MLP, every layer).
KERNEL_INITS = ("orthogonal", "lecun_uniform")
# How a finished episode restarts (ppo_jax.core.environment.AutoReset): "fresh", a fresh reset with a new key;
# "pool", from a fresh reset drawn for each env once per unroll; "first", from the state the env
# was first reset to (Brax's AutoResetWrapper).
RESET_MODES = ("fresh", "pool", "first")
# When an iteration's observations enter the running statistics (normalize_observations):
# "after-sgd", the SGD trains on the observations as the rollout normalised them and the statistics
# take them afterwards; "before-sgd", Brax's, the statistics take them first and the SGD trains on
# them normalised with the updated statistics (the rollout's log-probs came from the old ones, so
# the first minibatch's ratio is not 1).
OBS_STATS_UPDATES = ("after-sgd", "before-sgd")


# PPO settings for the MJX tasks (`--preset NAME`). `paper`: the paper's MuJoCo hyperparameter
# table, and the tasks' defaults; its 2000 samples per iteration and minibatches of 64 become
# 2048 = 32 envs x 64 steps in 32 minibatches (2000 does not divide into 64s), 489 iterations
# ~ 1M steps. `brax`: Brax's PPO defaults, for side-by-side runs: 4096 envs x 80 steps (Brax's
# 16 unrolls of 5) = 327,680 samples in 32 minibatches, 4 epochs, its network sizes, swish
# activations and lecun_uniform initialisation, its advantage estimator, its unclipped observation
# z-scores and their statistics' update before the SGD, its restart of a finished episode from
# the env's first state (reset_mode="first"), and its Gaussian:
# tanh-squashed into the box, std = softplus(raw) + 1e-3 from a head of the policy net (about 0.69
# on average at the start). Ant's control cost 0.5 sum a^2 is ~2.06 per step under a clipped
# N(0, 1) and ~1.07 under this one, against a survival bonus of 1: with the former, ending
# episodes early pays. docs/benchmarks.md compares the preset with Brax's PPO line by line.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(
        network="mlp",
        baseline="value",
        iterations=489,
        batch_size=2048,
        num_envs=32,
        minibatches=32,
        epochs=10,
        gamma=0.99,
        gae_lambda=0.95,
        lr=3e-4,
        value_lr=2e-5,
        adam_eps=1e-5,
        anneal_lr=True,
        clip_eps=0.2,
        kl_beta=3.0,
        hidden_sizes=(64, 64),
        activation="tanh",
        normalize_observations=True,
        obs_clip=10.0,
        reward_scaling="return-std",
        reward_clip=10.0,
        normalize_advantages=True,
        beta_bias_init=0.0,
        eval_envs=128,
    ),
    "brax": dict(
        network="mlp",
        baseline="value",
        iterations=31,
        batch_size=4096 * 80,
        num_envs=4096,
        minibatches=32,
        epochs=4,
        gamma=0.97,
        gae_lambda=0.95,
        unroll_length=5,
        recompute_advantages=True,
        advantage_estimator="brax",
        lr=3e-4,
        adam_eps=1e-8,
        anneal_lr=False,
        clip_eps=0.3,
        entropy_coef=1e-2,
        hidden_sizes=(32, 32, 32, 32),
        value_hidden_sizes=(256, 256, 256, 256, 256),
        activation="swish",
        kernel_init="lecun_uniform",
        normalize_observations=True,
        obs_clip=None,
        obs_stats_update="before-sgd",
        reward_scaling="constant",
        reward_scale=10.0,
        normalize_advantages=True,
        beta_bias_init=0.0,
        eval_envs=128,
        tanh_squash=True,
        gaussian_scale="softplus",
        state_dependent_std=True,
        reset_mode="first",
    ),
}


# What `ppo-jax train --help` says of a key beyond its type and default, where the name alone does not.
FIELD_HELP: dict[str, str] = {
    "eval_envs": "evaluation episodes per seed, one per env of its own (0: no evaluation)",
    "num_evals": "evaluations per run, about evenly spaced at chunk ends; the last after the final iteration",
    "eval_deterministic": "evaluate the family's deterministic action (false: sample)",
}


class ConfigError(ValueError):
    """A bad value in a configuration; the message is one line that names it and what is allowed."""


# ---- how a field is declared -------------------------------------------------------------------
# A field's metadata: "choices", the values a choice allows (in the order their codes follow);
# "packed", whether a program carries the field per run as data.


def choice(default: str, names: tuple[str, ...]) -> Any:
    """A field that takes one of `names` and changes the program's code (a static choice)."""
    return dataclasses.field(default=default, metadata={"choices": names, "packed": False})


def packed_choice(default: str, names: tuple[str, ...]) -> Any:
    """A field that takes one of `names`, carried per run as its index (`choice_index`): runs that
    differ in it can share a program, which then selects each run's by its code."""
    return dataclasses.field(default=default, metadata={"choices": names, "packed": True})


def packed_flag(default: bool) -> Any:
    """A true/false choice carried per run as the flag itself."""
    return dataclasses.field(default=default, metadata={"choices": (False, True), "packed": True})


def packed_float(default: float) -> Any:
    """A float that every program reads per run from its `Hyperparams` (a traced value, never a
    constant of the code), so that a sweep of it is one program (`--set lr=0.1,0.03`,
    `Hyperparams.grid`)."""
    return dataclasses.field(default=default, metadata={"packed": True})


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Everything that fixes one compiled PPO program (plus defaults for the sweepable floats).

    `batch_size` is the number of samples collected per iteration per seed: `num_envs` parallel
    environments each run `batch_size // num_envs` steps (`num_envs=None` means one step per env).
    """

    # The two design choices under study.
    objective: str = packed_choice("clip", OBJECTIVES)
    policy: str = packed_choice("gaussian", POLICIES)
    # Run length and batch shape.
    iterations: int = 100
    batch_size: int = 512
    num_envs: int | None = None
    epochs: int = 10
    minibatches: int = 16
    # Sweepable floats (packed_float: defaults for the `Hyperparams` pytree; value_coef, value_clip_eps
    # and reward_scale below are too).
    lr: float = packed_float(3e-4)
    clip_eps: float = packed_float(0.2)
    kl_beta: float = packed_float(3.0)
    entropy_coef: float = packed_float(0.0)
    # Returns and advantages.
    gamma: float = 0.99
    gae_lambda: float = 0.95
    # The advantage estimate restarts every this many steps of an env's rollout, as Brax's does per
    # unroll (a last segment may be shorter; None: only at episode ends).
    unroll_length: int | None = None
    # Brax's PPO estimates each minibatch's advantages in its loss, with the value net of that
    # moment: a minibatch is then whole unrolls (needs unroll_length dividing batch_size // num_envs).
    recompute_advantages: bool = False
    # One of ADVANTAGE_ESTIMATORS, for the value baseline (the batch-mean baseline ignores it).
    advantage_estimator: str = choice("gae", ADVANTAGE_ESTIMATORS)
    baseline: str = choice("value", BASELINES)
    normalize_advantages: bool = packed_flag(True)
    # Record the metric advantage_hist: each iteration's z-scored advantages counted over fixed
    # bins (ppo_jax.core.advantage_histogram); off, the program computes everything else as on.
    advantage_histogram: bool = True
    # Losses and optimiser.
    value_coef: float = packed_float(0.5)
    clip_value: bool = False
    value_clip_eps: float = packed_float(0.2)
    value_lr: float | None = None
    max_grad_norm: float | None = None
    anneal_lr: bool = False
    adam_eps: float = 1e-8
    # Normalisation of inputs and rewards.
    normalize_observations: bool = False
    obs_clip: float | None = 10.0  # None: no clip (Brax's running_statistics.normalize)
    obs_stats_update: str = choice("after-sgd", OBS_STATS_UPDATES)
    reward_scaling: str = packed_choice("none", REWARD_SCALINGS)
    reward_scale: float = packed_float(1.0)
    reward_clip: float = 10.0
    # Networks and policy parameterisation.
    network: str = choice("mlp", NETWORKS)
    hidden_sizes: tuple[int, ...] = (64, 64)
    value_hidden_sizes: tuple[int, ...] | None = None  # None: the same as hidden_sizes
    activation: str = choice("tanh", ACTIVATIONS)
    kernel_init: str = choice("orthogonal", KERNEL_INITS)
    state_dependent_std: bool = False
    beta_bias_init: float = 0.0
    discrete_bins: int = 31
    clip_actions: bool = True
    # Gaussian only (the other families ignore both, as Gaussian ignores beta_bias_init): the env
    # action low + (high - low) (tanh(u) + 1) / 2 of the sample u (clip_actions is then moot), and
    # the std as exp(log_scale) or softplus(scale_raw) + 1e-3 (one of GAUSSIAN_SCALES).
    tanh_squash: bool = False
    gaussian_scale: str = choice("exp", GAUSSIAN_SCALES)
    # Episodes (None: the environment's own limit), and how a finished one restarts (RESET_MODES).
    max_episode_steps: int | None = None
    reset_mode: str = choice("fresh", RESET_MODES)
    # Evaluation (ppo_jax.core.evaluation): one whole episode on each of `eval_envs` envs of its own per
    # seed (0: none), `num_evals` times per run (FIELD_HELP says when), with the family's
    # deterministic action unless told otherwise.
    eval_envs: int = 0
    num_evals: int = 20
    eval_deterministic: bool = True

    # ---- derived sizes -------------------------------------------------------------------
    @property
    def envs_per_seed(self) -> int:
        return self.batch_size if self.num_envs is None else self.num_envs

    @property
    def trains_on_merged_stats(self) -> bool:
        """Whether the update trains on the rollout normalised again with the statistics that include
        it (obs_stats_update="before-sgd" with normalize_observations), not as the rollout normalised it."""
        return self.normalize_observations and self.obs_stats_update == "before-sgd"

    @property
    def steps_per_env(self) -> int:
        return self.batch_size // self.envs_per_seed

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.minibatches

    @property
    def env_steps(self) -> int:
        """Environment steps per seed over the whole run."""
        return self.iterations * self.batch_size

    def __post_init__(self):
        for name, hint in _config_hints().items():
            value = getattr(self, name)
            plain = python_value(value, hint)
            if plain is not value:
                object.__setattr__(self, name, plain)

    def replace(self, **changes: Any) -> PPOConfig:
        """A copy with `changes`; an unknown key is a ConfigError naming it and its closest match."""
        unknown = sorted(set(changes) - set(_config_hints()))
        if unknown:
            raise unknown_key_error(unknown[0], _config_hints(), "config key")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        for name in ("hidden_sizes", "value_hidden_sizes"):
            if out[name] is not None:
                out[name] = list(out[name])
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PPOConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise unknown_key_error(unknown[0], sorted(known), "config key")
        values = dict(data)
        for name in ("hidden_sizes", "value_hidden_sizes"):
            if values.get(name) is not None:
                values[name] = tuple(values[name])
        return cls(**values)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    # ---- validation ----------------------------------------------------------------------
    def validate(self) -> PPOConfig:
        """Raises ConfigError naming the first bad value; returns self when all are valid."""
        _check_types(self)
        for name, names in CHOICES_OF.items():
            if names != (False, True):  # a flag's type check is its check
                _choice(name, getattr(self, name), names)
        for name in ("iterations", "batch_size", "epochs", "minibatches", "discrete_bins"):
            _at_least(name, getattr(self, name), 1)
        if self.discrete_bins < 2:
            raise ConfigError(f"discrete_bins={self.discrete_bins} is invalid; allowed: an integer >= 2")
        if self.num_envs is not None:
            _at_least("num_envs", self.num_envs, 1)
            if self.batch_size % self.num_envs:
                raise ConfigError(
                    f"batch_size={self.batch_size} is not divisible by num_envs={self.num_envs}; "
                    "allowed: batch_size a multiple of num_envs"
                )
        if self.unroll_length is not None:
            _at_least("unroll_length", self.unroll_length, 1)
        if self.recompute_advantages:
            if self.baseline != "value":
                raise ConfigError(
                    f"recompute_advantages=true needs baseline='value' (got {self.baseline!r}); "
                    "allowed: recompute_advantages=false"
                )
            if self.unroll_length is None or self.steps_per_env % self.unroll_length:
                raise ConfigError(
                    f"recompute_advantages=true needs unroll_length dividing the {self.steps_per_env} steps each "
                    f"env runs per iteration (got unroll_length={self.unroll_length}); allowed: a divisor of it"
                )
            if (self.batch_size // self.unroll_length) % self.minibatches:
                raise ConfigError(
                    f"recompute_advantages=true splits the {self.batch_size // self.unroll_length} unrolls of a "
                    f"batch into minibatches={self.minibatches}; allowed: a minibatches that divides them"
                )
        if self.batch_size % self.minibatches:
            raise ConfigError(
                f"batch_size={self.batch_size} is not divisible into minibatches={self.minibatches}; "
                "allowed: batch_size a multiple of minibatches"
            )
        if self.max_episode_steps is not None:
            _at_least("max_episode_steps", self.max_episode_steps, 1)
        _at_least("eval_envs", self.eval_envs, 0)
        _at_least("num_evals", self.num_evals, 1)
        for name in ("lr", "adam_eps", "clip_eps", "value_clip_eps", "reward_clip", "reward_scale"):
            _positive(name, getattr(self, name))
        for name in ("value_lr", "max_grad_norm", "obs_clip"):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name), or_none=True)
        for name in ("kl_beta", "entropy_coef", "value_coef"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}={value} is invalid; allowed: a finite number >= 0")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise ConfigError(f"{name}={value} is invalid; allowed: a number in [0, 1]")
        if not math.isfinite(self.beta_bias_init):
            raise ConfigError(f"beta_bias_init={self.beta_bias_init} is invalid; allowed: a finite number")
        for name in ("hidden_sizes", "value_hidden_sizes"):
            sizes = getattr(self, name)
            if sizes is not None and (not sizes or any(h < 1 for h in sizes)):
                raise ConfigError(f"{name}={list(sizes)} is invalid; allowed: {_ALLOWED_TEXT[name]}")
        if self.network == "tabular" and self.baseline == "value":
            raise ConfigError(
                "baseline='value' needs network='mlp' (a tabular policy has no value network); "
                "allowed with network='tabular': baseline='batch-mean'"
            )
        return self


# ---- what the declarations give -----------------------------------------------------------------

# Each choice's names, in field order: a packed program carries a named choice as its index here.
CHOICES_OF: dict[str, tuple[Any, ...]] = {
    f.name: f.metadata["choices"] for f in dataclasses.fields(PPOConfig) if "choices" in f.metadata
}
# The floats a `Hyperparams` pytree carries and that `jax.vmap` may map over, in field order.
SWEEPABLE = tuple(
    f.name for f in dataclasses.fields(PPOConfig) if f.metadata.get("packed") and "choices" not in f.metadata
)
# The choices a packed program carries per run (each costs a select only where its runs differ in it).
PACKED_CHOICES = tuple(
    f.name for f in dataclasses.fields(PPOConfig) if f.metadata.get("packed") and "choices" in f.metadata
)
# Every field a program carries per run: configurations that differ only in these can share one.
PACKED = SWEEPABLE + PACKED_CHOICES


def choice_index(setting: str, value: Any) -> int:
    """The code of `value` of the choice `setting` in a program (its place in `CHOICES_OF[setting]`);
    ConfigError for a value the setting does not allow."""
    names = CHOICES_OF[setting]
    if value not in names:
        raise ConfigError(f"{setting}={value!r} is not known; allowed: {', '.join(map(str, names))}")
    return names.index(value)


def is_choice(code: Any, setting: str, value: Any) -> Any:
    """Whether a run's `code` of the choice `setting` (a `Hyperparams` field, traced or not) is
    `value`: the one reader of the codes `choice_index` makes."""
    return code == choice_index(setting, value)


# The sweepable floats each objective's loss reads (the others it ignores; clip_eps also sets the
# clip_fraction diagnostic under every objective).
OBJECTIVE_READS: dict[str, tuple[str, ...]] = {
    "clip": ("clip_eps",),
    "kl-forward": ("kl_beta",),
    "kl-reverse": ("kl_beta",),
    "none": (),
}
if set(OBJECTIVE_READS) != set(OBJECTIVES):
    raise ImportError(f"OBJECTIVE_READS names {', '.join(OBJECTIVE_READS)}, not the objectives {', '.join(OBJECTIVES)}")


def unread_floats(config: PPOConfig) -> dict[str, str]:
    """The sweepable floats `config`'s training does not read, each with the reason."""
    reads = OBJECTIVE_READS[config.objective]
    unread = {}
    if "kl_beta" not in reads:
        unread["kl_beta"] = f"objective={config.objective!r} does not read it"
    if "clip_eps" not in reads:
        unread["clip_eps"] = f"objective={config.objective!r} does not read it (only the clip_fraction metric does)"
    if config.baseline != "value":
        unread["value_coef"] = f"baseline={config.baseline!r} has no value loss"
        unread["value_clip_eps"] = f"baseline={config.baseline!r} has no value loss"
    elif not config.clip_value:
        unread["value_clip_eps"] = "clip_value=false does not read it"
    if config.reward_scaling != "constant":
        unread["reward_scale"] = f"reward_scaling={config.reward_scaling!r} does not read it"
    return unread


def check_seeds(seeds: int) -> None:
    """The `--seeds` bound of every command (MAX_SEEDS), as one line naming the value."""
    if not 1 <= seeds <= MAX_SEEDS:
        raise ConfigError(f"--seeds {seeds} is invalid; allowed: an integer in [1, {MAX_SEEDS}]")


SEEDS_ALLOWED = "a sequence of one or more integers in [0, 2^32)"


def seed_list(seeds: Any, distinct: bool = True) -> list[int]:
    """`seeds` as a list of Python ints, or a ConfigError naming the bad value: the one check of
    every Python entry that takes seeds (run_seeds, run_packed, grid_runs, seed_keys). A seed is an
    integer in [0, 2^32) (a Python, NumPy or JAX integer; not a float, even 2.0, nor a bool); a
    bare integer is refused rather than guessed at (seed n alone, or n seeds?). With `distinct`, a
    repeated seed is refused: a seed's run depends on nothing else, so a second copy of it is the
    same run again, counted twice in every mean and interval. seed_keys alone allows repeats, as
    a key per run: a grid's points share their seeds."""
    if isinstance(seeds, bool) or _is_integer(seeds):
        n = int(seeds)
        raise ConfigError(
            f"seeds={seeds!r} is one integer; allowed: a sequence of seeds, e.g. range({n}) "
            f"for seeds 0 .. {n - 1} or [{n}] for seed {n} alone"
        )
    try:
        if isinstance(seeds, (str, bytes)):
            raise TypeError
        listed = list(seeds)
    except TypeError:
        raise ConfigError(f"seeds={seeds!r} is not a sequence; allowed: {SEEDS_ALLOWED}") from None
    shown = f"seeds={[_plain(s) for s in listed]!r}" if len(listed) <= 20 else f"seeds (of {len(listed)})"
    if not listed:
        raise ConfigError(f"{shown} is empty; allowed: {SEEDS_ALLOWED}")
    values = []
    for s in listed:
        if not _is_integer(s):
            raise ConfigError(f"{shown} is invalid: {_plain(s)!r} is not an integer; allowed: {SEEDS_ALLOWED}")
        value = int(s)
        if not 0 <= value < 2**32:
            raise ConfigError(f"{shown} is invalid: {value} is out of range; allowed: {SEEDS_ALLOWED}")
        values.append(value)
    if distinct and len(set(values)) != len(values):
        twice = next(v for i, v in enumerate(values) if v in values[:i])
        raise ConfigError(
            f"{shown} repeats seed {twice}; allowed: {SEEDS_ALLOWED.replace('integers', 'distinct integers')} "
            "(a seed twice is the same run twice)"
        )
    return values


def _is_integer(value: Any) -> bool:
    """An integer scalar (int, NumPy or JAX integer; operator.index takes it) that is not a bool."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return False
    if _is_array(value) and getattr(value, "ndim", 0) != 0:
        return False
    try:
        operator.index(value)
    except TypeError:
        return False
    return True


def _plain(value: Any) -> Any:
    """A NumPy or JAX value as its Python value, for a one-line message (np.float64(1.5) -> 1.5)."""
    return value.tolist() if _is_array(value) and hasattr(value, "tolist") else value


def unknown_key_error(key: str, known: Any, what: str = "key", prefix: str = "", of: str = "") -> ConfigError:
    """The one-line error for an unknown `key` (of `of`, e.g. an environment) among `known` (names
    without `prefix`), naming the closest known one when there is one (`clipeps` -> `clip_eps`),
    then every allowed one."""
    known = list(known)
    close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
    hint = f" (did you mean {prefix + close[0]!r}?)" if close else ""
    listing = ", ".join(prefix + k for k in known) or "(none)"
    where = f" of {of}" if of else ""
    return ConfigError(f"unknown {what} {prefix + str(key)!r}{where}{hint}; allowed: {listing}")


def python_value(value: Any, hint: Any) -> Any:
    """`value` as the Python type a field of type `hint` holds, where it is a numpy or JAX scalar
    (np.int64(5) -> 5, np.float32(0.1) -> its float, np.bool_ -> bool) or, for a tuple field, a
    list or array (elements converted alike); anything else is returned as it is (the type check
    of `validate` judges it). A config of Python values stays hashable and JSON clean."""
    if type(value) in (int, float, bool, str, type(None)):
        return value
    origin = typing.get_origin(hint)
    if origin is tuple:
        if isinstance(value, (list, tuple)) or _is_array(value):
            element = typing.get_args(hint)[0]
            return tuple(python_value(v, element) for v in (value.tolist() if _is_array(value) else value))
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if arg is not type(None):
                plain = python_value(value, arg)
                if plain is not value:
                    return plain
        return value
    if _is_array(value) and getattr(value, "ndim", None) == 0:
        import numpy as np  # deferred: numpy (the CLI reads this module before numpy)

        try:
            scalar = np.asarray(value)[()]
        except Exception:  # e.g. a tracer: left as it is, for the type check to name
            return value
        if scalar.dtype.kind == "f" and scalar.dtype.itemsize < 8:
            # The shortest decimal that rounds to this float32 (np.float32(0.1) -> 0.1, not
            # 0.10000000149011612): the same float32 in the program, a clean number in config.json.
            return float(str(scalar))
        return scalar.item()
    return value


def _is_array(value: Any) -> bool:
    """A numpy scalar or array, or a JAX array (anything array-like with a dtype and .item), not a builtin."""
    return hasattr(value, "dtype") and hasattr(value, "item") and hasattr(value, "ndim")


_HINTS: dict[str, Any] = {}


def _config_hints() -> dict[str, Any]:
    """PPOConfig's field types, resolved once (get_type_hints is slow, and configs are made often)."""
    if not _HINTS:
        _HINTS.update(typing.get_type_hints(PPOConfig))
    return _HINTS


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name}={value!r} is not known; allowed: {', '.join(allowed)}")


def _at_least(name: str, value: int, low: int) -> None:
    if value < low:
        raise ConfigError(f"{name}={value} is invalid; allowed: an integer >= {low}")


def _positive(name: str, value: float, or_none: bool = False) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name}={value} is invalid; allowed: a finite number > 0{', or none' if or_none else ''}")


def _check_types(config: Any) -> None:
    hints = typing.get_type_hints(type(config))
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if not _matches(value, hints[field.name]):
            allowed = allowed_text(field.name, hints[field.name])
            raise ConfigError(f"{field.name}={value!r} has the wrong type; allowed: {allowed}")


def _matches(value: Any, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, arg) for arg in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if origin is tuple:
        return isinstance(value, tuple) and all(_matches(v, typing.get_args(hint)[0]) for v in value)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, hint)


# How `--help` and every error name what a field allows, where its type alone says less than is
# true (a layer size is an integer >= 1).
_ALLOWED_TEXT = {
    "hidden_sizes": "a comma-separated list of integers >= 1, e.g. 64,64",
    "value_hidden_sizes": "a comma-separated list of integers >= 1, e.g. 256,256, or none",
}


def allowed_text(name: str, hint: Any) -> str:
    """What field `name` (of type `hint`) allows, in the one wording `--help` and the errors share."""
    return _ALLOWED_TEXT.get(name, _describe(hint))


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "none"
    if origin is tuple:
        element = typing.get_args(hint)[0]
        plural = {bool: "true/false values", int: "integers", float: "numbers", str: "strings"}
        return f"a comma-separated list of {plural.get(element, str(element))}"
    return {bool: "true/false", int: "an integer", float: "a number", str: "a string"}.get(hint, str(hint))


# ---- `--set KEY=VALUE` parsing ---------------------------------------------------------------


def parse_value(name: str, text: str, hint: Any) -> Any:
    """Turns the text of `--set name=text` into a value of the field's type, or raises ConfigError
    naming the text and what is allowed, in the words `--help` uses (`allowed_text`)."""
    return _parse(name, text, hint, allowed_text(name, hint))


def _parse(name: str, text: str, hint: Any, allowed: str) -> Any:
    wrong = ConfigError(f"{name}={text!r} has the wrong type; allowed: {allowed}")
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if type(None) in args and text.strip().lower() in ("none", "null", ""):
            return None
        options = [arg for arg in args if arg is not type(None)]
        for arg in options:
            try:
                return _parse(name, text, arg, allowed)
            except ConfigError as err:
                if len(options) == 1:  # its own reason (an empty entry of a list), in the field's words
                    raise err from None
        raise wrong
    if origin is tuple:
        if not text.strip():
            return ()
        parts = comma_list(text, f"{name}={text!r}", allowed, distinct=False)
        try:
            return tuple(_parse(name, p, typing.get_args(hint)[0], allowed) for p in parts)
        except ConfigError:
            raise wrong from None
    if hint is bool:
        low = text.strip().lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise wrong
    if hint is int:
        try:
            return int(text)
        except ValueError:
            raise wrong from None
    if hint is float:
        try:
            return float(text)
        except ValueError:
            raise wrong from None
    return text


def comma_list(text: str, shown: str, allowed: str, distinct: bool = True) -> list[str]:
    """The entries of a comma-separated command-line value, each stripped; a ConfigError that
    starts with `shown` (how the message names the value, e.g. "--objective 'clip,,kl-forward'")
    for an empty entry (two commas in a row, a leading or trailing comma, nothing at all) and,
    with `distinct`, for an entry given twice. Every comma list of the CLI goes through here, so
    none drops an entry without a word."""
    entries = [t.strip() for t in text.split(",")]
    if "" in entries:
        raise ConfigError(f"{shown} has an empty entry; allowed: {allowed}")
    if distinct:
        for i, entry in enumerate(entries):
            if entry in entries[:i]:
                raise ConfigError(f"{shown} repeats {entry!r}; allowed: {allowed}")
    return entries


def field_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def apply_overrides(obj: Any, overrides: Mapping[str, str], *, prefix: str = "") -> Any:
    """Returns a copy of dataclass `obj` with the textual `overrides` parsed into its fields."""
    hints = field_hints(type(obj))
    known = [f.name for f in dataclasses.fields(obj)]
    changes = {}
    for key, text in overrides.items():
        if key not in hints:
            raise unknown_key_error(key, known, "key", prefix)
        changes[key] = parse_value(prefix + key, text, hints[key])
    return dataclasses.replace(obj, **changes)


def describe_fields(obj: Any, prefix: str = "") -> list[tuple[str, str, str]]:
    """(key, type, default) rows for `ppo-jax train --help`."""
    hints = field_hints(type(obj))
    rows = []
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if isinstance(value, tuple):
            value = ",".join(str(v) for v in value)
        rows.append((prefix + field.name, allowed_text(field.name, hints[field.name]), str(value)))
    return rows

"""What an experiment module defines, and the options every experiment takes: `Options`, its seeds
(`seeds_of`), one configuration's PPO config and env parameters (`configure`).

An experiment module defines:
    NAME, DESCRIPTION, KIND ("bandit": runs on a CPU; "mjx": MuJoCo, for the GPU; `--quick` on a CPU)
    plan(options) -> sweep.Sweep            the set-up as data, validated (ConfigError), nothing compiled
    claims(result) -> [report.Claim]         the paper's claims beside the measured numbers
    figures(result, out) -> [Path]           the figure(s), PNG and SVG (matplotlib imported inside)
and optionally
    seed_values(result, configuration) -> {name: [seeds]}   per-seed numbers (default values.final_values)
    run(sweep, log) -> sweep.SweepResult                      if it is not PPO training (score-weighting)
    report_sections(result, out) -> str                       more of report.md (tables; may write files)
    kind(sweep) -> str, description(sweep) -> str             where they depend on the set-up (range-considered:
                                                              its MuJoCo part, --tasks, is "mjx"); see kind_of
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import ModuleType
from typing import Any

from envs.registry import get_spec, make
from ppo_jax.core.config import ConfigError, apply_overrides, check_seeds


@dataclasses.dataclass(frozen=True)
class Options:
    """What the command line may change about an experiment's set-up."""

    seeds: int | None = None  # None: the experiment's (the paper's) number
    quick: bool = False  # a tiny budget that checks the plumbing
    config_sets: Mapping[str, str] = dataclasses.field(default_factory=dict)  # --set KEY=VALUE
    env_sets: Mapping[str, str] = dataclasses.field(default_factory=dict)  # --set env.KEY=VALUE
    tasks: tuple[str, ...] | None = None  # MJX: the tasks to run (default: the experiment's)


def kind_of(module: ModuleType, sweep: Any) -> str:
    """The kind of this set-up of the experiment: the module's `kind(sweep)` where its kind depends
    on the set-up (range-considered: its bandits, or its MuJoCo part with --tasks), else its KIND.
    The command line reads it for what an MJX experiment does differently (checkpoints during a
    run, compile processes on a GPU); `--list` shows KIND."""
    own = getattr(module, "kind", None)
    return own(sweep) if own is not None else module.KIND


def description_of(module: ModuleType, sweep: Any) -> str:
    """The report's description of this set-up: the module's `description(sweep)`, else DESCRIPTION."""
    own = getattr(module, "description", None)
    return own(sweep) if own is not None else module.DESCRIPTION


def seeds_of(options: Options, default: int, quick: int) -> tuple[int, ...]:
    n = (quick if options.quick else default) if options.seeds is None else options.seeds
    check_seeds(n)
    return tuple(range(n))


def configure(
    env_name: str,
    options: Options,
    swept: tuple[str, ...],
    config_changes: Mapping[str, Any],
    env_params: Mapping[str, Any] | None = None,
    preset: str | None = None,
) -> tuple[Any, dict[str, Any]]:
    """(PPOConfig, env parameters) of one configuration: the env's defaults (or `preset`), then the
    experiment's `config_changes` and `env_params`, then the user's --set values on top. A --set of
    a key the experiment sweeps (`swept`) is refused: it would collapse the sweep."""
    # deferred: the policy families import JAX and distrax (seconds); reading a results folder and
    # its report (description_of) needs neither.
    from ppo_jax.core.distributions import make_family

    for key in list(options.config_sets) + [f"env.{k}" for k in options.env_sets]:
        if key in swept:
            raise ConfigError(
                f"--set {key}=... changes what this experiment sweeps; allowed: keys other than {', '.join(swept)}"
            )
    spec = get_spec(env_name)
    config = apply_overrides(spec.default_config(preset).replace(**config_changes), options.config_sets).validate()
    env_defaults = make(env_name, **dict(env_params or {}))
    env = apply_overrides(env_defaults, options.env_sets, prefix="env.")
    make_family(config, env.action_space)
    params = {f.name: getattr(env, f.name) for f in dataclasses.fields(env)}
    return config, params

"""A sweep as data: its configurations x seeds (`Configuration`, `Sweep`), its results (`SweepResult`), and
its configurations packed into programs (`Program`, `group_programs`).

An experiment states its set-up as data: a `Sweep` of `Configuration`s (labels such as objective,
policy, an env parameter; the env; the PPO config; the seeds). `group_programs` groups configurations
into programs: configurations share one program when their PPO configs may pack
(ppo_jax.core.packing: they differ only in the objective, the policy family, the sweepable floats,
the reward scaling or advantage normalisation) and their envs differ at most in a *vmappable* env parameter (the
discrete bandit's arm count, see `VMAPPED_ENV_PARAMS`); every run of every such configuration is a
row of the same vmapped batch (ppo_jax.run.packed.run_packed, compiled once; ppo_jax.study.runner
runs them). Nothing here imports JAX, so that a plan is checked and a results folder read without it.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from envs.registry import make
from ppo_jax.core.config import ConfigError, PPOConfig
from ppo_jax.core.packing import program_key

# The most programs in flight that `ppo_jax.study.runner.run_sweep` accepts. One process's programs
# share its devices' compute stream and Python's lock: two already slow each other, and with 16 the
# appendix printed nothing for minutes (docs/mujoco.md, "What the appendix costs").
MAX_PROGRAM_WORKERS = 4
# MuJoCo programs checkpoint about this often per run (`run_sweep`'s checkpoints_per_run), so that a
# machine taken back mid-run loses at most a quarter of a program (a stop by SIGINT or SIGTERM
# checkpoints where it stops); an appendix program's checkpoint costs seconds (docs/mujoco.md). The
# bandits' programs take seconds and checkpoint only when stopped.
CHECKPOINTS_PER_RUN = 4


@dataclasses.dataclass(frozen=True)
class Configuration:
    """One point of a sweep: its coordinates (`labels`), what it runs, and on which seeds."""

    name: str  # unique within the sweep; a file name (letters, digits, _ - .)
    labels: Mapping[str, Any]  # e.g. {"objective": "clip", "policy": "softmax", "num_actions": 10}
    env_name: str
    env_params: Mapping[str, Any]
    config: PPOConfig
    seeds: tuple[int, ...]

    def make_env(self) -> Any:
        return make(self.env_name, **self.env_params)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "labels": dict(self.labels),
            "env": self.env_name,
            "env_params": dict(self.env_params),
            "ppo": self.config.to_dict(),
            "seeds": list(self.seeds),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Configuration:
        return cls(
            data["name"],
            dict(data["labels"]),
            data["env"],
            dict(data["env_params"]),
            PPOConfig.from_dict(data["ppo"]),
            tuple(data["seeds"]),
        )


@dataclasses.dataclass(frozen=True)
class Sweep:
    experiment: str
    configurations: tuple[Configuration, ...]
    # Iterations averaged for a run's final value: 1 for the bandits (the paper reads the last
    # iteration), more for MuJoCo returns, which are noisy from one iteration to the next.
    final_window: int = 1
    # The metrics kept of each configuration's runs (saved and returned; a configuration keeps
    # those of them it records): None keeps every metric. A sweep of hundreds of configurations
    # that reads a few of them keeps its results folder small (range-considered).
    metrics: tuple[str, ...] | None = None


@dataclasses.dataclass
class SweepResult:
    sweep: Sweep
    metrics: dict[str, dict[str, np.ndarray]]  # configuration name -> metric -> [seeds, iterations, ...]
    timing: dict[str, dict[str, Any]]  # configuration name -> its program's timing
    command: str = ""
    wall_seconds: float = 0.0  # summed over every command that wrote to the results folder
    device: str = ""
    saved: tuple[str, ...] = ()  # configurations whose metrics files in the output folder are final
    calls: int = 0  # commands that wrote to the results folder (0: not from a folder)

    def configuration(self, name: str) -> Configuration:
        return next(c for c in self.sweep.configurations if c.name == name)

    def select(self, **labels: Any) -> list[Configuration]:
        """The configurations whose labels include all of `labels`."""
        return [c for c in self.sweep.configurations if all(c.labels.get(k) == v for k, v in labels.items())]


# ---- env parameters that may vary inside one program ---------------------------------------------


def _restrict_arms(env: Any, state: Any, key: Any, num_active: Any, counts: tuple[int, ...]) -> Any:
    """One run's initial state on only `num_active` (one of `counts`) of the env's arms: the task a
    bandit of that many arms draws alone from the run's key (ppo_jax.core.train.Trainer.task_key),
    padded to the env's arms (DiscreteBandit.padded_task), and the absent arms' logits masked, so
    that they are never sampled. Every count's task is drawn and the run's selected: the draw of
    k arms is not a prefix of the draw of n (jax.random.normal's [2, n] draw and a permutation of
    n depend on n), so no one draw of n arms gives each k's."""
    # deferred: JAX and the trainer take seconds to import, and planning a sweep, grouping its
    # programs and reading its results folder (--replot) need neither.
    import jax
    import jax.numpy as jnp

    from ppo_jax.core.train import Trainer

    task_key = Trainer.task_key(key)
    drawn = [env.padded_task(dataclasses.replace(env, num_actions=k).sample_task(task_key)) for k in counts]
    chosen = [num_active == k for k in counts[:-1]]
    task = jax.tree_util.tree_map(lambda *tasks: jnp.select(chosen, tasks[:-1], tasks[-1]), *drawn)
    num_envs = state.env_state.obs.shape[0]
    tasks = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), task)
    params = dict(state.params)
    policy = params["policy"]["params"]  # the tabular softmax's one table (flax's "params" collection)
    params["policy"] = {
        **params["policy"],
        "params": {**policy, "logits": env.mask_absent_logits(policy["logits"], task)},
    }
    return state.replace(params=params, env_state=state.env_state.replace(task=tasks))


# (env name, parameter) -> how to give each run of one program its own value of the parameter:
# f(env, state, seed key, value, every value of the program) -> the run's initial state. The
# program is built for the largest value; f rewrites one run's initial state.
VMAPPED_ENV_PARAMS: dict[tuple[str, str], Callable[[Any, Any, Any, Any, tuple[Any, ...]], Any]] = {
    ("discrete-bandit", "num_actions"): _restrict_arms,
}


@dataclasses.dataclass(frozen=True)
class Program:
    """Configurations that share one compiled program, and the env it is built for."""

    configurations: tuple[Configuration, ...]
    env_params: Mapping[str, Any]
    vmapped: str | None  # the env parameter that varies between its runs, if any

    @property
    def config(self) -> PPOConfig:
        return self.configurations[0].config

    @property
    def env_name(self) -> str:
        return self.configurations[0].env_name

    @property
    def seeds(self) -> list[int]:
        return [s for c in self.configurations for s in c.seeds]

    @property
    def id(self) -> str:
        """A name for its folder that stays the same whatever else the sweep holds."""
        digest = hashlib.sha1("\n".join(c.name for c in self.configurations).encode()).hexdigest()[:8]
        return f"{self.configurations[0].name}+{len(self.configurations) - 1}-{digest}"

    def record(self) -> dict[str, Any]:
        """What the program runs, as recorded in its checkpoints (a resumed program must match it)."""
        return {"configurations": [c.to_dict() for c in self.configurations], "env_params": dict(self.env_params)}


def group_programs(sweep: Sweep) -> list[Program]:
    """Configurations whose configs pack (ppo_jax.core.packing.program_key) and whose envs differ at
    most in a vmappable env parameter become one program."""
    groups: dict[Any, list[Configuration]] = {}
    for c in sweep.configurations:
        vmappable = [p for (env, p) in VMAPPED_ENV_PARAMS if env == c.env_name and p in c.env_params]
        rest = tuple(sorted((k, repr(v)) for k, v in c.env_params.items() if k not in vmappable))
        key = (c.env_name, rest, program_key(c.config), tuple(vmappable))
        groups.setdefault(key, []).append(c)
    programs = []
    for (_, _, _, vmappable), members in groups.items():
        param = vmappable[0] if vmappable and len({c.env_params[vmappable[0]] for c in members}) > 1 else None
        env_params = dict(members[0].env_params)
        if param is not None:
            env_params[param] = max(c.env_params[param] for c in members)
        programs.append(Program(tuple(members), env_params, param))
    return programs


def check_workers(workers: int) -> None:
    """ConfigError unless 1 <= workers <= MAX_PROGRAM_WORKERS (why the cap: at its definition)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_PROGRAM_WORKERS:
        raise ConfigError(
            f"--in-flight {workers!r} is invalid; allowed: an integer in [1, {MAX_PROGRAM_WORKERS}] (the programs "
            "in flight in one process share the device's one stream and Python's lock)"
        )

"""MuJoCo Playground's DeepMind Control Suite tasks (`playground:CartpoleBalance`, ...) behind ppo_jax.core.environment.

An optional extra (`pip install 'ppo-jax[playground]'`, the PyPI package `playground`, which
installs the module `mujoco_playground`); it is imported only when a task is first built, and a
missing extra is a ConfigError that names it. Only the suite's tasks are offered: their models
ship inside the package, whereas Playground's locomotion and manipulation tasks download MuJoCo
Menagerie at run time, which this project does not do.

Mapping of Playground's `State(data, obs, reward, done, metrics, info)`: `obs` and `reward` as
they are, `done` (the task's own termination, e.g. a NaN in the physics) is `terminated`, and the
time limit is the task's config: `episode_length` simulated control steps, `action_repeat` of them
per agent step, i.e. `ceil(episode_length / action_repeat)` agent steps before `truncated` — the
same condition under which brax's EpisodeWrapper (Playground's training wrapper) sets
`info['truncation']`; here `ppo_jax.core.environment.AutoReset` applies it, as for every other task.

Physics runs on MJX's JAX implementation (`impl='jax'`), which `jax.vmap`s and runs on any JAX
backend; Playground's own default, MuJoCo Warp, is not used here.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from ppo_jax.core.config import ConfigError
from ppo_jax.core.environment import Env, State, initial_state
from ppo_jax.core.spaces import Box, box_from_ctrlrange

PREFIX = "playground:"
EXTRA_HINT = "pip install 'ppo-jax[playground]' (the PyPI package playground)"

# The DeepMind Control Suite tasks of Playground, whose models ship in the package (no download).
TASKS = (
    "AcrobotSwingup",
    "AcrobotSwingupSparse",
    "BallInCup",
    "CartpoleBalance",
    "CartpoleBalanceSparse",
    "CartpoleSwingup",
    "CartpoleSwingupSparse",
    "CheetahRun",
    "FingerSpin",
    "FingerTurnEasy",
    "FingerTurnHard",
    "FishSwim",
    "HopperHop",
    "HopperStand",
    "HumanoidRun",
    "HumanoidStand",
    "HumanoidWalk",
    "PendulumSwingup",
    "PointMass",
    "ReacherEasy",
    "ReacherHard",
    "SwimmerSwimmer6",
    "WalkerRun",
    "WalkerStand",
    "WalkerWalk",
)


def installed() -> bool:
    return importlib.util.find_spec("mujoco_playground") is not None


def check_task(task: str) -> None:
    """ConfigError unless `task` is a suite task and the extra is installed (no import of Playground)."""
    if task not in TASKS:
        raise ConfigError(f"unknown Playground task {task!r}; allowed: " + ", ".join(PREFIX + t for t in TASKS))
    if not installed():
        raise ConfigError(
            f"{PREFIX}{task} needs the optional extra 'playground', which is not installed; "
            f"allowed: install it with {EXTRA_HINT}"
        )


@dataclasses.dataclass(frozen=True)
class PlaygroundTask(Env):
    """One Playground suite task; `playground_task` is set by `task_class`."""

    # 0: the task's own config (1000 control steps for every suite task).
    episode_length: int = 0
    playground_task: ClassVar[str] = ""

    def __post_init__(self):
        if self.episode_length < 0:
            raise ConfigError(
                f"{self.name}: episode_length={self.episode_length} is invalid; allowed: an integer >= 1, "
                "or 0 for the task's own (1000)"
            )

    @property
    def name(self) -> str:  # type: ignore[override]
        return PREFIX + self.playground_task

    @functools.cached_property
    def playground_env(self) -> Any:
        check_task(self.playground_task)
        # Built eagerly even when first touched inside a jit trace (see envs.mjx.MJXTask.brax_env).
        with jax.ensure_compile_time_eval():
            from mujoco_playground import dm_control_suite  # optional: the playground extra

            overrides: dict[str, Any] = {"impl": "jax"}
            if self.episode_length:
                overrides["episode_length"] = self.episode_length
            return dm_control_suite.load(self.playground_task, config_overrides=overrides)

    @property
    def task_config(self) -> Any:
        return self.playground_env._config

    @property
    def max_episode_steps(self) -> int:  # type: ignore[override]
        config = self.task_config
        return math.ceil(int(config.episode_length) / int(config.action_repeat))

    @property
    def action_repeat(self) -> int:
        return int(self.task_config.action_repeat)

    @property
    def dt(self) -> float:
        """Seconds of simulated time per agent step."""
        return float(self.playground_env.dt) * self.action_repeat

    @property
    def mj_model(self) -> Any:
        """The MuJoCo model the physics runs on (for rendering)."""
        return self.playground_env.mj_model

    @functools.cached_property
    def observation_size(self) -> int:  # type: ignore[override]
        obs = jax.eval_shape(self.playground_env.reset, jax.random.key(0)).obs
        if not hasattr(obs, "shape"):
            raise ConfigError(f"{self.name} has a dict observation; allowed: a suite task with a vector observation")
        return int(obs.shape[-1])

    @functools.cached_property
    def action_space(self) -> Box:  # type: ignore[override]
        return box_from_ctrlrange(self.mj_model)

    def reset(self, key: jax.Array, task: Any = None) -> State:
        key, reset_key = jax.random.split(key)
        # Playground's tasks split and store raw uint32 keys; give them one.
        inner = self.playground_env.reset(jax.random.key_data(reset_key))
        inner = inner.replace(reward=jnp.asarray(inner.reward, jnp.float32), done=jnp.asarray(inner.done, jnp.float32))
        return initial_state(inner.obs, key, (), inner)

    def step(self, state: State, action: jax.Array) -> State:
        env = self.playground_env

        def one(inner, _):
            # Playground's steps write into `metrics` (and some into `info`) in place: hand them
            # copies, so that the state we were given is never changed under us.
            after = env.step(inner.replace(metrics=dict(inner.metrics), info=dict(inner.info)), action)
            # Keep the carry's dtypes (a step may return weak types that reset did not).
            after = jax.tree_util.tree_map(lambda new, old: jnp.asarray(new, old.dtype), after, inner)
            return after, after.reward

        if self.action_repeat == 1:
            inner, reward = one(state.inner, None)
        else:
            # As brax's EpisodeWrapper: the action repeated, the rewards summed.
            inner, rewards = jax.lax.scan(one, state.inner, None, length=self.action_repeat)
            reward = jnp.sum(rewards)
        return state.replace(
            obs=inner.obs,
            reward=jnp.asarray(reward, jnp.float32),
            terminated=inner.done > 0.5,
            truncated=jnp.zeros((), bool),
            final_obs=inner.obs,
            inner=inner,
        )


@functools.cache
def task_class(task: str) -> type:
    """The PlaygroundTask subclass for one suite task (cached: one class per task name)."""
    if task not in TASKS:
        check_task(task)
    cls = type(task, (PlaygroundTask,), {"playground_task": task, "__module__": __name__, "__qualname__": task})
    return dataclasses.dataclass(frozen=True)(cls)


def __getattr__(name: str) -> Any:
    # `envs.playground.CartpoleBalance` is that task's class (what the registry's target names).
    if name in TASKS:
        return task_class(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

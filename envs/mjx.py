"""The paper's MuJoCo tasks as MJX scenes from `brax.envs` (backend 'mjx') behind ppo_jax.core.environment.

brax and MJX are imported only when a task is first built, so bandit runs never load them.
The action space is the model's actuator control range (Humanoid [-0.4, 0.4], InvertedPendulum
[-3, 3], the rest [-1, 1]); brax's Humanoid and InvertedPendulum expect [-1, 1] and rescale to the
control range themselves, so for those two the action is mapped back to [-1, 1] before brax sees it.
Episodes end by brax's own termination (`terminated`) or after `episode_length` steps (`truncated`,
applied by `ppo_jax.core.environment.AutoReset`).

`solver_iterations` and `ls_iterations` (`--set env.ls_iterations=8`) override the MJX solver's
iteration caps (None keeps brax's own: Ant and Humanoid 1 and 4, the rest the model's, e.g. Hopper
4 and MuJoCo's default 50). Under vmap a solver loop runs until the slowest env has converged, so
the line-search cap sets much of a contact-rich step's cost (docs/mujoco.md, "Solver caps", measures
it on Hopper).

brax's swimmer supports only its 'generalized' backend; `MJXSwimmer` builds the same task (brax's
swimmer model, Gym's Swimmer reward: forward velocity minus 1e-4 |a|^2) on the 'mjx' backend.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
from pathlib import Path
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from ppo_jax.core.config import ConfigError
from ppo_jax.core.environment import Env, State, initial_state
from ppo_jax.core.spaces import Box, box_from_ctrlrange


@dataclasses.dataclass(frozen=True)
class MJXTask(Env):
    """A brax MJX environment; subclasses name the brax task."""

    episode_length: int = 1000
    solver_iterations: int | None = None  # MJX solver's iteration cap; None: brax's
    ls_iterations: int | None = None  # its line-search cap; None: brax's
    brax_name: ClassVar[str] = ""
    asset: ClassVar[str] = ""  # the model file in brax/envs/assets
    rescales_actions: ClassVar[bool] = False  # brax's step maps [-1, 1] to the control range itself

    def __post_init__(self):
        if self.episode_length < 1:
            raise ConfigError(f"{self.name}: episode_length={self.episode_length} is invalid; allowed: an integer >= 1")
        for key in ("solver_iterations", "ls_iterations"):
            value = getattr(self, key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ConfigError(
                    f"{self.name}: {key}={value!r} is invalid; allowed: an integer >= 1, or none (brax's)"
                )

    @property
    def max_episode_steps(self) -> int:
        return self.episode_length

    @functools.cached_property
    def brax_env(self) -> Any:
        # Built eagerly even when first touched inside a jit trace: otherwise the model's arrays
        # would be staged as tracers and cached here, leaking into the next trace.
        with jax.ensure_compile_time_eval():
            env = self._build()
            caps = {
                field: value
                for field, value in (
                    ("opt.iterations", self.solver_iterations),
                    ("opt.ls_iterations", self.ls_iterations),
                )
                if value is not None
            }
            if caps:
                env.sys = env.sys.tree_replace(caps)
            return env

    def _build(self) -> Any:
        from brax import envs as brax_envs  # deferred: brax loads MJX (seconds), only once a scene is built

        return brax_envs.get_environment(self.brax_name, backend="mjx")

    @functools.cached_property
    def observation_size(self) -> int:  # type: ignore[override]
        # eval_shape: brax's own observation_size runs an un-jitted reset (minutes on a CPU).
        return int(jax.eval_shape(self.brax_env.reset, jax.random.key(0)).obs.shape[-1])

    @functools.cached_property
    def action_space(self) -> Box:  # type: ignore[override]
        # Read from the MuJoCo model itself (fast, no brax/MJX): what `sys.actuator_ctrlrange` holds.
        import mujoco  # deferred: only where an action space is read

        return box_from_ctrlrange(mujoco.MjModel.from_xml_path(str(_brax_asset(self.asset))))

    def reset(self, key: jax.Array, task: Any = None) -> State:
        key, brax_key = jax.random.split(key)
        inner = self.brax_env.reset(brax_key)
        return initial_state(inner.obs, key, (), inner)

    def step(self, state: State, action: jax.Array) -> State:
        if self.rescales_actions:
            low, high = jnp.asarray(self.action_space.low), jnp.asarray(self.action_space.high)
            action = 2.0 * (action - low) / (high - low) - 1.0
        # brax's steps update `state.metrics` in place (Ant and Humanoid write Python floats into
        # it): hand them a copy, so that our own state is never changed under us.
        before = state.inner
        inner = self.brax_env.step(before.replace(metrics=dict(before.metrics), info=dict(before.info)), action)
        # A step can return other (weak) dtypes than reset; keep the carry's types so scans and
        # jit caches see one signature.
        inner = jax.tree_util.tree_map(lambda new, old: jnp.asarray(new, old.dtype), inner, before)
        return state.replace(
            obs=inner.obs,
            reward=inner.reward.astype(jnp.float32),
            terminated=inner.done > 0.5,
            truncated=jnp.zeros((), bool),
            final_obs=inner.obs,
            inner=inner,
        )


class Ant(MJXTask):
    asset = "ant.xml"
    brax_name = "ant"
    name = "ant"


class Humanoid(MJXTask):
    asset = "humanoid.xml"
    brax_name = "humanoid"
    name = "humanoid"
    rescales_actions = True


class Hopper(MJXTask):
    asset = "hopper.xml"
    brax_name = "hopper"
    name = "hopper"


class Walker2d(MJXTask):
    asset = "walker2d.xml"
    brax_name = "walker2d"
    name = "walker2d"


class HalfCheetah(MJXTask):
    asset = "half_cheetah.xml"
    brax_name = "halfcheetah"
    name = "halfcheetah"


class InvertedPendulum(MJXTask):
    asset = "inverted_pendulum.xml"
    brax_name = "inverted_pendulum"
    name = "inverted-pendulum"
    rescales_actions = True


class InvertedDoublePendulum(MJXTask):
    asset = "inverted_double_pendulum.xml"
    brax_name = "inverted_double_pendulum"
    name = "inverted-double-pendulum"


class Reacher(MJXTask):
    asset = "reacher.xml"
    brax_name = "reacher"
    name = "reacher"


class MJXSwimmer(MJXTask):
    asset = "swimmer.xml"
    brax_name = "swimmer"
    name = "swimmer"

    def _build(self) -> Any:
        return _make_mjx_swimmer()


def _brax_asset(name: str) -> Any:
    """Path of a model in brax's package without importing brax (which loads MJX)."""
    spec = importlib.util.find_spec("brax")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError("the MJX tasks need brax; allowed: install it (pip install brax mujoco-mjx)")
    return Path(list(spec.submodule_search_locations)[0]) / "envs" / "assets" / name


def _make_mjx_swimmer() -> Any:
    # deferred: brax, as in MJXTask._build
    from brax.envs.base import PipelineEnv
    from brax.envs.base import State as BraxState
    from brax.io import mjcf

    class Swimmer(PipelineEnv):
        """Gym's Swimmer on brax's swimmer model: reward = dx/dt - 1e-4 |a|^2, never terminates."""

        def __init__(self):
            model = mjcf.load(_brax_asset("swimmer.xml"))
            super().__init__(sys=model, backend="mjx", n_frames=4)

        def reset(self, rng: jax.Array) -> BraxState:
            q_key, qd_key = jax.random.split(rng)
            q = self.sys.init_q + jax.random.uniform(q_key, (self.sys.q_size(),), minval=-0.1, maxval=0.1)
            qd = jax.random.uniform(qd_key, (self.sys.qd_size(),), minval=-0.1, maxval=0.1)
            pipeline_state = self.pipeline_init(q, qd)
            zero = jnp.zeros(())
            return BraxState(pipeline_state, self._obs(pipeline_state), zero, zero, {"x_velocity": zero})

        def step(self, state: BraxState, action: jax.Array) -> BraxState:
            pipeline_state = self.pipeline_step(state.pipeline_state, action)
            x_velocity = (pipeline_state.q[0] - state.pipeline_state.q[0]) / self.dt
            reward = x_velocity - 1e-4 * jnp.sum(action**2)
            metrics = dict(state.metrics, x_velocity=x_velocity)
            return state.replace(
                pipeline_state=pipeline_state, obs=self._obs(pipeline_state), reward=reward, metrics=metrics
            )

        def _obs(self, pipeline_state: Any) -> jax.Array:
            return jnp.concatenate([pipeline_state.q[2:], pipeline_state.qd])

    return Swimmer()

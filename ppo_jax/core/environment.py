"""The functional environment interface the trainer is written against, and auto-reset (envs/ implements it:
the bandits, the MJX scenes, Playground's tasks and environments of one's own).

An environment is a plain Python object with static attributes (`observation_size`,
`action_space`) and three pure, jit-traceable functions:

    task  = env.sample_task(key)          # what is drawn once per run (e.g. a bandit's arm means)
    state = env.reset(key, task=None)     # a fresh episode; task=None draws one from `key`
    state = env.step(state, action)       # one transition, without any reset

`sample_task`, `max_episode_steps`, `policy_metrics` and `name` are optional: `Env` gives their
defaults, and the package does without them for an environment that is no `Env` (a plain frozen
dataclass; `sample_task` here, getattr elsewhere). `initial_state` builds the first State of an
episode; a step draws its noise from a split of `state.key` and stores the new key.

`State.terminated` (a true end: no bootstrap) and `State.truncated` (a time limit: bootstrap from
`final_obs`) are kept apart. `AutoReset` wraps an environment so that a finished episode restarts
(its `reset_mode`: a fresh `reset` with a new key, the default; or a start cached in the state,
Brax's first state or one redrawn once per unroll) while `final_obs` keeps the observation the
finished episode ended on.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from ppo_jax.core.config import RESET_MODES, ConfigError
from ppo_jax.core.spaces import Box, Discrete  # noqa: F401  (re-exported: the interface's action spaces)


@struct.dataclass
class State:
    obs: jax.Array  # observation the agent acts on next
    reward: jax.Array  # reward of the last step (float32 scalar)
    terminated: jax.Array  # the last step ended the episode for good
    truncated: jax.Array  # the last step hit a time limit (the episode could have gone on)
    final_obs: jax.Array  # observation the last step reached, before any auto-reset
    key: jax.Array  # this environment's own PRNG key (reward noise, resets)
    task: Any  # per-run parameters, kept across episodes
    inner: Any = ()  # simulator state (MJX data), () for bandits
    episode_return: jax.Array = struct.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    episode_length: jax.Array = struct.field(default_factory=lambda: jnp.zeros((), jnp.int32))
    completed_return: jax.Array = struct.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    completed_length: jax.Array = struct.field(default_factory=lambda: jnp.zeros((), jnp.int32))
    start: Any = ()  # what a finished episode restarts from under AutoReset's "first" and "pool" (a Start)

    @property
    def done(self) -> jax.Array:
        return jnp.logical_or(self.terminated, self.truncated)


class Env:
    """Base class: subclasses set `observation_size` and `action_space` and implement reset/step;
    the rest are the optional parts' defaults (docs/environments.md)."""

    name: str = "env"
    observation_size: int
    action_space: Box | Discrete
    max_episode_steps: int | None = None

    def sample_task(self, key: jax.Array) -> Any:
        del key
        return ()

    def task_or_draw(self, key: jax.Array, task: Any) -> tuple[jax.Array, Any]:
        """`(key, task)` as given, or, for `task=None` (a standalone episode), a task drawn from `key`."""
        if task is not None:
            return key, task
        key, task_key = jax.random.split(key)
        return key, self.sample_task(task_key)

    def reset(self, key: jax.Array, task: Any = None) -> State:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        raise NotImplementedError

    def policy_metrics(self, task: Any, probs: jax.Array) -> dict[str, jax.Array]:
        """Optional diagnostics of a discrete policy's probabilities `probs` under this run's task."""
        del task, probs
        return {}


def sample_task(env: Any, key: jax.Array) -> Any:
    """`env.sample_task(key)`, or () for an environment without one (sample_task is optional: an
    environment with nothing drawn per run may leave it out)."""
    draw = getattr(env, "sample_task", None)
    return () if draw is None else draw(key)


def run_task(env_state: State) -> Any:
    """The run's task from a seed's batch of env states ([N, ...]): every env holds the same one."""
    return jax.tree_util.tree_map(lambda x: x[0], env_state.task)


def initial_state(obs: jax.Array, key: jax.Array, task: Any, inner: Any = ()) -> State:
    """A State at the start of an episode, with the dtypes a step produces (so jit compiles once)."""
    return State(
        obs=obs,
        reward=jnp.zeros((), jnp.float32),
        terminated=jnp.zeros((), bool),
        truncated=jnp.zeros((), bool),
        final_obs=obs,
        key=key,
        task=task,
        inner=inner,
    )


class Start(NamedTuple):
    """An episode's first observation and simulator state: what AutoReset restarts a finished env from."""

    obs: jax.Array
    inner: Any


@dataclasses.dataclass(frozen=True)
class AutoReset:
    """Restarts a finished episode, applies an optional time limit, tracks returns.

    After a step that ended an episode, `completed_return`/`completed_length` hold that episode's
    return and length and `obs` is the first observation of the next one. How it restarts is
    `reset_mode` (static; config.RESET_MODES):

    - "fresh": a fresh `reset` with a new key from the env's own, every time. Every step computes
      a reset for every env and keeps it where the episode ended (under vmap a reset only where
      needed is no cheaper: both sides of a select are computed).
    - "first": Brax's AutoResetWrapper. `reset` caches the state it returns (`State.start`), and a
      finished env restarts from it, the same start every time; no reset is computed after the
      first.
    - "pool": the cached start of "first", redrawn from a fresh reset with a new key by
      `refresh_start`, which the rollout calls once per unroll before its first step: N resets per
      unroll of T steps instead of N per step. Each env has its own entry of the pool of N fresh
      starts, so envs that finish at the same step start apart; an env that finishes twice within
      one unroll restarts from the same start twice.

    `start` is () under "fresh", so its states (and results) are those of an AutoReset without the
    option.
    """

    env: Env
    max_episode_steps: int | None = None
    reset_mode: str = "fresh"

    def __post_init__(self):
        if self.reset_mode not in RESET_MODES:
            raise ConfigError(f"reset_mode={self.reset_mode!r} is not known; allowed: {', '.join(RESET_MODES)}")

    def __getattr__(self, name: str) -> Any:  # observation_size, action_space, policy_metrics ...
        if name == "env":  # not yet set (copy, unpickling): avoid recursing
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, key: jax.Array, task: Any = None) -> State:
        state = self.env.reset(key, task)
        if self.reset_mode == "fresh":
            return state
        return state.replace(start=Start(state.obs, state.inner))

    def refresh_start(self, state: State) -> State:
        """Under "pool", `state` with its cached start redrawn: a fresh reset with a new key from
        the env's own; otherwise `state` itself. One env's (vmap it over the batch); the rollout
        calls it once per unroll, before its first step."""
        if self.reset_mode != "pool":
            return state
        key, start_key = jax.random.split(state.key)
        fresh = self.env.reset(start_key, state.task)
        # The next step's action (and so its physics) waits for the fresh start: see _once_computed
        # for why two MJX programs must not run at once on the CPU. obs is unchanged unless the
        # start holds a NaN.
        obs = jnp.where(jnp.isnan(jnp.sum(fresh.obs)), jnp.nan, state.obs).astype(state.obs.dtype)
        return state.replace(obs=obs, key=key, start=Start(fresh.obs, fresh.inner))

    def step(self, state: State, action: jax.Array) -> State:
        after = self.env.step(state, action)
        episode_return = state.episode_return + after.reward
        episode_length = state.episode_length + 1
        truncated = after.truncated
        if self.max_episode_steps is not None:
            truncated = jnp.logical_or(truncated, episode_length >= self.max_episode_steps)
        truncated = jnp.logical_and(truncated, jnp.logical_not(after.terminated))
        done = jnp.logical_or(after.terminated, truncated)

        if self.reset_mode == "fresh":
            key, reset_key = jax.random.split(after.key)
            fresh = self.env.reset(_once_computed(reset_key, after.reward), after.task)
            restart = Start(fresh.obs, fresh.inner)
        else:
            if not isinstance(state.start, Start):
                raise ValueError(
                    f"reset_mode={self.reset_mode!r} steps states from AutoReset.reset (theirs hold the start)"
                )
            key, restart = after.key, state.start
        pick = lambda new, old: jnp.where(done, new, old)  # noqa: E731
        return after.replace(
            obs=pick(restart.obs, after.obs),
            inner=jax.tree_util.tree_map(pick, restart.inner, after.inner),
            final_obs=after.obs,
            truncated=truncated,
            key=key,
            start=state.start,
            episode_return=jnp.where(done, 0.0, episode_return).astype(jnp.float32),
            episode_length=jnp.where(done, 0, episode_length).astype(jnp.int32),
            completed_return=jnp.where(done, episode_return, 0.0).astype(jnp.float32),
            completed_length=jnp.where(done, episode_length, 0).astype(jnp.int32),
        )


def _once_computed(key: jax.Array, value: jax.Array) -> jax.Array:
    """`key` itself, made to depend on `value`, so that what is computed from it waits for `value`.

    Why: the fresh reset needs nothing from the step, so XLA's CPU runtime may run the two at
    once, and both hold batched LAPACK calls in MJX scenes (the mass matrix's Cholesky). jaxlib
    0.10.2's CPU LAPACK kernels split a large batch into tasks on XLA's intra-op pool and block
    their pool thread until those finish; two at once on a 2-core machine deadlock (reproduced
    with two independent batched Choleskys; see ppo_jax.core.networks.init_one_at_a_time for the QR
    case). `lax.optimization_barrier` does not order them there, so the dependency is real: the
    key changes only where `value` is NaN, where the run has diverged anyway."""
    data = jax.random.key_data(key)
    data = jnp.where(jnp.isnan(jnp.sum(value)), data ^ jnp.uint32(1), data)
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(key))

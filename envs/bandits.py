"""The paper's JAX-native bandits (one step per episode) and a contextual bandit for MLP policies.

- `SinglePeak`: reward 1 on (peak_low, peak_high), 0 elsewhere, plus N(0, noise^2).
- `DoublePeak`: r(a) = 1.1 exp(-1.2 (a+2)^2) + 0.9 exp(-0.9 (a-1)^2), plus N(0, noise^2).
- `DiscreteBandit`: n arms whose means are drawn once per run (the authors' recipe), permuted so
  that the optimal arm's index carries no information, plus N(0, noise^2) per sample. A k-arm
  bandit's task fits an n-arm one (`padded_task`: its k arms, then n - k absent ones, to which a
  policy gives no mass, `mask_absent_logits`), so runs with different arm counts share one
  compiled program.
- `ContextualBandit`: the observation is a one-hot context drawn per episode and the optimal arm
  depends on it, so only an observation-dependent (MLP) policy can solve it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from ppo_jax.core.config import ConfigError
from ppo_jax.core.environment import Env, State, initial_state
from ppo_jax.core.spaces import Box, Discrete


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


# The messages name a parameter as `NAME: key=value`, which reads right from Python
# (envs.make("single-peak", noise=-1)) and from the CLI (--set env.noise=-1) alike.


def _require_noise(env: Any) -> None:
    _require(
        math.isfinite(env.noise) and env.noise >= 0,
        f"{env.name}: noise={env.noise} is invalid; allowed: a finite number >= 0",
    )


def _require_bounds(env: Any) -> None:
    _require(
        math.isfinite(env.low) and math.isfinite(env.high) and env.low < env.high,
        f"{env.name}: low={env.low}, high={env.high} are invalid; allowed: finite low < high",
    )


def _one_step(state: State, reward: jax.Array, key: jax.Array) -> State:
    """Every bandit episode ends after its single action: terminated, never truncated."""
    return state.replace(
        reward=reward.astype(jnp.float32),
        terminated=jnp.ones((), bool),
        truncated=jnp.zeros((), bool),
        final_obs=state.obs,
        key=key,
    )


class _ConstantObservationBandit(Env):
    observation_size = 1

    def reset(self, key: jax.Array, task: Any = None) -> State:
        key, task = self.task_or_draw(key, task)
        return initial_state(jnp.zeros((1,), jnp.float32), key, task)

    def mean_reward(self, action: jax.Array, task: Any) -> jax.Array:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        key, noise_key = jax.random.split(state.key)
        noise = self.noise * jax.random.normal(noise_key, ())
        return _one_step(state, self.mean_reward(action, state.task) + noise, key)


@dataclasses.dataclass(frozen=True)
class SinglePeak(_ConstantObservationBandit):
    noise: float = 0.1
    low: float = -1.5
    high: float = 1.5
    peak_low: float = -1.0
    peak_high: float = -0.8
    name = "single-peak"

    def __post_init__(self):
        _require_noise(self)
        _require_bounds(self)
        _require(
            self.peak_low < self.peak_high,
            f"{self.name}: peak_low={self.peak_low}, peak_high={self.peak_high} are invalid; "
            "allowed: peak_low < peak_high",
        )

    @property
    def action_space(self) -> Box:
        return Box((self.low,), (self.high,))

    def mean_reward(self, action: jax.Array, task: Any = ()) -> jax.Array:
        a = action[..., 0]
        return jnp.where((a > self.peak_low) & (a < self.peak_high), 1.0, 0.0)


@dataclasses.dataclass(frozen=True)
class DoublePeak(_ConstantObservationBandit):
    noise: float = 0.1
    low: float = -5.0
    high: float = 5.0
    name = "double-peak"

    def __post_init__(self):
        _require_noise(self)
        _require_bounds(self)

    @property
    def action_space(self) -> Box:
        return Box((self.low,), (self.high,))

    def mean_reward(self, action: jax.Array, task: Any = ()) -> jax.Array:
        a = action[..., 0]
        return 1.1 * jnp.exp(-1.2 * (a + 2.0) ** 2) + 0.9 * jnp.exp(-0.9 * (a - 1.0) ** 2)


ARM_ZERO, ARM_HALF, ARM_OPTIMAL = 0, 1, 2
ARM_ABSENT = -1  # a padding arm, not part of this run's bandit
# Finite rather than -inf: exp() still underflows to exactly 0 (the arm is never sampled and gets
# zero gradient, so Adam never moves it), while p log p and the KLs stay 0 instead of NaN.
ABSENT_LOGIT = -1e9


@dataclasses.dataclass(frozen=True)
class DiscreteBandit(_ConstantObservationBandit):
    num_actions: int = 100
    noise: float = 1e-3
    permute: bool = True
    name = "discrete-bandit"

    def __post_init__(self):
        _require(
            self.num_actions >= 2, f"{self.name}: num_actions={self.num_actions} is invalid; allowed: an integer >= 2"
        )
        _require_noise(self)

    @property
    def action_space(self) -> Discrete:
        return Discrete(self.num_actions)

    def sample_task(self, key: jax.Array) -> dict[str, jax.Array]:
        """Arm means as in the authors' code: all 0.1 N(0,1); the first floor(n/2) redrawn as
        0.5 + 0.1 N(0,1); arm 0 set to 1.0. Then a random permutation hides the optimal arm."""
        n = self.num_actions
        k_means, k_perm = jax.random.split(key)
        z_zero, z_half = 0.1 * jax.random.normal(k_means, (2, n))
        half = jnp.arange(n) < n // 2
        means = jnp.where(half, 0.5 + z_half, z_zero).at[0].set(1.0)
        group = jnp.where(half, ARM_HALF, ARM_ZERO).at[0].set(ARM_OPTIMAL)
        if self.permute:
            order = jax.random.permutation(k_perm, n)
            means, group = means[order], group[order]
        return {"means": means.astype(jnp.float32), "group": group.astype(jnp.int32)}

    def padded_task(self, task: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """The task of a bandit with fewer arms (the same recipe, k < n) as one of this bandit's:
        its k arms first, arms k..n-1 absent (group ARM_ABSENT, mean 0). A policy that gives the
        absent arms no mass (`mask_absent_logits`) plays the k-arm bandit, so runs with different
        arm counts share one compiled program."""
        pad = self.num_actions - task["means"].shape[-1]
        if pad < 0:
            raise ConfigError(
                f"a task of {task['means'].shape[-1]} arms does not fit env.num_actions={self.num_actions}; "
                "allowed: at most as many arms"
            )
        return {
            "means": jnp.pad(task["means"], (0, pad), constant_values=0.0),
            "group": jnp.pad(task["group"], (0, pad), constant_values=ARM_ABSENT),
        }

    def mean_reward(self, action: jax.Array, task: Any) -> jax.Array:
        return task["means"][action]

    @staticmethod
    def mask_absent_logits(logits: jax.Array, task: Any) -> jax.Array:
        """Softmax logits [..., n] with the task's absent arms set to ABSENT_LOGIT (probability 0)."""
        return jnp.where(task["group"] == ARM_ABSENT, ABSENT_LOGIT, logits)

    def policy_metrics(self, task: Any, probs: jax.Array) -> dict[str, jax.Array]:
        """p_optimal: mass on the optimal arm; p_half: mass on the ~0.5 arms (the 'stuck' arms)."""
        group = task["group"]
        return {
            "p_optimal": jnp.sum(jnp.where(group == ARM_OPTIMAL, probs, 0.0), axis=-1),
            "p_half": jnp.sum(jnp.where(group == ARM_HALF, probs, 0.0), axis=-1),
        }


@dataclasses.dataclass(frozen=True)
class ContextualBandit(Env):
    num_contexts: int = 4
    num_actions: int = 10
    noise: float = 0.1
    name = "contextual-bandit"

    def __post_init__(self):
        _require(
            self.num_contexts >= 1,
            f"{self.name}: num_contexts={self.num_contexts} is invalid; allowed: an integer >= 1",
        )
        _require(
            self.num_actions >= 2, f"{self.name}: num_actions={self.num_actions} is invalid; allowed: an integer >= 2"
        )
        _require_noise(self)

    @property
    def observation_size(self) -> int:
        return self.num_contexts

    @property
    def action_space(self) -> Discrete:
        return Discrete(self.num_actions)

    def sample_task(self, key: jax.Array) -> dict[str, jax.Array]:
        """Each context gets its own optimal arm (reward 1); every other arm pays 0."""
        best = jax.random.randint(key, (self.num_contexts,), 0, self.num_actions)
        return {"best": best}

    def reset(self, key: jax.Array, task: Any = None) -> State:
        key, task = self.task_or_draw(key, task)
        key, context_key = jax.random.split(key)
        context = jax.random.randint(context_key, (), 0, self.num_contexts)
        return initial_state(jax.nn.one_hot(context, self.num_contexts, dtype=jnp.float32), key, task)

    def step(self, state: State, action: jax.Array) -> State:
        key, noise_key = jax.random.split(state.key)
        context = jnp.argmax(state.obs)
        reward = jnp.where(action == state.task["best"][context], 1.0, 0.0)
        return _one_step(state, reward + self.noise * jax.random.normal(noise_key, ()), key)

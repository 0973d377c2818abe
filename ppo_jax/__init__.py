"""ppo-jax: PPO in JAX with the surrogate objective and the policy family as static switches.

    import envs, ppo_jax
    env = envs.make("discrete-bandit", num_actions=100)
    config = envs.get_spec("discrete-bandit").default_config().replace(objective="kl-reverse")
    result = ppo_jax.run_seeds(config, env, seeds=range(20))   # ppo-jax train's program: its runs bit for bit
    result.metrics["p_optimal"]                                # [20 seeds, 50 iterations]
    shown = ppo_jax.RunOptions(chunk=10, progress=lambda done, metrics: print(done))  # how the host runs it
    result = ppo_jax.run_seeds(config, env, range(20), options=shown)   # the same runs; prints 0, 10, ..., 50

`RunOptions` (progress, chunks, checkpoints, stopping, devices) changes how the host drives the
program, not what it computes.

`make_train(config, env)` is the pure function underneath, `train(key) -> (state, metrics)`:
`jax.jit(jax.vmap(train))(seed_keys(range(20)))` is a program of its own, which rounds otherwise
(docs/design.md, "The same configuration and seed by every entry point").

Exports are loaded on first use, so that `ppo-jax` can reject bad input before importing JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "ConfigError": "ppo_jax.core.config",
    "PPOConfig": "ppo_jax.core.config",
    "Hyperparams": "ppo_jax.core.hyperparams",
    "TrainState": "ppo_jax.core.train",
    "Trainer": "ppo_jax.core.train",
    "make_train": "ppo_jax.core.train",
    "make_trainer": "ppo_jax.core.train",
    "CheckpointPlan": "ppo_jax.run.options",
    "RunOptions": "ppo_jax.run.options",
    "RunResult": "ppo_jax.run.result",
    "run_seeds": "ppo_jax.run.runner",
    "run_packed": "ppo_jax.run.packed",
    "seed_keys": "ppo_jax.run.starts",
    "GridRuns": "ppo_jax.run.grid",
    "grid_runs": "ppo_jax.run.grid",
    "load_run": "ppo_jax.io.results",
    "save_run": "ppo_jax.io.run_writer",
    "Policy": "ppo_jax.io.policies",
    "load_policy": "ppo_jax.io.policies",
    "load_policies": "ppo_jax.io.policies",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ppo_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)

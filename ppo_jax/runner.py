"""The host side of a run: compile once, advance all seeds chunk by chunk, time it, show progress.

`run_seeds(config, env, seeds)` vmaps every seed (and optionally a batch of `Hyperparams`) into
one program, compiles `init` and one chunk ahead of time (so compile time is measured apart from
run time), then calls the compiled chunk until the run is done, pulling metrics to the host
between chunks for the progress bar. A chunk's length divides the number of iterations, so one
program serves every chunk.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.config import PPOConfig
from ppo_jax.train import Hyperparams, TrainState, make_trainer


@dataclasses.dataclass
class RunResult:
    config: PPOConfig
    seeds: list[int]
    metrics: dict[str, np.ndarray]   # each [seeds, iterations, ...]
    state: TrainState                # final state of every seed (leading axis: seeds)
    compile_seconds: float
    run_seconds: float

    @property
    def steps_per_second(self) -> float:
        """Environment steps of all seeds together per second of compiled run time (compile excluded)."""
        return len(self.seeds) * self.config.env_steps / max(self.run_seconds, 1e-9)

    def timing(self) -> dict[str, Any]:
        return {
            "steps_per_second": self.steps_per_second,
            "compile_seconds": self.compile_seconds,
            "run_seconds": self.run_seconds,
            "device": device_description(),
            "jax_version": jax.__version__,
        }


def device_description() -> str:
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)} x{jax.device_count()}"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> None:
    """JAX's persistent compilation cache, so that a repeated CLI run skips XLA compilation.

    `PPO_JAX_CACHE=0` turns it off; `PPO_JAX_CACHE=DIR` moves it."""
    setting = os.environ.get("PPO_JAX_CACHE", "")
    if setting == "0":
        return
    path = path or setting or Path.home() / ".cache" / "ppo-jax" / "xla"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def compiler_options() -> dict[str, Any] | None:
    """On the CPU, XLA's backend optimisation level 1 compiles these programs ~40% faster than the
    default with the same run time here (measured on the bandits); elsewhere XLA's defaults."""
    return {"xla_backend_optimization_level": 1} if jax.default_backend() == "cpu" else None


def chunk_length(iterations: int, chunks: int = 20) -> int:
    """The largest divisor of `iterations` that is at most ceil(iterations / chunks)."""
    target = max(1, -(-iterations // chunks))
    return max(d for d in range(1, target + 1) if iterations % d == 0)


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """One key per seed: seed k gets `jax.random.key(k)`, alone or in a batch."""
    return jax.vmap(jax.random.key)(jnp.asarray(list(seeds), dtype=jnp.uint32))


def run_seeds(config: PPOConfig, env: Any, seeds: Sequence[int], hparams: Hyperparams | None = None,
              progress: Callable[[int, dict[str, np.ndarray]], None] | None = None,
              chunk: int | None = None) -> RunResult:
    """Trains every seed in one vmapped program; `hparams` (optional) has a leading seeds axis.

    `progress(iterations_done, metrics_of_chunk)` is called on the host after each chunk, and
    once with (0, None) when compilation is done and the run starts."""
    trainer = make_trainer(config, env)
    seeds = [int(s) for s in seeds]
    keys = seed_keys(seeds)
    chunk = chunk or chunk_length(config.iterations)
    options = compiler_options()

    start = time.perf_counter()
    hp_axis = None if hparams is None else 0
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, hp_axis))).lower(keys, hparams).compile(options)
    state = init(keys, hparams)
    step = jax.jit(jax.vmap(lambda s: trainer.run(s, chunk))).lower(state).compile(options)
    jax.block_until_ready(state)
    compile_seconds = time.perf_counter() - start

    pieces: list[dict[str, np.ndarray]] = []

    def collect(done: int, metrics: Any) -> None:
        host = jax.device_get(metrics)
        pieces.append(host)
        if progress is not None:
            progress(done, host)

    # The next chunk is dispatched before the previous chunk's metrics are pulled to the host, so
    # the device never waits on the progress bar.
    if progress is not None:
        progress(0, None)
    start = time.perf_counter()
    pending = None
    for done in range(chunk, config.iterations + 1, chunk):
        state, metrics = step(state)
        if pending is not None:
            collect(*pending)
        pending = (done, metrics)
    collect(*pending)
    jax.block_until_ready(state)
    run_seconds = time.perf_counter() - start

    metrics = {k: np.concatenate([p[k] for p in pieces], axis=1) for k in pieces[0]}
    return RunResult(config, seeds, metrics, state, compile_seconds, run_seconds)

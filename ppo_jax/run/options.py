"""How the host runs a program: `RunOptions` (progress, chunks, checkpoints, stopping, devices, compiling).

    options = RunOptions(chunk=10, progress=lambda done, metrics: print(done))
    result = ppo_jax.run_seeds(config, env, range(20), options=options)

What defines the program (the configuration, the environment, the seeds, the `Hyperparams`, a
packed program's `setup`, `packing` and `groups`) is run_seeds' own arguments; what is here changes
how the host drives the program, not what a run computes: the chunk length, the checkpoint interval
and a stop and resume leave every metric the same bit for bit (tests/test_checkpoint.py), and a
mesh of devices agrees with one device to the tolerance docs/design.md states.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class CheckpointPlan:
    """Where and when `run_seeds` checkpoints (see ppo_jax.run.checkpoint for the format)."""

    directory: Path  # RUN/checkpoints
    run_config: dict[str, Any]  # the run's config.json, recorded in every checkpoint
    every: int | None = None  # save every `every` iterations and at the end; None: only on an early stop
    keep: int = 3  # complete checkpoints kept (the newest)
    resume: bool = False  # start from the newest complete checkpoint in `directory`


def chunk_length(iterations: int, chunks: int = 20, dividing: int | None = None) -> int:
    """The largest divisor of `iterations` (and of `dividing`, when given: a checkpoint interval)
    that is at most ceil(iterations / chunks)."""
    n = iterations if dividing is None else math.gcd(iterations, dividing)
    target = max(1, -(-iterations // chunks))
    # Divisors in pairs up to sqrt(n): a hostile --iterations 10**12 must not hang the loop.
    divisors = {d for i in range(1, math.isqrt(n) + 1) if n % i == 0 for d in (i, n // i)}
    return max(d for d in divisors if d <= target)


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How `run_seeds` and `run_packed` host a run; every field's default is the plain run.

    - `progress(iterations_done, metrics_of_chunk)` is called on the host after each chunk
      (metrics `[seeds, chunk, ...]`), and once with (iterations already done, None) when
      compilation is done and the run starts.
    - `chunk`: iterations per compiled chunk, a divisor of the run's iterations (and of
      `checkpoints.every`); None: `chunk_length`'s choice. A resumed run takes its checkpoint's.
    - `checkpoints` (a `CheckpointPlan`): the whole vmapped state saved every `every` iterations
      and when the run stops early; with `resume`, the run starts from the newest one.
    - `should_stop()` is asked before each chunk is dispatched; once it says True the chunk in
      flight is finished, checkpointed (with `checkpoints`) and the run returns early.
    - `devices` (default: all local ones) and `env_shards` lay the seeds and envs over a mesh
      (ppo_jax.run.sharding); in a multi-process run the result holds this process's seeds.
    - `while_compiling()`: host work, such as importing the plotting library, done once before
      the first chunk: in a fresh run once the init is done, while the chunk program still
      compiles in another thread and the host's second core is idle.
    - `compile_only=True` compiles what the call would run (the init, the chunk of the run or of
      its checkpoint, the guard and the evaluation) and returns None (run_packed: an empty list)
      without running anything: with the persistent compilation cache on, another process then
      finds them compiled (ppo_jax.study.precompile).
    - `clean_lowering=True` lowers each program from empty trace caches (ppo_jax.run.lowering), so
      that this process and another one lower it to the same module and the same cache key: what
      the compile processes and the run they compile for both need.
    - `executables` (a folder): with `compile_only`, each compiled program is also written there;
      otherwise a program found there, made for this run's inputs, is loaded instead of compiled
      (RunResult.loaded names them; ppo_jax.run.lowering).
    """

    progress: Callable[[int, dict[str, np.ndarray] | None], None] | None = None
    chunk: int | None = None
    checkpoints: CheckpointPlan | None = None
    should_stop: Callable[[], bool] | None = None
    devices: int | None = None
    env_shards: int | None = None
    while_compiling: Callable[[], None] | None = None
    compile_only: bool = False
    clean_lowering: bool = False
    executables: Path | None = None

    def chunk_of(self, iterations: int) -> int:
        """The chunk length of a fresh run of `iterations`: `chunk`, or the largest that divides
        the run and the checkpoint interval (chunk_length)."""
        every = None if self.checkpoints is None else self.checkpoints.every
        return self.chunk or chunk_length(iterations, dividing=every)

    @property
    def resumes(self) -> bool:
        """Whether the run starts from its newest checkpoint."""
        return self.checkpoints is not None and self.checkpoints.resume

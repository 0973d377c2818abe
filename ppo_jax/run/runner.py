"""The host side of a run: compile once, advance all seeds chunk by chunk, time it, show progress.

`run_seeds(config, env, seeds)` vmaps every seed (and optionally a batch of `Hyperparams`) into
one program, compiles `init` and one chunk ahead of time (so compile time is measured apart from
run time), then calls the compiled chunk until the run is done, pulling metrics to the host
between chunks for the progress bar. A chunk's length divides the number of iterations, so one
program serves every chunk. With `config.eval_envs > 0`, each chunk's end also evaluates every
seed's policy on envs of its own (a third compiled program; metrics `eval_return`, `eval_length`,
NaN at the iterations in between). That program compiles in a thread of its own from the start,
beside the chunk and the init; on a GPU the first chunks run before it is ready (the first
evaluation waits for it), so the first iteration does not wait for it.

Between chunks the host also guards the run: a NaN or Inf in a seed's losses, returns or
parameters stops every seed at the end of that chunk (the healthy seeds' results so far are kept,
the sick seeds are named in `RunResult.diverged`); in a packed program (`groups`: the runs of
each configuration) it ends that configuration's results only, where the configuration alone would
have stopped, and the program runs on while any group is healthy. `should_stop()` (set by a signal
handler) stops it cleanly; and with a `CheckpointPlan` the whole vmapped state is saved every `every` iterations
(the chunk length then divides `every`) and when the run stops early, and a run may start from its
newest checkpoint. Since a chunk's program is the same whatever came before, a resumed run computes
bit for bit what the uninterrupted run would have (given the same chunk length, which the
checkpoint records). How the host runs it (progress, chunks, checkpoints, stopping, devices,
compiling) is one `RunOptions` (ppo_jax.run.options).

`run_seeds` is these steps in order: `vmapped_init` (the batched init), `place_run` (the mesh and
the inputs on it), `fresh_start` or `restored_start` (the state the chunks start from;
ppo_jax.run.starts), `compile_programs` (a chunk, the divergence guard, the evaluation;
ppo_jax.run.programs) and `run_chunks` (the dispatch loop; ppo_jax.run.chunks); its result is a
`RunResult` (ppo_jax.run.result). The runtime they need (`configure_runtime`, `compiler_options`)
is ppo_jax.run.runtime's.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import jax

from ppo_jax.core.config import PPOConfig, seed_list
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.core.packing import Packing
from ppo_jax.core.train import Trainer, make_trainer
from ppo_jax.run.chunks import joined, run_chunks
from ppo_jax.run.lowering import Compiler
from ppo_jax.run.options import RunOptions
from ppo_jax.run.programs import Programs, compile_programs, compile_without_running
from ppo_jax.run.result import RunResult
from ppo_jax.run.runtime import compiler_options
from ppo_jax.run.starts import (
    InitFn,
    Placement,
    Setup,
    Start,
    fresh_start,
    place_run,
    restored_start,
    seed_keys,
    vmapped_init,
)


def run_seeds(
    config: PPOConfig,
    env: Any,
    seeds: Sequence[int],
    hparams: Hyperparams | None = None,
    options: RunOptions | None = None,
    *,
    setup: Setup | None = None,
    packing: Packing | None = None,
    groups: Sequence[Sequence[int]] | None = None,
) -> RunResult | None:
    """Trains every seed in one vmapped program; `seeds` are distinct integers in [0, 2^32) (a
    float, a repeat or a bare integer is a ConfigError naming it: ppo_jax.core.config.seed_list),
    and `hparams` (optional) has a leading seeds axis.

    `options` (a `RunOptions`; None: the plain run) is how the host runs the program: progress,
    chunks, checkpoints, stopping, devices, compiling (ppo_jax.run.options). With
    `options.compile_only` it compiles what it would run and returns None.
    `setup(states, keys) -> states` (optional, pure) rewrites the batch of initial states (leading
    axis: seeds, padded to fill the devices; `keys`: each one's seed key, as `init` got it) inside
    the compiled init, e.g. to give each seed its own task so that a sweep over an environment
    parameter runs in one program (ppo_jax.study.program_runner.setup_for).
    `packing` and `groups` make a packed program (ppo_jax.run.packed builds them): the choices
    its runs select by their `hparams`, and which runs belong to one configuration; `seeds` may
    then repeat (each run's key is its seed's), and `RunResult.diverged` and `stopped_groups`
    name runs by position."""
    options = RunOptions() if options is None else options
    # A packed program's lanes repeat seeds across configurations (run_packed checks each one's).
    seeds = seed_list(seeds, distinct=groups is None)
    trainer = make_trainer(config, env, packing)
    keys = seed_keys(seeds)
    compiler = Compiler(compiler_options(), options.clean_lowering, options.executables, save=options.compile_only)

    # Compile time: everything up to the first chunk's dispatch, less what `while_compiling` took
    # once the programs and the initial state were ready, plus the device's wait for a deferred
    # evaluation's program (after the run).
    begin = time.perf_counter()
    vinit = vmapped_init(trainer, hparams, setup)
    placement = place_run(vinit, keys, hparams, config.envs_per_seed, options.devices, options.env_shards)
    if options.compile_only:
        compile_without_running(config, trainer, vinit, placement, options, compiler)
        return None
    start, programs, ready = _start_compiled(config, trainer, vinit, placement, options, compiler)
    compile_seconds = ready - begin

    if options.progress is not None:
        options.progress(start.done, None)
    begin = time.perf_counter()

    def cost_so_far() -> dict[str, float]:
        return {"compile_seconds": compile_seconds, "run_seconds": time.perf_counter() - begin}

    end = run_chunks(
        programs,
        placement,
        seeds if groups is None else list(range(len(seeds))),
        start,
        config.iterations,
        options,
        groups=groups,
        evaluations=config.num_evals,
        cost_so_far=cost_so_far,
    )
    jax.block_until_ready(end.state)
    run_seconds = time.perf_counter() - begin
    # The device's wait for a deferred evaluation's compile (a GPU's first evaluation) is compile time.
    idle = getattr(programs.evaluate, "idle_seconds", 0.0)
    compile_seconds, run_seconds = compile_seconds + idle, run_seconds - idle

    layout = placement.layout
    return RunResult(
        config,
        seeds[layout.local_block],
        joined(end.pieces),
        layout.unpad(end.state),
        compile_seconds,
        run_seconds,
        iterations_done=end.done,
        resumed_from=start.done,
        stop_reason=end.stop_reason,
        diverged=end.diverged,
        checkpoint=end.checkpoint,
        mesh=layout.describe(),
        # Each part timed on its own thread: side by side, they sum to more than compile_seconds.
        compile_breakdown={**start.seconds, **programs.seconds, **({"eval_wait": idle} if idle else {})},
        stopped_groups={
            g: dataclasses.replace(stop, state=None if stop.state is None else layout.unpad(stop.state))
            for g, stop in end.stopped_groups.items()
        },
        eval_seconds=end.eval_seconds,
        evaluations=end.evaluations,
        eval_steps=end.eval_steps,
        checkpoint_seconds=end.checkpoint_seconds,
        loaded=tuple(sorted(compiler.loaded)),
        checkpoints=end.checkpoints,
        cost_before=start.cost_before,
    )


def _start_compiled(
    config: PPOConfig,
    trainer: Trainer,
    vinit: InitFn,
    placement: Placement,
    options: RunOptions,
    compiler: Compiler,
) -> tuple[Start, Programs, float]:
    """The state the chunks start from (a checkpoint's with `options.checkpoints.resume`, else a
    fresh init's), the compiled programs, and the moment (time.perf_counter) both were ready;
    `options.while_compiling` runs once the state is ready (in a fresh run, while the chunk may
    still compile), and its time counts only where the programs were not ready before it ended."""
    if options.resumes:
        start = restored_start(options.checkpoints.directory, placement, config.iterations)
        programs = compile_programs(config, trainer, placement, start.chunk, compiler)
        jax.block_until_ready(start.state)
        ready = time.perf_counter()
        if options.while_compiling is not None:
            options.while_compiling()
        return start, programs, ready
    length = options.chunk_of(config.iterations)

    def compile_and_time() -> tuple[Programs, float]:
        return compile_programs(config, trainer, placement, length, compiler), time.perf_counter()

    # The chunk compiles in another thread while this one compiles and runs the init: both are
    # lowered from abstract values, and XLA compiles each module on one core.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        compiling = pool.submit(compile_and_time)
        start = fresh_start(vinit, placement, length, compiler)  # returns once the state is ready
        initialized = time.perf_counter()
        if options.while_compiling is not None:
            options.while_compiling()
        programs, compiled = compiling.result()
    return start, programs, max(initialized, compiled)

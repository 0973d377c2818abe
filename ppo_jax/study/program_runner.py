"""One program of a sweep run through ppo_jax.run.packed.run_packed, its results split back per configuration:
the code path of a sweep's run and of its compile processes (ppo_jax.study.precompile) alike."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.registry import make
from ppo_jax.core.config import ConfigError
from ppo_jax.run import checkpoint as ckpt
from ppo_jax.run.options import CheckpointPlan, RunOptions, chunk_length
from ppo_jax.run.packed import run_packed
from ppo_jax.study.sweep import VMAPPED_ENV_PARAMS, Program

PROGRESS_SECONDS = 30.0


def setup_for(program: Program, env: Any) -> Callable[[Any], Any] | None:
    """The batch rewrite that gives each run its configuration's value of the vmapped parameter."""
    if program.vmapped is None:
        return None
    restrict = VMAPPED_ENV_PARAMS[(program.env_name, program.vmapped)]
    values = np.asarray([c.env_params[program.vmapped] for c in program.configurations for _ in c.seeds])
    every = tuple(sorted({v.item() for v in values}))

    def setup(states: Any, keys: Any) -> Any:
        # The batch may be padded past the real runs to fill the devices: padding repeats the last value.
        batch = states.iteration.shape[0]
        per_run = jnp.asarray(np.concatenate([values, np.repeat(values[-1:], max(0, batch - len(values)))]))
        return jax.vmap(lambda s, k, v: restrict(env, s, k, v, every))(states, keys, per_run[:batch])

    return setup


def run_program(
    index: int,
    program: Program,
    count: int,
    log: Callable[[str], None],
    should_stop: Callable[[], bool],
    out: Path | None = None,
    checkpoints_per_run: int | None = None,
    compiling: RunOptions | None = None,
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]] | None:
    """One program through run_packed; its metrics and timing split back per configuration (None if it
    was stopped before its first iteration). `compiling`: how its programs compile (RunOptions'
    compile_only, clean_lowering and executables; its progress, checkpoints and stopping are this
    function's): with compile_only, its programs compiled, nothing run (ppo_jax.study.precompile), None;
    clean_lowering: lowered as a compile process lowers them (ppo_jax.run.lowering), so that the run
    finds what those processes compiled; executables: the folder its compile process wrote its
    compiled programs to (written there with compile_only)."""
    env = make(program.env_name, **program.env_params)
    label = ", ".join(c.name for c in program.configurations)
    if len(label) > 70:
        label = f"{program.configurations[0].name} .. {program.configurations[-1].name}"
    config = program.config
    compiling = RunOptions() if compiling is None else compiling
    last_line = [time.perf_counter()]

    def progress(done: int, chunk: dict | None) -> None:
        # A line at most every PROGRESS_SECONDS (long MuJoCo runs); the end is logged below.
        if chunk is None or done >= config.iterations or time.perf_counter() - last_line[0] < PROGRESS_SECONDS:
            return
        last_line[0] = time.perf_counter()
        log(
            f"  [{index + 1}/{count}] {label}: iteration {done}/{config.iterations}, "
            f"mean return {float(np.nanmean(chunk['episode_return'][:, -1])):.3f}"
        )

    checkpoints = None
    if out is not None:
        folder = Path(out) / "programs" / program.id / "checkpoints"
        found = ckpt.latest(folder)
        if found is not None and found[1].get("run_config") != program.record():
            raise ConfigError(
                f"--out {str(out)!r} holds a checkpoint of {program.id} run with another set-up (other "
                "--seeds, --set or --quick); allowed: the same options as before, or a new folder"
            )
        resume = found is not None
        every = None
        if checkpoints_per_run:  # a multiple of the chunk the run has without checkpoints: the same chunks
            chunk = chunk_length(config.iterations)
            every = chunk * max(1, round(config.iterations / checkpoints_per_run / chunk))
        checkpoints = CheckpointPlan(folder, program.record(), every, keep=1, resume=resume)
        if resume and not compiling.compile_only:
            log(f"  [{index + 1}/{count}] {program.id}: resuming from its newest checkpoint")
    results = run_packed(
        [c.config for c in program.configurations],
        env,
        [c.seeds for c in program.configurations],
        dataclasses.replace(compiling, progress=progress, should_stop=should_stop, checkpoints=checkpoints),
        setup=setup_for(program, env),
    )
    if compiling.compile_only:
        return None
    if results[0].done == 0:  # stopped while compiling: nothing to report or keep
        log(f"  [{index + 1}/{count}] {label}: stopped before its first iteration")
        return None
    metrics, timing = {}, {}
    for c, result in zip(program.configurations, results, strict=True):
        metrics[c.name] = {k: np.asarray(v) for k, v in result.metrics.items()}
        timing[c.name] = {
            "program": program.id,
            "program_runs": len(program.seeds),
            **result.call_cost(),
            "compile_breakdown": result.compile_breakdown,
            "steps_per_second": result.steps_per_second,
            "iterations_done": result.done,
            "resumed_from": result.resumed_from,
            "stop_reason": result.stop_reason,
            "seconds_per_iteration": result.seconds_per_iteration,
            "total": result.cost(),
            **({"loaded": list(result.loaded)} if result.loaded else {}),
        }
    first = results[0]
    returns = np.concatenate([np.asarray(r.metrics["episode_return"])[:, -1] for r in results])
    stopped = "" if first.done == config.iterations else f" (stopped at iteration {first.done} of {config.iterations})"
    log(
        f"  [{index + 1}/{count}] {label}: {len(program.seeds)} runs in one program{stopped}, compile "
        f"{first.compile_seconds:.1f} s, run {first.run_seconds:.1f} s, final mean return {np.nanmean(returns):.3f}"
    )
    return metrics, timing

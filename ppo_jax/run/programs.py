"""A run's compiled programs: the chunk, the divergence guard's finiteness check and the evaluation,
lowered from the abstract state and compiled ahead of time (`compile_programs`), or compiled and not
run (`compile_without_running`, what a compile process does).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from ppo_jax.core.config import PPOConfig
from ppo_jax.core.evaluation import evaluate_train_state, make_evaluate
from ppo_jax.core.train import Trainer, TrainState
from ppo_jax.run import checkpoint as ckpt
from ppo_jax.run.lowering import Compiler
from ppo_jax.run.options import RunOptions
from ppo_jax.run.starts import InitFn, Placement


def _all_finite(tree: Any) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.ones((), bool)


# Evaluation draws its keys from the seed's key folded with this constant and the iteration, so it
# never consumes (or perturbs) the training's own key stream.
_EVAL_STREAM = 0x65766131


def _compile_evaluation(
    config: PPOConfig, trainer: Any, template: TrainState, keys: jax.Array, compiler: Compiler
) -> Callable:
    """`evaluate(states, seed_keys, iteration) -> {"eval_return": [S], "eval_length": [S]}`, compiled:
    the mean over `config.eval_envs` episodes of each seed's current policy (ppo_jax.core.evaluation)."""
    evaluate_policy = make_evaluate(
        config, trainer.env, config.eval_envs, config.eval_deterministic, policies=trainer.packing.policies
    )

    def one_seed(state: TrainState, key: jax.Array, iteration: jax.Array) -> dict[str, jax.Array]:
        key = jax.random.fold_in(jax.random.fold_in(key, _EVAL_STREAM), iteration)
        out = evaluate_train_state(evaluate_policy, state, key)
        return {
            "eval_return": jnp.mean(out["episode_return"]),
            "eval_length": jnp.mean(out["episode_length"].astype(jnp.float32)),
            "eval_steps": out["steps"],
        }

    return compiler("evaluate", jax.jit(jax.vmap(one_seed, in_axes=(0, 0, None))), template, keys, jnp.int32(0))


@dataclasses.dataclass(frozen=True)
class Programs:
    """A run's compiled chunk programs, lowered from the abstract state so that a fresh and a
    restored run use the same ones."""

    chunk: int
    step: Callable  # states -> (states, metrics [S, chunk, ...]): `chunk` iterations of every seed
    finite: Callable  # params -> [S] bool: whether all of a seed's parameters are finite
    evaluate: Callable | None  # (states, keys, iteration) -> {"eval_return", "eval_length"} [S]; None: no eval
    # Each program's compile time; on a GPU "eval_compile" arrives once the evaluation, compiled
    # beside the first chunks, is ready.
    seconds: dict[str, float] = dataclasses.field(default_factory=dict)


def compile_programs(
    config: PPOConfig, trainer: Trainer, placement: Placement, chunk: int, compiler: Compiler
) -> Programs:
    """A chunk of `chunk` iterations, the divergence guard and (with `config.eval_envs`) the
    evaluation, compiled for `placement.template`."""
    template = placement.template
    seconds: dict[str, float] = {}
    evaluating = None
    if config.eval_envs:

        def compile_evaluation() -> Callable:
            begin = time.perf_counter()
            program = _compile_evaluation(config, trainer, template, placement.keys, compiler)
            seconds["eval_compile"] = time.perf_counter() - begin
            return program

        # Started first, in a thread of its own: XLA compiles a module on one core, so the
        # evaluation compiles beside the chunk (and the caller's init) instead of after it.
        evaluating = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="eval-compile").submit(
            compile_evaluation
        )
    begin = time.perf_counter()
    step = compiler(
        f"chunk-{chunk}",
        jax.jit(jax.vmap(lambda s: trainer.run(s, chunk)), out_shardings=(placement.shardings, placement.by_seed)),
        template,
    )
    seconds["step_compile"] = time.perf_counter() - begin
    # A program of its own (rather than another output of `step`), so that the guard cannot
    # change how XLA fuses the training computation.
    finite = compiler("finite", jax.jit(jax.vmap(_all_finite)), template.params)
    evaluate = None
    if evaluating is not None:
        evaluate = _Deferred(evaluating) if _evaluation_compiles_beside_the_run() else evaluating.result()
    return Programs(chunk, step, finite, evaluate, seconds)


def compile_without_running(
    config: PPOConfig, trainer: Trainer, vinit: InitFn, placement: Placement, options: RunOptions, compiler: Compiler
) -> None:
    """run_seeds' programs compiled and not run: the init (a fresh run's) and compile_programs for
    the chunk length that run_seeds would choose (a resumed run's comes from its checkpoint)."""
    found = ckpt.latest(options.checkpoints.directory) if options.resumes else None
    if found is not None:
        length = int(found[1]["chunk"])
    else:
        length = options.chunk_of(config.iterations)
        compiler("init", jax.jit(vinit, out_shardings=placement.shardings), placement.keys, placement.hparams)
    programs = compile_programs(config, trainer, placement, length, compiler)
    if isinstance(programs.evaluate, _Deferred):
        programs.evaluate.ready()


def _evaluation_compiles_beside_the_run() -> bool:
    """Whether the first chunks start before the evaluation's program is ready: on a GPU the
    device runs them while the host finishes it (the first evaluation waits for it); on a CPU they
    would share the cores with it, so the run starts once it is ready."""
    return jax.default_backend() != "cpu"


class _Deferred:
    """A compiled program still compiling in another thread: the first call waits for it.

    `idle_seconds` is how long that call waited with the device done: a call made while the
    program still compiles first lets the device finish the work its inputs come from, so that
    only the wait after that counts (the run counts it as compile time, not run time)."""

    def __init__(self, future: concurrent.futures.Future) -> None:
        self._future = future
        self.idle_seconds = 0.0

    def __call__(self, *args: Any) -> Any:
        if not self._future.done():
            jax.block_until_ready(args)
            begin = time.perf_counter()
            self._future.result()
            self.idle_seconds = time.perf_counter() - begin
        return self._future.result()(*args)

    def ready(self) -> None:
        """Waits until the program is compiled."""
        self._future.result()

"""The host side of a run: compile once, advance all seeds chunk by chunk, time it, show progress.

`run_seeds(config, env, seeds)` vmaps every seed (and optionally a batch of `Hyperparams`) into
one program, compiles `init` and one chunk ahead of time (so compile time is measured apart from
run time), then calls the compiled chunk until the run is done, pulling metrics to the host
between chunks for the progress bar. A chunk's length divides the number of iterations, so one
program serves every chunk. With `config.eval_envs > 0`, each chunk's end also evaluates every
seed's policy on envs of its own (a third compiled program; metrics `eval_return`, `eval_length`,
NaN at the iterations in between).

Between chunks the host also guards the run: a NaN or Inf in a seed's losses, returns or
parameters stops every seed at the end of that chunk (the healthy seeds' results so far are kept,
the sick seeds are named in `RunResult.diverged`); `should_stop()` (set by a signal handler) stops
it cleanly; and with a `CheckpointPlan` the whole vmapped state is saved every `every` iterations
(the chunk length then divides `every`) and when the run stops early, and a run may start from its
newest checkpoint. Since a chunk's program is the same whatever came before, a resumed run computes
bit for bit what the uninterrupted run would have (given the same chunk length, which the
checkpoint records).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.run import sharding
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.train import Hyperparams, TrainState, make_trainer


@dataclasses.dataclass
class RunResult:
    config: PPOConfig
    seeds: list[int]
    metrics: dict[str, np.ndarray]   # each [seeds, iterations, ...]
    state: TrainState                # final state of every seed (leading axis: seeds)
    compile_seconds: float
    run_seconds: float
    # How the run ended; the defaults describe a run that went from iteration 0 to the end.
    iterations_done: int | None = None            # None: config.iterations
    resumed_from: int = 0                          # iteration the run started from (a checkpoint's)
    stop_reason: str | None = None                 # None, "interrupted" or "diverged"
    diverged: dict[int, int] = dataclasses.field(default_factory=dict)  # seed -> first bad iteration (1-based)
    checkpoint: Path | None = None                 # newest complete checkpoint written or resumed from
    mesh: dict[str, Any] | None = None             # how seeds and envs lay on the devices (ppo_jax.run.sharding)

    @property
    def done(self) -> int:
        return self.config.iterations if self.iterations_done is None else self.iterations_done

    @property
    def completed(self) -> bool:
        return self.stop_reason is None and self.done >= self.config.iterations

    @property
    def steps_per_second(self) -> float:
        """Environment steps of all seeds together per second of compiled run time (compile excluded);
        of this process's part only, for a resumed run."""
        return len(self.seeds) * (self.done - self.resumed_from) * self.config.batch_size / max(self.run_seconds, 1e-9)

    def timing(self) -> dict[str, Any]:
        return {
            "steps_per_second": self.steps_per_second,
            "compile_seconds": self.compile_seconds,
            "run_seconds": self.run_seconds,
            "device": device_description(),
            "jax_version": jax.__version__,
            "mesh": self.mesh,
        }


def device_description() -> str:
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)} x{jax.device_count()}"


CACHE_MAX_BYTES = 8 << 30   # the persistent compilation cache's size limit (least recently used go first)


def enable_compilation_cache(path: str | os.PathLike | None = None) -> None:
    """JAX's persistent compilation cache, so that a repeated CLI run skips XLA compilation.

    `PPO_JAX_CACHE=0` turns it off; `PPO_JAX_CACHE=DIR` moves it."""
    setting = os.environ.get("PPO_JAX_CACHE", "")
    if setting == "0":
        return
    path = path or setting or Path.home() / ".cache" / "ppo-jax" / "xla"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    # JAX writes a cache entry in place (no rename), and only its size limit turns on the file lock
    # around reads and writes; without it a second process (a parallel sweep, a test worker) can load
    # an entry another one is still writing. Runs that hung in block_until_ready were all seen beside
    # other processes sharing this folder.
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    stamp_unstamped_cache_entries(Path(path))


def stamp_unstamped_cache_entries(path: Path) -> int:
    """Give every entry in the cache folder that lacks one its last-use stamp (its mtime); returns
    how many were stamped.

    With a size limit JAX keeps a `KEY-atime` file beside each `KEY-cache` and reads all of them
    before each write, so one entry without its stamp makes every later write fail (a warning per
    compile, and nothing cached): entries written without a limit (JAX's default, or this project
    before it set one) have none, and a process killed between the two writes leaves one without.
    Written by hand, after jax._src.lru_cache (8 bytes, little-endian nanoseconds), as JAX has no
    public repair."""
    stamped = 0
    try:
        entries = list(path.glob("*-cache"))
    except OSError:
        return 0
    for entry in entries:
        stamp = entry.with_name(entry.name[: -len("-cache")] + "-atime")
        try:
            if not stamp.exists():
                stamp.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
                stamped += 1
        except OSError:   # removed meanwhile by another process's eviction, or a read-only folder
            continue
    return stamped


def run_cpu_computations_inline() -> None:
    """XLA's CPU computations run in the calling thread rather than through async dispatch.

    Runs on the CPU were seen to stop for good, rarely, with the main thread in
    `jax::BlockUntilReadyWithCancel`. This setting did not prevent that: the cause was a deadlock
    in jaxlib's batched LAPACK QR, now avoided where it arose (ppo_jax.core.networks.init_one_at_a_time).
    It is kept because a computation that never ends then shows where it is, inside `Execute` on
    the main thread, rather than behind a wait on another thread. What it costs is the overlap of
    host work with the CPU computation, which these runs barely use. JAX reads it when it creates
    its CPU client, so this must run before the first computation; GPU runs are unaffected."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)


def configure_runtime() -> None:
    """What every command that computes sets before its first computation: CPU computations
    inline (run_cpu_computations_inline) and the persistent compilation cache."""
    run_cpu_computations_inline()
    enable_compilation_cache()


def compiler_options() -> dict[str, Any] | None:
    """On the CPU, XLA's backend optimisation level 1 compiles these programs ~40% faster than the
    default with the same run time here (measured on the bandits); elsewhere XLA's defaults."""
    return {"xla_backend_optimization_level": 1} if jax.default_backend() == "cpu" else None


def chunk_length(iterations: int, chunks: int = 20, dividing: int | None = None) -> int:
    """The largest divisor of `iterations` (and of `dividing`, when given: a checkpoint interval)
    that is at most ceil(iterations / chunks)."""
    n = iterations if dividing is None else math.gcd(iterations, dividing)
    target = max(1, -(-iterations // chunks))
    # Divisors in pairs up to sqrt(n): a hostile --iterations 10**12 must not hang the loop.
    divisors = {d for i in range(1, math.isqrt(n) + 1) if n % i == 0 for d in (i, n // i)}
    return max(d for d in divisors if d <= target)


@dataclasses.dataclass(frozen=True)
class CheckpointPlan:
    """Where and when `run_seeds` checkpoints (see ppo_jax.run.checkpoint for the format)."""

    directory: Path                  # RUN/checkpoints
    run_config: dict[str, Any]       # the run's config.json, recorded in every checkpoint
    every: int | None = None         # save every `every` iterations and at the end; None: only on an early stop
    keep: int = 3                    # complete checkpoints kept (the newest)
    resume: bool = False             # start from the newest complete checkpoint in `directory`


# What the divergence guard watches besides the parameters: the losses and the returns.
GUARDED_METRICS = ("loss", "policy_loss", "value_loss", "episode_return", "reward")


def _all_finite(tree: Any) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.ones((), bool)


def diverged_seeds(metrics: dict[str, np.ndarray], params_finite: np.ndarray, first_iteration: int,
                   seeds: Sequence[int]) -> dict[int, int]:
    """{seed: first iteration (1-based) with a NaN/Inf} over one chunk's host metrics
    ([seeds, chunk, ...]) and the per-seed finiteness of the parameters at the chunk's end."""
    length = next(iter(metrics.values())).shape[1]
    bad = np.zeros((len(seeds), length), bool)
    for name in GUARDED_METRICS:
        if name in metrics:
            value = np.asarray(metrics[name])
            bad |= ~np.isfinite(value).reshape(value.shape[:2] + (-1,)).all(axis=-1)
    out = {}
    for s, seed in enumerate(seeds):
        if bad[s].any():
            out[seed] = first_iteration + int(np.argmax(bad[s])) + 1
        elif not params_finite[s]:
            out[seed] = first_iteration + length
    return out


def _joined(pieces: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-chunk host metrics ([seeds, chunk, ...] each) joined along the iteration axis."""
    return {k: np.concatenate([p[k] for p in pieces], axis=1) for k in pieces[0]} if pieces else {}


# Evaluation draws its keys from the seed's key folded with this constant and the iteration, so it
# never consumes (or perturbs) the training's own key stream.
_EVAL_STREAM = 0x65766131


def _compile_evaluation(config: PPOConfig, trainer: Any, template: TrainState, keys: jax.Array,
                        options: dict[str, Any] | None) -> Callable:
    """`evaluate(states, seed_keys, iteration) -> {"eval_return": [S], "eval_length": [S]}`, compiled:
    the mean over `config.eval_envs` episodes of each seed's current policy (ppo_jax.core.evaluation)."""
    from ppo_jax.core.evaluation import evaluate_train_state, make_evaluate

    evaluate_policy = make_evaluate(config, trainer.env, config.eval_envs, config.eval_deterministic)

    def one_seed(state: TrainState, key: jax.Array, iteration: jax.Array) -> dict[str, jax.Array]:
        key = jax.random.fold_in(jax.random.fold_in(key, _EVAL_STREAM), iteration)
        out = evaluate_train_state(evaluate_policy, state, key)
        return {"eval_return": jnp.mean(out["episode_return"]),
                "eval_length": jnp.mean(out["episode_length"].astype(jnp.float32))}

    program = jax.jit(jax.vmap(one_seed, in_axes=(0, 0, None)))
    return program.lower(template, keys, jnp.int32(0)).compile(options)


EVALUATIONS = 20   # evaluations per run (about evenly spaced, and always one after the last chunk)
EVALUATED = ("eval_return", "eval_length")


def evaluates_after(done: int, chunk: int, iterations: int, evaluations: int = EVALUATIONS) -> bool:
    """Whether the chunk that ends at iteration `done` is followed by an evaluation: when it
    crosses a multiple of ceil(iterations / evaluations), and at the end of the run. (Chunks can
    be short, e.g. 3 iterations for 489 = 3 x 163, and an MJX evaluation is 1000 steps.)"""
    every = max(1, -(-iterations // evaluations))
    return done == iterations or done // every > (done - chunk) // every


def _at_chunk_end(evaluated: dict[str, np.ndarray] | None, chunk: int, seeds: int) -> dict[str, np.ndarray]:
    """Per-seed evaluation results ([S]) as per-iteration metrics of the chunk ([S, chunk]): NaN
    except at the chunk's last iteration, the one they were measured after (all NaN: no evaluation)."""
    out = {}
    for name in EVALUATED:
        column = np.full((seeds, chunk), np.nan, np.float32)
        if evaluated is not None:
            column[:, -1] = evaluated[name]
        out[name] = column
    return out


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """One key per seed: seed k gets `jax.random.key(k)`, alone or in a batch."""
    return jax.vmap(jax.random.key)(jnp.asarray(list(seeds), dtype=jnp.uint32))


def run_seeds(config: PPOConfig, env: Any, seeds: Sequence[int], hparams: Hyperparams | None = None,
              progress: Callable[[int, dict[str, np.ndarray]], None] | None = None,
              chunk: int | None = None, *, checkpoints: CheckpointPlan | None = None,
              should_stop: Callable[[], bool] | None = None, devices: int | None = None,
              env_shards: int | None = None,
              setup: Callable[[TrainState], TrainState] | None = None) -> RunResult:
    """Trains every seed in one vmapped program; `hparams` (optional) has a leading seeds axis.

    `progress(iterations_done, metrics_of_chunk)` is called on the host after each chunk, and
    once with (iterations already done, None) when compilation is done and the run starts.
    `should_stop()` is asked before each chunk is dispatched; once it says True the chunk in
    flight is finished, checkpointed (with `checkpoints`) and the run returns early.
    `devices` (default: all local ones) and `env_shards` lay the seeds and envs over a mesh
    (ppo_jax.run.sharding); in a multi-process run the result holds this process's seeds.
    `setup(states) -> states` (optional, pure) rewrites the batch of initial states (leading axis:
    seeds, padded to fill the devices) inside the compiled init, e.g. to give each seed its own
    task so that a sweep over an environment parameter runs in one program (experiments.sweep)."""
    trainer = make_trainer(config, env)
    seeds = [int(s) for s in seeds]
    keys = seed_keys(seeds)
    options = compiler_options()
    every = checkpoints.every if checkpoints is not None else None

    start = time.perf_counter()
    hp_axis = None if hparams is None else 0
    vinit = jax.vmap(trainer.init, in_axes=(0, hp_axis))
    if setup is not None:
        fresh = vinit
        vinit = lambda k, h: setup(fresh(k, h))  # noqa: E731
    template = jax.eval_shape(vinit, keys, hparams)
    # Seeds padded to fill the mesh, every array placed on it; checkpoints hold the unpadded state.
    layout = sharding.make_layout(len(seeds), config.envs_per_seed, devices, env_shards)
    stored, shardings, by_seed = template, layout.state_shardings(template), layout.seeds_sharding()
    keys, hparams = layout.place(layout.pad(keys), by_seed), layout.place(layout.pad(hparams), by_seed)
    template = layout.abstract(jax.eval_shape(vinit, keys, hparams), shardings)
    done0, pieces, checkpoint = 0, [], None
    if checkpoints is not None and checkpoints.resume:
        from ppo_jax.run import checkpoint as ckpt

        found = ckpt.latest(checkpoints.directory)
        if found is None:
            raise ckpt.CheckpointError(f"no complete checkpoint in {str(checkpoints.directory)!r}; "
                                       "allowed: a run folder with one")
        checkpoint, manifest = found
        state, metrics0, done0 = ckpt.restore(checkpoint, manifest, stored)
        state = layout.place(layout.pad(state), shardings)
        chunk = int(manifest["chunk"])  # the original run's: the resumed run replays its programs
        if done0 % chunk or config.iterations % chunk:
            raise ckpt.CheckpointError(f"checkpoint {str(checkpoint)!r} records chunk {chunk}, which does not "
                                       f"divide iteration {done0} of {config.iterations}; allowed: a checkpoint of this run")
        pieces.append(metrics0)
    else:
        chunk = chunk or chunk_length(config.iterations, dividing=every)
        init = jax.jit(vinit, out_shardings=shardings).lower(keys, hparams).compile(options)
        # Waited for before the other programs compile, so that compiling never overlaps running
        # on the CPU's two cores.
        state = jax.block_until_ready(init(keys, hparams))
    # Lowered from the abstract state, so a fresh and a restored run use the same program.
    step = jax.jit(jax.vmap(lambda s: trainer.run(s, chunk)),
                   out_shardings=(shardings, by_seed)).lower(template).compile(options)
    # A program of its own (rather than another output of `step`), so that the guard cannot
    # change how XLA fuses the training computation.
    finite = jax.jit(jax.vmap(_all_finite)).lower(template.params).compile(options)
    evaluate = _compile_evaluation(config, trainer, template, keys, options) if config.eval_envs else None
    jax.block_until_ready(state)
    compile_seconds = time.perf_counter() - start

    def save(state: TrainState, done: int) -> Path:
        from ppo_jax.run import checkpoint as ckpt

        return ckpt.save(checkpoints.directory, layout.unpad(state), _joined(pieces), iteration=done, chunk=chunk,
                         run_config=checkpoints.run_config, keep=checkpoints.keep)

    if progress is not None:
        progress(done0, None)
    start = time.perf_counter()
    done, saved = done0, done0
    final, final_done = state, done0    # the newest state whose metrics are all on the host
    stop_reason, diverged = None, {}
    # The next chunk is dispatched before the previous chunk's metrics are pulled to the host (and
    # checked, and checkpointed), so the device does not wait on the host.
    pending = None
    while True:
        dispatched = None
        if done < config.iterations:
            if should_stop is not None and sharding.any_process(should_stop()):
                stop_reason = "interrupted"
            else:
                state, metrics = step(state)
                done += chunk
                evaluated = (evaluate(state, keys, jnp.int32(done))
                             if evaluate is not None and evaluates_after(done, chunk, config.iterations) else None)
                dispatched = (done, state, metrics, finite(state.params), evaluated)
        if pending is not None:
            p_done, p_state, p_metrics, p_finite, p_evaluated = pending
            host = layout.host(p_metrics)   # this process's seeds, padding dropped
            if evaluate is not None:
                host.update(_at_chunk_end(None if p_evaluated is None else layout.host(p_evaluated),
                                          chunk, len(seeds)))
            pieces.append(host)
            final, final_done = p_state, p_done
            bad = sharding.union_over_processes(  # every process stops at the same chunk
                diverged_seeds(host, layout.host(p_finite), p_done - chunk, seeds[layout.local_block]), seeds)
            if bad:
                # The state in flight descends from a bad one: drop it, and keep the last good
                # checkpoint as it is.
                stop_reason, diverged = "diverged", bad
                break
            if progress is not None:
                progress(p_done, host)
            if every is not None and (p_done % every == 0 or p_done == config.iterations):
                checkpoint, saved = save(p_state, p_done), p_done
        if dispatched is None:
            break
        pending = dispatched
    done = final_done
    if stop_reason == "interrupted" and checkpoints is not None and done > saved:
        checkpoint = save(final, done)
    jax.block_until_ready(final)
    run_seconds = time.perf_counter() - start

    return RunResult(config, seeds[layout.local_block], _joined(pieces), layout.unpad(final), compile_seconds,
                     run_seconds, iterations_done=done, resumed_from=done0, stop_reason=stop_reason,
                     diverged=diverged, checkpoint=checkpoint, mesh=layout.describe())

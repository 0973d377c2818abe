"""The chunk loop: dispatch a chunk, pull the one before it to the host, guard, report, checkpoint.

`run_chunks` calls the compiled chunk from a `Start` until the run is done. The next chunk is
dispatched before the previous chunk's metrics are pulled to the host, so the device does not wait
on the host. Between chunks the host evaluates (where `evaluates_after` says), checks every seed
for NaN or Inf (the divergence guard: `diverged_seeds`; in a packed program per group of runs),
reports to `progress`, checkpoints and honours a stop request; none of this feeds back into the
computation.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.core.train import TrainState
from ppo_jax.run import checkpoint as ckpt
from ppo_jax.run import sharding
from ppo_jax.run.options import CheckpointPlan, RunOptions
from ppo_jax.run.programs import Programs
from ppo_jax.run.result import GroupStop, added
from ppo_jax.run.starts import Placement, Start

# What the divergence guard watches besides the parameters: the losses and the returns.
GUARDED_METRICS = ("loss", "policy_loss", "value_loss", "episode_return", "reward")


def diverged_seeds(
    metrics: dict[str, np.ndarray], params_finite: np.ndarray, first_iteration: int, seeds: Sequence[int]
) -> dict[int, int]:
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


def joined(pieces: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-chunk host metrics ([seeds, chunk, ...] each) joined along the iteration axis."""
    return {k: np.concatenate([p[k] for p in pieces], axis=1) for k in pieces[0]} if pieces else {}


EVALUATED = ("eval_return", "eval_length")


def evaluates_after(done: int, chunk: int, iterations: int, evaluations: int) -> bool:
    """Whether the chunk that ends at iteration `done` is followed by an evaluation, for a run of
    `evaluations` of them (config.num_evals): when it crosses a multiple of ceil(iterations /
    evaluations), and at the end of the run. (Chunks can be short, e.g. 3 iterations for 489 =
    3 x 163, and an MJX evaluation is up to 1000 steps.) Chunk ends are the only places, so a run
    of fewer chunks than `evaluations` evaluates after every chunk."""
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


@dataclasses.dataclass(frozen=True)
class InFlight:
    """A dispatched chunk: the iteration it ends at and its outputs, still on the devices."""

    done: int
    state: TrainState
    metrics: dict[str, jax.Array]
    params_finite: jax.Array
    evaluated: dict[str, jax.Array] | None
    eval_seconds: float = 0.0  # how long the evaluation after it took (0: none)


def dispatch_chunk(
    programs: Programs, state: TrainState, done: int, keys: jax.Array, iterations: int, evaluations: int
) -> InFlight:
    """The chunk after iteration `done`, dispatched (not waited for), with the evaluation after it
    when one is due (evaluates_after). An evaluation is timed: the host waits for the chunk, runs
    it and waits for its result (a few times per run; the wait for a program still compiling
    counts as compile time, see _Deferred)."""
    state, metrics = programs.step(state)
    done += programs.chunk
    evaluated, seconds = None, 0.0
    if programs.evaluate is not None and evaluates_after(done, programs.chunk, iterations, evaluations):
        jax.block_until_ready(state)
        begin, waited = time.perf_counter(), getattr(programs.evaluate, "idle_seconds", 0.0)
        evaluated = jax.block_until_ready(programs.evaluate(state, keys, jnp.int32(done)))
        seconds = time.perf_counter() - begin - (getattr(programs.evaluate, "idle_seconds", 0.0) - waited)
    return InFlight(done, state, metrics, programs.finite(state.params), evaluated, seconds)


def host_metrics(
    programs: Programs, chunk: InFlight, layout: sharding.Layout, local_seeds: int
) -> dict[str, np.ndarray]:
    """A chunk's metrics of this process's `local_seeds` seeds on the host ([seeds, chunk, ...]),
    padding dropped, with the evaluation's columns when the run evaluates (_at_chunk_end)."""
    host = layout.host(chunk.metrics)
    if programs.evaluate is not None:
        evaluated = None if chunk.evaluated is None else layout.host(chunk.evaluated)
        host.update(_at_chunk_end(evaluated, programs.chunk, local_seeds))
    return host


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How the chunks ended: the newest state whose metrics are all on the host, and why it stopped."""

    state: TrainState  # padded, on the devices
    done: int  # its iteration
    pieces: list[dict[str, np.ndarray]]  # host metrics of iterations 1..done
    checkpoint: Path | None  # the newest complete checkpoint, written or resumed from
    stop_reason: str | None  # None (ran to the end), "interrupted" or "diverged"
    diverged: dict[int, int]  # seed -> first bad iteration (1-based)
    stopped_groups: dict[int, GroupStop] = dataclasses.field(default_factory=dict)
    eval_seconds: float = 0.0  # the evaluations' time (InFlight.eval_seconds), summed
    evaluations: int = 0
    eval_steps: int = 0  # the evaluations' loop steps, summed
    checkpoint_seconds: float = 0.0  # the checkpoint writes' time
    checkpoints: int = 0  # checkpoints written


def run_chunks(
    programs: Programs,
    placement: Placement,
    seeds: Sequence[int],
    start: Start,
    iterations: int,
    options: RunOptions,
    *,
    groups: Sequence[Sequence[int]] | None = None,
    evaluations: int = 20,
    cost_so_far: Callable[[], dict[str, float]] | None = None,
) -> Outcome:
    """Runs the chunks from `start` to `iterations`, with `evaluations` evaluations in all
    (evaluates_after) where the programs evaluate. The next chunk is dispatched before the
    previous chunk's metrics are pulled to the host, so the device does not wait on the host; on
    the host each chunk's metrics are checked for NaN/Inf (a bad seed on any process stops every
    process after that chunk, dropping the chunk in flight and keeping the last checkpoint as it
    is), reported to `options.progress`, and checkpointed every `options.checkpoints.every`
    iterations and at the end. `options.should_stop()` is asked before each dispatch; once True on
    any process, the chunk in flight is finished and, with `options.checkpoints`, saved.

    `groups` (a packed program's runs by configuration, as positions in `seeds`, whose entries
    are then unique labels) confines a NaN/Inf to its group: that group's results end at the
    chunk (`Outcome.stopped_groups`), and the run goes on until every group has stopped or the
    end. A group already bad in a restored checkpoint's metrics counts as stopped where it went bad.

    `cost_so_far()` (optional) is what this call has spent on the run besides the chunks' own
    evaluations and checkpoints (its compile and run seconds so far, RunResult.call_cost's keys);
    each checkpoint records the run's cost so far, the calls before this one (`start.cost_before`)
    included, so that a resumed run's cost covers every call."""
    layout = placement.layout
    groups = [list(range(len(seeds)))] if groups is None else [list(g) for g in groups]
    stopped = _stopped_before(start, groups, seeds) if len(groups) > 1 else {}
    local_seeds = list(seeds)[layout.local_block]
    progress, should_stop, checkpoints = options.progress, options.should_stop, options.checkpoints
    every = None if checkpoints is None else checkpoints.every
    spent = {"eval_seconds": 0.0, "evaluations": 0, "eval_steps": 0, "checkpoint_seconds": 0.0, "checkpoints": 0}

    def cost() -> dict[str, float]:
        return added(start.cost_before, cost_so_far() if cost_so_far is not None else {}, spent, {"calls": 1})

    save = None if checkpoints is None else _saver(checkpoints, layout, programs.chunk, cost, spent)
    pieces, checkpoint, saved = list(start.pieces), start.checkpoint, start.done
    state, done = start.state, start.done
    final, final_done = start.state, start.done
    stop_reason, diverged, pending = None, {}, None
    while True:
        dispatched = None
        if done < iterations:
            if should_stop is not None and sharding.any_process(should_stop()):
                stop_reason = "interrupted"
            else:
                dispatched = dispatch_chunk(programs, state, done, placement.keys, iterations, evaluations)
                state, done = dispatched.state, dispatched.done
                if dispatched.evaluated is not None:
                    spent["eval_seconds"] += dispatched.eval_seconds
                    spent["evaluations"] += 1
                    # The loop ran as long as the longest episode of any seed (vmapped, it waits for all).
                    spent["eval_steps"] += int(np.max(layout.host(dispatched.evaluated["eval_steps"])))
        if pending is not None:
            host = host_metrics(programs, pending, layout, len(local_seeds))
            pieces.append(host)
            final, final_done = pending.state, pending.done
            first = pending.done - programs.chunk
            bad = sharding.union_over_processes(  # every process stops at the same chunk
                diverged_seeds(host, layout.host(pending.params_finite), first, local_seeds), seeds
            )
            newly = [g for g, lanes in enumerate(groups) if g not in stopped and any(seeds[i] in bad for i in lanes)]
            if len(stopped) + len(newly) == len(groups) and newly:
                stop_reason, diverged = (
                    "diverged",
                    {k: v for k, v in bad.items() if _in_groups(k, newly, groups, seeds)},
                )
                for old in stopped.values():
                    diverged.update(old.diverged)
                break
            for g in newly:
                stopped[g] = GroupStop(
                    pending.done, pending.state, {seeds[i]: bad[seeds[i]] for i in groups[g] if seeds[i] in bad}
                )
            if progress is not None:
                progress(pending.done, host)
            if every is not None and (pending.done % every == 0 or pending.done == iterations):
                checkpoint, saved = save(pending.state, pending.done, pieces), pending.done
        if dispatched is None:
            break
        pending = dispatched
    if stop_reason == "interrupted" and save is not None and final_done > saved:
        checkpoint = save(final, final_done, pieces)
    return Outcome(final, final_done, pieces, checkpoint, stop_reason, diverged, stopped, **spent)


def _in_groups(label: int, chosen: Sequence[int], groups: list[list[int]], seeds: Sequence[int]) -> bool:
    return any(seeds[i] == label for g in chosen for i in groups[g])


def _stopped_before(start: Start, groups: list[list[int]], seeds: Sequence[int]) -> dict[int, GroupStop]:
    """The groups whose restored metrics already hold a NaN/Inf: stopped at the end of the chunk
    where it appeared (their state then is gone: None)."""
    if not start.pieces:
        return {}
    metrics = joined(start.pieces)
    bad = diverged_seeds(metrics, np.ones(len(seeds), bool), 0, seeds)
    out = {}
    for g, lanes in enumerate(groups):
        hits = {seeds[i]: bad[seeds[i]] for i in lanes if seeds[i] in bad}
        if hits:
            first = min(hits.values())
            out[g] = GroupStop(-(-first // start.chunk) * start.chunk, None, hits)
    return out


def _saver(
    plan: CheckpointPlan,
    layout: sharding.Layout,
    chunk: int,
    cost: Callable[[], dict[str, float]],
    spent: dict[str, float],
) -> Callable[..., Path]:
    """`save(state, done, pieces) -> checkpoint folder`: the unpadded state and the host metrics so
    far, with the run's `cost()` so far in the manifest (this write's time and count included, up to
    the manifest's own write); the write's time goes to `spent["checkpoint_seconds"]`."""

    def save(state: TrainState, done: int, pieces: list[dict[str, np.ndarray]]) -> Path:
        begin = time.perf_counter()

        def recorded() -> dict[str, Any]:
            return {"cost": added(cost(), {"checkpoint_seconds": time.perf_counter() - begin, "checkpoints": 1})}

        folder = ckpt.save(
            plan.directory,
            layout.unpad(state),
            joined(pieces),
            iteration=done,
            chunk=chunk,
            run_config=plan.run_config,
            keep=plan.keep,
            extra=recorded,
        )
        spent["checkpoint_seconds"] += time.perf_counter() - begin
        spent["checkpoints"] += 1
        return folder

    return save

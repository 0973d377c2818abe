"""Running a sweep (`run_sweep`): its programs, each compiled once with all its runs vmapped, a few in flight
at once, resumed from and saved to a results folder (ppo_jax.study.results_folder) as they end."""

from __future__ import annotations

import dataclasses
import os
import shutil
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ppo_jax.core.packing import packed_fields
from ppo_jax.run.options import RunOptions
from ppo_jax.run.runtime import device_description
from ppo_jax.study import precompile, results_folder
from ppo_jax.study.program_runner import run_program
from ppo_jax.study.sweep import Program, Sweep, SweepResult, check_workers, group_programs

PROGRAM_WORKERS = 2  # programs in flight at once by default (see run_sweep); one on a single-core CPU


def run_sweep(
    sweep: Sweep,
    log: Callable[[str], None] = print,
    command: str = "",
    workers: int | None = None,
    should_stop: Callable[[], bool] | None = None,
    out: Path | None = None,
    checkpoints_per_run: int | None = None,
    compile_processes: int | None = None,
) -> SweepResult:
    """Runs every program of the sweep (each compiled once, all its runs vmapped), `workers` at a
    time (at most MAX_PROGRAM_WORKERS). Once `should_stop()` says True, the programs running finish
    their chunk in flight and stop, programs not yet started are skipped, and the result holds the
    configurations that ran (each with the iterations it did: `timing[name]["iterations_done"]`).

    With `out` (a results folder), the sweep resumes what that folder holds: configurations already
    saved there with the same set-up are not rerun, a program with a checkpoint continues from it
    (about `checkpoints_per_run` times per run, at chunk ends; None: only when stopped), and each
    program's results are saved (save_sweep) as soon as it ends. The folder's configurations of
    other set-ups (a run with other --tasks) stay and are part of the result, and its wall time and
    count of commands (`wall_seconds`, `calls`) add this command's.

    By default two programs are in flight: on a GPU one compiles on the host while another runs
    on the device; on a CPU of two or more cores one compiles while another runs, as a small
    program's run (a loop of small steps) and its compilation each keep about one core busy. On a
    single core, one, in the calling thread. A program's results do not depend on what runs
    beside it.

    `compile_processes` (ppo_jax.study.precompile; default 0: each program compiles in the thread
    that runs it) compiles the programs to run in that many processes of their own at once, into
    the persistent compilation cache, from the start; each program runs once its process has
    ended, and finds there what the cache holds of it (ppo_jax.study.precompile says what that is
    on a GPU)."""
    if workers is None:
        single_core = jax.default_backend() == "cpu" and (os.cpu_count() or 1) < 2
        workers = 1 if single_core else PROGRAM_WORKERS
    check_workers(workers)
    start = time.perf_counter()
    programs = group_programs(sweep)
    stop = should_stop or (lambda: False)
    held = results_folder.held_results(sweep, out) if out is not None else None
    lock = threading.Lock()
    device = device_description()
    wall_before, calls = (held.wall_seconds, held.calls + 1) if held is not None else (0.0, 0)

    def finished(program: Program, part: tuple[dict, dict]) -> None:
        if held is None:
            return
        with lock:  # one writer of the folder at a time
            held.metrics.update(part[0])
            held.timing.update(part[1])
            held.device = device
            held.command = command or held.command
            held.wall_seconds, held.calls = wall_before + time.perf_counter() - start, calls
            results_folder.save_sweep(results_folder.ordered(held, sweep), out, only=set(part[0]))
        # Its results are saved and a finished program is never rerun: its checkpoints go.
        shutil.rmtree(Path(out) / "programs" / program.id, ignore_errors=True)

    done_before = {
        index
        for index, program in enumerate(programs)
        if held is not None and all(results_folder.holds_complete(held, c) for c in program.configurations)
    }
    for index, program in enumerate(programs):
        packed = sorted(packed_fields([c.config for c in program.configurations]))
        how = f"packed: {', '.join(packed)}" if packed else "one set-up"
        log(
            f"  program {index + 1}/{len(programs)} {program.id}: {len(program.configurations)} configuration(s), "
            f"{len(program.seeds)} runs ({how}){'; done earlier' if index in done_before else ''}"
        )

    to_run = [i for i in range(len(programs)) if i not in done_before]
    cut_short: set[str] = set()  # configurations this command ran and stopped before their end
    processes = compile_processes or 0
    compiled = precompile.start(
        {i: programs[i] for i in to_run}, processes, out, checkpoints_per_run, log, stop, len(programs)
    )

    def run(ip: tuple[int, Program]) -> tuple[dict, dict] | None:
        index, program = ip
        if index in done_before:
            log(f"  [{index + 1}/{len(programs)}] {program.id}: done in an earlier run, kept")
            return {c.name: held.metrics[c.name] for c in program.configurations}, {
                c.name: held.timing.get(c.name, {}) for c in program.configurations
            }
        precompiled = compiled.wait(index)
        if stop():
            return None
        part = run_program(
            index,
            program,
            len(programs),
            log,
            stop,
            out,
            checkpoints_per_run,
            RunOptions(  # lowered as its compile process lowered it, loaded from what it wrote
                clean_lowering=precompiled is not None,
                executables=compiled.executables(index) if precompiled is not None and precompiled["ok"] else None,
            ),
        )
        if part is None:
            return None
        if sweep.metrics is not None:
            part = ({name: _kept(m, sweep.metrics) for name, m in part[0].items()}, part[1])
        for name, timing in part[1].items():
            # How many programs shared the device: its seconds per iteration were measured beside them.
            timing["in_flight"] = min(workers, len(to_run))
            timing["device"] = device  # a run resumed over several calls may change cards: the last one's
            if precompiled is not None:  # what its compile process took (it ran before this program's compile)
                resumed = held is not None and timing.get("resumed_from")
                earlier = held.timing.get(name, {}).get("precompile") if resumed else None
                timing["precompile"] = precompile_record(precompiled, earlier)
        if all(results_folder.run_finished(c, part[1][c.name]) for c in program.configurations):
            finished(program, part)
            if held is not None:
                log(f"  [{index + 1}/{len(programs)}] {program.id}: results saved in {out}")
        else:
            with lock:
                cut_short.update(part[0])
        return part

    try:
        if workers <= 1:  # in this thread: no thread of ours between XLA and its caller
            done = [run(ip) for ip in enumerate(programs)]
        else:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                done = list(pool.map(run, enumerate(programs)))
    finally:
        compiled.close()
    metrics = {name: m for part, _ in filter(None, done) for name, m in part.items()}
    timing = {name: t for _, part in filter(None, done) for name, t in part.items()}
    saved: tuple[str, ...] = ()
    if held is not None:  # the folder's other configurations (earlier runs of other tasks) stay
        # Final in the folder: earlier runs' files and this run's finished programs'; a program that
        # resumed an earlier cut and was cut short again has more iterations than its files.
        saved = tuple(name for name in held.metrics if name not in cut_short)
        metrics = {**{k: v for k, v in held.metrics.items() if k not in metrics}, **metrics}
        timing = {**{k: v for k, v in held.timing.items() if k not in timing}, **timing}
        sweep = results_folder.joined(held.sweep, sweep)
    ran = dataclasses.replace(sweep, configurations=tuple(c for c in sweep.configurations if c.name in metrics))
    wall = wall_before + time.perf_counter() - start
    return SweepResult(ran, metrics, timing, command, wall, device, saved, calls)


def precompile_record(precompiled: Mapping[str, Any], earlier: Mapping[str, Any] | None) -> dict[str, Any]:
    """This call's compile process (`precompiled`: its seconds, whether it worked) with `total_seconds`,
    its seconds plus those of the earlier calls' processes for the same run (`earlier`: the run's
    record before this call, None for a run from iteration 0): a run resumed from a checkpoint
    compiles again in each call, as its `total` counts for the compile in the run."""
    before = 0.0 if not earlier else earlier.get("total_seconds", earlier.get("seconds")) or 0.0
    return {**precompiled, "total_seconds": before + (precompiled.get("seconds") or 0.0)}


def _kept(metrics: Mapping[str, np.ndarray], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """`metrics` restricted to `names` (Sweep.metrics), in the metrics' own order."""
    return {k: v for k, v in metrics.items() if k in names}

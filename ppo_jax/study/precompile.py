"""A sweep's programs compiled in processes of their own, side by side, for the run to load.

Tracing and lowering a program run Python code under one process's lock, so the threads of one
process compile one program at a time whatever the host's cores. Processes do not share that lock.
Each one runs `python -m ppo_jax.study.precompile SPEC`: it rebuilds its program from the program's
record and calls ppo_jax.study.program_runner.run_program with compile_only=True, the code path of
the run itself, so it compiles the same modules (init, chunk, guard, evaluation) for the same inputs.
Both lower them from empty trace caches (ppo_jax.run.lowering), so they make the same modules and
cache keys; the process also writes each compiled program to a folder of its own, and the run loads
it from there on a GPU (no tracing, which otherwise takes much of a large program's compile there)
and finds it in the persistent cache on a CPU.

    compiled = start(programs, processes, out, checkpoints_per_run, log, should_stop, count)
    compiled.wait(index)         # once program `index`'s process has ended: {"seconds", "ok"}, or None
    compiled.executables(index)  # the folder it wrote its compiled programs to
    compiled.close()             # ends the processes still compiling (a stopped sweep)

A process that fails costs nothing but its time: the run then compiles that program itself.

On a CPU the run finds a bandit sweep's programs in the cache and its results are bit for bit those
of a sweep that compiles in its threads; on a GPU host the run loads every module its processes
compiled, so an MJX experiment on a GPU starts them by default
(ppo_jax.cli.experiment.default_compile_processes). docs/mujoco.md, "What the appendix costs", has
the measurements.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax

from ppo_jax.core.config import ConfigError
from ppo_jax.run.options import RunOptions
from ppo_jax.run.runtime import configure_runtime
from ppo_jax.study.program_runner import run_program
from ppo_jax.study.sweep import Configuration, Program

# Host memory one compiling process may take: MJX Humanoid's programs peak at a few GiB in XLA.
MEMORY_PER_PROCESS = 6 << 30


def cache_dir() -> str | None:
    """The persistent compilation cache's folder, None when it is off."""

    return jax.config.jax_compilation_cache_dir or None


def most_processes(programs: int) -> int:
    """The most compile processes worth starting for `programs` programs: one per program, at most
    the host's cores less one (the run's own) and one per MEMORY_PER_PROCESS of its memory."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        memory = MEMORY_PER_PROCESS
    return max(1, min(programs, cores - 1, memory // MEMORY_PER_PROCESS))


class Precompiling:
    """The compile processes of one sweep: `wait(index)` for a program's, `close()` to end them."""

    def __init__(
        self,
        futures: Mapping[int, Future],
        procs: dict[int, subprocess.Popen],
        folder: Path | None,
        where: Path | None = None,
    ):
        self._futures = dict(futures)
        self._procs = procs
        self._folder = folder  # removed by close()
        self._where = where  # the processes' specs, logs and compiled programs
        self._closed = threading.Event()

    def executables(self, index: int) -> Path | None:
        """The folder program `index`'s process wrote its compiled programs to (None: it has none)."""
        return None if self._where is None or index not in self._futures else executables_folder(self._where, index)

    def wait(self, index: int) -> dict[str, Any] | None:
        """{"seconds": the process's wall time, "ok": whether it compiled} once program `index`'s
        process has ended; None for a program that has none."""

        future = self._futures.get(index)
        try:
            return None if future is None else future.result()
        except CancelledError:  # closed before it started
            return None

    def close(self) -> None:
        """Ends the processes still running and removes their files."""
        self._closed.set()
        for future in self._futures.values():
            future.cancel()
        for proc in list(self._procs.values()):
            if proc.poll() is None:
                proc.terminate()
        for proc in list(self._procs.values()):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)

    @property
    def closed(self) -> bool:
        return self._closed.is_set()


def start(
    programs: Mapping[int, Program],
    processes: int,
    out: Path | None,
    checkpoints_per_run: int | None,
    log: Callable[[str], None],
    should_stop: Callable[[], bool],
    count: int,
) -> Precompiling:
    """Starts compiling `programs` (index -> ppo_jax.study.sweep.Program), `processes` at a time in
    index order (0: none)."""
    if processes < 1 or not programs:
        return Precompiling({}, {}, None)
    cache = cache_dir()
    if cache is None:
        log("  compile processes need the persistent compilation cache (PPO_JAX_CACHE=0 turns it off): none started")
        return Precompiling({}, {}, None)
    processes = min(processes, most_processes(len(programs)))
    log(f"  compiling {len(programs)} program(s) in {processes} process(es) of their own, into the cache")
    kept = os.environ.get("PPO_JAX_PRECOMPILE_LOGS")  # a folder that keeps the processes' specs and logs
    folder = Path(kept) if kept else Path(tempfile.mkdtemp(prefix="ppo-jax-precompile-"))
    folder.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PPO_JAX_CACHE=cache, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    procs: dict[int, subprocess.Popen] = {}
    compiling = Precompiling({}, procs, None if kept else folder, folder)

    def compile_one(index: int, program: Any) -> dict[str, Any]:
        if compiling.closed or should_stop():
            return {"seconds": 0.0, "ok": False}
        spec = folder / f"{index}.json"
        # Only what this process writes may be loaded by the run (a kept folder may hold another sweep's).
        shutil.rmtree(executables_folder(folder, index), ignore_errors=True)
        spec.write_text(json.dumps(_spec(index, program, out, checkpoints_per_run, count, folder)))
        begin = time.perf_counter()
        with open(folder / f"{index}.log", "wb") as output:
            proc = subprocess.Popen(
                [sys.executable, "-m", "ppo_jax.study.precompile", str(spec)],
                env=env,
                stdout=output,
                stderr=subprocess.STDOUT,
            )
            procs[index] = proc
            code = proc.wait()
        seconds = time.perf_counter() - begin
        if code != 0 and not compiling.closed:
            last = _last_line(folder / f"{index}.log")
            log(f"  [{index + 1}/{count}] {program.id}: compile process failed (exit {code}: {last}); compiling here")
        return {"seconds": seconds, "ok": code == 0}

    pool = ThreadPoolExecutor(max_workers=processes, thread_name_prefix="precompile")
    compiling._futures = {i: pool.submit(compile_one, i, program) for i, program in sorted(programs.items())}
    pool.shutdown(wait=False)
    return compiling


def _spec(
    index: int, program: Any, out: Path | None, checkpoints_per_run: int | None, count: int, folder: Path
) -> dict[str, Any]:
    return {
        "executables": str(executables_folder(folder, index)),
        "index": index,
        "count": count,
        "program": program.record(),
        "vmapped": program.vmapped,
        "out": None if out is None else str(Path(out).absolute()),
        "checkpoints_per_run": checkpoints_per_run,
    }


def executables_folder(folder: Path, index: int) -> Path:
    return folder / f"{index}-executables"


def _last_line(path: Path) -> str:
    try:
        lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no output"
    return lines[-1][:200] if lines else "no output"


def main(argv: list[str] | None = None) -> int:
    """`python -m ppo_jax.study.precompile SPEC`: compile the program SPEC describes (see `start`)."""

    args = sys.argv[1:] if argv is None else argv
    spec = json.loads(Path(args[0]).read_text())
    configure_runtime()
    record = spec["program"]
    program = Program(
        tuple(Configuration.from_dict(c) for c in record["configurations"]), record["env_params"], spec["vmapped"]
    )
    out = None if spec["out"] is None else Path(spec["out"])
    try:
        run_program(
            spec["index"],
            program,
            spec["count"],
            lambda line: None,
            lambda: False,
            out,
            spec["checkpoints_per_run"],
            RunOptions(compile_only=True, clean_lowering=True, executables=Path(spec["executables"])),
        )
    except ConfigError as err:
        print(f"ppo-jax: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

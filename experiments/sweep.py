"""The shared sweep runner: an experiment's configurations x seeds, each program run once with its seeds vmapped.

An experiment states its set-up as data: a `Sweep` of `Configuration`s (labels such as objective,
policy, an env parameter; the env; the PPO config; the seeds). `run_sweep` groups configurations
into programs: configurations share one program when their PPO configs may pack
(ppo_jax.core.packing: they differ only in the objective, the policy family, the sweepable floats,
the reward scaling or advantage normalisation) and their envs differ at most in a *vmappable* env parameter (the
discrete bandit's arm count, see `VMAPPED_ENV_PARAMS`); every run of every such configuration is a
row of the same vmapped batch (ppo_jax.run.packed.run_packed, compiled once).

Results live in a folder: `sweep.json` (the set-up, timings, the command) and one
`metrics/NAME.npz` per configuration ([seeds, iterations, ...] per metric, and the advantage
histogram's bin edges beside it: ppo_jax.io.results.with_bin_edges), so that figures and
the report can be redrawn later from the folder alone (`load_sweep`), e.g. on a machine with
matplotlib after a GPU run on one without. Given that folder (`run_sweep(..., out=DIR)`), a sweep
is resumable: each program's configurations are saved as soon as it finishes (and `sweep.json`
with them), a program checkpoints as it runs (`DIR/programs/ID/checkpoints/`, with
`checkpoint_every`), and a rerun into the same folder skips the finished programs and resumes a
program cut short from its newest checkpoint, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ppo_jax.core.config import PPOConfig
from ppo_jax.run.options import RunOptions

SWEEP_VERSION = 1
PROGRESS_SECONDS = 30.0
PROGRAM_WORKERS = 2  # programs in flight at once by default (see run_sweep); one on a single-core CPU
# The most programs in flight that `run_sweep` accepts. One process's programs share its devices'
# compute stream and Python's lock: two already slow each other, and with 16 the appendix printed
# nothing for 560 s on an H100 (docs/mujoco.md, "What the appendix costs").
MAX_PROGRAM_WORKERS = 4


@dataclasses.dataclass(frozen=True)
class Configuration:
    """One point of a sweep: its coordinates (`labels`), what it runs, and on which seeds."""

    name: str  # unique within the sweep; a file name (letters, digits, _ - .)
    labels: Mapping[str, Any]  # e.g. {"objective": "clip", "policy": "softmax", "num_actions": 10}
    env_name: str
    env_params: Mapping[str, Any]
    config: PPOConfig
    seeds: tuple[int, ...]

    def make_env(self) -> Any:
        from envs.registry import make

        return make(self.env_name, **self.env_params)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "labels": dict(self.labels),
            "env": self.env_name,
            "env_params": dict(self.env_params),
            "ppo": self.config.to_dict(),
            "seeds": list(self.seeds),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Configuration:
        return cls(
            data["name"],
            dict(data["labels"]),
            data["env"],
            dict(data["env_params"]),
            PPOConfig.from_dict(data["ppo"]),
            tuple(data["seeds"]),
        )


@dataclasses.dataclass(frozen=True)
class Sweep:
    experiment: str
    configurations: tuple[Configuration, ...]
    # Iterations averaged for a run's final value: 1 for the bandits (the paper reads the last
    # iteration), more for MuJoCo returns, which are noisy from one iteration to the next.
    final_window: int = 1
    # The metrics kept of each configuration's runs (saved and returned; a configuration keeps
    # those of them it records): None keeps every metric. A sweep of hundreds of configurations
    # that reads a few of them keeps its results folder small (range-considered).
    metrics: tuple[str, ...] | None = None


@dataclasses.dataclass
class SweepResult:
    sweep: Sweep
    metrics: dict[str, dict[str, np.ndarray]]  # configuration name -> metric -> [seeds, iterations, ...]
    timing: dict[str, dict[str, Any]]  # configuration name -> its program's timing
    command: str = ""
    wall_seconds: float = 0.0  # summed over every command that wrote to the results folder
    device: str = ""
    saved: tuple[str, ...] = ()  # configurations whose metrics files in the output folder are final
    calls: int = 0  # commands that wrote to the results folder (0: not from a folder)

    def configuration(self, name: str) -> Configuration:
        return next(c for c in self.sweep.configurations if c.name == name)

    def select(self, **labels: Any) -> list[Configuration]:
        """The configurations whose labels include all of `labels`."""
        return [c for c in self.sweep.configurations if all(c.labels.get(k) == v for k, v in labels.items())]


# ---- env parameters that may vary inside one program ---------------------------------------------


def _restrict_arms(env: Any, state: Any, key: Any, num_active: Any, counts: tuple[int, ...]) -> Any:
    """One run's initial state on only `num_active` (one of `counts`) of the env's arms: the task a
    bandit of that many arms draws alone from the run's key (ppo_jax.core.train.Trainer.task_key),
    padded to the env's arms (DiscreteBandit.padded_task), and the absent arms' logits masked, so
    that they are never sampled. Every count's task is drawn and the run's selected: the draw of
    k arms is not a prefix of the draw of n (jax.random.normal's [2, n] draw and a permutation of
    n depend on n), so no one draw of n arms gives each k's."""
    import jax
    import jax.numpy as jnp

    from ppo_jax.core.train import Trainer

    task_key = Trainer.task_key(key)
    drawn = [env.padded_task(dataclasses.replace(env, num_actions=k).sample_task(task_key)) for k in counts]
    chosen = [num_active == k for k in counts[:-1]]
    task = jax.tree_util.tree_map(lambda *tasks: jnp.select(chosen, tasks[:-1], tasks[-1]), *drawn)
    num_envs = state.env_state.obs.shape[0]
    tasks = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), task)
    params = dict(state.params)
    policy = params["policy"]["params"]  # the tabular softmax's one table (flax's "params" collection)
    params["policy"] = {
        **params["policy"],
        "params": {**policy, "logits": env.mask_absent_logits(policy["logits"], task)},
    }
    return state.replace(params=params, env_state=state.env_state.replace(task=tasks))


# (env name, parameter) -> how to give each run of one program its own value of the parameter:
# f(env, state, seed key, value, every value of the program) -> the run's initial state. The
# program is built for the largest value; f rewrites one run's initial state.
VMAPPED_ENV_PARAMS: dict[tuple[str, str], Callable[[Any, Any, Any, Any, tuple[Any, ...]], Any]] = {
    ("discrete-bandit", "num_actions"): _restrict_arms,
}


@dataclasses.dataclass(frozen=True)
class Program:
    """Configurations that share one compiled program, and the env it is built for."""

    configurations: tuple[Configuration, ...]
    env_params: Mapping[str, Any]
    vmapped: str | None  # the env parameter that varies between its runs, if any

    @property
    def config(self) -> PPOConfig:
        return self.configurations[0].config

    @property
    def env_name(self) -> str:
        return self.configurations[0].env_name

    @property
    def seeds(self) -> list[int]:
        return [s for c in self.configurations for s in c.seeds]

    @property
    def id(self) -> str:
        """A name for its folder that stays the same whatever else the sweep holds."""
        import hashlib

        digest = hashlib.sha1("\n".join(c.name for c in self.configurations).encode()).hexdigest()[:8]
        return f"{self.configurations[0].name}+{len(self.configurations) - 1}-{digest}"

    def record(self) -> dict[str, Any]:
        """What the program runs, as recorded in its checkpoints (a resumed program must match it)."""
        return {"configurations": [c.to_dict() for c in self.configurations], "env_params": dict(self.env_params)}


def group_programs(sweep: Sweep) -> list[Program]:
    """Configurations whose configs pack (ppo_jax.core.packing.program_key) and whose envs differ at
    most in a vmappable env parameter become one program."""
    from ppo_jax.core.packing import program_key

    groups: dict[Any, list[Configuration]] = {}
    for c in sweep.configurations:
        vmappable = [p for (env, p) in VMAPPED_ENV_PARAMS if env == c.env_name and p in c.env_params]
        rest = tuple(sorted((k, repr(v)) for k, v in c.env_params.items() if k not in vmappable))
        key = (c.env_name, rest, program_key(c.config), tuple(vmappable))
        groups.setdefault(key, []).append(c)
    programs = []
    for (_, _, _, vmappable), members in groups.items():
        param = vmappable[0] if vmappable and len({c.env_params[vmappable[0]] for c in members}) > 1 else None
        env_params = dict(members[0].env_params)
        if param is not None:
            env_params[param] = max(c.env_params[param] for c in members)
        programs.append(Program(tuple(members), env_params, param))
    return programs


def _setup_for(program: Program, env: Any) -> Callable[[Any], Any] | None:
    """The batch rewrite that gives each run its configuration's value of the vmapped parameter."""
    if program.vmapped is None:
        return None
    import jax
    import jax.numpy as jnp

    restrict = VMAPPED_ENV_PARAMS[(program.env_name, program.vmapped)]
    values = np.asarray([c.env_params[program.vmapped] for c in program.configurations for _ in c.seeds])
    every = tuple(sorted({v.item() for v in values}))

    def setup(states: Any, keys: Any) -> Any:
        # The batch may be padded past the real runs to fill the devices: padding repeats the last value.
        batch = states.iteration.shape[0]
        per_run = jnp.asarray(np.concatenate([values, np.repeat(values[-1:], max(0, batch - len(values)))]))
        return jax.vmap(lambda s, k, v: restrict(env, s, k, v, every))(states, keys, per_run[:batch])

    return setup


# ---- running ------------------------------------------------------------------------------------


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
    program's run (a loop of small steps) and its compilation each keep about one core busy
    (failure-single-peak's three programs on two cores: 28 s against 32 s one at a time). On a
    single core, one, in the calling thread. A program's results do not depend on what runs
    beside it.

    `compile_processes` (experiments.precompile; default 0: each program compiles in the thread
    that runs it) compiles the programs to run in that many processes of their own at once, into
    the persistent compilation cache, from the start; each program runs once its process has
    ended, and finds there what the cache holds of it (experiments.precompile says what that is
    on a GPU)."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    import jax

    from experiments import precompile
    from ppo_jax.core.packing import packed_fields
    from ppo_jax.run.runtime import device_description

    if workers is None:
        single_core = jax.default_backend() == "cpu" and (os.cpu_count() or 1) < 2
        workers = 1 if single_core else PROGRAM_WORKERS
    check_workers(workers)
    start = time.perf_counter()
    programs = group_programs(sweep)
    stop = should_stop or (lambda: False)
    held = _held_results(sweep, out) if out is not None else None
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
            save_sweep(_ordered(held, sweep), out, only=set(part[0]))
        # Its results are saved and a finished program is never rerun: its checkpoints go.
        shutil.rmtree(Path(out) / "programs" / program.id, ignore_errors=True)

    done_before = {
        index
        for index, program in enumerate(programs)
        if held is not None and all(_complete(held, c) for c in program.configurations)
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
        part = _run_program(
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
        if all(_finished(c, part[1][c.name]) for c in program.configurations):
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
        sweep = _union(held.sweep, sweep)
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


def check_workers(workers: int) -> None:
    """ConfigError unless 1 <= workers <= MAX_PROGRAM_WORKERS (why the cap: at its definition)."""
    from ppo_jax.core.config import ConfigError

    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_PROGRAM_WORKERS:
        raise ConfigError(
            f"--in-flight {workers!r} is invalid; allowed: an integer in [1, {MAX_PROGRAM_WORKERS}] (the programs "
            "in flight in one process share the device's one stream and Python's lock)"
        )


def _held_results(sweep: Sweep, out: Path) -> SweepResult:
    """What `out` holds of earlier runs of this experiment (nothing, for a new folder); a ConfigError
    if it holds another experiment, or a configuration of the same name with another set-up."""
    from ppo_jax.core.config import ConfigError

    out = Path(out)
    if not (out / "sweep.json").exists():
        return SweepResult(dataclasses.replace(sweep, configurations=()), {}, {})
    held = load_sweep(out)
    if held.sweep.experiment != sweep.experiment:
        raise ConfigError(
            f"--out {str(out)!r} holds results of {held.sweep.experiment!r}, not {sweep.experiment!r}; "
            "allowed: a new folder, or the same experiment's"
        )
    if (held.sweep.final_window, held.sweep.metrics) != (sweep.final_window, sweep.metrics):
        # The folder's sweep.json keeps one window and one list of kept metrics for all its results.
        raise ConfigError(
            f"--out {str(out)!r} holds results of {sweep.experiment!r} with another final-return window or "
            "other kept metrics (another part of it: range-considered's bandits and its --tasks part each "
            "need a folder of their own); allowed: a new folder, or one of the same part"
        )
    wanted = {c.name: c for c in sweep.configurations}
    for c in held.sweep.configurations:
        if c.name in wanted and wanted[c.name].to_dict() != c.to_dict():
            raise ConfigError(
                f"--out {str(out)!r} holds {c.name!r} run with another set-up (other --seeds, --set or "
                "--quick); allowed: the same options as before, or a new folder"
            )
    return held


def _finished(c: Configuration, timing: Mapping[str, Any]) -> bool:
    """Whether `c`'s run is over: every iteration done, or stopped by the divergence guard (a rerun
    would diverge again); a run stopped by a signal is not."""
    return timing.get("iterations_done") == c.config.iterations or timing.get("stop_reason") == "diverged"


def _complete(held: SweepResult, c: Configuration) -> bool:
    """Whether the folder holds `c`'s finished results (not a run cut short)."""
    return c.name in held.metrics and _finished(c, held.timing.get(c.name, {}))


def _union(held: Sweep, sweep: Sweep) -> Sweep:
    """The folder's configurations followed by this sweep's new ones."""
    names = {c.name for c in held.configurations}
    return dataclasses.replace(
        sweep, configurations=held.configurations + tuple(c for c in sweep.configurations if c.name not in names)
    )


def _ordered(held: SweepResult, sweep: Sweep) -> SweepResult:
    """`held` with its set-up extended by this sweep's configurations that have results."""
    union = _union(held.sweep, sweep)
    kept = tuple(c for c in union.configurations if c.name in held.metrics)
    return dataclasses.replace(held, sweep=dataclasses.replace(union, configurations=kept))


def _run_program(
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
    function's): with compile_only, its programs compiled, nothing run (experiments.precompile), None;
    clean_lowering: lowered as a compile process lowers them (ppo_jax.run.lowering), so that the run
    finds what those processes compiled; executables: the folder its compile process wrote its
    compiled programs to (written there with compile_only)."""
    from envs.registry import make
    from ppo_jax.run import checkpoint as ckpt
    from ppo_jax.run.options import CheckpointPlan, chunk_length
    from ppo_jax.run.packed import run_packed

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
            from ppo_jax.core.config import ConfigError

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
        setup=_setup_for(program, env),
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


# ---- files --------------------------------------------------------------------------------------


def save_sweep(result: SweepResult, out: Path, only: set[str] | None = None) -> None:
    """sweep.json and metrics/NAME.npz (each written atomically); with `only`, the metrics of those
    configurations alone (the others' files are already in `out`)."""
    from ppo_jax.io.atomic import atomic_write, write_json
    from ppo_jax.io.results import with_bin_edges

    out = Path(out)
    for name, metrics in result.metrics.items():
        if only is not None and name not in only:
            continue
        arrays = with_bin_edges(metrics)
        atomic_write(out / "metrics" / f"{name}.npz", lambda f, a=arrays: np.savez_compressed(f, **a), binary=True)
    write_json(
        out / "sweep.json",
        {
            "version": SWEEP_VERSION,
            "experiment": result.sweep.experiment,
            "command": result.command,
            "final_window": result.sweep.final_window,
            **({"metrics": list(result.sweep.metrics)} if result.sweep.metrics is not None else {}),
            "wall_seconds": result.wall_seconds,
            "calls": result.calls,
            "device": result.device,
            "configurations": [
                dict(c.to_dict(), timing=result.timing.get(c.name, {})) for c in result.sweep.configurations
            ],
        },
    )


def load_sweep(out: Path) -> SweepResult:
    """The SweepResult saved in `out` by `save_sweep`; a ConfigError if `out` holds none. Its metrics
    are those the sweep computed: the advantage histogram's edges stay in the files."""
    from ppo_jax.core.config import ConfigError
    from ppo_jax.io.results import without_bin_edges

    out = Path(out)
    try:
        data = json.loads((out / "sweep.json").read_text())
        if data.get("version") != SWEEP_VERSION:
            raise ConfigError(
                f"{str(out)!r}: sweep.json has version {data.get('version')!r}; allowed: version {SWEEP_VERSION}"
            )
        configurations = tuple(Configuration.from_dict(c) for c in data["configurations"])
        metrics = {}
        for c in configurations:
            with np.load(out / "metrics" / f"{c.name}.npz") as f:
                metrics[c.name] = without_bin_edges({k: f[k] for k in f.files}, f"metrics/{c.name}.npz")
    except (OSError, ValueError, KeyError, TypeError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(
            f"{str(out)!r} holds no readable experiment results ({type(err).__name__}: {err}); "
            "allowed: a folder written by ppo-jax experiment"
        ) from None
    kept = data.get("metrics")
    metrics_kept = None if kept is None else tuple(kept)
    sweep = Sweep(data["experiment"], configurations, data.get("final_window", 1), metrics_kept)
    timing = {c["name"]: c.get("timing", {}) for c in data["configurations"]}
    return SweepResult(
        sweep,
        metrics,
        timing,
        data.get("command", ""),
        data.get("wall_seconds", 0.0),
        data.get("device", ""),
        calls=data.get("calls", 0),
    )


# ---- per-seed values and their summaries -------------------------------------------------------


def final_values(metrics: Mapping[str, np.ndarray], window: int) -> dict[str, np.ndarray]:
    """Per-seed values [S] at the end of a run: the final return (ppo_jax.io.results.final_return
    over the last `window` iterations); for discrete bandits p(optimal arm) and whether the run
    converged (p >= 0.95) or got stuck (mass >= 0.95 on the ~0.5 arms); the final eval return
    (ppo_jax.io.results.final_eval_return) where the run was evaluated."""
    from ppo_jax.io.results import CONVERGED_THRESHOLD, final_eval_return, final_return

    out: dict[str, np.ndarray] = {}
    if "episode_return" in metrics:
        out["final_return"] = final_return(metrics, window)
    if "p_optimal" in metrics:
        p = np.asarray(metrics["p_optimal"], np.float64)[:, -1]
        out["p_optimal"] = p
        out["converged"] = p >= CONVERGED_THRESHOLD
        if "p_half" in metrics:
            out["stuck"] = np.asarray(metrics["p_half"], np.float64)[:, -1] >= CONVERGED_THRESHOLD
    evaluated = final_eval_return(metrics)
    if evaluated is not None:
        out["final_eval_return"] = evaluated[0]
    return out


def summarize(values: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Mean and 95% percentile-bootstrap CI of each per-seed value; rate and Wilson CI of each flag."""
    from ppo_jax.io.stats import bootstrap_ci, wilson_ci

    out: dict[str, Any] = {}
    for name, v in values.items():
        v = np.asarray(v)
        if v.dtype == bool:
            rate, low, high = wilson_ci(int(v.sum()), len(v))
            out[f"{name}_rate"] = rate
            out[f"{name}_rate_ci95"] = [low, high]
        else:
            finite = v[np.isfinite(v)]
            mean, low, high = bootstrap_ci(finite) if finite.size else (float("nan"),) * 3
            out[name] = mean
            out[f"{name}_ci95"] = [low, high]
    return out

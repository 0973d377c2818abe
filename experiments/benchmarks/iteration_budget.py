"""Where one iteration of the MuJoCo appendix's packed program goes: rollout, advantages, updates, the rest.

    python -m experiments.benchmarks.iteration_budget --out DIR
        [--tasks hopper,halfcheetah,inverted-double-pendulum] [--repeats 5] [--quick]
        [--variants default,while-graphs]

For each task it builds the appendix's one program for that task (experiments.mujoco_appendix:
its nine configurations, 10 seeds each, at the paper preset, packed as ppo_jax.run.packed does)
and times, each as its own jitted program vmapped over all the runs (compiled ahead of time, one
warm-up call, then the median of --repeats calls, blocked until ready), every call from the same
initial state:

- `iteration`: `Trainer.run(state, 1)`, what the experiment runs;
- `rollout`: `Trainer.rollout` (physics and policy), with the iteration's own unroll key;
- `physics`: the envs alone (`Trainer.env`, the auto-reset included) stepping as many steps
  with zero actions under `lax.scan`; `policy` is rollout - physics. MJX's solver loops until it
  converges, so steps under zero actions need not cost what the policy's actions do: physics and
  policy are an estimate of the rollout's split;
- `advantages`: `Trainer.advantages.batch` on the rollout's transitions (after the statistics
  update and, under obs_stats_update="before-sgd", the renormalisation, as the iteration does);
- `update`: `Trainer._update` on that batch (epochs x minibatches of one loss, one gradient step
  each), with what `Trainer._iteration` does before calling it;
- `policy-update`, `value-update`: the same loop (`Trainer._update` itself) with the loss cut to
  the policy's part (surrogate and entropy) or the value's, the other part's parameters frozen
  (`OnePart`). The trainer makes no such split: its policy and value losses are one loss and one
  gradient step per minibatch (`Trainer._loss`), so these two are ESTIMATES of what each part
  costs, and they need not add up to `update` (each pays the shuffle and the loop);
- `other` = iteration - (rollout + advantages + update): the running statistics, the KLs between
  the old and new policy, the metrics, and what XLA overlaps or fuses across the pieces.

Variants (the "cut"): each named XLA flag set (VARIANTS) times the whole `iteration` again in a
subprocess of this module with XLA_FLAGS set (XLA reads them once per process) and the
compilation cache off, from the same initial state (saved to DIR and loaded there). Each variant's
row holds a digest (sha256 of every leaf of the metrics and of the new parameters after that one
iteration); equal to the default's, it computes the same. A GPU flag set is skipped on a CPU
backend; a subprocess that fails is a row holding its error's last line.

DIR/budget.json is rewritten (atomically) after every measured row, and a rerun with the same DIR
measures only the rows it lacks: a cut-off call resumes. `--quick` is the appendix's quick plan
(tiny batches, 8-step episodes; by default the inverted pendulum) for the CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from experiments import mujoco_appendix
from experiments.mjx_sweep import QUICK_TASK, mjx_tasks
from ppo_jax.core.config import ConfigError, comma_list
from ppo_jax.core.packing import Packing
from ppo_jax.core.train import Trainer, make_trainer
from ppo_jax.io.atomic import write_json
from ppo_jax.run.bench import versions, zero_action
from ppo_jax.run.packed import check_packable, packed_hparams
from ppo_jax.run.runtime import configure_runtime
from ppo_jax.run.starts import seed_keys
from ppo_jax.study.experiment import Options

PROG = "python -m experiments.benchmarks.iteration_budget"
DEFAULT_TASKS = ("hopper", "halfcheetah", "inverted-double-pendulum")
# XLA flag sets the whole iteration is timed under; "default" is this process's own flags.
VARIANTS = {"default": "", "while-graphs": "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"}
MEASURED = ("iteration", "rollout", "physics", "advantages", "update", "policy-update", "value-update")
ESTIMATES = ("policy-update", "value-update")
# Rows computed from measured ones: piece -> (minuend, subtrahends).
DERIVED = {"policy": ("rollout", ("physics",)), "other": ("iteration", ("rollout", "advantages", "update"))}
ORDER = ("iteration", "rollout", "physics", "policy", "advantages", "update", *ESTIMATES, "other")
RESULTS = "budget.json"


# ---- the program ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class OnePart(Trainer):
    """The trainer with its loss cut to one part (`part`: "policy" or "value") and the other part's
    parameters frozen, so that `_update` runs the trainer's own loop for that part alone."""

    part: str = "policy"

    def _loss(self, params: Any, mb: dict[str, Any], hp: Any):
        _, aux = Trainer._loss(self, params, mb, hp)
        if self.part == "policy":
            loss = aux["policy_loss"] - hp.entropy_coef * aux["entropy"]
        else:
            loss = hp.value_coef * aux["value_loss"]
        # No aux: the loop's metrics would keep the other part's forward pass alive.
        return loss, {}

    def optimizer(self, hp: Any) -> optax.GradientTransformation:
        frozen = "value" if self.part == "policy" else "policy"
        # set_to_zero: no Adam moments kept or applied for the frozen part, whose gradient is zero.
        parts = {self.part: self.part_optimizer(hp, self.part), frozen: optax.set_to_zero()}
        return self.clipped(optax.multi_transform(parts, {"policy": "policy", "value": "value"}))


@dataclasses.dataclass(frozen=True)
class Program:
    task: str
    trainer: Trainer
    keys: jax.Array  # one per run
    hparams: Any  # one row per run

    @property
    def runs(self) -> int:
        return int(self.keys.shape[0])

    def init(self) -> Any:
        return jax.block_until_ready(jax.jit(jax.vmap(self.trainer.init))(self.keys, self.hparams))

    def state_shape(self) -> Any:
        return jax.eval_shape(jax.vmap(self.trainer.init), self.keys, self.hparams)


def build(task: str, quick: bool) -> Program:
    """The appendix's one program for `task`, as ppo_jax.run.packed.run_packed builds it."""
    configurations = mujoco_appendix.plan(Options(tasks=(task,), quick=quick)).configurations
    configs = [c.config for c in configurations]
    seeds = [c.seeds for c in configurations]
    check_packable(configs)
    trainer = make_trainer(configs[0], configurations[0].make_env(), Packing.of(configs))
    return Program(task, trainer, seed_keys([s for run in seeds for s in run]), packed_hparams(configs, seeds))


def _keys(state: Any) -> tuple[jax.Array, jax.Array]:
    """The iteration's unroll and update keys (Trainer._iteration's split)."""
    _, unroll_key, update_key = jax.random.split(state.key, 3)
    return unroll_key, update_key


def pieces(trainer: Trainer) -> dict[str, Callable]:
    """Each piece of one run's iteration as a function, and the untimed glue between them."""
    config, nets, env = trainer.config, trainer.networks, trainer.env
    action = zero_action(env)

    def iteration(state):
        return trainer.run(state, 1)

    def rollout(state):
        return trainer.rollout(state, _keys(state)[0])

    def physics(state):
        actions = jnp.broadcast_to(action, (config.envs_per_seed,) + action.shape)

        def step(env_state, _):
            return jax.vmap(env.step)(env_state, actions), None

        return jax.lax.scan(step, jax.vmap(env.refresh_start)(state.env_state), None, length=config.steps_per_env)[0]

    def prepared(state, rolled):
        return trainer.merged_stats(state.obs_stats, rolled[2])[1]

    def advantages(state, tr):
        return trainer.advantages.batch(state.params.get("value"), tr)

    def update_with(part_trainer: Trainer) -> Callable:
        def update(state, opt_state, batched):
            batch, shared_old = part_trainer.shared_old(batched[0])
            return part_trainer._update(state.params, opt_state, batch, state.hparams, _keys(state)[1], shared_old)

        return update

    out = {
        "iteration": iteration,
        "rollout": rollout,
        "physics": physics,
        "prepared": prepared,
        "advantages": advantages,
        "update": update_with(trainer),
    }
    if nets.value is not None:
        for part in ("policy", "value"):
            one = OnePart(**{f.name: getattr(trainer, f.name) for f in dataclasses.fields(Trainer)}, part=part)
            out[f"{part}-update"] = update_with(one)
            out[f"{part}-opt-state"] = lambda state, one=one: one.optimizer(state.hparams).init(state.params)
    return out


# ---- timing -------------------------------------------------------------------------------------


def timed(fn: Callable, args: Sequence[Any], repeats: int) -> tuple[dict[str, Any], Any]:
    """(median_s, timings_s, compile_s) of `fn(*args)` vmapped over runs, and its first output."""
    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(fn)).lower(*args).compile()
    compile_s = time.perf_counter() - start
    out = jax.block_until_ready(compiled(*args))  # the warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return {"median_s": statistics.median(times), "timings_s": times, "compile_s": compile_s}, out


def digest(tree: Any) -> str:
    """sha256 over the dtype, shape and bytes of every leaf of `tree`."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(jax.device_get(tree)):
        a = np.ascontiguousarray(leaf)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def iteration_digest(out: Any) -> str:
    state, metrics = out
    return digest((metrics, state.params))


def save_state(path: Path, state: Any) -> None:
    leaves = jax.tree_util.tree_leaves(state)
    arrays = [np.asarray(jax.random.key_data(x) if _is_key(x) else x) for x in leaves]
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, *arrays)
    os.replace(tmp, path)


def load_state(path: Path, shape: Any) -> Any:
    leaves, treedef = jax.tree_util.tree_flatten(shape)
    with np.load(path) as data:
        arrays = [data[f"arr_{i}"] for i in range(len(leaves))]
    values = [
        jax.random.wrap_key_data(a) if _is_key(t) else jnp.asarray(a) for t, a in zip(leaves, arrays, strict=True)
    ]
    return jax.tree_util.tree_unflatten(treedef, values)


def _is_key(x: Any) -> bool:
    return jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


# ---- the results file -----------------------------------------------------------------------------


class Results:
    """DIR/budget.json: the call's set-up and one row per (task, variant, piece), rewritten per row."""

    def __init__(self, out: Path, quick: bool, argv: Sequence[str]):
        self.path = out / RESULTS
        self.data: dict[str, Any] = {"quick": quick, "rows": []}
        if self.path.exists():
            self.data = json.loads(self.path.read_text())
            if self.data.get("quick") != quick:
                held = "--quick" if self.data.get("quick") else "full"
                raise ConfigError(f"--out {str(out)!r} holds {held} rows; allowed: the same --quick, or another --out")
        self.data.update(device=device_kind(), versions=versions())
        self.data.setdefault("commands", []).append(f"{PROG} {shlex.join(argv)}".strip())

    def row(self, task: str, variant: str, piece: str) -> dict[str, Any] | None:
        return next((r for r in self.data["rows"] if _key(r) == (task, variant, piece)), None)

    def add(self, row: dict[str, Any]) -> None:
        """`row`, in place of the one of its (task, variant, piece) if there is one."""
        rows, key = self.data["rows"], _key(row)
        at = next((i for i, r in enumerate(rows) if _key(r) == key), len(rows))
        rows[at : at + 1] = [row]
        self.save()

    def save(self) -> None:
        write_json(self.path, self.data)


def _key(row: dict[str, Any]) -> tuple[str, str, str]:
    return row["task"], row["variant"], row["piece"]


def device_kind() -> str:
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)}"


def _row(task: str, variant: str, piece: str, runs: int, **fields: Any) -> dict[str, Any]:
    return {"task": task, "variant": variant, "piece": piece, "runs": runs, "device": device_kind(), **fields}


# ---- one task ---------------------------------------------------------------------------------------


def measure_task(task: str, results: Results, out: Path, repeats: int, quick: bool, variants: Sequence[str]) -> None:
    """Every row of `task` that `results` lacks, each written as it is measured."""
    on_gpu = jax.default_backend() == "gpu"
    wanted = [v for v in variants if v != "default"]
    for v in list(wanted):
        if gpu_only(VARIANTS[v]) and not on_gpu:
            print(f"{task}: variant {v} skipped: its XLA flags ({VARIANTS[v]}) are for a GPU, this is {device_kind()}")
            wanted.remove(v)
    missing = [p for p in MEASURED if results.row(task, "default", p) is None]
    missing_variants = [v for v in wanted if results.row(task, v, "iteration") is None]
    if not missing and not missing_variants:
        print(f"{task}: every row already in {results.path}")
        derive(task, results)
        return
    program = build(task, quick)
    trainer, runs = program.trainer, program.runs
    fns = pieces(trainer)
    missing = [p for p in missing if p in fns]  # no value net: no value-update to time
    state = program.init()

    def record(piece: str, fn: Callable, args: Sequence[Any], **extra: Any) -> Any:
        timing, result = timed(fn, args, repeats)
        results.add(_row(task, "default", piece, runs, **timing, **extra))
        print(_line(results.row(task, "default", piece), results), flush=True)
        return result

    @functools.cache
    def output(piece: str) -> Any:
        """A piece's output (timed if its row is missing), for the pieces after it."""
        args = inputs(piece)
        if piece in missing:
            return record(piece, fns[piece], args)
        return jax.block_until_ready(jax.jit(jax.vmap(fns[piece]))(*args))

    def inputs(piece: str) -> tuple[Any, ...]:
        if piece in ("iteration", "rollout", "physics"):
            return (state,)
        if piece == "advantages":
            return (state, jax.jit(jax.vmap(fns["prepared"]))(state, output("rollout")))
        opt_state = (
            state.opt_state
            if piece == "update"
            else jax.jit(jax.vmap(fns[piece[: -len("update")] + "opt-state"]))(state)
        )
        return (state, opt_state, output("advantages"))

    if "iteration" in missing:
        timing, result = timed(fns["iteration"], (state,), repeats)
        results.add(_row(task, "default", "iteration", runs, **timing, digest=iteration_digest(result), xla_flags=""))
        print(_line(results.row(task, "default", "iteration"), results), flush=True)
        del result
    for piece in missing:
        if piece != "iteration":
            output(piece)
    output.cache_clear()
    derive(task, results)

    if missing_variants:
        with tempfile.TemporaryDirectory(dir=out, prefix=f".{task}-state-") as tmp:
            saved = Path(tmp) / "state.npz"
            save_state(saved, state)
            for v in missing_variants:
                results.add(run_variant(task, v, saved, repeats, quick, runs, results))
                print(_line(results.row(task, v, "iteration"), results), flush=True)


def derive(task: str, results: Results) -> None:
    """The rows computed from measured ones, where those are all there."""
    for piece, (whole, parts) in DERIVED.items():
        rows = [results.row(task, "default", p) for p in (whole, *parts)]
        if any(r is None or r.get("median_s") is None for r in rows):
            continue
        value = rows[0]["median_s"] - sum(r["median_s"] for r in rows[1:])
        results.add(
            _row(
                task,
                "default",
                piece,
                rows[0]["runs"],
                median_s=value,
                timings_s=[],
                compile_s=None,
                derived=f"{whole} - ({' + '.join(parts)})",
            )
            | {"device": rows[0]["device"]}
        )


def gpu_only(flags: str) -> bool:
    return any(flag.startswith("--xla_gpu") for flag in flags.split())


def run_variant(
    task: str, variant: str, saved: Path, repeats: int, quick: bool, runs: int, results: Results
) -> dict[str, Any]:
    """The variant's `iteration` row, measured in a subprocess with its XLA flags; a failed one's
    row holds the last line it wrote to stderr."""
    flags = VARIANTS[variant]
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip(), PPO_JAX_CACHE="0")
    row_file = saved.with_name(f"{variant}.json")
    command = [
        sys.executable,
        "-m",
        "experiments.benchmarks.iteration_budget",
        "--tasks",
        task,
        "--repeats",
        str(repeats),
    ]
    command += ["--quick"] * quick + [
        "--child-state",
        str(saved),
        "--child-row",
        str(row_file),
        "--child-variant",
        variant,
    ]
    # stdout passes through (progress); stderr is kept for the error line.
    done = subprocess.run(command, env=env, stderr=subprocess.PIPE, text=True, check=False)
    if done.returncode == 0 and row_file.exists():
        row = json.loads(row_file.read_text())
    else:
        sys.stderr.write(done.stderr[-4000:])
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        row = _row(task, variant, "iteration", runs, median_s=None, timings_s=[], compile_s=None)
        row["error"] = f"exit {done.returncode}: " + (lines[-1].strip() if lines else "no output")
    row["xla_flags"] = flags
    default = results.row(task, "default", "iteration")
    row["same_as_default"] = bool(default and row.get("digest") and row["digest"] == default.get("digest"))
    return row


def child(task: str, variant: str, saved: Path, row_file: Path, repeats: int, quick: bool) -> None:
    """In the variant's process: the iteration from the saved initial state, its row to `row_file`."""
    program = build(task, quick)
    state = load_state(saved, program.state_shape())
    timing, result = timed(pieces(program.trainer)["iteration"], (state,), repeats)
    row = _row(task, variant, "iteration", program.runs, **timing, digest=iteration_digest(result))
    row["xla_flags_in_process"] = os.environ.get("XLA_FLAGS", "")
    write_json(row_file, row)


# ---- the table -------------------------------------------------------------------------------------


def _line(row: dict[str, Any] | None, results: Results) -> str:
    if row is None:
        return ""
    whole = results.row(row["task"], "default", "iteration")
    median = row.get("median_s")
    share = median / whole["median_s"] if whole and median is not None and whole.get("median_s") else None
    notes = []
    if row["piece"] in ESTIMATES:
        notes.append("estimate: the trainer makes one step for both")
    if row.get("derived"):
        notes.append(row["derived"])
    if row["variant"] != "default":
        notes.append(
            "error: " + row["error"]
            if row.get("error")
            else "same as default"
            if row.get("same_as_default")
            else "DIFFERS from default"
        )
    label = row["piece"] if row["variant"] == "default" else f"{row['piece']} [{row['variant']}]"
    ms = "-" if median is None else f"{median * 1e3:.2f}"
    pct = "-" if share is None else f"{share:.1%}"
    return f"| {row['task']} | {row['runs']} | {label} | {ms} | {pct} | {'; '.join(notes)} |"


def table(results: Results, tasks: Sequence[str]) -> str:
    lines = ["| task | runs | piece | median ms | share of iteration | note |", "|---|---|---|---|---|---|"]
    for task in tasks:
        rows = [r for r in results.data["rows"] if r["task"] == task]
        rank = {p: i for i, p in enumerate(ORDER)}
        rows.sort(key=lambda r: (r["variant"] != "default", r["variant"], rank.get(r["piece"], len(rank))))
        lines += [_line(r, results) for r in rows]
    return "\n".join(lines)


# ---- the command ----------------------------------------------------------------------------------


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="results folder (budget.json; a rerun measures only what it lacks)")
    parser.add_argument(
        "--tasks", default=None, help=f"MJX tasks (default {','.join(DEFAULT_TASKS)}; --quick: {QUICK_TASK})"
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per piece, after one warm-up")
    parser.add_argument("--quick", action="store_true", help="the appendix's quick plan, for a CPU")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"XLA flag sets, of {', '.join(VARIANTS)}")
    # A variant's own process (run_variant).
    for name in ("--child-state", "--child-row", "--child-variant"):
        parser.add_argument(name, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def validate(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """(tasks, variants), or a ConfigError naming the bad value and what is allowed."""
    allowed_tasks = mjx_tasks()
    text = args.tasks if args.tasks is not None else (QUICK_TASK if args.quick else ",".join(DEFAULT_TASKS))
    tasks = comma_list(text, f"--tasks {text!r}", f"a comma list of MJX tasks: {', '.join(allowed_tasks)}")
    for task in tasks:
        if task not in allowed_tasks:
            raise ConfigError(f"--tasks {task!r} is not an MJX task; allowed: {', '.join(allowed_tasks)}")
    variants = comma_list(args.variants, f"--variants {args.variants!r}", f"a comma list of {', '.join(VARIANTS)}")
    for v in variants:
        if v not in VARIANTS:
            raise ConfigError(f"--variants {v!r} is not a variant; allowed: {', '.join(VARIANTS)}")
    if args.repeats < 1:
        raise ConfigError(f"--repeats {args.repeats} is invalid; allowed: an integer >= 1")
    if args.child_variant is None and not args.out:
        raise ConfigError("--out is missing; allowed: a results folder")
    if args.child_variant is not None and len(tasks) != 1:
        raise ConfigError(f"--tasks {text!r} names {len(tasks)} tasks; allowed: one, in a variant's process")
    return tasks, variants


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse(argv)
    try:
        tasks, variants = validate(args)
        configure_runtime()
        print(f"{device_kind()}, " + ", ".join(f"{k} {v}" for k, v in versions().items()), flush=True)
        if args.child_variant is not None:
            child(tasks[0], args.child_variant, Path(args.child_state), Path(args.child_row), args.repeats, args.quick)
            return 0
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        results = Results(out, args.quick, argv)
        results.save()
        for task in tasks:
            measure_task(task, results, out, args.repeats, args.quick, variants)
    except ConfigError as err:
        print(f"iteration_budget: error: {err}", file=sys.stderr)
        return 2
    print(table(results, tasks), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

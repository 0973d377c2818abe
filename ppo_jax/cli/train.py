"""`ppo-jax train`: many seeds of one or more configurations, each compiled once with its seeds vmapped.

    ppo-jax train ENV --objective O[,O...] --policy P[,P...] --seeds N
                  [--iterations K | --total-steps T] [--set KEY=VALUE ...] [--out DIR]
                  [--checkpoint-every K [--keep-checkpoints N]]
    ppo-jax train --resume DIR

Writes the run folder of ppo_jax.io.run_folder. Long runs: `--checkpoint-every K` saves every
seed's whole state and the metrics so far every K iterations into DIR/checkpoints/ (the chunk
length divides K); SIGINT or SIGTERM finishes the chunk in flight, saves a checkpoint and the
results so far (summary.json "completed": false) and exits 128+signal; `--resume DIR` continues
from the newest complete checkpoint, bit for bit as the uninterrupted run would have gone. A
NaN/Inf in a seed's losses, returns or parameters stops the run at the end of that chunk (exit 3),
names the seeds, keeps the last good checkpoint and marks them in summary.json ("diverged_seeds").

Several objectives or policies (comma-separated, or `all`) are compared in one table and one
figure. Configurations that may share a program (ppo_jax.core.packing: e.g. objectives of one
policy family) run packed, every seed of each side by side in one compiled program; the others run
one program after another. The plan is printed first, and comparison.json records
`programs_compiled`. With --checkpoint-every, each configuration is a program of its own (each run
folder holds its own checkpoints). Every input error is found by `plan_train` / `plan_resume`
before anything is compiled.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import itertools
import signal
import sys
from pathlib import Path
from typing import Any

from ppo_jax.cli.common import EXIT_DIVERGED, aligned, print_table, split_sets, stop_on_signals
from ppo_jax.core.config import (
    CONTINUOUS_POLICIES,
    DISCRETE_POLICIES,
    FIELD_HELP,
    OBJECTIVES,
    POLICIES,
    SWEEPABLE,
    ConfigError,
    PPOConfig,
    apply_overrides,
    check_seeds,
    comma_list,
    describe_fields,
    field_hints,
    parse_value,
    unread_floats,
)
from ppo_jax.io import run_folder

MAX_ITERATIONS = 2**31 - 1  # the iteration counter in TrainState is int32
ALL_OBJECTIVES = ("clip", "kl-forward", "kl-reverse")  # what `--objective all` means (the paper's three)


# ---- parsing and validation (no JAX) -----------------------------------------------------------


def _choices(
    text: str | None, default: str, allowed: tuple[str, ...], flag: str, all_means: tuple[str, ...]
) -> list[str]:
    """`--objective` or `--policy`: one name, a comma list of distinct names, or `all`."""
    if text is None:
        return [default]
    what = f"{', '.join(allowed)} (a comma list of distinct ones, or all)"
    names = comma_list(text, f"{flag} {text!r}", what)
    if names == ["all"]:
        return list(all_means)
    if "all" in names:
        raise ConfigError(f"{flag} {text!r} lists all beside other names; allowed: {what}")
    for name in names:
        if name not in allowed:
            raise ConfigError(f"{flag} {name!r} is not known; allowed: {what}")
    return names


@dataclasses.dataclass(frozen=True)
class TrainPlan:
    env_name: str
    env: Any
    configs: tuple[PPOConfig, ...]
    seeds: tuple[int, ...]
    out: Path
    checkpoint_every: int | None = None
    keep_checkpoints: int = 3
    resume: bool = False  # continue the run recorded in `out` from its newest checkpoint
    devices: int | None = None  # local devices the seeds are laid over (None: all; ppo_jax.run.sharding)
    tensorboard: bool = False  # also write RUN/tensorboard/ (ppo_jax.io.tensorboard)
    swept: tuple[str, ...] = ()  # sweepable keys given several values (`--set lr=0.1,0.03`)
    replaces: bool = False  # `out` holds an older run, which this one replaces whole (--overwrite)
    recorded: dict[str, Any] | None = None  # a resumed run's config.json, as its checkpoints hold it

    def settings(self, config: PPOConfig) -> str:
        """`config`'s values of the swept keys, e.g. "lr=0.1" ("" when nothing is swept)."""
        return " ".join(f"{k}={getattr(config, k):g}" for k in self.swept)

    def label(self, config: PPOConfig) -> str:
        """How figures and messages name `config`."""
        return " ".join(filter(None, (f"{config.objective}/{config.policy}", self.settings(config))))

    def programs(self, packable: bool = True) -> list[list[int]]:
        """Indices of `configs` by compiled program: packed where ppo_jax.core.packing allows and
        `packable` (not with checkpoints, which each run folder keeps for itself)."""
        from ppo_jax.core import packing

        if packable and self.checkpoint_every is None and not self.resume:
            return packing.group(self.configs)
        return [[i] for i in range(len(self.configs))]

    def run_dir(self, config: PPOConfig) -> Path:
        """Where `config`'s run folder goes: `out` itself, or one folder per configuration in it."""
        return self.out / run_folder.sub_run_name(config, self.swept) if len(self.configs) > 1 else self.out

    def run_config(self, config: PPOConfig) -> dict[str, Any]:
        """`config`'s config.json (ppo_jax.io.run_folder.make_config; a resumed run's own)."""
        if self.recorded is not None:
            return self.recorded
        return run_folder.make_config(
            self.env_name, self.env, config, self.seeds, self.checkpoint_every, self.keep_checkpoints
        )


def plan_train(args: argparse.Namespace) -> TrainPlan:
    """Everything `train` will run, validated; raises ConfigError naming the first bad value."""
    from envs.registry import get_spec, make_from_text
    from ppo_jax.core.distributions import make_family

    if args.env is None:
        raise ConfigError(
            "the environment is missing; allowed: ppo-jax train ENV ... (see `ppo-jax envs`), "
            "or ppo-jax train --resume DIR"
        )
    seeds = 10 if args.seeds is None else args.seeds
    seed0 = 0 if args.seed0 is None else args.seed0
    spec = get_spec(args.env)
    config_sets, env_sets = split_sets(args.set or [])
    env = make_from_text(args.env, env_sets)
    for flag_key in ("objective", "policy"):
        if flag_key in config_sets and getattr(args, flag_key) is not None:
            raise ConfigError(f"{flag_key} given both as --{flag_key} and --set {flag_key}=...; allowed: one of them")
    config_sets, sweeps = _several_values(config_sets)
    base = apply_overrides(spec.default_config(args.preset), config_sets)
    if args.iterations is not None and args.total_steps is not None:
        raise ConfigError("--iterations and --total-steps were both given; allowed: one of them")
    if args.iterations is not None:
        if args.iterations < 1:
            raise ConfigError(f"--iterations {args.iterations} is invalid; allowed: an integer >= 1")
        base = base.replace(iterations=args.iterations)
    if args.total_steps is not None:
        if args.total_steps < base.batch_size:
            raise ConfigError(
                f"--total-steps {args.total_steps} is less than one iteration; "
                f"allowed: an integer >= batch_size ({base.batch_size})"
            )
        base = base.replace(iterations=-(-args.total_steps // base.batch_size))
    if base.iterations > MAX_ITERATIONS:
        raise ConfigError(f"iterations={base.iterations} is invalid; allowed: an integer in [1, 2^31 - 1]")
    check_seeds(seeds)
    if seed0 < 0 or seed0 + seeds > 2**32:
        raise ConfigError(f"--seed0 {seed0} is invalid; allowed: an integer in [0, 2^32 - seeds]")
    every = getattr(args, "checkpoint_every", None)
    keep = getattr(args, "keep_checkpoints", None)
    if every is not None and not 1 <= every <= base.iterations:
        raise ConfigError(
            f"--checkpoint-every {every} is invalid; allowed: an integer in [1, iterations={base.iterations}]"
        )
    if keep is not None and keep < 1:
        raise ConfigError(f"--keep-checkpoints {keep} is invalid; allowed: an integer >= 1")
    devices = getattr(args, "devices", None)
    if devices is not None and devices < 1:  # the upper bound needs JAX: checked before compiling
        raise ConfigError(f"--devices {devices} is invalid; allowed: an integer >= 1 (at most the local devices)")

    objectives = _choices(args.objective, base.objective, OBJECTIVES, "--objective", ALL_OBJECTIVES)
    policies = _choices(args.policy, base.policy, POLICIES, "--policy", _policies_for(env))
    for objective in objectives:  # runs that would differ in nothing: refused before they are written
        for key, reason in unread_floats(base.replace(objective=objective)).items():
            if key in sweeps:
                raise ConfigError(
                    f"--set {key}={','.join(f'{v:g}' for v in sweeps[key])} sweeps a value the {objective} runs do not "
                    f"read ({reason}); allowed: one value, or runs that read it"
                )
    configs = []
    for policy in policies:
        for objective in objectives:
            for values in itertools.product(*sweeps.values()):
                config = base.replace(objective=objective, policy=policy, **dict(zip(sweeps, values, strict=True)))
                make_family(config.validate(), env.action_space)
                configs.append(config)
    out = Path(args.out) if args.out else Path("runs") / f"{args.env}-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    plan = TrainPlan(
        args.env,
        env,
        tuple(configs),
        tuple(range(seed0, seed0 + seeds)),
        out,
        checkpoint_every=every,
        keep_checkpoints=3 if keep is None else keep,
        devices=devices,
        swept=tuple(sweeps),
    )
    # Never a new run's files mixed with an older one's: a folder holding a run is refused, or
    # with --overwrite replaced whole when the new run ends (cmd_train).
    replaces = run_folder.check_out(out, bool(getattr(args, "overwrite", False)))
    return dataclasses.replace(plan, replaces=replaces)


def plan_resume(args: argparse.Namespace) -> TrainPlan:
    """The run recorded in `--resume DIR`, checked without JAX: its config.json (ppo_jax.io.run_folder)
    and its newest complete checkpoint (manifest and file checksums)."""
    from ppo_jax.run import checkpoint as ckpt

    for flag, name in (
        ("ENV", "env"),
        ("--objective", "objective"),
        ("--policy", "policy"),
        ("--preset", "preset"),
        ("--seeds", "seeds"),
        ("--seed0", "seed0"),
        ("--iterations", "iterations"),
        ("--total-steps", "total_steps"),
        ("--set", "set"),
        ("--out", "out"),
        ("--checkpoint-every", "checkpoint_every"),
        ("--keep-checkpoints", "keep_checkpoints"),
        ("--overwrite", "overwrite"),
    ):
        if getattr(args, name, None) not in (None, False):
            raise ConfigError(
                f"{flag} was given with --resume, which takes every setting from DIR/config.json; "
                "allowed: ppo-jax train --resume DIR [--no-progress]"
            )
    run_dir = Path(args.resume)
    where = f"--resume {str(run_dir)!r}"
    recorded = run_folder.read_config(run_dir, where)
    run = run_folder.parse_config(recorded, where)
    if run_folder.is_completed(run_dir):
        raise ckpt.CheckpointError(
            f"{where}: the run is already complete ({run_folder.SUMMARY}); allowed: a run that stopped early"
        )
    found = ckpt.latest(run_dir / run_folder.CHECKPOINTS)
    if found is None:
        raise ckpt.CheckpointError(
            f"{where} has no complete checkpoint in {run_folder.CHECKPOINTS}/; allowed: "
            "a run started with --checkpoint-every K, or stopped by SIGINT/SIGTERM after "
            "its first chunk"
        )
    folder, manifest = found
    if manifest.get("run_config") != recorded:
        raise ckpt.CheckpointError(
            f"{where}: checkpoint {folder.name} was written by another run (its config "
            f"differs from {run_folder.CONFIG}); allowed: the run folder the checkpoint "
            "belongs to"
        )
    return TrainPlan(
        run.env_name,
        run.env,
        (run.config,),
        run.seeds,
        run_dir,
        checkpoint_every=run.checkpoint_every,
        keep_checkpoints=run.keep_checkpoints,
        resume=True,
        devices=getattr(args, "devices", None),
        recorded=recorded,
    )


def _several_values(config_sets: dict[str, str]) -> tuple[dict[str, str], dict[str, list[float]]]:
    """`--set KEY=V1,V2,...` of a sweepable float split off: (the other --set items, {key: values})."""
    hints = field_hints(PPOConfig)
    single, several = {}, {}
    for key, text in config_sets.items():
        if key in SWEEPABLE and "," in text:
            parts = comma_list(text, f"--set {key}={text}", "distinct numbers, e.g. 0.1,0.03", distinct=False)
            values = [parse_value(key, part, hints[key]) for part in parts]
            if len(set(values)) != len(values):
                raise ConfigError(f"--set {key}={text} repeats a value; allowed: distinct values")
            several[key] = values
        else:
            single[key] = text
    return single, several


def _policies_for(env: Any) -> tuple[str, ...]:
    from ppo_jax.core.spaces import Discrete

    return DISCRETE_POLICIES if isinstance(env.action_space, Discrete) else CONTINUOUS_POLICIES


# ---- the command ---------------------------------------------------------------------------------


def cmd_train(args: argparse.Namespace) -> int:
    plan = plan_resume(args) if getattr(args, "resume", None) is not None else plan_train(args)
    plan = dataclasses.replace(plan, tensorboard=bool(getattr(args, "tensorboard", False)))

    from ppo_jax.run import runtime, sharding

    runtime.configure_runtime()
    distributed = sharding.initialize_distributed()  # JAX_COORDINATOR_ADDRESS etc.; before any computation
    sharding.check_devices(plan.devices, flag="--devices ")
    if distributed and (plan.resume or plan.checkpoint_every is not None or plan.replaces):
        raise ConfigError(
            "--checkpoint-every, --resume and --overwrite are not supported in a multi-process run yet; "
            "allowed: them in a single-process run (any number of local devices)"
        )
    # A run that replaces an older one is written beside it and takes its place when it ends
    # (run_folder.writing_run): until then OUT holds the older run, whole.
    with run_folder.writing_run(plan.out, plan.replaces) as root:
        return _train(dataclasses.replace(plan, out=root), args, distributed, _shown_as(root, plan.out))


def _shown_as(root: Path, out: Path) -> Any:
    """`shown(path)`: where `path`, written under `root`, will be once `root` is renamed to `out`."""

    def shown(path: Path) -> Path:
        try:
            return out / Path(path).relative_to(root) if root != out else Path(path)
        except ValueError:  # not under root
            return Path(path)

    return shown


def _train(plan: TrainPlan, args: argparse.Namespace, distributed: bool, shown: Any) -> int:
    """Runs `plan` into `plan.out`; `shown(path)` is where a path written there will be (what messages name)."""
    from ppo_jax.core import packing
    from ppo_jax.io import atomic, results, run_writer
    from ppo_jax.io.plotting import preload
    from ppo_jax.run import parts, sharding
    from ppo_jax.run.options import CheckpointPlan, RunOptions
    from ppo_jax.run.packed import run_packed

    lead = sharding.process_index() == 0  # the process that writes the run's files
    multi = len(plan.configs) > 1
    programs = plan.programs(packable=not distributed)
    if multi and lead:
        print("\n".join(packing.describe(plan.configs, programs, [plan.label(c) for c in plan.configs])), flush=True)
    rows, curves, summaries = [], [], []
    with stop_on_signals() as received:
        for n, members in enumerate(programs):
            configs = [plan.configs[i] for i in members]
            label = ", ".join(plan.label(c) for c in configs)
            label = label if len(label) <= 40 else f"{len(configs)} configurations"
            for config in configs:
                if not plan.resume and lead:  # first of all, so that a run killed at any moment can be resumed
                    run_folder.write_config(plan.run_dir(config), plan.run_config(config))
            if plan.resume:
                print(f"resuming {plan.out} from its newest checkpoint")
            run_dir = plan.run_dir(configs[0])
            checkpoints = CheckpointPlan(
                run_dir / run_folder.CHECKPOINTS,
                plan.run_config(configs[0]),
                plan.checkpoint_every,
                plan.keep_checkpoints,
                plan.resume,
            )
            progress = progress_bar(label, configs[0], len(plan.seeds) * len(configs), args.no_progress or not lead)
            results_of_program = run_packed(
                configs,
                plan.env,
                [plan.seeds] * len(configs),
                RunOptions(
                    progress=progress,
                    checkpoints=None if distributed or len(configs) > 1 else checkpoints,
                    should_stop=lambda: bool(received),
                    devices=plan.devices,
                    while_compiling=preload if lead else None,
                ),
            )
            exit_code = None
            for config, result in zip(configs, results_of_program, strict=True):
                run_dir = plan.run_dir(config)
                if distributed:  # each process writes its own seeds; process 0 gathers every seed's
                    result = parts.gather_result(run_dir, result)
                    if not lead:
                        if not result.completed:
                            if result.stop_reason == "diverged":
                                return EXIT_DIVERGED
                            return 128 + (received or [signal.SIGINT])[0]
                        continue
                if not result.completed:
                    code = _stopped(run_dir, plan, config, result, received, shown)
                    exit_code = code if exit_code is None else exit_code
                    continue
                summary = run_writer.run_summary(plan.env_name, config, result, plan.seeds)
                summary["program"] = n
                if plan.swept:
                    summary["settings"] = {k: getattr(config, k) for k in plan.swept}
                write_run_files(run_dir, plan, config, result, summary)
                summaries.append(summary)
                curves.append((plan.label(config), result.metrics, config.batch_size))
                rows.append(_summary_row(summary, plan.settings(config)))
            if exit_code is not None:
                return exit_code
            if received and n < len(programs) - 1:
                later = ", ".join(plan.label(plan.configs[i]) for m in programs[n + 1 :] for i in m)
                print(f"ppo-jax: interrupted after program {n + 1} completed; not started: {later}", file=sys.stderr)
                return 128 + received[0]

    if not lead:
        return 0
    figure = run_writer.write_curves(plan.out / run_folder.CURVES, curves, plan.env_name, len(plan.seeds))
    if multi:
        atomic.write_json(plan.out / "comparison.json", {"programs_compiled": len(programs), "runs": summaries})
        atomic.atomic_write(
            plan.out / "comparison.csv",
            lambda f: f.write(results.csv_text([dict(zip(SUMMARY_HEADER, r, strict=True)) for r in rows])),
        )
    print()
    header, rows = _without_empty_columns(SUMMARY_HEADER, rows)
    print_table(header, rows)
    note = _eval_note(plan, summaries, shown)
    if note:
        print(note)
    print(f"\n{_written(plan, shown)}; figure: {shown(figure)}")
    return 0


def _written(plan: TrainPlan, shown: Any) -> str:
    """The `wrote ...` line: the run folder's files, or those of each configuration's folder."""
    files = [
        run_folder.CONFIG,
        run_folder.METRICS_NPZ,
        run_folder.METRICS_CSV,
        run_folder.SUMMARY,
        f"{run_folder.POLICIES}/",
    ] + ([f"{run_folder.TENSORBOARD}/"] if plan.tensorboard else [])
    out = shown(plan.out)
    if len(plan.configs) == 1:
        return f"wrote {out}/ ({', '.join(files)})"
    folders = [run_folder.sub_run_name(c, plan.swept) + "/" for c in plan.configs]
    listed = ", ".join(folders) if len(folders) <= 4 else f"{folders[0]} .. {folders[-1]} ({len(folders)} folders)"
    return f"wrote {out}/: {listed} (each: {', '.join(files)}), comparison.json, comparison.csv"


def _without_empty_columns(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> tuple[tuple[str, ...], list]:
    """The summary table without the columns no configuration fills (an eval return where none
    evaluated, a converged rate for a bandit without an optimal arm)."""
    keep = [i for i in range(len(header)) if any(row[i] for row in rows)]
    return tuple(header[i] for i in keep), [tuple(row[i] for i in keep) for row in rows]


def _eval_note(plan: TrainPlan, summaries: list[dict], shown: Any = Path) -> str:
    """Why the eval return column is missing: no configuration evaluated (eval_envs=0)."""
    if any("final_eval_return_mean_ci95" in s for s in summaries):
        return ""
    return (
        "(no eval return column: eval_envs=0, no policy was evaluated apart from training; "
        f"--set eval_envs=N evaluates along the run, ppo-jax eval {shown(plan.out)} "
        "after it)"
    )


def write_run_files(run_dir: Path, plan: TrainPlan, config: PPOConfig, result: Any, summary: dict) -> None:
    """ppo_jax.io.run_writer.write_run_files for one configuration of `plan`; config.json was
    written when the run started (or is the resumed run's)."""
    from ppo_jax.io import run_writer

    run_writer.write_run_files(
        run_dir, plan.env_name, plan.env, config, result, summary, plan.seeds, tensorboard=plan.tensorboard
    )


def _stopped(
    run_dir: Path, plan: TrainPlan, config: PPOConfig, result: Any, received: list[int], shown: Any = Path
) -> int:
    """Writes the results of a run that stopped early and says, in one line, why and what next
    (naming paths as `shown` gives them: where the run folder will be)."""
    from ppo_jax.io import run_writer

    done = result.iterations_done
    where = f"stopped at iteration {done} of {config.iterations}"
    if done > 0:
        summary = run_writer.run_summary(plan.env_name, config, result, plan.seeds, shown)
        write_run_files(run_dir, plan, config, result, summary)
    checkpoint = shown(result.checkpoint) if result.checkpoint else None
    run_dir = shown(run_dir)
    if result.stop_reason == "diverged":
        sick = ", ".join(f"{seed} (iteration {it})" for seed, it in sorted(result.diverged.items()))
        good = f"last good checkpoint: {checkpoint}" if checkpoint else "no checkpoint was written"
        print(
            f"ppo-jax: diverged: NaN/Inf in the losses, returns or parameters of seed(s) {sick}; {where}; "
            f"results so far in {run_dir} (summary.json: diverged_seeds); {good}",
            file=sys.stderr,
        )
        return EXIT_DIVERGED
    name = signal.Signals(received[0]).name if received else "a stop request"
    if done == 0 or result.checkpoint is None:
        print(
            f"ppo-jax: interrupted by {name} before the first chunk ended; nothing to resume, run it again",
            file=sys.stderr,
        )
    else:
        print(
            f"ppo-jax: interrupted by {name}, {where}; checkpoint and results so far in {run_dir}; "
            f"resume with: ppo-jax train --resume {run_dir}",
            file=sys.stderr,
        )
    return 128 + (received[0] if received else signal.SIGINT)


SUMMARY_HEADER = (
    "objective",
    "policy",
    "seeds",
    "final return (mean [95% CI])",
    "eval return (deterministic)",
    "converged",
    "steps/s",
    "compile s",
)


def _summary_row(summary: dict, settings: str = "") -> tuple[str, ...]:
    """A table row; `settings` (the swept --set values) join the objective's cell."""
    from ppo_jax.io.stats import format_ci

    converged = ""
    if "converged_fraction" in summary:
        rate, low, high = summary["converged_fraction_ci95"]
        converged = f"{rate:.2f} [{low:.2f}, {high:.2f}]"
    evaluated = format_ci(*summary["final_eval_return_mean_ci95"]) if "final_eval_return_mean_ci95" in summary else ""
    return (
        " ".join(filter(None, (summary["objective"], settings))),
        summary["policy"],
        str(len(summary["seeds"])),
        format_ci(*summary["final_return_mean_ci95"]),
        evaluated,
        converged,
        f"{summary['steps_per_second']:,.0f}",
        f"{summary['compile_seconds']:.1f}",
    )


def progress_bar(label: str, config: PPOConfig, seeds: int, disabled: bool):
    """A tqdm bar over iterations that starts when compilation ends (shown only on a terminal)."""
    import time

    from tqdm.auto import tqdm

    state: dict[str, Any] = {}

    def update(done: int, metrics: dict | None) -> None:
        if metrics is None:  # the run starts at `done` (0, or a checkpoint's iteration)
            state["bar"] = tqdm(
                total=config.iterations,
                initial=done,
                desc=label,
                unit="it",
                leave=True,
                file=sys.stderr,
                disable=True if disabled else None,
                dynamic_ncols=True,
            )
            state["start"], state["done"], state["first"] = time.perf_counter(), done, done
            return
        bar = state["bar"]
        bar.update(done - state["done"])
        state["done"] = done
        steps = (done - state["first"]) * config.batch_size * seeds
        shown = dict(
            steps_s=f"{steps / max(time.perf_counter() - state['start'], 1e-9):,.0f}",
            ret=f"{float(metrics['episode_return'][:, -1].mean()):.3f}",
        )
        if "eval_return" in metrics:
            shown["eval"] = f"{float(metrics['eval_return'][:, -1].mean()):.3f}"
        bar.set_postfix(**shown)
        if done >= config.iterations:
            bar.close()

    return update


# ---- the parser ----------------------------------------------------------------------------------


def _keys_help() -> str:
    from envs.registry import ENVS

    lines = ["config keys (--set KEY=VALUE; defaults below are overridden per environment, see `ppo-jax envs`):"]
    rows = [
        (key, kind, f"default {default}", FIELD_HELP.get(key, ""))
        for key, kind, default in describe_fields(PPOConfig())
    ]
    lines += aligned(rows, "  ")
    lines.append("")
    lines.append("environment keys (--set env.KEY=VALUE):")
    rows = [
        (name, key, kind, f"default {default}")
        for name, spec in ENVS.items()
        for key, kind, default in describe_fields(spec.default_params(), prefix="env.")
    ]
    lines += aligned(rows, "  ")
    lines.append("")
    lines.append("per-environment defaults (the paper's set-ups):")
    rows = [(name, ", ".join(f"{k}={v}" for k, v in spec.ppo_defaults.items())) for name, spec in ENVS.items()]
    lines += aligned(rows, "  ")
    lines.append("")
    lines.append("KL directions: kl-forward penalises KL(pi_old || pi_theta), kl-reverse KL(pi_theta || pi_old).")
    return "\n".join(lines)


class _KeysHelp(argparse.Action):
    """`train --help`: the usual help, then every --set key with its type and default."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.print_help()
        print()
        print(_keys_help())
        parser.exit(0)


def add_parser(sub: Any) -> None:
    train = sub.add_parser(
        "train",
        help="train many seeds of one or more configurations",
        add_help=False,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train all seeds of each configuration vmapped in one compiled program.",
    )
    train.add_argument("-h", "--help", action=_KeysHelp, nargs=0, help="show this help and every --set key")
    train.add_argument("env", nargs="?", help="environment name (see `ppo-jax envs`); not with --resume")
    train.add_argument("--objective", help=f"{', '.join(OBJECTIVES)}; a comma list or 'all' runs each")
    train.add_argument("--policy", help=f"{', '.join(POLICIES)}; a comma list or 'all' runs each")
    train.add_argument(
        "--preset", help="MJX tasks: 'paper' (the default: the paper's MuJoCo set-up) or 'brax' (Brax's PPO defaults)"
    )
    train.add_argument("--seeds", type=int, help="number of seeds, vmapped in one program (default 10)")
    train.add_argument("--seed0", type=int, help="first seed (seeds are seed0 .. seed0+N-1; default 0)")
    length = train.add_argument_group("run length (default: the environment's)")
    length.add_argument("--iterations", type=int, help="PPO iterations")
    length.add_argument("--total-steps", type=int, help="environment steps per seed (rounded up to whole iterations)")
    train.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config or env.* key (repeatable); a sweepable float takes several values "
        f"({', '.join(SWEEPABLE)}: e.g. lr=0.1,0.03), one configuration each",
    )
    train.add_argument("--out", help="output folder (default runs/ENV-TIMESTAMP); a folder holding a run is refused")
    train.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run in --out whole (written beside it, swapped in when the new run ends)",
    )
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument(
        "--tensorboard",
        action="store_true",
        help="also write every metric per iteration to OUT/tensorboard/seed_K/ (tensorboard --logdir OUT)",
    )
    train.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help="local devices to lay the seeds over (default: all); results do not depend on it",
    )
    long_runs = train.add_argument_group("long runs")
    long_runs.add_argument(
        "--checkpoint-every",
        type=int,
        metavar="K",
        help="save every seed's state and the metrics so far to OUT/checkpoints/ every K "
        "iterations and at the end (the chunk length is made to divide K)",
    )
    long_runs.add_argument("--keep-checkpoints", type=int, metavar="N", help="complete checkpoints kept (default 3)")
    long_runs.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the run in DIR from its newest checkpoint (every setting from DIR/config.json)",
    )
    train.set_defaults(func=cmd_train)


if __name__ == "__main__":
    from ppo_jax.cli.main import main

    sys.exit(main(["train", *sys.argv[1:]]))

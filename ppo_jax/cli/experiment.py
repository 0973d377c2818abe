"""The `ppo-jax experiment` command: one of the paper's results as one command, with its figure, numbers and report.

    ppo-jax experiment --list
    ppo-jax experiment NAME [--seeds N] [--quick] [--set KEY=VALUE ...] [--tasks T,..] [--out DIR]
    ppo-jax experiment --replot DIR

Writes to DIR: the figure(s) (PNG and SVG), results.csv (one row per configuration and seed),
summary.json (per configuration: mean and 95% bootstrap CI; for discrete bandits the converge and
stuck rates with Wilson CIs), report.md (the paper's claims beside the measured numbers), and the
raw results (sweep.json, metrics/*.npz) from which `--replot DIR` redraws the figures and the
report, e.g. after a run on a machine without matplotlib. Configurations that may share a compiled
program run packed in one (ppo_jax.study.sweep). A rerun with the same --out continues: programs
finished before are kept, a program cut short resumes from its checkpoint (MuJoCo programs save
one about ppo_jax.study.sweep.CHECKPOINTS_PER_RUN times per run), and results of other --tasks already in the folder
stay and join the report. Bad input ends in one line, exit 2,
before anything is compiled. SIGINT or SIGTERM (a second one stops at once) lets the programs
running finish their chunk in flight, skips the rest, writes what ran (MJX comparisons of runs cut
short are made at the iterations both did) and exits 128 + the signal's number.
"""

from __future__ import annotations

import argparse
import datetime
import shlex
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ppo_jax.cli import common
from ppo_jax.core.config import ConfigError, comma_list

if TYPE_CHECKING:
    from ppo_jax.study.sweep import Sweep, SweepResult


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from experiments.registry import EXPERIMENTS

    p = subparsers.add_parser(
        "experiment",
        help="run one of the paper's experiments (figure, numbers, report)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run one of the paper's experiments: its sweep, each configuration compiled once with all "
        "its seeds vmapped; then its figure(s), results.csv, summary.json and report.md.\n\n"
        "experiments: " + ", ".join(EXPERIMENTS),
    )
    p.add_argument("name", nargs="?", help="experiment name (see --list)")
    p.add_argument("--list", action="store_true", help="list the experiments")
    p.add_argument("--seeds", type=int, help="seeds per configuration (default: the paper's)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a small budget: bandits fewer configurations; MuJoCo a tiny inverted pendulum run "
        "that checks the plumbing on a CPU",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config or env.* key of every run (repeatable), e.g. --set lr=0.001 "
        "or --set env.num_actions=1000",
    )
    p.add_argument(
        "--tasks",
        help="MuJoCo experiments: comma-separated tasks (default: the paper's eight); range-considered: "
        "its MuJoCo part on these tasks instead of the bandits",
    )
    p.add_argument("--out", help="output folder (default runs/experiments/NAME-TIMESTAMP)")
    p.add_argument("--replot", metavar="DIR", help="redraw the figures and report of the results in DIR")
    p.add_argument("--no-figures", action="store_true", help="write numbers and report only (no matplotlib)")
    p.add_argument(
        "--in-flight",
        type=int,
        metavar="N",
        help="programs run at once in this process (default 2: one traces while another runs; at most "
        "4: they share the device's one stream and Python's lock)",
    )
    p.add_argument(
        "--compile-processes",
        type=int,
        metavar="N",
        help="compile the programs in N processes of their own at once, into the compilation cache, "
        "before each runs (at most one per program, the host's cores less one and one per 6 GiB of "
        "memory; default: that most for an MJX experiment on a GPU, else 0: each program compiles in "
        "the thread that runs it; see docs/mujoco.md)",
    )
    p.set_defaults(func=cmd_experiment)


def _options(args: argparse.Namespace):
    from ppo_jax.study.experiment import Options

    config_sets, env_sets = common.split_sets(args.set or [])
    tasks = None
    if args.tasks is not None:
        what = "a comma list of distinct MuJoCo tasks (see `ppo-jax envs`)"
        tasks = tuple(comma_list(args.tasks, f"--tasks {args.tasks!r}", what))
    return Options(args.seeds, args.quick, config_sets, env_sets, tasks)


def _command(args: argparse.Namespace, out: Path) -> str:
    """The command that reproduces this run, in canonical form."""
    parts = ["ppo-jax", "experiment", args.name]
    if args.seeds is not None:
        parts += ["--seeds", str(args.seeds)]
    if args.quick:
        parts.append("--quick")
    for item in args.set or []:
        parts += ["--set", item]
    if args.tasks:
        parts += ["--tasks", args.tasks]
    parts += ["--out", str(out)]
    return " ".join(shlex.quote(p) for p in parts)


# What of a GPU's memory the command's own process takes at once (JAX's default is 0.75) when the
# user sets none: the rest is for the compile processes (ppo_jax.study.precompile), each of which
# takes a context and XLA's autotuning buffers as it goes. The paper preset's programs need a
# few GiB.
GPU_MEMORY_FRACTION = "0.5"


def default_compile_processes(kind: str, configurations: int) -> int:
    """--compile-processes when none is given: for an MJX experiment on a GPU, one per program (the
    sweep's configurations bound its programs, and ppo_jax.study.precompile.start caps the processes
    at the programs it compiles and at what the host affords); else 0. On a GPU the runs load
    what those processes compiled, a fraction of compiling in the run's threads (measured in
    docs/mujoco.md); a CPU gains nothing, and a bandit's programs compile faster than a process
    starts."""
    import jax

    return configurations if kind == "mjx" and jax.default_backend() == "gpu" else 0


def cmd_experiment(args: argparse.Namespace) -> int:
    import os

    from experiments import registry

    if not {"XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_PREALLOCATE"} & set(os.environ):
        os.environ["XLA_PYTHON_CLIENT_MEM_FRACTION"] = GPU_MEMORY_FRACTION  # read when JAX starts its GPU client

    if args.list:
        for name in registry.EXPERIMENTS:
            module = registry.get(name)
            print(f"{name:<24} {module.KIND:<7} {module.DESCRIPTION}")
        return 0
    if args.replot is not None:
        return _replot(args)
    if args.name is None:
        raise ConfigError(
            "the experiment name is missing; allowed: ppo-jax experiment NAME (see --list), or --list, or --replot DIR"
        )
    module = registry.get(args.name)
    sweep = module.plan(_options(args))  # every input error surfaces here, before compiling
    if args.in_flight is not None:
        from ppo_jax.study.sweep import check_workers

        check_workers(args.in_flight)
    if args.compile_processes is not None and args.compile_processes < 0:
        raise ConfigError(f"--compile-processes {args.compile_processes} is invalid; allowed: an integer >= 0")
    stamp = f"{datetime.datetime.now():%Y%m%d-%H%M%S}"
    out = Path(args.out) if args.out else Path("runs") / "experiments" / f"{args.name}-{stamp}"
    try:
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {str(out)!r} exists and is not a folder; allowed: a folder path")
        created = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as err:
        raise ConfigError(f"--out {str(out)!r} cannot be created ({err}); allowed: a writable folder path") from None

    from ppo_jax.run.runtime import configure_runtime
    from ppo_jax.study import report, results_folder, runner
    from ppo_jax.study.experiment import kind_of
    from ppo_jax.study.sweep import CHECKPOINTS_PER_RUN

    configure_runtime()
    kind = kind_of(module, sweep)
    runs = sum(len(c.seeds) for c in sweep.configurations)
    print(f"{args.name}: {len(sweep.configurations)} configurations, {runs} runs")
    with common.stop_on_signals() as received:
        if hasattr(module, "run"):  # an experiment of one tiny program (score-weighting): no stopping
            result = module.run(sweep, log=print)
        else:
            result = runner.run_sweep(
                sweep,
                log=print,
                command=_command(args, out),
                should_stop=lambda: bool(received),
                out=out,
                checkpoints_per_run=CHECKPOINTS_PER_RUN if kind == "mjx" else None,
                workers=args.in_flight,
                compile_processes=(
                    default_compile_processes(kind, len(sweep.configurations))
                    if args.compile_processes is None
                    else args.compile_processes
                ),
            )
    result.command = _command(args, out)
    if received and not result.sweep.configurations:
        if created:
            out.rmdir()
        print(
            f"ppo-jax: experiment stopped by {signal.Signals(received[0]).name} before any configuration ran; "
            "nothing written",
            file=sys.stderr,
        )
        return 128 + received[0]
    results_folder.save_sweep(result, out, only=set(result.metrics) - set(result.saved))  # the rest is saved
    figures = report.write_outputs(module, result, out, figures=not args.no_figures)
    _print_claims(module, result)
    print(
        f"\nwrote {out}/ (results.csv, summary.json, report.md, sweep.json, metrics/) in {result.wall_seconds:.0f} s"
        + (f"; figures: {', '.join(str(f) for f in figures)}" if figures else "; no figures drawn")
    )
    if received:
        cut, left = stopped_summary(sweep, result)
        print(
            f"ppo-jax: experiment stopped by {signal.Signals(received[0]).name}: {len(cut)} configuration(s) cut "
            f"short ({', '.join(cut) or 'none'}), {left} not run; what ran is in {out}/",
            file=sys.stderr,
        )
        return 128 + received[0]
    return 0


def stopped_summary(sweep: Sweep, result: SweepResult) -> tuple[list[str], int]:
    """Of this command's configurations (`sweep`; the folder's other --tasks are not counted), those
    cut short in `result` and how many did not run."""
    cut = [
        c.name
        for c in sweep.configurations
        if c.name in result.metrics
        and result.timing.get(c.name, {}).get("iterations_done", c.config.iterations) < c.config.iterations
    ]
    return cut, sum(c.name not in result.metrics for c in sweep.configurations)


def _replot(args: argparse.Namespace) -> int:
    from experiments import registry
    from ppo_jax.study import report, results_folder

    for flag, value in (
        ("--seeds", args.seeds),
        ("--quick", args.quick or None),
        ("--set", args.set),
        ("--tasks", args.tasks),
        ("--out", args.out),
    ):
        if value is not None:
            raise ConfigError(
                f"{flag} was given with --replot, which redraws DIR's results as they are; "
                "allowed: ppo-jax experiment [NAME] --replot DIR"
            )
    out = Path(args.replot)
    result = results_folder.load_sweep(out)
    if args.name is not None and args.name != result.sweep.experiment:
        raise ConfigError(
            f"--replot {str(out)!r} holds {result.sweep.experiment!r}, not {args.name!r}; "
            f"allowed: ppo-jax experiment {result.sweep.experiment} --replot DIR"
        )
    module = registry.get(result.sweep.experiment)
    figures = report.write_outputs(module, result, out, figures=not args.no_figures)
    _print_claims(module, result)
    print(
        f"\nredrew {out}/ (results.csv, summary.json, report.md)"
        + (f"; figures: {', '.join(str(f) for f in figures)}" if figures else "")
    )
    return 0


def _print_claims(module, result) -> None:
    rows = [
        (c.what, c.paper, c.measured, {True: "yes", False: "no", None: "-"}[c.agrees]) for c in module.claims(result)
    ]
    print()
    common.print_table(("claim", "paper", "measured (95% CI)", "agrees"), rows)


def main(argv: list[str] | None = None) -> int:
    """`python -m ppo_jax.cli.experiment ARGS` = `ppo-jax experiment ARGS`, without building the
    other commands' parsers (on a bare GPU image some of their extras may be missing)."""
    parser = common.Parser(prog="ppo-jax")
    add_parser(parser.add_subparsers(dest="command", required=True, parser_class=common.Parser))
    return common.run_parser(parser, ["experiment", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())

"""The MJX solver's caps against brax's own settings, per task: seconds per training iteration, and learning.

    python -m experiments.benchmarks.solver_check --out DIR [--tasks T,..] [--seeds 10] [--iterations 60]
        [--caps 2,8] [--in-flight 2] [--compile-processes N]

For each task, the paper preset's Gaussian clip run (eval off) twice, `--seeds` seeds each: with
brax's solver settings and with `env.solver_iterations, env.ls_iterations = --caps`. It reports,
per task, each setting's seconds per training iteration (the program's, its seeds vmapped) and its
final training return (the mean of the last FINAL_WINDOW iterations, as the appendix reads it), and
the 95% bootstrap CI of the difference of the means (capped - brax): "within" when that CI holds 0.
experiments.mjx_sweep.SOLVER_CAPS takes the caps for a task only if they are faster and within
(docs/mujoco.md, "Solver caps"). Humanoid is left out by default: brax's own settings for it are
already capped (1 and 4).

It runs as a sweep (ppo_jax.study.runner.run_sweep): DIR keeps each finished program and a rerun with
the same DIR continues; `solver_check.json` and `solver_check.png` are written at the end, and
again with `--replot DIR`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from experiments.mjx_sweep import FINAL_WINDOW, figures_by_task
from ppo_jax.core.config import ConfigError, comma_list
from ppo_jax.io.atomic import write_json
from ppo_jax.io.stats import bootstrap_ci, bootstrap_difference_ci
from ppo_jax.study.experiment import Options, configure
from ppo_jax.study.results_folder import load_sweep, save_sweep
from ppo_jax.study.sweep import Configuration, Sweep
from ppo_jax.study.tasks import final_returns, tasks_of

NAME = "solver-check"
DEFAULT_TASKS = (
    "inverted-double-pendulum",
    "inverted-pendulum",
    "reacher",
    "hopper",
    "walker2d",
    "halfcheetah",
    "swimmer",
)


def plan(tasks: tuple[str, ...], seeds: int, iterations: int, caps: tuple[int, int]) -> Any:
    options = Options(seeds=seeds)
    configurations = []
    for task in tasks:
        for setting, env_params in (
            ("brax", None),
            ("capped", {"solver_iterations": caps[0], "ls_iterations": caps[1]}),
        ):
            config, params = configure(
                task, options, (), {"iterations": iterations, "eval_envs": 0}, env_params, preset="paper"
            )
            configurations.append(
                Configuration(
                    f"{task}_{setting}", {"task": task, "setting": setting}, task, params, config, tuple(range(seeds))
                )
            )
    return Sweep(NAME, tuple(configurations), final_window=FINAL_WINDOW)


def summarize(result: Any) -> dict[str, Any]:
    """task -> each setting's s/iteration, final return (mean [CI]) and the difference's CI."""
    out: dict[str, Any] = {"device": result.device, "tasks": {}}
    for task in tasks_of(result):
        row: dict[str, Any] = {}
        finals = {}
        for c in result.select(task=task):
            setting = c.labels["setting"]
            finals[setting] = final_returns(result, c)
            mean, low, high = bootstrap_ci(finals[setting])
            timing = result.timing.get(c.name, {})
            row[setting] = {
                "seconds_per_iteration": timing.get("seconds_per_iteration"),
                "compile_seconds": timing.get("compile_seconds"),
                "final_return": mean,
                "final_return_ci95": [low, high],
                "env_params": dict(c.env_params),
            }
        if {"brax", "capped"} <= set(finals):
            d, low, high = bootstrap_difference_ci(finals["capped"], finals["brax"])
            row["difference"] = {"capped_minus_brax": d, "ci95": [low, high], "within": bool(low <= 0.0 <= high)}
            brax, capped = row["brax"]["seconds_per_iteration"], row["capped"]["seconds_per_iteration"]
            row["speedup"] = brax / capped if brax and capped else None
        out["tasks"][task] = row
    return out


def figure(result: Any, out: Path) -> Path:
    return figures_by_task(result, out, "setting", "solver_check.png", "MJX solver: brax's settings vs capped")[0]


def write(result: Any, out: Path, figures: bool = True) -> dict[str, Any]:
    summary = summarize(result)
    write_json(Path(out) / "solver_check.json", summary)
    if figures:
        figure(result, Path(out))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.benchmarks.solver_check", description=__doc__)
    parser.add_argument("--out", required=True, help="results folder (a rerun continues it)")
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--caps", default="2,8", help="solver_iterations,ls_iterations")
    parser.add_argument("--in-flight", type=int, default=None)
    parser.add_argument("--compile-processes", type=int, default=None)
    parser.add_argument("--replot", action="store_true", help="only redraw from --out")
    parser.add_argument("--no-figures", action="store_true")
    args = parser.parse_args(argv)

    # deferred: JAX (seconds to import) only for a run; --replot and bad input need none
    from ppo_jax.run.runtime import configure_runtime
    from ppo_jax.study import runner

    out = Path(args.out)
    try:
        if args.replot:
            summary = write(load_sweep(out), out, not args.no_figures)
        else:
            allowed = "two integers >= 1, e.g. 2,8"
            parts = comma_list(args.caps, f"--caps {args.caps!r}", allowed, distinct=False)
            caps = tuple(int(x) if x.isdigit() else 0 for x in parts)
            if len(caps) != 2 or min(caps) < 1:
                raise ConfigError(f"--caps {args.caps!r} is invalid; allowed: {allowed}")
            tasks = tuple(comma_list(args.tasks, f"--tasks {args.tasks!r}", "a comma list of distinct MJX tasks"))
            sweep = plan(tasks, args.seeds, args.iterations, caps)
            configure_runtime()
            out.mkdir(parents=True, exist_ok=True)
            result = runner.run_sweep(
                sweep,
                out=out,
                workers=args.in_flight,
                compile_processes=args.compile_processes,
                command=" ".join(sys.argv),
            )
            save_sweep(result, out, only=set(result.metrics) - set(result.saved))
            summary = write(result, out, not args.no_figures)
    except (ConfigError, ValueError) as err:
        print(f"solver_check: error: {err}", file=sys.stderr)
        return 2
    for task, row in summary["tasks"].items():
        speed = row.get("speedup")
        diff = row.get("difference", {})
        print(
            f"{task:<26} brax {row.get('brax', {}).get('seconds_per_iteration') or float('nan'):.3f} s/it, "
            f"capped {row.get('capped', {}).get('seconds_per_iteration') or float('nan'):.3f} s/it "
            f"(x{speed or float('nan'):.2f}); final return capped - brax "
            f"{diff.get('capped_minus_brax', float('nan')):.1f} {diff.get('ci95')} "
            + ("within" if diff.get("within") else "differs")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

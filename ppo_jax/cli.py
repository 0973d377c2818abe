"""The `ppo-jax` command: `envs` and `train`. Bad input ends in one line and exit code 2, before compiling.

    ppo-jax envs
    ppo-jax train ENV --objective O[,O...] --policy P[,P...] --seeds N
                  [--iterations K | --total-steps T] [--set KEY=VALUE ...] [--out DIR]

Several objectives or policies (comma-separated, or `all`) run one after another, each compiled
once with all its seeds vmapped in one program, and are compared in one table and one figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import sys
from pathlib import Path
from typing import Any, Sequence

from ppo_jax.config import OBJECTIVES, POLICIES, ConfigError, PPOConfig, apply_overrides, describe_fields

EXIT_USAGE = 2
ALL_OBJECTIVES = ("clip", "kl-forward", "kl-reverse")  # what `--objective all` means (the paper's three)


class _Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (no usage block) and raises instead of exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ConfigError(message)


# ---- parsing and validation (no JAX) -----------------------------------------------------------

def _split_sets(items: Sequence[str]) -> tuple[dict[str, str], dict[str, str]]:
    config_sets: dict[str, str] = {}
    env_sets: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r} is not KEY=VALUE; allowed: e.g. --set lr=0.001 or --set env.num_actions=1000")
        key, value = item.split("=", 1)
        key = key.strip()
        if key.startswith("env."):
            env_sets[key[4:]] = value
        else:
            config_sets[key] = value
    return config_sets, env_sets


def _choices(text: str | None, default: str, allowed: tuple[str, ...], flag: str,
             all_means: tuple[str, ...]) -> list[str]:
    if text is None:
        return [default]
    names = [t.strip() for t in text.split(",") if t.strip()]
    if names == ["all"]:
        return list(all_means)
    for name in names:
        if name not in allowed:
            raise ConfigError(f"{flag} {name!r} is not known; allowed: {', '.join(allowed)} (or a comma list, or all)")
    if not names:
        raise ConfigError(f"{flag} is empty; allowed: {', '.join(allowed)}")
    return list(dict.fromkeys(names))


@dataclasses.dataclass(frozen=True)
class TrainPlan:
    env_name: str
    env: Any
    configs: tuple[PPOConfig, ...]
    seeds: tuple[int, ...]
    out: Path


def plan_train(args: argparse.Namespace) -> TrainPlan:
    """Everything `train` will run, validated; raises ConfigError naming the first bad value."""
    from envs.registry import get_spec, make_from_text
    from ppo_jax.distributions import make_family

    spec = get_spec(args.env)
    config_sets, env_sets = _split_sets(args.set or [])
    env = make_from_text(args.env, env_sets)
    for flag_key in ("objective", "policy"):
        if flag_key in config_sets and getattr(args, flag_key) is not None:
            raise ConfigError(f"{flag_key} given both as --{flag_key} and --set {flag_key}=...; allowed: one of them")
    base = apply_overrides(spec.default_config(), config_sets)
    if args.iterations is not None and args.total_steps is not None:
        raise ConfigError("--iterations and --total-steps were both given; allowed: one of them")
    if args.iterations is not None:
        if args.iterations < 1:
            raise ConfigError(f"--iterations {args.iterations} is invalid; allowed: an integer >= 1")
        base = base.replace(iterations=args.iterations)
    if args.total_steps is not None:
        if args.total_steps < base.batch_size:
            raise ConfigError(f"--total-steps {args.total_steps} is less than one iteration; "
                              f"allowed: an integer >= batch_size ({base.batch_size})")
        base = base.replace(iterations=-(-args.total_steps // base.batch_size))
    if args.seeds < 1:
        raise ConfigError(f"--seeds {args.seeds} is invalid; allowed: an integer >= 1")
    if args.seed0 < 0 or args.seed0 + args.seeds > 2**32:
        raise ConfigError(f"--seed0 {args.seed0} is invalid; allowed: an integer in [0, 2^32 - seeds]")

    objectives = _choices(args.objective, base.objective, OBJECTIVES, "--objective", ALL_OBJECTIVES)
    policies = _choices(args.policy, base.policy, POLICIES, "--policy", _policies_for(env))
    configs = []
    for policy in policies:
        for objective in objectives:
            config = base.replace(objective=objective, policy=policy).validate()
            make_family(config, env.action_space)
            configs.append(config)
    out = Path(args.out) if args.out else Path("runs") / f"{args.env}-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} exists and is not a folder; allowed: a folder path")
    return TrainPlan(args.env, env, tuple(configs), tuple(range(args.seed0, args.seed0 + args.seeds)), out)


def _policies_for(env: Any) -> tuple[str, ...]:
    from envs.spaces import Discrete

    return ("softmax",) if isinstance(env.action_space, Discrete) else ("gaussian", "beta", "discretized")


# ---- commands ------------------------------------------------------------------------------------

def cmd_envs(args: argparse.Namespace) -> int:
    from envs.registry import ENVS

    rows = []
    for name, spec in ENVS.items():
        env = spec.default_params()
        defaults = spec.ppo_defaults
        params = ", ".join(f"{f.name}={getattr(env, f.name)}" for f in dataclasses.fields(env))
        rows.append((name, str(env.action_space), str(env.observation_size), defaults.get("policy", ""),
                     params, spec.description))
    _print_table(("env", "action space", "obs", "default policy", "parameters (--set env.KEY=...)", "what"), rows)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    plan = plan_train(args)  # every input error surfaces here, before JAX is imported

    from ppo_jax import results, runner
    from ppo_jax.plotting import plot_curves

    runner.enable_compilation_cache()
    plan.out.mkdir(parents=True, exist_ok=True)
    multi = len(plan.configs) > 1
    rows, curves, summaries = [], [], []
    for config in plan.configs:
        label = f"{config.objective} / {config.policy}"
        run_dir = plan.out / f"{config.objective}_{config.policy}" if multi else plan.out
        result = runner.run_seeds(config, plan.env, plan.seeds,
                                  progress=_progress_bar(label, config, len(plan.seeds), args.no_progress))
        summary = results.summarize(plan.env_name, config, result.metrics, list(plan.seeds), result.timing())
        summary["completed"] = True
        write_run_files(run_dir, plan, config, result, summary)
        summaries.append(summary)
        curves.append((label, result.metrics, config.batch_size))
        rows.append(_summary_row(summary))

    metrics = ["episode_return"] + (["p_optimal"] if "p_optimal" in curves[0][1] else [])
    figure = plot_curves(curves, plan.out / "curves.png", metrics,
                         title=f"{plan.env_name}: mean and 95% CI over {len(plan.seeds)} seeds")
    if multi:
        results.write_json(plan.out / "comparison.json", summaries)
        results.atomic_write(plan.out / "comparison.csv", lambda f: f.write(results.csv_text(
            [dict(zip(_SUMMARY_HEADER, r)) for r in rows])))
    print()
    _print_table(_SUMMARY_HEADER, rows)
    print(f"\nwrote {plan.out}/ (config.json, metrics.npz, metrics.csv, summary.json); figure: {figure}")
    return 0


def write_run_files(run_dir: Path, plan: TrainPlan, config: PPOConfig, result: Any, summary: dict) -> None:
    from ppo_jax import results

    results.write_json(run_dir / "config.json", {
        "env": plan.env_name,
        "env_params": dataclasses.asdict(plan.env),
        "seeds": list(plan.seeds),
        "ppo": config.to_dict(),
    })
    results.write_metrics(run_dir, result.metrics, list(plan.seeds), config.batch_size)
    results.write_json(run_dir / "summary.json", summary)


_SUMMARY_HEADER = ("objective", "policy", "seeds", "final return (mean [95% CI])", "converged", "steps/s", "compile s")


def _summary_row(summary: dict) -> tuple[str, ...]:
    from ppo_jax.stats import format_ci

    converged = ""
    if "converged_fraction" in summary:
        rate, low, high = summary["converged_fraction_ci95"]
        converged = f"{rate:.2f} [{low:.2f}, {high:.2f}]"
    return (summary["objective"], summary["policy"], str(len(summary["seeds"])),
            format_ci(*summary["final_return_mean_ci95"]), converged,
            f"{summary['steps_per_second']:,.0f}", f"{summary['compile_seconds']:.1f}")


def _progress_bar(label: str, config: PPOConfig, seeds: int, disabled: bool):
    """A tqdm bar over iterations that starts when compilation ends (shown only on a terminal)."""
    import time

    from tqdm.auto import tqdm

    state: dict[str, Any] = {}

    def update(done: int, metrics: dict | None) -> None:
        if metrics is None:
            state["bar"] = tqdm(total=config.iterations, desc=label, unit="it", leave=True, file=sys.stderr,
                                disable=True if disabled else None, dynamic_ncols=True)
            state["start"], state["done"] = time.perf_counter(), 0
            return
        bar = state["bar"]
        bar.update(done - state["done"])
        state["done"] = done
        steps = done * config.batch_size * seeds
        bar.set_postfix(steps_s=f"{steps / max(time.perf_counter() - state['start'], 1e-9):,.0f}",
                        ret=f"{float(metrics['episode_return'][:, -1].mean()):.3f}")
        if done >= config.iterations:
            bar.close()

    return update


def _print_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    print(line(header))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print(line(row))


def _keys_help() -> str:
    from envs.registry import ENVS

    lines = ["config keys (--set KEY=VALUE; defaults below are overridden per environment, see `ppo-jax envs`):"]
    for key, kind, default in describe_fields(PPOConfig()):
        lines.append(f"  {key:<24} {kind:<36} default {default}")
    lines.append("")
    lines.append("environment keys (--set env.KEY=VALUE):")
    for name, spec in ENVS.items():
        for key, kind, default in describe_fields(spec.default_params(), prefix="env."):
            lines.append(f"  {name:<18} {key:<20} {kind:<16} default {default}")
    lines.append("")
    lines.append("per-environment defaults (the paper's set-ups):")
    for name, spec in ENVS.items():
        lines.append(f"  {name:<18} " + ", ".join(f"{k}={v}" for k, v in spec.ppo_defaults.items()))
    lines.append("")
    lines.append("KL directions: kl-forward penalises KL(pi_old || pi_theta), kl-reverse KL(pi_theta || pi_old).")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ppo-jax", description="PPO in JAX with the surrogate objective and the policy family as static switches.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    envs_cmd = sub.add_parser("envs", help="list environments with their action spaces")
    envs_cmd.set_defaults(func=cmd_envs)

    class _KeysHelp(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            parser.print_help()
            print()
            print(_keys_help())
            parser.exit(0)

    train = sub.add_parser("train", help="train many seeds of one or more configurations", add_help=False,
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           description="Train all seeds of each configuration vmapped in one compiled program.")
    train.add_argument("-h", "--help", action=_KeysHelp, nargs=0, help="show this help and every --set key")
    train.add_argument("env", help="environment name (see `ppo-jax envs`)")
    train.add_argument("--objective", help=f"{', '.join(OBJECTIVES)}; a comma list or 'all' runs each")
    train.add_argument("--policy", help=f"{', '.join(POLICIES)}; a comma list or 'all' runs each")
    train.add_argument("--seeds", type=int, default=10, help="number of seeds, vmapped in one program (default 10)")
    train.add_argument("--seed0", type=int, default=0, help="first seed (seeds are seed0 .. seed0+N-1)")
    length = train.add_argument_group("run length (default: the environment's)")
    length.add_argument("--iterations", type=int, help="PPO iterations")
    length.add_argument("--total-steps", type=int, help="environment steps per seed (rounded up to whole iterations)")
    train.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config or env.* key (repeatable)")
    train.add_argument("--out", help="output folder (default runs/ENV-TIMESTAMP)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(func=cmd_train)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except ConfigError as err:
        print(f"ppo-jax: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("ppo-jax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

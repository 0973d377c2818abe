"""The `ppo-jax` command: the parser, the dispatch to each command's module, and `ppo-jax envs`.

    ppo-jax envs                         the environments, their action spaces and parameters
    ppo-jax train ...                    ppo_jax.cli.train
    ppo-jax bench ...                    ppo_jax.cli.bench
    ppo-jax experiment ...               ppo_jax.cli.experiment
    ppo-jax eval DIR ...                 ppo_jax.cli.eval
    ppo-jax render DIR ...               ppo_jax.cli.render

Bad input ends in one line and exit code 2 (ppo_jax.cli.common), before anything is compiled. No
command module imports anything heavy at its top, so that `ppo-jax --help` and bad input stay fast.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys
from collections.abc import Sequence

from ppo_jax.cli.common import Parser, print_table, run_parser

# Modules that each define `add_parser(subparsers)` for one more command, in the order `--help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "ppo_jax.cli.train",
    "ppo_jax.cli.bench",
    "ppo_jax.cli.experiment",
    "ppo_jax.cli.eval",
    "ppo_jax.cli.render",
)


def cmd_envs(args: argparse.Namespace) -> int:
    from envs import playground
    from envs.registry import ENVS

    rows = []
    for name, spec in ENVS.items():
        env = spec.default_params()
        defaults = spec.ppo_defaults
        params = ", ".join(f"{f.name}={getattr(env, f.name)}" for f in dataclasses.fields(env))
        # An MJX task's observation size needs its brax env built (seconds each): listed as "-".
        obs = "-" if spec.presets else str(env.observation_size)
        rows.append((name, str(env.action_space), obs, defaults.get("policy", ""), params, spec.description))
    print_table(("env", "action space", "obs", "default policy", "parameters (--set env.KEY=...)", "what"), rows)
    extra = "installed" if playground.installed() else f"not installed: {playground.EXTRA_HINT}"
    print(
        f"\nMuJoCo Playground suite tasks (optional extra, {extra}; --set env.episode_length=N): "
        + ", ".join(playground.PREFIX + t for t in playground.TASKS)
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="ppo-jax", description="PPO in JAX with the surrogate objective and the policy family as static switches."
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    envs_cmd = sub.add_parser("envs", help="list environments with their action spaces")
    envs_cmd.set_defaults(func=cmd_envs)
    for module in COMMAND_MODULES:
        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_parser(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())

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
import atexit
import dataclasses
import importlib
import os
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
    from envs.registry import ENTRY_POINT_GROUP, ENVS, entry_point_errors

    broken = entry_point_errors()  # registers the installed packages' environments (ENTRY_POINT_GROUP)
    rows = []
    for name, spec in ENVS.items():
        env = spec.default_params()
        # The policy `ppo-jax train NAME` starts from: its defaults' own, else the action space's.
        policy = spec.ppo_defaults.get("policy") or spec.default_config().policy
        params = ", ".join(f"{f.name}={getattr(env, f.name)}" for f in dataclasses.fields(env))
        # An MJX task's observation size needs its brax env built (seconds each): listed as "-".
        obs = "-" if spec.presets else str(env.observation_size)
        rows.append((name, str(env.action_space), obs, policy, params, spec.description))
    print_table(("env", "action space", "obs", "default policy", "parameters (--set env.KEY=...)", "what"), rows)
    for error in broken:
        print(f"\nnot listed ({ENTRY_POINT_GROUP} entry point): {error}")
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


def console() -> None:
    """The `ppo-jax` executable: main(), then an exit that skips unloading the modules.

    Unloading JAX, TensorFlow Probability's JAX substrate (distrax's) and matplotlib module by
    module takes a noticeable part of a second on a small CPU, and a finished command gains nothing from it. At exit
    Python first joins the non-daemon threads, then runs the atexit handlers, the last registered
    first; `leave` is registered before JAX or any other library is imported, so it runs after
    every other handler (JAX's included, which shuts down a multi-process run's client), when
    every file is closed, and only ends the process. After an uncaught exception or a SystemExit
    from inside (`--help`) Python exits as usual."""
    finished: list[int] = []

    def leave() -> None:
        if finished:
            for stream in (sys.stdout, sys.stderr):  # what the other atexit handlers printed
                try:
                    stream.flush()
                except (OSError, ValueError):  # a closed pipe or stream: nowhere left to write
                    pass
            os._exit(finished[0])

    atexit.register(leave)
    try:
        code = main()
    except BrokenPipeError:  # the reader went away (`ppo-jax train --help | head`): nothing left to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush cannot fail again
        sys.exit(1)
    finished.append(code)
    sys.exit(code)


if __name__ == "__main__":
    console()

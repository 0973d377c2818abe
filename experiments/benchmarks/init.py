"""Where an MJX program's init time goes: the brax/MJX import, then tracing, lowering, compiling and
running the init of two programs on one task, one after the other in this process.

    python -m experiments.benchmarks.init [--task T] [--runs 12,6] [--full]

Default: the appendix's `--quick` setting (a tiny inverted pendulum; its Gaussian program packs 12
runs, its Beta program 6), with the compilation cache off. `--full` uses the task's paper preset
unchanged. Run it in a fresh process: the first trace also builds the scene. The init of a program
is MJX's reset of every env plus the networks' parameters; `init_params` (the parameters alone)
is timed beside it to show what the physics costs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def run_counts(text: str) -> list[int]:
    """`--runs`: the Gaussian and the Beta program's run counts, "G,B"."""
    try:
        counts = [int(r) for r in text.split(",")]
    except ValueError:
        counts = []
    if len(counts) != 2 or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid; allowed: two positive integers, e.g. 12,6")
    return counts


def main(argv=None) -> int:
    # deferred: this benchmark times the imports of a cold start, so it makes them itself, in order
    from experiments.mjx_sweep import QUICK_CONFIG, QUICK_ENV, QUICK_TASK, mjx_tasks

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default=QUICK_TASK, choices=mjx_tasks())
    parser.add_argument("--runs", type=run_counts, default=[12, 6], help="runs of the Gaussian and the Beta program")
    parser.add_argument("--full", action="store_true", help="the paper preset, not the quick setting")
    opts = parser.parse_args(argv)
    os.environ.setdefault("PPO_JAX_CACHE", "0")  # a cold start, as a new user meets it

    begin = time.perf_counter()
    import jax  # deferred: timed (above)

    import envs
    from ppo_jax.core.train import make_trainer
    from ppo_jax.run.runtime import compiler_options, configure_runtime
    from ppo_jax.run.starts import seed_keys

    configure_runtime()
    imported = time.perf_counter()
    import brax.envs  # noqa: F401  deferred: timed, as envs.mjx imports it on first use
    import mujoco.mjx  # noqa: F401

    physics = time.perf_counter()
    print(f"import jax and ppo_jax: {imported - begin:.1f} s; brax and mujoco.mjx: {physics - imported:.1f} s")
    env = envs.make(opts.task, **({} if opts.full else QUICK_ENV))
    quick = {} if opts.full else QUICK_CONFIG
    for policy, n in zip(("gaussian", "beta"), opts.runs):
        config = envs.get_spec(opts.task).default_config("paper").replace(policy=policy, **quick)
        trainer = make_trainer(config, env)
        keys = seed_keys(list(range(n)))
        t0 = time.perf_counter()
        traced = jax.jit(jax.vmap(trainer.init)).trace(keys)
        t1 = time.perf_counter()
        lowered = traced.lower()
        t2 = time.perf_counter()
        compiled = lowered.compile(compiler_options())
        t3 = time.perf_counter()
        jax.block_until_ready(compiled(keys))
        t4 = time.perf_counter()
        jax.jit(jax.vmap(trainer.init_params)).lower(keys).compile(compiler_options())
        t5 = time.perf_counter()
        print(
            f"{policy} init, {n} runs x {config.envs_per_seed} envs: trace {t1 - t0:.1f} s, lower {t2 - t1:.1f} s, "
            f"compile {t3 - t2:.1f} s, run {t4 - t3:.2f} s; init_params alone {t5 - t4:.1f} s"
        )
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

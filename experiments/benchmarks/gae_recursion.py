"""Per-iteration time of the Brax-preset trainer with its per-minibatch GAE recursion looped vs unrolled.

    python -m experiments.benchmarks.gae_recursion [--env ant] [--envs 4096] [--repeats 6]

`ppo_jax.core.advantages.gae` unrolls recursions of up to `SHORT_RECURSION` steps (the Brax preset's
unrolls of 5, recomputed in each of 128 minibatch losses per iteration); this times one whole
iteration (one seed, compiled ahead of time, the first call a warm-up, median of the rest) with
that threshold at 0 (always a loop, the baseline) and at its default, in one process.
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ant")
    parser.add_argument("--envs", type=int, default=4096, help="parallel envs (80 steps each per iteration)")
    parser.add_argument("--repeats", type=int, default=6, help="timed calls, the first a warm-up")
    args = parser.parse_args(argv)

    # deferred: the arguments are checked (and --help printed) before JAX, seconds to import, is loaded
    import jax

    import envs
    import ppo_jax.core.advantages as advantages
    from ppo_jax.core.config import PRESETS, PPOConfig
    from ppo_jax.core.train import make_trainer
    from ppo_jax.run.runtime import configure_runtime

    configure_runtime()
    print(jax.devices()[0].device_kind, "jax", jax.__version__, flush=True)
    env = envs.make(args.env)
    config = PPOConfig(
        **{**PRESETS["brax"], "iterations": 1, "eval_envs": 0, "num_envs": args.envs, "batch_size": args.envs * 80}
    )
    default = advantages.SHORT_RECURSION
    try:
        for label, threshold in (("looped GAE", 0), ("unrolled GAE", default)):
            advantages.SHORT_RECURSION = threshold
            trainer = make_trainer(config, env)
            state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.key(0)))
            start = time.perf_counter()
            step = jax.jit(lambda s, trainer=trainer: trainer.run(s, 1), donate_argnums=0).lower(state).compile()
            compile_seconds = time.perf_counter() - start
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                state, _ = jax.block_until_ready(step(state))
                times.append(time.perf_counter() - start)
            median = statistics.median(times[1:])
            print(
                f"{label}: compile {compile_seconds:.1f} s, median iteration {median * 1e3:.1f} ms = "
                f"{config.batch_size / median:,.0f} env steps/s; all (ms) {[round(t * 1e3, 1) for t in times]}",
                flush=True,
            )
    finally:
        advantages.SHORT_RECURSION = default


if __name__ == "__main__":
    main()

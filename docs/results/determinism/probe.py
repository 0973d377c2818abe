"""Where the same configuration and seed give the same run, by entry point and program: the
measurements behind docs/design.md's Determinism table.

    PYTHONPATH=. python docs/results/determinism/probe.py discrete   # the quick start's set-up, 20 seeds
    PYTHONPATH=. python docs/results/determinism/probe.py beta       # single-peak, Beta, clip, 10 seeds

Each line compares two ways of running the same runs: the first iteration where any metric differs
(None: bit for bit over the whole run), the first where the rollout's differ (reward,
episode_return, episodes), the largest relative difference at iteration 1 (of values >= 1e-3 in
size) and the largest difference of the final episode_return.
"""

from __future__ import annotations

import sys
import time

import jax
import numpy as np

import envs
import ppo_jax
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.core.train import make_train
from ppo_jax.run.packed import run_packed
from ppo_jax.run.runtime import compiler_options, configure_runtime, device_description

ROLLOUT = ("reward", "episode_return", "episodes")


def first_difference(a, b, names):
    found = None
    for name in names:
        x, y = np.asarray(a[name], np.float64), np.asarray(b[name], np.float64)
        rows = [i for i in range(x.shape[1]) if not np.array_equal(x[:, i], y[:, i], equal_nan=True)]
        if rows and (found is None or rows[0] + 1 < found[0]):
            found = (rows[0] + 1, name)
    return found


def report(what, a, b):
    names = sorted(set(a) & set(b) - {"eval_return", "eval_length"})
    worst, where = 0.0, ""
    for name in names:
        x, y = np.asarray(a[name], np.float64)[:, 0], np.asarray(b[name], np.float64)[:, 0]
        r = float(np.nanmax(np.abs(x - y) / np.maximum(np.abs(x), 1e-3)))
        if r > worst:
            worst, where = r, name
    final = float(np.nanmax(np.abs(np.asarray(a["episode_return"])[:, -1] - np.asarray(b["episode_return"])[:, -1])))
    print(
        f"{what}: first difference {first_difference(a, b, names)}, rollout "
        f"{first_difference(a, b, [n for n in names if n in ROLLOUT])}; iteration 1 at most "
        f"{worst:.1e} relative ({where or '-'}); final episode_return at most {final:.2e} apart",
        flush=True,
    )


def main(setup: str) -> None:
    configure_runtime()
    start = time.perf_counter()
    if setup == "discrete":
        env, base = envs.make("discrete-bandit"), envs.get_spec("discrete-bandit").default_config()
        seeds, floats = list(range(20)), [{"lr": v} for v in (0.1, 0.03, 0.01)]
    else:
        env = envs.make("single-peak")
        base = envs.get_spec("single-peak").default_config().replace(policy="beta", objective="clip")
        seeds, floats = list(range(10)), [{"clip_eps": v} for v in (0.1, 0.2, 0.3)]
    print(f"{setup}: {device_description()}, jax {jax.__version__}, {len(seeds)} seeds, {base.iterations} iterations")
    objectives = [base.replace(objective=o) for o in ("clip", "kl-forward", "kl-reverse")]
    alone = {base: ppo_jax.run_seeds(base, env, seeds).metrics}

    def lone(config):
        if config not in alone:
            alone[config] = ppo_jax.run_seeds(config, env, seeds).metrics
        return alone[config]

    keys = ppo_jax.seed_keys(seeds)
    train = jax.jit(jax.vmap(make_train(base, env)))
    report("jax.jit(jax.vmap(make_train))(keys) vs run_seeds", train(keys)[1], lone(base))
    hparams = jax.tree_util.tree_map(lambda x: jax.numpy.broadcast_to(x, (len(seeds),)), Hyperparams.from_config(base))
    same = train.lower(keys, hparams).compile(compiler_options())(keys, hparams)[1]
    report("the same compiled with compiler_options(), given the Hyperparams, vs run_seeds", same, lone(base))
    for n in (1, 2):
        part = ppo_jax.run_seeds(base, env, seeds[:n]).metrics
        report(
            f"run_seeds of {n} seed(s) vs the same among {len(seeds)}", part, {k: v[:n] for k, v in lone(base).items()}
        )
    for c, r in zip(objectives, run_packed(objectives, env, [seeds] * 3), strict=True):
        report(f"three objectives packed vs alone: {c.objective}", r.metrics, lone(c))
    configs = [base.replace(**f) for f in floats]
    for c, r in zip(configs, run_packed(configs, env, [seeds] * 3), strict=True):
        report(f"three values packed vs alone: {floats[configs.index(c)]}", r.metrics, lone(c))
    nine = [o.replace(**f) for o in objectives for f in floats]
    for c, r in zip(nine, run_packed(nine, env, [seeds] * 9), strict=True):
        report(f"nine packed vs alone: {c.objective} {floats[nine.index(c) % 3]}", r.metrics, lone(c))
    if setup == "discrete":
        arm_counts(objectives, seeds)
    print(f"{setup}: {time.perf_counter() - start:.0f} s")


def arm_counts(objectives, seeds) -> None:
    """failure-discrete (ten arm counts in one program of 100 arms, 600 runs) against the quick
    start's program of each arm count alone (three objectives, 60 runs)."""
    from experiments import registry
    from ppo_jax.study.experiment import Options
    from ppo_jax.study.runner import run_sweep

    sweep = run_sweep(registry.get("failure-discrete").plan(Options()), log=lambda line: None)
    for n in (100, 50, 10):
        quick = run_packed(objectives, envs.make("discrete-bandit", num_actions=n), [seeds] * 3)
        for c, r in zip(objectives, quick, strict=True):
            padded = {
                k: v[..., :n] if k == "policy/logits" else v for k, v in sweep.metrics[f"{c.objective}_n{n}"].items()
            }
            report(f"failure-discrete's {c.objective}_n{n} vs the quick start with {n} arms", padded, r.metrics)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "discrete")

"""Beta vs Gaussian on an MJX task with the paper's preset: all seeds of a policy vmapped in one program.

    python -m experiments.mjx_paper_preset humanoid --seeds 10 [--iterations K] [--out DIR]
    python -m experiments.mjx_paper_preset --plot DIR [--with LABEL=CURVES.npz ...]

Prints, per policy, the final return (ppo_jax.io.results.final_return: per seed, the mean episode
return of the last FINAL_WINDOW = 10 iterations) with a 95% interval, wall, compile and run time and
steps/s, and writes `mjx_paper_preset.json` and the per-seed curves `curves_<policy>.npz` to DIR.
Needs only jax, flax, optax, distrax and brax (no matplotlib or tqdm, so that it runs on a bare GPU
image). `--plot DIR` draws, on a machine with matplotlib, the training and deterministic-eval return
curves (mean over seeds, 95% t-band) of every `curves_<policy>.npz` in DIR, and of any other run's
curves given with `--with` (e.g. a policy run in another call, or the metrics of a `ppo-jax
experiment` folder), to DIR/returns.png and .svg.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from experiments.bandit_plots import POLICY_COLORS, band, pyplot, save
from ppo_jax.core.config import PRESETS
from ppo_jax.io.plotting import drawn

STEPS_PER_ITERATION = PRESETS["paper"]["batch_size"]  # env steps per seed per iteration
FINAL_WINDOW = 10  # iterations the final return averages: MuJoCo training returns are noisy from one to the next


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", nargs="?")
    parser.add_argument("--plot", metavar="DIR", help="draw the curves in DIR instead of training")
    parser.add_argument("--with", dest="extra", action="append", default=[], metavar="LABEL=CURVES.npz")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--iterations", type=int)
    parser.add_argument("--policies", default="beta,gaussian")
    parser.add_argument("--objective", default="clip")
    parser.add_argument("--out", default=".")
    args = parser.parse_args(argv)
    if args.plot:
        return plot(Path(args.plot), args.extra, parser)
    if args.env is None:
        parser.error("an env is needed (or --plot DIR)")
    # deferred: the arguments are checked before JAX (seconds to import) is; --plot needs none of it
    from ppo_jax.core.config import ConfigError, comma_list

    try:
        policies = comma_list(
            args.policies, f"--policies {args.policies!r}", "distinct policy families, e.g. beta,gaussian"
        )
    except ConfigError as err:
        parser.error(str(err))

    # deferred: as above
    import jax

    import envs
    from ppo_jax.io.atomic import write_json
    from ppo_jax.io.results import final_return, with_bin_edges
    from ppo_jax.io.stats import mean_ci
    from ppo_jax.run.options import RunOptions
    from ppo_jax.run.runner import run_seeds
    from ppo_jax.run.runtime import configure_runtime

    configure_runtime()
    # SIGTERM (e.g. `timeout`) stops the run at the end of the chunk in flight; what was done is reported.
    received: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: received.append(signum))
    spec = envs.get_spec(args.env)
    env = envs.make(args.env)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {
        "env": args.env,
        "device": str(jax.devices()[0].device_kind),
        "jax_version": jax.__version__,
        "seeds": args.seeds,
        "runs": [],
    }
    for policy in policies:
        config = spec.default_config("paper").replace(policy=policy, objective=args.objective)
        if args.iterations:
            config = config.replace(iterations=args.iterations)
        start = time.perf_counter()

        def progress(done, metrics, policy=policy, start=start):
            if metrics is not None and "eval_return" in metrics and np.isfinite(metrics["eval_return"][:, -1]).all():
                ret, ev = metrics["episode_return"][:, -1], metrics["eval_return"][:, -1]
                print(
                    f"  {policy} it {done}/{config.iterations} return {ret.mean():.1f} eval {ev.mean():.1f} "
                    f"(t={time.perf_counter() - start:.0f}s)",
                    flush=True,
                )

        if received:
            break
        options = RunOptions(progress=progress, should_stop=lambda: bool(received))
        result = run_seeds(config, env, range(args.seeds), options=options)
        wall = time.perf_counter() - start
        final = final_return(result.metrics, FINAL_WINDOW)
        row = {
            "policy": policy,
            "objective": args.objective,
            "iterations": config.iterations,
            "iterations_done": result.done,
            "completed": result.completed,
            "final_eval_return": (
                result.metrics["eval_return"][:, -1].tolist() if "eval_return" in result.metrics else None
            ),
            "env_steps_per_seed": config.env_steps,
            "final_return": final.tolist(),
            "final_return_mean_ci95": list(mean_ci(final)),
            "final_return_window": FINAL_WINDOW,
            "wall_seconds": wall,
            **result.timing(),
        }
        report["runs"].append(row)
        np.savez_compressed(out / f"curves_{policy}.npz", **with_bin_edges(result.metrics))
        m, lo, hi = row["final_return_mean_ci95"]
        if not result.completed:
            print(f"stopped by SIGTERM at iteration {result.done} of {config.iterations}", flush=True)
        print(
            f"{args.env} {policy}/{args.objective}: final return {m:.1f} [{lo:.1f}, {hi:.1f}] over "
            f"{args.seeds} seeds; wall {wall:.0f}s, compile {result.compile_seconds:.0f}s, "
            f"{result.steps_per_second:,.0f} steps/s",
            flush=True,
        )
    write_json(out / "mjx_paper_preset.json", report)
    return 0


def plot(out: Path, extra: list[str], parser: argparse.ArgumentParser) -> int:
    curves = {path.stem.removeprefix("curves_"): path for path in sorted(out.glob("curves_*.npz"))}
    for item in extra:
        label, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            parser.error(f"--with {item!r} is invalid; allowed: LABEL=PATH of an existing .npz of metrics")
        curves[label] = Path(path)
    if not curves:
        parser.error(f"--plot {str(out)!r} holds no curves_<policy>.npz; allowed: an --out folder of this script")
    report = out / "mjx_paper_preset.json"
    # The task's name: from this script's report, else from a `ppo-jax train` run folder's config.json.
    sources = [report] + [path.parent / "config.json" for path in curves.values()]
    env = next((json.loads(f.read_text()).get("env", "") for f in sources if f.is_file()), "")
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for label, path in curves.items():
        with np.load(path) as data:
            metrics = {k: data[k] for k in data.files}
        color = POLICY_COLORS.get(label.split(" ")[0].lower())
        steps = np.arange(1, metrics["episode_return"].shape[1] + 1) * STEPS_PER_ITERATION
        band(axes[0], steps, drawn("episode_return", metrics), label, color)
        evaluated = np.all(np.isfinite(metrics["eval_return"]), axis=0)
        band(axes[1], steps[evaluated], metrics["eval_return"][:, evaluated], label, color)
    axes[0].set(xlabel="environment steps per seed", ylabel="episode return", title=f"{env}: training episodes")
    axes[1].set(xlabel="environment steps per seed", title=f"{env}: deterministic evaluation")
    for ax in axes:
        ax.legend(frameon=False, fontsize=8)
    save(fig, out / "returns.png")
    print(f"wrote {out / 'returns.png'} (and .svg)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""failure-discrete: failure mode 3, PPO on the n-armed bandit; P(converge to the optimal arm) against n, per objective.

Set-up (the paper's failure mode 3): softmax x clip / kl-forward / kl-reverse;
n = 10, 20, ..., 100 arms; 50 iterations of 32 samples, 1 minibatch, 10 epochs, lr 0.1; 20 seeds.
A run converged if p(optimal arm) >= 0.95 after the last iteration, and is stuck if its mass on the
~0.5 arms is >= 0.95. All arm counts of one objective run in one program (the arms are padded to
the largest n and the absent ones masked), so the whole sweep compiles three programs.

`--set env.num_actions=N` runs that one n instead of the sweep; `--set lr=0.001` etc. change the
PPO config of every run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.bandit_plots import OBJECTIVE_COLORS, band, pyplot, rate_band, save
from ppo_jax.core.config import ConfigError
from ppo_jax.io.stats import wilson_ci
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.report import Claim, fmt_ci
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult
from ppo_jax.study.values import final_values

NAME = "failure-discrete"
KIND = "bandit"
DESCRIPTION = (
    "Failure mode 3: on a bandit with one optimal arm (1.0), ~n/2 arms near 0.5 and the rest near 0, "
    "PPO with clipping gets stuck on the 0.5-arms more often as n grows; the KL penalties converge."
)
OBJECTIVES = ("clip", "kl-forward", "kl-reverse")
ARM_COUNTS = tuple(range(10, 101, 10))
QUICK_ARM_COUNTS = (10, 100)
# P(converge) at n = 100, lr 0.1 from the authors' code (the report marks such numbers "ref").
PAPER_AT_100 = {"clip": 0.50, "kl-forward": 0.80, "kl-reverse": 1.0}


def plan(options: Options) -> Sweep:
    sets = dict(options.env_sets)
    if "num_actions" in sets:
        try:
            counts: tuple[int, ...] = (int(sets.pop("num_actions")),)
        except ValueError:
            raise ConfigError(
                f"env.num_actions={options.env_sets['num_actions']!r} has the wrong type; allowed: an integer >= 2"
            ) from None
        swept = ("objective", "policy")
    else:
        counts = QUICK_ARM_COUNTS if options.quick else ARM_COUNTS
        swept = ("objective", "policy", "env.num_actions")
    options = Options(options.seeds, options.quick, options.config_sets, sets, options.tasks)
    seeds = seeds_of(options, default=20, quick=20)
    configurations = []
    for objective in OBJECTIVES:
        for n in counts:
            config, env_params = configure(
                "discrete-bandit", options, swept, {"objective": objective}, {"num_actions": n}
            )
            configurations.append(
                Configuration(
                    f"{objective}_n{n}",
                    {"objective": objective, "policy": "softmax", "num_actions": n},
                    "discrete-bandit",
                    env_params,
                    config,
                    seeds,
                )
            )
    return Sweep(NAME, tuple(configurations))


def _rates(result: SweepResult, objective: str, flag: str) -> tuple[list[int], list[np.ndarray]]:
    confs = sorted(result.select(objective=objective), key=lambda c: c.labels["num_actions"])
    return ([c.labels["num_actions"] for c in confs], [final_values(result.metrics[c.name], 1)[flag] for c in confs])


def claims(result: SweepResult) -> list[Claim]:
    first = result.sweep.configurations[0].config
    counts = sorted({c.labels["num_actions"] for c in result.sweep.configurations})
    out = []

    def rate(objective: str, n: int, flag: str = "converged") -> tuple[float, float, float, int]:
        (c,) = result.select(objective=objective, num_actions=n)
        f = final_values(result.metrics[c.name], 1)[flag]
        r, low, high = wilson_ci(int(f.sum()), len(f))
        return r, low, high, len(f)

    def compare(
        what: str, paper: float, objective: str, n: int, flag: str = "converged", note: str = "", source: str = "ref"
    ) -> Claim:
        r, low, high, k = rate(objective, n, flag)
        return Claim(
            what,
            f"{paper:.2f} ({source})",
            f"{fmt_ci(r, (low, high))} ({round(r * k)}/{k})",
            low <= paper <= high,
            "paper inside the Wilson 95% CI",
            note,
        )

    default_lr = abs(first.lr - 0.1) < 1e-12 and first.iterations == 50
    if default_lr and 100 in counts:
        for objective in OBJECTIVES:
            out.append(
                compare(
                    f"P(converge), n = 100, {objective}",
                    PAPER_AT_100[objective],
                    objective,
                    100,
                    note=(
                        "With 32 samples a batch and 100 arms the optimal arm is drawn about "
                        "0.3 times per iteration at first; a run whose first draws miss it "
                        "concentrates on a 0.5-arm before it is seen. 20 seeds give a CI of "
                        "about +-0.2, so the paper's own 20-seed figure is as uncertain."
                    ),
                )
            )
        out.append(compare("P(stuck on the 0.5-arms), n = 100, clip", 0.5, "clip", 100, flag="stuck"))
    if default_lr and len(counts) > 1:
        lo_n, hi_n = counts[0], counts[-1]
        r_lo, r_hi = rate("clip", lo_n)[0], rate("clip", hi_n)[0]
        out.append(
            Claim(
                f"clip's P(converge) falls with n ({lo_n} -> {hi_n})",
                "falls (ref: ~1.0 -> 0.50)",
                f"{r_lo:.2f} -> {r_hi:.2f}",
                r_hi < r_lo,
                "lower at the largest n",
            )
        )
        rev = [rate("kl-reverse", n) for n in counts]
        worst = min(range(len(counts)), key=lambda i: rev[i][0])
        r, low, high, k = rev[worst]
        out.append(
            Claim(
                "kl-reverse converges at every n",
                "1.0 at every n",
                f"lowest {fmt_ci(r, (low, high))} at n = {counts[worst]}",
                high >= 0.999,
                "1.0 inside the Wilson 95% CI at every n",
                "The paper's 1.0 is 20/20 at each n; a rate of 19/20 has a CI that just excludes 1.0.",
            )
        )
    if abs(first.lr - 0.001) < 1e-12 and 100 in counts:
        p_clip = np.mean(
            final_values(result.metrics[result.select(objective="clip", num_actions=100)[0].name], 1)["p_optimal"]
        )
        note = (
            f"At lr 0.001 the policy has not concentrated within {first.iterations} iterations (mean p(optimal) "
            f"{p_clip:.2f} for clip), so no run reaches p >= 0.95; the paper does not state the run length it "
            "used for this claim."
        )
        out.append(compare("lr 0.001, n = 100: P(converge), clip", 0.85, "clip", 100, note=note, source="text"))
        out.append(
            compare("lr 0.001, n = 100: P(converge), kl-reverse", 1.0, "kl-reverse", 100, note=note, source="text")
        )
    if counts == [1000]:
        out.append(compare("n = 1000: P(converge), clip (paper: < 0.1)", 0.05, "clip", 1000, source="text"))
        for objective in ("kl-forward", "kl-reverse"):
            out.append(compare(f"n = 1000: P(converge), {objective}", 0.30, objective, 1000, source="text"))
    if not out:
        for objective in OBJECTIVES:
            for n in counts:
                r, low, high, k = rate(objective, n)
                out.append(Claim(f"P(converge), n = {n}, {objective}", "-", fmt_ci(r, (low, high)), None))
    return out


def figures(result: SweepResult, out: Path) -> list[Path]:
    plt = pyplot()
    counts = sorted({c.labels["num_actions"] for c in result.sweep.configurations})
    config = result.sweep.configurations[0].config
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for objective in OBJECTIVES:
        color = OBJECTIVE_COLORS[objective]
        ns, converged = _rates(result, objective, "converged")
        rate_band(axes[0], ns, converged, objective, color)
        ns, stuck = _rates(result, objective, "stuck")
        rate_band(axes[1], ns, stuck, objective, color, marker="s")
        (largest,) = result.select(objective=objective, num_actions=counts[-1])
        p = result.metrics[largest.name]["p_optimal"]
        band(axes[2], np.arange(1, p.shape[1] + 1), p, objective, color)
    seeds = len(result.sweep.configurations[0].seeds)
    axes[0].set(
        xlabel="number of arms n",
        ylabel="share of runs converged\n(p(optimal) >= 0.95)",
        ylim=(-0.03, 1.03),
        title=f"converged after {config.iterations} iterations ({seeds} seeds, 95% Wilson band)",
    )
    axes[1].set(
        xlabel="number of arms n",
        ylabel="share of runs stuck\n(mass on 0.5-arms >= 0.95)",
        ylim=(-0.03, 1.03),
        title="stuck on the suboptimal 0.5-arms",
    )
    axes[2].set(
        xlabel="PPO iteration",
        ylabel="p(optimal arm)",
        ylim=(-0.03, 1.03),
        title=f"n = {counts[-1]}: mean and 95% CI over seeds",
    )
    for ax in axes:
        ax.legend(frameon=False, fontsize=8)
    fig.suptitle(
        f"Failure mode 3 (softmax, lr {config.lr:g}, batch {config.batch_size}, {config.epochs} epochs)", fontsize=10
    )
    return [save(fig, Path(out) / "failure_discrete.png")]

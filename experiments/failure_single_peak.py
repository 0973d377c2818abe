"""failure-single-peak: failure mode 1, a clipped Gaussian policy climbs onto a narrow reward peak, then drifts off.

Set-up (the paper's): reward 1 on (-1.0, -0.8), 0 elsewhere, noise N(0, 0.1^2), bounds [-1.5, 1.5];
Gaussian, Beta (near-uniform init) and discretized (31 bins, 0.1 apart) x clip / kl-forward /
kl-reverse; 100 iterations of 512 samples in 16 minibatches, 10 epochs, lr 0.1; 20 seeds. The
measured number is the mean reward of the last iteration's batch. `--quick`: Gaussian only, clip
and kl-reverse (two programs).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.bandit_plots import (
    OBJECTIVE_COLORS,
    band,
    heatmap,
    heatmap_label,
    mass_over_iterations,
    pyplot,
    reward_landscape,
    save,
)
from ppo_jax.io.stats import bootstrap_ci
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.report import Claim, fmt_ci
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult
from ppo_jax.study.values import final_values

NAME = "failure-single-peak"
KIND = "bandit"
DESCRIPTION = (
    "Failure mode 1: reward only on the narrow interval (-1.0, -0.8). A Gaussian policy with clipping "
    "climbs onto it, concentrates, then drifts off; the KL penalties or a Beta / discretized policy stay."
)
OBJECTIVES = ("clip", "kl-forward", "kl-reverse")
POLICIES = ("gaussian", "beta", "discretized")
# (policy, objective) -> the paper's final mean reward (ref: the authors' code) and the tolerance
# on |measured - paper| that counts as agreeing when the paper's number is outside the CI.
PAPER = {
    ("gaussian", "clip"): (0.01, 0.05),
    ("gaussian", "kl-forward"): (0.72, 0.15),
    ("gaussian", "kl-reverse"): (0.995, 0.1),
    **{("beta", o): (0.9, 0.1) for o in OBJECTIVES},
    **{("discretized", o): (1.0, 0.05) for o in OBJECTIVES},
}


def plan(options: Options) -> Sweep:
    seeds = seeds_of(options, default=20, quick=20)
    grid = (
        [("gaussian", "clip"), ("gaussian", "kl-reverse")]
        if options.quick
        else [(p, o) for p in POLICIES for o in OBJECTIVES]
    )
    configurations = []
    for policy, objective in grid:
        config, env_params = configure(
            "single-peak", options, ("objective", "policy"), {"objective": objective, "policy": policy}
        )
        configurations.append(
            Configuration(
                f"{objective}_{policy}",
                {"objective": objective, "policy": policy},
                "single-peak",
                env_params,
                config,
                seeds,
            )
        )
    return Sweep(NAME, tuple(configurations))


def seed_values(result: SweepResult, configuration: Configuration) -> dict[str, np.ndarray]:
    """The run's best mean reward over iterations and when it was reached: a run that climbed and
    then fell off has a high peak and a low final value."""
    reward = np.asarray(result.metrics[configuration.name]["reward"], np.float64)
    return {"peak_reward": reward.max(axis=1), "peak_iteration": reward.argmax(axis=1) + 1.0}


def claims(result: SweepResult) -> list[Claim]:
    out = []
    for c in result.sweep.configurations:
        policy, objective = c.labels["policy"], c.labels["objective"]
        paper, tol = PAPER[(policy, objective)]
        final = final_values(result.metrics[c.name], 1)["final_return"]
        mean, low, high = bootstrap_ci(final)
        agrees = low <= paper <= high or abs(mean - paper) <= tol
        note = ""
        if policy == "gaussian" and objective != "clip":
            note = (
                "A Gaussian under a KL penalty still drifts off the peak in some seeds (its score weights "
                "tail samples as under clipping); the seeds that drift pull the mean down, and which seeds "
                "drift depends on the noise draws, so 20 seeds spread widely."
            )
        out.append(
            Claim(
                f"final mean reward, {policy} / {objective}",
                f"{paper:g} (ref)",
                fmt_ci(mean, (low, high), 3),
                agrees,
                f"paper inside the bootstrap CI or within {tol:g}",
                note,
            )
        )
    gaussian_clip = result.select(policy="gaussian", objective="clip")
    if gaussian_clip:
        values = seed_values(result, gaussian_clip[0])
        peak = bootstrap_ci(values["peak_reward"])
        when = float(np.median(values["peak_iteration"]))
        out.append(
            Claim(
                "gaussian / clip first climbs onto the peak (best mean reward of a run, median iteration)",
                "climbs, drifts off after ~10 iterations",
                f"{fmt_ci(peak[0], peak[1:])} at iteration {when:.0f}",
                peak[0] >= 0.5 and when <= 30,
                "best reward >= 0.5 by iteration 30",
            )
        )
    return out


def figures(result: SweepResult, out: Path) -> list[Path]:
    plt = pyplot()
    first = result.sweep.configurations[0]
    env = first.make_env()
    low, high = env.low, env.high
    grid = np.linspace(low, high, 601)
    paths = []

    # The paper's figure: landscape, one run's policy density over iterations, mean reward with a band.
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), gridspec_kw={"width_ratios": [1, 1.4, 1.4]})
    reward_landscape(axes[0], env, grid, legend_loc="upper right")
    shown = result.select(policy="gaussian", objective="clip") or [first]
    c = shown[0]
    mass = mass_over_iterations(result.metrics[c.name], 0, c.labels["policy"], c.config, low, high)
    image = heatmap(
        axes[1],
        mass,
        low,
        high,
        f"policy, {c.labels['policy']} / {c.labels['objective']}, seed {c.seeds[0]} (mass beyond the bounds: at them)",
        peaks=(env.peak_low, env.peak_high),
    )
    fig.colorbar(image, ax=axes[1], label=heatmap_label(low, high))
    for c in result.select(policy="gaussian"):
        reward = result.metrics[c.name]["reward"]
        band(
            axes[2],
            np.arange(1, reward.shape[1] + 1),
            reward,
            c.labels["objective"],
            OBJECTIVE_COLORS[c.labels["objective"]],
        )
    axes[2].set(
        xlabel="PPO iteration",
        ylabel="mean reward of the batch",
        ylim=(-0.05, 1.1),
        title=f"Gaussian: mean and 95% CI over {len(first.seeds)} seeds",
    )
    axes[2].legend(frameon=False, fontsize=8)
    paths.append(save(fig, Path(out) / "single_peak.png"))

    # Every policy: one panel each, one line per objective.
    policies = [p for p in POLICIES if result.select(policy=p)]
    fig, axes = plt.subplots(2, len(policies), figsize=(4.6 * len(policies), 7), squeeze=False)
    for j, policy in enumerate(policies):
        ax = axes[0][j]
        for c in result.select(policy=policy):
            reward = result.metrics[c.name]["reward"]
            band(
                ax,
                np.arange(1, reward.shape[1] + 1),
                reward,
                c.labels["objective"],
                OBJECTIVE_COLORS[c.labels["objective"]],
            )
        ax.set(xlabel="PPO iteration", ylabel="mean reward of the batch", ylim=(-0.05, 1.1), title=policy)
        ax.legend(frameon=False, fontsize=8)
        c = (result.select(policy=policy, objective="clip") or result.select(policy=policy))[0]
        mass = mass_over_iterations(result.metrics[c.name], 0, policy, c.config, low, high)
        image = heatmap(
            axes[1][j],
            mass,
            low,
            high,
            f"{policy} / {c.labels['objective']}, seed {c.seeds[0]}",
            peaks=(env.peak_low, env.peak_high),
        )
        fig.colorbar(image, ax=axes[1][j], label=heatmap_label(low, high))
    fig.suptitle("Failure mode 1 by policy: mean reward (95% CI over seeds) and one run's policy density", fontsize=10)
    paths.append(save(fig, Path(out) / "single_peak_policies.png"))
    return paths

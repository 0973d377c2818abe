"""failure-double-peak: failure mode 2, a Gaussian started near a local peak settles there; a Beta finds the global one.

Set-up (the paper's): r(a) = 1.1 exp(-1.2 (a+2)^2) + 0.9 exp(-0.9 (a-1)^2) + N(0, 0.1^2) (`env.noise`;
the authors' code had none), bounds [-5, 5]; Gaussian N(0, 1) init vs Beta with pre-softplus -4
(alpha = beta ~ 1.018), clip; 100 iterations of 512 samples in 16 minibatches, 20 epochs, lr 0.1;
20 seeds. Measured: the policy's mean action and the batch's mean reward at iterations 10 and 100.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.bandit_plots import (
    POLICY_COLORS,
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

NAME = "failure-double-peak"
KIND = "bandit"
DESCRIPTION = (
    "Failure mode 2: two reward peaks, the global one (1.1 at a = -2) far from the Gaussian's initial "
    "N(0, 1), a local one (0.9 at a = +1) near it. The Gaussian goes to the local peak; a Beta starting "
    "near uniform on [-5, 5] finds the global one."
)
POLICIES = ("gaussian", "beta")
EARLY = 10  # the iteration at which the Gaussian has reached the local peak (then it may drift, as in mode 1)


def plan(options: Options) -> Sweep:
    seeds = seeds_of(options, default=20, quick=10)
    configurations = []
    for policy in POLICIES:
        config, env_params = configure(
            "double-peak", options, ("objective", "policy"), {"objective": "clip", "policy": policy}
        )
        configurations.append(
            Configuration(
                f"clip_{policy}", {"objective": "clip", "policy": policy}, "double-peak", env_params, config, seeds
            )
        )
    return Sweep(NAME, tuple(configurations))


def seed_values(result: SweepResult, configuration: Configuration) -> dict[str, np.ndarray]:
    m = result.metrics[configuration.name]
    early = min(EARLY, m["policy_mean"].shape[1]) - 1
    return {
        "policy_mean_early": np.asarray(m["policy_mean"][:, early], np.float64),
        "reward_early": np.asarray(m["reward"][:, early], np.float64),
        "final_policy_mean": np.asarray(m["policy_mean"][:, -1], np.float64),
    }


def claims(result: SweepResult) -> list[Claim]:
    out = []
    gaussian, beta = (result.select(policy=p)[0] for p in POLICIES)
    g, b = seed_values(result, gaussian), seed_values(result, beta)
    m = bootstrap_ci(g["policy_mean_early"])
    out.append(
        Claim(
            f"Gaussian goes to the local peak a = +1 (policy mean, iteration {EARLY})",
            "a ~ 1",
            fmt_ci(m[0], m[1:]),
            abs(m[0] - 1.0) <= 0.3,
            "within 0.3 of a = 1",
        )
    )
    r = bootstrap_ci(g["reward_early"])
    out.append(
        Claim(
            f"Gaussian's reward there (iteration {EARLY})",
            "~0.9",
            fmt_ci(r[0], r[1:]),
            abs(r[0] - 0.9) <= 0.15,
            "within 0.15",
        )
    )
    final = bootstrap_ci(result.metrics[gaussian.name]["reward"][:, -1])
    out.append(
        Claim(
            "Gaussian's reward at the last iteration",
            "~0.9 (stays at the local peak)",
            fmt_ci(final[0], final[1:]),
            abs(final[0] - 0.9) <= 0.15,
            "within 0.15",
            "Once concentrated on the local peak, the Gaussian with clipping drifts off it as in failure "
            "mode 1 (its standard deviation shrinks and tail samples throw it away); the paper's figure "
            "shows the early phase. The noiseless variant of the authors' code (--set env.noise=0) "
            "drifts less.",
        )
    )
    m = bootstrap_ci(b["final_policy_mean"])
    out.append(
        Claim(
            "Beta finds the global peak a = -2 (policy mean, last iteration)",
            "a ~ -2",
            fmt_ci(m[0], m[1:]),
            abs(m[0] + 2.0) <= 0.3,
            "within 0.3 of a = -2",
        )
    )
    r = bootstrap_ci(result.metrics[beta.name]["reward"][:, -1])
    out.append(
        Claim(
            "Beta's reward at the last iteration", "~1.1", fmt_ci(r[0], r[1:], 3), abs(r[0] - 1.1) <= 0.1, "within 0.1"
        )
    )
    return out


def figures(result: SweepResult, out: Path) -> list[Path]:
    plt = pyplot()
    first = result.sweep.configurations[0]
    env = first.make_env()
    low, high = env.low, env.high
    grid = np.linspace(low, high, 801)
    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8), gridspec_kw={"width_ratios": [1, 1.3, 1.3, 1.3]})
    reward_landscape(axes[0], env, grid)
    for ax, policy in zip(axes[1:3], POLICIES):
        c = result.select(policy=policy)[0]
        mass = mass_over_iterations(result.metrics[c.name], 0, policy, c.config, low, high)
        image = heatmap(ax, mass, low, high, f"policy, {policy} / clip, seed {c.seeds[0]}", peaks=(-2.0, 1.0))
        fig.colorbar(image, ax=ax, label=heatmap_label(low, high))
    for policy in POLICIES:
        c = result.select(policy=policy)[0]
        reward = result.metrics[c.name]["reward"]
        band(axes[3], np.arange(1, reward.shape[1] + 1), reward, policy, POLICY_COLORS[policy])
    axes[3].set(
        xlabel="PPO iteration",
        ylabel="mean reward of the batch",
        title=f"mean and 95% CI over {len(first.seeds)} seeds",
    )
    axes[3].legend(frameon=False, fontsize=8)
    return [save(fig, Path(out) / "double_peak.png")]

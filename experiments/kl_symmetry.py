"""kl-symmetry: KL(old || new) against KL(new || old) after every update; the paper finds them nearly equal.

Set-up: clip (the objective that constrains neither KL), 20 seeds, the paper's bandit set-ups:
single-peak with a Gaussian and with a Beta policy, and the 100-armed discrete bandit. Both KLs
are the closed-form per-state KLs of the policy before and after each iteration's update. Measured:
the Pearson correlation of the two KLs' logarithms over all (seed, iteration) pairs, per
configuration: the figure's log-log axes. The KLs span many orders of magnitude (a clipped
Gaussian that drifts to the action bounds shrinks its std until one update's KL reaches 1e13), so
the correlation of the raw values is that of the few largest pairs; the report gives it beside.
(The paper measures it on MuJoCo; the MJX experiments' results hold the same two metrics.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.registry import Options, configure, seeds_of
from experiments.report import Claim
from experiments.sweep import Configuration, Sweep, SweepResult
from ppo_jax.io.stats import bootstrap_ci

NAME = "kl-symmetry"
KIND = "bandit"
DESCRIPTION = (
    "KL(pi_old || pi_new) and KL(pi_new || pi_old), recorded after every update, are nearly equal "
    "(correlation ~1), so the two KL penalties differ little in practice."
)
SETUPS = (("single-peak", "gaussian"), ("single-peak", "beta"), ("discrete-bandit", "softmax"))


def plan(options: Options) -> Sweep:
    seeds = seeds_of(options, default=20, quick=5)
    configurations = []
    for env_name, policy in SETUPS:
        config, env_params = configure(
            env_name, options, ("objective", "policy"), {"objective": "clip", "policy": policy}
        )
        configurations.append(
            Configuration(
                f"{env_name}_{policy}",
                {"env": env_name, "policy": policy, "objective": "clip"},
                env_name,
                env_params,
                config,
                seeds,
            )
        )
    return Sweep(NAME, tuple(configurations))


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    keep = np.isfinite(x) & np.isfinite(y)
    return float(np.corrcoef(x[keep], y[keep])[0, 1])


def log_pearson(x: np.ndarray, y: np.ndarray) -> float:
    """The Pearson correlation of log x and log y over the pairs where both are positive and finite."""
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    keep = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    return pearson(np.log(x[keep]), np.log(y[keep]))


def seed_values(result: SweepResult, configuration: Configuration) -> dict[str, np.ndarray]:
    m = result.metrics[configuration.name]
    forward, reverse = np.asarray(m["kl_old_new"]), np.asarray(m["kl_new_old"])
    return {
        "kl_correlation": np.array([log_pearson(forward[s], reverse[s]) for s in range(forward.shape[0])]),
        "kl_ratio_median": np.median(reverse / np.maximum(forward, 1e-12), axis=1),
    }


def claims(result: SweepResult) -> list[Claim]:
    out = []
    for c in result.sweep.configurations:
        m = result.metrics[c.name]
        pooled = log_pearson(m["kl_old_new"], m["kl_new_old"])
        raw = pearson(m["kl_old_new"], m["kl_new_old"])
        ratio = bootstrap_ci(seed_values(result, c)["kl_ratio_median"])
        out.append(
            Claim(
                f"corr(log KL(old||new), log KL(new||old)), {c.labels['env']} / {c.labels['policy']}",
                "~1 (MuJoCo)",
                f"{pooled:.3f} (all seeds x iterations; raw values {raw:.3f}); median ratio {ratio[0]:.2f}",
                pooled >= 0.9,
                "correlation of the logs >= 0.9",
            )
        )
    return out


def figures(result: SweepResult, out: Path) -> list[Path]:
    from experiments.bandit_plots import POLICY_COLORS, pyplot, save

    plt = pyplot()
    configurations = result.sweep.configurations
    fig, axes = plt.subplots(1, len(configurations), figsize=(4.4 * len(configurations), 4.0), squeeze=False)
    for ax, c in zip(axes[0], configurations):
        m = result.metrics[c.name]
        x, y = np.asarray(m["kl_old_new"]).ravel(), np.asarray(m["kl_new_old"]).ravel()
        keep = (x > 0) & (y > 0)
        ax.scatter(x[keep], y[keep], s=4, alpha=0.4, color=POLICY_COLORS.get(c.labels["policy"]), lw=0)
        lo, hi = min(x[keep].min(), y[keep].min()), max(x[keep].max(), y[keep].max())
        ax.plot([lo, hi], [lo, hi], color="black", lw=0.8, ls="--", label="KL(old||new) = KL(new||old)")
        ax.set(
            xscale="log",
            yscale="log",
            xlabel="KL(pi_old || pi_new)",
            ylabel="KL(pi_new || pi_old)",
            title=f"{c.labels['env']} / {c.labels['policy']}: r(log) = {log_pearson(x, y):.3f}",
        )
        ax.legend(frameon=False, fontsize=8, loc="upper left")
    fig.suptitle(
        f"KL in both directions after each update ({len(configurations[0].seeds)} seeds x every iteration, clip)",
        fontsize=10,
    )
    return [save(fig, Path(out) / "kl_symmetry.png")]

"""kl-symmetry: KL(old || new) against KL(new || old) after every update; the paper finds them nearly equal.

Set-up: clip (the objective that constrains neither KL), 20 seeds, the paper's bandit set-ups:
single-peak with a Gaussian and with a Beta policy, and the 100-armed discrete bandit. Both KLs
are the closed-form per-state KLs of the policy before and after each iteration's update. Measured:
the Pearson correlation of the two KLs' logarithms over all (seed, iteration) pairs, per
configuration: the figure's log-log axes. The KLs span many orders of magnitude (a clipped
Gaussian that drifts to the action bounds shrinks its std until one update's KL reaches 1e13), so
the correlation of the raw values is that of the few largest pairs; the report gives it beside.
The paper measures it on MuJoCo: the mujoco-appendix experiment reports the same claims on its
clip runs (Gaussian and Beta) of each task, one figure panel per task with both policies.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.bandit_plots import POLICY_COLORS, pyplot, save
from ppo_jax.io.stats import bootstrap_ci
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.report import Claim
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult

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


def where(c: Configuration) -> str:
    """What a configuration measured on: its task (MJX) or bandit, and its policy."""
    return f"{c.labels.get('task', c.labels.get('env'))} / {c.labels['policy']}"


def claims(result: SweepResult) -> list[Claim]:
    out = []
    for c in result.sweep.configurations:
        m = result.metrics[c.name]
        what = f"corr(log KL(old||new), log KL(new||old)), {where(c)}"
        if "kl_old_new" not in m:  # results written before the run logged both KLs
            out.append(Claim(what, "~1 (MuJoCo)", "not measured: the run logged no KLs", None))
            continue
        pooled = log_pearson(m["kl_old_new"], m["kl_new_old"])
        raw = pearson(m["kl_old_new"], m["kl_new_old"])
        ratio = bootstrap_ci(seed_values(result, c)["kl_ratio_median"])
        out.append(
            Claim(
                what,
                "~1 (MuJoCo)",
                f"{pooled:.3f} (all seeds x iterations; raw values {raw:.3f}); median ratio {ratio[0]:.2f}",
                pooled >= 0.9,
                "correlation of the logs >= 0.9",
            )
        )
    if any("task" in c.labels for c in result.sweep.configurations):  # MuJoCo: how many pairs agree
        measured = [c.agrees for c in out if c.agrees is not None]
        agree = sum(measured)
        out.append(
            Claim(
                "corr(log KL(old||new), log KL(new||old)), task / policy pairs with >= 0.9",
                "~1 on the MuJoCo tasks",
                f"{agree} of {len(measured)}",
                agree > len(measured) / 2 if measured else None,
                "agrees if more than half of the pairs measured agree",
            )
        )
    return out


def panels(result: SweepResult) -> dict[str, list[Configuration]]:
    """Figure panel -> its configurations: one per task, with each policy (MJX), or one per bandit
    configuration."""
    out: dict[str, list[Configuration]] = {}
    for c in result.sweep.configurations:
        out.setdefault(c.labels.get("task", c.name), []).append(c)
    return out


def figures(result: SweepResult, out: Path) -> list[Path]:
    from matplotlib.ticker import NullFormatter  # optional: matplotlib draws the figures

    plt = pyplot()
    grouped = {
        panel: [c for c in configurations if "kl_old_new" in result.metrics[c.name]]
        for panel, configurations in panels(result).items()
    }
    grouped = {panel: configurations for panel, configurations in grouped.items() if configurations}
    if not grouped:
        return []
    cols = min(4, len(grouped))
    rows = -(-len(grouped) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 4.0 * rows), squeeze=False)
    for ax, (panel, configurations) in zip(axes.ravel(), grouped.items()):
        lo, hi = np.inf, -np.inf
        for c in configurations:
            m = result.metrics[c.name]
            x, y = np.asarray(m["kl_old_new"]).ravel(), np.asarray(m["kl_new_old"]).ravel()
            keep = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
            r = f"r(log) = {log_pearson(x, y):.3f}"
            label = f"{c.labels['policy']}: {r}" if len(configurations) > 1 else None
            # Rasterized: as vectors, the appendix's 16 clouds of ~5,000 points each made an 8.6 MB SVG.
            color = POLICY_COLORS.get(c.labels["policy"])
            ax.scatter(x[keep], y[keep], s=4, alpha=0.4, color=color, lw=0, label=label, rasterized=True)
            lo, hi = min(lo, x[keep].min(), y[keep].min()), max(hi, x[keep].max(), y[keep].max())
        ax.plot([lo, hi], [lo, hi], color="black", lw=0.8, ls="--", label="KL(old||new) = KL(new||old)")
        title = panel if len(configurations) > 1 else f"{where(configurations[0])}: {r}"
        ax.set(xscale="log", yscale="log", xlabel="KL(pi_old || pi_new)", ylabel="KL(pi_new || pi_old)", title=title)
        for axis in (ax.xaxis, ax.yaxis):  # a range under a decade labels its minor ticks, which overlap
            axis.set_minor_formatter(NullFormatter())
        ax.legend(frameon=False, fontsize=8, loc="upper left", markerscale=3)
    for ax in axes.ravel()[len(grouped) :]:
        ax.axis("off")
    seeds = len(result.sweep.configurations[0].seeds)
    fig.suptitle(f"KL in both directions after each update ({seeds} seeds x every iteration, clip)", fontsize=10)
    return [save(fig, Path(out) / "kl_symmetry.png")]

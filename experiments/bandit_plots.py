"""Drawing the bandit experiments: reward landscapes, policy-density heat maps, curves with bands over seeds.

Densities are computed on the host from the tabular policy's parameters that every run records
per iteration (`policy/loc`, `policy/log_scale` or `policy/scale_raw`; `policy/alpha_raw`,
`policy/beta_raw`; `policy/logits`), with the initial policy (iteration 0) prepended from the config.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import special, stats

from ppo_jax.io.plotting import pyplot, save_figure  # noqa: F401  (pyplot re-exported: the figures draw with it)
from ppo_jax.io.stats import bootstrap_ci_along, wilson_ci

OBJECTIVE_COLORS = {"clip": "#d62728", "kl-forward": "#1f77b4", "kl-reverse": "#2ca02c", "none": "#7f7f7f"}
POLICY_COLORS = {"gaussian": "#d62728", "beta": "#2ca02c", "discretized": "#9467bd", "softmax": "#1f77b4"}


def save(fig: Any, path: Path) -> Path:
    return save_figure(fig, path)


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def mass_over_iterations(
    metrics: Mapping[str, np.ndarray], seed: int, policy: str, config: Any, low: float, high: float, cells: int = 120
) -> np.ndarray:
    """[iterations + 1, cells]: the policy's probability mass in each of `cells` equal cells of
    [low, high], iteration 0 (the initial policy) first. A Gaussian's mass beyond the bounds is put
    in the end cells, since the environment clips its actions there (a tanh-squashed one has none
    beyond them); a concentrated policy stays visible however narrow it is (a density sampled on a
    grid would miss it)."""
    edges = np.linspace(low, high, cells + 1)
    if policy == "gaussian":
        loc = np.concatenate([[0.0], metrics["policy/loc"][seed, :, 0]])
        softplus = config.gaussian_scale == "softplus"
        raw = np.concatenate([[0.0], metrics["policy/scale_raw" if softplus else "policy/log_scale"][seed, :, 0]])
        scale = _softplus(raw) + 1e-3 if softplus else np.exp(raw)
        points = edges
        if config.tanh_squash:  # P(a <= e) = P(u <= atanh of e's place in [-1, 1]), -inf/inf at the ends
            with np.errstate(divide="ignore"):
                points = np.arctanh(np.clip(2.0 * (edges - low) / (high - low) - 1.0, -1.0, 1.0))
        cdf = stats.norm.cdf(points[None, :], loc[:, None], scale[:, None])
    elif policy == "beta":
        raw0 = config.beta_bias_init
        alpha = _softplus(np.concatenate([[raw0], metrics["policy/alpha_raw"][seed, :, 0]])) + 1.0
        beta = _softplus(np.concatenate([[raw0], metrics["policy/beta_raw"][seed, :, 0]])) + 1.0
        cdf = stats.beta.cdf((edges[None, :] - low) / (high - low), alpha[:, None], beta[:, None])
    elif policy == "discretized":
        logits = metrics["policy/logits"][seed, :, 0, :]
        bins = logits.shape[-1]
        probs = np.concatenate([np.full((1, bins), 1.0 / bins), special.softmax(logits, axis=-1)])
        cell = np.clip(((np.linspace(low, high, bins) - low) / (high - low) * cells).astype(int), 0, cells - 1)
        mass = np.zeros((probs.shape[0], cells))
        np.add.at(mass, (slice(None), cell), probs)  # each grid point's mass into the cell it falls in
        return mass
    else:
        raise ValueError(f"no action distribution for policy {policy!r}")
    mass = np.diff(cdf, axis=1)
    mass[:, 0] += cdf[:, 0]
    mass[:, -1] += 1.0 - cdf[:, -1]
    return mass


def reward_landscape(ax: Any, env: Any, grid: np.ndarray, legend_loc: str = "best") -> None:
    """A continuous bandit's mean reward over the action `grid`, with a band of +- the noise std."""
    mean_reward = np.asarray(env.mean_reward(grid[:, None]))
    ax.plot(grid, mean_reward, color="black", lw=1.4, label="mean reward")
    label = f"+- noise std ({env.noise:g})"
    ax.fill_between(grid, mean_reward - env.noise, mean_reward + env.noise, color="gray", alpha=0.3, lw=0, label=label)
    ax.set(xlabel="action a", ylabel="reward", title="reward landscape")
    ax.legend(frameon=False, fontsize=8, loc=legend_loc)


def heatmap(ax: Any, mass: np.ndarray, low: float, high: float, title: str, peaks: Sequence[float] = ()) -> Any:
    """Iterations along x, actions along y; colour: probability mass per cell on a log scale (a
    concentrated policy and the mass it left behind are both visible)."""
    from matplotlib.colors import LogNorm  # optional: matplotlib draws the figures

    floor = 1e-4
    image = ax.imshow(
        np.clip(mass.T, floor, 1.0),
        origin="lower",
        aspect="auto",
        extent=(-0.5, mass.shape[0] - 0.5, low, high),
        cmap="magma",
        norm=LogNorm(vmin=floor, vmax=1.0),
    )
    for p in peaks:
        ax.axhline(p, color="white", lw=0.6, ls=":")
    ax.set_xlabel("PPO iteration")
    ax.set_ylabel("action a")
    ax.set_title(title, fontsize=9)
    ax.grid(False)
    return image


def heatmap_label(low: float, high: float, cells: int = 120) -> str:
    return f"probability per {(high - low) / cells:.2g}-wide cell"


def band(ax: Any, x: np.ndarray, values: np.ndarray, label: str, color: str | None = None) -> None:
    """Mean over seeds (axis 0) with its 95% percentile-bootstrap interval as a band (inside the
    seeds' range: a probability's band stays in [0, 1])."""
    mean, low, high = bootstrap_ci_along(values)
    (line,) = ax.plot(x, mean, label=f"{label} (n={values.shape[0]})", lw=1.6, color=color)
    ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)


def rate_band(
    ax: Any, x: Sequence[float], flags: Sequence[np.ndarray], label: str, color: str | None = None, marker: str = "o"
) -> None:
    """A rate per x (share of True among the seeds) with its Wilson 95% interval as a band."""
    ci = np.array([wilson_ci(int(np.sum(f)), len(f)) for f in flags])
    (line,) = ax.plot(x, ci[:, 0], marker=marker, lw=1.6, label=label, color=color)
    ax.fill_between(x, ci[:, 1], ci[:, 2], color=line.get_color(), alpha=0.15, lw=0)

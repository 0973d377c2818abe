"""Figures that read like a paper's: mean over seeds with a 95% band (the percentile bootstrap of
the mean, ppo_jax.io.stats.bootstrap_ci_along, which stays inside the seeds' range), one line per
configuration."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ppo_jax.io.atomic import atomic_write
from ppo_jax.io.stats import bootstrap_ci_along

LABELS = {
    "episode_return": "mean episode return",
    "p_optimal": "p(optimal arm)",
    "policy_mean": "policy mean",
    "kl_old_new": "KL(old || new)",
}


def pyplot():
    """matplotlib.pyplot for files (the Agg backend), with this project's figure style."""
    # optional: matplotlib, imported on the first figure (or by `preload`), not with the module
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    import matplotlib.pyplot as plt  # deferred: as above

    plt.rcParams.update(
        {
            "font.size": 10,
            "axes.spines.top": False,
            "axes.spines.right": False,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "figure.dpi": 120,
            # Step counts of 10^4 and more as a x10^k offset, so a narrow panel's ticks do not run together.
            "axes.formatter.limits": (-3, 4),
            "axes.formatter.use_mathtext": True,
        }
    )
    return plt


def preload() -> None:
    """Imports matplotlib ahead of the first figure, e.g. while a program compiles on another core."""
    pyplot()


def drawn(metric: str, data: Mapping[str, np.ndarray]) -> np.ndarray:
    """`data[metric]` [S, I] as a figure draws it: the episode return is NaN (not drawn) at the
    iterations before every seed has ended an episode, where the trainer reports its initial 0
    (an MJX task without termination ends its first episodes at the 1000-step limit)."""
    values = np.asarray(data[metric], dtype=np.float64)
    if metric == "episode_return" and "episodes" in data:
        started = np.all(np.cumsum(np.asarray(data["episodes"]), axis=1) > 0, axis=0)
        values = np.where(started[None, :], values, np.nan)
    return values


def plot_curves(
    runs: Sequence[tuple[str, Mapping[str, np.ndarray], int]],
    path: Path,
    metrics: Sequence[str] = ("episode_return",),
    title: str | None = None,
) -> Path:
    """One panel per metric; `runs` are (label, metrics [S, I], samples per iteration).

    Writes PNG and SVG beside each other; returns the PNG's path."""
    plt = pyplot()
    present = [m for m in metrics if any(m in r[1] for r in runs)]
    fig, axes = plt.subplots(1, len(present), figsize=(5.0 * len(present), 3.6), squeeze=False)
    for ax, metric in zip(axes[0], present):
        for label, data, batch in runs:
            if metric not in data:
                continue
            values = drawn(metric, data)
            steps = np.arange(1, values.shape[1] + 1) * batch
            mean, low, high = bootstrap_ci_along(values)
            (line,) = ax.plot(steps, mean, label=f"{label} (n={values.shape[0]})", lw=1.6)
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_xlabel("environment steps per seed")
        ax.set_ylabel(LABELS.get(metric, metric))
    axes[0][0].legend(frameon=False, fontsize=8)
    return save_figure(fig, path, title)


def save_figure(fig, path: Path, title: str | None = None) -> Path:
    """Lays `fig` out (under `title`, when given), writes `path` (PNG) and the same name with .svg,
    each atomically, and closes the figure; returns `path`. The SVG is the same bytes for the same
    figure (no date, fixed element ids), so a redrawn figure that did not change leaves no diff."""
    import matplotlib  # deferred: matplotlib, as in pyplot
    import matplotlib.pyplot as plt  # already imported by whoever drew `fig`

    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    atomic_write(path, lambda f: fig.savefig(f, format="png"), binary=True)
    with matplotlib.rc_context({"svg.hashsalt": "ppo-jax"}):
        svg = path.with_suffix(".svg")
        atomic_write(svg, lambda f: fig.savefig(f, format="svg", metadata={"Date": None}), binary=True)

    plt.close(fig)
    return path

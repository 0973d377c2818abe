"""The MuJoCo (MJX) experiments' shared set-up and figure: tasks x variants x seeds with the paper's preset.

Each MJX experiment names its variants (labels and the config changes that make them). The
paper's preset (ppo_jax.core.config.PRESETS["paper"]: 1M steps, 10 seeds) is the default; `--quick`
runs a tiny inverted pendulum (8-step episodes, 3 iterations of 32 samples, 2 seeds) that checks the
plumbing on a CPU, where MJX's programs are slow to compile. The final return of
a run is ppo_jax.io.results.final_return over the last FINAL_WINDOW = 10 iterations: training
returns, which the paper plots, are noisy from one iteration to the next.

Each experiment's claims are ppo_jax.study.tasks.compare_claims over the paper's eight tasks
(`PAPER_TASKS`).
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.registry import ENVS
from experiments.bandit_plots import pyplot, save
from ppo_jax.core.config import ConfigError
from ppo_jax.io.plotting import drawn
from ppo_jax.io.stats import mean_ci_along
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult
from ppo_jax.study.tasks import tasks_of

PAPER_TASKS = (
    "walker2d",
    "humanoid",
    "swimmer",
    "hopper",
    "halfcheetah",
    "inverted-pendulum",
    "reacher",
    "inverted-double-pendulum",
)
FINAL_WINDOW = 10
QUICK_TASK = "inverted-pendulum"
QUICK_ENV = {"episode_length": 8}
# No evaluation in quick mode: it would be one more MJX program to compile on the CPU. Episodes
# restart from the cached first start (reset_mode "first"), which keeps MJX's reset out of the
# training step, which then compiles markedly faster on a CPU; a quick run checks plumbing, not numbers.
QUICK_CONFIG = dict(
    iterations=3, batch_size=32, num_envs=4, minibatches=2, epochs=2, eval_envs=0, num_evals=1, reset_mode="first"
)
# Every MJX experiment evaluates once, after the last iteration, on 16 envs per seed: the paper's
# metric is the training return, and the report reads only the final evaluation (the mean over a
# seed's 16 deterministic episodes; its CI is over seeds). Evaluations cost up to 1000 sequential
# steps each (docs/mujoco.md, "What the appendix costs").
EVALUATION = dict(num_evals=1, eval_envs=16)
# The MJX solver's caps per task (env.solver_iterations, env.ls_iterations) in every MJX experiment
# of the paper's set-up, chosen by a measured check of time and learning (docs/mujoco.md,
# "Solver caps"); a task not named keeps brax's own settings. `--set env.KEY=...` overrides them,
# and --quick keeps brax's.
SOLVER_CAPS: dict[str, dict[str, int]] = {
    task: {"solver_iterations": 2, "ls_iterations": 8}
    for task in ("hopper", "inverted-double-pendulum", "walker2d", "swimmer")
}


def mjx_tasks() -> list[str]:
    """The registry's MJX tasks (those with presets), in its order."""
    return [t for t, spec in ENVS.items() if spec.presets]


def plan_tasks(
    name: str, options: Options, variants: Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]], swept: tuple[str, ...]
) -> Sweep:
    """tasks x variants; each variant is (labels, config changes). Validated, nothing compiled."""
    tasks = options.tasks or ((QUICK_TASK,) if options.quick else PAPER_TASKS)
    mjx = mjx_tasks()
    for task in tasks:
        if task not in mjx:
            raise ConfigError(f"--tasks {task!r} is not an MJX task; allowed: {', '.join(mjx)}")
    seeds = seeds_of(options, default=10, quick=2)
    configurations = []
    for task in tasks:
        for labels, changes in variants:
            quick = dict(QUICK_CONFIG) if options.quick else {}
            env = QUICK_ENV if options.quick else SOLVER_CAPS.get(task)
            config, env_params = configure(
                task, options, swept, {**EVALUATION, **quick, **changes}, env, preset="paper"
            )
            tag = "_".join(str(v) for v in labels.values())
            configurations.append(
                Configuration(f"{task}_{tag}", {"task": task, **labels}, task, env_params, config, seeds)
            )
    return Sweep(name, tuple(configurations), final_window=FINAL_WINDOW)


def figures_by_task(
    result: SweepResult, out: Path, label: str, filename: str, title: str, extra_metric: str | None = None
) -> list[Path]:
    """One panel per task: mean episode return over env steps, one line per value of `label`, with a
    95% t-band over seeds; `extra_metric` adds a second row (e.g. advantage_std)."""
    plt = pyplot()
    tasks = tasks_of(result)
    rows = 2 if extra_metric else 1
    cols = min(4, len(tasks))
    grid_rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows * grid_rows, cols, figsize=(4.2 * cols, 3.3 * rows * grid_rows), squeeze=False)
    for i, task in enumerate(tasks):
        r, col = divmod(i, cols)
        for row, metric in enumerate(["episode_return"] + ([extra_metric] if extra_metric else [])):
            ax = axes[r * rows + row][col]
            for c in result.select(task=task):
                values = drawn(metric, result.metrics[c.name])
                steps = np.arange(1, values.shape[1] + 1) * c.config.batch_size
                mean, low, high = mean_ci_along(values)
                (line,) = ax.plot(steps, mean, lw=1.4, label=f"{c.labels[label]} (n={values.shape[0]})")
                ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, lw=0)
            ax.set(
                title=task,
                xlabel="environment steps per seed",
                ylabel="mean episode return" if metric == "episode_return" else metric,
            )
            ax.legend(frameon=False, fontsize=7)
    for j in range(len(tasks), grid_rows * cols):
        r, col = divmod(j, cols)
        for row in range(rows):
            axes[r * rows + row][col].axis("off")
    # Wrapped to the figure's width (about 11 characters per inch at this size): one panel is narrow.
    fig.suptitle(textwrap.fill(title + " (mean and 95% CI over seeds)", int(11 * 4.2 * cols)), fontsize=10)
    return [save(fig, Path(out) / filename)]

"""beta-vs-gaussian: Beta against Gaussian policies on the MuJoCo tasks (MJX), clip, the paper's preset.

The paper: Beta does as well or better on most tasks; on Humanoid about 2x at 1M steps (its
figure: ~1500 against ~750). See experiments.mjx_sweep for the set-up, budget and `--quick`.
"""

from __future__ import annotations

from pathlib import Path

from experiments.mjx_sweep import PAPER_TASKS, figures_by_task, plan_tasks
from ppo_jax.study.experiment import Options
from ppo_jax.study.sweep import Sweep, SweepResult
from ppo_jax.study.tasks import AT_LEAST, BETTER, compare_claims

NAME = "beta-vs-gaussian"
KIND = "mjx"
DESCRIPTION = "MuJoCo on MJX: Beta vs Gaussian policy (clip, paper preset); Beta >= Gaussian on most tasks."
VARIANTS = [
    ({"policy": "beta"}, {"policy": "beta", "objective": "clip"}),
    ({"policy": "gaussian"}, {"policy": "gaussian", "objective": "clip"}),
]


def plan(options: Options) -> Sweep:
    return plan_tasks(NAME, options, VARIANTS, ("policy", "objective"))


def claims(result: SweepResult):
    return compare_claims(
        result,
        "policy",
        "beta",
        "gaussian",
        "Beta >= Gaussian on most tasks",
        AT_LEAST,
        # About 2x on Humanoid: a gain, not only "as well".
        {"humanoid": ("Beta ~1500 vs Gaussian ~750 at 1M steps (ref figure)", BETTER)},
        paper_tasks=PAPER_TASKS,
    )


def figures(result: SweepResult, out: Path):
    return figures_by_task(result, out, "policy", "beta_vs_gaussian.png", "Beta vs Gaussian, clip")

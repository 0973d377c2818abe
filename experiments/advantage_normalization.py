"""advantage-normalization: PPO with and without per-minibatch advantage normalisation (MJX, Gaussian, clip).

The paper: it helps on some tasks and hurts on others; the advantages' std (before normalising)
decays or grows depending on the task. The figure's second row shows that std. No direction is
checkable per task; across tasks the statement agrees once a task is resolved each way (on > off
on one, off > on on another), and differs only once all eight are measured and one way is ruled
out on each (experiments.mjx_sweep.some_each_way).
"""

from __future__ import annotations

from pathlib import Path

from experiments.mjx_sweep import PAPER_TASKS, figures_by_task, plan_tasks
from ppo_jax.study.experiment import Options
from ppo_jax.study.sweep import Sweep, SweepResult
from ppo_jax.study.tasks import EITHER, compare_claims

NAME = "advantage-normalization"
KIND = "mjx"
DESCRIPTION = "MuJoCo on MJX: advantage normalisation on vs off; helps some tasks, hurts others."
VARIANTS = [
    ({"normalized": "on"}, {"normalize_advantages": True}),
    ({"normalized": "off"}, {"normalize_advantages": False}),
]


def plan(options: Options) -> Sweep:
    return plan_tasks(NAME, options, VARIANTS, ("normalize_advantages",))


def claims(result: SweepResult):
    return compare_claims(
        result, "normalized", "on", "off", "helps some tasks, hurts others", EITHER, paper_tasks=PAPER_TASKS
    )


def figures(result: SweepResult, out: Path):
    return figures_by_task(
        result,
        out,
        "normalized",
        "advantage_normalization.png",
        "Advantage normalisation (Gaussian, clip)",
        extra_metric="advantage_std",
    )

"""advantage-normalization: PPO with and without per-minibatch advantage normalisation (MJX, Gaussian, clip).

The paper: it helps on some tasks and hurts on others; the advantages' std (before normalising)
decays or grows depending on the task. The figure's second row shows that std.
"""

from __future__ import annotations

from pathlib import Path

from experiments.mjx_sweep import compare_claims, figures_by_task, plan_tasks
from experiments.registry import Options
from experiments.sweep import Sweep, SweepResult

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
    return compare_claims(result, "normalized", "on", "off", "helps some tasks, hurts others")


def figures(result: SweepResult, out: Path):
    return figures_by_task(
        result,
        out,
        "normalized",
        "advantage_normalization.png",
        "Advantage normalisation (Gaussian, clip)",
        extra_metric="advantage_std",
    )

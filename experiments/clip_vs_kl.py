"""clip-vs-kl: with a Beta policy, the clipped objective against the KL penalty (reverse, beta 3) on MJX tasks.

The paper: KL-regularised PPO is comparable or better except on Humanoid. The KL runs use no
clipping (the paper sets eps to 1e8; here the KL objectives do not clip at all).
"""

from __future__ import annotations

from pathlib import Path

from experiments.mjx_sweep import PAPER_TASKS, figures_by_task, plan_tasks
from ppo_jax.study.experiment import Options
from ppo_jax.study.sweep import Sweep, SweepResult
from ppo_jax.study.tasks import AT_LEAST, WORSE, compare_claims

NAME = "clip-vs-kl"
KIND = "mjx"
DESCRIPTION = "MuJoCo on MJX, Beta policy: clip vs KL penalty (reverse); KL comparable or better except Humanoid."
VARIANTS = [
    ({"objective": "kl-reverse"}, {"policy": "beta", "objective": "kl-reverse"}),
    ({"objective": "clip"}, {"policy": "beta", "objective": "clip"}),
]


def plan(options: Options) -> Sweep:
    return plan_tasks(NAME, options, VARIANTS, ("policy", "objective"))


def claims(result: SweepResult):
    return compare_claims(
        result,
        "objective",
        "kl-reverse",
        "clip",
        "KL comparable or better, except Humanoid",
        AT_LEAST,
        {"humanoid": ("clip better (KL not tuned for Humanoid)", WORSE)},
        paper_tasks=PAPER_TASKS,
    )


def figures(result: SweepResult, out: Path):
    return figures_by_task(result, out, "objective", "clip_vs_kl.png", "Beta policy: clip vs KL (reverse)")

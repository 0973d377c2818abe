"""kl-direction: forward against reverse KL penalty, for Gaussian and Beta policies, on the MuJoCo tasks (MJX).

The paper: the direction makes little difference, with either policy.
"""

from __future__ import annotations

from pathlib import Path

from experiments.mjx_sweep import PAPER_TASKS, figures_by_task, plan_tasks
from ppo_jax.study.experiment import Options
from ppo_jax.study.sweep import Sweep, SweepResult
from ppo_jax.study.tasks import COMPARABLE, compare_claims

NAME = "kl-direction"
KIND = "mjx"
DESCRIPTION = "MuJoCo on MJX: KL(old||new) vs KL(new||old) penalty, Gaussian and Beta; little difference."
VARIANTS = [
    ({"variant": f"{policy}-{objective}"}, {"policy": policy, "objective": objective})
    for policy in ("gaussian", "beta")
    for objective in ("kl-forward", "kl-reverse")
]


def plan(options: Options) -> Sweep:
    return plan_tasks(NAME, options, VARIANTS, ("policy", "objective"))


def claims(result: SweepResult):
    return compare_claims(
        result,
        "variant",
        "gaussian-kl-reverse",
        "gaussian-kl-forward",
        "little difference",
        COMPARABLE,
        paper_tasks=PAPER_TASKS,
    ) + compare_claims(
        result,
        "variant",
        "beta-kl-reverse",
        "beta-kl-forward",
        "little difference",
        COMPARABLE,
        paper_tasks=PAPER_TASKS,
    )


def figures(result: SweepResult, out: Path):
    return figures_by_task(result, out, "variant", "kl_direction.png", "KL direction, Gaussian and Beta")

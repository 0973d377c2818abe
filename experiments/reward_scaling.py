"""reward-scaling: rewards over the running std of the discounted return, a constant scale, and none (MJX).

The paper: a constant scale does as well as the return-std scaling; scaling matters most on
Humanoid, Walker and Hopper. The paper does not state its constant; 0.1 is used here (MuJoCo's
per-step rewards of about 1-10 brought near the unit scale of the initial value network).
Checked: constant ~ return-std on every task; return-std > none (a gain) on the three tasks where
the paper says scaling matters most, and return-std >= none (no worse) on the others, where it
says less.

The paper's second figure, the distribution of normalised advantages over iterations 0, 10, ..., 100
with and without scaling, and its reading (scaling centres and smooths it on those three tasks,
which are the three where it changes the distribution most) are experiments.advantage_distribution's:
a figure of its own, two more kinds of claim and a section of report.md.
"""

from __future__ import annotations

from pathlib import Path

from experiments import advantage_distribution
from experiments.mjx_sweep import PAPER_TASKS, figures_by_task, plan_tasks
from ppo_jax.study.experiment import Options
from ppo_jax.study.sweep import Sweep, SweepResult
from ppo_jax.study.tasks import AT_LEAST, BETTER, COMPARABLE, compare_claims

NAME = "reward-scaling"
KIND = "mjx"
DESCRIPTION = "MuJoCo on MJX: return-std reward scaling vs a constant scale (0.1) vs none; constant matches return-std."
CONSTANT = 0.1
SCALING_MATTERS_MOST = ("humanoid", "walker2d", "hopper")
VARIANTS = [
    ({"scaling": "return-std"}, {"reward_scaling": "return-std"}),
    ({"scaling": "constant"}, {"reward_scaling": "constant", "reward_scale": CONSTANT}),
    ({"scaling": "none"}, {"reward_scaling": "none"}),
]


def plan(options: Options) -> Sweep:
    return plan_tasks(NAME, options, VARIANTS, ("reward_scaling", "reward_scale"))


def claims(result: SweepResult):
    helps = "scaling helps; most on " + ", ".join(SCALING_MATTERS_MOST)
    most = {task: ("scaling helps, most on this task", BETTER) for task in SCALING_MATTERS_MOST}
    return (
        compare_claims(
            result,
            "scaling",
            "constant",
            "return-std",
            "constant matches return-std",
            COMPARABLE,
            paper_tasks=PAPER_TASKS,
        )
        + compare_claims(result, "scaling", "return-std", "none", helps, AT_LEAST, most, paper_tasks=PAPER_TASKS)
        + advantage_distribution.claims(result, SCALING_MATTERS_MOST)
    )


def figures(result: SweepResult, out: Path):
    title = "Reward scaling (Gaussian, clip)"
    return figures_by_task(result, out, "scaling", "reward_scaling.png", title) + advantage_distribution.figure(
        result, out, title
    )


def report_sections(result: SweepResult, out: Path) -> str:
    """report.md's section on the advantage distributions (experiments.advantage_distribution)."""
    del out
    return advantage_distribution.report_section(result)

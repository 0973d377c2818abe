"""Experiment names -> their modules, each imported when asked for (`get`); what a module defines and the
options it takes: ppo_jax.study.experiment.

By name, not imported here: the command line's parser lists the names (`ppo-jax --help`, and every
command's bad input) without importing NumPy, SciPy and the experiments' modules.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from ppo_jax.core.config import ConfigError

EXPERIMENTS: dict[str, str] = {
    "failure-single-peak": "experiments.failure_single_peak",
    "failure-double-peak": "experiments.failure_double_peak",
    "failure-discrete": "experiments.failure_discrete",
    "score-weighting": "experiments.score_weighting",
    "kl-symmetry": "experiments.kl_symmetry",
    "beta-vs-gaussian": "experiments.beta_vs_gaussian",
    "clip-vs-kl": "experiments.clip_vs_kl",
    "kl-direction": "experiments.kl_direction",
    "reward-scaling": "experiments.reward_scaling",
    "advantage-normalization": "experiments.advantage_normalization",
    "mujoco-appendix": "experiments.mujoco_appendix",
    "reward-landscapes": "experiments.reward_landscapes",
    "range-considered": "experiments.range_considered",
}


def get(name: str) -> ModuleType:
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; allowed: {', '.join(EXPERIMENTS)}")
    return importlib.import_module(EXPERIMENTS[name])

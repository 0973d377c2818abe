"""range-considered: the paper's "range considered", one hyperparameter at a time, on the bandits and MuJoCo tasks.

The paper's hyperparameter table gives, beside each MuJoCo value, the range its authors considered
(clip ε 0.0-0.5, KL β 0.1-10, policy learning rate 1e-5 to 5e-4, policy epochs 1-40, minibatch
32-512) and says only that "the default values work well"; its failure-mode claims (clip fails on
the bandits, the KL penalties and Beta do not) are made at one setting each. This experiment sweeps
that range.

Bandits (without --tasks; the CPU part): the three failure modes exactly as failure-single-peak,
failure-double-peak and failure-discrete plan them (their `plan` builds the base configurations;
nothing is restated here): single peak (Gaussian, Beta, discretized), double peak (Gaussian, Beta)
and the 100-arm discrete bandit (softmax), each family under clip, kl-forward and kl-reverse (double
peak's module runs clip only; its KL configurations are its clip ones with the objective changed).
Around each base, ONE hyperparameter at a time takes each value of its axis, the others at the
failure mode's defaults (lr 0.1, ε 0.2, β 3; epochs 10, or 20 on the double peak); 20 seeds each.

Axes (AXES; every default is on its axis):
- clip ε: 0.05, 0.1, 0.2, 0.3, 0.5 (about log-spaced over the table's range). ε = 0 is left out:
  there the clipped term is the constant advantage, so every sample whose ratio has moved in its
  advantage's direction stops contributing after the first step of an epoch; that is another
  update rule, not a small trust region. 0.05 is a quarter of the default.
- KL β: 0.1, 0.3, 1, 3, 10 (half decades over the table's range).
- learning rate: 0.003, 0.01, 0.03, 0.1, 0.3, 1 (half decades). The table's 1e-5..5e-4 is the
  MuJoCo range of an MLP's Adam rate (default 3e-4); the bandits' tabular policies learn at 0.1
  (the paper's bandit rate, from its authors' code), so the same idea is applied around that
  default: from 30x below it (as 1e-5 is 30x below 3e-4) to 10x above it, where the failure modes
  may start or end. At 0.003 the discrete bandit's policy cannot concentrate within its 50
  iterations of 10 steps, so a "success" there would need a longer run, not another objective.
- epochs: 1, 3, 10, 20, 40 (the table's range, about log-spaced; both defaults on it).
ε is swept only under clip and β only under the KL objectives: the loss of the others does not read
it (ppo_jax.core.config.OBJECTIVE_READS; clip_eps sets only the clip_fraction metric there), so
their runs would repeat the default. The default point of each objective and family is one
configuration, shared by its axes.

Programs: ε, β, lr, the objective and the family are packed fields (ppo_jax.core.packing), so all
configurations of one failure mode with the same epochs share one compiled program: 5 per failure
mode (one per epochs value), 15 in all, 252 configurations and 5040 runs. `--quick` (a plumbing
check, seconds with a warm compilation cache): single peak with the Gaussian and the discrete
bandit, 4 seeds, two values per axis, 4 programs.

Outcome per configuration (the failure mode's own number): single and double peak, the final mean
reward (the last iteration's batch mean, failure-single-peak's and failure-double-peak's "final
mean reward": a bandit's episode is one step), mean over seeds with its 95% percentile-bootstrap
interval (ppo_jax.io.stats.bootstrap_ci); discrete, the share of seeds converged (p(optimal arm) >=
0.95 after the last iteration, failure-discrete's) with its Wilson 95% interval, and the share stuck
on the 0.5-arms beside it. The results folder keeps only the metrics these read (`KEPT_METRICS`).
A seed that diverges (non-finite parameters: the divergence guard stops its configuration, and the
others of its program run on) has its outcome read where it stopped, a non-finite reward as 0.
This rule was added after the first full run, in which three double-peak Gaussian configurations
diverged (kl-reverse at β 0.1 and at lr 1, clip at lr 1); it decides no claim (the double peak has
no KL claim, and clip at lr 1 ends finite).

Claims and verdict rules, fixed before the full run (not tuned to its result). Each failure mode has
a threshold on its outcome (THRESHOLDS), set from the paper's numbers so that they fall on either
side: single peak 0.5 (half the peak's reward; the paper has clip 0.01 and every other objective
and family 0.72 or more), double peak 1.0 (between the local peak's 0.9 and the global one's 1.1:
above it only when the runs sit on the global peak), discrete 0.75 (midway between clip's 0.5 and
the KL objectives' 1.0). At each value of an axis a claim that an objective and family *fails*
holds if the whole 95% interval lies below the threshold and breaks if it lies at or above it; one
that it *succeeds* holds if the interval lies at or above the threshold and breaks if it lies
below; otherwise that value is unresolved at 20 seeds. A claim agrees when it holds at every value
of the axis, differs when it breaks at one or more, and has no verdict (-) otherwise. Where it
breaks: walking from the default outward on each side, the first value at which it breaks (or
"nowhere"). The claims, along ε or β, the learning rate and epochs:
- clip's failure, on the family where the paper says clip fails (Gaussian on the single and double
  peak, softmax on the discrete bandit);
- each KL objective's success on that family, where the paper claims it (single peak, discrete;
  the paper's fix for the double peak is the Beta policy, not the penalty);
- Beta's success under clip, where the paper claims it (single and double peak).
On the single peak, reward 0 at the end does not tell a run that never found the peak from one that
climbed and drifted off; the tables give each run's best reward (`peak_reward`) beside it.

MuJoCo (`--tasks T,..`, for the GPU; `plan_mujoco`): the GPU command is
    ppo-jax experiment range-considered --tasks hopper,walker2d,halfcheetah --out DIR
(MJX_TASKS; any MJX task may be named). Without --tasks the experiment is the bandits above; with
it, the MuJoCo part alone, in a results folder of its own (a folder of one part refuses the other:
ppo_jax.study.results_folder keeps one final-return window and one list of kept metrics per folder). Per task:
the paper preset (ppo_jax.core.config.PRESETS["paper"]: 489 iterations of 2048 samples = 32 envs x
64 steps, 32 minibatches of 64, 10 epochs, lr 3e-4, ε 0.2, β 3), with the appendix's final
evaluation (experiments.mjx_sweep.EVALUATION) and solver caps (SOLVER_CAPS), for each family
(Gaussian, Beta) under clip and under kl-reverse, 10 seeds; around each of these four defaults ONE
hyperparameter at a time takes each value of its axis (MJX_AXES; every default is on its axis):
- clip ε (clip only): 0.05, 0.1, 0.2, 0.3, 0.5, the bandits' axis (ε = 0 left out, as there);
- KL β (kl-reverse only): 0.1, 0.3, 1, 3, 10, the bandits' axis;
- policy learning rate: 1e-5, 3e-5, 1e-4, 3e-4, 5e-4 (the table's range in half decades, its
  default and its top; the value net's 2e-5 stays);
- epochs: 1, 3, 10, 40 (the table's range, about log-spaced: x3, x3.3, x4; four values rather than
  the bandits' five, since 40 epochs cost up to four default programs);
- minibatch size: 32, 64, 128, 256, 512 samples (the table's range in doublings), set as 64, 32,
  16, 8 or 4 minibatches of the 2048 samples (`Axis.at`: a size must divide the batch).
The objectives: clip, the paper's default, and kl-reverse, the penalty that the appendix's
clip-vs-kl compares with clip; kl-forward would double the β configurations for a question the
appendix's kl-direction already answers (the two directions compared at β = 3). ε is swept only
under clip and β only under kl-reverse, as on the bandits.

Programs per task: ε, β, lr, the objective and the family pack, so the four lines' defaults and
their ε, β and lr values are one program (4 lines x 9 points = 36 configurations, 360 runs); each
other epochs value and each other minibatch size changes the program's shape and is a program of
its own (4 configurations, 40 runs): 8 programs, 64 configurations and 640 runs per task; 24, 192
and 1920 for the three tasks. KIND is "bandit" (what `--list` shows), but `kind(sweep)` is "mjx"
for this part (ppo_jax.study.experiment.kind_of, which the command line reads), so it runs as an MJX
experiment: its programs checkpoint about four times per run, a rerun with the same --out keeps
what finished and resumes what was cut short, and on a GPU each program compiles first in a
process of its own. Its cost is recorded in report.md's "What it cost"
(experiments.mujoco_appendix.cost_lines).
Estimated cost (`estimated_seconds`; an estimate, not a measurement), training only, programs one
after another on one GPU: each program's 489 iterations at the task's rate (RATES: Hopper's is the
appendix's measured 0.297 s per iteration for one program of 90 runs on an H200; Walker2d's 0.45
and HalfCheetah's 1.65 are the appendix's two-programs rates on an H100 and an H200 times Hopper's
ratio of one program to two, 0.53, themselves estimates), from "an iteration costs the rate whatever
its SGD steps" (low: 8 x 489 x rate) to "it grows with its SGD steps against the preset's 10 x 32"
(high: 12 x 489 x rate; 40 epochs cost 4, minibatches of 32 cost 2), both assuming 360 runs cost
per iteration what 90 did: Hopper 19-29 minutes, Walker2d 29-44, HalfCheetah 108-161; about 2.6-3.9
hours for the three. Compiles (side by side in processes of their own on a GPU), evaluations and
checkpoints add seconds to a minute per program. `--quick --tasks T`: the appendix's quick budget
(mjx_sweep.QUICK_CONFIG, QUICK_ENV: 3 iterations of 32 samples, 8-step episodes, no evaluation), 2
seeds, two values per axis around the quick defaults (ε 0.1, 0.2; β 1, 3; lr 1e-4, 3e-4; epochs 1,
2; minibatch size 8, 16 of the 32 samples): 3 programs, 20 configurations (`--tasks
inverted-pendulum` is the CPU plumbing check).

Outcome per configuration: the final training return (mjx_sweep.final_returns: the mean of the last
FINAL_WINDOW = 10 iterations, the appendix's), mean over seeds with its 95% percentile-bootstrap
interval; the results folder keeps `episode_return` and `eval_return` only (MJX_KEPT_METRICS). The
claim, per task, family and hyperparameter (under each objective that reads it: 16 per task), is the
paper's "the default values work well", with this rule fixed before any MuJoCo run (MJX_RULE): along
the axis, the best value is the one with the highest mean return (among those finite at every seed;
the default wins a tie); the claim agrees (yes) if the default's interval overlaps the best's (the
default's upper bound at or above the best's lower bound; the default may be the best), and differs
(no) if it lies wholly below it, or if a seed diverged at the default; it has no verdict (-) while a
value of the axis is missing or cut short ("not measured"). The issue's tasks not yet in the folder
are one "not measured" line. The figure: a row per task, a column per hyperparameter, the final
return against the value (log x), a line per objective and family with its band, the default dashed
(the bandits' drawing). Not yet run on a GPU.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from experiments import failure_discrete, failure_double_peak, failure_single_peak
from experiments.bandit_plots import OBJECTIVE_COLORS, pyplot, save
from experiments.mjx_sweep import EVALUATION, FINAL_WINDOW, QUICK_CONFIG, QUICK_ENV, SOLVER_CAPS, mjx_tasks
from experiments.mujoco_appendix import cost_lines
from ppo_jax.core.config import OBJECTIVE_READS, PRESETS, SWEEPABLE, ConfigError
from ppo_jax.io.stats import bootstrap_ci, wilson_ci
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.report import Claim, fmt_ci
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult, group_programs
from ppo_jax.study.tasks import final_returns, iterations_done, tasks_of
from ppo_jax.study.values import final_values

NAME = "range-considered"
KIND = "bandit"
DESCRIPTION = (
    "Beyond the paper: its hyperparameter table's range considered (clip eps, KL beta, learning rate, "
    "epochs), swept one at a time on the three bandit failure modes: does clip's failure hold across "
    "the range, do the KL penalties' and Beta's successes, and where does each break."
)
OBJECTIVES = failure_single_peak.OBJECTIVES  # clip, kl-forward, kl-reverse
SEEDS, QUICK_SEEDS = 20, 4
ARMS = failure_discrete.ARM_COUNTS[-1]  # the discrete failure mode's 100 arms
# What the outcome and the tables read (the final and best reward; p(optimal arm) and the mass on the
# 0.5-arms); the rest is not saved, so that 252 configurations keep the results folder under 5 MB.
KEPT_METRICS = ("reward", "p_optimal", "p_half")


@dataclasses.dataclass(frozen=True)
class Axis:
    """One hyperparameter swept: a PPOConfig field and its values (the default among them)."""

    name: str
    label: str  # for the figure and the tables
    values: tuple[float, ...]
    quick: tuple[float, ...]

    @property
    def packed(self) -> bool:
        """A float of Hyperparams (its values share a program), or a program per value."""
        return self.name in SWEEPABLE

    def of(self, config: Any) -> float:
        return getattr(config, self.name)

    def at(self, config: Any, value: float) -> Any:
        """`config` with this axis at `value`, validated; minibatch size (samples per minibatch) is
        set as the count of minibatches of the batch, which it must divide."""
        if self.name == "minibatch_size":
            if config.batch_size % value:
                raise ConfigError(
                    f"minibatch size {value:g} does not divide batch_size={config.batch_size}; "
                    "allowed: a divisor of the batch"
                )
            return config.replace(minibatches=config.batch_size // int(value)).validate()
        return config.replace(**{self.name: value}).validate()


AXES = (
    Axis("clip_eps", "clip ε", (0.05, 0.1, 0.2, 0.3, 0.5), (0.1, 0.2)),
    Axis("kl_beta", "KL β", (0.1, 0.3, 1.0, 3.0, 10.0), (1.0, 3.0)),
    Axis("lr", "learning rate", (0.003, 0.01, 0.03, 0.1, 0.3, 1.0), (0.03, 0.1)),
    Axis("epochs", "epochs", (1, 3, 10, 20, 40), (3, 10)),
)
AXIS = {a.name: a for a in AXES}
# The keys the sweep sets itself: a --set of one would collapse it.
SWEPT = ("objective", "policy", *AXIS)


@dataclasses.dataclass(frozen=True)
class Mode:
    """A failure mode: where its base configurations come from, what it measures, its claims."""

    name: str  # the configurations' `mode` label and the start of their names
    title: str
    families: tuple[str, ...]
    bases: Callable[[Options], Sweep]  # the failure module's plan, one base per family (and objective)
    outcome: str  # "reward": final mean reward; "converged": share of seeds converged
    threshold: float
    clip_fails: str  # the family on which the paper says clip fails
    kl_succeeds: bool  # the paper claims the KL penalties fix this mode
    beta_succeeds: bool  # the paper claims the Beta policy fixes it
    paper: Mapping[tuple[str, str], str]  # (family, objective) -> the paper's outcome at the defaults
    quick_families: tuple[str, ...] = ()

    @property
    def outcome_label(self) -> str:
        return "final mean reward" if self.outcome == "reward" else "share converged (p(optimal) >= 0.95)"


def _discrete_bases(options: Options) -> Sweep:
    return failure_discrete.plan(dataclasses.replace(options, env_sets={"num_actions": str(ARMS)}))


MODES = {
    m.name: m
    for m in (
        Mode(
            "single-peak",
            "single peak (failure mode 1)",
            failure_single_peak.POLICIES,
            failure_single_peak.plan,
            "reward",
            0.5,
            "gaussian",
            True,
            True,
            {k: f"{v[0]:g} (ref)" for k, v in failure_single_peak.PAPER.items()},
            ("gaussian",),
        ),
        Mode(
            "double-peak",
            "double peak (failure mode 2)",
            failure_double_peak.POLICIES,
            failure_double_peak.plan,
            "reward",
            1.0,
            "gaussian",
            False,
            True,
            {("gaussian", "clip"): "to the local peak, ~0.9", ("beta", "clip"): "to the global peak, ~1.1"},
        ),
        Mode(
            "discrete",
            f"{ARMS}-arm bandit (failure mode 3)",
            ("softmax",),
            _discrete_bases,
            "converged",
            0.75,
            "softmax",
            True,
            False,
            {("softmax", o): f"{v:.2f} (ref)" for o, v in failure_discrete.PAPER_AT_100.items()},
            ("softmax",),
        ),
    )
}
QUICK_MODES = ("single-peak", "discrete")


def applies(axis: Axis, objective: str) -> bool:
    """Whether `objective`'s training reads `axis` (ε only clip's loss, β only the KL penalties')."""
    if axis.name in ("clip_eps", "kl_beta"):
        return axis.name in OBJECTIVE_READS[objective]
    return True


def _fmt(value: float) -> str:
    return f"{value:g}"


def _check(options: Options) -> None:
    for key, value in options.config_sets.items():
        if key in SWEPT:
            raise ConfigError(
                f"--set {key}={value} changes what {NAME} sweeps; "
                f"allowed: PPO config keys other than {', '.join(SWEPT)}"
            )
    for key, value in options.env_sets.items():
        raise ConfigError(
            f"--set env.{key}={value} does not apply to {NAME} (its three failure modes' envs take different "
            "parameters); allowed: PPO config keys (--set KEY=VALUE)"
        )


def plan(options: Options) -> Sweep:
    """Every (failure mode, objective, family) at its defaults and at each other value of each axis
    its objective reads; the bases from the failure modules' own plans. With --tasks, the MuJoCo
    part instead (`plan_mujoco`). ConfigError, before anything is compiled, for a --set of a swept
    key or (bandits) an env.* key."""
    if options.tasks is not None:
        return plan_mujoco(options)
    _check(options)
    seeds = seeds_of(options, default=SEEDS, quick=QUICK_SEEDS)
    base_options = Options(seeds=len(seeds), config_sets=options.config_sets)
    configurations = []
    for mode in (MODES[m] for m in QUICK_MODES) if options.quick else MODES.values():
        families = mode.quick_families if options.quick else mode.families
        planned = mode.bases(base_options).configurations
        for objective in OBJECTIVES:
            for policy in families:
                own = [c for c in planned if c.labels["policy"] == policy and c.labels["objective"] == objective]
                # failure-double-peak plans clip only: its KL bases are its clip ones with the objective changed.
                start = own[0] if own else next(c for c in planned if c.labels["policy"] == policy)
                config = start.config.replace(objective=objective).validate()
                points = [("default", config)]
                for axis in AXES:
                    if not applies(axis, objective):
                        continue
                    for value in axis.quick if options.quick else axis.values:
                        if value != getattr(config, axis.name):
                            points.append((axis.name, config.replace(**{axis.name: value}).validate()))
                for swept, point in points:
                    suffix = "default" if swept == "default" else f"{swept}{_fmt(getattr(point, swept))}"
                    labels = {
                        "mode": mode.name,
                        "objective": objective,
                        "policy": policy,
                        "axis": swept,
                        **{a.name: getattr(point, a.name) for a in AXES},
                    }
                    configurations.append(
                        Configuration(
                            f"{mode.name}_{objective}_{policy}_{suffix}",
                            labels,
                            start.env_name,
                            start.env_params,
                            point,
                            seeds,
                        )
                    )
    return Sweep(NAME, tuple(configurations), metrics=KEPT_METRICS)


# ---- per-seed values and the outcome -----------------------------------------------------------


def outcome_values(result: SweepResult, c: Configuration) -> np.ndarray:
    """Per seed: the final mean reward (float), or whether the run converged (bool). A seed whose
    reward is not finite (it diverged, and its configuration stopped there) counts as reward 0 (a
    policy off both landscapes' peaks) and as not converged."""
    metrics = result.metrics[c.name]
    if MODES[c.labels["mode"]].outcome == "converged":
        return final_values(metrics, 1)["converged"]
    reward = np.asarray(metrics["reward"], np.float64)[:, -1]
    return np.where(np.isfinite(reward), reward, 0.0)


def interval(values: np.ndarray) -> tuple[float, float, float]:
    """(mean, low, high): Wilson's interval of a share, the bootstrap's of a mean."""
    values = np.asarray(values)
    if values.dtype == bool:
        return wilson_ci(int(values.sum()), len(values))
    return bootstrap_ci(values)


def seed_values(result: SweepResult, c: Configuration) -> dict[str, np.ndarray]:
    """The outcome; on the single peak also failure-single-peak's own per-seed values (each run's
    best reward and its iteration). A MuJoCo configuration has none of its own: its outcome is
    sweep.final_values' final_return."""
    if "task" in c.labels:
        return {}
    mode = c.labels["mode"]
    values: dict[str, np.ndarray] = {}
    if MODES[mode].outcome == "reward":
        values["final_reward"] = outcome_values(result, c)
    if mode == "single-peak":
        values.update(failure_single_peak.seed_values(result, c))
    return values


def along(result: SweepResult, mode: str, objective: str, policy: str, axis: str) -> list[tuple[float, Configuration]]:
    """(value, configuration) along `axis` for one objective and family, the default point among
    them, sorted by value."""
    return _along(result, axis, mode=mode, objective=objective, policy=policy)


def default_of(result: SweepResult, mode: str, objective: str, policy: str, axis: str) -> float | None:
    return _default_value(result, axis, mode=mode, objective=objective, policy=policy)


def _along(result: SweepResult, axis: str, **where: Any) -> list[tuple[float, Configuration]]:
    """The configurations `where` selects that lie on `axis` (its default point included), by value."""
    points = [(c.labels[axis], c) for c in result.select(**where) if c.labels["axis"] in (axis, "default")]
    return sorted(points, key=lambda p: p[0])


def _default_value(result: SweepResult, axis: str, **where: Any) -> float | None:
    """`axis`'s default value among the configurations `where` selects; None where none is run."""
    found = result.select(**where, axis="default")
    return found[0].labels[axis] if found else None


# ---- claims ------------------------------------------------------------------------------------


def classify(ci: tuple[float, float, float], threshold: float, claim: str) -> str:
    """'holds', 'breaks' or 'unresolved': whether the 95% interval lies on the claimed side of the
    threshold (claim 'fails': below it; 'succeeds': at or above it), on the other, or across it."""
    _, low, high = ci
    below, above = high < threshold, low >= threshold
    if claim == "fails":
        return "holds" if below else "breaks" if above else "unresolved"
    return "holds" if above else "breaks" if below else "unresolved"


def breaks_at(values: list[float], states: list[str], default: float) -> tuple[float | None, float | None]:
    """The first value at which the claim breaks walking from the default outward: (below, above);
    a break at the default itself is reported on both sides."""
    below = [i for i in range(len(values)) if values[i] <= default][::-1]
    above = [i for i in range(len(values)) if values[i] >= default]
    first = lambda order: next((values[i] for i in order if states[i] == "breaks"), None)  # noqa: E731
    return first(below), first(above)


def _where(axis: Axis, below: float | None, above: float | None, default: float) -> str:
    if below is None and above is None:
        return "nowhere in the range"
    if below is not None and below == default:
        return f"at the default {axis.label} = {_fmt(default)}"
    sides = []
    if below is not None:
        sides.append(f"below the default at {_fmt(below)}")
    if above is not None:
        sides.append(f"above it at {_fmt(above)}")
    return ", ".join(sides)


def range_claim(result: SweepResult, mode: Mode, objective: str, policy: str, axis: Axis, claim: str) -> Claim | None:
    points = along(result, mode.name, objective, policy, axis.name)
    default = default_of(result, mode.name, objective, policy, axis.name)
    if len(points) < 2 or default is None:
        return None
    values = [v for v, _ in points]
    cis = [interval(outcome_values(result, c)) for _, c in points]
    states = [classify(ci, mode.threshold, claim) for ci in cis]
    below, above = breaks_at(values, states, default)
    unresolved = [_fmt(v) for v, s in zip(values, states) if s == "unresolved"]
    held = sum(s == "holds" for s in states)
    where = _where(axis, below, above, default)
    broken = [f"{_fmt(v)}: {fmt_ci(*_split(ci))}" for v, ci, s in zip(values, cis, states) if s == "breaks"]
    measured = f"holds at {held} of {len(values)}; breaks: {where}"
    if unresolved:
        measured += f"; unresolved at {', '.join(unresolved)}"
    agrees = True if held == len(values) else False if broken else None
    verb = "failure" if claim == "fails" else "success"
    side = "below" if claim == "fails" else "at or above"
    default_ci = cis[values.index(default)]
    return Claim(
        f"{mode.title}: {objective} / {policy}'s {verb} holds across {axis.label} {_fmt(values[0])}-{_fmt(values[-1])}",
        f"{'fails' if claim == 'fails' else 'succeeds'} at {axis.label} = {_fmt(default)}"
        + (f": {mode.paper[(policy, objective)]}" if (policy, objective) in mode.paper else "")
        + "; no other value shown",
        f"{measured} (default: {fmt_ci(*_split(default_ci))})",
        agrees,
        f"each value's 95% CI {side} {_fmt(mode.threshold)}",
        f"Breaks at {'; '.join(broken)}." if broken else "",
    )


def _split(ci: tuple[float, float, float]) -> tuple[float, tuple[float, float]]:
    return ci[0], (ci[1], ci[2])


def claims(result: SweepResult) -> list[Claim]:
    if is_mujoco(result):
        return mujoco_claims(result)
    out = []
    for mode in MODES.values():
        wanted: list[tuple[str, str, str, str]] = []  # objective, family, claim, the objective's own axis
        wanted.append(("clip", mode.clip_fails, "fails", "clip_eps"))
        if mode.kl_succeeds:
            wanted += [(o, mode.clip_fails, "succeeds", "kl_beta") for o in OBJECTIVES if o != "clip"]
        if mode.beta_succeeds:
            wanted.append(("clip", "beta", "succeeds", "clip_eps"))
        for objective, policy, claim, own in wanted:
            for axis in (AXIS[own], AXIS["lr"], AXIS["epochs"]):
                found = range_claim(result, mode, objective, policy, axis, claim)
                if found is not None:
                    out.append(found)
    return out


# ---- the figure --------------------------------------------------------------------------------

FAMILY_STYLES = {"gaussian": ("-", "o"), "softmax": ("-", "o"), "beta": ("--", "s"), "discretized": (":", "^")}


def lines(result: SweepResult, mode: str, axis: Axis) -> list[tuple[str, str]]:
    """The (objective, family) lines of one panel: those whose objective reads the axis."""
    return [
        (o, p)
        for o in OBJECTIVES
        for p in MODES[mode].families
        if applies(axis, o) and len(along(result, mode, o, p, axis.name)) > 1
    ]


def figures(result: SweepResult, out: Path) -> list[Path]:
    if is_mujoco(result):
        return mujoco_figures(result, out)
    plt = pyplot()
    modes = [m for m in MODES.values() if result.select(mode=m.name)]
    fig, axes = plt.subplots(len(modes), len(AXES), figsize=(4.1 * len(AXES) + 1.6, 3.2 * len(modes)), squeeze=False)
    seeds = sorted({len(c.seeds) for c in result.sweep.configurations})
    for r, mode in enumerate(modes):
        for j, axis in enumerate(AXES):
            ax = axes[r][j]
            series, default = [], None
            for objective, policy in lines(result, mode.name, axis):
                points = along(result, mode.name, objective, policy, axis.name)
                ci = np.array([interval(outcome_values(result, c)) for _, c in points])
                series.append((objective, policy, [v for v, _ in points], ci))
                default = default_of(result, mode.name, objective, policy, axis.name)
            _draw_lines(ax, series, default)
            ax.axhline(mode.threshold, color="gray", ls=":", lw=0.9)
            _log_ticks(ax, sorted({c.labels[axis.name] for c in result.select(mode=mode.name)}))
            top = 1.2 if mode.name == "double-peak" else 1.08
            ax.set_ylim(-0.05 if mode.outcome == "reward" else -0.03, top)
            if r == 0:
                only = {"clip_eps": " (clip only)", "kl_beta": " (KL penalties only)"}.get(axis.name, "")
                ax.set_title(f"{axis.label}{only}", fontsize=10)
            if r == len(modes) - 1 or j == 0:
                ax.set_xlabel(axis.label, fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{mode.title}\n{mode.outcome_label}", fontsize=9)
        _row_legend(axes[r])
    fig.suptitle(
        f"Outcome against each hyperparameter, the others at the failure mode's defaults (dashed: the default; "
        f"dotted: the claims' threshold); mean and 95% CI over {', '.join(map(str, seeds))} seeds",
        fontsize=10,
    )
    return [save(fig, Path(out) / "range_considered.png")]


def _draw_lines(ax: Any, series: list[tuple[str, str, list[float], np.ndarray]], default: float | None) -> None:
    """One panel's lines: per (objective, family) its mean against the values, with its 95% band
    (`ci`: rows of mean, low, high), coloured by objective and styled by family; the default dashed."""
    for objective, policy, x, ci in series:
        style, marker = FAMILY_STYLES[policy]
        color = OBJECTIVE_COLORS[objective]
        label = f"{objective} / {policy}"
        ax.plot(x, ci[:, 0], ls=style, marker=marker, ms=3.5, lw=1.4, color=color, label=label)
        ax.fill_between(x, ci[:, 1], ci[:, 2], color=color, alpha=0.1, lw=0)
    if default is not None:
        ax.axvline(default, color="black", ls="--", lw=0.9, alpha=0.6)


def _log_ticks(ax: Any, values: list[float]) -> None:
    """A log x axis ticked at the values swept, each labelled as it is written."""
    from matplotlib.ticker import FixedLocator, NullLocator  # optional: matplotlib draws the figures

    ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator(values))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticklabels([_fmt(v) for v in values], fontsize=8)


def _row_legend(row: Any) -> None:
    """One legend right of a row of panels: every line of the row once."""
    handles, labels = [], []
    for ax in row:
        for h, label in zip(*ax.get_legend_handles_labels()):
            if label not in labels:
                handles.append(h)
                labels.append(label)
    row[-1].legend(handles, labels, loc="center left", bbox_to_anchor=(1.02, 0.5), frameon=False, fontsize=8)


# ---- the report's tables -----------------------------------------------------------------------


def report_sections(result: SweepResult, out: Path) -> str:
    if is_mujoco(result):
        return mujoco_report_sections(result, out)
    lines_out = [
        "## Verdict rules (fixed before the full run)",
        "",
        "A claim that an objective and family fails holds at a value if the outcome's whole 95% interval lies "
        "below the failure mode's threshold, and breaks if it lies at or above it; a claim that it succeeds the "
        "other way round; otherwise the value is unresolved. A claim agrees when it holds at every value, differs "
        "when it breaks at one or more. Thresholds: "
        + ", ".join(f"{m.title} {_fmt(m.threshold)}" for m in MODES.values())
        + " (the module docstring says why).",
        "",
        "## Outcome along each hyperparameter",
        "",
        "Mean [95% CI] over seeds; the default value in bold. Single and double peak: final mean reward "
        "(bootstrap CI; single peak: the runs' best reward over iterations after the slash); discrete: "
        'share converged (Wilson CI), the share stuck on the 0.5-arms after the slash. "diverged": a seed\'s '
        "parameters became non-finite and the divergence guard stopped its configuration there (the other "
        "configurations of its program ran on); the outcome is read at that iteration, a non-finite reward "
        "as 0.",
    ]
    for mode in MODES.values():
        if not result.select(mode=mode.name):
            continue
        for axis in AXES:
            pairs = lines(result, mode.name, axis)
            if not pairs:
                continue
            lines_out += ["", f"### {mode.title}: {axis.label}", ""]
            lines_out.append(f"| {axis.label} | " + " | ".join(f"{o} / {p}" for o, p in pairs) + " |")
            lines_out.append("|---" * (len(pairs) + 1) + "|")
            values = sorted({v for o, p in pairs for v, _ in along(result, mode.name, o, p, axis.name)})
            default = default_of(result, mode.name, pairs[0][0], pairs[0][1], axis.name)
            for value in values:
                cells = []
                for o, p in pairs:
                    found = [c for v, c in along(result, mode.name, o, p, axis.name) if v == value]
                    cells.append(_cell(result, mode, found[0]) if found else "-")
                shown = f"**{_fmt(value)}**" if value == default else _fmt(value)
                lines_out.append(f"| {shown} | " + " | ".join(cells) + " |")
    lines_out += ["", "## Programs", "", _programs_table(result), ""]
    return "\n".join(lines_out)


def _cell(result: SweepResult, mode: Mode, c: Configuration) -> str:
    mean, low, high = interval(outcome_values(result, c))
    digits = 2 if mode.outcome == "converged" else 3
    text = fmt_ci(mean, (low, high), digits)
    if mode.outcome == "converged":
        stuck = final_values(result.metrics[c.name], 1).get("stuck")
        if stuck is not None:
            text += f" / {np.mean(stuck):.2f}"
    elif mode.name == "single-peak":
        text += f" / {np.nanmean(failure_single_peak.seed_values(result, c)['peak_reward']):.2f}"
    timing = result.timing.get(c.name, {})
    if timing.get("stop_reason") == "diverged":
        text += f" (diverged: stopped at iteration {timing.get('iterations_done')})"
    return text


def _programs_table(result: SweepResult) -> str:
    """One row per compiled program: its failure mode, epochs, configurations, runs, compile and run seconds."""
    programs: dict[str, dict[str, Any]] = {}
    for c in result.sweep.configurations:
        t = result.timing.get(c.name, {})
        row = programs.setdefault(
            t.get("program", c.name),
            {"mode": c.labels["mode"], "epochs": c.config.epochs, "configurations": 0, "runs": 0, "timing": t},
        )
        row["configurations"] += 1
        row["runs"] += len(c.seeds)
    rows = ["| failure mode | epochs | configurations | runs | compile s | run s |", "|---|---|---|---|---|---|"]
    for row in programs.values():
        t: Mapping[str, Any] = row["timing"]
        compile_s, run_s = t.get("compile_seconds", math.nan), t.get("run_seconds", math.nan)
        rows.append(
            f"| {row['mode']} | {row['epochs']} | {row['configurations']} | {row['runs']} | "
            f"{compile_s:.1f} | {run_s:.1f} |"
        )
    total = sum(r["runs"] for r in programs.values())
    rows.append(f"\n{len(programs)} programs, {total} runs (two in flight at a time: their seconds overlap).")
    return "\n".join(rows)


# ==== MuJoCo (the GPU part: --tasks) ===============================================================

MJX_TASKS = ("hopper", "walker2d", "halfcheetah")  # the tasks; --tasks names any MJX task
MJX_OBJECTIVES = ("clip", "kl-reverse")
MJX_FAMILIES = ("gaussian", "beta")
MJX_SEEDS, MJX_QUICK_SEEDS = 10, 2
# The quick values sit around QUICK_CONFIG's own defaults (2 epochs; 2 minibatches of 16 samples).
MJX_AXES = (
    Axis("clip_eps", "clip ε", (0.05, 0.1, 0.2, 0.3, 0.5), (0.1, 0.2)),
    Axis("kl_beta", "KL β", (0.1, 0.3, 1.0, 3.0, 10.0), (1.0, 3.0)),
    Axis("lr", "policy learning rate", (1e-5, 3e-5, 1e-4, 3e-4, 5e-4), (1e-4, 3e-4)),
    Axis("epochs", "epochs", (1, 3, 10, 40), (1, 2)),
    Axis("minibatch_size", "minibatch size", (32, 64, 128, 256, 512), (8, 16)),
)
MJX_AXIS = {a.name: a for a in MJX_AXES}
# The paper's table: each hyperparameter's range considered (its MuJoCo default is the preset's).
PAPER_RANGES = {
    "clip_eps": "0.0-0.5",
    "kl_beta": "0.1-10",
    "lr": "1e-5 to 5e-4",
    "epochs": "1-40",
    "minibatch_size": "32-512",
}
# The config keys the MuJoCo part sets itself (minibatch size is set as the count of minibatches).
MJX_SWEPT = ("objective", "policy", "clip_eps", "kl_beta", "lr", "epochs", "minibatches")
# What the outcome, the figure and the tables read: 640 configurations per task keep only these.
MJX_KEPT_METRICS = ("episode_return", "eval_return")
# Seconds per training iteration of one program of a task's runs on one GPU, and where the number
# comes from (docs/mujoco.md, "What the appendix costs"): the cost estimate's basis.
RATES: dict[str, tuple[float, str]] = {
    "hopper": (0.297, "measured: the appendix's one program of 90 runs on an H200"),
    "walker2d": (0.45, "estimated: its two programs' 0.85 s in flight together on an H100, x Hopper's 0.53"),
    "halfcheetah": (1.65, "estimated: its two programs' 3.1 s in flight together on an H200, x Hopper's 0.53"),
}
MJX_RULE = (
    "yes if the default's 95% CI overlaps that of the value with the highest mean (the best; the default "
    "may be it, and wins a tie), no if it lies wholly below it or the default diverged; - if a value is "
    "missing or cut short"
)


def is_mujoco(result: SweepResult) -> bool:
    """Whether `result` holds the MuJoCo part (its configurations are labelled by task)."""
    return any("task" in c.labels for c in result.sweep.configurations)


def kind(sweep: Sweep) -> str:
    """This set-up's kind for the command line (ppo_jax.study.experiment.kind_of): "mjx" for the MuJoCo
    part (its programs checkpoint during their runs, and compile in processes of their own on a
    GPU), else the bandits' KIND."""
    return "mjx" if any("task" in c.labels for c in sweep.configurations) else KIND


def description(sweep: Sweep) -> str:
    """The report's description of this set-up (ppo_jax.study.experiment.description_of)."""
    if any("task" in c.labels for c in sweep.configurations):
        return MJX_DESCRIPTION
    return DESCRIPTION


MJX_DESCRIPTION = (
    "Beyond the paper: its hyperparameter table's range considered (clip eps, KL beta, policy learning rate, "
    "epochs, minibatch size), swept one at a time around the paper preset on MuJoCo tasks, Gaussian and Beta, "
    "under clip and kl-reverse: do the default values work well?"
)


def plan_mujoco(options: Options) -> Sweep:
    """Per task, objective and family the paper preset (with the appendix's evaluation and solver
    caps; --quick: its tiny inverted-pendulum budget) and each other value of each axis its
    objective reads. ConfigError, before anything is compiled, for a task that is not an MJX task
    or a --set of a swept key."""
    assert options.tasks is not None
    mjx = mjx_tasks()
    for task in options.tasks:
        if task not in mjx:
            raise ConfigError(f"--tasks {task!r} is not an MJX task; allowed: {', '.join(mjx)}")
    seeds = seeds_of(options, default=MJX_SEEDS, quick=MJX_QUICK_SEEDS)
    configurations = []
    for task in options.tasks:
        env = QUICK_ENV if options.quick else SOLVER_CAPS.get(task)
        changes = {**EVALUATION, **(QUICK_CONFIG if options.quick else {})}
        for objective in MJX_OBJECTIVES:
            for policy in MJX_FAMILIES:
                own = {**changes, "objective": objective, "policy": policy}
                config, env_params = configure(task, options, MJX_SWEPT, own, env, preset="paper")
                points = [("default", config)]
                for axis in MJX_AXES:
                    if applies(axis, objective):
                        for value in axis.quick if options.quick else axis.values:
                            if value != axis.of(config):
                                points.append((axis.name, axis.at(config, value)))
                for swept, point in points:
                    suffix = "default" if swept == "default" else f"{swept}{_fmt(MJX_AXIS[swept].of(point))}"
                    labels = {
                        "task": task,
                        "objective": objective,
                        "policy": policy,
                        "axis": swept,
                        **{a.name: a.of(point) for a in MJX_AXES},
                    }
                    configurations.append(
                        Configuration(f"{task}_{objective}_{policy}_{suffix}", labels, task, env_params, point, seeds)
                    )
    return Sweep(NAME, tuple(configurations), final_window=FINAL_WINDOW, metrics=MJX_KEPT_METRICS)


def estimated_seconds(sweep: Sweep, task: str) -> tuple[float, float] | None:
    """An estimate, not a measurement: the seconds the programs of `task` in `sweep` take to train
    on one GPU, one program after another, as (low, high); None for a task without a RATES entry.
    Each program's iteration costs the task's rate; low: whatever its SGD steps per iteration
    (epochs x minibatches), as if the iteration were all rollout and latency; high: scaled with its
    SGD steps against the preset's 10 x 32 (never below the rate), as if it were all SGD. Both
    assume a program of 360 runs costs per iteration what Hopper's 90 did. Compiles, evaluations
    and checkpoints are left out (seconds to a minute per program, docs/mujoco.md)."""
    if task not in RATES:
        return None
    rate = RATES[task][0]
    base = PRESETS["paper"]["epochs"] * PRESETS["paper"]["minibatches"]
    low = high = 0.0
    for program in group_programs(dataclasses.replace(sweep, configurations=tuple(sweep_task(sweep, task)))):
        seconds = program.config.iterations * rate
        low += seconds
        high += seconds * max(1.0, program.config.epochs * program.config.minibatches / base)
    return low, high


def sweep_task(sweep: Sweep, task: str) -> list[Configuration]:
    return [c for c in sweep.configurations if c.labels.get("task") == task]


def along_task(result: SweepResult, task: str, objective: str, policy: str, axis: str) -> list[tuple[float, Any]]:
    """(value, configuration) along `axis` for one task, objective and family, the default among
    them, sorted by value."""
    return _along(result, axis, task=task, objective=objective, policy=policy)


def _default_at(result: SweepResult, task: str, objective: str, policy: str, axis: str) -> float | None:
    return _default_value(result, axis, task=task, objective=objective, policy=policy)


def _done(result: SweepResult, c: Configuration) -> bool:
    """Whether `c` ran to its end (or was stopped by the divergence guard), not cut short."""
    stopped = result.timing.get(c.name, {}).get("stop_reason") == "diverged"
    return stopped or iterations_done(result, c) >= c.config.iterations


def returns_of(result: SweepResult, c: Configuration) -> np.ndarray:
    """Per seed: the final training return over the appendix's window (mjx_sweep.final_returns)."""
    return final_returns(result, c)


def _quick(result: SweepResult) -> bool:
    """A plumbing run (--quick, or a short probe): fewer than 50 iterations, as the appendix's claims."""
    return any(c.config.iterations < 50 for c in result.sweep.configurations)


def default_claim(result: SweepResult, task: str, objective: str, policy: str, axis: Axis) -> Claim:
    """Whether the default value works well along `axis` (MJX_RULE, pre-registered): the default's
    95% bootstrap CI of the mean final return against that of the value with the highest mean."""
    default = _default_at(result, task, objective, policy, axis.name)
    expected = set(axis.quick if _quick(result) else axis.values) | ({default} if default is not None else set())
    shown = f"{axis.label} {_fmt(min(expected))}-{_fmt(max(expected))}"
    what = f"{task}: {objective} / {policy}, {shown}: the default works well"
    paper = f"the default values work well (range considered {PAPER_RANGES[axis.name]}; no value shown)"
    points = along_task(result, task, objective, policy, axis.name)
    values = [v for v, _ in points]
    missing = sorted(expected - set(values))
    cut = [v for v, c in points if not _done(result, c)]
    if default is None or missing or cut:
        why = []
        if default is None:
            why.append("the default not run")
        if missing:
            why.append(f"{', '.join(_fmt(v) for v in missing)} not run")
        if cut:
            why.append(f"{', '.join(_fmt(v) for v in cut)} cut short")
        return Claim(what, paper, f"not measured ({'; '.join(why)})", None, MJX_RULE)
    cis = [interval(returns_of(result, c)) for _, c in points]
    finite = [i for i, ci in enumerate(cis) if np.all(np.isfinite(ci))]
    d = values.index(default)
    if not finite:
        return Claim(what, paper, "no value has a finite return at every seed", None, MJX_RULE)
    best = max(finite, key=lambda i: (cis[i][0], i == d))  # a tie with the default is the default
    at_default = f"default {_fmt(default)}: " + (fmt_ci(*_split(cis[d]), 0) if d in finite else "diverged")
    if best == d:
        return Claim(what, paper, f"{at_default}, the best", True, MJX_RULE)
    works = d in finite and cis[d][2] >= cis[best][1]
    measured = f"{at_default}; best {_fmt(values[best])}: {fmt_ci(*_split(cis[best]), 0)}"
    note = "" if works else f"The default's interval lies below that of {axis.label} = {_fmt(values[best])}."
    if d not in finite:
        note = "A seed's return at the default is not finite (it diverged)."
    return Claim(what, paper, measured, works, MJX_RULE, note)


def mujoco_claims(result: SweepResult) -> list[Claim]:
    """Per task, family, objective and axis its objective reads: does the default work well; the
    issue's tasks not yet in the folder marked "not measured"."""
    out = [
        default_claim(result, task, objective, policy, axis)
        for task in tasks_of(result)
        for policy in MJX_FAMILIES
        for objective in MJX_OBJECTIVES
        for axis in MJX_AXES
        if applies(axis, objective)
    ]
    if _quick(result):
        out.append(Claim("budget", "1M steps per run, 10 seeds", "quick plumbing run: numbers mean nothing", None))
    else:
        missing = [t for t in MJX_TASKS if t not in tasks_of(result)]
        if missing:
            out.append(
                Claim(f"tasks not run yet: {', '.join(missing)}", "the default values work well", "not measured", None)
            )
    return out


def _mjx_lines(result: SweepResult, task: str, axis: Axis) -> list[tuple[str, str]]:
    return [
        (o, p)
        for o in MJX_OBJECTIVES
        for p in MJX_FAMILIES
        if applies(axis, o) and len(along_task(result, task, o, p, axis.name)) > 1
    ]


def mujoco_figures(result: SweepResult, out: Path) -> list[Path]:
    """A row per task, a column per axis: the final return against the value (log x: every axis is
    about log-spaced), a line per objective and family with its 95% band, the default dashed; the
    bandits' drawing (`_draw_lines`, `_log_ticks`, `_row_legend`). Values cut short are left out."""
    plt = pyplot()
    tasks = tasks_of(result)
    fig, axes = plt.subplots(
        len(tasks), len(MJX_AXES), figsize=(4.1 * len(MJX_AXES) + 1.6, 3.2 * len(tasks)), squeeze=False
    )
    seeds = sorted({len(c.seeds) for c in result.sweep.configurations})
    for r, task in enumerate(tasks):
        for j, axis in enumerate(MJX_AXES):
            ax = axes[r][j]
            series, default = [], None
            for objective, policy in _mjx_lines(result, task, axis):
                points = [(v, c) for v, c in along_task(result, task, objective, policy, axis.name) if _done(result, c)]
                ci = np.array([interval(returns_of(result, c)) for _, c in points]).reshape(-1, 3)
                series.append((objective, policy, [v for v, _ in points], ci))
                default = _default_at(result, task, objective, policy, axis.name)
            _draw_lines(ax, series, default)
            _log_ticks(ax, sorted({c.labels[axis.name] for c in result.select(task=task)}))
            if r == 0:
                only = {"clip_eps": " (clip only)", "kl_beta": " (kl-reverse only)"}.get(axis.name, "")
                ax.set_title(f"{axis.label}{only}", fontsize=10)
            if r == len(tasks) - 1 or j == 0:
                ax.set_xlabel(axis.label, fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{task}\nfinal training return", fontsize=9)
        _row_legend(axes[r])
    fig.suptitle(
        f"Final training return (mean of the last {result.sweep.final_window} iterations) against each "
        f"hyperparameter, the others at the paper preset's (dashed: the default); mean and 95% CI over "
        f"{', '.join(map(str, seeds))} seeds",
        fontsize=10,
    )
    return [save(fig, Path(out) / "range_considered_mujoco.png")]


def mujoco_report_sections(result: SweepResult, out: Path) -> str:
    """The verdict rule, per task and axis the final return of each value and line, the cost
    estimate and what the programs cost (experiments.mujoco_appendix.cost_lines)."""
    text = [
        "## Verdict rule (fixed before the runs)",
        "",
        'Per task, family, objective and hyperparameter, "the default values work well": '
        + MJX_RULE
        + ". The outcome is the final training return (the mean of the last "
        f"{result.sweep.final_window} iterations), mean [95% bootstrap CI] over seeds.",
        "",
        "## Final return along each hyperparameter",
        "",
        "Mean [95% CI] over seeds; the default value in bold; a value cut short shows where it stopped.",
    ]
    for task in tasks_of(result):
        for axis in MJX_AXES:
            pairs = _mjx_lines(result, task, axis)
            if not pairs:
                continue
            text += ["", f"### {task}: {axis.label}", ""]
            text.append(f"| {axis.label} | " + " | ".join(f"{o} / {p}" for o, p in pairs) + " |")
            text.append("|---" * (len(pairs) + 1) + "|")
            values = sorted({v for o, p in pairs for v, _ in along_task(result, task, o, p, axis.name)})
            default = _default_at(result, task, pairs[0][0], pairs[0][1], axis.name)
            for value in values:
                cells = []
                for o, p in pairs:
                    found = [c for v, c in along_task(result, task, o, p, axis.name) if v == value]
                    cells.append(_mjx_cell(result, found[0]) if found else "-")
                shown = f"**{_fmt(value)}**" if value == default else _fmt(value)
                text.append(f"| {shown} | " + " | ".join(cells) + " |")
    text += ["", "## Estimated cost", "", *_estimate_lines(result), "", *cost_lines(result)]
    return "\n".join(text) + "\n"


def _mjx_cell(result: SweepResult, c: Configuration) -> str:
    mean, low, high = interval(returns_of(result, c))
    text = fmt_ci(mean, (low, high), 0)
    timing = result.timing.get(c.name, {})
    if timing.get("stop_reason") == "diverged":
        text += f" (diverged: stopped at iteration {timing.get('iterations_done')})"
    elif not _done(result, c):
        text += f" (cut short at iteration {iterations_done(result, c)} of {c.config.iterations})"
    return text


def _estimate_lines(result: SweepResult) -> list[str]:
    rows = [
        "An estimate, not a measurement (`estimated_seconds`): each program's iterations at the task's rate "
        "(s per iteration of one program), low as if an iteration's cost did not grow with its SGD steps, "
        "high as if it grew in proportion (never below the rate); programs one after another; compiles, "
        "evaluations and checkpoints left out.",
        "",
        "| task | programs | runs | rate s per iteration | estimated minutes |",
        "|---|---|---|---|---|",
    ]
    for task in tasks_of(result):
        mine = dataclasses.replace(result.sweep, configurations=tuple(sweep_task(result.sweep, task)))
        estimate = estimated_seconds(mine, task)
        programs = len(group_programs(mine))
        runs = sum(len(c.seeds) for c in mine.configurations)
        if estimate is None:
            rows.append(f"| {task} | {programs} | {runs} | not known | - |")
        else:
            rate, source = RATES[task]
            low, high = estimate
            rows.append(f"| {task} | {programs} | {runs} | {rate:g} ({source}) | {low / 60:.0f}-{high / 60:.0f} |")
    return rows

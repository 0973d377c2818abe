"""mujoco-appendix: every MuJoCo comparison of the paper on its eight tasks, packed one program per task.

The five comparisons (beta-vs-gaussian, clip-vs-kl with Beta, kl-direction with Gaussian and Beta,
reward-scaling, advantage-normalization) need nine distinct configurations per task (VARIANTS);
the paper preset, 10 seeds, 1M steps each. They differ only in the policy family, the objective,
the reward scaling and advantage normalisation, so they pack (ppo_jax.core.packing): a task is one
compiled program of 90 runs (6 Gaussian configurations and 3 Beta ones, x 10 seeds).

The run is resumable (ppo_jax.study.runner.run_sweep with the output folder): each program saves its
results when it ends and checkpoints about four times per run, a rerun with the same --out skips
what finished and resumes what was cut short, and `--tasks` adds tasks to the same folder.

Reported: each comparison's claims and figure as its own experiment module reports them (on the
subset of configurations it needs), the paper's tasks not yet run marked "not measured"; per task
the final training return (ppo_jax.io.results.final_return over the last FINAL_WINDOW = 10
iterations, what the paper plots) and the deterministic eval return (the last evaluation, 128
envs), each as mean [95% CI] over seeds; across tasks, rliable's IQM and mean of min-max
normalised scores and the probability of improvement (ppo_jax.study.aggregate), whose readings
("> 0.5", "~0.5") are checked against its 95% CI (`probability_verdict`); and every program's
compile and run time.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from experiments import registry
from experiments.mjx_sweep import FINAL_WINDOW, PAPER_TASKS, plan_tasks
from ppo_jax.core.config import PRESETS
from ppo_jax.io.atomic import write_json
from ppo_jax.io.stats import bootstrap_ci
from ppo_jax.study import aggregate
from ppo_jax.study.experiment import Options
from ppo_jax.study.report import Claim, devices_of, fmt_ci
from ppo_jax.study.sweep import CHECKPOINTS_PER_RUN, SweepResult
from ppo_jax.study.tasks import tasks_of
from ppo_jax.study.values import final_values

NAME = "mujoco-appendix"
KIND = "mjx"
DESCRIPTION = "Every MuJoCo comparison of the paper on its eight tasks, one packed program per task."

CONSTANT_SCALE = 0.1  # as experiments.reward_scaling
VARIANTS: list[tuple[dict[str, str], dict[str, Any]]] = [
    ({"variant": "gaussian-clip"}, {"policy": "gaussian", "objective": "clip"}),
    ({"variant": "gaussian-kl-forward"}, {"policy": "gaussian", "objective": "kl-forward"}),
    ({"variant": "gaussian-kl-reverse"}, {"policy": "gaussian", "objective": "kl-reverse"}),
    (
        {"variant": "gaussian-clip-constant-scale"},
        {"policy": "gaussian", "objective": "clip", "reward_scaling": "constant", "reward_scale": CONSTANT_SCALE},
    ),
    ({"variant": "gaussian-clip-no-scale"}, {"policy": "gaussian", "objective": "clip", "reward_scaling": "none"}),
    (
        {"variant": "gaussian-clip-no-adv-norm"},
        {"policy": "gaussian", "objective": "clip", "normalize_advantages": False},
    ),
    ({"variant": "beta-clip"}, {"policy": "beta", "objective": "clip"}),
    ({"variant": "beta-kl-forward"}, {"policy": "beta", "objective": "kl-forward"}),
    ({"variant": "beta-kl-reverse"}, {"policy": "beta", "objective": "kl-reverse"}),
]
SWEPT = ("policy", "objective", "reward_scaling", "reward_scale", "normalize_advantages")

# Each comparison: its experiment module, and variant -> the labels that module reads.
COMPARISONS: dict[str, dict[str, dict[str, str]]] = {
    "beta-vs-gaussian": {"beta-clip": {"policy": "beta"}, "gaussian-clip": {"policy": "gaussian"}},
    "clip-vs-kl": {"beta-kl-reverse": {"objective": "kl-reverse"}, "beta-clip": {"objective": "clip"}},
    "kl-direction": {
        v: {"variant": v} for v in ("gaussian-kl-forward", "gaussian-kl-reverse", "beta-kl-forward", "beta-kl-reverse")
    },
    "reward-scaling": {
        "gaussian-clip": {"scaling": "return-std"},
        "gaussian-clip-constant-scale": {"scaling": "constant"},
        "gaussian-clip-no-scale": {"scaling": "none"},
    },
    "advantage-normalization": {
        "gaussian-clip": {"normalized": "on"},
        "gaussian-clip-no-adv-norm": {"normalized": "off"},
    },
    "kl-symmetry": {"gaussian-clip": {"policy": "gaussian"}, "beta-clip": {"policy": "beta"}},
}
# The probabilities of improvement reported across tasks: (X, Y) for P(X > Y).
PAIRS = (
    ("beta-clip", "gaussian-clip"),
    ("beta-kl-reverse", "beta-clip"),
    ("gaussian-kl-reverse", "gaussian-clip"),
)
# The paper's reading of each pair, (relation, as the report shows it), and what each relation tests.
PAIR_READINGS = (("> 0.5", "> 0.5 (Beta >= Gaussian)"), ("~0.5", "~0.5 (comparable)"), ("~0.5", "~0.5 (comparable)"))
PROBABILITY_RULES = {
    "> 0.5": "agrees if the 95% CI lies above 0.5, differs if below; - if it holds 0.5",
    "~0.5": "agrees if the 95% CI holds 0.5",
}
BOOTSTRAP_REPS = 1000
# The task the paper excepts from "KL comparable to clip": its KL pairs are also read without it.
EXCEPTED_TASK = "humanoid"


def plan(options: Options):
    return plan_tasks(NAME, options, VARIANTS, SWEPT)


def comparison(result: SweepResult, name: str) -> SweepResult:
    """The configurations comparison `name` needs, labelled as its own experiment module expects."""
    relabel = COMPARISONS[name]
    chosen = tuple(
        dataclasses.replace(c, labels={"task": c.labels["task"], **relabel[c.labels["variant"]]})
        for c in result.sweep.configurations
        if c.labels["variant"] in relabel
    )
    names = {c.name for c in chosen}
    return dataclasses.replace(
        result,
        sweep=dataclasses.replace(result.sweep, experiment=name, configurations=chosen),
        metrics={k: v for k, v in result.metrics.items() if k in names},
        timing={k: v for k, v in result.timing.items() if k in names},
    )


def claims(result: SweepResult) -> list[Claim]:
    out: list[Claim] = []
    measured = set(tasks_of(result))
    for name in COMPARISONS:
        part = comparison(result, name)
        if part.sweep.configurations:
            own = [c for c in registry.get(name).claims(part) if c.what != "budget" or not out]  # one budget line
            out += [dataclasses.replace(c, what=f"{name}: {c.what}") for c in own]
    missing = [t for t in PAPER_TASKS if t not in measured]
    if missing and not any(c.config.iterations < 50 for c in result.sweep.configurations):
        out.append(Claim(f"tasks not run yet: {', '.join(missing)}", "every comparison", "not measured", None))
    out += _aggregate_claims(result)
    return out


def figures(result: SweepResult, out: Path) -> list[Path]:
    drawn: list[Path] = []
    for name in COMPARISONS:
        part = comparison(result, name)
        if part.sweep.configurations:
            drawn += list(registry.get(name).figures(part, out))
    return drawn


# ---- the tables of report.md ---------------------------------------------------------------------


def per_task_values(result: SweepResult) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """task -> variant -> per-seed values (final_return, and final_eval_return where evaluated)."""
    out: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for c in result.sweep.configurations:
        values = final_values(result.metrics[c.name], FINAL_WINDOW)
        out.setdefault(c.labels["task"], {})[c.labels["variant"]] = values
    return out


def aggregate_scores_table(result: SweepResult, metric: str = "final_return") -> dict[str, Any] | None:
    """ppo_jax.study.aggregate.aggregate_table over the tasks where every variant ran with equal
    seeds; None when no task has them all or rliable is missing."""
    columns = _score_columns(result, metric)
    if columns is None:
        return None
    try:
        return _aggregate_table(_key(*columns))
    except ImportError:
        return None


def probability_without(result: SweepResult, task: str, metric: str = "final_return") -> dict[str, Any] | None:
    """{"tasks", "probability_of_improvement"} of PAIRS over aggregate_scores_table's tasks less
    `task` (the paper's exception, for a second reading beside the pre-registered one); None where
    `task` is not among them, no other task is, or rliable is missing."""
    columns = _score_columns(result, metric)
    if columns is None or task not in columns[0] or len(columns[0]) < 2:
        return None
    tasks, raw = columns
    keep = [j for j, t in enumerate(tasks) if t != task]
    try:
        return _probability_table(_key([tasks[j] for j in keep], {v: x[:, keep] for v, x in raw.items()}))
    except ImportError:
        return None


def _score_columns(result: SweepResult, metric: str) -> tuple[list[str], dict[str, np.ndarray]] | None:
    """(tasks, variant -> [seeds, tasks] scores) over the tasks where every variant ran with equal
    seeds; None when no task has them all."""
    values = per_task_values(result)
    variants = [labels["variant"] for labels, _ in VARIANTS]
    tasks = [
        t
        for t in values
        if all(v in values[t] and metric in values[t][v] for v in variants)
        and len({len(values[t][v][metric]) for v in variants}) == 1
    ]
    if not tasks or len({len(values[t][variants[0]][metric]) for t in tasks}) != 1:
        return None
    return tasks, {v: scores(np.stack([values[t][v][metric] for t in tasks], axis=1)) for v in variants}


def _key(tasks: list[str], raw: Mapping[str, np.ndarray]) -> tuple:
    """The scores as a hashable key of the cached tables below."""
    return tuple(tasks), tuple((v, x.shape, x.tobytes()) for v, x in raw.items())


def _unkeyed(key: tuple) -> tuple[list[str], dict[str, np.ndarray]]:
    tasks, columns = key
    return list(tasks), {v: np.frombuffer(data, np.float64).reshape(shape) for v, shape, data in columns}


@functools.lru_cache(maxsize=4)
def _aggregate_table(key: tuple) -> dict[str, Any]:
    """ppo_jax.study.aggregate.aggregate_table of the scores `key` spells out, computed once: the
    claims and report.md both read it (and the CLI prints the claims again), and each pair's
    bootstrap takes seconds."""
    tasks, raw = _unkeyed(key)
    return aggregate.aggregate_table(raw, PAIRS, tasks=tasks, reps=BOOTSTRAP_REPS)


@functools.lru_cache(maxsize=4)
def _probability_table(key: tuple) -> dict[str, Any]:
    """The probability of improvement of PAIRS alone over the scores `key` spells out, normalised
    as aggregate_table normalises them, computed once (as _aggregate_table)."""
    tasks, raw = _unkeyed(key)
    normalized = aggregate.normalize_scores(raw, *aggregate.task_bounds(raw))
    return {
        "tasks": tasks,
        "probability_of_improvement": aggregate.probability_of_improvement(normalized, PAIRS, reps=BOOTSTRAP_REPS),
    }


def _aggregate_claims(result: SweepResult) -> list[Claim]:
    table = aggregate_scores_table(result)
    if table is None:
        return [
            Claim(
                "across tasks (rliable)",
                "Beta >= Gaussian; KL comparable to clip",
                "not measured (needs every variant on a task, and rliable: pip install -e '.[report]')",
                None,
            )
        ]
    values = per_task_values(result)
    without = probability_without(result, EXCEPTED_TASK)
    out = []
    for (x, y), (relation, paper) in zip(PAIRS, PAIR_READINGS, strict=True):
        per_task = ", ".join(
            f"{t} {task_probability(values[t][x]['final_return'], values[t][y]['final_return']):.2f}"
            for t in table["tasks"]
        )
        excepted = EXCEPTED_TASK in table["tasks"] and "kl" in x
        note = f"P({x} > {y}) per task: {per_task}." + (
            " The paper excepts Humanoid from KL being comparable to clip (its Beta clip-vs-KL figure)."
            if excepted
            else ""
        )
        out.append(_probability_claim(table, x, y, relation, paper, note))
        if excepted and without is not None:
            out.append(
                _probability_claim(
                    without,
                    x,
                    y,
                    relation,
                    paper,
                    f"A second reading beside the pre-registered one above: the same test without {EXCEPTED_TASK}, "
                    "the task the paper excepts.",
                    f" without {EXCEPTED_TASK} (the paper's exception)",
                )
            )
    return out


def _probability_claim(
    table: Mapping[str, Any], x: str, y: str, relation: str, paper: str, note: str, which: str = ""
) -> Claim:
    p = table["probability_of_improvement"][f"{x} vs {y}"]
    return Claim(
        f"P({x} > {y}) across {len(table['tasks'])} task(s){which}, final return",
        paper,
        fmt_ci(p["p"], p["ci95"]),
        probability_verdict(*p["ci95"], relation),
        PROBABILITY_RULES[relation],
        note,
    )


def scores(returns: Any) -> np.ndarray:
    """Returns as the cross-task comparisons compare them, rounded to a thousandth of a return unit:
    float32 sums of 1000 rewards of 1 come out as 1000.0000061 on some seeds, which would count as
    wins over 1000.0 instead of ties."""
    return np.round(np.asarray(returns, np.float64), 3)


def task_probability(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) on one task: the share of (run of X, run of Y) pairs where X's score is higher, ties
    counting a half (what rliable's probability of improvement averages over tasks), on `scores`."""
    x, y = scores(x), scores(y)
    return float(np.mean((x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :])))


def probability_verdict(low: float, high: float, relation: str) -> bool | None:
    """Whether the 95% CI [low, high] of P(X > Y) bears out the paper's reading: for "> 0.5" it agrees
    if the CI lies wholly above 0.5, differs if wholly below, and is None (not resolved) if it holds
    0.5; for "~0.5" it agrees if the CI holds 0.5 and differs otherwise."""
    if relation == "> 0.5":
        return True if low > 0.5 else False if high < 0.5 else None
    if relation == "~0.5":
        return low <= 0.5 <= high
    raise ValueError(f"relation {relation!r} is invalid; allowed: {', '.join(PROBABILITY_RULES)}")


def report_sections(result: SweepResult, out: Path) -> str:
    """The per-task table, the reward-scaling comparison's advantage distributions
    (experiments.advantage_distribution), the cross-task aggregates (also written to
    aggregates.json) and the programs' times, as markdown for report.md."""
    values = per_task_values(result)
    variants = [labels["variant"] for labels, _ in VARIANTS]
    lines = [
        "## Per task",
        "",
        f"Final training return (mean of the last {FINAL_WINDOW} iterations, the paper's metric) and the "
        "deterministic eval return (the last evaluation), mean [95% bootstrap CI] over seeds.",
        "",
        "| task | variant | seeds | final training return | eval return |",
        "|---|---|---|---|---|",
    ]
    for task, by_variant in values.items():
        for v in variants:
            if v not in by_variant:
                continue
            train = by_variant[v]["final_return"]
            row = f"| {task} | {v} | {len(train)} | {fmt_ci(*_ci(bootstrap_ci, train), 0)} |"
            evaluated = by_variant[v].get("final_eval_return")
            row += f" {fmt_ci(*_ci(bootstrap_ci, evaluated), 0)} |" if evaluated is not None else " - |"
            lines.append(row)
    # The reward-scaling comparison's advantage distributions (its claims and figure come with the comparison's).
    lines += ["", registry.get("reward-scaling").report_sections(comparison(result, "reward-scaling"), out).rstrip()]
    table = aggregate_scores_table(result)
    lines += ["", "## Across tasks (rliable)", ""]
    if table is None:
        lines.append("Not computed: no task has every variant yet, or rliable is not installed.")
    else:
        write_json(Path(out) / "aggregates.json", table)
        lines += [
            f"Tasks: {', '.join(table['tasks'])}. Scores are min-max normalised per task over the compared "
            "runs (the paper gives no reference scores), so they move when variants or tasks are added.",
            "",
            aggregate.format_markdown(table),
        ]
    lines += ["", *cost_lines(result)]
    return "\n".join(lines) + "\n"


# ---- what the programs cost ------------------------------------------------------------------------

COST_HEADER = (
    "| program | card | runs | iterations | compile s | in its own process s | s per iteration | evaluations | "
    "eval s | checkpoints s | run s | calls |"
)


def cost_lines(result: SweepResult) -> list[str]:
    """report.md's "What it cost": per program its compile (in the run, and in its compile process
    if it had one), seconds per training iteration, evaluations and their seconds, checkpoint writes
    and run seconds, each summed over the calls that worked on it; then the command's wall time
    over those calls; and for a short probe (`--set iterations=K`) the whole appendix projected."""
    programs = _programs(result)
    devices = devices_of(result)
    lines = [
        "## What it cost",
        "",
        f"Device{'s' if len(devices) > 1 else ''}: {', '.join(devices) or 'not recorded'}. "
        "Wall time of the command: "
        + (
            f"{result.wall_seconds:.0f} s over {max(result.calls, 1)} call(s)."
            if result.wall_seconds
            else "not recorded."
        ),
        "",
        compile_share_line(programs),
        "",
        "Per program, summed over the calls that worked on it (card and s per iteration: training only, in the "
        "last call).",
        "",
        COST_HEADER,
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for program, timing in programs.items():
        total = timing.get("total", {})
        own = precompile_seconds(timing)
        lines.append(
            f"| {program} | {_card(timing.get('device') or result.device)} | {timing.get('program_runs', '')} | "
            f"{timing.get('iterations_done', '')} | "
            f"{_num(_summed(timing, 'compile_seconds'))} | {_num(own)} | "
            f"{_num(timing.get('seconds_per_iteration'), 3)} | {total.get('evaluations', '-')} | "
            f"{_num(total.get('eval_seconds'))} | {_num(total.get('checkpoint_seconds'))} | "
            f"{_num(_summed(timing, 'run_seconds'))} | {total.get('calls', '-')} |"
        )
    projection = projected_cost(result)
    if projection is not None:
        lines += [
            "",
            f"### Projected to the paper's {projection['iterations']} iterations",
            "",
            f"From this short run of {len(programs)} program(s): {projection['seconds'] / 60:.1f} minutes in all, "
            f"{projection['compile_seconds']:.0f} s of it compiling ("
            + (
                "the longest program's, as they compiled side by side in processes of their own"
                if projection["parallel"]
                else "the programs' compiles one after another"
            )
            + f") and {projection['run_seconds']:.0f} s running the programs {projection['in_flight']} at a time "
            "as here (each "
            f"{projection['iterations']} times its seconds per iteration plus its evaluations and checkpoints at "
            f"their measured cost, summed and divided by {projection['in_flight']}: each program's seconds were "
            f"measured with {projection['in_flight']} in flight). An evaluation of a "
            "trained policy can run longer than this run's (up to the episode limit, 1000 steps), so the "
            "evaluations are projected at 1000 steps each from their measured seconds per step.",
        ]
    return lines


def precompile_seconds(timing: Mapping[str, Any]) -> float | None:
    """A program's seconds in compile processes, summed over the calls that worked on it (results
    written before that sum was kept hold the last call's alone); None where none ran."""
    record = timing.get("precompile", {})
    return record.get("total_seconds", record.get("seconds"))


def compile_share_line(programs: Mapping[str, dict[str, Any]]) -> str:
    """The programs' compile seconds (in the runs, and in compile processes) against their run seconds,
    each summed over programs and calls: device-side seconds, not wall time, as programs overlap."""
    in_runs = own = running = 0.0
    for timing in programs.values():
        in_runs += _summed(timing, "compile_seconds") or 0.0
        own += precompile_seconds(timing) or 0.0
        running += _summed(timing, "run_seconds") or 0.0
    compiling = in_runs + own
    share = compiling / (compiling + running) if compiling + running else float("nan")
    return (
        f"Summed over programs and calls: {compiling:.0f} s compiling ({in_runs:.0f} s in the runs, {own:.0f} s in "
        f"compile processes, which run side by side) against {running:.0f} s running, a compile share of "
        f"{share:.0%} (programs overlap, so these are not wall seconds)."
    )


def projected_cost(result: SweepResult) -> dict[str, Any] | None:
    """The whole appendix's cost projected from a short run of its programs (fewer iterations than
    the paper preset's), None for a full run: compile = the longest program's compile (they compile
    side by side in processes of their own, else the sum), run = the sum over programs of
    iterations x s per iteration + an evaluation per num_evals at 1000 steps + a checkpoint write per
    CHECKPOINTS_PER_RUN at the measured cost, divided by the programs in flight (`in_flight`, 1 where
    not recorded): each program's seconds were measured with that many sharing the device, so they
    ran at the same time, not one after another. It assumes the whole run keeps them in flight."""
    iterations = PRESETS["paper"]["iterations"]
    programs = _programs(result)
    configs = {str(result.timing.get(c.name, {}).get("program", c.name)): c.config for c in result.sweep.configurations}
    if not programs or any(c.iterations >= iterations for c in configs.values()):
        return None
    compiles, runs = [], []
    for program, timing in programs.items():
        total = timing.get("total", {})
        own = timing.get("precompile", {}).get("seconds")
        compiles.append((own or 0.0) + total.get("compile_seconds", 0.0))
        per_iteration = timing.get("seconds_per_iteration", float("nan"))
        steps = total.get("eval_steps", 0)
        per_step = total.get("eval_seconds", 0.0) / steps if steps else 0.0
        saves = total.get("checkpoints", 0)
        per_save = total.get("checkpoint_seconds", 0.0) / saves if saves else 0.0
        config = configs[program]
        limit = 1000 if config.eval_envs else 0
        runs.append(iterations * per_iteration + config.num_evals * limit * per_step + CHECKPOINTS_PER_RUN * per_save)
    parallel = all(t.get("precompile", {}).get("ok") for t in programs.values())
    compile_seconds = max(compiles) if parallel else sum(compiles)
    in_flight = min(int(t.get("in_flight", 1)) for t in programs.values())
    run_seconds = float(np.nansum(runs)) / in_flight
    return {
        "iterations": iterations,
        "parallel": parallel,
        "in_flight": in_flight,
        "compile_seconds": compile_seconds,
        "run_seconds": run_seconds,
        "seconds": compile_seconds + run_seconds,
    }


def _summed(timing: Mapping[str, Any], key: str) -> Any:
    """A program's `key` summed over the calls that worked on it (its `total`), or its one call's
    where it has no total (results written before totals were kept); None where neither has it."""
    return timing.get("total", {}).get(key, timing.get(key))


def _card(device: str) -> str:
    """'gpu:NVIDIA H100 80GB HBM3 x1' -> 'NVIDIA H100 80GB HBM3 x1'; '-' where not recorded."""
    return device.split(":", 1)[-1] if device else "-"


def _num(value: Any, digits: int = 1) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _ci(bootstrap_ci: Any, values: np.ndarray) -> tuple[float, tuple[float, float]]:
    finite = np.asarray(values, np.float64)
    finite = finite[np.isfinite(finite)]
    if not finite.size:
        return float("nan"), (float("nan"), float("nan"))
    mean, low, high = bootstrap_ci(finite)
    return mean, (low, high)


def _programs(result: SweepResult) -> Mapping[str, dict[str, Any]]:
    """program id -> its timing (shared by its configurations)."""
    out: dict[str, dict[str, Any]] = {}
    for c in result.sweep.configurations:
        timing = result.timing.get(c.name, {})
        out.setdefault(str(timing.get("program", c.name)), timing)
    return out

"""Results over tasks: a results folder's tasks taken out or merged in (`drop_tasks`, `merge_tasks`), per-seed
final returns per task, and the paper's per-task statements checked as relations (`compare_claims`).

Each claim (`compare_claims`) states the paper's reading as a relation between two variants on a
task (a >= b, a ~ b, a > b; `verdict` gives the rules) and checks it against the 95% bootstrap CI
of the difference of their mean final returns over seeds, with a margin of 5% of the task's score
range (`score_range`) for a difference too small to matter; the tasks' verdicts are then counted
("on most tasks").
"""

from __future__ import annotations

import dataclasses
import shutil
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ppo_jax.core.config import ConfigError
from ppo_jax.io.stats import bootstrap_ci, bootstrap_difference_ci
from ppo_jax.study.report import Claim, fmt_ci
from ppo_jax.study.results_folder import load_sweep, save_sweep
from ppo_jax.study.sweep import Configuration, SweepResult
from ppo_jax.study.values import final_values


def drop_tasks(out: Path, tasks: Sequence[str]) -> list[str]:
    """Takes `tasks` out of the results folder `out` (their configurations' rows of sweep.json, their
    metrics files and their programs' checkpoints), so that a rerun of them with another set-up
    (which the folder otherwise refuses) starts there; returns the configurations taken out.
    sweep.json is rewritten first (atomically): a folder stopped half-way holds stray files, never
    rows without their metrics. Its wall time and count of calls stay as they were."""
    out = Path(out)
    held = load_sweep(out)
    unknown = sorted(set(tasks) - set(tasks_of(held)))
    if unknown:
        raise ConfigError(f"{str(out)!r} holds no task {unknown[0]!r}; allowed: {', '.join(tasks_of(held))}")
    dropped = [c for c in held.sweep.configurations if c.labels["task"] in tasks]
    names = {c.name for c in dropped}
    kept = tuple(c for c in held.sweep.configurations if c.name not in names)
    result = dataclasses.replace(
        held,
        sweep=dataclasses.replace(held.sweep, configurations=kept),
        metrics={k: v for k, v in held.metrics.items() if k not in names},
        timing={k: v for k, v in held.timing.items() if k not in names},
    )
    save_sweep(result, out, only=set())
    for c in dropped:
        (out / "metrics" / f"{c.name}.npz").unlink(missing_ok=True)
        program = held.timing.get(c.name, {}).get("program")
        if program:
            shutil.rmtree(out / "programs" / str(program), ignore_errors=True)
    return sorted(names)


def merge_tasks(out: Path, source: Path) -> list[str]:
    """Adds the tasks of the results folder `source` (run in a folder of its own: on another machine,
    or in calls of their own) to the results folder `out`, as if they had run there: their
    configurations after `out`'s, their metrics and timings as `source` holds them, the wall times
    and counts of calls summed, the commands joined with " ; ", and `source`'s device as the last
    command's; returns the configurations added. Checkpoints stay in `source`. Another experiment,
    or a task that both folders hold (drop_tasks takes it out of one first), is refused.
    sweep.json is rewritten last (atomically), so a merge stopped half-way leaves stray metrics
    files, never rows without them."""
    held, added = load_sweep(Path(out)), load_sweep(Path(source))
    if added.sweep.experiment != held.sweep.experiment:
        raise ConfigError(
            f"{str(source)!r} holds results of {added.sweep.experiment!r}, not {held.sweep.experiment!r}; "
            "allowed: a folder of the same experiment"
        )
    both = [t for t in tasks_of(added) if t in tasks_of(held)]
    if both:
        raise ConfigError(
            f"{str(out)!r} and {str(source)!r} both hold task {both[0]!r}; allowed: tasks of one folder only "
            "(drop_tasks takes a task out of a folder)"
        )
    commands = [c for c in (held.command, added.command) if c]
    result = dataclasses.replace(
        held,
        sweep=dataclasses.replace(held.sweep, configurations=held.sweep.configurations + added.sweep.configurations),
        metrics={**held.metrics, **added.metrics},
        timing={**held.timing, **added.timing},
        command=" ; ".join(commands),
        wall_seconds=held.wall_seconds + added.wall_seconds,
        device=added.device or held.device,
        calls=held.calls + added.calls,
    )
    save_sweep(result, Path(out), only=set(added.metrics))
    return [c.name for c in added.sweep.configurations]


def tasks_of(result: SweepResult) -> list[str]:
    return list(dict.fromkeys(c.labels["task"] for c in result.sweep.configurations))


def final_returns(result: SweepResult, c: Configuration, upto: int | None = None) -> np.ndarray:
    """Per-seed final returns; `upto`: as they stood after that many iterations."""
    metrics = {k: np.asarray(v) for k, v in result.metrics[c.name].items()}
    metrics = {k: v[:, :upto] if v.ndim >= 2 else v for k, v in metrics.items()}
    return final_values(metrics, result.sweep.final_window)["final_return"]


def iterations_done(result: SweepResult, c: Configuration) -> int:
    return int(np.asarray(result.metrics[c.name]["episode_return"]).shape[1])


# ---- the paper's statements as checked relations ------------------------------------------------

# How the paper relates variant a to variant b on a task. "<=" and "<" are the mirrors of ">=" and
# ">" (b at least as good, b better), for a task the paper names as an exception (clip-vs-kl's
# Humanoid); EITHER is "helps on some tasks, hurts on others", which names no direction per task.
AT_LEAST, COMPARABLE, BETTER, AT_MOST, WORSE, EITHER = ">=", "~", ">", "<=", "<", "either"
RELATIONS = (AT_LEAST, COMPARABLE, BETTER, AT_MOST, WORSE, EITHER)
# The practical-equivalence margin, as a share of the task's score range (`score_range`).
MARGIN_SHARE = 0.05
RULES = {
    AT_LEAST: "differs only if the CI of a - b lies below -m",
    AT_MOST: "differs only if the CI of a - b lies above +m",
    COMPARABLE: "agrees if the CI of a - b meets [-m, +m], else differs",
    BETTER: "differs if the CI of a - b lies below +m (no gain of m), else agrees if it lies above 0, else -",
    WORSE: "differs if the CI of a - b lies above -m (no loss of m), else agrees if it lies below 0, else -",
    EITHER: "no direction to test on one task; helps / hurts: the > rule either way, counted across tasks",
}


def verdict(low: float, high: float, relation: str, margin: float) -> bool | None:
    """Whether [low, high], the 95% CI of mean(a) - mean(b), bears out `relation`, with `margin`
    (>= 0) the difference too small to matter (True agrees, False differs, None: not resolved):

    - a >= b: agrees unless the whole CI lies below -margin; then it differs.
    - a ~ b: agrees if the CI meets [-margin, +margin]; differs otherwise.
    - a > b: differs if the whole CI lies below +margin (no gain as large as the margin: no effect,
      or the reverse; a tie at a ceiling is no evidence that a helps); else agrees if the whole CI
      lies above 0 (a gain these seeds resolve); else None (the CI spans 0 and reaches past +margin).
    - a <= b and a < b: as b >= a and b > a (the CI negated).
    - either: None (the paper names no direction for a task).
    A CI that is not finite (a seed's return is NaN) gives None.
    """
    if relation not in RELATIONS:
        raise ValueError(f"relation {relation!r} is invalid; allowed: {', '.join(RELATIONS)}")
    if relation == EITHER or not (np.isfinite(low) and np.isfinite(high)):
        return None
    if relation in (AT_MOST, WORSE):
        return verdict(-high, -low, AT_LEAST if relation == AT_MOST else BETTER, margin)
    if relation == AT_LEAST:
        return not high < -margin
    if relation == COMPARABLE:
        return low <= margin and high >= -margin
    if high < margin:
        return False
    return True if low > 0 else None


def most_tasks(verdicts: Sequence[bool | None]) -> bool | None:
    """An "on most tasks" statement over the tasks measured so far: agrees if more than half of them
    agree; differs if they could not, even were every unresolved one to agree; None otherwise (and
    with no task measured)."""
    agree, unresolved = sum(v is True for v in verdicts), sum(v is None for v in verdicts)
    if not verdicts:
        return None
    if 2 * agree > len(verdicts):
        return True
    return False if 2 * (agree + unresolved) <= len(verdicts) else None


def some_each_way(helps: Sequence[bool | None], hurts: Sequence[bool | None], every_task: bool) -> bool | None:
    """A "helps on some tasks, hurts on others" statement, from the `BETTER` and `WORSE` verdicts of
    each measured task: agrees once one task of each is resolved; differs only once `every_task`
    (all the paper's tasks) is measured and one way is ruled out on each of them; None otherwise."""
    if any(v is True for v in helps) and any(v is True for v in hurts):
        return True
    ruled_out = all(v is False for v in helps) or all(v is False for v in hurts)
    return False if every_task and helps and ruled_out else None


def score_range(result: SweepResult, task: str, upto: int | None = None) -> float:
    """The task's score scale: how far training moved its return, the best mean final return of the
    task's variants (those of `result`: the comparison's) minus the lowest mean return on any of
    their curves (about the untrained policy's), 0 if not positive. From the curves rather than the
    spread of the final returns, so that runs that all sit at a ceiling (inverted-pendulum's 1000)
    keep a margin, and float noise there cannot decide a verdict."""
    finals, curves = [], []
    for c in result.select(task=task):
        finals.append(np.mean(final_returns(result, c, upto)))
        curves.append(np.mean(np.asarray(result.metrics[c.name]["episode_return"], np.float64)[:, :upto], axis=0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all NaN: no scale, not an error
        scale = np.nanmax(finals) - np.nanmin(np.concatenate(curves))
    return float(scale) if np.isfinite(scale) and scale > 0 else 0.0


def _clean(x: float) -> float:
    return float(np.round(x)) + 0.0  # no "-0" in a table


def compare_claims(
    result: SweepResult,
    label: str,
    a: Any,
    b: Any,
    claim: str,
    relation: str,
    paper: Mapping[str, tuple[str, str]] | None = None,
    *,
    paper_tasks: Sequence[str],
) -> list[Claim]:
    """Per task: variant `a` against `b` (values of `label`) by final return, checked against
    `relation` (the paper's `claim`; `verdict` gives the rules) with the 95% CI of the difference of
    the means (ppo_jax.io.stats.bootstrap_difference_ci) and a margin of MARGIN_SHARE of the task's
    `score_range`; then the tasks' verdicts counted (`most_tasks`, or `some_each_way` for EITHER).
    `paper`: task -> (the paper's reading, its relation) where the paper says something of that task
    alone. `paper_tasks`: every task the paper's statement is over (the count is over those measured)."""
    out, verdicts, directions, tasks = [], {}, {}, tasks_of(result)
    for task in tasks:
        statement, rel = (paper or {}).get(task, (claim, relation))
        found_a, found_b = result.select(task=task, **{label: a}), result.select(task=task, **{label: b})
        if not (found_a and found_b):  # a folder that holds part of a task (a run cut short before a program)
            missing = ", ".join(str(v) for v, found in ((a, found_a), (b, found_b)) if not found)
            out.append(Claim(f"{task}: final return, {a} vs {b}", statement, f"not measured ({missing} not run)", None))
            continue
        (ca,), (cb,) = found_a, found_b
        row, directions[task] = _task_claim(result, task, ca, cb, f"{a}", f"{b}", statement, rel)
        verdicts[task] = row.agrees
        out.append(row)
    if verdicts:
        out.append(_count_claim(a, b, claim, relation, verdicts, directions, paper or {}, paper_tasks))
    if result.sweep.configurations[0].config.iterations < 50:
        out.append(Claim("budget", "1M steps per run, 10 seeds", "quick plumbing run: numbers mean nothing", None))
    return out


def _task_claim(
    result: SweepResult, task: str, ca: Configuration, cb: Configuration, a: str, b: str, statement: str, rel: str
) -> tuple[Claim, tuple[bool | None, bool | None]]:
    """One task's claim, and whether a helps and whether it hurts there (the BETTER and WORSE rules)."""
    # A run cut short (SIGTERM) is compared at the iterations both runs did, and says so.
    upto = min(iterations_done(result, ca), iterations_done(result, cb))
    ra, rb = final_returns(result, ca, upto), final_returns(result, cb, upto)
    ma, mb, d = bootstrap_ci(ra), bootstrap_ci(rb), bootstrap_difference_ci(ra, rb)
    scale = score_range(result, task, upto)
    margin = MARGIN_SHARE * scale
    directions = (verdict(d[1], d[2], BETTER, margin), verdict(d[1], d[2], WORSE, margin))
    cut = "" if upto == ca.config.iterations else f" (at iteration {upto} of {ca.config.iterations}: cut short)"
    difference = fmt_ci(_clean(d[0]), [_clean(x) for x in d[1:]], 0)
    measured = f"{fmt_ci(ma[0], ma[1:], 0)} vs {fmt_ci(mb[0], mb[1:], 0)}; a - b {difference}"
    if rel == EITHER:
        measured += f": {_direction(*directions)}"
    tested = f"{a} vs {b}" if rel == EITHER else f"{a} {rel} {b}"
    tolerance = f"{tested}: {RULES[rel]}; m = {margin:.0f} ({MARGIN_SHARE:.0%} of the score range {scale:.0f})"
    if cut:
        tolerance += f"; verdict at iteration {upto}"
    if not np.all(np.isfinite(d)):
        tolerance += "; no verdict: a seed's final return is not finite"
    what = f"{task}: final return, {a} vs {b}{cut}"
    return Claim(what, statement, measured, verdict(d[1], d[2], rel, margin), tolerance), directions


def _direction(helps: bool | None, hurts: bool | None) -> str:
    if helps or hurts:
        return "helps" if helps else "hurts"
    return "no gain of m either way" if helps is False and hurts is False else "not resolved"


def _count_claim(
    a: Any,
    b: Any,
    claim: str,
    relation: str,
    verdicts: Mapping[str, bool | None],
    directions: Mapping[str, tuple[bool | None, bool | None]],
    paper: Mapping[str, tuple[str, str]],
    paper_tasks: Sequence[str],
) -> Claim:
    """The per-task verdicts counted, over the tasks measured so far (of the paper's `paper_tasks`)."""
    k, so_far = len(verdicts), f"the {len(verdicts)} task(s) measured so far (of the paper's {len(paper_tasks)})"
    if relation == EITHER:
        helps, hurts = [h for h, _ in directions.values()], [t for _, t in directions.values()]
        measured = f"helps on {sum(v is True for v in helps)}, hurts on {sum(v is True for v in hurts)} of {k}"
        every_task = set(paper_tasks) <= set(verdicts)
        tolerance = (
            f"agrees once a task each way is resolved (the > rule each way); differs only once all "
            f"{len(paper_tasks)} are measured and one way is ruled out on each; over {so_far}"
        )
        return Claim(
            f"tasks where {a} helps / hurts against {b}",
            claim,
            measured,
            some_each_way(helps, hurts, every_task),
            tolerance,
        )
    exceptions = [f"{t}: {a} {paper[t][1]} {b}" for t in verdicts if t in paper and paper[t][1] != relation]
    what = f"tasks where {a} {relation} {b}" + (f" ({'; '.join(exceptions)})" if exceptions else "")
    agree = sum(v is True for v in verdicts.values())
    differ, unresolved = sum(v is False for v in verdicts.values()), sum(v is None for v in verdicts.values())
    measured = f"{agree} of {k}" + (f" ({differ} differ, {unresolved} not resolved)" if agree < k else "")
    tolerance = f"agrees if more than half of {so_far} agree; differs if they cannot"
    return Claim(f"{what}, per-task verdicts", claim, measured, most_tasks(list(verdicts.values())), tolerance)

"""An experiment's output files from its results: results.csv, summary.json, report.md and the figures.

Everything here reads a `ppo_jax.study.sweep.SweepResult` (fresh, or loaded from a folder), so that a run made on
a machine without matplotlib can have its figures and report drawn later (`write_outputs` again).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ppo_jax.io.atomic import atomic_write, write_json
from ppo_jax.io.results import csv_text
from ppo_jax.study.experiment import description_of
from ppo_jax.study.sweep import SweepResult
from ppo_jax.study.values import final_values, summarize


@dataclasses.dataclass(frozen=True)
class Claim:
    """One of the paper's claims beside this project's number for it."""

    what: str  # e.g. "P(converge) at n = 100, clip"
    paper: str  # the paper's figure as text; "(ref)": from the authors' code
    measured: str  # this run's number, with its 95% interval
    agrees: bool | None  # within the stated tolerance; None (shown "-"): not measured, not resolved, or nothing to test
    tolerance: str = ""  # what "agrees" was tested against
    note: str = ""  # why it differs, where known (shown when it does)


def fmt_ci(mean: float, interval: Any, digits: int = 2) -> str:
    low, high = interval
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def seed_values(module: ModuleType, result: SweepResult) -> dict[str, dict[str, np.ndarray]]:
    """configuration name -> per-seed values, the experiment's own where it defines them."""
    own: Callable | None = getattr(module, "seed_values", None)
    out = {}
    for c in result.sweep.configurations:
        values = final_values(result.metrics[c.name], result.sweep.final_window)
        if own is not None:
            values.update(own(result, c))
        out[c.name] = values
    return out


def summaries(module: ModuleType, result: SweepResult) -> dict[str, dict[str, Any]]:
    return {name: summarize(values) for name, values in seed_values(module, result).items()}


def write_outputs(module: ModuleType, result: SweepResult, out: Path, figures: bool = True) -> list[Path]:
    """results.csv, summary.json, report.md and (with matplotlib, if `figures`) the figures; returns
    the figure paths."""
    out = Path(out)
    per_seed = seed_values(module, result)
    rows, configurations = [], []
    for c in result.sweep.configurations:
        values = per_seed[c.name]
        for s, seed in enumerate(c.seeds):
            rows.append(
                {"configuration": c.name, **c.labels, "seed": seed, **{k: _scalar(v[s]) for k, v in values.items()}}
            )
        configurations.append(
            {
                "name": c.name,
                "labels": dict(c.labels),
                "env": c.env_name,
                "seeds": len(c.seeds),
                **result.timing.get(c.name, {}),
                **summarize(values),
            }
        )
    # Configurations of one sweep may record different values (a discrete bandit beside a
    # continuous one): one header for all, empty cells where a configuration has no such value.
    header = list(dict.fromkeys(k for row in rows for k in row))
    rows = [{k: row.get(k, "") for k in header} for row in rows]
    atomic_write(out / "results.csv", lambda f: f.write(csv_text(rows)))
    write_json(
        out / "summary.json",
        {
            "experiment": result.sweep.experiment,
            "command": result.command,
            "device": result.device,
            "wall_seconds": result.wall_seconds,
            "calls": result.calls,
            "final_return_window": result.sweep.final_window,
            "configurations": configurations,
        },
    )
    drawn: list[Path] = []
    missing = None
    if figures:
        try:  # optional: matplotlib draws the figures
            import matplotlib  # noqa: F401
        except ImportError:
            missing = "matplotlib is not installed here: draw them with ppo-jax experiment --replot DIR"
        else:
            drawn = list(module.figures(result, out))
    text = report_text(module, result, drawn, out, missing)
    sections: Callable | None = getattr(module, "report_sections", None)
    if sections is not None:  # an experiment's own tables (it may write files of its own beside)
        text += "\n" + sections(result, out)
    atomic_write(out / "report.md", lambda f: f.write(text))
    return drawn


def _scalar(v: Any) -> Any:
    v = np.asarray(v).item()
    return int(v) if isinstance(v, bool) else v


def devices_of(result: SweepResult) -> list[str]:
    """The cards the results ran on: each configuration's (its timing's `device`, recorded per call
    that ran it), else the folder's (the last command's), sorted."""
    return sorted(({t.get("device") or result.device for t in result.timing.values()} | {result.device}) - {""})


def report_text(
    module: ModuleType, result: SweepResult, figures: list[Path], out: Path, missing: str | None = None
) -> str:
    claims = module.claims(result)
    devices = devices_of(result)
    mark = {True: "yes", False: "**no**", None: "-"}
    lines = [
        f"# {result.sweep.experiment}",
        "",
        description_of(module, result.sweep),
        "",
        f"- command: `{result.command}`" if result.command else "- command: (not recorded)",
        (
            f"- devices: {', '.join(devices)} (the last command's: {result.device}); "
            if len(devices) > 1
            else f"- device: {result.device}; "
        )
        + (
            f"wall time {result.wall_seconds:.0f} s (compilation included)"
            + (f", summed over {result.calls} command(s)" if result.calls > 1 else "")
            if result.wall_seconds
            else "wall time not recorded (the results were saved as each program ended)"
        ),
        f"- configurations: {len(result.sweep.configurations)}, seeds each: "
        f"{sorted({len(c.seeds) for c in result.sweep.configurations})}",
        "",
        "| claim | paper | measured here (95% CI) | agrees | tolerance |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {c.what} | {c.paper} | {c.measured} | {mark[c.agrees]} | {c.tolerance} |" for c in claims]
    lines += ["", "## Where the numbers differ", "", *differ_lines(claims), "", "## Figures", ""]
    if missing:
        lines.append(f"Not drawn: {missing}.")
    for path in figures:
        rel = Path(path).relative_to(out) if Path(path).is_relative_to(out) else Path(path)
        lines.append(f"![{rel.stem}]({rel.as_posix()})")
    lines.append("")
    return "\n".join(lines)


def differ_lines(claims: list[Claim]) -> list[str]:
    """The report's "Where the numbers differ": each claim that differs, and how many claims have no
    verdict at all, so that a table of "-" does not read as one in which everything agreed."""
    differ = [c for c in claims if c.agrees is False]
    lines = [f"- **{c.what}**: paper {c.paper}, measured {c.measured}. {c.note or 'Reason not known.'}" for c in differ]
    unchecked = [c for c in claims if c.agrees is None]
    if not unchecked:
        return lines or ["Nowhere beyond the stated tolerances."]
    not_measured = sum(c.measured.startswith("not measured") for c in unchecked)
    no_figure = sum(c.paper in ("", "-") and not c.measured.startswith("not measured") for c in unchecked)
    reasons = [
        f"{n} {why}"
        for n, why in (
            (not_measured, "not measured"),
            (no_figure, "with no paper figure to test"),
            (len(unchecked) - not_measured - no_figure, "not resolved by these runs or not checkable yet"),
        )
        if n
    ]
    tally = f"{len(unchecked)} of the {len(claims)} claims have no verdict (-): {', '.join(reasons)}."
    checked = len(claims) - len(unchecked)
    if differ:
        return lines + [f"- {tally}"]
    if checked:
        return [f"None of the {checked} claims checked differs beyond its tolerance; {tally}"]
    return [f"Nothing was checked: {tally}"]

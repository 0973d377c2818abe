"""A sweep's results folder: `sweep.json` and `metrics/NAME.npz` written and read back (`save_sweep`,
`load_sweep`), and what a folder already holds of a sweep that resumes there.

`sweep.json` holds the set-up, timings and the command, and one `metrics/NAME.npz` per configuration
[seeds, iterations, ...] per metric, and the advantage histogram's bin edges beside it
(ppo_jax.io.results.with_bin_edges), so that figures and the report can be redrawn later from the
folder alone (`load_sweep`), e.g. on a machine with matplotlib after a GPU run on one without. Given
that folder (ppo_jax.study.runner.run_sweep(..., out=DIR)), a sweep is resumable: each program's
configurations are saved as soon as it finishes (and `sweep.json` with them), a program checkpoints
as it runs (`DIR/programs/ID/checkpoints/`, with `checkpoints_per_run`), and a rerun into the same
folder skips the finished programs and resumes a program cut short from its newest checkpoint, bit
for bit.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ppo_jax.core.config import ConfigError
from ppo_jax.io.atomic import atomic_write, write_json
from ppo_jax.io.results import with_bin_edges, without_bin_edges
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult

SWEEP_VERSION = 1


def save_sweep(result: SweepResult, out: Path, only: set[str] | None = None) -> None:
    """sweep.json and metrics/NAME.npz (each written atomically); with `only`, the metrics of those
    configurations alone (the others' files are already in `out`)."""
    out = Path(out)
    for name, metrics in result.metrics.items():
        if only is not None and name not in only:
            continue
        arrays = with_bin_edges(metrics)
        atomic_write(out / "metrics" / f"{name}.npz", lambda f, a=arrays: np.savez_compressed(f, **a), binary=True)
    write_json(
        out / "sweep.json",
        {
            "version": SWEEP_VERSION,
            "experiment": result.sweep.experiment,
            "command": result.command,
            "final_window": result.sweep.final_window,
            **({"metrics": list(result.sweep.metrics)} if result.sweep.metrics is not None else {}),
            "wall_seconds": result.wall_seconds,
            "calls": result.calls,
            "device": result.device,
            "configurations": [
                dict(c.to_dict(), timing=result.timing.get(c.name, {})) for c in result.sweep.configurations
            ],
        },
    )


def load_sweep(out: Path) -> SweepResult:
    """The SweepResult saved in `out` by `save_sweep`; a ConfigError if `out` holds none. Its metrics
    are those the sweep computed: the advantage histogram's edges stay in the files."""
    out = Path(out)
    try:
        data = json.loads((out / "sweep.json").read_text())
        if data.get("version") != SWEEP_VERSION:
            raise ConfigError(
                f"{str(out)!r}: sweep.json has version {data.get('version')!r}; allowed: version {SWEEP_VERSION}"
            )
        configurations = tuple(Configuration.from_dict(c) for c in data["configurations"])
        metrics = {}
        for c in configurations:
            with np.load(out / "metrics" / f"{c.name}.npz") as f:
                metrics[c.name] = without_bin_edges({k: f[k] for k in f.files}, f"metrics/{c.name}.npz")
    except (OSError, ValueError, KeyError, TypeError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(
            f"{str(out)!r} holds no readable experiment results ({type(err).__name__}: {err}); "
            "allowed: a folder written by ppo-jax experiment"
        ) from None
    kept = data.get("metrics")
    metrics_kept = None if kept is None else tuple(kept)
    sweep = Sweep(data["experiment"], configurations, data.get("final_window", 1), metrics_kept)
    timing = {c["name"]: c.get("timing", {}) for c in data["configurations"]}
    return SweepResult(
        sweep,
        metrics,
        timing,
        data.get("command", ""),
        data.get("wall_seconds", 0.0),
        data.get("device", ""),
        calls=data.get("calls", 0),
    )


def held_results(sweep: Sweep, out: Path) -> SweepResult:
    """What `out` holds of earlier runs of this experiment (nothing, for a new folder); a ConfigError
    if it holds another experiment, or a configuration of the same name with another set-up."""
    out = Path(out)
    if not (out / "sweep.json").exists():
        return SweepResult(dataclasses.replace(sweep, configurations=()), {}, {})
    held = load_sweep(out)
    if held.sweep.experiment != sweep.experiment:
        raise ConfigError(
            f"--out {str(out)!r} holds results of {held.sweep.experiment!r}, not {sweep.experiment!r}; "
            "allowed: a new folder, or the same experiment's"
        )
    if (held.sweep.final_window, held.sweep.metrics) != (sweep.final_window, sweep.metrics):
        # The folder's sweep.json keeps one window and one list of kept metrics for all its results.
        raise ConfigError(
            f"--out {str(out)!r} holds results of {sweep.experiment!r} with another final-return window or "
            "other kept metrics (another part of it: range-considered's bandits and its --tasks part each "
            "need a folder of their own); allowed: a new folder, or one of the same part"
        )
    wanted = {c.name: c for c in sweep.configurations}
    for c in held.sweep.configurations:
        if c.name in wanted and wanted[c.name].to_dict() != c.to_dict():
            raise ConfigError(
                f"--out {str(out)!r} holds {c.name!r} run with another set-up (other --seeds, --set or "
                "--quick); allowed: the same options as before, or a new folder"
            )
    return held


def run_finished(c: Configuration, timing: Mapping[str, Any]) -> bool:
    """Whether `c`'s run is over: every iteration done, or stopped by the divergence guard (a rerun
    would diverge again); a run stopped by a signal is not."""
    return timing.get("iterations_done") == c.config.iterations or timing.get("stop_reason") == "diverged"


def holds_complete(held: SweepResult, c: Configuration) -> bool:
    """Whether the folder holds `c`'s finished results (not a run cut short)."""
    return c.name in held.metrics and run_finished(c, held.timing.get(c.name, {}))


def joined(held: Sweep, sweep: Sweep) -> Sweep:
    """The folder's configurations followed by this sweep's new ones."""
    names = {c.name for c in held.configurations}
    return dataclasses.replace(
        sweep, configurations=held.configurations + tuple(c for c in sweep.configurations if c.name not in names)
    )


def ordered(held: SweepResult, sweep: Sweep) -> SweepResult:
    """`held` with its set-up extended by this sweep's configurations that have results."""
    union = joined(held.sweep, sweep)
    kept = tuple(c for c in union.configurations if c.name in held.metrics)
    return dataclasses.replace(held, sweep=dataclasses.replace(union, configurations=kept))

"""A multi-process run's per-process result parts: each process writes its own seeds' metrics, and
process 0 merges every part into the run's single result.

In a multi-process run each process holds the results of its own block of seeds
(ppo_jax.run.sharding). `gather_result` has every process write its part to
`RUN/parts/process-KKKKK/` (metrics.npz with a `seed` column, timing.json), waits for all of them,
and on process 0 merges the parts in seed order and removes them, so that the run folder ends up
as a single-process run of the same seeds leaves it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ppo_jax.io.atomic import atomic_write
from ppo_jax.run.sharding import barrier


def part_dir(run_dir: str | Path, process: int) -> Path:
    """The folder of process `process`'s part of the run in `run_dir`."""
    return Path(run_dir) / "parts" / f"process-{process:05d}"


def write_part(folder: Path, result: Any) -> None:
    """A `RunResult`'s seeds, metrics and times as one part (metrics.npz, timing.json in `folder`)."""
    arrays = dict(result.metrics, seed=np.asarray(result.seeds, np.int64))
    atomic_write(folder / "metrics.npz", lambda f: np.savez(f, **arrays), binary=True)
    atomic_write(
        folder / "timing.json",
        lambda f: json.dump({"compile_seconds": result.compile_seconds, "run_seconds": result.run_seconds}, f),
    )


def merge_parts(run_dir: str | Path, processes: int) -> tuple[dict[str, np.ndarray], list[int], list[dict[str, Any]]]:
    """(metrics of all seeds in seed order, the seeds, each part's timing) from the folders
    `part_dir(run_dir, k)` that processes 0..processes-1 wrote (metrics.npz, timing.json)."""
    pieces, timings = [], []
    for k in range(processes):
        folder = part_dir(run_dir, k)
        with np.load(folder / "metrics.npz") as data:
            pieces.append({name: data[name] for name in data.files})
        timings.append(json.loads((folder / "timing.json").read_text()))
    seeds = [int(s) for p in pieces for s in p["seed"]]
    names = [n for n in pieces[0] if n != "seed"]
    metrics = {n: np.concatenate([p[n] for p in pieces if len(p["seed"])], axis=0) for n in names}
    return metrics, seeds, timings


def gather_result(run_dir: str | Path, result: Any) -> Any:
    """A multi-process run's result, every seed's: each process writes its own seeds' metrics to
    `part_dir(run_dir, k)`, all wait, and process 0 reads every part back and returns the whole
    `RunResult` (compile and run time: the slowest process's), removing the parts so that the
    folder ends up as a single-process run's. Other processes return their own `result`."""
    me = jax.process_index()
    folder = part_dir(run_dir, me)
    write_part(folder, result)
    barrier(f"ppo-jax gather {folder.parent}")
    if me != 0:
        return result
    metrics, seeds, timings = merge_parts(run_dir, jax.process_count())
    shutil.rmtree(folder.parent, ignore_errors=True)
    return dataclasses.replace(
        result,
        seeds=seeds,
        metrics=metrics,
        compile_seconds=max(t["compile_seconds"] for t in timings),
        run_seconds=max(t["run_seconds"] for t in timings),
    )

"""A run's result: `RunResult` (the metrics, the final state, how the run ended) and its costs.

`RunResult.cost()` is what every call that worked on a run spent on it (a resumed run adds the
calls before it, as its checkpoint recorded them); `timing()` is the record `timing.json` and a
sweep's results keep. A packed program's groups that stopped early are `GroupStop`s.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ppo_jax.core.config import PPOConfig
from ppo_jax.core.train import TrainState
from ppo_jax.run.runtime import device_description


@dataclasses.dataclass
class RunResult:
    """What run_seeds returns: a configuration's metrics and final state, and how the run ended and what it cost."""

    config: PPOConfig
    seeds: list[int]
    metrics: dict[str, np.ndarray]  # each [seeds, iterations, ...]
    state: TrainState  # final state of every seed (leading axis: seeds)
    compile_seconds: float
    run_seconds: float
    # How the run ended; the defaults describe a run that went from iteration 0 to the end.
    iterations_done: int | None = None  # None: config.iterations
    resumed_from: int = 0  # iteration the run started from (a checkpoint's)
    stop_reason: str | None = None  # None, "interrupted" or "diverged"
    diverged: dict[int, int] = dataclasses.field(default_factory=dict)  # seed -> first bad iteration (1-based)
    checkpoint: Path | None = None  # newest complete checkpoint written or resumed from
    mesh: dict[str, Any] | None = None  # how seeds and envs lay on the devices (ppo_jax.run.sharding)
    # Seconds of each program's compilation (and the init's first run) within compile_seconds. The
    # parts overlap (the chunk and the evaluation compile in threads beside the init), so they may
    # add up to more than compile_seconds, which is the wall time until the first chunk's dispatch.
    compile_breakdown: dict[str, float] = dataclasses.field(default_factory=dict)
    # Packed programs: group index -> how that group stopped early (see GroupStop; states unpadded).
    stopped_groups: dict[int, GroupStop] = dataclasses.field(default_factory=dict)
    program_runs: int | None = None  # runs in the program this result came from (None: len(seeds))
    # Within run_seconds: the evaluations (each timed from its chunk's end to its result) and the
    # checkpoint writes.
    eval_seconds: float = 0.0
    evaluations: int = 0
    eval_steps: int = 0  # the evaluations' loop steps (each as long as its longest episode), summed
    checkpoint_seconds: float = 0.0
    checkpoints: int = 0
    # What the calls before this one spent on the run (a resumed run; from its checkpoint), and
    # how many there were: RunResult.cost() adds this call's.
    cost_before: dict[str, float] = dataclasses.field(default_factory=dict)
    # The programs loaded as another process compiled them (run_seeds' `executables`), not compiled.
    loaded: tuple[str, ...] = ()

    @property
    def done(self) -> int:
        return self.config.iterations if self.iterations_done is None else self.iterations_done

    @property
    def completed(self) -> bool:
        return self.stop_reason is None and self.done >= self.config.iterations

    @property
    def steps_per_second(self) -> float:
        """Environment steps of all runs of the program together per second of compiled run time
        (compile excluded); of this process's part only, for a resumed run."""
        runs = len(self.seeds) if self.program_runs is None else self.program_runs
        return runs * (self.done - self.resumed_from) * self.config.batch_size / max(self.run_seconds, 1e-9)

    @property
    def seconds_per_iteration(self) -> float:
        """Seconds of one training iteration of the program in this call: run time less the
        evaluations and checkpoints, per iteration done (NaN if none was)."""
        done = self.done - self.resumed_from
        train = self.run_seconds - self.eval_seconds - self.checkpoint_seconds
        return train / done if done > 0 else float("nan")

    def call_cost(self) -> dict[str, float]:
        """What this call spent on the run: compile, run (evaluations and checkpoint writes
        included), evaluation and checkpoint seconds, and their counts."""
        return {
            "compile_seconds": self.compile_seconds,
            "run_seconds": self.run_seconds,
            "eval_seconds": self.eval_seconds,
            "evaluations": self.evaluations,
            "eval_steps": self.eval_steps,
            "checkpoint_seconds": self.checkpoint_seconds,
            "checkpoints": self.checkpoints,
        }

    def cost(self) -> dict[str, float]:
        """call_cost summed over every call that worked on the run (this one and those it resumed
        from), with their number, `calls`."""
        return added(self.cost_before, {**self.call_cost(), "calls": 1})

    def timing(self) -> dict[str, Any]:
        return {
            "steps_per_second": self.steps_per_second,
            **self.call_cost(),
            "seconds_per_iteration": self.seconds_per_iteration,
            "total": self.cost(),
            "device": device_description(),
            "jax_version": jax.__version__,
            "mesh": self.mesh,
            "compile_breakdown": self.compile_breakdown,
            "program_runs": len(self.seeds) if self.program_runs is None else self.program_runs,
        }


def added(*costs: dict[str, float]) -> dict[str, float]:
    """Costs (RunResult.call_cost's keys, and `calls`) summed key by key."""
    keys = dict.fromkeys(k for cost in costs for k in cost)
    return {k: sum(cost.get(k, 0) for cost in costs) for k in keys}


@dataclasses.dataclass(frozen=True)
class GroupStop:
    """A group of a packed program that diverged while the others ran on."""

    done: int  # the iteration its results end at (the end of the chunk that went bad)
    state: TrainState | None  # the padded states at that iteration (None: resumed past it)
    diverged: dict[int, int]  # lane -> first bad iteration (1-based)

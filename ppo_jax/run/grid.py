"""A grid of hyperparameters over seeds: every grid point run with the same seeds in one program, and
each point's mean over its seeds with a 95% interval.

    grid = ppo_jax.Hyperparams.grid(config, lr=[0.1, 0.03], kl_beta=[1.0, 3.0])   # 4 points
    runs = ppo_jax.grid_runs(grid, seeds=range(5))                                # 20 runs
    state, metrics = jax.jit(jax.vmap(trainer.train))(runs.keys, runs.hparams)
    for point in runs.summary(metrics["p_optimal"][:, -1]):
        print(point)  # {'lr': 0.1, 'kl_beta': 1.0, 'mean': ..., 'ci95': [low, high], 'seeds': 5}

Run r is grid point r // S with seed `seeds[r % S]` (S seeds): a point's runs are contiguous, and
every point runs the same seeds, so two points differ in their values and not in their seeds'
luck, which a grid of one seed per point confounds. `summary` gives each point's mean with the
percentile-bootstrap 95% interval (ppo_jax.io.stats.bootstrap_ci), which stays inside the range
of the seeds' values, so a probability's interval stays in [0, 1].
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.core.config import SWEEPABLE, ConfigError, seed_list
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.io.stats import bootstrap_ci
from ppo_jax.run.starts import seed_keys


@dataclasses.dataclass(frozen=True)
class GridRuns:
    """The runs of `grid`'s points (P) times `seeds` (S), aligned: run r is point r // S, seed r % S."""

    grid: Hyperparams  # [P] points
    seeds: tuple[int, ...]
    keys: jax.Array  # [P * S]: seed_keys(seeds), once per point
    hparams: Hyperparams  # [P * S]: each point's values, once per seed

    @property
    def points(self) -> int:
        return int(np.shape(self.grid.lr)[0])

    def per_point(self, values: Any) -> np.ndarray:
        """Per-run values [P * S, ...] (e.g. a metric's last iteration) as [P, S, ...]."""
        values = np.asarray(values)
        runs = self.points * len(self.seeds)
        if values.ndim == 0 or values.shape[0] != runs:
            raise ConfigError(
                f"values of shape {values.shape} do not match the grid's runs; allowed: an array of "
                f"{runs} rows ({self.points} points x {len(self.seeds)} seeds), one per run"
            )
        return values.reshape((self.points, len(self.seeds)) + values.shape[1:])

    def swept(self) -> dict[str, np.ndarray]:
        """The fields whose value differs between points: name -> [P] values."""
        columns = {name: np.asarray(getattr(self.grid, name)) for name in SWEEPABLE}
        return {name: v for name, v in columns.items() if len(np.unique(v)) > 1}

    def summary(self, values: Any) -> list[dict[str, Any]]:
        """Per point: its swept values, the mean of `values` ([P * S] per-run numbers) over its seeds,
        `ci95` (the percentile-bootstrap 95% interval of that mean) and the number of seeds; seeds
        whose value is NaN or infinite (a diverged run) are left out and counted in `excluded`."""
        table = np.asarray(self.per_point(values), np.float64)
        if table.ndim != 2:
            raise ConfigError(
                f"values of shape {np.shape(values)} are not one number per run; allowed: an array of "
                f"shape ({table.shape[0] * table.shape[1]},), e.g. a metric's last iteration"
            )
        swept = self.swept()
        out = []
        for p, row in enumerate(table):
            finite = row[np.isfinite(row)]
            mean, low, high = bootstrap_ci(finite) if finite.size else (float("nan"),) * 3
            point = {name: float(str(v[p])) for name, v in swept.items()}  # float32 at its shortest
            point.update(mean=mean, ci95=[low, high], seeds=int(finite.size), excluded=int(row.size - finite.size))
            out.append(point)
        return out


def grid_runs(grid: Hyperparams, seeds: Sequence[int]) -> GridRuns:
    """Every point of `grid` (a batch of Hyperparams, e.g. `Hyperparams.grid`) with every seed of
    `seeds`; ConfigError for a grid that is one run's values or for bad seeds (anything but
    distinct integers in [0, 2^32): ppo_jax.core.config.seed_list)."""
    if any(np.ndim(x) != 1 for x in grid):
        raise ConfigError(
            "the grid holds one run's values (scalars); allowed: a batch such as Hyperparams.grid(config, lr=[...])"
        )
    seeds = tuple(seed_list(seeds))
    points = int(np.shape(grid.lr)[0])
    hparams = jax.tree_util.tree_map(lambda x: jnp.repeat(x, len(seeds), axis=0), grid)
    keys = seed_keys(list(seeds) * points)
    return GridRuns(grid, seeds, keys, hparams)

"""Where a run starts: the seeds' keys, the batched init, the inputs laid over the devices, and the
state the chunks start from (a fresh init's, or a checkpoint's).

run_seeds takes these steps in order: `seed_keys`, `vmapped_init`, `place_run` (the mesh and the
inputs on it), then `fresh_start` or `restored_start`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ppo_jax.core.config import seed_list
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.core.train import Trainer, TrainState
from ppo_jax.run import checkpoint as ckpt
from ppo_jax.run import sharding
from ppo_jax.run.lowering import Compiler


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """One key per seed: seed k gets `jax.random.key(k)`, alone or in a batch. `seeds` is a
    sequence of integers in [0, 2^32) (`range(10)`: seeds 0..9); anything else is a ConfigError
    naming the bad value (ppo_jax.core.config.seed_list): a float, even 2.0, or a bare integer
    (seed n alone, or n seeds?). A seed may repeat, giving equal keys (a grid's points share
    their seeds); run_seeds, run_packed and grid_runs refuse a repeat within one configuration."""
    values = seed_list(seeds, distinct=False)
    return jax.vmap(jax.random.key)(jnp.asarray(values, dtype=jnp.uint32))


InitFn = Callable[[jax.Array, Any], TrainState]  # (keys [S], hyperparameters [S] or None) -> states [S]
Setup = Callable[[TrainState, jax.Array], TrainState]  # (states [S], the seeds' keys [S]) -> states [S]


def vmapped_init(trainer: Trainer, hparams: Hyperparams | None, setup: Setup | None = None) -> InitFn:
    """`trainer.init` over a batch of seeds (and of `hparams`, when given), followed by `setup`."""
    vinit = jax.vmap(trainer.init, in_axes=(0, None if hparams is None else 0))
    if setup is None:
        return vinit
    return lambda keys, hp: setup(vinit(keys, hp), keys)


@dataclasses.dataclass(frozen=True)
class Placement:
    """A run's inputs laid over the devices: seeds padded to fill the mesh, every array placed on it."""

    layout: sharding.Layout
    shardings: Any  # a tree of shardings like the vmapped state
    by_seed: Any  # the sharding of arrays that have only the seeds axis split
    keys: jax.Array  # one key per padded seed, placed
    hparams: Hyperparams | None  # padded and placed (None: the config's defaults)
    template: TrainState  # the padded state as abstract values with shardings: programs are lowered for it
    stored: TrainState  # the unpadded state as abstract values: what a checkpoint holds


def place_run(
    vinit: InitFn,
    keys: jax.Array,
    hparams: Hyperparams | None,
    envs_per_seed: int,
    devices: int | None,
    env_shards: int | None,
) -> Placement:
    """The layout for `keys`' seeds (ppo_jax.run.sharding.make_layout) and the run's inputs on it."""
    stored = jax.eval_shape(vinit, keys, hparams)
    layout = sharding.make_layout(int(keys.shape[0]), envs_per_seed, devices, env_shards)
    shardings, by_seed = layout.state_shardings(stored), layout.seeds_sharding()
    keys, hparams = layout.place(layout.pad(keys), by_seed), layout.place(layout.pad(hparams), by_seed)
    template = layout.abstract(stored, shardings)  # from the unpadded shapes: an MJX init takes seconds to trace
    return Placement(layout, shardings, by_seed, keys, hparams, template, stored)


@dataclasses.dataclass(frozen=True)
class Start:
    """The state the chunks start from: a fresh init's, or a checkpoint's."""

    state: TrainState  # padded and placed like Placement.template
    done: int  # iterations already done
    pieces: list[dict[str, np.ndarray]]  # host metrics of those iterations ([seeds, iterations, ...])
    chunk: int  # iterations per compiled chunk
    checkpoint: Path | None = None  # the checkpoint it was restored from
    seconds: dict[str, float] = dataclasses.field(default_factory=dict)  # init's compile and run
    cost_before: dict[str, float] = dataclasses.field(default_factory=dict)  # the checkpoint's (RunResult.cost)


def fresh_start(vinit: InitFn, placement: Placement, chunk: int, compiler: Compiler) -> Start:
    """Every seed's initial state, from a compiled init: iteration 0 of a fresh run."""
    begin = time.perf_counter()
    init = compiler("init", jax.jit(vinit, out_shardings=placement.shardings), placement.keys, placement.hparams)
    compiled = time.perf_counter()
    state = jax.block_until_ready(init(placement.keys, placement.hparams))
    seconds = {"init_compile": compiled - begin, "init_run": time.perf_counter() - compiled}
    return Start(state, 0, [], chunk, seconds=seconds)


def restored_start(directory: Path, placement: Placement, iterations: int) -> Start:
    """The newest complete checkpoint in `directory`, placed on the run's layout, with the chunk
    length it records (the resumed run replays the original's programs); CheckpointError if
    there is none or its chunk does not fit this run's `iterations`."""
    found = ckpt.latest(directory)
    if found is None:
        raise ckpt.CheckpointError(f"no complete checkpoint in {str(directory)!r}; allowed: a run folder with one")
    checkpoint, manifest = found
    state, metrics, done = ckpt.restore(checkpoint, manifest, placement.stored)
    chunk = int(manifest["chunk"])
    if done % chunk or iterations % chunk:
        raise ckpt.CheckpointError(
            f"checkpoint {str(checkpoint)!r} records chunk {chunk}, which does not "
            f"divide iteration {done} of {iterations}; allowed: a checkpoint of this run"
        )
    layout = placement.layout
    cost = dict(manifest.get("extra", {}).get("cost", {}))
    return Start(
        layout.place(layout.pad(state), placement.shardings), done, [metrics], chunk, checkpoint, cost_before=cost
    )

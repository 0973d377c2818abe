"""Lays a run's batch axes (seeds, and the parallel envs of each seed) over a device mesh, on one host or many.

What is sharded, and why:

- The mesh has two axes, `("seeds", "envs")`. Every leaf of the vmapped `TrainState` has a leading
  seeds axis, split over "seeds"; the leaves of `env_state` (and the return scaler's per-env
  returns) have the seed's envs as their second axis, split over "envs". Metrics ([seeds, chunk,
  ...]) are split over "seeds" only.
- The program itself is not changed: `init` and `step` are the same vmapped functions, compiled
  with these shardings as their input and output shardings, and XLA's SPMD partitioner splits
  them. Seeds are independent, so a seeds-only mesh needs no communication at all. With envs
  split, the partitioner inserts what the math needs: the means over a seed's batch (advantage
  normalisation, losses, gradients, observation statistics) become all-reduces over "envs", and
  the shuffle into minibatches (a gather across the whole batch) becomes an all-gather. That is
  the same math, reduced in another order, so it agrees to float rounding (see README).
- By default every device goes to "seeds": no communication, and each seed's computation is the
  one a single device runs, so the results are the same bit for bit (tests/test_sharding.py,
  1 vs 4 CPU devices). `env_shards=k` splits each seed's envs over k devices instead, for a
  seed too big for one device (thousands of MJX envs). Its reductions run in another order, so
  it agrees with one device to float32 rounding (about 3e-7 after a few iterations), and a run
  that amplifies rounding (Adam on arms no sample visited: the 100-arm bandit with 32 samples)
  drifts further, by about 1e-2 after 20 iterations. On a CPU it is also slower (about half the
  bandit's steps/s), so it is opt-in.
- Seeds that do not divide over the "seeds" axis are padded with copies of the last seed (their
  results are dropped on the host), and so are runs that would leave a device one seed of
  several (see make_layout); envs that do not divide over "envs" are a ConfigError.

Multi-host: `initialize_distributed()` starts `jax.distributed` from JAX_COORDINATOR_ADDRESS
(which JAX reads itself), JAX_NUM_PROCESSES and JAX_PROCESS_ID (which this module reads; unset,
JAX's own cluster detection, e.g. SLURM or Open MPI, fills them in). The mesh then spans every
process's devices, process-major, so each process holds a contiguous block of seeds; `host()`
brings only that block to the host (ppo_jax.run.parts joins the processes' results into one run).
This module knows meshes, layouts and the multi-process runtime only: nothing here runs a trainer.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ppo_jax.core.config import ConfigError

AXES = ("seeds", "envs")
# Environment variables of a multi-process launch (JAX_COORDINATOR_ADDRESS is read by JAX itself).
COORDINATOR, NUM_PROCESSES, PROCESS_ID = "JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"


# ---- the distributed runtime ------------------------------------------------------------------------


def distributed_requested() -> bool:
    return bool(os.environ.get(COORDINATOR))


def initialize_distributed() -> bool:
    """Starts jax.distributed when JAX_COORDINATOR_ADDRESS is set (once; before any computation).

    Returns whether this is a multi-process run."""
    if not distributed_requested():
        return False
    if not jax.distributed.is_initialized():

        def env_int(name: str) -> int | None:
            text = os.environ.get(name)
            if text is None:
                return None
            try:
                return int(text)
            except ValueError:
                raise ConfigError(f"{name}={text!r} is invalid; allowed: an integer") from None

        jax.distributed.initialize(num_processes=env_int(NUM_PROCESSES), process_id=env_int(PROCESS_ID))
    return jax.process_count() > 1


def process_index() -> int:
    """This process's index among the run's processes (0 in a single-process run)."""
    return jax.process_index()


def barrier(name: str) -> None:
    """Every process waits here until all have arrived (a no-op in a single process)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def any_process(flag: bool) -> bool:
    """True on every process if `flag` is True on any (so that all stop together)."""
    if jax.process_count() == 1:
        return bool(flag)
    return bool(np.any(multihost_utils.process_allgather(np.array([flag], bool))))


def union_over_processes(found: dict[int, int], seeds: Sequence[int]) -> dict[int, int]:
    """{seed: value} of every process joined, the same on every process (`seeds`: all seeds, in order)."""
    if jax.process_count() == 1:
        return dict(found)
    local = np.array([found.get(s, 0) for s in seeds], np.int32)
    every = np.asarray(multihost_utils.process_allgather(local)).reshape(-1, len(seeds))
    best = every.max(axis=0)  # each seed lives on one process; the others report 0
    return {s: int(v) for s, v in zip(seeds, best, strict=True) if v > 0}


# ---- the layout ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Layout:
    """How one run's seeds and envs lie on the devices; every method is pure given the mesh."""

    mesh: Any  # jax.sharding.Mesh with axes AXES
    num_seeds: int  # the run's seeds
    padded_seeds: int  # num_seeds rounded up to a multiple of the "seeds" axis
    envs_per_seed: int

    @property
    def seed_shards(self) -> int:
        return self.mesh.shape["seeds"]

    @property
    def env_shards(self) -> int:
        return self.mesh.shape["envs"]

    @property
    def local_block(self) -> slice:
        """The run's seeds (indices into the seed list) whose results this process holds."""
        me = jax.process_index()
        rows = [r for r in range(self.seed_shards) if any(d.process_index == me for d in self.mesh.devices[r])]
        per = self.padded_seeds // self.seed_shards
        start, stop = min(rows) * per, (max(rows) + 1) * per
        return slice(min(start, self.num_seeds), min(stop, self.num_seeds))

    def describe(self) -> dict[str, Any]:
        """What summary.json records as `mesh`."""
        return {
            "axes": {"seeds": self.seed_shards, "envs": self.env_shards},
            "devices": int(self.mesh.devices.size),
            "processes": jax.process_count(),
            "padded_seeds": self.padded_seeds - self.num_seeds,
        }

    # -- shardings
    def _sharding(self, *spec: str | None) -> Any:
        return NamedSharding(self.mesh, PartitionSpec(*spec))

    def seeds_sharding(self) -> Any:
        return self._sharding("seeds")

    def state_shardings(self, state: Any) -> Any:
        """A tree of shardings like `state` (a vmapped TrainState, concrete or abstract)."""
        seeds, envs = self._sharding("seeds"), self._sharding("seeds", "envs")

        def per_env(x: Any) -> Any:  # every env_state leaf is [seeds, envs, ...]
            return envs if len(x.shape) >= 2 and x.shape[1] == self.envs_per_seed else seeds

        by_seed = jax.tree_util.tree_map(lambda _: seeds, state)
        return by_seed.replace(
            env_state=jax.tree_util.tree_map(per_env, state.env_state),
            return_scaler=by_seed.return_scaler._replace(returns=per_env(state.return_scaler.returns)),
        )

    def abstract(self, tree: Any, shardings: Any) -> Any:
        """The abstract values of `tree` (of `num_seeds` seeds) once padded: each leaf's shape with
        its leading (seeds) axis at `padded_seeds`, its dtype, and its sharding from `shardings`, to
        lower a program for the placed inputs without tracing the padded ones."""

        def padded(x, s):
            return jax.ShapeDtypeStruct((self.padded_seeds, *x.shape[1:]), x.dtype, sharding=s)

        return jax.tree_util.tree_map(padded, tree, shardings)

    # -- moving data
    def pad(self, tree: Any) -> Any:
        """The leading (seeds) axis of every leaf extended to `padded_seeds` with copies of the last seed."""
        extra = self.padded_seeds - self.num_seeds
        if extra == 0 or tree is None:
            return tree
        return jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)]), tree)

    def unpad(self, tree: Any) -> Any:
        if self.padded_seeds == self.num_seeds or tree is None:
            return tree
        return jax.tree_util.tree_map(lambda x: x[: self.num_seeds], tree)

    def place(self, tree: Any, shardings: Any) -> Any:
        """Host values (the same on every process) as global arrays laid out by `shardings`."""
        if tree is None:
            return None
        if jax.process_count() == 1:
            return jax.device_put(tree, shardings)
        if isinstance(shardings, jax.sharding.Sharding):  # one sharding for every leaf
            shardings = jax.tree_util.tree_map(lambda _: shardings, tree)

        def one(x: Any, sharding: Any) -> Any:
            if not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
                data = np.asarray(x)
                return jax.make_array_from_callback(data.shape, sharding, lambda index: data[index])
            # Keys travel as their raw data (trailing axes the spec leaves whole) and are wrapped again.
            data = np.asarray(jax.random.key_data(x))
            array = jax.make_array_from_callback(data.shape, sharding, lambda index: data[index])
            return jax.random.wrap_key_data(array, impl=jax.random.key_impl(x))

        return jax.tree_util.tree_map(one, tree, shardings)

    def host(self, tree: Any) -> Any:
        """This process's seeds of a padded global tree ([padded_seeds, ...] leaves) as NumPy arrays."""
        block = self.local_block

        def one(x: Any) -> np.ndarray:
            if x.is_fully_addressable:
                return np.asarray(x)[block]
            shards = {}
            for shard in x.addressable_shards:  # replicas along "envs" repeat a seed block: keep one
                shards.setdefault(shard.index[0].start or 0, shard.data)
            local = np.concatenate([np.asarray(shards[k]) for k in sorted(shards)])
            first = min(shards)
            return local[block.start - first : block.stop - first]

        return jax.tree_util.tree_map(one, tree)


def _divisors(n: int) -> list[int]:
    return [d for d in range(1, n + 1) if n % d == 0]


def local_device_count() -> int:
    return jax.local_device_count()


def device_counts(limit: int | None = None) -> list[int]:
    """1, 2, 4, ... up to the local device count (and that count itself): what `bench` sweeps."""
    total = local_device_count() if limit is None else min(limit, local_device_count())
    counts, k = [], 1
    while k < total:
        counts.append(k)
        k *= 2
    return counts + [total]


def check_devices(devices: int | None, flag: str = "devices=") -> int:
    """The number of local devices a run uses; ConfigError for a count this host lacks, spelled
    as the caller gave it (`flag`: `devices=` from Python, the CLI's `--devices `)."""
    available = local_device_count()
    if devices is None:
        return available
    if type(devices) is not int or not 1 <= devices <= available:
        raise ConfigError(
            f"{flag}{devices!r} is invalid; allowed: an integer in [1, {available}] "
            f"(the local devices this process sees)"
        )
    return devices


def make_layout(
    num_seeds: int, envs_per_seed: int, devices: int | None = None, env_shards: int | None = None
) -> Layout:
    """The mesh for a run: `devices` local devices of every process (default all of them), of which
    `env_shards` (a divisor of the local count; default 1) split each seed's envs; the rest split
    the seeds. The default keeps every seed on one device, so results are those of one device bit
    for bit (tests/test_sharding.py); fewer seeds than devices are padded rather than split over envs for that
    reason, at no cost in time (the copies run in parallel)."""
    local = check_devices(devices)
    processes = jax.process_count()
    total = local * processes
    env_shards = 1 if env_shards is None else env_shards
    if type(env_shards) is not int or env_shards < 1 or local % env_shards:
        raise ConfigError(
            f"env_shards={env_shards!r} is invalid; allowed: a divisor of the {local} local "
            "devices (a seed's envs never span processes)"
        )
    if envs_per_seed % env_shards:
        fitting = max(e for e in _divisors(local) if envs_per_seed % e == 0)
        raise ConfigError(
            f"envs per seed ({envs_per_seed}) do not divide over {env_shards} devices; "
            f"allowed: env_shards dividing num_envs, e.g. {fitting}"
        )
    # Process-major, so that each process's devices hold a contiguous block of seeds.
    by_process = [[d for d in jax.devices() if d.process_index == p][:local] for p in range(processes)]
    grid = np.array([d for devs in by_process for d in devs], dtype=object).reshape(total // env_shards, env_shards)
    seed_shards = grid.shape[0]
    per_device = -(-num_seeds // seed_shards)
    if num_seeds > 1:
        # XLA compiles a batch of one seed differently from a batch of several (results differ by
        # float32 rounding, ~1e-7), so a device never holds one seed unless the run has only one:
        # then every mesh gives the results of one device bit for bit.
        per_device = max(per_device, 2)
    padded = per_device * seed_shards
    # Auto axes: XLA's partitioner places every intermediate (the program is written unsharded).
    mesh = Mesh(grid, AXES, axis_types=(jax.sharding.AxisType.Auto,) * len(AXES))
    return Layout(mesh, num_seeds, padded, envs_per_seed)

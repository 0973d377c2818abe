"""Configurations that share a program (ppo_jax.core.packing) trained as one: every run of every
configuration vmapped side by side, the results split back into one RunResult per configuration.

    results = run_packed(configs, env, [seeds] * len(configs))   # one compiled program
    results = run_packed(configs, env, [seeds] * len(configs), RunOptions(chunk=10))  # 10 iterations a chunk

Run r of configuration i gets seed `seeds_per_config[i][r]`'s key and configuration i's
`Hyperparams`, so it computes what configuration i alone would for that seed, up to XLA's freedom
to fuse the packed program differently (tests/test_packing.py states and checks the tolerance).
Its share of the result is what configuration i alone returns: where the program packs several
policy families, its state and metrics without the other families' parameters and diagnostics.
A NaN/Inf stops its configuration's runs only (ppo_jax.run.chunks.run_chunks' groups); the
compile and run times are the program's, shared by its configurations (`program_runs` says how
many runs the program held, and steps/s is the program's).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from ppo_jax.core.config import ConfigError, PPOConfig, seed_list
from ppo_jax.core.hyperparams import Hyperparams
from ppo_jax.core.packing import Packing, split_reasons
from ppo_jax.core.train import Trainer, make_trainer
from ppo_jax.run import runner
from ppo_jax.run.options import RunOptions
from ppo_jax.run.result import RunResult
from ppo_jax.run.starts import Setup


def packed_hparams(configs: Sequence[PPOConfig], seeds_per_config: Sequence[Sequence[int]]) -> Hyperparams:
    """One row per run: configuration i's values, once per seed of it."""
    return Hyperparams.stack(
        [Hyperparams.from_config(c) for c, seeds in zip(configs, seeds_per_config, strict=True) for _ in seeds]
    )


def check_packable(configs: Sequence[PPOConfig]) -> None:
    """ConfigError naming the first field that keeps `configs` from one program."""
    for other in configs[1:]:
        reasons = split_reasons(configs[0], other)
        if reasons:
            raise ConfigError(
                f"configurations differing in {', '.join(reasons)} cannot share a program; allowed: "
                "configurations that differ only in ppo_jax.core.packing.PACKED fields"
            )


def run_packed(
    configs: Sequence[PPOConfig],
    env: Any,
    seeds_per_config: Sequence[Sequence[int]],
    options: RunOptions | None = None,
    *,
    setup: Setup | None = None,
) -> list[RunResult]:
    """Trains every configuration's seeds in one program (ppo_jax.run.runner.run_seeds with
    `packing` and `groups`), hosted as `options` says (ppo_jax.run.options.RunOptions; `setup`:
    run_seeds'). Each configuration's seeds are distinct integers (ppo_jax.core.config.seed_list);
    two configurations may share them. One configuration alone runs exactly as run_seeds would run
    it; packed, each configuration's final state comes back on the default device. With
    `options.compile_only` nothing runs and the list is empty."""
    configs = list(configs)
    seeds_per_config = [seed_list(seeds) for seeds in seeds_per_config]
    if len(configs) != len(seeds_per_config) or not configs:
        raise ConfigError(
            f"{len(configs)} configurations and {len(seeds_per_config)} seed lists; allowed: one seed list each"
        )
    if len(configs) == 1:
        alone = runner.run_seeds(configs[0], env, seeds_per_config[0], options=options, setup=setup)
        return [] if alone is None else [alone]
    check_packable(configs)
    sizes = [len(seeds) for seeds in seeds_per_config]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    groups = [list(range(offsets[i], offsets[i + 1])) for i in range(len(configs))]
    lanes = [s for seeds in seeds_per_config for s in seeds]
    packing = Packing.of(configs)
    # The program is built from the first configuration: the PACKED fields, in which the others
    # differ from it, reach the trainer only through the Hyperparams and the Packing.
    program = runner.run_seeds(
        configs[0],
        env,
        lanes,
        packed_hparams(configs, seeds_per_config),
        options,
        setup=setup,
        packing=packing,
        groups=groups,
    )
    if program is None:  # compile_only: nothing ran
        return []
    # Every configuration's share of the final state, sliced on the host from one transfer (PRNG key
    # arrays, which device_get leaves on the devices, by one slice each): on the devices, slicing
    # leaf by leaf would compile a gather per leaf and shape, and one program doing all of them took
    # 0.3 s to compile for the quick start's 60 runs, more than the transfers.
    host = jax.device_get(program.state)
    states = [jax.device_put(jax.tree_util.tree_map(lambda x: x[g[0] : g[-1] + 1], host)) for g in groups]
    trainer = make_trainer(configs[0], env, packing)  # the program's pieces: nothing is traced
    return [
        _part(program, trainer, configs[i], seeds_per_config[i], i, groups[i], states[i]) for i in range(len(configs))
    ]


def _part(
    program: RunResult,
    trainer: Trainer,
    config: PPOConfig,
    seeds: list[int],
    group: int,
    lanes: list[int],
    state: Any,
) -> RunResult:
    """Configuration `group`'s share of a packed program's result (`state`: its share of the final
    state), as the configuration alone returns it."""
    rows = np.asarray(lanes)
    stop = program.stopped_groups.get(group)
    done = program.done if stop is None else stop.done
    metrics = {k: np.asarray(v)[rows, :done] for k, v in program.metrics.items()}  # iterations 1..done
    metrics = trainer.own_metrics(metrics, config.policy)
    if stop is not None and stop.state is not None:  # its runs' states where the group stopped
        state = jax.tree_util.tree_map(lambda x: x[rows], stop.state)
    state = trainer.own_state(state, config.policy)
    if stop is None:
        diverged = {seeds[lane - lanes[0]]: it for lane, it in program.diverged.items() if lane in lanes}
        reason = program.stop_reason
    else:
        diverged = {seeds[lane - lanes[0]]: it for lane, it in stop.diverged.items()}
        reason = "diverged"
    return dataclasses.replace(
        program,
        config=config,
        seeds=seeds,
        metrics=metrics,
        state=state,
        iterations_done=done,
        stop_reason=reason,
        diverged=diverged,
        stopped_groups={},
        program_runs=len(program.seeds),
    )

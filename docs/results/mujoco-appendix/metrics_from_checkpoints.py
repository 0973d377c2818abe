"""Rewrites a results folder's metrics files from its programs' newest checkpoints, checked.

`ppo-jax experiment` before the fix of 2026-12-24 (experiments.sweep.run_sweep's `saved`) did not
rewrite the metrics files of a program that resumed a checkpoint and was cut short again: its
HalfCheetah folder of three GPU calls (iterations 129, 297 and 456 of 489) had sweep.json's timing at
456 / 453 iterations and metrics files of the first call's 129 / 126. Each checkpoint holds its
program's metrics of every iteration so far (ppo_jax.run.checkpoint), so this splits them back per
configuration as ppo_jax.run.packed does (the program's configurations in order, each its seeds),
checks that the checkpoint's iteration is the timing's `iterations_done` and that the stale files
are the first iterations of the checkpoint's, bit for bit, and writes the files (save_sweep).

    PYTHONPATH=. python docs/results/mujoco-appendix/metrics_from_checkpoints.py DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ppo_jax.run import checkpoint as ckpt
from ppo_jax.study.results_folder import load_sweep, save_sweep
from ppo_jax.study.sweep import group_programs


def main(out: Path) -> None:
    result = load_sweep(out)
    rewritten = set()
    for program in group_programs(result.sweep):
        found = ckpt.latest(out / "programs" / program.id / "checkpoints")
        if found is None:
            continue
        _, metrics, manifest = ckpt.load_arrays(found[0])
        iteration = int(manifest["iteration"])
        start = 0
        for c in program.configurations:
            rows = slice(start, start + len(c.seeds))
            start += len(c.seeds)
            assert result.timing[c.name]["iterations_done"] == iteration, (c.name, iteration)
            stale = result.metrics[c.name]
            mine = {k: np.asarray(v)[rows, :iteration] for k, v in metrics.items()}
            assert sorted(mine) == sorted(stale), c.name
            for k, v in stale.items():
                np.testing.assert_array_equal(mine[k][:, : v.shape[1]], v, err_msg=f"{c.name} {k}")
            print(f"{c.name}: {stale['episode_return'].shape[1]} -> {iteration} iterations (the first bit for bit)")
            result.metrics[c.name] = mine
            rewritten.add(c.name)
        assert start == len(program.seeds), program.id
    save_sweep(result, out, only=rewritten)


if __name__ == "__main__":
    main(Path(sys.argv[1]))

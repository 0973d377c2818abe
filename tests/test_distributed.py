"""Two processes on loopback with jax.distributed: each trains its block of seeds, one DIR holds them all.

`ppo-jax train` started twice with JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID
(one CPU device each) must leave the folder a single-process run of the same seeds leaves:
metrics.npz and metrics.csv with every seed, summary.json over all of them (with the mesh), no
per-process parts; and the per-seed metrics must be those of the single-process run: the first
iteration bit for bit, the later ones to float32 rounding (a tabular policy's per-run arrays are
small, and XLA's CPU code for them rounds differently with the number of seeds a process holds).
"""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# Compiles whole training or MJX programs, or runs CLI subprocesses end to end.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
# With evaluation envs, so that each process's evaluation columns (its own seeds) are gathered too.
ARGS = [
    "train",
    "discrete-bandit",
    "--seeds",
    "3",
    "--iterations",
    "4",
    "--set",
    "env.num_actions=10",
    "--set",
    "epochs=2",
    "--set",
    "eval_envs=4",
    "--no-progress",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(out: Path, **env_vars: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_FLAGS"))}
    env.update(PPO_JAX_CACHE="0", JAX_PLATFORMS="cpu", **env_vars)
    return subprocess.Popen(
        [sys.executable, "-m", "ppo_jax.cli.main", *ARGS, "--out", str(out)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_two_processes_gather_into_one_run_folder(tmp_path):
    address = f"127.0.0.1:{_free_port()}"
    multi = tmp_path / "multi"
    procs = [
        _start(multi, JAX_COORDINATOR_ADDRESS=address, JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(k)) for k in range(2)
    ]
    single = _start(tmp_path / "single")
    outputs = []
    try:
        for proc in procs + [single]:
            outputs.append(proc.communicate(timeout=300)[0])
    finally:
        for proc in procs + [single]:
            if proc.poll() is None:
                proc.kill()
    assert [p.returncode for p in procs + [single]] == [0, 0, 0], "\n----\n".join(o[-3000:] for o in outputs)
    assert "wrote" in outputs[0] and "wrote" not in outputs[1]  # process 0 reports and writes the run

    assert sorted(p.name for p in multi.iterdir()) == sorted(p.name for p in (tmp_path / "single").iterdir())
    with np.load(multi / "metrics.npz") as got, np.load(tmp_path / "single" / "metrics.npz") as want:
        assert sorted(got.files) == sorted(want.files)
        np.testing.assert_array_equal(got["seed"], [0, 1, 2])
        for name in want.files:
            if got[name].ndim == 2:  # [seeds, iterations]
                np.testing.assert_array_equal(got[name][:, :1], want[name][:, :1], err_msg=f"{name} @ 1")
            np.testing.assert_allclose(got[name], want[name], rtol=1e-5, atol=1e-6, err_msg=name)

    rows = list(csv.DictReader((multi / "metrics.csv").open()))
    assert [(r["seed"], r["iteration"]) for r in rows] == [(str(s), str(i)) for s in range(3) for i in range(1, 5)]
    summary = json.loads((multi / "summary.json").read_text())
    reference = json.loads((tmp_path / "single" / "summary.json").read_text())
    assert summary["seeds"] == [0, 1, 2]
    np.testing.assert_allclose(summary["final_return"], reference["final_return"], rtol=1e-5, atol=1e-6)
    assert summary["p_optimal"] == reference["p_optimal"] and summary["completed"] is True
    # Two processes of one device: 3 seeds padded to 4, one block of two per process.
    assert summary["mesh"] == {"axes": {"seeds": 2, "envs": 1}, "devices": 2, "processes": 2, "padded_seeds": 1}
    assert summary["device"].endswith("x2")
    assert json.loads((multi / "config.json").read_text())["seeds"] == [0, 1, 2]

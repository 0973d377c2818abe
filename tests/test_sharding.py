"""Seeds and envs over a device mesh (ppo_jax.run.sharding): 1 vs 4 devices give the same per-seed results.

Seeds over devices: the first iteration bit for bit, the later ones to float32 rounding (the
tabular policy's per-run arrays are small, and XLA's CPU code for them rounds differently with the
number of seeds a device holds; measured: at most a few 1e-7 after 4 iterations).

The four devices are XLA's forced CPU host devices, which must be set before JAX is imported, so
the mesh runs happen in one child process (this pytest process has JAX with one device already);
it compiles each program once and shares them through a persistent compilation cache, and reports
what it measured as JSON for the tests below. Everything runs on the 10-arm discrete bandit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ppo_jax.core.config import ConfigError

# Compiles whole training or MJX programs, or runs CLI subprocesses end to end.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import dataclasses, json, os, sys
import numpy as np
import jax
import envs
from ppo_jax.cli import main as cli
from ppo_jax.run import bench, runner, runtime, sharding
from ppo_jax.run.options import CheckpointPlan, RunOptions
from ppo_jax.core.config import ConfigError

runtime.configure_runtime()   # PPO_JAX_CACHE: the CLI run below reuses the programs compiled here
out = {"devices": jax.local_device_count()}
env = envs.make("discrete-bandit", num_actions=10)
# 256 samples per iteration, so that every arm is sampled and rounding is not amplified (see
# tests/test_train.py): the envs-split run below is compared to a tolerance.
config = envs.get_spec("discrete-bandit").default_config().replace(iterations=4, epochs=2, batch_size=256)
seeds = [3, 4, 5, 6, 7]

def compare(a, b):
    exact = all(np.array_equal(a[k], b[k]) for k in a)
    first_exact = all(np.array_equal(a[k][:, :1], b[k][:, :1]) for k in a)
    worst = max(float(np.max(np.abs(np.asarray(a[k], np.float64) - np.asarray(b[k], np.float64)))) for k in a)
    close = all(np.allclose(a[k], b[k], rtol=1e-5, atol=1e-6, equal_nan=True) for k in a)
    keys = sorted(a) == sorted(b)
    return {"exact": exact, "first_exact": first_exact, "close": close, "max_abs": worst, "keys": keys}

# Seeds over 4 devices: 5 seeds padded to 8 (two per device).
one = runner.run_seeds(config, env, seeds, options=RunOptions(devices=1))
four = runner.run_seeds(config, env, seeds, options=RunOptions(devices=4))
out["seeds"] = dict(compare(one.metrics, four.metrics), mesh=four.mesh, mesh1=one.mesh, result_seeds=four.seeds,
                    state_seeds=int(jax.tree_util.tree_leaves(four.state.params)[0].shape[0]))
# A seed's own metrics do not depend on which other seeds share its program.
alone = runner.run_seeds(config, env, [5, 6], options=RunOptions(devices=4))
out["subset"] = compare({k: v[2:4] for k, v in one.metrics.items()}, alone.metrics)

# Envs of each seed over 2 devices (XLA all-reduces the means over a seed's batch).
split = runner.run_seeds(config, env, [3, 4], options=RunOptions(devices=4, env_shards=2))
out["envs"] = dict(compare({k: v[:2] for k, v in one.metrics.items()}, split.metrics), mesh=split.mesh)

# A run checkpointed on 4 devices resumes on 1 (checkpoints hold the unpadded seeds).
calls = []
plan = CheckpointPlan(__import__("pathlib").Path(os.environ["RUN_DIR"] + "-ckpt"), {"run": "mesh test"}, every=2)
cut = runner.run_seeds(config, env, seeds, options=RunOptions(devices=4, checkpoints=plan,
                       should_stop=lambda: calls.append(1) or len(calls) > 2))
resume = RunOptions(devices=1, checkpoints=dataclasses.replace(plan, resume=True))
resumed = runner.run_seeds(config, env, seeds, options=resume)
out["resume"] = dict(compare(one.metrics, resumed.metrics), cut_at=cut.iterations_done, from_=resumed.resumed_from)

errors = {}
for name, call in {"envs_do_not_divide": lambda: sharding.make_layout(2, 30, 4, env_shards=4),
                   "env_shards_not_divisor": lambda: sharding.make_layout(2, 32, 4, env_shards=3),
                   "too_many_devices": lambda: sharding.make_layout(2, 32, 5)}.items():
    try:
        call()
        errors[name] = None
    except ConfigError as err:
        errors[name] = str(err)
out["errors"] = errors

# The CLI: --devices, summary.json's mesh, and a count this machine lacks (exit 2, one line).
run = os.environ["RUN_DIR"]
argv = ["train", "discrete-bandit", "--seeds", "5", "--seed0", "3", "--iterations", "4", "--set", "env.num_actions=10",
        "--set", "epochs=2", "--set", "batch_size=256", "--no-progress", "--out"]
out["cli_rc"] = cli.main(argv + [run, "--devices", "4"])
out["cli_bad_rc"] = cli.main(argv + [run + "-bad", "--devices", "5"])
with np.load(os.path.join(run, "metrics.npz")) as data:
    out["cli"] = compare({k: one.metrics[k] for k in one.metrics}, {k: data[k] for k in one.metrics})
out["bench"] = bench.device_scaling(config, env, seeds, counts=[1, 4])
print("RESULT " + json.dumps(out, default=str))
print("envs split: max abs difference", out["envs"]["max_abs"], file=sys.stderr)
"""


# The four forced CPU devices share one host thread pool with the launches of their computations,
# sized from the core and device counts (4 threads on a 2-core host, as reported for jaxlib 0.10.2;
# its CPU client reads PJRT_NPROC, which sets the size). A launch that blocks while it holds a
# thread can leave an all-gather waiting for a peer that never gets one: the child hung so once in
# a fresh clone's .ci/run (2026-12-24: "only 3 of them arrived", XLA's abort after 40 s) and passed
# alone in 30 s. HOST_THREADS gives the pool four threads a device; the longer collective timeouts,
# with the flags this XLA knows (it aborts a process on an unknown one), let a merely slow peer on a
# busy host arrive. The subprocess timeout bounds a hang.
HOST_THREADS = "16"
PATIENT_COLLECTIVES = (
    "--xla_cpu_collective_call_terminate_timeout_seconds=240",
    "--xla_cpu_collective_timeout_seconds=240",
)


def known_xla_flags(env: dict, flags: tuple[str, ...]) -> list[str]:
    probe = [sys.executable, "-c", "import jax; jax.devices()"]
    runs = {flag: subprocess.run(probe, env={**env, "XLA_FLAGS": flag}, capture_output=True) for flag in flags}
    return [flag for flag, run in runs.items() if run.returncode == 0]


@pytest.fixture(scope="module")
def child(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mesh")
    env = dict(
        os.environ,
        PPO_JAX_CACHE=str(tmp / "cache"),
        RUN_DIR=str(tmp / "run"),
        JAX_PLATFORMS="cpu",
    )
    env.pop("JAX_COORDINATOR_ADDRESS", None)
    patience = known_xla_flags(env, PATIENT_COLLECTIVES)
    env["XLA_FLAGS"] = " ".join(["--xla_force_host_platform_device_count=4", *patience])
    env["PJRT_NPROC"] = HOST_THREADS
    proc = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    print(proc.stderr.splitlines()[-1])
    line = next(line for line in proc.stdout.splitlines() if line.startswith("RESULT "))
    return {"out": json.loads(line[len("RESULT ") :]), "stderr": proc.stderr, "run": tmp / "run"}


def test_four_devices_give_the_one_device_seeds(child):
    out = child["out"]
    assert out["devices"] == 4
    seeds = out["seeds"]
    assert seeds["keys"] and seeds["first_exact"] and seeds["close"], f"1 vs 4 devices differ by {seeds['max_abs']}"
    assert seeds["mesh"] == {"axes": {"seeds": 4, "envs": 1}, "devices": 4, "processes": 1, "padded_seeds": 3}
    assert seeds["mesh1"]["devices"] == 1 and seeds["mesh1"]["padded_seeds"] == 0
    # The padding never reaches the caller.
    assert seeds["result_seeds"] == [3, 4, 5, 6, 7] and seeds["state_seeds"] == 5
    subset = child["out"]["subset"]
    assert subset["first_exact"] and subset["close"], subset


def test_envs_split_over_devices_agree_to_float_rounding(child):
    envs_ = child["out"]["envs"]
    assert envs_["mesh"]["axes"] == {"seeds": 2, "envs": 2}
    # The means over a seed's batch are all-reduced in another order: float32 rounding, not bits
    # (measured: at most ~1e-6 absolute, on the entropy ~2.3).
    assert envs_["keys"] and envs_["close"], envs_


def test_checkpoint_of_four_devices_resumes_on_one(child):
    resume = child["out"]["resume"]
    assert (resume["cut_at"], resume["from_"]) == (2, 2)
    assert resume["first_exact"] and resume["close"], resume


def test_counts_that_do_not_fit_are_one_line_errors(child):
    errors = child["out"]["errors"]
    assert "envs per seed (30) do not divide over 4 devices" in errors["envs_do_not_divide"]
    assert "env_shards=3 is invalid" in errors["env_shards_not_divisor"]
    assert errors["too_many_devices"].startswith("devices=5 is invalid; allowed: an integer in [1, 4]")  # Python's


def test_cli_devices_flag_records_the_mesh(child):
    out = child["out"]
    assert out["cli_rc"] == 0 and out["cli_bad_rc"] == 2
    assert "ppo-jax: error: --devices 5 is invalid; allowed: an integer in [1, 4]" in child["stderr"]
    assert out["cli"]["first_exact"] and out["cli"]["close"], out["cli"]
    summary = json.loads((child["run"] / "summary.json").read_text())
    assert summary["mesh"]["axes"] == {"seeds": 4, "envs": 1} and summary["seeds"] == [3, 4, 5, 6, 7]


def test_bench_scaling_rows(child):
    rows = child["out"]["bench"]
    assert [r["devices"] for r in rows] == [1, 4]
    assert all(r["steps_per_second"] > 0 and r["mesh"]["devices"] == r["devices"] for r in rows)


# ---- in this process (one device): the layout's arithmetic and validation --------------------------


def test_padding_keeps_two_seeds_per_device_unless_the_run_has_one():
    from ppo_jax.run import sharding

    assert sharding.make_layout(1, 32, 1).padded_seeds == 1
    assert sharding.make_layout(3, 32, 1).padded_seeds == 3
    assert sharding.make_layout(3, 32).describe()["axes"] == {"seeds": 1, "envs": 1}
    # From Python the argument is spelled as Python passes it; the CLI passes its own flag.
    with pytest.raises(ConfigError, match=r"^devices=2 is invalid; allowed: an integer in \[1, 1\]"):
        sharding.make_layout(3, 32, 2)
    with pytest.raises(ConfigError, match="^devices=0 is invalid"):
        sharding.check_devices(0)
    with pytest.raises(ConfigError, match="^--devices 0 is invalid"):
        sharding.check_devices(0, flag="--devices ")
    assert sharding.device_counts() == [1]


def test_pad_and_unpad_and_host_part():
    import jax.numpy as jnp

    from ppo_jax.run import sharding

    layout = sharding.Layout(sharding.make_layout(1, 4, 1).mesh, num_seeds=3, padded_seeds=5, envs_per_seed=4)
    padded = layout.pad({"x": jnp.arange(3.0)})
    np.testing.assert_array_equal(padded["x"], [0, 1, 2, 2, 2])
    np.testing.assert_array_equal(layout.unpad(padded)["x"], [0, 1, 2])
    np.testing.assert_array_equal(layout.host(padded)["x"], [0, 1, 2])
    assert layout.local_block == slice(0, 3)


def test_devices_flag_is_checked_before_jax(capsys):
    from ppo_jax.cli import main as cli

    assert cli.main(["train", "discrete-bandit", "--devices", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ppo-jax: error: --devices 0 is invalid; allowed: an integer >= 1 (at most the local devices)"]

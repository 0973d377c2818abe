"""Checkpoints, exact resume, stopping on signals, the divergence guard, and determinism.

Bit-identical means `np.testing.assert_array_equal` on every metric and every state leaf (PRNG
keys compared as their key data). Programs are tiny (a 5-armed bandit, 2 seeds); the slow part
on the CPU is compiling and starting processes, so the runs here share one persistent
compilation cache (a program compiled once is loaded after), in this process and in the
subprocesses alike, and the subprocess test chains its interruptions through four processes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.bandits import DiscreteBandit
from envs.registry import ENVS, EnvSpec
from ppo_jax.cli import common
from ppo_jax.cli import main as cli
from ppo_jax.run import checkpoint as ckpt
from ppo_jax.run.options import CheckpointPlan, RunOptions, chunk_length
from ppo_jax.run.runner import run_seeds

# Compiles whole training or MJX programs, or runs CLI subprocesses end to end.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = 6
SEEDS = [0, 1]


@pytest.fixture(scope="module", autouse=True)
def compilation_cache(tmp_path_factory):
    """JAX's persistent cache in a folder of this module's own, put back as it was afterwards."""
    from jax.experimental.compilation_cache import compilation_cache as cc

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {name: getattr(jax.config, name) for name in names}
    jax.config.update(names[0], str(tmp_path_factory.mktemp("xla")))
    jax.config.update(names[1], 0.5)
    cc.reset_cache()
    yield
    for name, value in before.items():
        jax.config.update(name, value)
    cc.reset_cache()


@pytest.fixture(scope="module")
def small():
    env = envs.make("discrete-bandit", num_actions=5)
    config = envs.get_spec("discrete-bandit").default_config().replace(iterations=ITERATIONS, epochs=2)
    return env, config


def state_arrays(state) -> dict[str, np.ndarray]:
    """Every leaf of a TrainState by path, PRNG keys as their key data (what a checkpoint stores)."""
    leaves = jax.tree_util.tree_flatten_with_path(state)[0]
    out = {}
    for path, leaf in leaves:
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        out[jax.tree_util.keystr(path, simple=True, separator="/")] = np.asarray(leaf)
    return out


def assert_same_arrays(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def assert_same_run(a, b) -> None:
    assert_same_arrays(a.metrics, b.metrics)
    assert_same_arrays(state_arrays(a.state), state_arrays(b.state))


# ---- determinism: chunk size, checkpoint interval, alone vs batched ------------------------------


@pytest.fixture(scope="module")
def reference(small):
    env, config = small
    return run_seeds(config, env, SEEDS, options=RunOptions(chunk=ITERATIONS))  # the whole run as one chunk


INTERVALS = {2: 2, 3: None}  # checkpoint every -> chunk (None: the runner's choice, here 1)


@pytest.fixture(scope="module")
def checkpointed(small, tmp_path_factory):
    env, config = small
    runs = {}
    for every, chunk in INTERVALS.items():
        plan = CheckpointPlan(
            tmp_path_factory.mktemp(f"every{every}") / "checkpoints", {"run": "test"}, every=every, keep=2
        )
        runs[every] = plan, run_seeds(config, env, SEEDS, options=RunOptions(chunk=chunk, checkpoints=plan))
    return runs


def test_chunk_size_does_not_change_the_run(small, reference, checkpointed):
    env, config = small
    # Chunks of 6 (the reference) and of 2 here; of 1 in the run checkpointed every 3 (below).
    assert_same_run(run_seeds(config, env, SEEDS, options=RunOptions(chunk=2)), reference)


@pytest.mark.parametrize("every", list(INTERVALS))
def test_checkpoint_interval_does_not_change_the_run(checkpointed, reference, every):
    plan, result = checkpointed[every]
    assert_same_run(result, reference)
    saved = [it for it, _ in ckpt.complete_checkpoints(plan.directory)]
    assert saved == list(range(every, ITERATIONS + 1, every))[-2:]  # keep=2: the newest two
    assert result.checkpoint == plan.directory / ckpt.checkpoint_name(ITERATIONS)
    # The final checkpoint holds the final state and all the metrics, bit for bit.
    state, metrics, manifest = ckpt.load_arrays(result.checkpoint)
    assert_same_arrays(state, state_arrays(reference.state))
    assert_same_arrays(metrics, reference.metrics)
    assert manifest["run_config"] == {"run": "test"} and manifest["iteration"] == ITERATIONS


def test_seed_alone_matches_its_batch(small, reference):
    """Observed on this CPU (jax 0.10.2, XLA CPU): a seed run alone (a vmapped batch of one) agrees
    with the same seed inside a batch to float32 rounding (~1e-7 relative here) but NOT bit for
    bit: XLA compiles a batch of one with the size-1 axis squeezed away, so reductions and fused
    elementwise chains are ordered differently. Batches of 2 and 3 did match bit for bit on the
    tabular bandits, but the MLP programs (contextual-bandit) differed between batches of 2 and 8
    (batched matmuls vectorise differently), so only closeness is asserted."""
    env, config = small
    alone = run_seeds(config, env, [SEEDS[1]], options=RunOptions(chunk=ITERATIONS))
    for name, value in alone.metrics.items():
        np.testing.assert_allclose(value[0], reference.metrics[name][1], rtol=1e-5, atol=1e-6, err_msg=name)
    ref_state, alone_state = state_arrays(reference.state), state_arrays(alone.state)
    for name, value in alone_state.items():
        if np.issubdtype(value.dtype, np.floating):
            np.testing.assert_allclose(value[0], ref_state[name][1], rtol=1e-5, atol=1e-6, err_msg=name)
        else:  # counters, keys, flags: exact
            np.testing.assert_array_equal(value[0], ref_state[name][1], err_msg=name)


def test_chunk_length_divides_iterations_and_interval():
    for iterations, every in [(400, 20), (400, 50), (400, 7), (6, 4), (1000, 1000), (97, 5)]:
        chunk = chunk_length(iterations, dividing=every)
        assert iterations % chunk == 0 and every % chunk == 0, (iterations, every, chunk)
        assert chunk <= max(1, -(-iterations // 20)), (iterations, every, chunk)
    assert (chunk_length(400), chunk_length(400, dividing=50), chunk_length(6)) == (20, 10, 1)
    started = time.perf_counter()
    assert chunk_length(10**12) == 5 * 10**10  # divisors by pairs: instant, not a 5e10-step loop
    assert time.perf_counter() - started < 1.0


# ---- stop and resume in process ----------------------------------------------------------------


def test_stop_then_resume_in_process_is_bit_identical(small, reference, tmp_path):
    env, config = small
    plan = CheckpointPlan(tmp_path / "checkpoints", {"run": "resume"}, every=4)
    seen = []
    # Asked before each chunk is dispatched: True once the first chunk's metrics reached the host,
    # so the chunk in flight (iterations 2-3) is finished and checkpointed before it stops.
    stopped = run_seeds(
        config,
        env,
        SEEDS,
        options=RunOptions(
            chunk=2,
            checkpoints=plan,
            progress=lambda done, m: seen.append(done),
            should_stop=lambda: 2 in seen,
            while_compiling=lambda: seen.append("host work"),
        ),
    )
    assert seen[:2] == ["host work", 0]  # once, before the run starts
    assert stopped.stop_reason == "interrupted" and not stopped.completed
    assert stopped.iterations_done == 4
    assert [it for it, _ in ckpt.complete_checkpoints(plan.directory)] == [4]
    assert stopped.metrics["loss"].shape == (2, 4)
    seen.clear()
    resumed = run_seeds(
        config,
        env,
        SEEDS,
        options=RunOptions(
            checkpoints=dataclasses.replace(plan, resume=True),
            progress=lambda done, m: seen.append(done),
            while_compiling=lambda: seen.append("host work"),
        ),
    )
    assert seen[:2] == ["host work", 4] and seen.count("host work") == 1
    assert resumed.completed and resumed.resumed_from == 4 and resumed.iterations_done == ITERATIONS
    assert_same_run(resumed, reference)
    # The resumed run's cost adds the stopped call's, as its checkpoint recorded it (that call's
    # compile whole; its run up to the checkpoint, written at the stop).
    total, before = resumed.cost(), stopped.cost()
    assert total["calls"] == 2 and before["calls"] == 1 and before["checkpoints"] == 1
    assert total["compile_seconds"] == pytest.approx(stopped.compile_seconds + resumed.compile_seconds)
    assert stopped.run_seconds * 0.5 < total["run_seconds"] - resumed.run_seconds <= stopped.run_seconds
    assert total["checkpoints"] == 1 + resumed.checkpoints and resumed.checkpoints >= 1


def test_restore_refuses_a_checkpoint_of_another_shape(small, checkpointed):
    env, config = small
    plan, _ = checkpointed[3]
    other = envs.make("discrete-bandit", num_actions=6)  # logits [2, 6] where the checkpoint has [2, 5]
    with pytest.raises(ckpt.CheckpointError, match="logits"):
        run_seeds(config, other, SEEDS, options=RunOptions(checkpoints=dataclasses.replace(plan, resume=True)))


def test_incomplete_checkpoint_is_skipped_and_damaged_one_refused(checkpointed, tmp_path):
    plan, _ = checkpointed[2]
    plan = dataclasses.replace(plan, directory=tmp_path / "checkpoints")
    shutil.copytree(checkpointed[2][0].directory, plan.directory)
    assert [it for it, _ in ckpt.complete_checkpoints(plan.directory)] == [4, 6]
    newest = plan.directory / ckpt.checkpoint_name(6)
    # A save cut short: orbax's files without the marker are not a checkpoint.
    (newest / ckpt.MARKER).unlink()
    folder, manifest = ckpt.latest(plan.directory)
    assert folder.name == ckpt.checkpoint_name(4) and manifest["iteration"] == 4
    # A damaged file under a complete marker is refused, not restored.
    data = sorted(
        p
        for p in (plan.directory / ckpt.checkpoint_name(4)).rglob("*")
        if p.is_file() and p.name != ckpt.MARKER and p.stat().st_size > 0
    )
    victim = max(data, key=lambda p: p.stat().st_size)
    raw = bytearray(victim.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    victim.write_bytes(bytes(raw))
    with pytest.raises(ckpt.CheckpointError, match="corrupted"):
        ckpt.latest(plan.directory)
    # The next save removes the marker-less folder.
    ckpt.prune(plan.directory, keep=3)
    assert not newest.exists()


# ---- the divergence guard ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SickBandit(DiscreteBandit):
    """A discrete bandit whose rewards turn NaN from step `sick_from` on, in about half of the
    seeds (drawn with the task, so it depends on the seed only)."""

    sick_from: int = 5

    def sample_task(self, key):
        key, sick_key = jax.random.split(key)
        return dict(super().sample_task(key), sick=jax.random.bernoulli(sick_key, 0.5), t=jnp.zeros((), jnp.int32))

    def step(self, state, action):
        after = super().step(state, action)
        task = dict(state.task, t=state.task["t"] + 1)
        reward = jnp.where(task["sick"] & (task["t"] >= self.sick_from), jnp.nan, after.reward)
        return after.replace(reward=reward.astype(jnp.float32), task=task)


def test_divergence_guard_stops_names_seeds_and_keeps_last_good_checkpoint(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(
        ENVS,
        "sick-bandit",
        EnvSpec("sick-bandit", f"{__name__}:SickBandit", "test only", ENVS["discrete-bandit"].ppo_defaults),
    )
    out = tmp_path / "run"
    # Every env steps once per iteration (32 envs, batch 32): rewards turn NaN in iteration 5.
    rc = cli.main(
        [
            "train",
            "sick-bandit",
            "--seeds",
            "4",
            "--iterations",
            "8",
            "--checkpoint-every",
            "2",
            "--set",
            "env.num_actions=5",
            "--set",
            "epochs=2",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    captured = capsys.readouterr()
    assert rc == common.EXIT_DIVERGED == 3
    assert captured.err.count("\n") == 1 and captured.err.startswith("ppo-jax: diverged:"), captured.err

    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "metrics.npz") as npz:
        metrics = dict(npz)
    assert list(metrics["seed"]) == [0, 1, 2, 3]
    sick = [s for s in range(4) if not np.all(np.isfinite(metrics["reward"][s]))]
    healthy = [s for s in range(4) if s not in sick]
    assert sick and healthy, "seeds 0-3 should mix sick and healthy tasks"
    assert summary["completed"] is False and summary["stopped"] == "diverged"
    assert summary["diverged_seeds"] == sick
    assert summary["diverged_at_iteration"] == {str(s): 5 for s in sick}
    for seed in sick:
        assert f"{seed} (iteration 5)" in captured.err
    # Stopped at the end of the chunk that held iteration 5 (8 iterations, every 2: chunks of 1).
    assert summary["iterations_done"] == 5 and metrics["reward"].shape == (4, 5)
    assert np.all(np.isfinite(metrics["reward"][healthy])) and np.all(np.isfinite(metrics["loss"][healthy]))
    assert all(summary["final_return"][s] is not None for s in healthy)
    assert all(summary["final_return"][s] is None for s in sick)
    assert np.isfinite(summary["final_return_mean_ci95"][0])
    # The last good checkpoint (iteration 4) is kept; the bad state was never saved.
    saved = [it for it, _ in ckpt.complete_checkpoints(out / "checkpoints")]
    assert saved == [2, 4]
    assert str(out / "checkpoints" / ckpt.checkpoint_name(4)) in captured.err


# ---- real processes: SIGKILL and SIGTERM, then --resume ----------------------------------------

RUN_ARGS = [
    "train",
    "discrete-bandit",
    "--seeds",
    "2",
    "--iterations",
    "400",
    "--checkpoint-every",
    "40",
    "--set",
    "env.num_actions=5",
    "--no-progress",
]


def cli_process(env: dict, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ppo_jax.cli.main", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_checkpoint_after(iteration: int, folder: Path, proc: subprocess.Popen, timeout: float = 90.0) -> int:
    """Polls until a complete checkpoint newer than `iteration` exists; returns its iteration."""
    deadline = time.monotonic() + timeout
    while True:
        found = [it for it, _ in ckpt.complete_checkpoints(folder) if it > iteration]
        if found:
            return found[-1]
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.005)


def assert_same_run_folders(a: Path, b: Path) -> None:
    with np.load(a / "metrics.npz") as ma, np.load(b / "metrics.npz") as mb:
        assert_same_arrays(dict(ma), dict(mb))
    # The final checkpoint holds the final state of every seed: params, optimiser, env, keys.
    state_a, _, _ = ckpt.load_arrays(ckpt.latest(a / "checkpoints")[0])
    state_b, _, _ = ckpt.load_arrays(ckpt.latest(b / "checkpoints")[0])
    assert_same_arrays(state_a, state_b)
    assert any(k.startswith("params/") for k in state_a) and "key" in state_a


@pytest.fixture(scope="module")
def interrupted_runs(tmp_path_factory):
    """An uninterrupted run, and beside it one run taken through every interruption in turn:
    SIGKILL after its first checkpoint, `--resume`, SIGTERM after its next checkpoint, `--resume`
    to the end. What each step left behind is recorded for the tests."""
    root = tmp_path_factory.mktemp("procs")
    env = dict(os.environ, PPO_JAX_CACHE=str(tmp_path_factory.mktemp("proc-xla")))
    whole, run = root / "whole", root / "run"
    record = {}
    proc_whole = cli_process(env, *RUN_ARGS, "--out", str(whole))
    proc = cli_process(env, *RUN_ARGS, "--out", str(run))
    wait_for_checkpoint_after(0, run / "checkpoints", proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    record["kill"] = dict(
        rc=proc.returncode,
        summary_exists=(run / "summary.json").exists(),
        checkpoint=ckpt.latest(run / "checkpoints")[1]["iteration"],
    )

    proc = cli_process(env, "train", "--resume", str(run), "--no-progress")
    wait_for_checkpoint_after(record["kill"]["checkpoint"], run / "checkpoints", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    with np.load(run / "metrics.npz") as npz:
        record["term"] = dict(
            rc=proc.returncode,
            err=err,
            summary=json.loads((run / "summary.json").read_text()),
            metrics=dict(npz),
            checkpoint=ckpt.latest(run / "checkpoints")[1]["iteration"],
        )

    proc = cli_process(env, "train", "--resume", str(run), "--no-progress")
    _, err = proc.communicate(timeout=120)
    record["end"] = dict(rc=proc.returncode, err=err, summary=json.loads((run / "summary.json").read_text()))
    _, err = proc_whole.communicate(timeout=120)
    assert proc_whole.returncode == 0, err
    return whole, run, record


def test_sigkill_then_resume_is_bit_identical(interrupted_runs):
    whole, run, record = interrupted_runs
    kill, end = record["kill"], record["end"]
    assert kill["rc"] == -signal.SIGKILL
    assert not kill["summary_exists"]  # killed mid-run, long before its end
    assert 40 <= kill["checkpoint"] < 400
    assert end["rc"] == 0, end["err"]
    assert end["summary"]["completed"] is True
    assert end["summary"]["resumed_from_iteration"] == record["term"]["checkpoint"]
    assert_same_run_folders(whole, run)


def test_sigterm_finishes_chunk_checkpoints_and_says_how_to_resume(interrupted_runs):
    whole, run, record = interrupted_runs
    term = record["term"]
    assert term["rc"] == 128 + signal.SIGTERM
    assert term["err"].count("\n") == 1 and f"ppo-jax train --resume {run}" in term["err"], term["err"]
    summary = term["summary"]
    assert summary["completed"] is False and summary["stopped"] == "interrupted"
    assert summary["resumed_from_iteration"] == record["kill"]["checkpoint"]
    done = summary["iterations_done"]
    assert record["kill"]["checkpoint"] < done < 400 and done % 20 == 0  # whole chunks (of 20)
    # The checkpoint of the stop, and the results so far, agree with the uninterrupted run.
    assert term["checkpoint"] == done
    with np.load(whole / "metrics.npz") as full:
        for name in full.files:
            expected = full[name] if name in ("seed", "advantage_hist_edges") else full[name][:, :done]
            np.testing.assert_array_equal(term["metrics"][name], expected, err_msg=name)

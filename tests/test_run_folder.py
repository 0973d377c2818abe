"""The run folder (ppo_jax.io.run_folder) and the final values a run reports (ppo_jax.io.results): config.json
written and read back, the checks that a folder is a run, and the one definition of the final return."""

from __future__ import annotations

import json

import numpy as np
import pytest

import envs
from ppo_jax.core.config import ConfigError, PPOConfig
from ppo_jax.io import results, run_folder
from ppo_jax.study.values import final_values

# ---- the final return and the final eval return -------------------------------------------------

# 2 seeds x 5 iterations.
RETURNS = np.array([[1.0, 2.0, 4.0, 8.0, 16.0], [-3.0, 0.0, 3.0, 6.0, 0.5]], np.float32)


def test_final_return_is_the_mean_of_the_last_window_iterations_per_seed():
    metrics = {"episode_return": RETURNS}
    np.testing.assert_array_equal(results.final_return(metrics, 1), [16.0, 0.5])
    # (4 + 8 + 16) / 3 and (3 + 6 + 0.5) / 3, by hand.
    np.testing.assert_allclose(results.final_return(metrics, 3), [28.0 / 3.0, 9.5 / 3.0], rtol=1e-15)
    # A run shorter than the window: the mean of all its iterations.
    np.testing.assert_allclose(results.final_return(metrics, 10), [31.0 / 5.0, 6.5 / 5.0], rtol=1e-15)
    assert results.final_return(metrics, 3).dtype == np.float64


@pytest.mark.parametrize("window", [0, -1, 1.5, None])
def test_final_return_refuses_a_window_that_is_not_a_positive_integer(window):
    with pytest.raises(ValueError, match="window"):
        results.final_return({"episode_return": RETURNS}, window)


def test_final_eval_return_is_every_seed_at_the_newest_evaluated_iteration():
    nan = np.nan
    evals = np.array(
        [[nan, 5.0, nan, 7.0, nan], [nan, 6.0, nan, nan, nan]]
    )  # seed 1 has no finite value at iteration 4 (it diverged)
    values, iteration = results.final_eval_return({"eval_return": evals})
    assert iteration == 4
    np.testing.assert_array_equal(values, [7.0, nan])
    assert results.final_eval_return({"eval_return": np.full((2, 3), nan)}) is None
    assert results.final_eval_return({"episode_return": RETURNS}) is None


def test_the_train_summary_and_the_experiments_use_the_same_final_return():
    config = PPOConfig(iterations=5, batch_size=32, num_envs=None, minibatches=1)
    evals = np.array([[np.nan, 1.0, np.nan, 2.0, np.nan], [np.nan, 3.0, np.nan, 4.0, np.nan]])
    metrics = {"episode_return": RETURNS, "eval_return": evals}
    summary = results.summarize("single-peak", config, metrics, [0, 1], {}, window=3)
    assert summary["final_return_window"] == 3
    np.testing.assert_allclose(summary["final_return"], [28.0 / 3.0, 9.5 / 3.0], rtol=1e-15)
    assert summary["eval_iteration"] == 4 and summary["final_eval_return"] == [2.0, 4.0]
    assert results.summarize("single-peak", config, metrics, [0, 1], {})["final_return_window"] == 1
    values = final_values(metrics, 3)
    np.testing.assert_array_equal(values["final_return"], summary["final_return"])
    np.testing.assert_array_equal(values["final_eval_return"], summary["final_eval_return"])


def test_the_summarys_intervals_stay_inside_the_seeds_range():
    """A bandit's returns here are at most 1: the t interval of 19 converged seeds and one stuck one
    reaches above 1; summary.json's (the percentile bootstrap's) stays inside the seeds' range."""
    config = PPOConfig(iterations=2, batch_size=32, num_envs=None, minibatches=1)
    final = np.array([1.0] * 19 + [0.45])
    metrics = {
        "episode_return": np.stack([np.full(20, 0.3), final], axis=1),
        "eval_return": np.stack([np.full(20, np.nan), final], axis=1),
        "p_optimal": np.stack([np.full(20, 0.01), final], axis=1),
    }
    summary = results.summarize("discrete-bandit", config, metrics, list(range(20)), {})
    for key in ("final_return_mean_ci95", "final_eval_return_mean_ci95"):
        mean, low, high = summary[key]
        assert 0.45 <= low <= mean <= high <= 1.0, key
        assert mean == pytest.approx(final.mean())
    rate, low, high = summary["converged_fraction_ci95"]
    assert rate == 0.95 and 0.0 <= low < rate < high <= 1.0


# ---- config.json --------------------------------------------------------------------------------


def _recorded() -> dict:
    env = envs.make("discrete-bandit", num_actions=7)
    config = envs.get_spec("discrete-bandit").default_config().replace(iterations=4)
    return run_folder.make_config("discrete-bandit", env, config, (3, 4), 2, 5)


def test_config_json_round_trip(tmp_path):
    recorded = _recorded()
    run_folder.write_config(tmp_path / "run", recorded)
    assert json.loads((tmp_path / "run" / run_folder.CONFIG).read_text()) == recorded
    read = run_folder.read_config(tmp_path / "run")
    assert read == recorded and read["version"] == run_folder.CONFIG_VERSION
    run = run_folder.parse_config(read, "here")
    assert (run.env_name, run.seeds, run.checkpoint_every, run.keep_checkpoints) == ("discrete-bandit", (3, 4), 2, 5)
    assert run.env.num_actions == 7 and run.config.iterations == 4


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda d: d.update(version=2), "has version 2"),
        (lambda d: d["ppo"].update(lr=-1.0), "config.json: lr=-1.0"),
        (lambda d: d.update(seeds=[]), "seeds=[] is invalid"),
        (lambda d: d.pop("env"), "is not a ppo-jax run config (KeyError"),
    ],
)
def test_a_bad_config_json_is_one_line_naming_the_field(tmp_path, change, expected):
    recorded = _recorded()
    change(recorded)
    (tmp_path / run_folder.CONFIG).write_text(json.dumps(recorded))
    with pytest.raises(run_folder.RunFolderError) as info:
        run_folder.parse_config(run_folder.read_config(tmp_path, "--resume X"), "--resume X")
    message = str(info.value)
    assert expected in message and message.startswith("--resume X") and "\n" not in message


def test_what_is_not_a_run_folder(tmp_path):
    with pytest.raises(run_folder.RunFolderError, match="is not a run folder \\(no such folder\\)"):
        run_folder.check_run_folder(tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(run_folder.RunFolderError, match="is not a run folder \\(a file\\)"):
        run_folder.check_run_folder(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    with pytest.raises(run_folder.RunFolderError, match="no config.json\\); allowed"):
        run_folder.check_run_folder(tmp_path / "empty")
    for name in ("kl-reverse_softmax", "clip_softmax"):
        run_folder.write_config(tmp_path / "multi" / name, _recorded())
    assert run_folder.sub_runs(tmp_path / "multi") == [
        tmp_path / "multi" / "clip_softmax",
        tmp_path / "multi" / "kl-reverse_softmax",
    ]
    with pytest.raises(run_folder.RunFolderError, match="holds several runs.*clip_softmax"):
        run_folder.check_run_folder(tmp_path / "multi")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / run_folder.CONFIG).write_bytes(b"\xff\xfe")
    with pytest.raises(run_folder.RunFolderError, match="config.json is unreadable"):
        run_folder.read_config(tmp_path / "bad")
    assert issubclass(run_folder.RunFolderError, ConfigError)


def test_is_completed_reads_summary_json(tmp_path):
    assert not run_folder.is_completed(tmp_path)
    (tmp_path / run_folder.SUMMARY).write_text('{"completed": false}')
    assert not run_folder.is_completed(tmp_path)
    (tmp_path / run_folder.SUMMARY).write_text("[1, 2]")
    assert not run_folder.is_completed(tmp_path)
    (tmp_path / run_folder.SUMMARY).write_text('{"completed": true}')
    assert run_folder.is_completed(tmp_path)


def test_load_run_of_a_folder_without_results_is_one_line(tmp_path):
    with pytest.raises(run_folder.RunFolderError, match="no such folder"):
        results.load_run(tmp_path / "missing")
    run_folder.write_config(tmp_path / "run", _recorded())
    with pytest.raises(run_folder.RunFolderError, match="has no results \\(summary.json is missing"):
        results.load_run(tmp_path / "run")
    (tmp_path / "run" / run_folder.SUMMARY).write_text('{"completed": true}')
    results.write_metrics(tmp_path / "run", {"episode_return": RETURNS}, [3, 4], 32)
    run = results.load_run(tmp_path / "run")
    assert run["config"] == _recorded() and run["summary"] == {"completed": True}
    np.testing.assert_array_equal(run["metrics"]["episode_return"], RETURNS)
    np.testing.assert_array_equal(run["metrics"]["seed"], [3, 4])


# ---- where a new run goes: never mixed with an older one ------------------------------------------


def _run_in(folder, env_name="discrete-bandit", files=("summary.json", "eval.json")):
    """A run folder's files (contents are not read here but for config.json's env)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / run_folder.CONFIG).write_text(json.dumps({"version": 1, "env": env_name}))
    for name in files:
        (folder / name).write_text("{}")
    (folder / run_folder.POLICIES).mkdir(exist_ok=True)
    (folder / run_folder.POLICIES / "policy.json").write_text("{}")
    return folder


def test_check_out_takes_a_new_or_empty_folder_and_refuses_one_that_holds_a_run(tmp_path):
    assert run_folder.check_out(tmp_path / "new", overwrite=False) is False
    (tmp_path / "empty").mkdir()
    assert run_folder.check_out(tmp_path / "empty", overwrite=False) is False
    run = _run_in(tmp_path / "run")
    with pytest.raises(run_folder.RunFolderError) as info:
        run_folder.check_out(run, overwrite=False)
    message = str(info.value)
    assert message == (
        f"--out {str(run)!r} already holds a run: {run}/ (discrete-bandit); allowed: a new or empty folder, "
        "or --overwrite to replace it whole"
    )
    assert run_folder.check_out(run, overwrite=True) is True
    # Python's spelling, for save_run; a stopped run with checkpoints also names --resume on the CLI.
    with pytest.raises(run_folder.RunFolderError, match=r"^out='.*' already holds .* or overwrite=True to replace"):
        run_folder.check_out(run, False, flag="out=", overwrite_flag="overwrite=True", resume_hint=False)
    (run / run_folder.CHECKPOINTS).mkdir()
    with pytest.raises(run_folder.RunFolderError, match=f"or ppo-jax train --resume {run} to continue it$"):
        run_folder.check_out(run, overwrite=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(run_folder.RunFolderError, match="exists and is not a folder"):
        run_folder.check_out(tmp_path / "file", overwrite=True)


def test_a_folder_of_several_configurations_holds_runs_and_a_folder_of_other_things_is_never_replaced(tmp_path):
    multi = tmp_path / "multi"
    for name in ("clip_softmax", "kl-reverse_softmax_lr=0.1"):
        _run_in(multi / name)
    (multi / "comparison.json").write_text("{}")
    (multi / "curves.png").write_bytes(b"")
    (multi / ".summary.json.abc123_x.tmp.json").write_text("")  # an atomic write cut short
    runs, foreign = run_folder.held_runs(multi)
    assert runs == [f"{multi}/clip_softmax/ (discrete-bandit)", f"{multi}/kl-reverse_softmax_lr=0.1/ (discrete-bandit)"]
    assert foreign == []
    assert run_folder.check_out(multi, overwrite=True) is True
    # runs/ of the README (run folders named otherwise) is no one run: --overwrite must not delete it.
    _run_in(tmp_path / "runs" / "quickstart")
    (tmp_path / "notes").mkdir()
    _run_in(tmp_path / "notes")
    (tmp_path / "notes" / "todo.txt").write_text("x")
    for folder, named in ((tmp_path / "runs", "quickstart/"), (tmp_path / "notes", "todo.txt")):
        with pytest.raises(run_folder.RunFolderError) as info:
            run_folder.check_out(folder, overwrite=True)
        assert f"holds files that no ppo-jax run writes ({named})" in str(info.value)
    assert (tmp_path / "notes" / "todo.txt").exists()


def test_writing_run_in_place_or_beside_the_older_run_which_it_replaces_whole_at_the_end(tmp_path):
    out = tmp_path / "out"
    with run_folder.writing_run(out, replace=False) as root:
        assert root == out and out.is_dir()
    old = _run_in(out, files=("summary.json", "eval.json", "metrics.npz"))
    staging = run_folder.staging_folder(out)
    assert staging == tmp_path / ".out.new"
    staging.mkdir()
    (staging / "left-over").write_text("of a run killed before it ended")
    before = sorted(p.name for p in old.iterdir())
    with run_folder.writing_run(out, replace=True) as root:
        assert root == staging and list(root.iterdir()) == []  # the leftover is gone
        (root / run_folder.CONFIG).write_text(json.dumps({"env": "single-peak"}))
        # Until the block ends the older run is whole: a process killed now leaves it as it was.
        assert sorted(p.name for p in out.iterdir()) == before
    assert sorted(p.name for p in out.iterdir()) == [run_folder.CONFIG]
    assert json.loads((out / run_folder.CONFIG).read_text())["env"] == "single-peak"
    assert not staging.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    # A crash inside the block leaves the older run and no staging folder.
    with pytest.raises(RuntimeError), run_folder.writing_run(out, replace=True) as root:
        (root / run_folder.CONFIG).write_text("{}")
        raise RuntimeError("crash")
    assert json.loads((out / run_folder.CONFIG).read_text())["env"] == "single-peak"
    assert not staging.exists()


def test_writing_a_runs_files_removes_the_eval_json_of_the_policies_they_replace(tmp_path):
    from ppo_jax.io import run_writer
    from ppo_jax.run.result import RunResult

    config = PPOConfig(iterations=5, batch_size=32, minibatches=1)
    result = RunResult(config, [0, 1], {"episode_return": RETURNS}, None, 1.0, 2.0, iterations_done=5)
    (tmp_path / run_folder.EVAL).write_text("{}")  # evaluated the policies of a run now resumed
    summary = run_writer.run_summary("single-peak", config, result, [0, 1])
    assert summary["completed"] is True and summary["resumed_from_iteration"] == 0
    run_writer.write_run_files(tmp_path, "single-peak", envs.make("single-peak"), config, result, summary, [0, 1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv", "metrics.npz", "summary.json"]

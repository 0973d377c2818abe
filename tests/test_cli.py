"""The `ppo-jax` command: one-line errors with exit code 2 before any compile, `envs`, `--help`,
and an end-to-end `train` with its output files."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ppo_jax.cli import main as cli
from ppo_jax.cli import train
from ppo_jax.core.config import PPOConfig

ENV = dict(os.environ, PPO_JAX_CACHE="0")


def run_cli(capsys, argv):
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(err: str, *names: str) -> None:
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert err.startswith("ppo-jax: error: "), repr(err)
    assert "Traceback" not in err
    for name in names:
        assert name in err, (name, err)


# ---- input errors: exit 2, one line on stderr naming the bad value, nothing compiled ------------

DB = ["train", "discrete-bandit"]
SP = ["train", "single-peak"]

ERRORS = {
    "unknown env": (["train", "no-such-env"], ["'no-such-env'", "discrete-bandit"]),
    "unknown objective": (DB + ["--objective", "clipp"], ["'clipp'"]),
    "unknown objective in a list": (DB + ["--objective", "clip,kl-sideways"], ["'kl-sideways'"]),
    "unknown policy": (DB + ["--policy", "laplace"], ["'laplace'"]),
    "beta on discrete": (DB + ["--policy", "beta"], ["'beta'", "discrete"]),
    "softmax on box": (SP + ["--policy", "softmax"], ["'softmax'", "continuous"]),
    "unknown --set key": (DB + ["--set", "learning_rate=0.1"], ["'learning_rate'"]),
    "unknown env key": (DB + ["--set", "env.arms=10"], ["'env.arms'"]),
    "lr not a number": (DB + ["--set", "lr=abc"], ["lr=", "'abc'"]),
    "num_actions not an integer": (DB + ["--set", "env.num_actions=1.5"], ["env.num_actions=", "'1.5'"]),
    # An env's own check names the parameter as Python and the CLI both read it: "NAME: key=value".
    "num_actions too small": (DB + ["--set", "env.num_actions=1"], ["discrete-bandit: num_actions=1"]),
    "lr zero": (DB + ["--set", "lr=0"], ["lr=0"]),
    "lr negative": (DB + ["--set", "lr=-1"], ["lr=-1"]),
    "lr nan": (DB + ["--set", "lr=nan"], ["lr=nan"]),
    # Runs that would differ in nothing: kl_beta swept under clip (--objective all includes it).
    "kl_beta swept under clip": (DB + ["--objective", "all", "--set", "kl_beta=1,3"], ["kl_beta=1,3", "clip"]),
    "seeds zero": (DB + ["--seeds", "0"], ["--seeds 0"]),
    "seeds not an integer": (DB + ["--seeds", "two"], ["--seeds", "'two'", "allowed: an integer"]),
    "seeds a float": (DB + ["--seeds", "1.5"], ["--seeds", "'1.5'", "allowed: an integer"]),
    # A comma list with a hole or a repeat is refused, not read as the names it holds.
    "empty entry in --objective": (DB + ["--objective", "clip,,kl-forward"], ["'clip,,kl-forward'", "empty entry"]),
    "trailing comma in --objective": (DB + ["--objective", "clip,"], ["'clip,'", "empty entry"]),
    "only a comma in --objective": (DB + ["--objective", ","], ["--objective ','", "empty entry"]),
    "repeat in --objective": (DB + ["--objective", "clip,clip"], ["'clip,clip'", "repeats 'clip'"]),
    "all beside names": (DB + ["--objective", "all,clip"], ["'all,clip'", "all"]),
    "empty entry in --policy": (SP + ["--policy", "beta,,gaussian"], ["--policy 'beta,,gaussian'", "empty entry"]),
    "empty entry in a sweep": (DB + ["--set", "lr=0.1,,0.03"], ["lr=0.1,,0.03", "empty entry"]),
    "empty entry in hidden_sizes": (SP + ["--set", "hidden_sizes=64,,64"], ["hidden_sizes='64,,64'", "empty entry"]),
    "gamma above 1": (DB + ["--set", "gamma=2"], ["gamma=2"]),
    "batch not divisible": (DB + ["--set", "minibatches=5"], ["batch_size=32", "minibatches=5"]),
    "batch not divisible (both set)": (
        SP + ["--set", "batch_size=100", "--set", "minibatches=16"],
        ["batch_size=100", "minibatches=16"],
    ),
    "set without =": (DB + ["--set", "lr"], ["'lr'", "KEY=VALUE"]),
    "unknown gaussian_scale": (SP + ["--set", "gaussian_scale=foo"], ["gaussian_scale='foo'", "exp", "softplus"]),
    "tanh_squash not a bool": (SP + ["--set", "tanh_squash=maybe"], ["tanh_squash=", "'maybe'", "true/false"]),
    "iterations and total-steps": (
        DB + ["--iterations", "4", "--total-steps", "100"],
        ["--iterations", "--total-steps"],
    ),
    "iterations zero": (DB + ["--iterations", "0"], ["--iterations 0"]),
    "total-steps below one batch": (DB + ["--total-steps", "10"], ["--total-steps 10"]),
    "single-peak low >= high": (SP + ["--set", "env.low=2"], ["single-peak: low=2.0"]),
    "unknown flag": (DB + ["--bogus"], ["--bogus"]),
    "missing env": (["train"], ["env"]),
    "unknown command": (["fly"], ["'fly'"]),
}


@pytest.fixture
def no_compile(monkeypatch):
    """Training would fail the test: input errors must be found before anything is built or compiled."""
    import ppo_jax.core.train
    import ppo_jax.run.runner

    def refuse(*args, **kwargs):
        raise AssertionError("training started for bad input")

    monkeypatch.setattr(ppo_jax.run.runner, "run_seeds", refuse)
    monkeypatch.setattr(ppo_jax.core.train, "make_trainer", refuse)


@pytest.mark.parametrize("argv,names", list(ERRORS.values()), ids=list(ERRORS))
def test_input_errors(capsys, tmp_path, no_compile, argv, names):
    out_dir = tmp_path / "out"
    rc, out, err = run_cli(capsys, argv + ["--out", str(out_dir), "--no-progress"])
    assert rc == 2
    assert_one_line_error(err, *names)
    assert out == ""
    assert not out_dir.exists()  # nothing written either


def test_error_messages_quote_newlines_on_one_line(capsys, tmp_path, no_compile):
    rc, _, err = run_cli(capsys, DB + ["--set", "env.num_actions=1\n2", "--out", str(tmp_path / "o")])
    assert rc == 2
    assert_one_line_error(err, "env.num_actions")


def test_subprocess_error_is_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "ppo_jax.cli.main", "train", "discrete-bandit", "--set", "lr=abc"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=120,
    )
    assert proc.returncode == 2
    assert_one_line_error(proc.stderr, "lr=", "'abc'")
    assert proc.stdout == ""


@pytest.mark.slow
def test_console_script_error_is_one_line():
    script = Path(sys.executable).parent / "ppo-jax"
    if not script.exists():
        pytest.skip(f"no console script at {script}")
    proc = subprocess.run(
        [str(script), "train", "single-peak", "--policy", "softmax", "--seeds", "2"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=120,
    )
    assert proc.returncode == 2
    assert_one_line_error(proc.stderr, "'softmax'")


def test_help_into_a_closed_pipe_exits_1_without_a_traceback():
    read, write = os.pipe()
    proc = subprocess.Popen(
        [sys.executable, "-m", "ppo_jax.cli.main", "train", "--help"],
        stdout=write,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    os.close(write)
    os.close(read)  # the reader (`| head`) is gone before the command has started writing
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in err, err


@pytest.mark.slow
def test_a_finished_command_flushes_its_output_before_the_fast_exit(tmp_path):
    out = tmp_path / "out"
    argv = DB + ["--objective", "clip,kl-forward", "--seeds", "2", "--iterations", "2", "--set", "env.num_actions=5"]
    proc = subprocess.run(
        [sys.executable, "-m", "ppo_jax.cli.main", *argv, "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    # The process ends in os._exit (cli.main.console) with stdout a pipe, so block-buffered: an exit
    # taken before Python's own flush of stdout would lose the table and this last line.
    assert proc.stdout.rstrip().endswith(f"figure: {out / 'curves.png'}"), proc.stdout
    assert "kl-forward" in proc.stdout
    summaries = [json.loads((out / f"{o}_softmax" / "summary.json").read_text()) for o in ("clip", "kl-forward")]
    assert [s["objective"] for s in summaries] == ["clip", "kl-forward"]


# ---- planning without running ---------------------------------------------------------------


def plan(argv):
    return train.plan_train(cli.build_parser().parse_args(argv))


@pytest.mark.parametrize("total,iterations", [(100, 4), (96, 3), (97, 4), (32, 1)])
def test_total_steps_rounds_up_to_whole_iterations(total, iterations):
    p = plan(DB + ["--total-steps", str(total)])
    assert p.configs[0].batch_size == 32
    assert p.configs[0].iterations == iterations
    assert p.configs[0].env_steps == 32 * iterations


def test_plan_applies_sets_and_choices(tmp_path):
    p = plan(
        DB
        + [
            "--objective",
            "all",
            "--seeds",
            "3",
            "--seed0",
            "5",
            "--set",
            "lr=0.001",
            "--set",
            "env.num_actions=7",
            "--out",
            str(tmp_path),
        ]
    )
    assert [c.objective for c in p.configs] == ["clip", "kl-forward", "kl-reverse"]
    assert all(c.lr == 0.001 and c.policy == "softmax" for c in p.configs)
    assert p.env.num_actions == 7 and p.seeds == (5, 6, 7) and p.out == tmp_path


def test_a_sweep_of_the_value_coefficient_packs_and_is_refused_without_a_value_loss():
    from ppo_jax.core.config import ConfigError
    from ppo_jax.core.packing import group

    p = plan(SP + ["--set", "network=mlp", "--set", "baseline=value", "--set", "value_coef=0.5,1"])
    assert [c.value_coef for c in p.configs] == [0.5, 1.0] and group(p.configs) == [[0, 1]]
    with pytest.raises(ConfigError) as err:
        plan(SP + ["--set", "value_coef=0.5,1"])
    message = str(err.value)
    assert "\n" not in message and "value_coef" in message and "no value loss" in message, message


def test_plan_parses_the_gaussian_options():
    p = plan(SP + ["--set", "tanh_squash=true", "--set", "gaussian_scale=softplus"])
    assert p.configs[0].tanh_squash is True and p.configs[0].gaussian_scale == "softplus"
    assert plan(SP).configs[0].tanh_squash is False and plan(SP).configs[0].gaussian_scale == "exp"


# ---- envs and help ------------------------------------------------------------------------------


def test_envs_lists_bandits_with_action_spaces(capsys):
    rc, out, err = run_cli(capsys, ["envs"])
    assert rc == 0 and "Traceback" not in err
    rows = {line.split()[0]: line for line in out.splitlines()[2:] if line.strip()}
    expected = {
        "single-peak": "Box([-1.5, 1.5]^1)",
        "double-peak": "Box([-5, 5]^1)",
        "discrete-bandit": "Discrete(100)",
        "contextual-bandit": "Discrete(10)",
    }
    for name, space in expected.items():
        assert name in rows, out
        assert space in rows[name], rows[name]


def test_train_help_lists_every_key(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for field in dataclasses.fields(PPOConfig):
        assert field.name in out, field.name
    for key in (
        "env.num_actions",
        "env.noise",
        "env.permute",
        "env.num_contexts",
        "env.peak_low",
        "--set",
        "--total-steps",
        "--iterations",
        "--seeds",
        "kl-forward",
        "kl-reverse",
    ):
        assert key in out, key
    # Every table of the help is aligned: each block's "default" column starts at one place.
    for block in ("config keys", "environment keys"):
        lines = out.split(block, 1)[1].split("\n\n", 1)[0].splitlines()[1:]
        assert len(lines) > 10 and len({line.index(" default ") for line in lines}) == 1, block


@pytest.mark.parametrize("key", ["hidden_sizes", "value_hidden_sizes"])
@pytest.mark.parametrize("text", ["[]", "64,,64", "x", "0"])
def test_a_bad_list_value_is_refused_in_the_words_train_help_gives_its_key(capsys, tmp_path, no_compile, key, text):
    """`--set hidden_sizes=[]` says what is allowed as `train --help` lists the key's type: one
    wording (the list's, and that a size is >= 1), not one for the list and another for an element."""
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    row = next(line for line in capsys.readouterr().out.splitlines() if line.split()[:1] == [key])
    listed = row.split(None, 1)[1].rsplit(" default ", 1)[0].strip()
    assert listed.startswith("a comma-separated list of integers >= 1")
    rc, out, err = run_cli(capsys, SP + ["--set", f"{key}={text}", "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2 and out == ""
    assert_one_line_error(err, key)
    assert err.rstrip("\n").endswith(f"; allowed: {listed}"), err


@pytest.mark.parametrize(
    "argv", [["--help"], ["bench", "--help"], ["experiment", "--help"], ["eval", "--help"], ["render", "--help"]]
)
def test_every_help_prints_and_exits_0(capsys, argv):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ppo-jax")
    if argv == ["--help"]:
        for command in ("envs", "train", "bench", "experiment", "eval", "render"):
            assert f"    {command} " in out, command


def test_help_and_bad_input_import_no_jax():
    code = (
        "import sys; from ppo_jax.cli import main; main.build_parser(); "
        "rc = main.main(['train', '--resume', '/nonexistent/run']); "
        "print(rc, sorted(m for m in ('jax', 'numpy', 'scipy') if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert proc.stdout.split("\n")[0] == "2 []", proc.stdout + proc.stderr
    assert "is not a run folder (no such folder)" in proc.stderr


# ---- run folders: nothing lost or stale (training stood in for: nothing compiles) -------------------


@pytest.fixture
def stand_in(monkeypatch):
    """`run_seeds` returns a finished run's result at once (no state: no policies); `during(config)`,
    if set, is called while the run "trains"."""
    import ppo_jax.run.runner
    from ppo_jax.run.result import RunResult

    calls = {"during": None}

    def run_seeds(config, env, seeds, *args, **kwargs):
        if calls["during"] is not None:
            calls["during"](config)
        metrics = {"episode_return": np.zeros((len(seeds), config.iterations), np.float32)}
        return RunResult(config, list(seeds), metrics, None, 0.5, 1.0, iterations_done=config.iterations)

    monkeypatch.setattr(ppo_jax.run.runner, "run_seeds", run_seeds)
    return calls


def _older_run(out: Path) -> list[str]:
    """`out` as a discrete-bandit run evaluated and logged leaves it; returns its entries."""
    argv = DB + ["--seeds", "2", "--iterations", "2", "--out", str(out), "--no-progress"]
    assert cli.main(argv) == 0
    for name in ("eval.json", "tensorboard/seed_0/events", "policies/policy.json"):
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("{}")
    return sorted(p.name for p in out.iterdir())


def test_a_folder_holding_a_run_is_refused_before_anything_compiles(tmp_path, capsys, stand_in):
    out = tmp_path / "X"
    before = _older_run(out)
    capsys.readouterr()
    stand_in["during"] = lambda config: pytest.fail("training started")
    rc, printed, err = run_cli(capsys, SP + ["--seeds", "2", "--iterations", "2", "--out", str(out), "--no-progress"])
    assert rc == 2 and printed == ""
    assert_one_line_error(err, f"--out {str(out)!r} already holds a run: {out}/ (discrete-bandit)", "--overwrite")
    assert sorted(p.name for p in out.iterdir()) == before
    assert json.loads((out / "config.json").read_text())["env"] == "discrete-bandit"


def test_overwrite_replaces_the_older_run_whole_once_the_new_one_ends(tmp_path, capsys, stand_in):
    out = tmp_path / "X"
    before = _older_run(out)
    assert {"eval.json", "tensorboard", "policies"} <= set(before)
    seen = {}

    def during(config):  # a process killed now leaves the older run as it was
        seen["out"] = sorted(p.name for p in out.iterdir())
        seen["env"] = json.loads((out / "config.json").read_text())["env"]
        seen["new"] = json.loads((tmp_path / ".X.new" / "config.json").read_text())["env"]

    stand_in["during"] = during
    argv = SP + ["--seeds", "2", "--iterations", "2", "--out", str(out), "--overwrite", "--no-progress"]
    rc, printed, err = run_cli(capsys, argv)
    assert rc == 0, err
    assert seen == {"out": before, "env": "discrete-bandit", "new": "single-peak"}
    # Nothing of the older run is left: no eval.json, policies/ or TensorBoard logs of it.
    new_run = ["config.json", "curves.png", "curves.svg", "metrics.csv", "metrics.npz", "summary.json"]
    assert sorted(p.name for p in out.iterdir()) == new_run
    assert json.loads((out / "summary.json").read_text())["env"] == "single-peak"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X"]
    assert f"wrote {out}/ (config.json" in printed and ".X.new" not in printed


def test_overwrite_leaves_the_older_run_when_the_new_one_fails_and_never_deletes_other_files(
    tmp_path, capsys, stand_in
):
    out = tmp_path / "X"
    before = _older_run(out)
    stand_in["during"] = lambda config: (_ for _ in ()).throw(RuntimeError("crash"))
    with pytest.raises(RuntimeError, match="crash"):
        cli.main(SP + ["--seeds", "2", "--iterations", "2", "--out", str(out), "--overwrite", "--no-progress"])
    assert sorted(p.name for p in out.iterdir()) == before and sorted(p.name for p in tmp_path.iterdir()) == ["X"]
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    rc, _, err = run_cli(capsys, SP + ["--out", str(out), "--overwrite", "--no-progress"])
    assert rc == 2
    assert_one_line_error(err, "holds files that no ppo-jax run writes (notes.txt)")
    assert (out / "notes.txt").read_text() == "mine"


def test_several_configurations_say_where_their_files_are_and_why_no_eval_column(tmp_path, capsys, stand_in):
    out = tmp_path / "multi"
    argv = DB + ["--objective", "clip,kl-reverse", "--seeds", "2", "--iterations", "2", "--out", str(out)]
    rc, printed, err = run_cli(capsys, argv + ["--no-progress"])
    assert rc == 0, err
    assert (
        f"wrote {out}/: clip_softmax/, kl-reverse_softmax/ (each: config.json, metrics.npz, metrics.csv, "
        "summary.json, policies/), comparison.json, comparison.csv; figure:" in printed
    )
    header = next(line for line in printed.splitlines() if line.startswith("objective"))
    assert "eval return" not in header and "final return" in header
    assert "(no eval return column: eval_envs=0" in printed
    for name in ("clip_softmax", "kl-reverse_softmax"):
        assert (out / name / "summary.json").is_file() and not (out / "summary.json").exists()


# ---- end to end -----------------------------------------------------------------------------------

SUMMARY_KEYS = {
    "env",
    "objective",
    "policy",
    "seeds",
    "iterations",
    "env_steps",
    "final_return",
    "steps_per_second",
    "compile_seconds",
    "device",
    "jax_version",
    "p_optimal",
    "converged_fraction",
}


@pytest.fixture(scope="module")
def two_config_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    rc = cli.main(
        [
            "train",
            "discrete-bandit",
            "--objective",
            "clip,kl-reverse",
            "--seeds",
            "3",
            "--iterations",
            "4",
            "--set",
            "env.num_actions=10",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    return rc, out


@pytest.mark.slow
def test_train_end_to_end_files(two_config_run):
    rc, out = two_config_run
    assert rc == 0
    assert (out / "curves.png").stat().st_size > 0
    comparison = json.loads((out / "comparison.json").read_text())
    assert [s["objective"] for s in comparison["runs"]] == ["clip", "kl-reverse"]
    assert comparison["programs_compiled"] == 1  # two objectives of one family: one packed program
    assert {s["program"] for s in comparison["runs"]} == {0}
    for objective in ("clip", "kl-reverse"):
        run_dir = out / f"{objective}_softmax"
        for name in ("config.json", "metrics.npz", "metrics.csv", "summary.json"):
            assert (run_dir / name).is_file(), run_dir / name
        config = json.loads((run_dir / "config.json").read_text())
        assert config["env"] == "discrete-bandit" and config["seeds"] == [0, 1, 2]
        assert config["env_params"]["num_actions"] == 10
        assert config["ppo"]["objective"] == objective and config["ppo"]["iterations"] == 4
        assert PPOConfig.from_dict(config["ppo"]).validate().batch_size == 32


@pytest.mark.slow
@pytest.mark.parametrize("objective", ["clip", "kl-reverse"])
def test_train_end_to_end_summary_and_metrics(two_config_run, objective):
    _, out = two_config_run
    run_dir = out / f"{objective}_softmax"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary), SUMMARY_KEYS - set(summary)
    assert (summary["env"], summary["objective"], summary["policy"]) == ("discrete-bandit", objective, "softmax")
    assert summary["seeds"] == [0, 1, 2] and summary["iterations"] == 4
    assert summary["env_steps"] == 4 * 32
    assert len(summary["final_return"]) == 3 and len(summary["p_optimal"]) == 3
    assert summary["steps_per_second"] > 0 and summary["compile_seconds"] > 0
    assert isinstance(summary["device"], str) and summary["device"]
    import jax

    assert summary["jax_version"] == jax.__version__
    p = np.array(summary["p_optimal"])
    assert np.all((p >= 0) & (p <= 1))
    assert 0.0 <= summary["converged_fraction"] <= 1.0
    assert summary["converged_fraction"] == pytest.approx(np.mean(p >= 0.95))

    with np.load(run_dir / "metrics.npz") as data:
        npz = {k: data[k] for k in data.files}
    assert npz["episode_return"].shape == (3, 4)
    np.testing.assert_array_equal(npz["seed"], [0, 1, 2])
    np.testing.assert_allclose(summary["final_return"], npz["episode_return"][:, -1], rtol=1e-6)
    np.testing.assert_allclose(summary["p_optimal"], npz["p_optimal"][:, -1], rtol=1e-6)

    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert len(body) == 3 * 4
    assert header[:3] == ["seed", "iteration", "env_steps"] and "episode_return" in header
    col = {name: i for i, name in enumerate(header)}
    seeds = [int(r[col["seed"]]) for r in body]
    iterations = [int(r[col["iteration"]]) for r in body]
    assert seeds == [0] * 4 + [1] * 4 + [2] * 4 and iterations == [1, 2, 3, 4] * 3
    assert [int(r[col["env_steps"]]) for r in body] == [32, 64, 96, 128] * 3
    csv_return = np.array([float(r[col["episode_return"]]) for r in body]).reshape(3, 4)
    np.testing.assert_allclose(csv_return, npz["episode_return"], rtol=1e-6)
    # Rewards on the 10-arm bandit lie in about [-0.5, 1]; a fresh uniform policy earns ~0.3.
    assert np.all(np.abs(csv_return) < 1.5)


@pytest.mark.slow
def test_single_config_writes_into_out(tmp_path, capsys):
    out = tmp_path / "single"
    rc, stdout, err = run_cli(
        capsys,
        [
            "train",
            "discrete-bandit",
            "--objective",
            "kl-reverse",
            "--seeds",
            "2",
            "--iterations",
            "2",
            "--set",
            "env.num_actions=10",
            "--out",
            str(out),
            "--no-progress",
        ],
    )
    assert rc == 0, err
    for name in ("config.json", "metrics.npz", "metrics.csv", "summary.json", "curves.png"):
        assert (out / name).is_file(), name
    assert not (out / "comparison.json").exists()
    assert not [p for p in out.iterdir() if p.is_dir() and (p / "summary.json").exists()]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["objective"] == "kl-reverse" and summary["seeds"] == [0, 1]
    assert summary["env_steps"] == 2 * 32
    assert "kl-reverse" in stdout  # the summary table


@pytest.mark.parametrize(
    "item, words",
    [("lr=0.1,0.1", ["lr=0.1,0.1", "distinct"]), ("clip_eps=0.2,x", ["clip_eps", "a number"])],
)
def test_several_values_of_a_swept_key_are_checked_before_compiling(capsys, tmp_path, item, words):
    rc, _, err = run_cli(capsys, DB + ["--set", item, "--out", str(tmp_path / "r")])
    assert rc == 2
    assert_one_line_error(err, *words)


@pytest.mark.slow
def test_several_values_of_a_swept_key_run_packed_one_folder_each(capsys, tmp_path):
    out = tmp_path / "sweep"
    argv = DB + ["--objective", "clip", "--set", "lr=0.1,0.03", "--seeds", "2", "--iterations", "2"]
    rc, printed, err = run_cli(capsys, argv + ["--set", "anneal_lr=false", "--out", str(out), "--no-progress"])
    assert rc == 0, err
    assert "program 1 of 1: clip/softmax lr=0.1, clip/softmax lr=0.03 (packed: lr per run)" in printed
    comparison = json.loads((out / "comparison.json").read_text())
    assert comparison["programs_compiled"] == 1
    assert [r["settings"] for r in comparison["runs"]] == [{"lr": 0.1}, {"lr": 0.03}]
    for lr in (0.1, 0.03):
        run_dir = out / f"clip_softmax_lr={lr:g}"
        assert json.loads((run_dir / "config.json").read_text())["ppo"]["lr"] == lr
        with np.load(run_dir / "metrics.npz") as metrics:  # the rate each run trained at
            np.testing.assert_allclose(metrics["lr"], lr, rtol=1e-6)

"""Hostile input to `ppo-jax train`: every case ends in exit code 2 with exactly one stderr line
`ppo-jax: error: ...` (no traceback), or in a valid run (exit 0) — never a crash, a hang, or a
NaN result presented as success.

The property tests call `ppo_jax.cli.main.main(argv)` in this process with training replaced by a
stand-in (so a valid input costs milliseconds, not a compile); one real, tiny run checks that a
config that produces NaN ends in the divergence guard's exit code 3 rather than 0. `--resume` is
fed folders that are not runs, runs of another config version, and damaged checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from envs.registry import ENVS
from ppo_jax.cli import common, train
from ppo_jax.cli import main as cli
from ppo_jax.core.config import MAX_SEEDS, PPOConfig
from ppo_jax.io.run_folder import CONFIG_VERSION, write_config
from ppo_jax.run import checkpoint as ckpt

BANDITS = [name for name, spec in ENVS.items() if not spec.presets]  # MJX tasks take seconds to build
SETTINGS = settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def fake_run_seeds(config, env, seeds, hparams=None, progress=None, chunk=None, **kwargs):
    """What `runner.run_seeds` returns for a finished run, without building or compiling anything."""
    from ppo_jax.run.result import RunResult

    metrics = {"episode_return": np.zeros((len(seeds), 1), np.float32)}
    return RunResult(config, list(seeds), metrics, None, 0.0, 1.0, iterations_done=config.iterations)


@pytest.fixture
def no_training(monkeypatch):
    import ppo_jax.io.plotting
    import ppo_jax.run.runner

    monkeypatch.setattr(ppo_jax.run.runner, "run_seeds", fake_run_seeds)
    monkeypatch.setattr(ppo_jax.io.plotting, "plot_curves", lambda curves, path, *a, **k: path)


def assert_one_line_error(err: str) -> None:
    assert err.startswith("ppo-jax: error: ") and err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert "Traceback" not in err


def run_main(capsys, argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    if rc != 0:
        assert rc == 2, (argv, rc, err)
        assert_one_line_error(err)
    return rc, out, err


# ---- random command lines -----------------------------------------------------------------------

CONFIG_KEYS = [f.name for f in dataclasses.fields(PPOConfig)]
ENV_KEYS = sorted(
    {f"env.{f.name}" for spec in ENVS.values() if not spec.presets for f in dataclasses.fields(spec.env_class())}
)
JUNK_KEYS = ["", "env.", "env.bogus", "LR", "lr ", " lr", "iterations.x", "=", "env..noise", "__class__"]
VALUES = [
    "0",
    "1",
    "-1",
    "2",
    "3",
    "5",
    "7",
    "16",
    "31",
    "32",
    "64",
    "100",
    "512",
    "2147483648",
    "nan",
    "inf",
    "-inf",
    "1e400",
    "1e-300",
    "1e38",
    "true",
    "false",
    "none",
    "null",
    "",
    " ",
    "1,2",
    "64,64",
    "0,4",
    ",",
    "clip",
    "softmax",
    "beta",
    "tabular",
    "mlp",
    "batch-mean",
    "value",
    "return-std",
    "constant",
    "swish",
    "exp",
    "softplus",
    "1_0",
    " 8 ",
    "0x10",
    "1.5",
    "-0",
    "1\n2",
    "\x00",
    "é",
]

# Settings that are valid for some or all of the bandits, so that many examples reach a run.
VALID_SETS = [
    "lr=0.01",
    "epochs=2",
    "minibatches=2",
    "batch_size=64",
    "num_envs=16",
    "objective=kl-reverse",
    "entropy_coef=0.01",
    "gamma=0.9",
    "normalize_advantages=false",
    "anneal_lr=true",
    "max_grad_norm=0.5",
    "reward_scaling=constant",
    "env.noise=0.5",
    "env.num_actions=7",
    "hidden_sizes=8,8",
    "value_lr=none",
    "iterations=3",
    "clip_eps=0.1",
    "kl_beta=0",
    "tanh_squash=true",
    "gaussian_scale=softplus",
]

hostile_value = st.one_of(
    st.sampled_from(VALUES),
    st.integers(-(10**12), 10**12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6),
)
set_item = st.one_of(
    st.sampled_from(VALID_SETS),
    st.sampled_from(VALID_SETS),
    st.tuples(st.sampled_from(CONFIG_KEYS + ENV_KEYS + JUNK_KEYS), hostile_value).map(lambda kv: f"{kv[0]}={kv[1]}"),
    st.text(max_size=8),
)


def flag(name: str, valid: list[str], hostile: list[str]):
    """Mostly absent or valid, 1 time in 16 hostile: a run needs every one of the flags to be acceptable."""
    absent = st.just([])
    good = st.sampled_from(valid).map(lambda v: [name, v]) if valid else absent
    bad = st.sampled_from(hostile).map(lambda v: [name, v])
    return st.integers(0, 15).flatmap(lambda k: absent if k < 10 else good if k < 15 else bad)


@st.composite
def train_argv(draw):
    argv = ["train"]
    if draw(st.integers(0, 9)):
        argv.append(draw(st.sampled_from(BANDITS * 4 + ["no-such-env", "", "walker"])))
    options = [
        flag("--objective", ["clip", "kl-reverse", "all", "clip,kl-forward"], ["", ",", "clip,clip", "bogus", "none"]),
        flag("--policy", ["softmax", "gaussian", "beta"], ["all", "", "softmax,beta", "laplace"]),
        flag("--seeds", ["1", "2", "3"], ["-1", "0", str(MAX_SEEDS + 1), "99999999999", "x", "1.5"]),
        flag("--seed0", ["0", "5", str(2**32 - 4)], ["-1", str(2**32), "x"]),
        flag("--iterations", ["1", "3", "7"], ["0", "-5", "2147483648", "1000000000000", "x"]),
        flag("--total-steps", ["100", "1000"], ["1", "31", "1000000000000000", "-3"]),
        flag("--checkpoint-every", ["1", "2", "3"], ["0", "1000", "-1", "x"]),
        flag("--keep-checkpoints", ["1", "5"], ["0", "-2"]),
        flag("--preset", [], ["paper", "brax", "x"]),
    ]
    for option in options:
        argv += draw(option)
    for item in draw(st.lists(set_item, max_size=2)):
        argv += ["--set", item]
    if draw(st.integers(0, 9)) == 0:
        argv.append(draw(st.sampled_from(["--bogus", "-", "--", "extra", "--resume", "--set"])))
    return argv


@SETTINGS
@given(argv=train_argv())
def test_any_command_line_is_a_clean_error_or_a_run(argv, no_training, tmp_path, capsys):
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / "run"
    rc, stdout, err = run_main(capsys, argv + ["--out", out, "--no-progress"])
    event(f"exit {rc}")  # pytest --hypothesis-show-statistics: observed ~12% of the examples run
    if rc == 0:
        assert err == ""
        summaries = [
            json.loads(p.read_text()) for p in [out / "summary.json", *out.glob("*/summary.json")] if p.exists()
        ]
        assert summaries and all(s["completed"] is True for s in summaries)
        configs = [json.loads(p.read_text()) for p in [out / "config.json", *out.glob("*/config.json")] if p.exists()]
        assert configs and all(c["version"] == CONFIG_VERSION for c in configs)
    else:
        assert stdout == ""


# ---- --resume of things that are not resumable runs ---------------------------------------------


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A resumable run folder as `ppo-jax train` leaves it when stopped after iteration 2: config.json
    and one complete checkpoint (of a stand-in state: nothing here restores it)."""
    out = tmp_path_factory.mktemp("resumable") / "run"
    args = cli.build_parser().parse_args(
        ["train", "discrete-bandit", "--seeds", "2", "--iterations", "4", "--checkpoint-every", "2", "--out", str(out)]
    )
    plan = train.plan_train(args)
    recorded = plan.run_config(plan.configs[0])
    write_config(out, recorded)
    ckpt.save(
        out / "checkpoints",
        {"w": np.zeros(3, np.float32)},
        {"episode_return": np.zeros((2, 2), np.float32)},
        iteration=2,
        chunk=1,
        run_config=recorded,
    )
    return out


def copy_of(run_folder: Path, root: Path) -> Path:
    target = Path(tempfile.mkdtemp(dir=root)) / "run"
    shutil.copytree(run_folder, target)
    return target


def test_the_stand_in_run_folder_is_resumable(run_folder):
    plan = train.plan_resume(cli.build_parser().parse_args(["train", "--resume", str(run_folder)]))
    assert plan.resume and plan.out == run_folder and plan.seeds == (0, 1) and plan.checkpoint_every == 2


def _corrupt_data_file(run: Path) -> None:
    folder = ckpt.complete_checkpoints(run / "checkpoints")[-1][1]
    victim = max(
        (p for p in folder.rglob("*") if p.is_file() and p.name != ckpt.MARKER), key=lambda p: p.stat().st_size
    )
    raw = bytearray(victim.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    victim.write_bytes(bytes(raw))


def _edit_config(run: Path, change) -> None:
    data = json.loads((run / "config.json").read_text())
    change(data)
    (run / "config.json").write_text(json.dumps(data))


def _marker(run: Path) -> Path:
    return ckpt.complete_checkpoints(run / "checkpoints")[-1][1] / ckpt.MARKER


REFUSALS = {
    "no such folder": (lambda run: shutil.rmtree(run), "no such folder"),
    "a file": (lambda run: (shutil.rmtree(run), run.write_text("x")), "not a run folder"),
    "an empty folder": (lambda run: (shutil.rmtree(run), run.mkdir()), "no config.json"),
    "a folder of runs": (
        lambda run: (
            shutil.copytree(run, run.parent / "tmp"),
            shutil.rmtree(run),
            run.mkdir(),
            (run.parent / "tmp").rename(run / "clip_softmax"),
        ),
        "holds several runs",
    ),
    "config.json not JSON": (lambda run: (run / "config.json").write_text("{not json"), "unreadable"),
    "config.json not UTF-8": (lambda run: (run / "config.json").write_bytes(b"\xff\xfe\x00"), "unreadable"),
    "config version 999": (lambda run: _edit_config(run, lambda d: d.update(version=999)), "version 999"),
    "config without version (an older ppo-jax)": (
        lambda run: _edit_config(run, lambda d: d.pop("version")),
        "version None",
    ),
    "config with an unknown key": (
        lambda run: _edit_config(run, lambda d: d["ppo"].update(learning_rate=1)),
        "learning_rate",
    ),
    "config with a bad env param": (
        lambda run: _edit_config(run, lambda d: d["env_params"].update(num_actions="x")),
        "config.json",
    ),
    "config with bad seeds": (lambda run: _edit_config(run, lambda d: d.update(seeds=[0.5])), "seeds"),
    "config of another run": (lambda run: _edit_config(run, lambda d: d["ppo"].update(lr=0.5)), "another run"),
    "no checkpoints": (lambda run: shutil.rmtree(run / "checkpoints"), "no complete checkpoint"),
    "checkpoint never completed": (lambda run: _marker(run).unlink(), "no complete checkpoint"),
    "checkpoint data corrupted": (_corrupt_data_file, "corrupted"),
    "checkpoint marker corrupted": (lambda run: _marker(run).write_text('{"format": "ppo-jax-che'), "corrupted"),
    "checkpoint of another format version": (
        lambda run: _marker(run).write_text(json.dumps(dict(json.loads(_marker(run).read_text()), format_version=0))),
        "format version 0",
    ),
    "run already complete": (lambda run: (run / "summary.json").write_text('{"completed": true}'), "already complete"),
}


@pytest.mark.parametrize("damage,expected", list(REFUSALS.values()), ids=list(REFUSALS))
def test_resume_refuses_in_one_line(run_folder, tmp_path, capsys, no_training, damage, expected):
    run = copy_of(run_folder, tmp_path)
    damage(run)
    rc, stdout, err = run_main(capsys, ["train", "--resume", run])
    assert rc == 2 and expected in err, err


@pytest.mark.parametrize(
    "extra",
    [
        ["discrete-bandit"],
        ["--seeds", "3"],
        ["--set", "lr=1"],
        ["--out", "x"],
        ["--iterations", "9"],
        ["--checkpoint-every", "1"],
    ],
)
def test_resume_takes_no_other_run_settings(run_folder, capsys, no_training, extra):
    rc, _, err = run_main(capsys, ["train", "--resume", run_folder, *extra])
    assert rc == 2 and "--resume" in err


json_value = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**6), 10**20) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=6,
)


@settings(SETTINGS, max_examples=60)
@given(
    where=st.sampled_from(["top", "ppo", "env_params"]),
    key=st.sampled_from(
        [
            "version",
            "env",
            "env_params",
            "seeds",
            "ppo",
            "checkpoint_every",
            "keep_checkpoints",
            "lr",
            "iterations",
            "hidden_sizes",
            "policy",
            "num_actions",
            "noise",
            "batch_size",
            "bogus",
        ]
    ),
    value=json_value,
)
def test_resume_of_a_mangled_config_is_a_clean_error_or_a_run(
    run_folder, tmp_path, capsys, no_training, where, key, value
):
    run = copy_of(run_folder, tmp_path)

    def change(data):
        target = data if where == "top" else data[where]
        target[key] = value

    _edit_config(run, change)
    run_main(capsys, ["train", "--resume", run, "--no-progress"])  # exit 0 only if nothing changed


# ---- a real run whose rewards overflow float32 --------------------------------------------------


def test_a_nan_run_is_not_presented_as_success(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(
        [
            "train",
            "discrete-bandit",
            "--seeds",
            "2",
            "--iterations",
            "2",
            "--set",
            "env.num_actions=3",
            "--set",
            "env.noise=3e38",
            "--set",
            "epochs=1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == common.EXIT_DIVERGED, err
    assert err.count("\n") == 1 and "diverged" in err and "seed(s) 0 (iteration 1), 1 (iteration 1)" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and summary["diverged_seeds"] == [0, 1]

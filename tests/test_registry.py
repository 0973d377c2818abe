"""Environments of one's own (envs.registry): `register` and what it checks, the `ppo_jax.envs`
entry-point group of a package's metadata, the entry point a run folder records, and, end to end, a
plain dataclass environment (no ppo_jax.core.environment.Env) trained, saved with `ppo_jax.save_run`, and served by
`ppo-jax eval` in another process that never registered it, `ppo-jax render` and `load_policies`.

The environments live in a module written to a temporary folder on sys.path, as a user's would."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import envs
import ppo_jax
from envs import registry
from ppo_jax.cli import main as cli
from ppo_jax.core.config import ConfigError
from ppo_jax.io import run_folder

ROOT = Path(__file__).resolve().parents[1]

# A plain frozen dataclass, not an ppo_jax.core.environment.Env: no name, sample_task, policy_metrics or episode limit.
ARMS = """
import dataclasses

import jax
import jax.numpy as jnp

from ppo_jax.core.environment import initial_state
from envs.registry import EnvSpec
from ppo_jax.core.spaces import Box, Discrete


@dataclasses.dataclass(frozen=True)
class Arms:
    n: int = 5
    best: int = 3
    noise: float = 0.1
    observation_size = 1

    @property
    def action_space(self):
        return Discrete(self.n)

    def reset(self, key, task=None):
        return initial_state(jnp.zeros((1,), jnp.float32), key, ())

    def step(self, state, action):
        key, noise_key = jax.random.split(state.key)
        reward = (action == self.best).astype(jnp.float32) + self.noise * jax.random.normal(noise_key)
        return state.replace(
            reward=reward, terminated=jnp.ones((), bool), truncated=jnp.zeros((), bool), final_obs=state.obs, key=key
        )


@dataclasses.dataclass(frozen=True)
class Line:
    observation_size = 1
    action_space = Box((-1.0,), (1.0,))

    def reset(self, key, task=None):
        return initial_state(jnp.zeros((1,), jnp.float32), key, ())

    def step(self, state, action):
        return state


class NotADataclass:
    pass


BANDIT = dict(network="tabular", baseline="batch-mean", gamma=1.0, gae_lambda=1.0, lr=0.1, minibatches=1, epochs=4)
SPEC = EnvSpec("plugin-arms", "user_envs:Arms", "five arms, from a plugin", dict(BANDIT, iterations=5, batch_size=32))
"""


@pytest.fixture(scope="module")
def user_envs(tmp_path_factory):
    """The folder holding the module `user_envs` (on sys.path while this module's tests run)."""
    folder = tmp_path_factory.mktemp("user")
    (folder / "user_envs.py").write_text(textwrap.dedent(ARMS))
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop("user_envs", None)


@pytest.fixture(autouse=True)
def fresh_registry():
    """Each test's registrations are undone after it."""
    before = dict(registry.ENVS)
    yield
    registry.ENVS.clear()
    registry.ENVS.update(before)


def test_register_gives_a_name_with_defaults_from_the_action_space(user_envs):
    spec = envs.register("arms", "user_envs:Arms", kwargs={"n": 7})
    assert envs.get_spec("arms") is spec and spec.target == "user_envs:Arms"
    assert envs.make("arms").n == 7 and envs.make("arms", n=4, best=0).n == 4
    assert spec.default_config().policy == "softmax"  # Discrete: no policy given
    import user_envs

    line = envs.register("line", user_envs.Line)  # the class itself
    assert line.target == "user_envs:Line" and line.default_config().policy == "gaussian"
    again = envs.register("arms", "user_envs:Arms", ppo_defaults={"lr": 0.01})  # a re-run cell: replaced
    assert envs.get_spec("arms") is again and again.default_config().lr == 0.01


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        (("single-peak", "user_envs:Arms"), {}, "environment name 'single-peak' is built in; allowed: another name"),
        (("my arms", "user_envs:Arms"), {}, "environment name 'my arms' is invalid"),
        (("x", "user_envs.Arms"), {}, "entry_point='user_envs.Arms' of 'x' is invalid; allowed: 'module:Class'"),
        (("x", "no_such_module:Arms"), {}, "its entry point 'no_such_module:Arms' cannot be imported (Module"),
        (("x", "user_envs:Nope"), {}, "its entry point 'user_envs:Nope' cannot be imported (AttributeError"),
        (("x", "user_envs:NotADataclass"), {}, "user_envs:NotADataclass is not a dataclass"),
        (("x", "user_envs:Arms"), dict(kwargs={"nn": 3}), "unknown parameter 'nn' of x (did you mean 'n'?)"),
        (("x", "user_envs:Arms"), dict(ppo_defaults={"clipeps": 1}), "'clipeps' of x (did you mean 'clip_eps'?)"),
        (("x", "user_envs:Arms"), dict(ppo_defaults={"policy": "beta"}), "policy='beta' cannot serve a discrete"),
    ],
)
def test_register_checks_everything_at_once_in_one_line(user_envs, args, kwargs, message):
    with pytest.raises(ConfigError) as info:
        envs.register(*args, **kwargs)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert args[0] not in registry.ENVS or args[0] == "single-peak"


def test_an_unknown_name_is_one_line_naming_the_close_one():
    with pytest.raises(ConfigError, match=r"^unknown environment 'single-peek' \(did you mean 'single-peak'\?\)"):
        envs.get_spec("single-peek")


def _install_plugin(folder: Path, entry_points: str) -> None:
    """A package's metadata (a dist-info folder) declaring `entry_points`, as pip installs it."""
    info = folder / "user_envs_plugin-1.0.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: user-envs-plugin\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[{registry.ENTRY_POINT_GROUP}]\n{entry_points}\n")


def test_an_entry_point_of_a_package_is_found_lazily_and_listed(user_envs, tmp_path, monkeypatch, capsys):
    _install_plugin(
        tmp_path, "plugin-arms = user_envs:SPEC\nplugin-line = user_envs:Line\nplugin-broken = user_envs:Missing"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "plugin-arms" not in registry.ENVS
    spec = envs.get_spec("plugin-arms")  # loaded now, on first use
    assert spec.description == "five arms, from a plugin" and spec.default_config().iterations == 5
    assert envs.get_spec("plugin-line").target == "user_envs:Line"
    with pytest.raises(ConfigError, match=r"^environment 'plugin-broken': the entry point 'user_envs:Missing'"):
        envs.get_spec("plugin-broken")
    assert cli.main(["envs"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.strip()}
    assert "Discrete(5)" in rows["plugin-arms"] and "five arms, from a plugin" in rows["plugin-arms"]
    assert "not listed (ppo_jax.envs entry point): environment 'plugin-broken'" in out


def test_envs_lists_the_default_policy_of_an_env_registered_without_one(user_envs, tmp_path, monkeypatch, capsys):
    """`ppo-jax envs`' default-policy column is the policy `ppo-jax train NAME` starts from, for an
    entry point's environment (and a registered one) whose PPO defaults name none: the action
    space's, softmax for Discrete, gaussian for a Box."""
    _install_plugin(tmp_path, "plugin-arms = user_envs:SPEC\nplugin-line = user_envs:Line")
    monkeypatch.syspath_prepend(str(tmp_path))
    envs.register("arms", "user_envs:Arms")
    assert cli.main(["envs"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = next(line for line in lines if line.startswith("env "))
    start = header.index("default policy")
    end = header.index("parameters")
    column = {line.split()[0]: line[start:end].strip() for line in lines[2:] if line.strip() and line[0] != " "}
    assert column["plugin-arms"] == "softmax" and column["arms"] == "softmax"
    assert column["plugin-line"] == "gaussian"
    assert column["single-peak"] == "gaussian" and column["discrete-bandit"] == "softmax"
    assert all(column[name] == envs.get_spec(name).default_config().policy for name in ("plugin-arms", "plugin-line"))


def test_a_run_records_its_class_and_a_process_that_never_registered_it_rebuilds_it(user_envs):
    envs.register("arms", "user_envs:Arms")
    config = envs.get_spec("arms").default_config()
    recorded = run_folder.make_config("arms", envs.make("arms", n=6), config, [0, 1], None, 3)
    assert recorded["env"] == "arms" and recorded["env_entry_point"] == "user_envs:Arms"
    del registry.ENVS["arms"]  # as in another process
    run = run_folder.parse_config(recorded, "here")
    assert run.env.n == 6 and envs.get_spec("arms").target == "user_envs:Arms"
    # The name taken by another class here: refused rather than rebuilt on the wrong one.
    envs.register("arms", "user_envs:Line")
    with pytest.raises(run_folder.RunFolderError, match="'arms' was recorded as user_envs:Arms, but user_envs:Line"):
        run_folder.parse_config(recorded, "here")


# ---- end to end: a plain dataclass env trained, saved and served -----------------------------------------


@pytest.fixture(scope="module")
def saved(user_envs, tmp_path_factory):
    """Arms trained with run_seeds (4 seeds, 5 iterations) and saved with save_run."""
    spec = envs.register("arms", "user_envs:Arms", ppo_defaults=registry_bandit(iterations=5, batch_size=32))
    env = envs.make("arms")
    result = ppo_jax.run_seeds(spec.default_config(), env, seeds=range(4))
    out = tmp_path_factory.mktemp("saved") / "arms"
    assert ppo_jax.save_run(result, env, out) == out
    yield out, env, result
    registry.ENVS.pop("arms", None)


def registry_bandit(**changes):
    import user_envs

    return dict(user_envs.BANDIT, **changes)


@pytest.mark.slow
def test_a_plain_dataclass_env_trains_and_save_run_writes_the_run_folder_of_train(saved):
    out, env, result = saved
    assert np.all(np.isfinite(result.metrics["episode_return"])) and "p_optimal" not in result.metrics
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "curves.png",
        "curves.svg",
        "metrics.csv",
        "metrics.npz",
        "policies",
        "summary.json",
    ]
    run = ppo_jax.load_run(out)
    assert run["config"]["env_entry_point"] == "user_envs:Arms" and run["summary"]["completed"] is True
    np.testing.assert_array_equal(run["metrics"]["episode_return"], result.metrics["episode_return"])
    # Every seed's saved policy takes the arm its trained table ranks first.
    batch = ppo_jax.load_policies(out)
    logits = np.asarray(result.metrics["policy/logits"])[:, -1]
    actions = [int(batch.seed(s)(np.zeros(1, np.float32))) for s in range(4)]
    assert actions == list(np.argmax(logits, axis=-1))
    with pytest.raises(ConfigError, match=r"^out='.*' already holds a run: .*; allowed: .* or overwrite=True"):
        ppo_jax.save_run(result, env, out)

    class Unregistered:
        pass

    with pytest.raises(ConfigError, match="^Unregistered is not a registered environment; allowed: .*envs.register"):
        ppo_jax.save_run(result, Unregistered(), out.parent / "other")
    assert not (out.parent / "other").exists()


@pytest.mark.slow
def test_save_run_with_overwrite_replaces_the_run_whole(saved, tmp_path):
    out, env, result = saved
    copy = tmp_path / "arms"
    ppo_jax.save_run(result, env, copy)
    (copy / "eval.json").write_text("{}")  # an evaluation of the policies about to be replaced
    ppo_jax.save_run(result, env, copy, overwrite=True)
    assert not (copy / "eval.json").exists() and (copy / "policies" / "policy.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arms"]


@pytest.mark.slow
def test_eval_in_a_process_that_never_registered_the_env_and_render(saved, user_envs, capsys):
    out, env, result = saved
    child_env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(user_envs)]))
    proc = subprocess.run(
        [sys.executable, "-m", "ppo_jax.cli.main", "eval", str(out), "--episodes", "20"],
        capture_output=True,
        text=True,
        env=child_env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "eval.json").read_text())
    assert report["env"] == "arms" and report["episodes"] == 20
    # Deterministic: each seed's arm every episode; arm 3 pays 1 + N(0, 0.01), the others N(0, 0.01).
    logits = np.asarray(result.metrics["policy/logits"])[:, -1]
    for seed, row in zip(report["per_seed"], logits):
        pays = 1.0 if np.argmax(row) == 3 else 0.0
        assert abs(seed["mean_return"] - pays) < 0.1, (seed, row)
    assert cli.main(["render", str(out), "--seed", "2", "--out", str(out.parent / "arms.png")]) == 0
    assert (out.parent / "arms.png").stat().st_size > 0

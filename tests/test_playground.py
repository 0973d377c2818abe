"""A MuJoCo Playground task trained on the CPU through `ppo-jax train`, then evaluated, rendered and
its saved policies checked against the trained parameters (from the run's checkpoint).

One tiny run (CartpoleBalance, the cheapest suite task: 2 seeds, 2 iterations, 4 envs, episodes cut
to 8 steps) serves every check, since each MJX program takes tens of seconds to compile on a CPU:
three programs in all (train, eval, render), about a minute and a half here.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import envs
import ppo_jax
from ppo_jax.run import checkpoint as ckpt
from ppo_jax.cli import main as cli
from ppo_jax.core import distributions as D
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.normalization import normalize_obs
from ppo_jax.io.tensorboard import read_scalars

TASK = "playground:CartpoleBalance"
STEPS = 8          # episode limit (env.episode_length) = steps per env per iteration
TRAIN = ["--seeds", "2", "--iterations", "2", "--set", "batch_size=32", "--set", "num_envs=4",
         "--set", "minibatches=2", "--set", "epochs=2", "--set", f"env.episode_length={STEPS}"]


def assert_one_line_error(rc, err, *names):
    assert rc == 2, err
    assert err.startswith("ppo-jax: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, (name, err)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    pytest.importorskip("mujoco_playground")
    out = tmp_path_factory.mktemp("playground") / "cartpole"
    rc = cli.main(["train", TASK, *TRAIN, "--checkpoint-every", "2", "--tensorboard", "--out", str(out),
                   "--no-progress"])
    assert rc == 0
    return out


def test_a_playground_task_trains_two_iterations_with_its_own_time_limit(run):
    summary = json.loads((run / "summary.json").read_text())
    assert summary["completed"] is True and summary["env"] == TASK and summary["iterations_done"] == 2
    with np.load(run / "metrics.npz") as data:
        metrics = {k: data[k] for k in data.files}
    for name in ("loss", "value_loss", "episode_return", "kl_old_new"):
        assert metrics[name].shape == (2, 2) and np.all(np.isfinite(metrics[name])), name
    # Every env reaches the 8-step limit once per iteration (truncated: cartpole balance rarely
    # terminates); the dense reward is in [0, 1] per step.
    assert np.all(metrics["episodes"] == 4)
    assert np.all((metrics["episode_return"] > 0) & (metrics["episode_return"] <= STEPS))
    assert np.max(np.abs(metrics["kl_old_new"])) > 0
    # TensorBoard: one run per seed with the metrics.
    scalars = read_scalars(run / "tensorboard" / "seed_1")
    assert np.array_equal(np.float32([v for _, v in scalars["value_loss"]]), metrics["value_loss"][1])


def test_saved_policies_act_bitwise_as_the_trained_parameters(run):
    recorded = json.loads((run / "config.json").read_text())
    env = envs.make(TASK, **recorded["env_params"])
    config = PPOConfig.from_dict(recorded["ppo"])
    trainer = ppo_jax.make_trainer(config, env)
    keys = ppo_jax.seed_keys(recorded["seeds"])
    template = jax.eval_shape(jax.vmap(trainer.init, in_axes=(0, None)), keys, None)
    folder, manifest = ckpt.latest(run / "checkpoints")
    state, _, iteration = ckpt.restore(folder, manifest, template)   # the trained state, as training left it
    assert iteration == 2
    batch = ppo_jax.load_policies(run)
    for i, seed in enumerate(recorded["seeds"]):
        obs = state.env_state.obs[i]                                   # real observations of that seed
        stats = jax.tree_util.tree_map(lambda x: x[i], state.obs_stats)
        params = jax.tree_util.tree_map(lambda x: x[i], state.params["policy"])
        dist = trainer.networks.policy.apply(params, normalize_obs(stats, obs, config.obs_clip))
        expected = trainer.family.env_action(trainer.family.deterministic(dist))
        act = ppo_jax.load_policy(run, seed=seed)
        assert np.array_equal(np.asarray(act(obs)), np.asarray(expected))
        key = jax.random.key(3)
        sampled = trainer.family.env_action(D.sample(trainer.family, dist, key))
        assert np.array_equal(np.asarray(act(obs, key, deterministic=False)), np.asarray(sampled))
        assert np.array_equal(np.asarray(batch.seed(seed).obs_stats.mean), np.asarray(stats.mean))


def test_eval_runs_whole_episodes_of_every_seed(run, capsys):
    assert cli.main(["eval", str(run), "--episodes", "3"]) == 0
    out = capsys.readouterr().out
    report = json.loads((run / "eval.json").read_text())
    assert report["env"] == TASK and report["seeds"] == [0, 1] and report["deterministic"] is True
    for r in report["per_seed"]:
        assert r["lengths"] == [STEPS] * 3                        # one whole episode each, to the limit
        assert all(0 < x <= STEPS for x in r["returns"])
        assert r["ci95"][0] <= r["mean_return"] <= r["ci95"][1]
    assert "all 2" in out


def test_render_writes_a_video_with_one_frame_per_step_plus_the_first(run, capsys):
    from ppo_jax.io.render import count_frames

    video = run / "rollout.mp4"
    assert cli.main(["render", str(run), "--seed", "1", "--out", str(video)]) == 0
    out = capsys.readouterr().out
    assert video.stat().st_size > 1000
    assert count_frames(video) == STEPS + 1
    info = json.loads((run / "rollout.mp4.json").read_text())
    assert info["frames"] == STEPS + 1 and info["steps"] == STEPS and info["seed"] == 1
    assert 0 < info["return"] <= STEPS and f"return {info['return']:.3f}" in out
    rc = cli.main(["render", str(run), "--out", str(run / "x.png")])
    assert_one_line_error(rc, capsys.readouterr().err, "x.png'", ".mp4")


def test_gif_frames_are_written_one_for_one(tmp_path):
    from ppo_jax.io.render import caption, count_frames, write_video

    frames = [caption(np.full((48, 64, 3), 40 * t, np.uint8), f"step {t}") for t in range(5)]
    write_video(tmp_path / "a.gif", frames, fps=100.0)
    assert count_frames(tmp_path / "a.gif") == 5


def test_a_missing_extra_or_an_unknown_task_is_one_line_and_exit_2(capsys, monkeypatch):
    from envs import playground

    rc = cli.main(["train", "playground:CartpoleBalanse"])
    assert_one_line_error(rc, capsys.readouterr().err, "'CartpoleBalanse'", "playground:CartpoleBalance")
    monkeypatch.setattr(playground, "installed", lambda: False)
    rc = cli.main(["train", TASK])
    assert_one_line_error(rc, capsys.readouterr().err, "pip install 'ppo-jax[playground]'")

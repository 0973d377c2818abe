"""A MuJoCo Playground task trained on the CPU through `ppo-jax train`, then evaluated, rendered and
its saved policies checked against the trained parameters (from the run's checkpoint).

One tiny run (CartpoleBalance, the cheapest suite task: 2 seeds, 2 iterations, 4 envs, episodes cut
to 8 steps) serves every check, since each MJX program takes tens of seconds to compile on a CPU:
three programs in all (train, eval, render; the render tests share theirs through the compilation cache).

Rendering: the whole pipeline runs everywhere with a stand-in for the OpenGL drawing; the video drawn
by MuJoCo's own renderer where an offscreen OpenGL loads (skipped, saying why, where none does); and
`ppo-jax render` with every offscreen OpenGL made unloadable ends in one line naming the fix.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import envs
import ppo_jax
from ppo_jax.cli import main as cli
from ppo_jax.core import distributions as D
from ppo_jax.core.config import PPOConfig
from ppo_jax.core.normalization import normalize_obs
from ppo_jax.io.tensorboard import read_scalars
from ppo_jax.run import checkpoint as ckpt

# Compiles whole training or MJX programs, or runs CLI subprocesses end to end.
pytestmark = pytest.mark.slow

TASK = "playground:CartpoleBalance"
STEPS = 8  # episode limit (env.episode_length) = steps per env per iteration
TRAIN = [
    "--seeds",
    "2",
    "--iterations",
    "2",
    "--set",
    "batch_size=32",
    "--set",
    "num_envs=4",
    "--set",
    "minibatches=2",
    "--set",
    "epochs=2",
    "--set",
    f"env.episode_length={STEPS}",
    "--set",
    "reset_mode=first",  # no MJX reset inside the training step, which then compiles ~15 s faster here
]


def assert_one_line_error(rc, err, *names):
    assert rc == 2, err
    assert err.startswith("ppo-jax: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, (name, err)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    pytest.importorskip("mujoco_playground")
    out = tmp_path_factory.mktemp("playground") / "cartpole"
    rc = cli.main(
        ["train", TASK, *TRAIN, "--checkpoint-every", "2", "--tensorboard", "--out", str(out), "--no-progress"]
    )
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
    state, _, iteration = ckpt.restore(folder, manifest, template)  # the trained state, as training left it
    assert iteration == 2
    batch = ppo_jax.load_policies(run)
    for i, seed in enumerate(recorded["seeds"]):
        obs = state.env_state.obs[i]  # real observations of that seed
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
        assert r["lengths"] == [STEPS] * 3  # one whole episode each, to the limit
        assert all(0 < x <= STEPS for x in r["returns"])
        assert r["ci95"][0] <= r["mean_return"] <= r["ci95"][1]
    assert "all 2" in out


def test_render_pipeline_writes_one_captioned_frame_per_step_plus_the_first_and_the_json(run):
    """Everything but the OpenGL drawing, on every machine: the rollout compiled and run, its trace handed to
    a stand-in drawer whose frame t is grey level 20 t, the GIF and FILE.json written."""
    from PIL import Image

    from ppo_jax.io import render

    seen = {}

    def stand_in(mj_model, trace, count, width, height, camera, captions):
        seen.update(
            nq=mj_model.nq, qpos=np.asarray(trace["qpos"]), count=count, size=(width, height), captions=list(captions)
        )
        return [render.caption(np.full((height, width, 3), 20 * t, np.uint8), captions[t]) for t in range(count)]

    video = run / "stand-in.gif"
    info = render.render_rollout(run, 1, video, render.Video(width=64, height=48), draw=stand_in)
    assert seen["count"] == STEPS + 1 and seen["size"] == (64, 48)
    assert seen["qpos"].shape == (STEPS + 1, seen["nq"]) and not np.array_equal(seen["qpos"][0], seen["qpos"][-1])
    assert seen["captions"][0] == f"seed 1  step 0/{STEPS}  return 0.00"
    assert seen["captions"][-1] == f"seed 1  step {STEPS}/{STEPS}  return {info['return']:.2f}"
    assert info["frames"] == STEPS + 1 and info["steps"] == STEPS and info["seed"] == 1
    assert 0 < info["return"] <= STEPS and info["fps"] == min(1 / info["seconds_per_step"], render.GIF_MAX_FPS)
    assert json.loads(Path(f"{video}.json").read_text()) == json.loads(json.dumps(info))
    assert render.count_frames(video) == STEPS + 1
    with Image.open(video) as image:  # the frames in order, each as drawn (a corner below the caption)
        levels = []
        for t in range(STEPS + 1):
            image.seek(t)
            levels.append(int(np.asarray(image.convert("RGB"))[-1, -1, 0]))
    assert np.allclose(levels, 20 * np.arange(STEPS + 1), atol=4), levels


def test_render_writes_a_video_with_one_frame_per_step_plus_the_first(run, capsys):
    from ppo_jax.io.render import NoOffscreenGL, choose_gl, count_frames

    try:
        choose_gl()
    except NoOffscreenGL as err:
        pytest.skip(f"MuJoCo's renderer needs an offscreen OpenGL: {err}")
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


def test_render_without_an_offscreen_opengl_is_one_line_naming_the_fix_and_exit_2(run, tmp_path):
    """OSMesa and EGL made unloadable in a child: an empty file of each name PyOpenGL asks the loader for, on
    LD_LIBRARY_PATH, which the loader searches first. The line must come before the rollout is compiled:
    nothing lands in the child's empty compilation cache (the rollout takes seconds to compile)."""
    blocked = tmp_path / "no-gl"
    blocked.mkdir()
    for stem in ("libOSMesa.so", "libEGL.so"):
        for name in (stem, *(f"{stem}.{i}" for i in range(10))):
            (blocked / name).write_bytes(b"")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, [str(blocked), env.get("LD_LIBRARY_PATH")]))
    env["PPO_JAX_CACHE"] = str(tmp_path / "xla")
    video = tmp_path / "x.gif"
    done = subprocess.run(
        [sys.executable, "-m", "ppo_jax.cli.main", "render", str(run), "--seed", "0", "--out", str(video)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    assert_one_line_error(
        done.returncode,
        done.stderr,
        "rendering needs an offscreen OpenGL",
        "MUJOCO_GL=osmesa: libOSMesa not found",
        "MUJOCO_GL=egl: libEGL not found",
        "apt-get install libosmesa6",
        "MUJOCO_GL=egl beside a GPU",
    )
    assert not video.exists() and not list((tmp_path / "xla").glob("*-cache"))


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_video_frames_are_written_one_for_one(tmp_path, suffix):
    from ppo_jax.io.render import caption, count_frames, write_video

    frames = [caption(np.full((48, 64, 3), 40 * t, np.uint8), f"step {t}") for t in range(5)]
    write_video(tmp_path / f"a{suffix}", frames, fps=100.0)
    assert count_frames(tmp_path / f"a{suffix}") == 5


def test_a_missing_extra_or_an_unknown_task_is_one_line_and_exit_2(capsys, monkeypatch):
    from envs import playground

    rc = cli.main(["train", "playground:CartpoleBalanse"])
    assert_one_line_error(rc, capsys.readouterr().err, "'CartpoleBalanse'", "playground:CartpoleBalance")
    monkeypatch.setattr(playground, "installed", lambda: False)
    rc = cli.main(["train", TASK])
    assert_one_line_error(rc, capsys.readouterr().err, "pip install 'ppo-jax[playground]'")

"""Pictures of a trained policy: an MJX rollout as a video (MuJoCo's renderer), a bandit policy's density over time.

MJX (brax and Playground) tasks: the saved policy of one seed runs one episode with MJX under
`jax.jit` (one compiled program); the joint positions of every step come back to the host, are
set on a `mujoco.MjData` of the task's own MjModel, and `mujoco.Renderer` draws them offscreen
(`MUJOCO_GL`, chosen here unless set: OSMesa or Mesa's EGL on a CPU, EGL on a GPU, whichever
draws; with none, one line saying how to get one, before anything is compiled). Frame 0 is the reset
state, frame t the state after step t, up to the step that ended the episode (terminated, or the
episode limit) or `steps`: so an episode of T steps gives T + 1 frames. Each frame shows the
seed, the step and the return so far; the whole return is also written beside the video
(FILE.json). mp4 through imageio-ffmpeg (its own ffmpeg binary), GIF through Pillow.

Bandits (tabular policies): the paper's heat map, the policy's density over the action space at
every iteration (from metrics.npz), beside the mean reward of each action; discrete arms are
sorted by their mean in the run's task (the saved one), so the optimal arm is at the top.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import re
import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ppo_jax.core.config import ConfigError
from ppo_jax.io.atomic import atomic_path, atomic_write, write_json
from ppo_jax.io.plotting import pyplot

# Deferred imports, each where it is used: mujoco, because MUJOCO_GL must be chosen before it loads a GL
# context; JAX and the saved policies (seconds to import), because the OpenGL probe's child process imports this
# module; imageio-ffmpeg (the render extra), scipy and matplotlib only for the file or figure asked for.

VIDEO_SUFFIXES = (".mp4", ".gif")
IMAGE_SUFFIXES = (".png", ".svg", ".pdf")
GIF_MAX_FPS = 50  # GIF counts in centiseconds and most viewers slow frames under 20 ms to 100 ms


# ---- offscreen OpenGL --------------------------------------------------------------------------

GL_CANDIDATES = {"cpu": ("osmesa", "egl"), "gpu": ("egl", "osmesa")}  # MUJOCO_GL values, tried in order
GL_FIXES = (
    "Debian/Ubuntu `apt-get install libosmesa6` (OSMesa) or `apt-get install libegl1 libegl-mesa0` "
    "(Mesa's EGL, on a CPU), or MUJOCO_GL=egl beside a GPU with its driver"
)
GL_PROBE_TIMEOUT_S = 120
PYOPENGL_PLATFORMS = ("osmesa", "egl")  # the MUJOCO_GL values whose PyOpenGL platform has the same name
# What a missing library looks like in MuJoCo's and PyOpenGL's messages, and the few words that say so.
_GL_REASONS = (("OSMesaCreateContextExt", "libOSMesa not found"), ("no EGL library", "libEGL not found"))
_gl_verified: str | None = None  # the MUJOCO_GL that drew a frame in this process


class NoOffscreenGL(ConfigError):
    """No offscreen OpenGL for MuJoCo's renderer: the message names what was tried and how to get one."""


def gl_failure() -> str | None:
    """None where MuJoCo's offscreen renderer draws a frame of a one-sphere model in this process, under
    the MUJOCO_GL it was imported with; else why not, in a few words."""
    try:
        import mujoco  # deferred: after MUJOCO_GL

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        with mujoco.Renderer(model, height=16, width=16) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception as err:  # noqa: BLE001 any failure to draw means this GL cannot be used
        return _short_reason(f"{err}" or type(err).__name__)
    return None


def _short_reason(message: str) -> str:
    for needle, reason in _GL_REASONS:
        if needle in message:
            return reason
    text = " ".join(message.split())  # less MuJoCo's wrapping of an import error, which names no library
    text = re.sub(
        r"^Failed to import OpenGL backend \(MUJOCO_GL='\w*'\): |\.? Ensure that 'glfw' and 'pyopengl' are "
        r"installed\.$",
        "",
        text,
    )
    return text if len(text) <= 200 else text[:197] + "..."


def _gl_failure_in_child(name: str) -> str | None:
    """`gl_failure()` in a fresh Python with MUJOCO_GL=name: MuJoCo and PyOpenGL fix their GL once per
    process, so a failed try here would keep this process from trying the next one (and a driver that
    crashes takes only the child down)."""
    env = {**os.environ, "MUJOCO_GL": name}
    if name in PYOPENGL_PLATFORMS:
        env.setdefault("PYOPENGL_PLATFORM", name)
    code = "from ppo_jax.io.render import gl_failure; print('\\n' + (gl_failure() or 'ok'))"
    try:
        done = subprocess.run(
            [sys.executable, "-c", code],
            env=env,
            capture_output=True,
            text=True,
            timeout=GL_PROBE_TIMEOUT_S,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired:
        return f"no frame within {GL_PROBE_TIMEOUT_S} s"
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        last = (done.stderr.strip().splitlines() or [""])[-1]
        return _short_reason(f"the probe process ended with code {done.returncode}: {last}")
    return None if lines[-1] == "ok" else lines[-1]


def choose_gl(backend: str | None = None) -> str:
    """The MUJOCO_GL that draws offscreen here, set in os.environ (with PYOPENGL_PLATFORM, unless the user
    set one); raises NoOffscreenGL where none does, before anything is compiled.

    The user's MUJOCO_GL is the only one tried; else OSMesa then EGL on a CPU (Mesa's EGL draws in
    software too), EGL then OSMesa beside a GPU, each in a fresh process. MuJoCo reads MUJOCO_GL when
    it is first imported; if it was imported already (by brax, or another test) with another one,
    its GL module is loaded again, and a frame drawn in this process confirms the choice."""
    global _gl_verified
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen and chosen == _gl_verified:
        return chosen
    if chosen:
        candidates: tuple[str, ...] = (chosen,)
    else:
        if backend is None:
            import jax  # deferred: not in the OpenGL probe

            backend = jax.default_backend()
        candidates = GL_CANDIDATES["gpu" if backend == "gpu" else "cpu"]
    failures = []
    for name in candidates:
        reason = _gl_failure_in_child(name)
        if reason is None:
            break
        failures.append(f"MUJOCO_GL={name}: {reason}")
    else:
        raise NoOffscreenGL(
            f"rendering needs an offscreen OpenGL, and none loaded ({'; '.join(failures)}); allowed: {GL_FIXES}"
        )
    os.environ["MUJOCO_GL"] = name
    if name in PYOPENGL_PLATFORMS:
        os.environ.setdefault("PYOPENGL_PLATFORM", name)
    module = sys.modules.get("mujoco.rendering.classic.gl_context")
    if module is not None and getattr(module, "_MUJOCO_GL", None) != name:
        importlib.reload(module)
    reason = gl_failure()
    if reason is not None:
        raise NoOffscreenGL(
            f"rendering needs an offscreen OpenGL: MUJOCO_GL={name} draws in a fresh process but "
            f"not in this one, which loaded another OpenGL first ({reason}); allowed: "
            f"MUJOCO_GL={name} set before the process starts"
        )
    _gl_verified = name
    return name


# ---- MJX rollouts --------------------------------------------------------------------------------


def mj_model_of(env: Any) -> Any:
    """The MuJoCo model an MJX task simulates: Playground's own, or that of brax's System."""
    if hasattr(env, "mj_model"):
        return env.mj_model
    if hasattr(env, "brax_env"):
        return env.brax_env.sys.mj_model
    raise TypeError(f"{type(env).__name__} is not an MJX task")


def seconds_per_step(env: Any) -> float:
    if hasattr(env, "dt"):
        return float(env.dt)
    return float(env.brax_env.dt)


def _physics(inner: Any) -> Any:
    """The mjx.Data inside an MJX task's inner state (Playground: .data; brax: .pipeline_state)."""
    return inner.data if hasattr(inner, "data") else inner.pipeline_state


def make_rollout(env: Any, steps: int, deterministic: bool = True):
    """`rollout(policy, key) -> dict` of one episode of `steps` steps (pure, jit-able): qpos [steps + 1, nq],
    mocap_pos/quat, reward [steps], done [steps] (the step ended the episode)."""
    import jax  # deferred: not in the OpenGL probe
    import jax.numpy as jnp

    def physics(state):
        data = _physics(state.inner)
        return {"qpos": data.qpos, "mocap_pos": data.mocap_pos, "mocap_quat": data.mocap_quat}

    def rollout(policy: Any, key: jax.Array) -> dict[str, jax.Array]:
        reset_key, act_key = jax.random.split(key)
        state = env.reset(reset_key, policy.task)

        def step(state, step_key):
            after = env.step(state, policy.act(state.obs, step_key, deterministic))
            return after, {**physics(after), "reward": after.reward, "done": after.terminated}

        _, trace = jax.lax.scan(step, state, jax.random.split(act_key, steps))
        first = physics(state)
        for name in first:
            trace[name] = jnp.concatenate([first[name][None], trace[name]])
        return trace

    return rollout


def episode_steps(done: np.ndarray) -> int:
    """Steps until (and including) the first that ended the episode; all of them if none did."""
    ended = np.flatnonzero(np.asarray(done))
    return int(ended[0]) + 1 if ended.size else int(np.shape(done)[0])


def draw_frames(
    mj_model: Any,
    trace: dict[str, np.ndarray],
    count: int,
    width: int,
    height: int,
    camera: str | int | None,
    captions: list[str],
) -> list[np.ndarray]:
    """`count` RGB frames [height, width, 3] of the trace, each with its caption."""
    import mujoco  # deferred: after MUJOCO_GL

    data = mujoco.MjData(mj_model)
    renderer = mujoco.Renderer(mj_model, height=height, width=width)
    try:
        cam = _camera(mj_model, data, camera)
        frames = []
        for t in range(count):
            data.qpos[:] = trace["qpos"][t]
            if mj_model.nmocap:
                data.mocap_pos[:] = trace["mocap_pos"][t]
                data.mocap_quat[:] = trace["mocap_quat"][t]
            mujoco.mj_forward(mj_model, data)
            if isinstance(cam, mujoco.MjvCamera):
                cam.lookat[:2] = data.subtree_com[min(1, mj_model.nbody - 1)][:2]  # follow the body
            renderer.update_scene(data, camera=cam)
            frames.append(caption(renderer.render(), captions[t]))
        return frames
    finally:
        renderer.close()


def _camera(mj_model: Any, data: Any, camera: str | int | None) -> Any:
    """The model's named/numbered camera; by default its first, else a free camera that follows it."""
    import mujoco  # deferred: after MUJOCO_GL

    if camera is not None:
        return camera
    if mj_model.ncam > 0:
        return 0
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(mj_model, cam)
    return cam


def caption(frame: np.ndarray, text: str) -> np.ndarray:
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    size = max(10, frame.shape[0] // 18)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one bitmap size
        font = ImageFont.load_default()
    box = draw.textbbox((4, 2), text, font=font)
    draw.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255), font=font)
    return np.asarray(image)


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """mp4 (H.264, imageio-ffmpeg) or GIF (Pillow), under a temporary name renamed into place."""
    with atomic_path(path) as tmp:
        if Path(path).suffix == ".gif":
            images = [Image.fromarray(f) for f in frames]
            images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                loop=0,
                duration=max(20, round(1000 / fps)),
                optimize=False,
                disposal=1,
            )
        else:
            try:
                import imageio_ffmpeg  # optional: the render extra
            except ImportError:
                raise ConfigError(
                    "writing mp4 needs imageio-ffmpeg; allowed: pip install 'ppo-jax[render]', or --out FILE.gif"
                ) from None
            height, width = frames[0].shape[:2]
            with warnings.catch_warnings():
                # ffmpeg is started with fork+exec: the child runs no JAX, so JAX's fork warning does not apply.
                warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
                writer = imageio_ffmpeg.write_frames(
                    str(tmp), (width, height), fps=fps, codec="libx264", macro_block_size=1, output_params=["-y"]
                )
                writer.send(None)
            for frame in frames:
                writer.send(np.ascontiguousarray(frame))
            writer.close()


def count_frames(path: Path) -> int:
    """Frames in a video written by `write_video` (decoded, not from the header)."""
    path = Path(path)
    if path.suffix == ".gif":
        with Image.open(path) as image:
            return int(image.n_frames)
    import imageio_ffmpeg  # optional: the render extra

    return int(imageio_ffmpeg.count_frames_and_secs(str(path))[0])


@dataclasses.dataclass(frozen=True)
class Video:
    """What `render_rollout` draws: `steps` (None: the episode limit), the frame size, the camera
    (a name or number; None: the model's first, else a free camera that follows it), the
    deterministic action or a sample, `fps` (None: real time, at most GIF_MAX_FPS for a GIF) and
    the key the rollout draws from (`key_seed`)."""

    steps: int | None = None
    width: int = 320
    height: int = 240
    camera: str | int | None = None
    deterministic: bool = True
    fps: float | None = None
    key_seed: int = 0


def render_rollout(
    run_dir: Path,
    seed: int,
    out: Path,
    video: Video = Video(),
    draw: Callable[..., list[np.ndarray]] | None = None,
    compile_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Renders one episode of seed `seed`'s saved policy to `out` (.mp4 or .gif), as `video` says;
    returns what FILE.json beside it holds (return, steps, frames, fps, ...).

    `draw` turns the trace into frames, with `draw_frames`'s arguments; by default `draw_frames`
    itself, whose offscreen OpenGL is chosen (and its absence reported) before anything is compiled.
    The tests pass a stand-in, so that the rest of the pipeline runs where no OpenGL exists.
    `compile_options` are XLA's options for the rollout's program (`ppo-jax render` passes
    ppo_jax.run.runtime.compiler_options(), as every computing command does)."""
    if draw is None:
        choose_gl()
        draw = draw_frames
    import jax  # deferred: not in the OpenGL probe

    from ppo_jax.core.evaluation import episode_limit
    from ppo_jax.io import policies

    policy = policies.load_policy(run_dir, seed=seed)
    env = policy.make_env()
    limit = episode_limit(policy.config, env)
    steps = limit if video.steps is None else min(video.steps, limit)
    rollout = make_rollout(env, steps, video.deterministic)
    key = jax.random.fold_in(jax.random.key(video.key_seed), seed)
    program = jax.jit(rollout).lower(policy, key).compile(compile_options)
    trace = jax.device_get(program(policy, key))
    taken = episode_steps(trace["done"])
    rewards = np.asarray(trace["reward"][:taken], np.float64)
    so_far = np.concatenate([[0.0], np.cumsum(rewards)])
    total = float(so_far[-1])
    dt = seconds_per_step(env)
    fps = video.fps or (min(1.0 / dt, GIF_MAX_FPS) if Path(out).suffix == ".gif" else 1.0 / dt)
    captions = [f"seed {seed}  step {t}/{taken}  return {so_far[t]:.2f}" for t in range(taken + 1)]
    frames = draw(mj_model_of(env), trace, taken + 1, video.width, video.height, video.camera, captions)
    write_video(out, frames, fps)
    info = {
        "env": policy.env_name,
        "seed": seed,
        "return": total,
        "steps": taken,
        "frames": len(frames),
        "terminated": bool(np.asarray(trace["done"][:taken]).any()),
        "episode_limit": limit,
        "deterministic": video.deterministic,
        "fps": fps,
        "seconds_per_step": dt,
        "width": video.width,
        "height": video.height,
        "video": str(out),
    }
    write_json(Path(f"{out}.json"), info)
    return info


# ---- bandit heat maps ----------------------------------------------------------------------------


def density_over_iterations(
    family: Any, tables: dict[str, np.ndarray], grid: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, str]:
    """(values [points], density [points, iterations], what) of a tabular policy's parameters per
    iteration (`tables[name]`: [iterations, ...], as in metrics.npz under policy/NAME)."""
    from scipy import stats as st  # deferred: only for a bandit's density

    from ppo_jax.core import distributions as D  # deferred: JAX, as above

    if isinstance(family, D.Softmax):
        probs = _softmax(tables["logits"])  # [I, n]
        return np.arange(probs.shape[1]), probs.T, "probability"
    if isinstance(family, D.Discretized):
        probs = _softmax(tables["logits"][:, 0, :])  # first action dimension: [I, bins]
        low, high = family.low[0], family.high[0]
        return np.linspace(low, high, family.bins), probs.T, "probability"
    low, high = family.low[0], family.high[0]
    grid = np.linspace(low, high, 301) if grid is None else grid
    if isinstance(family, D.Gaussian):
        loc = tables["loc"][:, 0]
        scale = np.asarray(family.stddev({family.scale_param: tables[family.scale_param][:, 0]}), np.float64)
        if family.tanh_squash:  # the density of a = f(u): that of u = f^-1(a) times |du/da|
            x = np.clip(2.0 * (grid - low) / (high - low) - 1.0, -1.0 + 1e-12, 1.0 - 1e-12)
            u, du_da = np.arctanh(x), 2.0 / ((high - low) * (1.0 - x**2))
            density = st.norm.pdf(u[:, None], loc[None, :], scale[None, :]) * du_da[:, None]
        else:
            density = st.norm.pdf(grid[:, None], loc[None, :], scale[None, :])
    else:
        softplus = lambda x: np.logaddexp(0.0, x)  # noqa: E731
        alpha, beta = softplus(tables["alpha_raw"][:, 0]) + 1.0, softplus(tables["beta_raw"][:, 0]) + 1.0
        x = np.clip((grid - low) / (high - low), 1e-6, 1 - 1e-6)
        density = st.beta.pdf(x[:, None], alpha[None, :], beta[None, :]) / (high - low)
    return grid, density, "density"


def _softmax(logits: np.ndarray) -> np.ndarray:
    z = np.asarray(logits, np.float64)
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


def render_bandit(run_dir: Path, seed: int, out: Path) -> dict[str, Any]:
    """The heat map of seed `seed`'s policy over iterations, beside the mean reward of each action."""
    import jax.numpy as jnp  # deferred: not in the OpenGL probe

    from ppo_jax.core import distributions as D
    from ppo_jax.io import policies

    plt = pyplot()
    from matplotlib.colors import PowerNorm  # deferred: only for a figure

    run_dir = Path(run_dir)
    policy = policies.load_policy(run_dir, seed=seed)
    env, family = policy.make_env(), policy.family
    with np.load(run_dir / "metrics.npz") as data:
        index = list(data["seed"]).index(seed)
        tables = {k.split("/", 1)[1]: np.asarray(data[k][index]) for k in data.files if k.startswith("policy/")}
    values, density, what = density_over_iterations(family, tables)
    iterations = density.shape[1]
    # The side panel of each action's mean reward needs the env to say it: a bandit's task
    # ("means" per arm) or its `mean_reward`; an environment of one's own may have neither.
    reward, ylabel = None, "action"
    if isinstance(family, D.Softmax):
        ylabel = "arm"
        if isinstance(policy.task, dict) and "means" in policy.task:
            means = np.asarray(policy.task["means"])
            order = np.argsort(means)  # the best arm on top
            density, reward = density[order], means[order]
            values = np.arange(len(order))
            ylabel = "arm, sorted by its mean reward"
    elif hasattr(env, "mean_reward"):
        reward = np.asarray(env.mean_reward(jnp.asarray(values)[:, None], policy.task))

    if reward is None:
        fig, ax = plt.subplots(figsize=(6.6, 3.8))
    else:
        fig, (ax, side) = plt.subplots(1, 2, figsize=(8.0, 3.8), sharey=True, gridspec_kw={"width_ratios": [4, 1]})
    half = (values[-1] - values[0]) / max(len(values) - 1, 1) / 2  # cells centred on their values
    extent = (0.5, iterations + 0.5, values[0] - half, values[-1] + half)
    image = ax.imshow(
        density,
        origin="lower",
        aspect="auto",
        extent=extent,
        cmap="magma",
        interpolation="nearest",
        norm=PowerNorm(0.5, vmin=0.0),
    )  # a square-root scale: wide and narrow densities both show
    ax.grid(False)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    fig.colorbar(image, ax=ax, label=f"policy {what}", pad=0.02)
    if reward is not None:
        side.plot(reward, values, color="tab:blue", lw=1.4)
        side.set_xlabel("mean reward")
    c = policy.config
    ax.set_title(f"{policy.env_name}: {c.objective} / {c.policy}, seed {seed}", fontsize=10)
    fig.tight_layout()
    fmt = Path(out).suffix.lstrip(".")
    atomic_write(Path(out), lambda f: fig.savefig(f, format=fmt), binary=True)
    plt.close(fig)
    final = density[:, -1]
    return {
        "env": policy.env_name,
        "seed": seed,
        "iterations": iterations,
        "image": str(out),
        "final_mode": float(values[int(np.argmax(final))]),
    }

"""`ppo-jax render DIR --seed K --out FILE`: a video of a seed's saved policy (MJX) or its density (bandits).

    ppo-jax render DIR --seed K --out FILE.mp4|FILE.gif [--steps T] [--width W] [--height H]
                   [--camera NAME|ID] [--stochastic] [--fps F]
    ppo-jax render DIR --seed K --out FILE.png|.svg|.pdf          (bandits: the paper's heat map)

MJX and Playground tasks: one episode (up to its limit, or T steps) drawn with MuJoCo's own
offscreen renderer (MUJOCO_GL, unless set the first that draws: OSMesa then EGL on a CPU, EGL
then OSMesa on a GPU; Debian's libosmesa6, or libegl1 with libegl-mesa0 or a GPU driver), the
seed, step and return so far on every frame, the return also in FILE.json beside the video.
With no offscreen OpenGL, one line says what is missing, exit 2, before anything is compiled.
Bandits with tabular policies: the policy's density at every iteration (ppo_jax.io.render).
Bad input ends in one line, exit 2, before anything is compiled.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ppo_jax.core.config import ConfigError
from ppo_jax.io import run_folder

MAX_SIDE = 4096


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render",
        help="a video of a saved policy (MJX tasks) or its density over iterations (bandits)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__,
    )
    p.add_argument("dir", help="a run folder written by ppo-jax train (holding policies/)")
    p.add_argument("--seed", type=int, help="which seed's policy (default: the run's first)")
    p.add_argument("--out", required=True, help="FILE.mp4 or FILE.gif (MJX tasks); FILE.png, .svg or .pdf (bandits)")
    p.add_argument("--steps", type=int, help="at most this many steps (default: the episode limit)")
    p.add_argument("--width", type=int, default=320, help="frame width in pixels (even; default 320)")
    p.add_argument("--height", type=int, default=240, help="frame height in pixels (even; default 240)")
    p.add_argument(
        "--camera",
        help="the model's camera, by name or number (default: its first, else a free camera that follows the body)",
    )
    p.add_argument("--stochastic", action="store_true", help="sample actions (default: deterministic)")
    p.add_argument("--fps", type=float, help="frames per second (default: real time; GIF at most 50)")
    p.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    from envs.registry import get_spec
    from ppo_jax.io import policies, render

    run_dir = Path(args.dir)
    manifest = policies.read_manifest(run_dir)
    seed = manifest["seeds"][0] if args.seed is None else args.seed
    policies.check_seed(manifest, seed, flag="--seed")
    env, config, _ = policies.rebuild(manifest)
    out = Path(args.out)
    suffix = out.suffix.lower()
    is_mjx = bool(get_spec(manifest["env"]).presets)
    if is_mjx:
        if suffix not in render.VIDEO_SUFFIXES:
            raise ConfigError(
                f"--out {str(out)!r}: an MJX task renders a video; allowed: a name ending in "
                + " or ".join(render.VIDEO_SUFFIXES)
            )
        for flag, value in (("--width", args.width), ("--height", args.height)):
            if not (16 <= value <= MAX_SIDE and value % 2 == 0):
                raise ConfigError(f"{flag} {value} is invalid; allowed: an even integer in [16, {MAX_SIDE}]")
        if args.steps is not None and args.steps < 1:
            raise ConfigError(f"--steps {args.steps} is invalid; allowed: an integer >= 1")
        if args.fps is not None and not 0 < args.fps <= 1000:
            raise ConfigError(f"--fps {args.fps} is invalid; allowed: a number in (0, 1000]")
        camera = args.camera
        model = render.mj_model_of(env)
        if camera is not None:
            camera = int(camera) if camera.lstrip("-").isdigit() else camera
            names = [model.camera(i).name for i in range(model.ncam)]
            if (isinstance(camera, int) and not 0 <= camera < model.ncam) or (
                isinstance(camera, str) and camera not in names
            ):
                allowed = (
                    ", ".join(f"{i} ({n})" if n else str(i) for i, n in enumerate(names))
                    or "none (the model has no camera)"
                )
                raise ConfigError(f"--camera {args.camera!r} is not a camera of {manifest['env']}; allowed: {allowed}")
        from ppo_jax.run.runtime import compiler_options, configure_runtime

        configure_runtime()
        info = render.render_rollout(
            run_dir,
            seed,
            out,
            render.Video(args.steps, args.width, args.height, camera, not args.stochastic, args.fps),
            compile_options=compiler_options(),
        )
        ended = "terminated" if info["terminated"] else "not terminated"
        print(
            f"{manifest['env']} seed {seed}: return {info['return']:.3f} over {info['steps']} steps "
            f"({ended}; limit {info['episode_limit']}); wrote {out} ({info['frames']} frames at "
            f"{info['fps']:g} fps) and {out}.json"
        )
        return 0
    if config.network != "tabular":
        raise ConfigError(
            f"{manifest['env']} was trained with network={config.network!r}, whose density depends "
            "on the observation; allowed: MJX/Playground tasks (a video) or bandits with tabular policies"
        )
    if suffix not in render.IMAGE_SUFFIXES:
        raise ConfigError(
            f"--out {str(out)!r}: a bandit renders its policy's density over iterations as an image; "
            "allowed: a name ending in " + ", ".join(render.IMAGE_SUFFIXES)
        )
    if not (run_dir / run_folder.METRICS_NPZ).is_file():
        raise run_folder.RunFolderError(f"{str(run_dir)!r} has no {run_folder.METRICS_NPZ}; {run_folder.ALLOWED}")
    info = render.render_bandit(run_dir, seed, out)
    print(f"{manifest['env']} seed {seed}: the policy over {info['iterations']} iterations; wrote {out}")
    return 0

"""reward-landscapes: one env step's reward against the action, on initial states of the MJX tasks (the paper's Fig. 4).

Set-up: for each task, `--seeds` initial states (state k is `env.reset(jax.random.key(k))`, the key
`ppo_jax.seed_keys` gives seed k) and the reward of one `env.step` (the trainer's own step:
`envs.mjx.MJXTask.step`, with its rescaling of Humanoid's and InvertedPendulum's actions) over a
grid of actions that spans SPAN = 1.5 half-widths of the action box on either side of its centre,
so that the bounds sit at two thirds of each axis:
- (a) per action dimension, the others at the box's centre (0 for every task);
- (b) a 2-D grid over the two dimensions whose slices in (a) span the widest reward range inside the
  bounds (the mean over the states of max - min), the others at the centre (tasks of one dimension
  have no 2-D grid).
The grid has GRID points per axis (61: 41 inside the bounds, 20 steps per half-width; `--quick` 13).
Every evaluation of a task is one compiled program (jit of vmap over states x a chunk of CHUNK
actions of reset-then-step), called chunk after chunk. Beyond the bounds the action reaches the
step as it is; the trainer's Gaussian clips its samples to the box first (`clip_actions`), a Beta
never leaves it, so training never steps there.

Statistics, per initial state, over the grid points inside the bounds, against R = the reward's range
(max - min) over all of them, slices and 2-D grid together:
- roughness: the largest |second difference| along any axis of a slice or of the 2-D grid, over R.
  A smooth landscape has about |f''| h^2 / R, which shrinks with the grid step h (a parabola whose
  range is R: 2 (h / half-width)^2, 0.005 here), while a jump J between neighbouring points gives
  about J / R whatever the grid. SMOOTH_MAX = 0.1: smooth unless some step of the grid jumps by
  about a tenth of the range.
- peaks: the strict local maxima of each slice and of the 2-D grid (bounds included; a plateau is
  one) whose prominence (how far one must descend from it to reach higher ground) exceeds
  PEAK_TOLERANCE = 1% of R, so that float32 rounding and MJX's capped solver iterations make no
  peaks. Single-peaked: at most one on every slice and on the 2-D grid.
- support: the share of the grid inside the bounds (the 2-D grid, else the slice) where the reward
  lies more than that tolerance above its minimum there: where there is a signal to follow.
A landscape whose range is below FLAT (1e-6 of its largest |reward|, float32 rounding) is flat:
roughness 0, one plateau, no support. The contrast row is the single-peak bandit
(envs.bandits.SinglePeak, its noise-free mean reward: 1 on (-1, -0.8), 0 elsewhere) on the same
grid over its bounds [-1.5, 1.5]: a jump of the whole range (roughness 1) and a plateau about 7%
of the box wide.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.bandit_plots import pyplot, save
from experiments.mjx_sweep import PAPER_TASKS, mjx_tasks
from ppo_jax.core.config import ConfigError
from ppo_jax.study.experiment import Options, configure, seeds_of
from ppo_jax.study.report import Claim
from ppo_jax.study.sweep import Configuration, Sweep, SweepResult

NAME = "reward-landscapes"
KIND = "mjx"
DESCRIPTION = (
    "Why failure mode 1 hides on MuJoCo: on initial states of the eight tasks, one step's reward over "
    "the action box (and 1.5x beyond it) is smooth and single-peaked inside the bounds, unlike the "
    "single-peak bandit's narrow plateau (one env step per action: minutes on a CPU)."
)
SPAN = 1.5  # half-widths of the action box either side of its centre
GRID = 61  # points per axis: 41 inside the bounds
QUICK_GRID = 13  # 9 inside the bounds
QUICK_TASK = "reacher"  # two action dims (both grids), an action-dependent reward, a small scene to compile on a CPU
CHUNK = 512  # actions per call of a task's program (x the states): bounds the vmapped MJX data in memory
STATES, QUICK_STATES = 5, 2
SMOOTH_MAX = 0.1
PEAK_TOLERANCE = 0.01
FLAT = 1e-6
CONTRAST = "single-peak"


# ---- the set-up ---------------------------------------------------------------------------------


def plan(options: Options) -> Sweep:
    for key in options.config_sets:
        raise ConfigError(
            f"--set {key}=... does not apply to {NAME}, which steps the env once and trains nothing; "
            "allowed: env.* keys (e.g. --set env.ls_iterations=8)"
        )
    tasks = options.tasks or ((QUICK_TASK,) if options.quick else PAPER_TASKS)
    allowed = mjx_tasks()
    for task in tasks:
        if task not in allowed:
            raise ConfigError(f"--tasks {task!r} is not an MJX task; allowed: {', '.join(allowed)}")
    states = seeds_of(options, default=STATES, quick=QUICK_STATES)
    grid = QUICK_GRID if options.quick else GRID
    configurations = []
    for task in tasks:
        config, env_params = configure(task, options, (), {}, preset="paper")
        configurations.append(Configuration(task, {"task": task, "grid": grid}, task, env_params, config, states))
    # The bandit is evaluated on the full grid even with --quick: 13 points miss its 0.2-wide peak.
    config, env_params = configure(CONTRAST, Options(), (), {})
    configurations.append(Configuration(CONTRAST, {"task": CONTRAST, "grid": GRID}, CONTRAST, env_params, config, (0,)))
    return Sweep(NAME, tuple(configurations))


def offsets(grid: int) -> np.ndarray:
    """The grid along one axis, in half-widths of the box from its centre: -SPAN .. SPAN."""
    return np.linspace(-SPAN, SPAN, grid, dtype=np.float32)


def inside(offset: np.ndarray) -> np.ndarray:
    """Which grid points lie within the bounds (the float32 grid puts the bounds within 1e-6 of +-1)."""
    return np.abs(offset) <= 1.0 + 1e-6


def box(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """(centre, half-width) of the env's action box, per dimension."""
    low, high = (np.asarray(x, np.float32) for x in (env.action_space.low, env.action_space.high))
    return (low + high) / 2, (high - low) / 2


def slice_actions(centre: np.ndarray, half: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """[d, G, d]: along dimension i (the first axis), the others at the centre."""
    d = len(centre)
    actions = np.tile(centre, (d, len(offset), 1))
    for i in range(d):
        actions[i, :, i] = centre[i] + offset * half[i]
    return actions


def grid_actions(centre: np.ndarray, half: np.ndarray, offset: np.ndarray, dims: tuple[int, int]) -> np.ndarray:
    """[G, G, d]: dimension dims[0] along the first axis, dims[1] along the second, the others at the centre."""
    i, j = dims
    actions = np.tile(centre, (len(offset), len(offset), 1))
    actions[:, :, i] = centre[i] + offset[:, None] * half[i]
    actions[:, :, j] = centre[j] + offset[None, :] * half[j]
    return actions


def rank_dimensions(reward_1d: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Action dimensions, the one whose slice spans the widest reward range inside the bounds first
    (the mean over states of max - min; ties in index order). `reward_1d`: [S, d, G]."""
    within = reward_1d[..., inside(offset)]
    spread = np.mean(within.max(axis=-1) - within.min(axis=-1), axis=0)
    return np.argsort(-spread, kind="stable")


# ---- running ------------------------------------------------------------------------------------


def landscape_program(env: Any, states: int, chunk: int):
    """The compiled `rewards(keys [S], actions [chunk, d]) -> [S, chunk]`: one step's reward of each
    action from each key's initial state (reset inside, so the program is the task's only one)."""
    # deferred: JAX takes seconds to import, and planning this experiment and redrawing its report need none
    import jax

    from ppo_jax.run.runtime import compiler_options

    def rewards(keys, actions):
        def from_state(key):
            state = env.reset(key)
            return jax.vmap(lambda a: env.step(state, a).reward)(actions)

        return jax.vmap(from_state)(keys)

    d = len(env.action_space.low)
    keys = jax.ShapeDtypeStruct((states,), jax.random.key(0).dtype)
    actions = jax.ShapeDtypeStruct((chunk, d), np.float32)
    return jax.jit(rewards).lower(keys, actions).compile(compiler_options())


def evaluate(program: Any, keys: Any, actions: np.ndarray, chunk: int, centre: np.ndarray) -> np.ndarray:
    """[S, *actions.shape[:-1]]: the program over `actions` ([..., d]) in chunks, the last one
    padded with the box's centre."""
    flat = actions.reshape(-1, actions.shape[-1])
    padded = np.concatenate([flat, np.tile(centre, ((-len(flat)) % chunk, 1))]).astype(np.float32)
    parts = [np.asarray(program(keys, padded[k : k + chunk])) for k in range(0, len(padded), chunk)]
    rewards = np.concatenate(parts, axis=1)[:, : len(flat)]
    return rewards.reshape(rewards.shape[:1] + actions.shape[:-1])


def mjx_landscape(c: Configuration, log) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    # deferred: JAX takes seconds to import, and planning this experiment and redrawing its report need none
    from ppo_jax.run.starts import seed_keys

    env = c.make_env()
    centre, half = box(env)
    d, S, offset = len(centre), len(c.seeds), offsets(c.labels["grid"])
    G = len(offset)
    chunk = min(CHUNK, max(d * G, G * G if d >= 2 else 0))
    keys = seed_keys(c.seeds)
    t0 = time.perf_counter()
    program = landscape_program(env, S, chunk)
    compiled = time.perf_counter()
    reward_1d = evaluate(program, keys, slice_actions(centre, half, offset), chunk, centre)  # [S, d, G]
    ranked = rank_dimensions(reward_1d, offset)
    metrics = {
        "offset": np.tile(offset, (S, 1)),
        "reward_1d": reward_1d,
        "dims_ranked": np.tile(ranked, (S, 1)),
        "low": np.tile(centre - half, (S, 1)),
        "high": np.tile(centre + half, (S, 1)),
    }
    actions = d * G
    if d >= 2:
        dims = (int(ranked[0]), int(ranked[1]))
        metrics["reward_2d"] = evaluate(program, keys, grid_actions(centre, half, offset, dims), chunk, centre)
        actions += G * G
    done = time.perf_counter()
    timing = {
        "compile_seconds": compiled - t0,
        "run_seconds": done - compiled,
        "seconds": done - t0,
        "steps": S * actions,
        "chunk": chunk,
    }
    log(
        f"  {c.name}: {d} action dims, {S} states x {actions} actions, compile {timing['compile_seconds']:.1f} s, "
        f"run {timing['run_seconds']:.1f} s"
    )
    return metrics, timing


def bandit_landscape(c: Configuration) -> dict[str, np.ndarray]:
    env = c.make_env()
    centre, half = box(env)
    offset = offsets(c.labels["grid"])
    actions = slice_actions(centre, half, offset)  # [1, G, 1]
    return {
        "offset": offset[None],
        "reward_1d": np.asarray(env.mean_reward(actions), np.float32)[None],
        "dims_ranked": np.zeros((1, 1), np.int64),
        "low": (centre - half)[None],
        "high": (centre + half)[None],
    }


def run(sweep: Sweep, log=print) -> SweepResult:
    # deferred: JAX takes seconds to import, and planning this experiment and redrawing its report need none
    from ppo_jax.run.runtime import device_description

    start = time.perf_counter()
    metrics, timing = {}, {}
    for c in sweep.configurations:
        if c.env_name == CONTRAST:
            t0 = time.perf_counter()
            metrics[c.name] = bandit_landscape(c)
            timing[c.name] = {"seconds": time.perf_counter() - t0}
        else:
            metrics[c.name], timing[c.name] = mjx_landscape(c, log)
    return SweepResult(sweep, metrics, timing, "", time.perf_counter() - start, device_description())


# ---- statistics ---------------------------------------------------------------------------------


def roughness(values: np.ndarray) -> float:
    """The largest |second difference| along any axis of the grid `values` (0 for fewer than 3 points)."""
    v = np.asarray(values, np.float64)
    return max((float(np.max(np.abs(np.diff(v, n=2, axis=a)))) for a in range(v.ndim) if v.shape[a] >= 3), default=0.0)


def prominences(values: np.ndarray) -> np.ndarray:
    """The prominence of every peak of the grid `values` (any number of axes; neighbours along axes
    and diagonals), highest first: how far one must descend from the peak to reach higher ground,
    inf for the highest. Peaks are strict local maxima, a plateau counting once, points on the
    grid's edge included.

    Written by hand, as the 0-dimensional persistence of the superlevel sets (a union-find over the
    points from the highest down; where two regions meet, the one with the lower top dies, its
    prominence that top minus the level): scipy's peak_prominences is 1-D only, and scikit-image's
    h_maxima, which counts the same peaks, is not a dependency."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return np.zeros(0)
    flat = v.ravel().tolist()
    shape = v.shape
    steps = [s for s in itertools.product((-1, 0, 1), repeat=v.ndim) if any(s)]
    parent = [-1] * len(flat)
    top = [0.0] * len(flat)  # a region's highest value, at its root

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    found = [np.inf]
    for i in np.argsort(-v.ravel(), kind="stable").tolist():
        parent[i], top[i] = i, flat[i]
        here = np.unravel_index(i, shape)
        for step in steps:
            there = tuple(int(x) + s for x, s in zip(here, step))
            if not all(0 <= x < n for x, n in zip(there, shape)):
                continue
            j = int(np.ravel_multi_index(there, shape))
            if parent[j] < 0:  # lower, not reached yet
                continue
            a, b = root(i), root(j)
            if a == b:
                continue
            lower, higher = (a, b) if top[a] < top[b] else (b, a)
            if top[lower] > flat[i]:  # a peak (not a point of the slope just joining its region)
                found.append(top[lower] - flat[i])
            parent[lower] = higher
    return np.sort(np.asarray(found))[::-1]


def count_peaks(values: np.ndarray, tolerance: float) -> int:
    """The peaks of `values` whose prominence exceeds `tolerance` (the highest always counts)."""
    return int(np.sum(prominences(values) > tolerance)) if np.size(values) else 0


def second_prominence(values: np.ndarray) -> float:
    """The prominence of the grid's second most prominent peak (0 where it has one)."""
    p = prominences(values)
    return float(p[1]) if len(p) > 1 else 0.0


def state_statistics(reward_1d: np.ndarray, reward_2d: np.ndarray | None, offset: np.ndarray) -> dict[str, Any]:
    """One initial state's numbers inside the bounds (the module docstring defines them);
    `reward_1d` [d, G], `reward_2d` [G, G] or None."""
    keep = inside(offset)
    slices = np.asarray(reward_1d, np.float64)[:, keep]
    grid = None if reward_2d is None else np.asarray(reward_2d, np.float64)[np.ix_(keep, keep)]
    values = slices.ravel() if grid is None else np.concatenate([slices.ravel(), grid.ravel()])
    low, span = float(values.min()), float(values.max() - values.min())
    floor = FLAT * max(1.0, float(np.max(np.abs(values))))
    flat = span <= floor
    tolerance = max(PEAK_TOLERANCE * span, floor)
    scale = max(span, floor)
    rough_1d = 0.0 if flat else max(roughness(s) for s in slices) / scale
    rough_2d = np.nan if grid is None else (0.0 if flat else roughness(grid) / scale)
    peaks_1d = max(count_peaks(s, tolerance) for s in slices)
    peaks_2d = np.nan if grid is None else count_peaks(grid, tolerance)
    second = max(second_prominence(g) for g in [*slices, *([] if grid is None else [grid])])
    support = (slices[0] if grid is None else grid) > low + tolerance
    rough = max(rough_1d, 0.0 if grid is None else rough_2d)
    return {
        "reward_centre": float(np.asarray(reward_1d)[0, len(offset) // 2]),
        "reward_range": span,
        "flat": flat,
        "roughness": rough,
        "roughness_1d": rough_1d,
        "roughness_2d": rough_2d,
        "peaks_1d": peaks_1d,
        "peaks_2d": peaks_2d,
        "second_peak": 0.0 if flat else second / scale,
        "support_share": float(np.mean(support)),
        "smooth": rough <= SMOOTH_MAX,
        "single_peak": peaks_1d <= 1 and (grid is None or peaks_2d <= 1),
    }


def seed_values(result: SweepResult, configuration: Configuration) -> dict[str, np.ndarray]:
    m = result.metrics[configuration.name]
    offset = m["offset"][0]
    rows = [
        state_statistics(m["reward_1d"][s], m["reward_2d"][s] if "reward_2d" in m else None, offset)
        for s in range(m["reward_1d"].shape[0])
    ]
    ranked = m["dims_ranked"][0]
    d = m["reward_1d"].shape[1]
    out = {k: np.asarray([r[k] for r in rows]) for k in rows[0]}
    out["action_dims"] = np.full(len(rows), d)
    out["grid_dim_1"] = np.full(len(rows), int(ranked[0]))
    out["grid_dim_2"] = np.full(len(rows), int(ranked[1]) if d >= 2 else -1)
    return out


def _tasks(result: SweepResult) -> list[Configuration]:
    return [c for c in result.sweep.configurations if c.env_name != CONTRAST]


def _states_failing(values: dict[str, np.ndarray], key: str) -> str:
    return f"{int(np.sum(~values[key]))} of {len(values[key])} states"


def claims(result: SweepResult) -> list[Claim]:
    tasks = _tasks(result)
    values = {c.name: seed_values(result, c) for c in tasks}
    rough = [c.name for c in tasks if not values[c.name]["smooth"].all()]
    multi = [c.name for c in tasks if not values[c.name]["single_peak"].all()]
    n = len(tasks)
    most = lambda k: (2 * k > n) if n else None  # noqa: E731
    by_roughness = sorted(tasks, key=lambda c: -values[c.name]["roughness"].max())[:2]
    roughest = ", ".join(f"{c.name} {values[c.name]['roughness'].max():.3f}" for c in by_roughness)
    seconds = ", ".join(
        f"{name} ({_states_failing(values[name], 'single_peak')}; 2nd peak up to "
        f"{values[name]['second_peak'].max():.1%} of the range)"
        for name in multi
    )
    out = [
        Claim(
            "inside the bounds, one step's reward is smooth (every initial state)",
            '"most reward landscapes are smooth"',
            f"{n - len(rough)} of {n} tasks" + (f"; roughest: {roughest}" if n else ""),
            most(n - len(rough)),
            f"most: more than half; smooth: roughness <= {SMOOTH_MAX:g} "
            "(the largest absolute second difference over the range)",
            "Not smooth: "
            + ", ".join(f"{name} ({_states_failing(values[name], 'smooth')})" for name in rough)
            + ": a contact that starts or ends within the step makes the reward jump.",
        ),
        Claim(
            "inside the bounds, one step's reward has one peak (every slice and 2-D grid, every initial state)",
            '"within the action space boundaries most tasks have single-peak reward landscapes"',
            f"{n - len(multi)} of {n} tasks" + (f"; more than one: {seconds}" if multi else ""),
            most(n - len(multi)),
            f"most: more than half; peaks of prominence > {PEAK_TOLERANCE:.0%} of the range",
            "More than one peak on most tasks: " + seconds + ".",
        ),
    ]
    bandit = next((c for c in result.sweep.configurations if c.env_name == CONTRAST), None)
    if bandit is not None:
        b = seed_values(result, bandit)
        out.append(
            Claim(
                "the single-peak bandit's landscape: a narrow plateau, not smooth",
                "reward 1 on (-1.0, -0.8), 0 (noise) elsewhere",
                f"roughness {b['roughness'][0]:.2f}, {int(b['peaks_1d'][0])} peak, "
                f"reward above its floor on {b['support_share'][0]:.0%} of the box",
                bool(b["roughness"][0] > SMOOTH_MAX),
                f"roughness > {SMOOTH_MAX:g}: it fails the test the tasks are held to",
            )
        )
    return out


def report_sections(result: SweepResult, out: Path) -> str:
    lines = [
        "## Per task (inside the bounds; over the initial states)",
        "",
        "| task | action dims | states | 2-D grid over | reward range (mean) | roughness (max) | peaks per slice (max) "
        "| peaks on the 2-D grid (max) | 2nd peak's prominence (max) | support (mean) | smooth | one peak "
        "| compile s | run s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in result.sweep.configurations:
        v = seed_values(result, c)
        t = result.timing.get(c.name, {})
        d = int(v["action_dims"][0])
        over = f"a[{int(v['grid_dim_1'][0])}], a[{int(v['grid_dim_2'][0])}]" if d >= 2 else "-"
        peaks_2d = "-" if d < 2 else str(int(np.max(v["peaks_2d"])))
        seconds = (f"{t['compile_seconds']:.1f}", f"{t['run_seconds']:.1f}") if "compile_seconds" in t else ("-", "-")
        lines.append(
            f"| {c.name}{' (flat)' if v['flat'].all() else ''} | {d} | {len(c.seeds)} | {over} "
            f"| {np.mean(v['reward_range']):.3g} | {np.max(v['roughness']):.3f} | {int(np.max(v['peaks_1d']))} "
            f"| {peaks_2d} | {np.max(v['second_peak']):.1%} | {np.mean(v['support_share']):.0%} "
            f"| {np.mean(v['smooth']):.0%} | {np.mean(v['single_peak']):.0%} | {seconds[0]} | {seconds[1]} |"
        )
    flat = [c.name for c in _tasks(result) if seed_values(result, c)["flat"].all()]
    lines += [
        "",
        f"Grid: {SPAN:g} half-widths either side of the box's centre; the 2-D grid spans the two dimensions whose "
        "slices have the widest reward range inside the bounds (mean over the states), the others at 0. Roughness: "
        "the largest |second difference| over the grid inside the bounds, over the reward's range there (smooth: "
        f"<= {SMOOTH_MAX:g}; a jump of the whole range between neighbouring points gives about 1). Peaks: strict local "
        f"maxima of prominence > {PEAK_TOLERANCE:.0%} of that range; the 2nd peak's prominence is that of the second "
        "most prominent peak of any slice or 2-D grid, as a share of the range. Support: the share of the box where "
        "the reward is above its minimum by more than that tolerance. The bandit row is its noise-free mean reward. "
        "`smooth` and `one peak` are the shares of the initial states that pass."
        + (
            f" Flat ({', '.join(flat)}): the reward is the same for every action (brax pays 1 per step alive, as "
            "Gym does), counted as smooth with one plateau and no support."
            if flat
            else ""
        ),
        "",
    ]
    return "\n".join(lines)


# ---- figures ------------------------------------------------------------------------------------


def _axis(m: dict[str, np.ndarray], dim: int) -> np.ndarray:
    low, high = m["low"][0][dim], m["high"][0][dim]
    return (low + high) / 2 + m["offset"][0] * (high - low) / 2


def figures(result: SweepResult, out: Path) -> list[Path]:
    from matplotlib.patches import Rectangle  # optional: matplotlib draws the figures

    plt = pyplot()
    tasks = _tasks(result)
    paths = []
    if tasks:
        cols = min(4, len(tasks))
        rows = -(-len(tasks) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
        for ax, c in zip(axes.flat, tasks):
            m = result.metrics[c.name]
            low, high = m["low"][0], m["high"][0]
            if "reward_2d" in m:
                i, j = (int(x) for x in m["dims_ranked"][0][:2])
                x, y = _axis(m, i), _axis(m, j)
                image = ax.imshow(
                    m["reward_2d"][0].T,
                    origin="lower",
                    aspect="auto",
                    extent=(x[0], x[-1], y[0], y[-1]),
                    cmap="viridis",
                    interpolation="nearest",
                )
                ax.add_patch(
                    Rectangle((low[i], low[j]), high[i] - low[i], high[j] - low[j], fill=False, ec="white", ls="--")
                )
                fig.colorbar(image, ax=ax, fraction=0.046, pad=0.03, label="reward")
                ax.set(xlabel=f"a[{i}]", ylabel=f"a[{j}]")
                ax.grid(False)
            else:
                x = _axis(m, 0)
                for s in range(m["reward_1d"].shape[0]):
                    ax.plot(x, m["reward_1d"][s, 0], color="black" if s == 0 else "gray", lw=1.4 if s == 0 else 0.6)
                for bound in (low[0], high[0]):
                    ax.axvline(bound, color="#d62728", ls="--", lw=1)
                ax.set(xlabel="a[0]", ylabel="reward")
            ax.set_title(c.name, fontsize=10)
        for ax in list(axes.flat)[len(tasks) :]:
            ax.axis("off")
        fig.suptitle(
            "One step's reward from an initial state (seed 0) against the action; dashed: the bounds"
            + (
                "\n(2-D: the two dimensions that move it most, the others at 0)"
                if cols < 4
                else "; 2-D: the two dimensions that move it most, the others at 0"
            ),
            fontsize=10,
        )
        paths.append(save(fig, Path(out) / "reward_landscapes.png"))
    panels = result.sweep.configurations
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.2 * rows), squeeze=False)
    colors = ("#d62728", "#1f77b4")
    for ax, c in zip(axes.flat, panels):
        m = result.metrics[c.name]
        ranked = [int(x) for x in m["dims_ranked"][0]]
        for rank, dim in reversed(list(enumerate(ranked))):  # the widest on top
            top = rank < 2 and len(ranked) > 1
            ax.plot(
                _axis(m, dim),
                m["reward_1d"][0, dim],
                color=colors[rank] if top else ("black" if len(ranked) == 1 else "gray"),
                lw=1.4 if top or len(ranked) == 1 else 0.7,
                label=f"a[{dim}]" if top else None,
            )
        for bound in sorted(set(m["low"][0]) | set(m["high"][0])):
            ax.axvline(bound, color="black", ls="--", lw=0.8)
        if len(ranked) > 1:
            handles, names = ax.get_legend_handles_labels()
            ax.legend(handles[::-1], names[::-1], frameon=False, fontsize=7, title="widest range", title_fontsize=7)
        ax.set(xlabel="action (one dimension, the others at 0)", ylabel="reward")
        ax.set_title(c.name + (" (contrast: noise-free mean reward)" if c.env_name == CONTRAST else ""), fontsize=9)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    fig.suptitle(
        "One step's reward along each action dimension from an initial state (seed 0)"
        + ("\n" if cols < 3 else "; ")
        + "dashed: the bounds",
        fontsize=10,
    )
    paths.append(save(fig, Path(out) / "reward_landscapes_1d.png"))
    return paths

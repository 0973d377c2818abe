"""Throughput measured in one process: raw env stepping, this trainer, Brax's PPO, and this trainer over device counts.

- `raw_stepping`: the ceiling. A jitted `lax.scan` of `vmap(env.step)` with zero actions, no policy
  and no learning; measured with and without this project's auto-reset (in a `reset_mode` of
  ppo_jax.core.environment.AutoReset: "fresh", a fresh reset per episode; "pool", once per program; "first",
  Brax's), so that the cost of the reset is a number, not a guess.
- `trainer_throughput`: this trainer end to end (unroll, GAE, epochs of minibatch updates) with all
  seeds vmapped in one program. Compiled ahead of time (compile time reported apart); the first
  chunk is a warm-up; steps/s is the median over the timed chunks. After the run every seed is
  evaluated with deterministic actions, so speed and learning are reported at equal env steps.
- `brax_throughput`: `brax.training.agents.ppo.train` on the same brax env with the same preset,
  for one seed: Brax's steps/s (its own `training/sps`, which leaves out its evaluations, and the
  wall clock between its evaluations), its time to the first evaluation and its eval returns.
- `device_scaling`: this trainer's run (ppo_jax.run.runner.run_seeds, seeds laid over a mesh) on
  1, 2, 4, ... local devices, for the scaling efficiency steps/s(N) / (N x steps/s(1)).

Every timing blocks on the result (`block_until_ready`); the first three are medians of repeats on
one device. Figures are only comparable within one call (the same machine, one process).
`format_table`, `equal_step_tables` and `eval_curves` (drawn by `plot_eval_curves`) summarise the
rows: speed, and eval return against env steps, ours (mean, 95% CI over seeds) beside Brax's
(every seed, their mean, and [min, max]). Every row with an auto-reset names its `reset_mode`
(Brax's rows "first": its AutoResetWrapper).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata as md
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from ppo_jax.core.config import PRESETS, PPOConfig
from ppo_jax.core.environment import AutoReset
from ppo_jax.core.evaluation import evaluate_train_state, make_evaluate
from ppo_jax.core.train import make_trainer
from ppo_jax.io.plotting import pyplot, save_figure
from ppo_jax.io.stats import format_ci, mean_ci, mean_ci_along
from ppo_jax.run.options import RunOptions
from ppo_jax.run.runner import run_seeds
from ppo_jax.run.sharding import device_counts
from ppo_jax.run.starts import seed_keys


def _median_seconds(fn: Callable[[], Any], repeats: int, warmups: int = 2) -> tuple[float, list[float]]:
    """Median wall time of `fn()` (blocked until ready) after `warmups` untimed calls."""
    for _ in range(warmups):
        jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def zero_action(env: Any) -> jax.Array:
    """The all-zero action of the env's action space (an index 0 for a discrete one)."""
    space = env.action_space
    if hasattr(space, "low"):
        return jnp.zeros((len(space.low),), jnp.float32)
    return jnp.zeros((), jnp.int32)


def raw_stepping(
    env: Any,
    num_envs: int,
    steps: int,
    repeats: int = 5,
    auto_reset: bool = False,
    episode_steps: int | None = None,
    reset_mode: str = "fresh",
) -> dict[str, Any]:
    """Env steps/s of `num_envs` envs stepped `steps` times with zero actions, in one program (with
    `auto_reset`, AutoReset's `reset_mode`; "pool" redraws its starts once, before the steps, as
    the trainer does once per unroll)."""
    limit = episode_steps or getattr(env, "max_episode_steps", None)
    wrapped = AutoReset(env, limit, reset_mode) if auto_reset else env
    refresh = getattr(wrapped, "refresh_start", lambda state: state)
    action = jnp.broadcast_to(zero_action(env), (num_envs,) + zero_action(env).shape)

    def rollout(states):
        def body(states, _):
            return jax.vmap(wrapped.step)(states, action), None

        return jax.lax.scan(body, jax.vmap(refresh)(states), None, length=steps)[0]

    start = time.perf_counter()
    reset = jax.jit(jax.vmap(wrapped.reset))
    states = jax.block_until_ready(reset(jax.random.split(jax.random.key(0), num_envs)))
    program = jax.jit(rollout).lower(states).compile()
    compile_seconds = time.perf_counter() - start
    median, times = _median_seconds(lambda: program(states), repeats)
    return {
        "what": "raw stepping" + (" + auto-reset" if auto_reset else ""),
        "reset_mode": reset_mode if auto_reset else None,
        "envs": num_envs,
        "steps": steps,
        "steps_per_second": num_envs * steps / median,
        "median_seconds": median,
        "seconds": times,
        "compile_seconds": compile_seconds,
    }


def trainer_throughput(
    config: PPOConfig, env: Any, seeds: int, chunks: int = 4, eval_envs: int = 128
) -> dict[str, Any]:
    """This trainer's env steps/s (all `seeds` vmapped): `config.iterations` split into `chunks`
    equal chunks; the first is a warm-up, the rest are timed (median per chunk)."""
    if config.iterations % chunks or chunks < 2:
        raise ValueError(f"iterations={config.iterations} must split into chunks={chunks} >= 2 equal chunks")
    length = config.iterations // chunks
    trainer = make_trainer(config, env)
    keys = seed_keys(range(seeds))

    start = time.perf_counter()
    init = jax.jit(jax.vmap(trainer.init)).lower(keys).compile()
    state = jax.block_until_ready(init(keys))
    init_seconds = time.perf_counter() - start
    start = time.perf_counter()
    step = jax.jit(jax.vmap(lambda s: trainer.run(s, length)), donate_argnums=0).lower(state).compile()
    compile_seconds = time.perf_counter() - start

    evaluate = make_evaluate(config, trainer.env, eval_envs)

    def evaluate_seed(s, key):
        return jnp.mean(evaluate_train_state(evaluate, s, key)["episode_return"])

    evaluate_seeds = jax.jit(jax.vmap(evaluate_seed))
    eval_keys = jax.random.split(jax.random.key(1), seeds)
    # After every chunk, outside the timed region: the curve to set against Brax's own evaluations
    # at the same env steps (its epochs and our chunks both end on whole iterations).
    times, returns, eval_returns, eval_seconds = [], [], [], []
    for _ in range(chunks):
        start = time.perf_counter()
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - start)
        returns.append(np.asarray(metrics["episode_return"])[:, -1])
        start = time.perf_counter()
        eval_returns.append(np.asarray(evaluate_seeds(state, eval_keys)).tolist())
        eval_seconds.append(time.perf_counter() - start)
    median = statistics.median(times[1:])
    steps_per_chunk = seeds * length * config.batch_size
    return {
        "what": "ppo-jax trainer",
        "reset_mode": trainer.env.reset_mode,  # what the trainer's env did, whatever the config asked
        "seeds": seeds,
        "envs_per_seed": config.envs_per_seed,
        "steps_per_env_per_iteration": config.steps_per_env,
        "batch_per_seed": config.batch_size,
        "iterations": config.iterations,
        "env_steps_per_seed": config.env_steps,
        "steps_per_second": steps_per_chunk / median,
        "median_chunk_seconds": median,
        "chunk_seconds": times,
        "init_seconds": init_seconds,
        "compile_seconds": compile_seconds,
        "episode_return_final": returns[-1].tolist(),
        "eval_return": eval_returns[-1],
        "eval_steps": [(i + 1) * length * config.batch_size for i in range(chunks)],
        "eval_returns": eval_returns,
        "eval_envs": eval_envs,
        "eval_seconds_with_compile": eval_seconds[0],
        "eval_seconds": eval_seconds,
    }


def device_scaling(
    config: PPOConfig,
    env: Any,
    seeds: Sequence[int],
    counts: Sequence[int] | None = None,
    env_shards: int | None = None,
) -> list[dict[str, Any]]:
    """Steps/s of `run_seeds` on 1, 2, 4, ... local devices (`counts`; default
    ppo_jax.run.sharding.device_counts()): one row per count with `devices`, `steps_per_second`
    (compile excluded), `compile_seconds`, `run_seconds`, `mesh`."""
    rows = []
    for n in device_counts() if counts is None else counts:
        result = run_seeds(config, env, seeds, options=RunOptions(devices=n, env_shards=env_shards))
        rows.append(
            {
                "devices": n,
                "steps_per_second": result.steps_per_second,
                "compile_seconds": result.compile_seconds,
                "run_seconds": result.run_seconds,
                "mesh": result.mesh,
            }
        )
    return rows


def stand_in_device_put_replicated() -> None:
    """Brax's PPO (0.14) calls `jax.device_put_replicated`, which jax 0.11 removed: the same thing,
    one copy of every leaf stacked per device on a leading axis (what `pmap` expects)."""
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):
        mesh = jax.sharding.Mesh(np.asarray(devices), ("d",))
        sharding = NamedSharding(mesh, PartitionSpec("d"))
        return jax.tree_util.tree_map(lambda a: jax.device_put(np.stack([np.asarray(a)] * len(devices)), sharding), x)

    jax.device_put_replicated = device_put_replicated


# PPOConfig fields that fix Brax's batch shape (`BraxSettings.matching` takes them from the run's config).
BATCH_SHAPE = ("num_envs", "batch_size", "unroll_length", "minibatches", "epochs")


@dataclasses.dataclass(frozen=True)
class BraxSettings:
    """Brax's PPO arguments (brax.training.agents.ppo.train) for one run, each derived from a
    PPOConfig by `from_config`: the Brax preset (ppo_jax.core.config.PRESETS["brax"]) is their one
    source, so the two trainers cannot drift apart."""

    num_envs: int
    episode_length: int
    unroll_length: int
    batch_size: int  # Brax's: unrolls per minibatch, not samples per iteration
    num_minibatches: int
    num_updates_per_batch: int
    discounting: float
    learning_rate: float
    entropy_cost: float
    reward_scaling: float
    normalize_observations: bool
    action_repeat: int = 1

    @property
    def steps_per_iteration(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length

    @classmethod
    def from_config(cls, config: PPOConfig, episode_length: int) -> BraxSettings:
        """Brax's arguments for `config` itself: the one mapping between the two trainers' names.
        An iteration of `config` (envs x steps per env) is Brax's minibatches x batch x unroll;
        ValueError if it does not split into whole unrolls. Brax's `reward_scaling` is a constant
        factor: `config.reward_scale` under reward_scaling="constant" (as the Brax preset applies
        it), 1.0 under "none" and "return-std" (Brax has no return-std scaling: kept_from_preset
        names it)."""
        unroll = config.unroll_length or config.steps_per_env
        batch, rest = divmod(config.batch_size, unroll * config.minibatches)
        if rest or config.steps_per_env % unroll:
            raise ValueError(
                f"{config.envs_per_seed} envs x {config.steps_per_env} steps do not split into "
                f"{config.minibatches} minibatches of whole unrolls of {unroll}"
            )
        return cls(
            num_envs=config.envs_per_seed,
            episode_length=episode_length,
            unroll_length=unroll,
            batch_size=batch,
            num_minibatches=config.minibatches,
            num_updates_per_batch=config.epochs,
            discounting=config.gamma,
            learning_rate=config.lr,
            entropy_cost=config.entropy_coef,
            reward_scaling=config.reward_scale if config.reward_scaling == "constant" else 1.0,
            normalize_observations=config.normalize_observations,
        )

    @classmethod
    def from_preset(cls, episode_length: int = 1000) -> BraxSettings:
        """Brax's arguments of the Brax preset, unchanged."""
        return cls.from_config(PPOConfig(**PRESETS["brax"]), episode_length)

    @classmethod
    def matching(cls, config: PPOConfig, episode_length: int) -> BraxSettings:
        """Brax's batch shape for the same iteration as `config`'s (its BATCH_SHAPE fields: at 4096
        envs with the Brax preset, Brax's own settings; at E envs, E/2 unrolls per minibatch, not a
        fixed 2048); the rest (discounting, learning rate, entropy, reward scaling, observation
        normalisation) stays the Brax preset's, whatever `config` says."""
        shape = {name: getattr(config, name) for name in BATCH_SHAPE}
        return cls.from_config(PPOConfig(**PRESETS["brax"]).replace(**shape), episode_length)

    @classmethod
    def kept_from_preset(cls, config: PPOConfig, episode_length: int) -> list[tuple[str, Any, Any]]:
        """(Brax's argument, the value `matching` gives Brax, the value `config` maps to) for each
        argument where the two differ: what a side-by-side run does not share, for the plan to say.
        Under reward_scaling="return-std" ours is that scheme's name, which no factor of Brax's is."""
        used, own = cls.matching(config, episode_length), cls.from_config(config, episode_length)
        ours = {f.name: getattr(own, f.name) for f in dataclasses.fields(cls)}
        if config.reward_scaling == "return-std":
            ours["reward_scaling"] = "return-std"
        return [(name, getattr(used, name), value) for name, value in ours.items() if getattr(used, name) != value]


def brax_throughput(
    brax_env: Any, num_timesteps: int, settings: BraxSettings | None = None, num_evals: int = 6, seed: int = 0
) -> dict[str, Any]:
    """Brax's own PPO trainer on `brax_env` with `seed` (default settings: BraxSettings.from_preset());
    its steps/s is the median of its own `training/sps` over the training epochs from the third on:
    the first includes XLA compilation, and the second can compile again (a state out of the
    first epoch may carry other dtypes). Brax evaluates at step 0 and after each of its
    `num_evals - 1` epochs, each of ceil(num_timesteps / ((num_evals - 1) x steps per iteration))
    iterations."""
    settings = BraxSettings.from_preset() if settings is None else settings
    stand_in_device_put_replicated()
    # deferred: Brax's PPO takes seconds to import, and only this function uses it
    from brax.training.agents.ppo import train as brax_ppo

    marks: list[tuple[int, float, dict[str, float]]] = []

    def progress(step: int, metrics: dict[str, Any]) -> None:
        marks.append((int(step), time.perf_counter(), {k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}))

    start = time.perf_counter()
    brax_ppo.train(
        environment=brax_env,
        num_timesteps=num_timesteps,
        num_evals=num_evals,
        seed=seed,
        deterministic_eval=True,
        progress_fn=progress,
        **dataclasses.asdict(settings),
    )
    wall = time.perf_counter() - start
    sps = [m["training/sps"] for _, _, m in marks if "training/sps" in m]
    if len(sps) < 3:
        raise RuntimeError(f"Brax ran {len(sps)} training epochs; need 3 for a timing (raise --steps)")
    (s2, t2, _), (sn, tn, last) = marks[2], marks[-1]
    return {
        "what": "brax.training.agents.ppo",
        "reset_mode": "first",  # its AutoResetWrapper: every env restarts from its first state
        "seed": seed,
        "envs": settings.num_envs,
        "env_steps": marks[-1][0],
        "steps_per_second": statistics.median(sps[2:]),
        "steps_per_second_own_metric": sps,
        "steps_per_second_wall_between_evals": (sn - s2) / (tn - t2),
        "seconds_to_first_eval": marks[0][1] - start,
        "wall_seconds": wall,
        "eval_return": last.get("eval/episode_reward"),
        "eval_steps": [m[0] for m in marks],
        "eval_returns": [m[2].get("eval/episode_reward") for m in marks],
        "settings": dataclasses.asdict(settings),
    }


def versions() -> dict[str, str]:
    out = {}
    for name in ("jax", "jaxlib", "flax", "optax", "distrax", "brax", "mujoco", "mujoco-mjx"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def device_info() -> dict[str, Any]:
    device = jax.devices()[0]
    return {
        "platform": device.platform,
        "device_kind": getattr(device, "device_kind", device.platform),
        "device_count": jax.device_count(),
    }


BRAX = "brax.training.agents.ppo"  # the `what` of Brax's rows
OURS = "ppo-jax trainer"  # the `what` of our trainer's rows (one device)


def _envs(row: dict[str, Any]) -> int | None:
    """Envs per seed of a row: ours name it envs_per_seed, raw stepping's and Brax's envs."""
    return row.get("envs_per_seed", row.get("envs"))


def _returns_text(returns: Sequence[float]) -> str:
    """One seed's return, or the seeds' mean with its 95% CI."""
    return format_ci(*mean_ci(np.asarray(returns)), digits=1) if len(returns) > 1 else f"{returns[0]:.1f}"


def _range_text(returns: Sequence[float]) -> str:
    """One run's return, or the runs' mean with their [min, max]."""
    x = np.asarray(returns, dtype=np.float64)
    return f"{x[0]:.1f}" if x.size == 1 else f"{x.mean():.1f} [{x.min():.1f}, {x.max():.1f}]"


def format_table(rows: Sequence[dict[str, Any]]) -> list[tuple[str, ...]]:
    """Table rows: what, batch, steps/s, ratio to raw stepping and to Brax (with as many envs per
    seed; Brax's steps/s the mean over its seeds), eval return, compile s, reset mode."""

    def rate(what: Callable[[dict[str, Any]], bool], envs: int | None) -> float | None:
        rates = [r["steps_per_second"] for r in rows if what(r) and _envs(r) == envs]
        return float(np.mean(rates)) if rates else None

    out = []
    for r in rows:
        sps = r["steps_per_second"]
        raw = rate(lambda x: x["what"] == "raw stepping", _envs(r))
        brax = rate(lambda x: x["what"] == BRAX, _envs(r))
        if "seeds" in r:
            batch = f"{r['seeds']} seeds x {r['envs_per_seed']} envs"
        else:
            batch = f"{r['envs']} envs" + (f", seed {r['seed']}" if r["what"] == BRAX and "seed" in r else "")
        eval_return = r.get("eval_return")
        if isinstance(eval_return, list):
            eval_text = _returns_text(eval_return)
        else:
            eval_text = "" if eval_return is None else f"{eval_return:.1f}"
        out.append(
            (
                r["what"],
                batch,
                f"{sps:,.0f}",
                f"{sps / raw:.2f}" if raw else "",
                f"{sps / brax:.2f}" if brax else "",
                eval_text,
                f"{r['compile_seconds']:.1f}" if "compile_seconds" in r else "",
                r.get("reset_mode") or "",
            )
        )
    return out


TABLE_HEADER = ("measured", "batch", "env steps/s", "/ raw", "/ brax", "eval return", "compile s", "reset")


def _brax_runs(rows: Sequence[dict[str, Any]], envs: int) -> list[dict[str, Any]]:
    """Brax's rows with `envs` envs that have evaluations, in the order they ran (seed 0 first)."""
    return [r for r in rows if r["what"] == BRAX and r.get("envs") == envs and r.get("eval_steps")]


def _nearest(run: dict[str, Any], step: int) -> tuple[int, float | None]:
    """(Brax's evaluation step nearest `step`, its return there) in one Brax row."""
    j = int(np.argmin([abs(s - step) for s in run["eval_steps"]]))
    return run["eval_steps"][j], run["eval_returns"][j]


def equal_step_tables(rows: Sequence[dict[str, Any]]) -> list[tuple[tuple[str, ...], list[tuple[str, ...]]]]:
    """Eval return along the run, one table per envs-per-seed: each of our evaluation points (after
    every chunk; our seeds' mean and 95% CI) against Brax's evaluations, with as many envs, at the
    nearest env step (the same step when its epochs and our chunks line up, as `ppo-jax bench`
    arranges): one Brax run's return, or its seeds' mean and [min, max]. [(header, rows), ...]"""
    trainer_rows = [r for r in rows if r["what"] == OURS and r.get("eval_steps")]
    tables = []
    for envs in dict.fromkeys(r["envs_per_seed"] for r in trainer_rows):
        ours = [r for r in trainer_rows if r["envs_per_seed"] == envs]
        brax = _brax_runs(rows, envs)
        brax_header = () if not brax else ("brax",) if len(brax) == 1 else (f"brax {len(brax)} seeds [min, max]",)
        header = (
            "env steps per seed",
            *(f"ppo-jax {r['seeds']} seed{'s' if r['seeds'] > 1 else ''} x {envs} envs" for r in ours),
            *brax_header,
        )
        body = []
        for i, step in enumerate(ours[0]["eval_steps"]):
            row = [f"{step:,}"] + [_returns_text(r["eval_returns"][i]) for r in ours]
            if brax:
                at = [_nearest(run, step) for run in brax]
                values = [v for _, v in at if v is not None]
                row.append(f"{_range_text(values)} (at {at[0][0]:,})" if values else "")
            body.append(tuple(row))
        tables.append((header, body))
    return tables


def eval_curves(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The curves of `plot_eval_curves`, one panel per envs-per-seed that our rows evaluated:
    {"envs", "brax": [{"seed", "steps", "returns"}] (each Brax seed as it ran),
    "brax_mean": {"steps", "returns"} or None (the seeds' mean at the first seed's steps; the
    others interpolated there when theirs differ), "ours": [{"label", "seeds", "steps", "mean",
    "low", "high"}] (each of our rows: the mean and 95% CI over its seeds)}."""
    panels = []
    trainer_rows = [r for r in rows if r["what"] == OURS and r.get("eval_steps")]
    for envs in dict.fromkeys(r["envs_per_seed"] for r in trainer_rows):
        brax = [
            {
                "seed": run.get("seed"),
                "steps": [s for s, v in zip(run["eval_steps"], run["eval_returns"]) if v is not None],
                "returns": [v for v in run["eval_returns"] if v is not None],
            }
            for run in _brax_runs(rows, envs)
        ]
        brax = [b for b in brax if b["steps"]]
        brax_mean = None
        if brax:
            steps = np.asarray(brax[0]["steps"], dtype=np.float64)
            stacked = np.stack([np.interp(steps, b["steps"], b["returns"]) for b in brax])
            brax_mean = {"steps": brax[0]["steps"], "returns": stacked.mean(axis=0).tolist()}
        ours = []
        for r in (r for r in trainer_rows if r["envs_per_seed"] == envs):
            mean, low, high = mean_ci_along(np.asarray(r["eval_returns"], dtype=np.float64).T)
            label = f"ppo-jax, {r['seeds']} seed{'s' if r['seeds'] > 1 else ''}"
            ours.append(
                {
                    "label": label,
                    "seeds": r["seeds"],
                    "steps": list(r["eval_steps"]),
                    "mean": mean.tolist(),
                    "low": low.tolist(),
                    "high": high.tolist(),
                }
            )
        panels.append({"envs": envs, "brax": brax, "brax_mean": brax_mean, "ours": ours})
    return panels


def plot_eval_curves(rows: Sequence[dict[str, Any]], path: Any, title: str | None = None) -> Any:
    """Draws `eval_curves(rows)` to `path` (PNG) and the same name with .svg, one panel per
    envs-per-seed: each Brax seed a thin line (SVG id brax-E-seed-K) and their mean a thick one
    (brax-E-mean), each of our rows its mean with its 95% band (ours-E-S). Returns the PNG's
    path, or None when no row of ours has evaluations."""
    panels = eval_curves(rows)
    if not panels:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 3.8), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        envs = panel["envs"]
        for k, run in enumerate(panel["brax"]):
            label = f"Brax, {len(panel['brax'])} seeds" if k == 0 else None
            (line,) = ax.plot(run["steps"], run["returns"], color="0.45", lw=0.8, alpha=0.7, label=label)
            line.set_gid(f"brax-{envs}-seed-{run['seed']}")
        if panel["brax_mean"] is not None and len(panel["brax"]) > 1:
            mean = panel["brax_mean"]
            (line,) = ax.plot(mean["steps"], mean["returns"], color="0.1", lw=2.0, label="Brax, mean")
            line.set_gid(f"brax-{envs}-mean")
        for curve in panel["ours"]:
            (line,) = ax.plot(
                curve["steps"], curve["mean"], lw=1.8, marker="o", ms=3, label=f"{curve['label']} (95% CI)"
            )
            line.set_gid(f"ours-{envs}-{curve['seeds']}")
            ax.fill_between(curve["steps"], curve["low"], curve["high"], color=line.get_color(), alpha=0.2, lw=0)
        ax.set_title(f"{envs} envs per seed", fontsize=9)
        ax.set_xlabel("environment steps per seed")
        ax.set_ylabel("eval return (deterministic)")
        ax.legend(frameon=False, fontsize=8)
    return save_figure(fig, path, title)

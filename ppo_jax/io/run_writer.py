"""Writing a run folder from a `RunResult`: the files `ppo-jax train` writes, and `save_run`, the same from Python.

    result = ppo_jax.run_seeds(config, env, range(5))
    ppo_jax.save_run(result, env, "runs/mine")     # config.json, metrics, summary, policies/, curves
    ppo_jax.load_policy("runs/mine", seed=3)        # and `ppo-jax eval runs/mine`, `ppo-jax render ...`

The environment must have a name in envs.registry (built in, or `envs.register`ed): config.json
records the name and the class, so that another process rebuilds the environment. The layout is
ppo_jax.io.run_folder's; every file goes through ppo_jax.io.atomic.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from envs.registry import BUILTIN, ENVS, get_spec
from ppo_jax.core.config import ConfigError
from ppo_jax.io import atomic, results, run_folder
from ppo_jax.io.policies import save_run_policies


def run_summary(
    env_name: str, config: Any, result: Any, seeds: Sequence[int], shown: Callable[[Path], Path] = Path
) -> dict[str, Any]:
    """summary.json of a run (ppo_jax.io.results.summarize), with how it ended: `completed`,
    `resumed_from_iteration` and, for a run that stopped early, `stopped` and `checkpoint` (as
    `shown` names it: where the folder will be, for a run written into a staging folder)."""
    summary = results.summarize(
        env_name, config, result.metrics, list(seeds), result.timing(), diverged=result.diverged
    )
    summary["completed"] = bool(result.completed)
    if not result.completed:
        summary["stopped"] = result.stop_reason
        summary["checkpoint"] = str(shown(result.checkpoint)) if result.checkpoint else None
    summary["resumed_from_iteration"] = result.resumed_from
    return summary


def write_run_files(
    run_dir: Path,
    env_name: str,
    env: Any,
    config: Any,
    result: Any,
    summary: dict[str, Any],
    seeds: Sequence[int],
    tensorboard: bool = False,
) -> None:
    """The metrics and summary, every seed's policy (ppo_jax.io.policies: none for a diverged run)
    and, with `tensorboard`, TensorBoard logs. An eval.json there is removed first: it evaluated
    the policies these replace (a resumed run's). config.json is the caller's (written first)."""
    run_dir = Path(run_dir)
    results.write_metrics(run_dir, result.metrics, list(seeds), config.batch_size)
    atomic.write_json(run_dir / run_folder.SUMMARY, summary)
    (run_dir / run_folder.EVAL).unlink(missing_ok=True)
    save_run_policies(run_dir, env_name, env, config, result)
    if tensorboard:
        from ppo_jax.io.tensorboard import write_tensorboard  # deferred: tensorboardX, only with --tensorboard

        write_tensorboard(run_dir, result.metrics, list(seeds), config.batch_size)


def write_curves(path: Path, curves: list[tuple[str, Any, int]], env_name: str, seeds: int) -> Path:
    """curves.png (and .svg) of (label, metrics, batch size) per configuration; returns the figure's path."""
    from ppo_jax.io.plotting import plot_curves  # deferred: matplotlib, only when curves are drawn

    metrics = ["episode_return"] + (["p_optimal"] if "p_optimal" in curves[0][1] else [])
    return plot_curves(curves, Path(path), metrics, title=f"{env_name}: mean and 95% CI over {seeds} seeds")


def registered_name(env: Any) -> str:
    """The name under which envs.registry knows `env`'s class (its `name`, if that is one of them);
    ConfigError for a class without one."""
    cls = type(env)
    target = f"{cls.__module__}:{cls.__qualname__}"
    name = getattr(env, "name", None)
    if isinstance(name, str):
        try:
            if get_spec(name).target == target:
                return name
        except ConfigError:
            pass
    for known, spec in ENVS.items():
        if spec.target == target:
            return known
    for known, spec in ENVS.items():  # registered as "package:Class" where the class lives in a submodule
        if known not in BUILTIN and spec.env_class() is cls:
            return known
    raise ConfigError(
        f"{cls.__name__} is not a registered environment; allowed: an environment registered with "
        f"envs.register(NAME, {cls.__name__}) (a run folder records its name and class), or env_name=NAME"
    )


def save_run(
    result: Any,
    env: Any,
    out: str | Path,
    *,
    env_name: str | None = None,
    overwrite: bool = False,
    tensorboard: bool = False,
) -> Path:
    """Writes the run folder `out` of `result` (a RunResult of `ppo_jax.run_seeds` or
    `run_packed`) on `env`: the files `ppo-jax train` writes for one configuration (config.json,
    metrics.npz and .csv, summary.json, policies/, curves.png and .svg; TensorBoard logs with
    `tensorboard`), so that `ppo-jax eval`, `ppo-jax render`, `load_run` and `load_policy` serve
    it. `env_name` defaults to the name `env`'s class is registered under (`envs.register`).

    The folder appears whole or not at all (written beside it, then renamed into place). A folder
    that already holds a run is refused (ConfigError) unless `overwrite=True`, which replaces it
    whole; one that holds anything else is refused either way. Returns `out`."""
    out = Path(out)
    name = registered_name(env) if env_name is None else env_name
    spec = get_spec(name)
    if not isinstance(env, spec.env_class()):
        raise ConfigError(
            f"env_name={name!r} is {spec.target}, not the class of env ({type(env).__name__}); "
            "allowed: the name env's class is registered under"
        )
    run_folder.check_out(out, overwrite, flag="out=", overwrite_flag="overwrite=True", resume_hint=False)
    config, seeds = result.config, list(result.seeds)
    with run_folder.writing_run(out, replace=True, flag="out=") as root:
        run_folder.write_config(root, run_folder.make_config(name, env, config, seeds, None, 3))
        write_run_files(root, name, env, config, result, run_summary(name, config, result, seeds), seeds, tensorboard)
        curve = (f"{config.objective}/{config.policy}", result.metrics, config.batch_size)
        write_curves(root / run_folder.CURVES, [curve], name, len(seeds))
    return out

"""The run folder that `ppo-jax train` writes: its layout, its config.json, and the checks that a folder is a run.

    RUN/config.json     written first: the env, its parameters, the seeds, the PPO config and the
                        checkpoint settings, everything `--resume` needs to rebuild the same program
                        (`version`: CONFIG_VERSION)
    RUN/summary.json    per-seed final values and their means (ppo_jax.io.results.summarize)
    RUN/metrics.npz     every metric as [seeds, iterations, ...], and the seeds
    RUN/metrics.csv     the per-iteration scalar metrics, one row per seed and iteration
    RUN/policies/       every seed's final policy (ppo_jax.io.policies)
    RUN/checkpoints/    with --checkpoint-every: the whole state every K iterations (ppo_jax.run.checkpoint)
    RUN/tensorboard/    with --tensorboard (ppo_jax.io.tensorboard)

A train command of several configurations writes a folder of run folders, one per configuration
(`sub_run_name`), beside their comparison. Every check raises RunFolderError (a ConfigError) with a
one-line message that names the folder and says what is allowed. Only the standard library is
imported at load time, so the CLI checks a folder before JAX is imported.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ppo_jax.core.config import ConfigError

CONFIG = "config.json"
SUMMARY = "summary.json"
METRICS_NPZ = "metrics.npz"
METRICS_CSV = "metrics.csv"
POLICIES = "policies"
CHECKPOINTS = "checkpoints"
TENSORBOARD = "tensorboard"
CONFIG_VERSION = 1  # of config.json; a run folder of another version is refused, not guessed at
ALLOWED = "allowed: a run folder written by ppo-jax train"


class RunFolderError(ConfigError):
    """A folder that is not a run folder, or whose config.json is not a run's; the message is one line."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What a run's config.json records, validated and rebuilt."""

    env_name: str
    env: Any  # the env's parameters (an envs.* dataclass)
    config: Any  # the PPOConfig
    seeds: tuple[int, ...]
    checkpoint_every: int | None
    keep_checkpoints: int


def sub_run_name(config: Any, swept: tuple[str, ...] = ()) -> str:
    """The folder of one configuration inside the folder of a several-configuration run; `swept`
    names the keys given several values (`--set lr=0.1,0.03`), whose values join the name."""
    return f"{config.objective}_{config.policy}" + "".join(f"_{k}={getattr(config, k):g}" for k in swept)


def _where(run_dir: Path, where: str | None) -> str:
    return repr(str(run_dir)) if where is None else where


# ---- config.json -----------------------------------------------------------------------------------


def make_config(
    env_name: str, env: Any, config: Any, seeds: Sequence[int], checkpoint_every: int | None, keep_checkpoints: int
) -> dict[str, Any]:
    """The content of a run's config.json."""
    from ppo_jax.io.atomic import jsonable

    # Through jsonable, as write_json stores it, so that the copy in each checkpoint compares equal to the file.
    return jsonable(
        {
            "version": CONFIG_VERSION,
            "env": env_name,
            "env_params": dataclasses.asdict(env),
            "seeds": list(seeds),
            "ppo": config.to_dict(),
            "checkpoint_every": checkpoint_every,
            "keep_checkpoints": keep_checkpoints,
        }
    )


def write_config(run_dir: Path, recorded: dict[str, Any]) -> None:
    """Writes RUN/config.json (atomically; the folder is made if needed)."""
    from ppo_jax.io.atomic import write_json

    write_json(Path(run_dir) / CONFIG, recorded)


def check_folder(run_dir: Path, where: str | None = None) -> None:
    """Raises RunFolderError unless `run_dir` is an existing, readable folder. `where` names it in
    the message (default: the path, quoted)."""
    run_dir = Path(run_dir)
    where = _where(run_dir, where)
    try:
        is_dir = run_dir.is_dir()
        exists = is_dir or run_dir.exists()
    except (OSError, ValueError) as err:  # e.g. a NUL byte or an unreadable parent
        raise RunFolderError(f"{where} is not a usable path ({err}); {ALLOWED}") from None
    if not is_dir:
        what = "a file" if exists else "no such folder"
        raise RunFolderError(f"{where} is not a run folder ({what}); allowed: a folder written by ppo-jax train")


def sub_runs(directory: Path, marker: str = CONFIG) -> list[Path]:
    """The run folders directly inside `directory` (those holding `marker`, a path relative to a run
    folder), in name order: the runs of a several-configuration train command."""
    directory = Path(directory)
    try:
        return sorted(d for d in directory.iterdir() if (d / marker).is_file()) if directory.is_dir() else []
    except (OSError, ValueError):
        return []


def check_run_folder(run_dir: Path, where: str | None = None) -> None:
    """Raises RunFolderError unless `run_dir` is a folder holding a config.json."""
    run_dir = Path(run_dir)
    check_folder(run_dir, where)
    try:
        has_config = (run_dir / CONFIG).is_file()
    except (OSError, ValueError) as err:
        raise RunFolderError(f"{_where(run_dir, where)} is not a usable path ({err}); {ALLOWED}") from None
    if not has_config:
        runs = sub_runs(run_dir)
        hint = f" (it holds several runs: give each one, e.g. {runs[0]})" if runs else ""
        raise RunFolderError(
            f"{_where(run_dir, where)} is not a run folder (no {CONFIG}){hint}; "
            "allowed: a folder written by ppo-jax train"
        )


def read_config(run_dir: Path, where: str | None = None) -> dict[str, Any]:
    """RUN/config.json as written, after checking that `run_dir` is a run folder and that the file is
    readable JSON of version CONFIG_VERSION; raises RunFolderError."""
    run_dir = Path(run_dir)
    check_run_folder(run_dir, where)
    where = _where(run_dir, where)
    try:
        recorded = json.loads((run_dir / CONFIG).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise RunFolderError(f"{where}: {CONFIG} is unreadable ({type(err).__name__}); {ALLOWED}") from None
    version = recorded.get("version") if isinstance(recorded, dict) else None
    if version != CONFIG_VERSION:
        raise RunFolderError(
            f"{where}: {CONFIG} has version {version!r}; allowed: version {CONFIG_VERSION} "
            "(a run written by this ppo-jax)"
        )
    return recorded


def parse_config(recorded: dict[str, Any], where: str) -> RunConfig:
    """The run that config.json content `recorded` describes, every field checked and the env and
    PPO config rebuilt (nothing compiled); raises RunFolderError naming the first bad field."""
    from envs.registry import get_spec, make
    from ppo_jax.core.config import PPOConfig
    from ppo_jax.core.distributions import make_family

    try:
        env_name = recorded["env"]
        get_spec(env_name)
        env = make(env_name, **recorded["env_params"])
        config = PPOConfig.from_dict(recorded["ppo"]).validate()
        make_family(config, env.action_space)
        seeds = recorded["seeds"]
        if not (isinstance(seeds, list) and seeds and all(type(s) is int and 0 <= s < 2**32 for s in seeds)):
            raise ConfigError(f"seeds={seeds!r} is invalid; allowed: a list of integers in [0, 2^32)")
        every, keep = recorded.get("checkpoint_every"), recorded.get("keep_checkpoints", 3)
        if not (every is None or (type(every) is int and every >= 1)) or not (type(keep) is int and keep >= 1):
            raise ConfigError(
                f"checkpoint_every={every!r}, keep_checkpoints={keep!r} are invalid; "
                "allowed: an integer >= 1 (or null) and an integer >= 1"
            )
    except ConfigError as err:
        raise RunFolderError(f"{where}: {CONFIG}: {err}") from None
    except (KeyError, TypeError, AttributeError, ValueError) as err:
        raise RunFolderError(
            f"{where}: {CONFIG} is not a ppo-jax run config ({type(err).__name__}: {err}); {ALLOWED}"
        ) from None
    return RunConfig(env_name, env, config, tuple(seeds), every, keep)


# ---- the run's state -------------------------------------------------------------------------------


def is_completed(run_dir: Path) -> bool:
    """Whether RUN/summary.json says the run completed (False where it is missing or unreadable)."""
    summary = Path(run_dir) / SUMMARY
    try:
        return summary.is_file() and json.loads(summary.read_text()).get("completed") is True
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return False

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
    RUN/curves.png, .svg  the learning curves (ppo_jax.io.plotting)
    RUN/eval.json       written by `ppo-jax eval` (removed when the run's policies are replaced)

A train command of several configurations writes a folder of run folders, one per configuration
(`sub_run_name`), beside their comparison. Every check raises RunFolderError (a ConfigError) with a
one-line message that names the folder and says what is allowed. Only the standard library is
imported at load time, so the CLI checks a folder before JAX is imported.

A new run never mixes with an older one: `check_out` refuses a folder that already holds a run
unless told to replace it, and refuses one holding anything a run does not write; `writing_run`
then writes a new run in place (a new or empty folder) or, replacing one, into a staging folder
beside it (`.NAME.new`) that takes the old folder's place whole when the run ends, so that a
process killed before then leaves the old run as it was.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import re
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from envs.registry import get_spec, make, spec_for_run
from ppo_jax.core.config import CHOICES_OF, ConfigError, PPOConfig

CONFIG = "config.json"
SUMMARY = "summary.json"
METRICS_NPZ = "metrics.npz"
METRICS_CSV = "metrics.csv"
POLICIES = "policies"
CHECKPOINTS = "checkpoints"
TENSORBOARD = "tensorboard"
EVAL = "eval.json"
CURVES = "curves.png"  # and curves.svg beside it
PARTS = "parts"  # a multi-process run's per-process results while it runs (ppo_jax.run.parts)
COMPARISON = ("comparison.json", "comparison.csv")  # beside the run folders of several configurations
# Every entry a train run writes in a run folder, or in the folder of several configurations'.
RUN_ENTRIES = frozenset(
    (CONFIG, SUMMARY, METRICS_NPZ, METRICS_CSV, POLICIES, CHECKPOINTS, TENSORBOARD, EVAL, PARTS, *COMPARISON)
    + (CURVES, "curves.svg")
)
# What ppo_jax.io.atomic leaves beside an entry while writing it (or after a kill mid-write).
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]+\.(tmp|old)(\.\w+)?$")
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
    from ppo_jax.io.atomic import jsonable  # deferred: numpy (this module is read before JAX and numpy are)

    # Through jsonable, as write_json stores it, so that the copy in each checkpoint compares equal to the file.
    return jsonable(
        {
            "version": CONFIG_VERSION,
            "env": env_name,
            # The class, so that a process that did not register env_name finds it (envs.registry.spec_for_run).
            "env_entry_point": get_spec(env_name).target,
            "env_params": dataclasses.asdict(env),
            "seeds": list(seeds),
            "ppo": config.to_dict(),
            "checkpoint_every": checkpoint_every,
            "keep_checkpoints": keep_checkpoints,
        }
    )


def write_config(run_dir: Path, recorded: dict[str, Any]) -> None:
    """Writes RUN/config.json (atomically; the folder is made if needed)."""
    from ppo_jax.io.atomic import write_json  # deferred: numpy (as above)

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
    from ppo_jax.core.distributions import make_family  # deferred: JAX (as above)

    try:
        env_name = recorded["env"]
        spec_for_run(env_name, recorded.get("env_entry_point"))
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


# ---- where a new run goes ----------------------------------------------------------------------------


def _is_run_entry(entry: Path) -> bool:
    match = _TEMPORARY.match(entry.name)
    return entry.name in RUN_ENTRIES or (match is not None and match.group("name") in RUN_ENTRIES)


def _is_sub_run(entry: Path) -> bool:
    """A run folder of one configuration of a several-configuration run: named as `sub_run_name`
    names them, with a config.json and nothing a run does not write. (A folder of runs named
    otherwise, such as runs/, is no one run: --overwrite must not replace it whole.)"""
    objectives, policies = ("|".join(CHOICES_OF[name]) for name in ("objective", "policy"))
    named = re.fullmatch(rf"({objectives})_({policies})(_\w+=[^/]+)*", entry.name)
    return bool(named) and entry.is_dir() and (entry / CONFIG).is_file() and all(map(_is_run_entry, entry.iterdir()))


def held_runs(out: Path) -> tuple[list[str], list[str]]:
    """(the runs `out` holds, and its entries that no train run writes); both empty for a missing
    or empty folder. A run is named by its folder and environment: "RUN/ (single-peak)", each of a
    folder of several configurations' runs "RUN/clip_softmax/ (discrete-bandit)"."""
    out = Path(out)
    if not out.is_dir():
        return [], []
    runs, foreign = [], []
    entries = sorted(out.iterdir())
    if (out / CONFIG).is_file():
        runs.append(f"{out}/ ({_env_of(out)})")
    for entry in entries:
        if _is_sub_run(entry):
            runs.append(f"{entry}/ ({_env_of(entry)})")
        elif not _is_run_entry(entry):
            foreign.append(entry.name + ("/" if entry.is_dir() else ""))
    if not runs and not foreign and entries:  # only a run's leftovers (a comparison, a kill mid-write)
        runs.append(f"{out}/ (a run's files: {', '.join(e.name for e in entries[:3])})")
    return runs, foreign


def _env_of(run_dir: Path) -> str:
    try:
        return str(json.loads((run_dir / CONFIG).read_text()).get("env", "?"))
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return "?"


def check_out(
    out: Path, overwrite: bool, flag: str = "--out ", overwrite_flag: str = "--overwrite", resume_hint: bool = True
) -> bool:
    """Whether a new run in `out` replaces an older one (then with `overwrite` only); raises
    RunFolderError for a file, for a folder holding a run without `overwrite`, and for a folder
    holding anything that no train run writes (never deleted, with `overwrite` neither). `flag`
    and `overwrite_flag` spell the arguments as the caller knows them (the CLI's, or save_run's);
    `resume_hint` names `ppo-jax train --resume` for a run that stopped with checkpoints."""
    out = Path(out)
    where = f"{flag}{str(out)!r}"
    try:
        if out.exists() and not out.is_dir():
            raise RunFolderError(f"{where} exists and is not a folder; allowed: a folder path")
        runs, foreign = held_runs(out)
        resumable = resume_hint and (out / CHECKPOINTS).is_dir() and not is_completed(out)
    except OSError as err:
        raise RunFolderError(f"{where} is not a usable path ({err.strerror or err}); allowed: a folder path") from None
    except ValueError as err:  # e.g. a NUL byte
        raise RunFolderError(f"{where} is not a usable path ({err}); allowed: a folder path") from None
    if foreign:
        raise RunFolderError(
            f"{where} holds files that no ppo-jax run writes ({_listed(foreign)}); allowed: a new or empty "
            f"folder, or a run folder (which {overwrite_flag} replaces whole)"
        )
    if runs and not overwrite:
        also = f", or ppo-jax train --resume {out} to continue it" if resumable else ""
        raise RunFolderError(
            f"{where} already holds a run: {_listed(runs)}; allowed: a new or empty folder, "
            f"or {overwrite_flag} to replace it whole{also}"
        )
    return bool(runs)


def _listed(names: list[str]) -> str:
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def staging_folder(out: Path) -> Path:
    """Where a run that replaces the one in `out` is written until it ends: `.NAME.new` beside `out`."""
    out = Path(out).absolute()
    return out.parent / f".{out.name}.new"


@contextlib.contextmanager
def writing_run(out: Path, replace: bool, flag: str = "--out ") -> Iterator[Path]:
    """Yields the folder to write a new run into. Not `replace`: `out` itself, made if needed (a new
    or empty folder: nothing older to mix with, and a run killed midway is resumable there).
    `replace`: `staging_folder(out)`, emptied first (of a run killed before it ended), which takes
    `out`'s place whole when the block ends (ppo_jax.io.atomic.replace_folder; also for a run that
    stopped early and wrote its results); an exception removes it and leaves `out` as it was."""
    from ppo_jax.io.atomic import replace_folder  # deferred: numpy (as above)

    out = Path(out)
    target = staging_folder(out) if replace else out
    try:
        if replace:
            shutil.rmtree(target, ignore_errors=True)
        target.mkdir(parents=True, exist_ok=not replace)
    except OSError as err:
        raise RunFolderError(
            f"{flag}{str(out)!r} cannot be created ({err.strerror or err}); allowed: a writable folder path"
        ) from None
    if not replace:
        yield out
        return
    try:
        yield target
    except BaseException:
        shutil.rmtree(target, ignore_errors=True)
        raise
    replace_folder(target, out)

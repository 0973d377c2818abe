"""Saved policies: every seed's final policy in a run folder's `policies/`, and loading them back as pure functions.

Layout (format `ppo-jax-policies`, version 1):

    RUN/policies/params.msgpack   flax.serialization msgpack of {"params", "obs_stats", "task"}, every
                                  leaf with a leading seeds axis (in the order of `seeds`):
                                  params     the network parameters ({"policy": ..., "value": ...})
                                  obs_stats  the observation normaliser {"count", "mean", "m2"}
                                  task       what the run drew once per seed (a bandit's arm means),
                                             so that the policy is evaluated on what it trained on
    RUN/policies/policy.json      format, version, env name and parameters, the full PPO config,
                                  seeds, iterations done, completed, ppo-jax and JAX versions, and
                                  the sha256 of params.msgpack

The folder is written under a temporary name beside it and renamed into place, so a reader sees a
whole `policies/` or none. A loaded file must match its checksum and the shapes that its config
builds, else it is refused (PolicyError, one line).

    act = ppo_jax.load_policy(RUN, seed=3)          # a Policy: act(obs, key, deterministic=True) -> action
    batch = ppo_jax.load_policies(RUN)              # every seed, leaves [seeds, ...]
    actions = jax.vmap(lambda p, o, k: p(o, k))(batch, obs, keys)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from envs.registry import get_spec, make, spec_for_run
from ppo_jax.core import acting
from ppo_jax.core import distributions as D
from ppo_jax.core.config import ConfigError, PPOConfig
from ppo_jax.core.environment import sample_task
from ppo_jax.core.networks import make_networks
from ppo_jax.core.normalization import RunningStats, init_stats
from ppo_jax.io import run_folder
from ppo_jax.io.atomic import atomic_folder, jsonable, write_synced

FORMAT_NAME = "ppo-jax-policies"
FORMAT_VERSION = 1
FOLDER = run_folder.POLICIES
PARAMS_FILE = "params.msgpack"
MANIFEST_FILE = "policy.json"


class PolicyError(run_folder.RunFolderError):
    """A run folder whose policies cannot be loaded; the message is one line."""


@struct.dataclass
class Policy:
    """A trained policy (one seed, or a batch with a leading seeds axis on every array leaf).

    A pytree: `jax.vmap` maps over a batch, `jax.jit` takes it as an argument. Calling it (or
    `act`) is pure: observation normalisation with the run's final statistics, the policy
    network, then the family's deterministic action (Gaussian/Beta mean, most probable bin or
    arm) or a sample, mapped to the environment's action space exactly as in training."""

    params: Any  # the network parameters: {"policy": ..., "value": ...}
    obs_stats: RunningStats
    task: Any  # the run's task (a bandit's arm means; () for MJX tasks)
    config: PPOConfig = struct.field(pytree_node=False)
    family: Any = struct.field(pytree_node=False)
    env_name: str = struct.field(pytree_node=False)
    env_params: tuple = struct.field(pytree_node=False)  # ((key, value), ...)
    seeds: tuple = struct.field(pytree_node=False)  # the seeds held, in order

    def act(self, obs: jax.Array, key: jax.Array | None = None, deterministic: bool = True) -> jax.Array:
        """The action for `obs` ([obs_size] or [..., obs_size]); `key` is needed only to sample
        (ValueError without one). Training's own pipeline: `ppo_jax.core.acting.act`."""
        policy_apply = make_networks(self.config, self.family).policy.apply
        return acting.act(
            self.config, self.family, policy_apply, self.params["policy"], self.obs_stats, obs, key, deterministic
        )

    __call__ = act

    def distribution(self, obs: jax.Array) -> dict[str, jax.Array]:
        """The family's parameters at `obs` (e.g. logits, or loc and log_scale)."""
        policy_apply = make_networks(self.config, self.family).policy.apply
        return acting.policy_distribution(self.config, policy_apply, self.params["policy"], self.obs_stats, obs)

    def make_env(self) -> Any:
        """The environment the policy was trained on (same parameters)."""
        return make(self.env_name, **dict(self.env_params))

    def seed(self, seed: int) -> Policy:
        """One seed of a batch."""
        if seed not in self.seeds:
            raise PolicyError(f"seed {seed} is not in this run; allowed: {_seed_list(self.seeds)}")
        i = self.seeds.index(seed)
        return jax.tree_util.tree_map(lambda x: x[i], self).replace(seeds=(seed,))


# ---- saving -------------------------------------------------------------------------------------


def task_of(state: Any) -> Any:
    """The task of every seed of a vmapped TrainState: that of its first env (all envs share it)."""
    return jax.tree_util.tree_map(lambda x: x[:, 0], state.env_state.task)


def save_policies(
    run_dir: Path,
    env_name: str,
    env: Any,
    config: PPOConfig,
    state: Any,
    seeds: Sequence[int],
    iterations_done: int,
    completed: bool,
) -> Path:
    """Writes RUN/policies/ from a vmapped TrainState (leading axis: seeds), replacing any older
    one whole; returns the folder."""
    run_dir = Path(run_dir)
    tree = {
        "params": state.params,
        "obs_stats": state.obs_stats._asdict(),
        "task": task_of(state),
    }
    payload = serialization.msgpack_serialize(serialization.to_state_dict(jax.device_get(tree)))
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "env": env_name,
        "env_entry_point": get_spec(env_name).target,  # as in config.json: see envs.registry.spec_for_run
        "env_params": dataclasses.asdict(env),
        "ppo": config.to_dict(),
        "seeds": [int(s) for s in seeds],
        "iterations_done": int(iterations_done),
        "completed": bool(completed),
        "files": {PARAMS_FILE: hashlib.sha256(payload).hexdigest()},
        "jax_version": jax.__version__,
    }
    with atomic_folder(run_dir, FOLDER) as tmp:
        write_synced(tmp / PARAMS_FILE, payload)
        write_synced(tmp / MANIFEST_FILE, json.dumps(jsonable(manifest), indent=2).encode())
    return run_dir / FOLDER


def save_run_policies(run_dir: Path, env_name: str, env: Any, config: PPOConfig, result: Any) -> Path | None:
    """What a train run saves when it ends: the policies of its final state (`ppo_jax.run.result.RunResult`),
    also for a run interrupted early (policy.json: "completed": false, "iterations_done"). None,
    and nothing written, for a run that diverged (its sick seeds hold NaNs; the last good state
    is its checkpoint) or when the state holds only this process's seeds (a multi-process run)."""
    if result.stop_reason == "diverged" or getattr(result, "state", None) is None:
        return None
    leading = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(result.state.params)}
    if leading != {len(result.seeds)}:
        return None
    return save_policies(run_dir, env_name, env, config, result.state, result.seeds, result.done, result.completed)


# ---- loading ------------------------------------------------------------------------------------


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """RUN/policies/policy.json, checked (format, version, fields); raises run_folder.RunFolderError
    where `run_dir` is not a folder, PolicyError (a RunFolderError) where its policies are missing or bad."""
    run_dir = Path(run_dir)
    run_folder.check_folder(run_dir)
    manifest_path = run_dir / FOLDER / MANIFEST_FILE
    try:
        has_manifest = manifest_path.is_file()
    except OSError as err:
        raise PolicyError(
            f"{str(manifest_path)!r} is unreadable ({err.strerror or err}); {run_folder.ALLOWED}"
        ) from None
    if not has_manifest:
        runs = run_folder.sub_runs(run_dir, f"{FOLDER}/{MANIFEST_FILE}")
        hint = (
            f" (it holds several runs: {', '.join(str(r) for r in runs)})"
            if runs
            else " (a run that diverged, or one stopped before its first chunk ended, has none)"
        )
        raise PolicyError(
            f"{str(run_dir)!r} has no saved policies ({FOLDER}/{MANIFEST_FILE}){hint}; {run_folder.ALLOWED}"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise PolicyError(
            f"{str(manifest_path)!r} is unreadable ({type(err).__name__}); allowed: a policies "
            "folder written by ppo-jax train"
        ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise PolicyError(
            f"{str(manifest_path)!r} is not a ppo-jax policies manifest; allowed: one written by ppo-jax train"
        )
    if manifest.get("format_version") != FORMAT_VERSION:
        raise PolicyError(
            f"{str(manifest_path)!r} has format version {manifest.get('format_version')!r}; "
            f"allowed: version {FORMAT_VERSION}"
        )
    seeds = manifest.get("seeds")
    if not (isinstance(seeds, list) and seeds and all(type(s) is int for s in seeds)):
        raise PolicyError(f"{str(manifest_path)!r}: seeds={seeds!r} is invalid; allowed: a list of integers")
    for key in ("env", "env_params", "ppo", "files"):
        if key not in manifest:
            raise PolicyError(f"{str(manifest_path)!r} lacks {key!r}; allowed: a manifest written by ppo-jax train")
    return manifest


def check_seed(manifest: dict[str, Any], seed: int, flag: str = "seed") -> None:
    """PolicyError unless `seed` is one of the run's; the message spells it `flag` (the CLI's `--seed`)."""
    if seed not in manifest["seeds"]:
        raise PolicyError(f"{flag} {seed} is not in this run; allowed: {_seed_list(manifest['seeds'])}")


def _seed_list(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 3:
        return f"{seeds[0]} .. {seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def rebuild(manifest: dict[str, Any]) -> tuple[Any, PPOConfig, Any]:
    """(env, config, family) that the manifest records; raises PolicyError."""
    try:
        spec_for_run(manifest["env"], manifest.get("env_entry_point"))
        env = make(manifest["env"], **manifest["env_params"])
        config = PPOConfig.from_dict(manifest["ppo"]).validate()
        family = D.make_family(config, env.action_space)
    except ConfigError as err:
        raise PolicyError(f"policies of {manifest['env']!r}: {err}") from None
    except (KeyError, TypeError, AttributeError, ValueError) as err:
        raise PolicyError(
            f"the policies manifest is not a ppo-jax one ({type(err).__name__}: {err}); "
            "allowed: one written by ppo-jax train"
        ) from None
    return env, config, family


def load_policies(run_dir: Path) -> Policy:
    """Every seed's policy of a run folder as one Policy whose array leaves have a leading seeds axis."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    env, config, family = rebuild(manifest)
    path = run_dir / FOLDER / PARAMS_FILE
    try:
        payload = path.read_bytes()
    except OSError as err:
        raise PolicyError(
            f"{str(path)!r} is unreadable ({err.strerror or err}); allowed: an intact policies folder"
        ) from None
    if hashlib.sha256(payload).hexdigest() != manifest["files"].get(PARAMS_FILE):
        raise PolicyError(
            f"{str(path)!r} does not match its checksum in {MANIFEST_FILE}; allowed: an intact "
            "policies folder (train again, or restore it)"
        )
    seeds = tuple(manifest["seeds"])
    template = _template(config, env, family, len(seeds))
    try:
        restored = serialization.from_state_dict(template, serialization.msgpack_restore(payload))
    except (ValueError, KeyError, TypeError) as err:
        raise PolicyError(
            f"{str(path)!r} does not hold the parameters its config builds ({err}); "
            "allowed: a policies folder written by ppo-jax train"
        ) from None
    for (where, want), got in zip(jax.tree_util.tree_leaves_with_path(template), jax.tree_util.tree_leaves(restored)):
        if np.shape(got) != want.shape or np.asarray(got).dtype != want.dtype:
            raise PolicyError(
                f"{str(path)!r}: {jax.tree_util.keystr(where)} has shape {np.shape(got)} "
                f"{np.asarray(got).dtype}; allowed: {want.shape} {want.dtype} (what its config builds)"
            )
    restored = jax.tree_util.tree_map(jnp.asarray, restored)
    return Policy(
        params=restored["params"],
        obs_stats=RunningStats(**restored["obs_stats"]),
        task=restored["task"],
        config=config,
        family=family,
        env_name=manifest["env"],
        env_params=tuple(sorted(manifest["env_params"].items())),
        seeds=seeds,
    )


def load_policy(run_dir: Path, seed: int | None = None) -> Policy:
    """One seed's policy (the run's first seed by default): `act = load_policy(RUN, seed=k)`,
    then `act(obs, key, deterministic=True)`."""
    manifest = read_manifest(run_dir)
    seed = manifest["seeds"][0] if seed is None else seed
    check_seed(manifest, seed)
    return load_policies(run_dir).seed(seed)


def _template(config: PPOConfig, env: Any, family: Any, seeds: int) -> dict[str, Any]:
    """Shapes and dtypes of the saved tree for `seeds` seeds, built from the config alone."""
    obs_size = env.observation_size
    key = jax.random.key(0)
    params = jax.eval_shape(lambda k: make_networks(config, family).init(k, obs_size), key)
    task = jax.eval_shape(lambda k: sample_task(env, k), key)
    one = {"params": params, "obs_stats": init_stats((obs_size,))._asdict(), "task": task}
    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((seeds,) + tuple(x.shape), x.dtype), one)

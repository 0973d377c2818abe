"""Checkpoints of a whole vmapped run (every seed's TrainState and the metrics so far) with orbax.

Layout of a run folder's `checkpoints/`:

    iter_00000040/            orbax's files (StandardCheckpointHandler, written by orbax into a
                              temporary folder and renamed into place when complete)
    iter_00000040/complete.json
                              written last, atomically: format version, iteration, chunk length,
                              the run's config.json, every state leaf's path/shape/dtype (PRNG keys
                              are stored as their raw key data and wrapped again on restore), the
                              metric shapes, and the sha256 of every orbax file.

A folder without `complete.json` (a save cut short by SIGKILL, or orbax's own temporary folder)
is never read, and the next save removes it. A folder whose files do not match the checksums in
its `complete.json` is refused rather than restored, so a damaged checkpoint can never continue
as a silently different run.

Only the standard library is imported at load time, so the CLI can check a run folder before
JAX is imported; JAX, NumPy and orbax are imported by the functions that save and restore.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ppo_jax.core.config import ConfigError

FORMAT_VERSION = 3  # of complete.json and the orbax tree beside it (config.json's is ppo_jax.io.run_folder's)
MARKER = "complete.json"
PREFIX = "iter_"
FORMAT_NAME = "ppo-jax-checkpoint"


class CheckpointError(ConfigError):
    """A checkpoint that cannot be resumed; the message is one line."""


def checkpoint_name(iteration: int) -> str:
    return f"{PREFIX}{iteration:08d}"


def _iteration_of(name: str) -> int | None:
    digits = name[len(PREFIX) :]
    return int(digits) if name.startswith(PREFIX) and digits.isdigit() else None


# ---- finding and checking (no JAX) ---------------------------------------------------------------


def complete_checkpoints(directory: Path) -> list[tuple[int, Path]]:
    """(iteration, folder) of every checkpoint that has its marker, oldest first (not yet verified)."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = []
    for entry in directory.iterdir():
        iteration = _iteration_of(entry.name)
        if iteration is not None and entry.is_dir() and (entry / MARKER).is_file():
            found.append((iteration, entry))
    return sorted(found)


def _file_digests(folder: Path) -> dict[str, str]:
    digests = {}
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        if path.is_file() and rel != MARKER and not path.name.startswith(f".{MARKER}."):
            h = hashlib.sha256()
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            digests[rel] = h.hexdigest()
    return digests


def read_manifest(folder: Path) -> dict[str, Any]:
    """The checkpoint's `complete.json`, checked against its own files; raises CheckpointError."""
    folder = Path(folder)
    try:
        manifest = json.loads((folder / MARKER).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(
            f"checkpoint {str(folder)!r} is corrupted ({MARKER} is unreadable: "
            f"{type(err).__name__}); allowed: an intact checkpoint "
            "(delete that folder to resume from an older one)"
        ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise CheckpointError(
            f"checkpoint {str(folder)!r} is corrupted ({MARKER} is not a ppo-jax "
            "checkpoint manifest); allowed: an intact checkpoint"
        )
    if manifest.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(folder)!r} has format version {manifest.get('format_version')!r}; "
            f"allowed: version {FORMAT_VERSION} (written by this ppo-jax)"
        )
    recorded = manifest.get("files")
    actual = _file_digests(folder)
    if not isinstance(recorded, dict) or not recorded:
        raise CheckpointError(
            f"checkpoint {str(folder)!r} is corrupted (no file checksums); allowed: an intact checkpoint"
        )
    for rel, digest in recorded.items():
        if actual.get(rel) != digest:
            what = "is missing" if rel not in actual else "does not match its checksum"
            raise CheckpointError(
                f"checkpoint {str(folder)!r} is corrupted ({rel} {what}); allowed: an intact "
                "checkpoint (delete that folder to resume from an older one)"
            )
    return manifest


def latest(directory: Path) -> tuple[Path, dict[str, Any]] | None:
    """The newest complete checkpoint in `directory` and its verified manifest, or None.

    Only the newest is considered: if it is damaged the run is refused (CheckpointError) instead
    of quietly going back to an older one, which the user may do by deleting the damaged folder."""
    found = complete_checkpoints(directory)
    if not found:
        return None
    iteration, folder = found[-1]
    manifest = read_manifest(folder)
    if manifest.get("iteration") != iteration:
        raise CheckpointError(
            f"checkpoint {str(folder)!r} is corrupted (its manifest says iteration "
            f"{manifest.get('iteration')!r}); allowed: an intact checkpoint"
        )
    return folder, manifest


def _remove(folder: Path) -> None:
    # The marker goes first, so a removal cut short leaves a folder that is never read as valid.
    marker = folder / MARKER
    if marker.exists():
        marker.unlink()
    shutil.rmtree(folder, ignore_errors=True)


def prune(directory: Path, keep: int) -> None:
    """Removes incomplete checkpoint folders and all but the newest `keep` complete ones."""
    directory = Path(directory)
    complete = {folder for _, folder in complete_checkpoints(directory)}
    for entry in directory.iterdir():
        if entry.name.startswith(PREFIX) and entry.is_dir() and entry not in complete:
            _remove(entry)
    for _, folder in complete_checkpoints(directory)[:-keep]:
        _remove(folder)


# ---- saving and restoring (JAX, orbax) -----------------------------------------------------------
# deferred: JAX, NumPy and orbax are imported in the functions below, so that the CLI can check a
# run folder's checkpoints (the section above) before JAX is imported (tests/test_cli.py).


def _is_key(x: Any) -> bool:
    import jax

    return jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _leaves(state: Any) -> tuple[list[str], list[Any], Any]:
    import jax

    with_paths, treedef = jax.tree_util.tree_flatten_with_path(state)
    names = [jax.tree_util.keystr(path, simple=True, separator="/") for path, _ in with_paths]
    return names, [leaf for _, leaf in with_paths], treedef


def _orbax():
    import orbax.checkpoint as ocp

    return ocp


def save(
    directory: Path,
    state: Any,
    metrics: Mapping[str, Any],
    *,
    iteration: int,
    chunk: int,
    run_config: Mapping[str, Any],
    keep: int = 3,
    extra: Callable[[], Mapping[str, Any]] | None = None,
) -> Path:
    """Writes `state` (any pytree of arrays, typed PRNG keys included) and `metrics` as the
    checkpoint of `iteration`, marks it complete, then prunes to the newest `keep`. `extra()`
    (JSON-able), asked once the arrays are written, is kept in the manifest under "extra" (the
    runner records the run's cost so far, this write's included)."""
    import jax
    import numpy as np

    from ppo_jax.io.atomic import atomic_write, jsonable

    ocp = _orbax()
    directory = Path(directory).absolute()
    directory.mkdir(parents=True, exist_ok=True)
    folder = directory / checkpoint_name(iteration)
    if folder.exists():  # an earlier save of this iteration that never completed, or a stale one
        _remove(folder)

    names, leaves, _ = _leaves(state)
    stored, records = [], []
    for name, leaf in zip(names, leaves):
        record = {"path": name, "dtype": str(leaf.dtype), "shape": list(leaf.shape)}
        if _is_key(leaf):
            record["key_impl"] = str(jax.random.key_impl(leaf))
            leaf = jax.random.key_data(leaf)
            record["data_dtype"] = str(leaf.dtype)
        records.append(record)
        if np.size(leaf) == 0:
            # orbax refuses zero-size arrays (MJX's empty contact buffers); the record alone rebuilds one.
            record["empty"] = True
            continue
        stored.append(leaf)
    metric_names = list(metrics)
    metric_arrays = [np.asarray(metrics[k]) for k in metric_names]
    tree = {"state": stored, "metrics": metric_arrays}

    with ocp.Checkpointer(ocp.StandardCheckpointHandler()) as checkpointer:
        checkpointer.save(folder, args=ocp.args.StandardSave(tree))

    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "iteration": int(iteration),
        "chunk": int(chunk),
        "run_config": run_config,
        "state": records,
        "metrics": [
            {"name": k, "dtype": str(a.dtype), "shape": list(a.shape)} for k, a in zip(metric_names, metric_arrays)
        ],
        "jax_version": jax.__version__,
        "extra": dict(extra() if extra is not None else {}),
        "files": _file_digests(folder),
    }
    atomic_write(folder / MARKER, lambda f: json.dump(jsonable(manifest), f, indent=1))
    _fsync_dir(directory)
    prune(directory, keep)
    return folder


def _fsync_dir(directory: Path) -> None:
    """Makes the renames into `directory` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _numpy_targets(records: list[dict[str, Any]]):
    import numpy as np

    return [np.empty(r["shape"], np.dtype(r.get("data_dtype", r["dtype"]))) for r in records if not r.get("empty")]


def _with_empty(records: list[dict[str, Any]], stored: list[Any]) -> list[Any]:
    """The stored arrays with the zero-size ones (recorded, not stored) put back in place."""
    import numpy as np

    values = iter(stored)
    return [
        np.empty(r["shape"], np.dtype(r.get("data_dtype", r["dtype"]))) if r.get("empty") else next(values)
        for r in records
    ]


def _restore_tree(folder: Path, manifest: Mapping[str, Any]) -> dict[str, list[Any]]:
    ocp = _orbax()
    target = {"state": _numpy_targets(manifest["state"]), "metrics": _numpy_targets(manifest["metrics"])}
    try:
        with ocp.Checkpointer(ocp.StandardCheckpointHandler()) as checkpointer:
            return checkpointer.restore(Path(folder).absolute(), args=ocp.args.StandardRestore(target))
    except Exception as err:  # checksums passed, so this is a format orbax itself rejects
        raise CheckpointError(
            f"checkpoint {str(folder)!r} cannot be read by orbax ({type(err).__name__}); allowed: an intact checkpoint"
        ) from None


def restore(folder: Path, manifest: Mapping[str, Any], template: Any) -> tuple[Any, dict[str, Any], int]:
    """(state, metrics so far, iteration) from a verified checkpoint.

    `template` is the run's state as abstract values (`jax.eval_shape` of the vmapped init): its
    leaf paths, shapes and dtypes must be the ones recorded, else CheckpointError."""
    import jax
    import jax.numpy as jnp

    names, leaves, treedef = _leaves(template)
    records = manifest["state"]
    if len(records) != len(leaves):
        raise CheckpointError(
            f"checkpoint {str(folder)!r} has {len(records)} state arrays, this run has "
            f"{len(leaves)}; allowed: a checkpoint written by this run's config"
        )
    for name, leaf, record in zip(names, leaves, records):
        if (record["path"], record["dtype"], record["shape"]) != (name, str(leaf.dtype), list(leaf.shape)):
            raise CheckpointError(
                f"checkpoint {str(folder)!r} stores {record['path']} {record['dtype']}{record['shape']} where this run "
                f"has {name} {leaf.dtype}{list(leaf.shape)}; allowed: a checkpoint written by this run's config"
            )

    tree = _restore_tree(folder, manifest)
    restored = []
    for leaf, record, value in zip(leaves, records, _with_empty(records, tree["state"])):
        if "key_impl" in record:
            restored.append(jax.random.wrap_key_data(jnp.asarray(value), impl=record["key_impl"]))
        else:
            restored.append(jnp.asarray(value, dtype=leaf.dtype))
    state = jax.tree_util.tree_unflatten(treedef, restored)
    metrics = {r["name"]: value for r, value in zip(manifest["metrics"], tree["metrics"])}
    return state, metrics, int(manifest["iteration"])


def load_arrays(folder: Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """({leaf path: array}, {metric: array}, manifest) of a checkpoint, as NumPy arrays (PRNG keys
    as their raw key data), without building the run: for inspection and comparison."""
    manifest = read_manifest(folder)
    tree = _restore_tree(folder, manifest)
    state = {r["path"]: v for r, v in zip(manifest["state"], _with_empty(manifest["state"], tree["state"]))}
    metrics = {r["name"]: v for r, v in zip(manifest["metrics"], tree["metrics"])}
    return state, metrics, manifest

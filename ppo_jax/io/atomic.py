"""Atomic writes: every file and folder a run leaves is written under a temporary name beside its
final one, synced, and renamed into place, so that a reader sees the whole old version or the whole
new one, never a half-written one (also after a kill or a crash mid-write).

    atomic_write(path, lambda f: f.write(text))            # a file from a writer callback
    with atomic_path(path) as tmp: tool.save(tmp)           # a file that a library writes by name
    with atomic_folder(parent, "policies") as tmp: ...      # a whole folder
    replace_folder(new, final)                              # a folder filled elsewhere, swapped in
    write_json(path, data)                                  # JSON of numpy-bearing data
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yields a temporary file name beside `path` that ends in the same suffix (ffmpeg picks the
    container by it); when the block ends without an error the file is made readable
    by everyone (as the umask allows) and renamed to `path`; on an error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: Path, write: Callable[[Any], None], binary: bool = False) -> None:
    """Calls `write(fileobj)` on a temporary file beside `path`, fsyncs it, then renames it to `path`."""
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def write_synced(path: Path, data: bytes) -> None:
    """Writes `data` to `path` and fsyncs it (for files inside an `atomic_folder`, which renames them
    into place all at once)."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.chmod(path, 0o666 & ~_UMASK)


@contextlib.contextmanager
def atomic_folder(parent: Path, name: str) -> Iterator[Path]:
    """Yields a temporary folder beside `parent/name` to fill; when the block ends without an
    error it takes the place of `parent/name` (two renames when one exists: a reader sees the old
    folder, then none, then the new one, never a mix); on an error it is removed."""
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_UMASK)
        replace_folder(tmp, parent / name)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_folder(new: Path, final: Path) -> None:
    """Moves the folder `new` to `final` (on one file system), replacing any folder there whole:
    two renames, so a reader sees the old folder, then none, then the new one, never a mix; the
    old one is then removed."""
    new, final = Path(new), Path(final)
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old", dir=final.parent))
        os.replace(final, old / final.name)
        os.replace(new, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(new, final)


def jsonable(x: Any) -> Any:
    """`x` with numpy arrays and scalars as plain lists and numbers, and NaN/Inf as None (JSON has
    neither; null says "no value")."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_json(path: Path, data: Any, indent: int = 2) -> None:
    atomic_write(path, lambda f: json.dump(jsonable(data), f, indent=indent, sort_keys=False))

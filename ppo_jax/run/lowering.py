"""Lowering and compiling a run's programs: to the same module in any process, or loaded as
another process compiled them.

JAX lowers one private function for all calls whose jaxprs are the same object, and whether two
calls get the same object depends on its trace caches (LRU, weakly keyed), so on everything the
process traced before. Two processes lowering one program can so make modules that differ in how
many private functions they hold: another computation, another persistent-cache key. Measured on
an H100 and an H200 (jax 0.11.2): hopper's appendix programs compiled in processes of their own
lowered to other modules in the run (a `cross` shared in one, a `remainder` in the other), so
the run missed the cache it had waited for. `Compiler(clean=True)` lowers each program from empty
trace caches, one at a time in the process, with the cyclic garbage collector paused (it drops
weakly keyed cache entries at times that depend on the process's history); the module then
depends only on the program. It is what compile processes and the run they serve use
(ppo_jax.study.precompile); elsewhere it is off, as clearing JAX's caches costs other code in the
process (a notebook's jitted functions) a retrace.

Even with its modules in the persistent cache, tracing and lowering a program holds its process
under Python's lock for much of its compile (on a GPU, most of an appendix program's: docs/mujoco.md).
So a compile process also writes each program it compiled to a folder (`Compiler(executables=DIR,
save=True)`, jax.experimental.serialize_executable), and the run loads it from there
(`Compiler(executables=DIR)`) without tracing, when the file was made for the same arguments (their
tree, shapes, dtypes and shardings), JAX and device; otherwise it compiles as usual. Not on a CPU:
there an executable loaded into a process that has compiled a similar program fails when called
(jax 0.10.2: "Function iota_concatenate_fusion not found"), so a CPU run finds its modules in the
persistent cache instead (as they lower alike, above).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import pickle
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.experimental import serialize_executable

from ppo_jax.io.atomic import atomic_write

# The trace caches are the process's, so lowering from empty ones excludes every other lowering
# in it for that time: a lock of the process, not of a run.
_CLEAN_LOWERING = threading.Lock()


@contextlib.contextmanager
def clean_traces() -> Iterator[None]:
    """JAX's trace caches emptied, the garbage collector paused, and no other clean lowering in
    the process, for the body's time."""
    with _CLEAN_LOWERING:
        collecting = gc.isenabled()
        gc.collect()
        jax.clear_caches()
        gc.disable()
        try:
            yield
        finally:
            if collecting:
                gc.enable()


@dataclasses.dataclass(frozen=True)
class Compiler:
    """`compiler(name, jitted, *args)`: `jitted.lower(*args).compile(options)`, lowered under
    `clean_traces()` when `clean`. XLA's compile itself runs outside the lock, so programs lowered
    one at a time still compile side by side. With `executables`, the program `name` is loaded from
    that folder when it holds one made for these arguments (`loaded` then names it), and with `save`
    it is written there once compiled. `load` (default: on any backend but the CPU's, see above)
    says whether programs are loaded from `executables`."""

    options: dict[str, Any] | None = None
    clean: bool = False
    executables: Path | None = None
    save: bool = False
    load: bool | None = None
    loaded: list[str] = dataclasses.field(default_factory=list)

    def __call__(self, name: str, jitted: Any, *args: Any) -> Any:
        path = None if self.executables is None else Path(self.executables) / f"{name}.xla"
        loads = self.load if self.load is not None else jax.default_backend() != "cpu"
        if path is not None and not self.save and loads:
            program = load_executable(path, args)
            if program is not None:
                self.loaded.append(name)
                return program
        if self.clean:
            with clean_traces():
                lowered = jitted.lower(*args)
        else:
            lowered = jitted.lower(*args)
        program = lowered.compile(self.options)
        if path is not None and self.save:
            save_executable(path, program, args)
        return program


def signature(args: Any) -> tuple:
    """What a compiled program is for: the arguments' tree and each leaf's shape, dtype and sharding
    (abstract or concrete alike), the JAX version and the devices'. The tree itself, not its text:
    MJX's nodes carry arrays in wrappers whose text is their address, another in every process,
    while they compare by value."""
    leaves, tree = jax.tree.flatten(args)
    shapes = tuple(
        (tuple(np.shape(x)), str(getattr(x, "dtype", type(x).__name__)), str(getattr(x, "sharding", None)))
        for x in leaves
    )
    devices = tuple(d.device_kind for d in jax.devices())
    return (jax.__version__, jax.default_backend(), devices, tree, shapes)


def save_executable(path: Path, program: Any, args: Any) -> None:
    """`program` (compiled for `args`) written to `path`, whole or not at all."""
    payload, in_tree, out_tree = serialize_executable.serialize(program)
    record = pickle.dumps((signature(args), payload, in_tree, out_tree))
    atomic_write(path, lambda f: f.write(record), binary=True)


def load_executable(path: Path, args: Any) -> Any | None:
    """The program at `path` if it was compiled for `args` (`signature`) and loads; else None."""
    try:
        made_for, payload, in_tree, out_tree = pickle.loads(path.read_bytes())
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError):
        return None
    if made_for != signature(args):
        return None
    try:
        return serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
    except Exception:  # an executable this runtime cannot load is compiled anew
        return None

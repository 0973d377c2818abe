"""Lowering and compiling a run's programs, optionally to the same module in any process.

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
(experiments.precompile); elsewhere it is off, as clearing JAX's caches costs other code in the
process (a notebook's jitted functions) a retrace.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import threading
from collections.abc import Iterator
from typing import Any

import jax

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
    """`compiler(jitted, *args)`: `jitted.lower(*args).compile(options)`, lowered under
    `clean_traces()` when `clean`. XLA's compile itself runs outside the lock, so programs lowered
    one at a time still compile side by side."""

    options: dict[str, Any] | None = None
    clean: bool = False

    def __call__(self, jitted: Any, *args: Any) -> Any:
        if self.clean:
            with clean_traces():
                lowered = jitted.lower(*args)
        else:
            lowered = jitted.lower(*args)
        return lowered.compile(self.options)

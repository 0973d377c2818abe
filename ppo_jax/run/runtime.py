"""The JAX runtime every computing command sets up first: CPU computations inline, the persistent
compilation cache, XLA's compiler options, and a one-line description of the devices.

`configure_runtime()` runs before the first computation (JAX reads these settings when it creates
its clients); `compiler_options()` is what every ahead-of-time `compile()` in the package passes.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

CACHE_MAX_BYTES = 8 << 30  # the persistent compilation cache's size limit (least recently used go first)


def configure_runtime() -> None:
    """What every command that computes sets before its first computation: CPU computations
    inline (run_cpu_computations_inline) and the persistent compilation cache."""
    run_cpu_computations_inline()
    enable_compilation_cache()


def enable_compilation_cache(path: str | os.PathLike | None = None) -> None:
    """JAX's persistent compilation cache, so that a repeated CLI run skips XLA compilation.

    `PPO_JAX_CACHE=0` turns it off; `PPO_JAX_CACHE=DIR` moves it."""
    setting = os.environ.get("PPO_JAX_CACHE", "")
    if setting == "0":
        return
    path = path or setting or Path.home() / ".cache" / "ppo-jax" / "xla"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    # JAX writes a cache entry in place (no rename), and only its size limit turns on the file lock
    # around reads and writes; without it a second process sharing the folder (a parallel sweep, a
    # test worker) can load an entry another one is still writing.
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    stamp_unstamped_cache_entries(Path(path))


def stamp_unstamped_cache_entries(path: Path) -> int:
    """Give every entry in the cache folder that lacks one its last-use stamp (its mtime); returns
    how many were stamped.

    With a size limit JAX keeps a `KEY-atime` file beside each `KEY-cache` and reads all of them
    before each write, so one entry without its stamp makes every later write fail (a warning per
    compile, and nothing cached): entries written without a limit (JAX's default) have none, and a
    process killed between the two writes leaves one without. Written by hand, after
    jax._src.lru_cache (8 bytes, little-endian nanoseconds), as JAX has no public repair."""
    stamped = 0
    try:
        entries = list(path.glob("*-cache"))
    except OSError:
        return 0
    for entry in entries:
        stamp = entry.with_name(entry.name[: -len("-cache")] + "-atime")
        try:
            if not stamp.exists():
                stamp.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
                stamped += 1
        except OSError:  # removed meanwhile by another process's eviction, or a read-only folder
            continue
    return stamped


def run_cpu_computations_inline() -> None:
    """XLA's CPU computations run in the calling thread rather than through async dispatch.

    A computation that never ends then shows where it is, inside `Execute` on the main thread,
    rather than behind a wait on another thread (ppo_jax.core.networks.init_one_at_a_time says why
    such a hang can arise). What it costs is the overlap of host work with the CPU computation,
    which these runs barely use. JAX reads it when it creates its CPU client, so this must run
    before the first computation; GPU runs are unaffected."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)


# The YNNPACK fusions XLA:CPU (jaxlib 0.10.2) makes by default, less its reductions: YNNPACK sums a
# reduction of 4096 elements or more in an order of its own, so that under vmap a run's sums (a
# batch mean, a softmax's normaliser) would round otherwise once enough runs share its program
# (the quick start's 60 runs and failure-discrete's 600 differed from iteration 1). XLA's own
# reductions give every run what it gets in a batch of any size (tests/test_train.py).
YNN_FUSIONS_KEPT = "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT,LIBRARY_FUSION_TYPE_INDIVIDUAL_CONVOLUTION"


def compiler_options() -> dict[str, Any] | None:
    """On the CPU: XLA's backend optimisation level 1, which compiles these programs about 40%
    faster than the default at the same run time (on the bandits), and reductions by XLA itself
    rather than YNNPACK (`YNN_FUSIONS_KEPT`: a run's result does not depend on how many runs
    share its program), where this XLA knows the option; elsewhere XLA's defaults."""
    if jax.default_backend() != "cpu":
        return None
    return {"xla_backend_optimization_level": 1, **_cpu_reduction_options()}


@functools.cache
def _cpu_reduction_options() -> dict[str, Any]:
    """`xla_cpu_experimental_ynn_fusion_type` set to `YNN_FUSIONS_KEPT`, if a one-line program
    compiles with it (an XLA that lacks the option, or the fusion types, refuses it)."""
    options = {"xla_cpu_experimental_ynn_fusion_type": YNN_FUSIONS_KEPT}
    try:
        jax.jit(jnp.negative).lower(jnp.zeros((), jnp.float32)).compile(options)
    except jax.errors.JaxRuntimeError:  # INVALID_ARGUMENT: an option or value this XLA does not know
        return {}
    return options


def device_description() -> str:
    """`platform:device kind xN` of the devices this process's JAX sees, N counting every process's."""
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)} x{jax.device_count()}"

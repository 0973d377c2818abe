"""Test-wide settings.

Each pytest-xdist worker gets a persistent compilation cache of its own (PPO_JAX_CACHE, inherited
by the notebook kernels and CLI subprocesses it starts), so that no two test processes ever read
and write one cache folder at once: runs on XLA's CPU runtime were seen to hang in
block_until_ready, every thread idle, beside other processes sharing the default folder. (The
library now also turns on JAX's file lock for the cache; see runner.enable_compilation_cache.)
pytest-timeout (`timeout` in pyproject.toml) turns any hang into a failure instead of a stalled CI.
"""

import os
import tempfile

if "PPO_JAX_CACHE" not in os.environ:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    os.environ["PPO_JAX_CACHE"] = tempfile.mkdtemp(prefix=f"ppo-jax-xla-{worker}-")

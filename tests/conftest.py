"""Test-wide settings.

Each pytest-xdist worker gets a persistent compilation cache of its own (PPO_JAX_CACHE, inherited
by the notebook kernels and CLI subprocesses it starts), so that no two test processes read and
write one cache folder at once (JAX writes cache entries in place; the library also turns on JAX's
file lock for the cache). The process that made a folder removes it when its session ends, so
repeated runs do not fill the temp directory. A PPO_JAX_CACHE set by the user is kept.
pytest-timeout (`timeout` in pyproject.toml) turns any hang into a failure.

The test processes also use that cache themselves and run XLA's CPU computations inline in the
calling thread (`configure_runtime`), as the CLI does: a program compiled by one test (or by a CLI
run inside it) is then loaded, not compiled, by the next test on that worker that needs it
(tests/test_mjx.py relies on this).
"""

import os
import shutil
import tempfile

import pytest

_OURS = "PPO_JAX_CACHE_BY_TESTS"  # marks a folder set here (the xdist controller runs this file too)
_MADE_HERE = None  # the folder this process made, removed in pytest_unconfigure
if "PPO_JAX_CACHE" not in os.environ or os.environ.get(_OURS):
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    _MADE_HERE = os.environ["PPO_JAX_CACHE"] = tempfile.mkdtemp(prefix=f"ppo-jax-xla-{worker}-")
    os.environ[_OURS] = "1"

from ppo_jax.run.runtime import configure_runtime  # noqa: E402

configure_runtime()

# The files that take longest on 2 cores (MJX compiles, notebooks, child processes), longest first.
# pytest-xdist's `--dist loadfile` hands files to workers in collection order once its own
# reordering (by the number of tests in a file, which put the few-test notebook files last) is off,
# so starting these first keeps a worker from picking up a two-minute file at the end.
SLOWEST_FIRST = (
    "test_mjx.py",
    "test_playground.py",
    "test_bench.py",
    "test_train.py",
    "test_packing.py",
    "test_experiments.py",
    "test_reward_landscapes.py",
    "test_checkpoint.py",
    "test_policies.py",
    "test_doc_examples.py",
    "test_sharding.py",
    "test_notebooks.py",
    "test_distributed.py",
    "test_cli.py",
    "test_registry.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole


@pytest.hookimpl(optionalhook=True)  # an xdist hook: pytest without xdist (-p no:xdist) must still run
def pytest_xdist_auto_num_workers(config):
    """`-n auto`: one worker more than the cores this process may use. The suite is XLA compiling
    nearly throughout, but each worker also waits (child processes and notebook kernels starting,
    results pulled to the host), and the extra worker fills those gaps."""
    return len(os.sched_getaffinity(0)) + 1 if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1) + 1


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # pytest-xdist's --loadscope-reorder, on by default
        config.option.loadscopereorder = False


def pytest_unconfigure(config):
    if _MADE_HERE is not None:
        shutil.rmtree(_MADE_HERE, ignore_errors=True)

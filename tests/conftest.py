"""Test-wide settings, applied before any test imports JAX (subprocesses inherit them).

XLA's CPU runtime can wedge in its multi-threaded Eigen pool while a vmapped result is awaited
(seen here twice in ~15 runs on a loaded 2-core machine, every thread idle; reported the same way
in PyAutoLabs/PyAutoFit#1530, where single-threaded Eigen avoided it). The tests run with
single-threaded Eigen so that CI cannot hang on it; pytest-timeout turns any other hang into a
failure instead of a stalled CI.
"""

import os

_FLAG = "--xla_cpu_multi_thread_eigen=false"
if _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

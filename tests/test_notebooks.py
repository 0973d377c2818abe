"""The notebooks run top to bottom in their quick mode (PPO_JAX_QUICK=1); a failing cell fails the test.

mjx_training (`ppo-jax experiment beta-vs-gaussian --quick`: a tiny inverted pendulum, both
policies) is run and checked in tests/test_mjx.py, beside the fixture that compiles its Beta program.
"""

from __future__ import annotations

import pytest
from run_notebook import execute


@pytest.mark.parametrize("name", ["failure_modes", "throughput"])
def test_notebook_runs(name, tmp_path):
    execute(name, tmp_path)

"""The quick MJX run of tests/test_mjx.py (tiny inverted pendulum, Beta, clip, 2 seeds), cache off,
with XLA:CPU's reductions in XLA's own loops (compiler_options() now) or in YNNPACK (its default):

    PPO_JAX_CACHE=0 PYTHONPATH=. python docs/results/determinism/mjx_cost.py XLA
    PPO_JAX_CACHE=0 PYTHONPATH=. python docs/results/determinism/mjx_cost.py YNNPACK
"""

import sys
import time

import envs
import ppo_jax.run.runner as runner
from experiments.mjx_sweep import QUICK_CONFIG, QUICK_ENV, QUICK_TASK
from ppo_jax.run import runtime

runtime.configure_runtime()
mode = sys.argv[1]
if mode == "YNNPACK":
    runner.compiler_options = lambda: {"xla_backend_optimization_level": 1}
env = envs.make(QUICK_TASK, **QUICK_ENV)
config = envs.get_spec(QUICK_TASK).default_config("paper").replace(policy="beta", objective="clip", **QUICK_CONFIG)
t = time.perf_counter()
r = runner.run_seeds(config, env, [0, 1])
timing = f"compile {r.compile_seconds:.1f} s run {r.run_seconds:.1f} s wall {time.perf_counter() - t:.1f} s"
print(mode, timing, "final return", r.metrics["episode_return"][:, -1], r.compile_breakdown)

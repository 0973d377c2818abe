"""Run time with XLA:CPU's reductions in YNNPACK (jaxlib 0.10.2's default) and in XLA's own loops
(compiler_options() now), alternating, medians of three: the quick start's packed program (60
runs), its objectives alone, failure-discrete's program (600 runs), single-peak Beta (10 seeds).

    PYTHONPATH=. python docs/results/determinism/cost.py
"""

import statistics

import envs
import ppo_jax
import ppo_jax.run.runner as runner
from experiments import registry
from ppo_jax.run import runtime
from ppo_jax.run.packed import run_packed
from ppo_jax.study.experiment import Options
from ppo_jax.study.runner import run_sweep

runtime.configure_runtime()
ours = runtime.compiler_options()
ynn = {"xla_backend_optimization_level": 1}
base = envs.get_spec("discrete-bandit").default_config()
objs = [base.replace(objective=o) for o in ("clip", "kl-forward", "kl-reverse")]
db = envs.make("discrete-bandit")
sp, spc = envs.make("single-peak"), envs.get_spec("single-peak").default_config().replace(policy="beta")
jobs = {
    "quick start, 3 objectives packed, 60 runs": lambda: run_packed(objs, db, [range(20)] * 3)[0].run_seconds,
    "clip alone, 60 runs": lambda: ppo_jax.run_seeds(objs[0], db, range(60)).run_seconds,
    "kl-forward alone, 60 runs": lambda: ppo_jax.run_seeds(objs[1], db, range(60)).run_seconds,
    "kl-reverse alone, 60 runs": lambda: ppo_jax.run_seeds(objs[2], db, range(60)).run_seconds,
    "failure-discrete, 600 runs": lambda: next(
        iter(
            run_sweep(
                registry.get("failure-discrete").plan(Options()), log=lambda line: None, workers=1
            ).timing.values()
        )
    )["run_seconds"],
    "single-peak Beta clip, 10 seeds": lambda: ppo_jax.run_seeds(spc, sp, range(10)).run_seconds,
}
times = {(j, m): [] for j in jobs for m in ("YNNPACK", "XLA")}
for _ in range(3):
    for mode, opts in (("YNNPACK", ynn), ("XLA", ours)):
        runner.compiler_options = lambda opts=opts: opts
        for j, f in jobs.items():
            times[(j, mode)].append(f())
for j in jobs:
    a, b = times[(j, "YNNPACK")], times[(j, "XLA")]
    ynn_s, xla_s = [round(x, 2) for x in a], [round(x, 2) for x in b]
    print(
        f"{j}: reductions in YNNPACK {statistics.median(a):.2f} s {ynn_s}, in XLA {statistics.median(b):.2f} s {xla_s}"
    )

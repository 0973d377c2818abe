"""Benchmarks of ppo-jax itself, not the paper's experiments: each module is `python -m experiments.benchmarks.NAME`.

`cli` (a whole command's wall time), `init` (where an MJX program's init goes), `shuffle` (the
per-epoch permutation), `gae_recursion` (the looped against the unrolled GAE), `solver_check` (the
MJX solver's caps against brax's settings: time per iteration and learning). docs/benchmarks.md
and docs/mujoco.md give their results.
"""

"""Test-wide settings.

pytest-timeout (`timeout` in pyproject.toml) turns a hung test into a failure instead of a stalled
CI: runs on XLA's CPU runtime were seen to hang here, rarely, in block_until_ready with every
thread idle (see experiments/sweep.py and ppo_jax/runner.py for what was changed around it).
"""

"""Environments behind one functional interface (`ppo_jax.core.environment`), looked up by name (`envs.registry`)."""

from envs.registry import ENVS, EnvSpec, get_spec, make, register

__all__ = ["ENVS", "EnvSpec", "get_spec", "make", "register"]

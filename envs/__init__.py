"""Environments behind one functional interface (`envs.base`), looked up by name (`envs.registry`)."""

from envs.registry import ENVS, EnvSpec, get_spec, make, register

__all__ = ["ENVS", "EnvSpec", "get_spec", "make", "register"]

"""Environments behind one functional interface (`envs.base`), looked up by CLI name (`envs.registry`)."""

from envs.registry import ENVS, get_spec, make

__all__ = ["ENVS", "get_spec", "make"]

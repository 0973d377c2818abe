"""Which configurations can share one compiled program, and the static choices such a program serves.

Runs that differ only in values that change no array shape of the state they share can run side
by side under `jax.vmap` in one program ("packed"): the floats of `Hyperparams` (SWEEPABLE), the
objective, the policy family, the reward-scaling scheme and advantage normalisation (PACKED, the
fields PPOConfig declares packed: ppo_jax.core.config). Each run carries its values as data
(`Hyperparams`); the program is built for the set of choices its runs use (`Packing`), and where a
set has one member the code is that choice's, fixed at trace time, exactly as for a lone
configuration. Where it has several families, every run holds the union
of their parameters (one torso, every family's heads) and acts, learns and is evaluated as its own
family (ppo_jax.core.distributions.Chosen). Everything else (network sizes, envs per seed, the run
length, a family's own options, ...) changes shapes or code and forces a program of its own.

`program_key(config)` is the one place that decides: configurations with equal keys pack.
`split_reasons(a, b)` names the fields that keep two configurations apart, for a run's plan.

This module imports no JAX: plans are made and printed before anything compiles.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from ppo_jax.core.config import CHOICES_OF, PACKED, PACKED_CHOICES, PPOConfig

# The floats of PACKED enter through Hyperparams in every program; the choices only cost a select
# where a program serves more than one of them.
_DEFAULTS = {name: getattr(PPOConfig(), name) for name in PACKED}


def _serves(setting: str) -> dataclasses.Field:
    """A field of Packing: the values of the packed choice `setting` that a program serves."""
    return dataclasses.field(metadata={"setting": setting})


@dataclasses.dataclass(frozen=True)
class Packing:
    """The choices one program serves, each in the order of its names (CHOICES_OF), so that equal
    sets trace equally."""

    objectives: tuple[str, ...] = _serves("objective")
    policies: tuple[str, ...] = _serves("policy")
    reward_scalings: tuple[str, ...] = _serves("reward_scaling")
    normalize_advantages: tuple[bool, ...] = _serves("normalize_advantages")

    @classmethod
    def of(cls, configs: Sequence[PPOConfig]) -> Packing:
        """The choices the `configs` (which must share a `program_key`) use."""
        served = {}
        for field in dataclasses.fields(cls):
            setting = field.metadata["setting"]
            used = {getattr(c, setting) for c in configs}
            served[field.name] = tuple(v for v in CHOICES_OF[setting] if v in used)
        return cls(**served)

    @property
    def packed(self) -> bool:
        """Whether the program selects between choices at run time (more than one of any kind)."""
        return max(len(getattr(self, f.name)) for f in dataclasses.fields(self)) > 1


# Packing names its sets for their readers (packing.objectives, ...); they must be the packed choices.
if sorted(f.metadata["setting"] for f in dataclasses.fields(Packing)) != sorted(PACKED_CHOICES):
    raise ImportError(f"Packing's fields do not serve the packed choices {', '.join(PACKED_CHOICES)}")


def program_key(config: PPOConfig) -> PPOConfig:
    """`config` with every PACKED field at PPOConfig's default: configurations with equal keys
    can run in one program."""
    return dataclasses.replace(config, **_DEFAULTS)


def split_reasons(a: PPOConfig, b: PPOConfig) -> list[str]:
    """The fields (not PACKED) in which `a` and `b` differ: why they need programs of their own."""
    ka, kb = program_key(a), program_key(b)
    return [f.name for f in dataclasses.fields(PPOConfig) if getattr(ka, f.name) != getattr(kb, f.name)]


def group(configs: Sequence[PPOConfig]) -> list[list[int]]:
    """Indices of `configs` grouped by program (first appearance order), each group's in order."""
    groups: dict[PPOConfig, list[int]] = {}
    for i, config in enumerate(configs):
        groups.setdefault(program_key(config), []).append(i)
    return list(groups.values())


def packed_fields(configs: Sequence[PPOConfig]) -> list[str]:
    """The PACKED fields in which `configs` (one program's) differ: what its runs carry as data."""
    return [f for f in PACKED if len({getattr(c, f) for c in configs}) > 1]


def describe(
    configs: Sequence[PPOConfig], groups: Sequence[Sequence[int]], names: Sequence[str] | None = None
) -> list[str]:
    """One line per program of a plan: its configurations (`names`, default objective/policy), and
    what packs or splits them."""
    names = names or [f"{c.objective}/{c.policy}" for c in configs]
    lines = []
    for n, members in enumerate(groups, 1):
        listed = ", ".join(names[i] for i in members)
        packed = packed_fields([configs[i] for i in members])
        how = f"packed: {', '.join(packed)} per run" if packed else "one configuration"
        lines.append(f"program {n} of {len(groups)}: {listed} ({how})")
    if len(groups) > 1:
        firsts = [configs[g[0]] for g in groups]
        apart = sorted({r for i, a in enumerate(firsts) for b in firsts[i + 1 :] for r in split_reasons(a, b)})
        lines.append(f"separate programs, as they differ in: {', '.join(apart)}")
    return lines

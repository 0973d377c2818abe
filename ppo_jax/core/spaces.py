"""Action spaces: a box of per-dimension bounds, or a finite set of n actions. Plain Python, no JAX."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Box:
    low: tuple[float, ...]
    high: tuple[float, ...]

    @property
    def shape(self) -> tuple[int]:
        return (len(self.low),)

    def __str__(self) -> str:
        if len(set(self.low)) == 1 and len(set(self.high)) == 1:
            return f"Box([{self.low[0]:g}, {self.high[0]:g}]^{len(self.low)})"
        return f"Box(low={list(self.low)}, high={list(self.high)})"


@dataclasses.dataclass(frozen=True)
class Discrete:
    n: int

    @property
    def shape(self) -> tuple[()]:
        return ()

    def __str__(self) -> str:
        return f"Discrete({self.n})"


def box_from_ctrlrange(model) -> Box:
    """The action box of a MuJoCo model (`mujoco.MjModel`): each actuator's control range, [-1, 1]
    for an actuator whose range is not limited (what MuJoCo itself then allows)."""
    ranges = [
        (float(lo), float(hi)) if limited else (-1.0, 1.0)
        for (lo, hi), limited in zip(model.actuator_ctrlrange, model.actuator_ctrllimited)
    ]
    return Box(tuple(r[0] for r in ranges), tuple(r[1] for r in ranges))

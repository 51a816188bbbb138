"""Grids of ``t_o`` values that experiments fly: their size limit, the step check and the oracle's grid."""

from __future__ import annotations

import math
import numbers

from impc_gym.core.schedule import T_O_RANGE

DEFAULT_ORACLE_STEP = 0.1
MAX_GRID_POINTS = 1000
"""Most ``t_o`` values of a grid (the oracle's, the fixed one, the landscape's): each is a flight per
scenario, and 1000 is a step of 0.0095 s over 0.5..10 s, finer than any reward can tell apart."""


def grid_intervals(step: float, option: str, span: tuple[float, float] = T_O_RANGE) -> int:
    """The intervals of a ``t_o`` grid of ``step`` over ``span``; ``ValueError`` naming ``option`` when
    the step is not a positive number or the grid would have more than :data:`MAX_GRID_POINTS` points."""
    if isinstance(step, bool) or not (isinstance(step, numbers.Real) and math.isfinite(step) and step > 0):
        raise ValueError(f"{option} must be a number > 0 s, got {step!r}")
    count = (span[1] - span[0]) / step
    if not count < MAX_GRID_POINTS:
        raise ValueError(f"{option} {step:g}: more than {MAX_GRID_POINTS} points over {span[0]:g}..{span[1]:g} s; "
                         f"the step must be at least {(span[1] - span[0]) / (MAX_GRID_POINTS - 1):.4g} s")
    return int(math.floor(count + 1e-9))


def oracle_grid(step: float, fixed: tuple[float, ...] | list[float]) -> list[float]:
    """The oracle's ``t_o`` grid: :data:`T_O_RANGE` in steps of ``step`` with the ``fixed`` grid added."""
    lo, hi = T_O_RANGE
    n = grid_intervals(step, "--oracle-step")
    grid = {round(lo + i * step, 10) for i in range(n + 1)} | {round(float(t), 10) for t in fixed}
    return sorted(grid)


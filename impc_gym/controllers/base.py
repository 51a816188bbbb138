"""The interface every controller shares with the closed-loop runner."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from impc_gym.plant import QuadrotorParams
from impc_gym.scenarios import Target


@dataclass
class SolverStats:
    """Counters a controller keeps over one flight (reset by :meth:`Controller.reset`)."""

    steps: int = 0
    failures: int = 0
    """Control steps whose optimisation failed (non-finite or an exception) and used the fallback."""
    unconverged: int = 0
    """Control steps whose solution was applied although the solver had not met its tolerance."""


class Controller(ABC):
    """A feedback law called once per control period.

    The runner calls :meth:`reset` at the start of a flight, then :meth:`compute` every
    ``control_dt`` seconds with the measured state. The controller keeps the previous input itself,
    so it can honour the rate limit ``|u_k - u_(k-1)| <= params.du_max``; every input it returns lies
    in ``[0, params.u_max]``.
    """

    name: str = "controller"

    def __init__(self, params: QuadrotorParams, control_dt: float):
        self.params = params
        self.control_dt = float(control_dt)
        self.stats = SolverStats()
        self.target: Target | None = None
        self.u_prev = params.hover_input()

    def reset(self, target: Target, u0: np.ndarray | None = None) -> None:
        """Start a flight toward ``target``; ``u0`` is the input in force before it (hover by default)."""
        self.target = target
        self.u_prev = self.params.hover_input() if u0 is None else np.asarray(u0, float).copy()
        self.stats = SolverStats()

    @abstractmethod
    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        """Input (4 squared rotor speeds) to hold over ``[t, t + control_dt)`` for measured state ``x``."""

    def rate_limited_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-rotor bounds for the next input: the box ``[0, u_max]`` met with the rate limit."""
        p = self.params
        return np.maximum(0.0, self.u_prev - p.du_max), np.minimum(p.u_max, self.u_prev + p.du_max)

    @property
    def t_o(self) -> float | None:
        """The IMPC time parameter, or ``None`` for controllers without one."""
        return None

"""The interface every controller shares with the closed-loop runner."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from impc_gym.core.plant import QuadrotorParams
from impc_gym.core.scenarios import Target

Built = TypeVar("Built")


def cached(store: dict, key: Hashable, build: Callable[[], Built]) -> Built:
    """``store[key]``, set to ``build()`` the first time it is asked for: the one way the controllers
    keep what they compile or formulate per structure (a process builds each once, however many
    controllers of that structure it makes).

    Args:
        store: the cache (a class's dict, shared by its instances, or an instance's own).
        key: what the value is built from (the structure, the plant, the evaluation mode).
        build: builds the value when it is not in ``store``.
    """
    if key not in store:
        store[key] = build()
    return store[key]


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every entry of ``arrays`` is finite: NaN and inf propagate through the sum. Summed as
    lists, since NumPy's reductions cost a microsecond each on arrays this small, once per control step.

    Args:
        arrays: 1-D arrays (a solver's decisions, an input, an estimate).
    """
    return math.isfinite(sum(sum(array.tolist()) for array in arrays))


@dataclass
class SolverStats:
    """Counters a controller keeps over one flight (reset by :meth:`Controller.reset`)."""

    steps: int = 0
    failures: int = 0
    """Control steps whose optimisation failed (non-finite or an exception) and used the fallback."""
    unconverged: int = 0
    """Control steps whose solution was applied although the solver had not met its tolerance."""
    restarts: int = 0
    """Control steps whose solve stalled and was solved again from other starts (the cascade's
    attitude MPC, where its Euler-angle model is singular)."""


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
        """Start a flight toward ``target``; ``u0`` is the input in force before it (hover by default).

        ``target`` is what the flight lets the controller know (:func:`impc_gym.core.prediction.known_target`):
        the target itself, or a :class:`~impc_gym.core.prediction.MeasuredTarget`; a controller reads either
        through :func:`impc_gym.core.prediction.target_table`.
        """
        self.target = target
        self.u_prev = self.params.hover_input() if u0 is None else np.asarray(u0, float).copy()
        self.stats = SolverStats()

    def prepare(self) -> None:
        """Load (or compile, once per structure) every compiled function a flight of this controller
        calls, now rather than at the flight's first steps: a command can compile the structures it
        will fly in the background while it flies others. Controllers that build theirs when
        constructed have nothing left to do."""
        return None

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


class EstimatingIMPC(Controller):
    """What the cascade and the full-state NMPC share: the IMPC time parameter ``t_o`` (active when
    ``q_i > 0``), settable between or during flights, and the packed force and mass-scale estimate
    (:mod:`impc_gym.controllers.observer`) kept in ``_estimate``. Subclasses set ``_t_o``, ``_q_i``
    and ``_estimate``."""

    _t_o: float
    _q_i: float
    _estimate: np.ndarray

    @property
    def t_o(self) -> float | None:
        """The IMPC time parameter (``None`` for the standard controller, whose ``q_i`` is 0)."""
        return self._t_o if self._q_i > 0 else None

    @t_o.setter
    def t_o(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and 0.0 <= value <= 100.0):
            raise ValueError(f"t_o must be a finite number in [0, 100] s, got {value!r}")
        self._t_o = value

    @property
    def force_estimate(self) -> np.ndarray:
        """The observer's current estimate of the external force, N."""
        return self._estimate[0:3].copy()

    @property
    def mass_scale_estimate(self) -> float:
        """The observer's current estimate of the mass scale (1 without ``mass_estimate``)."""
        return float(self._estimate[3])

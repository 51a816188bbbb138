"""The cascade with its *same* optimisation problems solved by IPOPT: the fast solver's yardstick.

:class:`ReferenceCascadeMPC` shares everything with :class:`~impc_gym.controllers.cascade.controller.CascadeMPC`
(the packed inputs, the residual functions, the bounds, the reference exchange, the mixer, the
observer) except the solver: each sub-problem is solved by IPOPT
(:class:`~impc_gym.controllers.ipopt.IpoptSubProblem`) at every step, warm-started like the fast
solver. It is the yardstick for the fast projected Gauss-Newton solver (tests and
``benchmarks/bench.py``), not something to fly with: it is orders of magnitude slower. An IPOPT
failure never raises: the last iterate is used if finite, and the step counts as a failure.
"""

from __future__ import annotations

import copy

import numpy as np

from impc_gym.controllers.cascade.attitude_loop import InnerSolve
from impc_gym.controllers.cascade.controller import CascadeMPC
from impc_gym.controllers.cascade.settings import MPCSettings
from impc_gym.controllers.ipopt import IpoptSubProblem
from impc_gym.core.plant import QuadrotorParams


class ReferenceCascadeMPC(CascadeMPC):
    """The cascade with every sub-problem solved by IPOPT (see the module docstring)."""

    def __init__(self, params: QuadrotorParams | None = None, settings: MPCSettings | None = None):
        super().__init__(params, settings)
        self.name = f"{self.name}_ipopt"

    def _make_solvers(self) -> dict:
        return {name: IpoptSubProblem(getattr(self.problems, name)) for name in ("position", "altitude", "attitude")}

    def _fused_step(self, which: str):
        raise TypeError("the IPOPT reference runs between the compiled setups, from Python; it has no fused step")

    def _inner_buffer(self) -> np.ndarray:
        return np.zeros(self.problems.inner_layout.size)

    def _solve_outer(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        fn = self._functions
        n_pos = self.problems.n_dec["position"]
        par, lo, hi = fn["position_setup"](z)
        warm = self._shifted_warm_start()
        d_pos, step_pos = self.solvers["position"].solve(par, lo, hi, warm[:n_pos])
        par, lo, hi = fn["altitude_setup"](z, d_pos)
        d_alt, step_alt = self.solvers["altitude"].solve(par, lo, hi, warm[n_pos:])
        return np.concatenate([d_pos, d_alt]), max(step_pos, step_alt)

    def _solve_inner(self, z: np.ndarray, warm: np.ndarray | None = None) -> InnerSolve:
        fn = self._functions
        par, lo, hi, collective, feedforward, estimate = fn["inner_setup"](z)
        d_att, step = self.solvers["attitude"].solve(par, lo, hi, self._warm_attitude if warm is None else warm)
        (u,) = fn["mix"](self.u_prev, collective, feedforward + d_att[:3])
        return InnerSolve(*(np.asarray(a, float).ravel() for a in (u, d_att)), step, np.asarray(estimate, float).ravel(),
                          float(self.problems.attitude.cost(d_att, par)), *(np.asarray(a, float).ravel() for a in (lo, hi)))

    @property
    def ipopt_failures(self) -> int:
        return sum(s.failures for s in self.solvers.values())


CASCADE_MEMORY = ("u_prev", "_warm_outer", "_warm_attitude", "_held", "_estimate", "_x_prev", "_calls")
"""Everything a cascade carries from one control step to the next."""


def max_input_difference(fast: CascadeMPC, reference: ReferenceCascadeMPC, log) -> float:
    """Largest ``|u_fast - u_ipopt| / u_max`` along the reference's flight ``log`` when the fast solver
    is handed the reference's memory at every control step: the solvers' disagreement on the very same
    problems, without the closed loops drifting apart.

    Args:
        fast: the compiled cascade.
        reference: the IPOPT cascade with the same settings that flew ``log``.
        log: the reference's :class:`~impc_gym.simulation.flight.FlightLog`.
    """
    reference.reset(log.scenario.target)
    fast.reset(log.scenario.target)
    worst = 0.0
    for t, x in zip(log.control_times, log.states[:: round(fast.control_dt / (log.times[1] - log.times[0]))]):
        for name in CASCADE_MEMORY:
            setattr(fast, name, copy.copy(getattr(reference, name)))
        worst = max(worst, float(np.abs(fast.compute(t, x) - reference.compute(t, x)).max()))
    return worst / fast.params.u_max

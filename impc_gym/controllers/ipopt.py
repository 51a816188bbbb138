"""IPOPT on the fast solver's own problems: the yardstick both MPC families are checked against.

A :class:`~impc_gym.controllers.solver.SubProblem` ``min |r(d, p)|^2 + phi(d, p), lo <= d <= hi`` becomes a
CasADi ``Opti`` problem, built once with ``p``, ``lo`` and ``hi`` as parameters and solved by IPOPT
with tight tolerances, so any disagreement with the fast solver is the fast solver's. An IPOPT
failure never raises: the last iterate is used, and the failure is counted.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from impc_gym.controllers.solver import SubProblem

IPOPT_OPTIONS = {"ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-10, "ipopt.print_level": 0, "print_time": False,
                 "ipopt.max_iter": 500, "ipopt.sb": "yes"}


class IpoptSubProblem:
    """The sub-problem's cost (``|r(d, p)|^2`` plus its penalty) over ``lo <= d <= hi`` as an ``Opti``
    problem built once.

    Args:
        problem: the problem the fast solver solves.
    """

    def __init__(self, problem: SubProblem):
        n = problem.residual.size1_in(0)
        opti = ca.Opti()
        self.d = opti.variable(n)
        self.p = opti.parameter(problem.residual.size1_in(1))
        self.lo = opti.parameter(n)
        self.hi = opti.parameter(n)
        opti.minimize(problem.cost(self.d, self.p))
        opti.subject_to(opti.bounded(self.lo, self.d, self.hi))
        opti.solver("ipopt", IPOPT_OPTIONS)
        self.opti = opti
        self.failures = 0

    def solve(self, par, lo, hi, warm) -> tuple[np.ndarray, float]:
        """The solution and a last-step measure of 0 (IPOPT converged) or inf (it did not).

        Args:
            par: the problem's parameter.
            lo, hi: the decisions' bounds.
            warm: the starting point (clipped into the bounds).
        """
        opti = self.opti
        opti.set_value(self.p, par)
        opti.set_value(self.lo, lo)
        opti.set_value(self.hi, hi)
        opti.set_initial(self.d, np.clip(warm, lo, hi))
        try:
            return np.atleast_1d(np.asarray(opti.solve().value(self.d), float)).ravel(), 0.0
        except RuntimeError:
            self.failures += 1
            return np.atleast_1d(np.asarray(opti.debug.value(self.d), float)).ravel(), float("inf")

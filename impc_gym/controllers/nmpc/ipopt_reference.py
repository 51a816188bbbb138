"""The full-state NMPC with each control step's problem solved by IPOPT: the real-time iteration's
yardstick (``benchmarks/bench_nmpc.py`` and the tests compare the two closed loops)."""

from __future__ import annotations

import numpy as np

from impc_gym.controllers.ipopt import IpoptSubProblem
from impc_gym.controllers.nmpc.controller import NMPC
from impc_gym.controllers.nmpc.settings import NMPCSettings
from impc_gym.core.plant import QuadrotorParams


class ReferenceNMPC(NMPC):
    """The NMPC with each control step's problem solved by IPOPT to convergence (tolerance 1e-12), from
    the same shifted warm start: the yardstick for the real-time iteration, orders of magnitude
    slower. An IPOPT failure never raises: its last iterate is used if finite, and
    :attr:`ipopt_failures` counts it."""

    def __init__(self, params: QuadrotorParams | None = None, settings: NMPCSettings | None = None):
        super().__init__(params, settings)
        self.name = f"{self.name}_ipopt"
        self._ipopt = IpoptSubProblem(self.problem.problem)

    def _solve(self, z: np.ndarray, warm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        par, lo, hi, estimate = self._setup()(z)
        plan, _ = self._ipopt.solve(par, lo, hi, warm)
        return plan, estimate

    @property
    def ipopt_failures(self) -> int:
        return self._ipopt.failures

"""Estimate of the external force ``F_e`` of the paper's model (eq. 3).

The paper's MPC takes the external force as known at the start of each horizon
(``F_e,0 = F_e(t_0)``) and holds it constant over the horizon. On our plant the true force (wind)
and the mass mismatch are unknown to the controllers, so every controller (LQR, MPC and IMPC alike)
estimates one lumped force from the measured velocity: each control step it predicts the current
velocity from the previous state and input with the nominal model and the current estimate, and
moves the estimate toward the force that explains the prediction error. Without it, no controller
can hold the paper's 1 cm tolerance on a scenario with wind or a wrong mass.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from impc_gym.codegen import compiled
from impc_gym.plant import Plant, QuadrotorParams, casadi_integrator

FORCE_LIMIT = 5.0
"""Bound on each component of the estimate, N: keeps a crash transient from winding it up."""


def force_update(params: QuadrotorParams, control_dt: float, gain: float, x, x_prev, u_prev, force, observe):
    """CasADi expression of the updated force estimate.

    ``x_prev`` and ``u_prev`` are the state and input of the previous control step, ``x`` the state
    measured now; ``observe`` is 0 on the first step of a flight (nothing to compare yet), else 1.
    """
    substeps = max(1, round(control_dt / Plant.MAX_DT))
    predict = casadi_integrator(params, control_dt / substeps, substeps)
    predicted = predict(x_prev, u_prev, 1.0, force)[:, -1]
    update = force + observe * (gain * params.mass / control_dt) * (x[6:9] - predicted[6:9])
    return ca.fmin(ca.fmax(update, -FORCE_LIMIT), FORCE_LIMIT)


def check_gain(gain: float) -> float:
    if not (isinstance(gain, (int, float)) and math.isfinite(gain) and 0.0 <= gain <= 1.0):
        raise ValueError(f"observer gain must be in [0, 1], got {gain!r}")
    return float(gain)


class ForceObserver:
    """Lumped external-force estimate (N) from one-step velocity prediction errors.

    Args:
        params: the controller's (nominal) parameters.
        control_dt: time between two updates, s.
        gain: share of the observed force error taken each step, in [0, 1]; 0 disables the estimate.
    """

    def __init__(self, params: QuadrotorParams, control_dt: float, gain: float = 0.3):
        self.gain = check_gain(gain)
        x, x_prev = ca.SX.sym("x", 12), ca.SX.sym("x_prev", 12)
        u_prev, force, observe = ca.SX.sym("u_prev", 4), ca.SX.sym("force", 3), ca.SX.sym("observe")
        expr = force_update(params, control_dt, self.gain, x, x_prev, u_prev, force, observe)
        self._update = compiled(ca.Function("force_observer", [x, x_prev, u_prev, force, observe], [expr]))
        self.reset()

    def reset(self) -> None:
        self.force = np.zeros(3)
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def update(self, x: np.ndarray) -> np.ndarray:
        """Take the state measured now and return the force estimate."""
        if self.gain > 0 and self._last is not None:
            (update,) = self._update(x, self._last[0], self._last[1], self.force, 1.0)
            if np.isfinite(update).all():
                self.force = update
        return self.force

    def record(self, x: np.ndarray, u: np.ndarray) -> None:
        """Remember the state and the input applied from it, for the next :meth:`update`."""
        self._last = (x, u)

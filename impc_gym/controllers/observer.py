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

import numpy as np

from impc_gym.plant import Plant, QuadrotorParams


class ForceObserver:
    """Lumped external-force estimate (N) from one-step velocity prediction errors.

    Args:
        params: the controller's (nominal) parameters.
        control_dt: time between two updates, s.
        gain: share of the observed force error taken each step, in [0, 1]; 0 disables the estimate.
        limit: bound on each component of the estimate, N (keeps a crash transient from winding it up).
    """

    def __init__(self, params: QuadrotorParams, control_dt: float, gain: float = 0.3, limit: float = 5.0):
        if not (math.isfinite(gain) and 0.0 <= gain <= 1.0):
            raise ValueError(f"observer gain must be in [0, 1], got {gain!r}")
        self.params = params
        self.control_dt = control_dt
        self.gain = gain
        self.limit = limit
        substeps = max(1, round(control_dt / Plant.MAX_DT))
        self._model = Plant(params, control_dt / substeps, substeps)
        self.force = np.zeros(3)
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self.force = np.zeros(3)
        self._last = None

    def update(self, x: np.ndarray) -> np.ndarray:
        """Take the state measured now and return the force estimate."""
        if self.gain > 0 and self._last is not None and np.all(np.isfinite(x)):
            x_prev, u_prev = self._last
            self._model.wind = self.force
            predicted = self._model.advance(x_prev, u_prev)[-1]
            error = self.params.mass * (x[6:9] - predicted[6:9]) / self.control_dt
            if np.all(np.isfinite(error)):
                self.force = np.clip(self.force + self.gain * error, -self.limit, self.limit)
        return self.force

    def record(self, x: np.ndarray, u: np.ndarray) -> None:
        """Remember the state and the input applied from it, for the next :meth:`update`."""
        self._last = (np.array(x, float), np.array(u, float))

"""Estimates of the external force ``F_e`` of the paper's model (eq. 3) and of the mass.

The paper's MPC takes the external force as known at the start of each horizon
(``F_e,0 = F_e(t_0)``) and holds it constant over the horizon. On our plant the true force (wind)
and the mass mismatch are unknown to the controllers, so every controller (LQR, MPC and IMPC alike)
estimates one lumped force from the measured velocity: each control step it predicts the current
velocity from the previous state and input with the nominal model and the current estimate, and
moves the estimate toward the force that explains the prediction error. Without it, no controller
can hold the paper's 1 cm tolerance on a scenario with wind or a wrong mass.

A lumped force cannot stand for a wrong mass for long: the force that a mass error makes is along
the thrust, which turns with the tilt, so on a circle the estimate chases a rotating vector and the
prediction over the horizon is biased. :func:`force_and_mass_update` therefore estimates the force
and the mass scale together with an extended Kalman filter on the same one-step velocity prediction
(parameters ``[F_x, F_y, F_z, mass_scale]`` as random walks): the plant's own equations are its
model class, so constant wind and mass are estimated without bias once the flight has tilted the
thrust (at hover the vertical force and the mass are told apart by the prior only).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from impc_gym.core.codegen import compiled
from impc_gym.core.plant import Plant, QuadrotorParams, casadi_integrator

FORCE_LIMIT = 5.0
"""Bound on each component of the estimate, N: keeps a crash transient from winding it up."""


class Transition(NamedTuple):
    """The last control step, which the observer learns from (numbers or CasADi symbols)."""

    state: Any
    """The state measured now."""
    previous_state: Any
    """The state measured a control step before."""
    previous_input: Any
    """The input held in between."""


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


MASS_SCALE_LIMITS = (0.5, 2.0)
"""Bounds of the mass-scale estimate: the range a scenario's ``mass_scale`` may take."""

ESTIMATE_SIZE = 20
"""Length of the packed estimate ``[force (3), mass_scale, covariance (4 x 4, column-major)]``."""

INITIAL_STD = (0.5, 0.5, 0.5, 0.2)
"""Prior standard deviations of the force components (N) and of the mass scale: what a scenario's
wind (|F| <= 0.3 N by default) and mass mismatch (0.8-1.2) span, so the first tilts identify both."""

RANDOM_WALK_STD = (1e-3, 1e-3, 1e-3, 1e-4)
"""Per-step drift allowed to the force (N) and the mass scale: the filter keeps following slow changes
(forgetting over ~1e3 steps) instead of freezing once it has converged."""

VELOCITY_STD = 1e-3
"""Standard deviation of the one-step velocity prediction error, m/s: sets the gain against the prior."""


def initial_estimate() -> np.ndarray:
    """The packed estimate at the start of a flight: no force, nominal mass, the prior covariance."""
    return np.concatenate([np.zeros(3), [1.0], np.diag(np.square(INITIAL_STD)).ravel(order="F")])


def force_and_mass_update(params: QuadrotorParams, control_dt: float, x, x_prev, u_prev, estimate, observe):
    """CasADi expression of the updated packed estimate (see :data:`ESTIMATE_SIZE`): one extended
    Kalman filter step on the velocity measured now against the one predicted from ``x_prev`` and
    ``u_prev`` with the current force and mass-scale estimate. ``observe`` = 0 on the first step of a
    flight leaves the estimate as it is."""
    substeps = max(1, round(control_dt / Plant.MAX_DT))
    predict = casadi_integrator(params, control_dt / substeps, substeps)
    theta = estimate[0:4]
    covariance = ca.reshape(estimate[4:20], 4, 4) + ca.diag(ca.DM(np.square(RANDOM_WALK_STD)))
    x_sym, u_sym, theta_sym = ca.SX.sym("x", 12), ca.SX.sym("u", 4), ca.SX.sym("theta", 4)
    predicted = predict(x_sym, u_sym, theta_sym[3], theta_sym[0:3])[6:9, -1]
    model = ca.Function("velocity_prediction", [x_sym, u_sym, theta_sym],
                        [predicted, ca.jacobian(predicted, theta_sym)])
    velocity, sensitivity = model(x_prev, u_prev, theta)
    innovation_cov = sensitivity @ covariance @ sensitivity.T + VELOCITY_STD**2 * ca.DM.eye(3)
    gain = covariance @ sensitivity.T @ ca.inv(innovation_cov)
    updated = theta + gain @ (x[6:9] - velocity)
    updated_cov = (ca.DM.eye(4) - gain @ sensitivity) @ covariance
    updated_cov = (updated_cov + updated_cov.T) / 2
    updated = ca.vertcat(ca.fmin(ca.fmax(updated[0:3], -FORCE_LIMIT), FORCE_LIMIT),
                         ca.fmin(ca.fmax(updated[3], MASS_SCALE_LIMITS[0]), MASS_SCALE_LIMITS[1]))
    new = ca.vertcat(updated, ca.reshape(updated_cov, 16, 1))
    return observe * new + (1 - observe) * estimate


def estimate_update(params: QuadrotorParams, control_dt: float, gain: float, mass_estimate: bool,
                    transition: Transition, estimate, observe):
    """The packed estimate updated by the force-and-mass filter, or (``mass_estimate`` off) by the
    lumped force estimate with ``gain``, the mass scale held at 1, from the last ``transition``;
    ``observe`` is 0 on a flight's first step (nothing to compare yet), else 1."""
    x, x_prev, u_prev = transition
    if mass_estimate:
        return force_and_mass_update(params, control_dt, x, x_prev, u_prev, estimate, observe)
    force = force_update(params, control_dt, gain, x, x_prev, u_prev, estimate[0:3], observe)
    return ca.vertcat(force, estimate[3:])


def check_gain(gain: float) -> float:
    if not (isinstance(gain, (int, float)) and math.isfinite(gain) and 0.0 <= gain <= 1.0):
        raise ValueError(f"observer gain must be in [0, 1], got {gain!r}")
    return float(gain)


class ForceObserver:
    """External-force (N) and, with ``mass_estimate``, mass-scale estimate from one-step velocity
    prediction errors, for controllers that run in Python (the cascade fuses the same update into its
    compiled step).

    Args:
        params: the controller's (nominal) parameters.
        control_dt: time between two updates, s.
        gain: share of the observed force error taken each step, in [0, 1], without ``mass_estimate``;
            0 disables that estimate.
        mass_estimate: estimate force and mass scale with the extended Kalman filter.
    """

    def __init__(self, params: QuadrotorParams, control_dt: float, gain: float = 0.3, mass_estimate: bool = False):
        self.gain = check_gain(gain)
        self.mass_estimate = bool(mass_estimate)
        self._update = compiled(lambda: self._update_function(params, control_dt),
                                key=(params, control_dt, self.gain, self.mass_estimate), name="force_observer",
                                description="the force observer")
        self.reset()

    def _update_function(self, params: QuadrotorParams, control_dt: float) -> ca.Function:
        x, x_prev = ca.SX.sym("x", 12), ca.SX.sym("x_prev", 12)
        u_prev, estimate, observe = ca.SX.sym("u_prev", 4), ca.SX.sym("estimate", ESTIMATE_SIZE), ca.SX.sym("observe")
        expr = estimate_update(params, control_dt, self.gain, self.mass_estimate, Transition(x, x_prev, u_prev), estimate,
                               observe)
        return ca.Function("force_observer", [x, x_prev, u_prev, estimate, observe], [expr])

    def reset(self) -> None:
        self.estimate = initial_estimate()
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def force(self) -> np.ndarray:
        return self.estimate[0:3]

    @property
    def mass_scale(self) -> float:
        return float(self.estimate[3])

    def update(self, x: np.ndarray) -> np.ndarray:
        """Take the state measured now and return the force estimate."""
        if (self.gain > 0 or self.mass_estimate) and self._last is not None:
            (update,) = self._update(x, self._last[0], self._last[1], self.estimate, 1.0)
            if np.isfinite(update).all():
                self.estimate = update
        return self.force

    def record(self, x: np.ndarray, u: np.ndarray) -> None:
        """Remember the state and the input applied from it, for the next :meth:`update`."""
        self._last = (x, u)

"""Small controllers and numeric helpers for the foundation tests (no MPC, no solver)."""

from __future__ import annotations

import numpy as np

from impc_gym.controllers.base import Controller
from impc_gym.core.plant import QuadrotorParams, state_derivative_numpy


def mixer_matrix(params: QuadrotorParams) -> np.ndarray:
    """``M`` with ``M @ u = (T, tau_phi, tau_theta, tau_psi)`` for rotor inputs ``u`` (squared speeds)."""
    k, lk, b = params.thrust_coeff, params.arm_length * params.thrust_coeff, params.drag_coeff
    return np.array([
        [k, k, k, k],
        [0.0, -lk, 0.0, lk],
        [-lk, 0.0, lk, 0.0],
        [b, -b, b, -b],
    ])


def rotor_inputs(params: QuadrotorParams, thrust: float, torques) -> np.ndarray:
    """Rotor inputs that produce total ``thrust`` and body ``torques`` (not clipped to the bounds)."""
    return np.linalg.solve(mixer_matrix(params), np.array([thrust, *torques], dtype=float))


def numpy_rk4(x, u, params: QuadrotorParams, dt: float, steps: int, mass_scale=1.0, wind=(0.0, 0.0, 0.0)):
    """Reference integrator: ``steps`` classical RK4 steps on :func:`state_derivative_numpy`.

    Returns the states after each step, shape ``(steps, 12)``.
    """

    def f(s):
        return state_derivative_numpy(s, u, params, mass_scale, wind)

    out = []
    x = np.asarray(x, float)
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.array(out)


class ConstantController(Controller):
    """Returns the same input at every step (hover input by default)."""

    name = "constant"

    def __init__(self, params: QuadrotorParams, control_dt: float = 0.05, u=None):
        super().__init__(params, control_dt)
        self.u = params.hover_input() if u is None else np.asarray(u, float)
        self.calls = 0

    def compute(self, t, x):
        self.calls += 1
        self.stats.steps += 1
        return self.u.copy()


class NaNController(ConstantController):
    """Returns NaN inputs: the plant state becomes non-finite and the runner must call it a crash."""

    name = "nan"

    def __init__(self, params: QuadrotorParams, control_dt: float = 0.05):
        super().__init__(params, control_dt, u=np.full(4, np.nan))


class CascadePD(Controller):
    """Cascaded PD: position error -> desired acceleration -> thrust and tilt -> attitude PD -> torques.

    Yaw is held at 0. The desired tilt comes from the small-angle inversion of ``R e3``; the torques are
    ``I * eta''_des`` (good enough at small rates); the mixer inverts the plant's rotor map and the result
    is clipped to the rate-limited box ``[0, u_max]``.
    """

    name = "cascade-pd"

    def __init__(self, params: QuadrotorParams, control_dt: float = 0.02, kp=4.0, kd=4.0, kp_att=100.0,
                 kd_att=20.0, max_tilt=0.5):
        super().__init__(params, control_dt)
        self.kp, self.kd, self.kp_att, self.kd_att, self.max_tilt = kp, kd, kp_att, kd_att, max_tilt
        self._mixer_inv = np.linalg.inv(mixer_matrix(params))

    def compute(self, t, x):
        p = self.params
        pos_t, vel_t, acc_t = (a[0] for a in self.target.kinematics(np.array([t])))
        a_des = acc_t + self.kp * (pos_t - x[0:3]) + self.kd * (vel_t - x[6:9])
        phi, theta, psi = x[3:6]
        thrust = p.mass * (p.g + a_des[2]) / max(np.cos(phi) * np.cos(theta), 0.5)
        cpsi, spsi = np.cos(psi), np.sin(psi)
        theta_d = np.clip((a_des[0] * cpsi + a_des[1] * spsi) / p.g, -self.max_tilt, self.max_tilt)
        phi_d = np.clip((a_des[0] * spsi - a_des[1] * cpsi) / p.g, -self.max_tilt, self.max_tilt)
        eta_err = np.array([phi_d - phi, theta_d - theta, 0.0 - psi])
        ddeta = self.kp_att * eta_err - self.kd_att * x[9:12]
        torques = np.asarray(p.inertia) * ddeta
        u = self._mixer_inv @ np.array([thrust, *torques])
        lo, hi = self.rate_limited_bounds()
        u = np.clip(u, lo, hi)
        self.u_prev = u
        self.stats.steps += 1
        return u

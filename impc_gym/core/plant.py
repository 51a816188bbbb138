"""Quadrotor plant: the paper's 12-state model (Luukkonen 2011) with squared rotor speeds as input.

State ``x`` (12): position ``(x, y, z)``, Euler angles ``(phi, theta, psi)`` (ZYX), their time
derivatives, in that order. Input ``u`` (4): squared rotor speeds ``w_i^2`` in rad^2/s^2.

The equations are written once, in :func:`state_derivative`, against a tiny math backend so that the
same source yields CasADi expressions (for the MPCs and the time-optimal bound) and a vectorised
NumPy path (for batch checks). Simulation uses the CasADi expression compiled to C
(:mod:`impc_gym.core.codegen`), because a Python-level RK4 step is far slower than the compiled one.

Input bounds. The paper prints ``0 <= u_i <= 5`` and ``|delta u_i| <= 1`` "rad/s" although ``u`` is a
squared speed. We read those numbers as *normalised* units: ``u_norm = 5 * u / u_max``, where
``u_max = thrust_to_weight * u_hover`` (``u_hover = m g / (4 k)``). With the default thrust-to-weight
ratio of 2.5 the hover input sits at ``u_norm = 2``, and the rate limit of 1 normalised unit per
control step is ``u_max / 5`` per step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from types import SimpleNamespace

import casadi as ca
import numpy as np

from impc_gym.core.codegen import compiled

STATE_SIZE = 12
INPUT_SIZE = 4
PAPER_INPUT_SCALE = 5.0
"""The paper's printed input range is 0..5; one normalised unit is ``u_max / 5``."""


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters (Luukkonen 2011 defaults) and actuator limits.

    Attributes:
        g: gravity, m/s^2.
        mass: nominal mass, kg. A scenario's ``mass_scale`` multiplies it in the plant only.
        arm_length: rotor arm ``l``, m.
        thrust_coeff: ``k``, thrust = ``k * w^2``, N s^2.
        drag_coeff: ``b``, yaw torque = ``b * w^2``, N m s^2.
        inertia: ``(Ixx, Iyy, Izz)``, kg m^2.
        linear_drag: ``(Ax, Ay, Az)``, kg/s; the drag force is ``-A * velocity``.
        thrust_to_weight: ratio of maximum total thrust to the nominal weight; sets ``u_max``.
        rate_limit: largest change of each ``u_i`` per control step, in the paper's normalised
            units (``u_max / 5`` each); the paper prints 1.
    """

    g: float = 9.81
    mass: float = 0.468
    arm_length: float = 0.225
    thrust_coeff: float = 2.980e-6
    drag_coeff: float = 1.140e-7
    inertia: tuple[float, float, float] = (4.856e-3, 4.856e-3, 8.801e-3)
    linear_drag: tuple[float, float, float] = (0.25, 0.25, 0.25)
    thrust_to_weight: float = 2.5
    rate_limit: float = 1.0

    def __post_init__(self) -> None:
        for field in ("g", "mass", "arm_length", "thrust_coeff", "drag_coeff"):
            _require_positive(f"QuadrotorParams.{field}", getattr(self, field))
        for field in ("inertia", "linear_drag"):
            values = getattr(self, field)
            if len(values) != 3:
                raise ValueError(f"QuadrotorParams.{field} must have 3 entries, got {len(values)}")
            for v in values:
                if field == "inertia":
                    _require_positive(f"QuadrotorParams.{field}", v)
                elif not (math.isfinite(v) and v >= 0):
                    raise ValueError(f"QuadrotorParams.{field} entries must be finite and >= 0, got {v}")
        if not (math.isfinite(self.thrust_to_weight) and self.thrust_to_weight > 1.0):
            raise ValueError(
                f"QuadrotorParams.thrust_to_weight must be finite and > 1 (able to hover), "
                f"got {self.thrust_to_weight}"
            )
        if not (math.isfinite(self.rate_limit) and 0 < self.rate_limit <= PAPER_INPUT_SCALE):
            raise ValueError(
                f"QuadrotorParams.rate_limit must be in (0, {PAPER_INPUT_SCALE}], got {self.rate_limit}"
            )

    @cached_property
    def u_hover(self) -> float:
        """Squared rotor speed that holds the nominal mass in hover (rad^2/s^2)."""
        return self.mass * self.g / (4.0 * self.thrust_coeff)

    @cached_property
    def u_max(self) -> float:
        """Upper input bound (rad^2/s^2); the lower bound is 0."""
        return self.thrust_to_weight * self.u_hover

    @cached_property
    def du_max(self) -> float:
        """Largest change of one input per control step (rad^2/s^2)."""
        return self.rate_limit * self.u_max / PAPER_INPUT_SCALE

    def hover_input(self) -> np.ndarray:
        return np.full(INPUT_SIZE, self.u_hover)

    def replace(self, **changes) -> QuadrotorParams:
        return dataclasses.replace(self, **changes)


def _require_positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


_NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, stack=lambda xs: np.stack(xs, axis=-1))
_CASADI = SimpleNamespace(sin=ca.sin, cos=ca.cos, tan=ca.tan, stack=lambda xs: ca.vertcat(*xs))


def state_derivative(x, u, params: QuadrotorParams, mass_scale=1.0, wind=(0.0, 0.0, 0.0), ops=_CASADI):
    """Time derivative of the state: ``m xi'' = -m g e3 + T R e3 - A xi' + F_e`` and Euler's rotation
    equations mapped to Euler-angle rates.

    ``x``, ``u`` are CasADi column vectors (``ops=_CASADI``) or NumPy arrays whose last axis is the
    state/input (``ops=_NUMPY``, batched). ``wind`` is a constant external force in newtons.
    """
    p = params
    px, py, pz, phi, theta, psi, vx, vy, vz, dphi, dtheta, dpsi = (x[..., i] if ops is _NUMPY else x[i] for i in range(12))
    u1, u2, u3, u4 = (u[..., i] if ops is _NUMPY else u[i] for i in range(4))
    m = p.mass * mass_scale
    ax_d, ay_d, az_d = p.linear_drag
    ixx, iyy, izz = p.inertia

    thrust = p.thrust_coeff * (u1 + u2 + u3 + u4)
    tau_phi = p.arm_length * p.thrust_coeff * (u4 - u2)
    tau_theta = p.arm_length * p.thrust_coeff * (u3 - u1)
    tau_psi = p.drag_coeff * (u1 - u2 + u3 - u4)

    sphi, cphi = ops.sin(phi), ops.cos(phi)
    sth, cth = ops.sin(theta), ops.cos(theta)
    spsi, cpsi = ops.sin(psi), ops.cos(psi)

    # Thrust acts along the body z axis, R e3 for ZYX Euler angles.
    ddx = (thrust * (cpsi * sth * cphi + spsi * sphi) - ax_d * vx + wind[0]) / m
    ddy = (thrust * (spsi * sth * cphi - cpsi * sphi) - ay_d * vy + wind[1]) / m
    ddz = (thrust * (cth * cphi) - az_d * vz + wind[2]) / m - p.g

    # Body rates nu = W(eta) eta'; Euler's equations give nu'; eta'' = W^-1 (nu' - W' eta').
    wx = dphi - sth * dpsi
    wy = cphi * dtheta + cth * sphi * dpsi
    wz = -sphi * dtheta + cth * cphi * dpsi
    dwx = (tau_phi - (izz - iyy) * wy * wz) / ixx
    dwy = (tau_theta - (ixx - izz) * wz * wx) / iyy
    dwz = (tau_psi - (iyy - ixx) * wx * wy) / izz
    # W' eta', row by row.
    wdot_x = -cth * dtheta * dpsi
    wdot_y = -sphi * dphi * dtheta + (-sth * sphi * dtheta + cth * cphi * dphi) * dpsi
    wdot_z = -cphi * dphi * dtheta + (-sth * cphi * dtheta - cth * sphi * dphi) * dpsi
    rx, ry, rz = dwx - wdot_x, dwy - wdot_y, dwz - wdot_z
    tth = sth / cth
    ddphi = rx + sphi * tth * ry + cphi * tth * rz
    ddtheta = cphi * ry - sphi * rz
    ddpsi = (sphi * ry + cphi * rz) / cth

    return ops.stack([vx, vy, vz, dphi, dtheta, dpsi, ddx, ddy, ddz, ddphi, ddtheta, ddpsi])


def torque_for_euler_motion(eta, deta, ddeta, params: QuadrotorParams):
    """Body torques that produce Euler-angle accelerations ``ddeta`` at ``(eta, deta)``: the inverse of the
    rotational part of :func:`state_derivative` (``tau = I nu' + nu x I nu`` with ``nu = W eta'``).

    Arguments are length-3 sequences of CasADi scalars; returns ``(tau_phi, tau_theta, tau_psi)``.
    """
    phi, theta, _ = eta
    dphi, dtheta, dpsi = deta
    ddphi, ddtheta, ddpsi = ddeta
    ixx, iyy, izz = params.inertia
    sphi, cphi, sth, cth = ca.sin(phi), ca.cos(phi), ca.sin(theta), ca.cos(theta)
    wx = dphi - sth * dpsi
    wy = cphi * dtheta + cth * sphi * dpsi
    wz = -sphi * dtheta + cth * cphi * dpsi
    dwx = ddphi - sth * ddpsi - cth * dtheta * dpsi
    dwy = cphi * ddtheta + cth * sphi * ddpsi - sphi * dphi * dtheta + (-sth * sphi * dtheta + cth * cphi * dphi) * dpsi
    dwz = -sphi * ddtheta + cth * cphi * ddpsi - cphi * dphi * dtheta + (-sth * cphi * dtheta - cth * sphi * dphi) * dpsi
    return (ixx * dwx + (izz - iyy) * wy * wz, iyy * dwy + (ixx - izz) * wz * wx, izz * dwz + (iyy - ixx) * wx * wy)


def state_derivative_numpy(x, u, params: QuadrotorParams, mass_scale=1.0, wind=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Vectorised NumPy evaluation of :func:`state_derivative` (last axis = state / input)."""
    return state_derivative(np.asarray(x, float), np.asarray(u, float), params, mass_scale, wind, ops=_NUMPY)


def rk4_step(f, x, u, dt):
    """One classical Runge-Kutta step of ``x' = f(x, u)`` with ``u`` held over the step."""
    k1 = f(x, u)
    k2 = f(x + dt / 2 * k1, u)
    k3 = f(x + dt / 2 * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def casadi_dynamics(params: QuadrotorParams) -> ca.Function:
    """``f(x, u, mass_scale, wind) -> x'`` as a CasADi SX function."""
    x = ca.SX.sym("x", STATE_SIZE)
    u = ca.SX.sym("u", INPUT_SIZE)
    mass_scale = ca.SX.sym("mass_scale")
    wind = ca.SX.sym("wind", 3)
    xdot = state_derivative(x, u, params, mass_scale, [wind[0], wind[1], wind[2]])
    return ca.Function("quad_dynamics", [x, u, mass_scale, wind], [xdot], ["x", "u", "mass_scale", "wind"], ["xdot"])


def casadi_integrator(params: QuadrotorParams, dt: float, substeps: int) -> ca.Function:
    """``F(x, u, mass_scale, wind) -> X`` with ``X[:, j]`` the state after ``j + 1`` RK4 steps of ``dt``."""
    f = casadi_dynamics(params)
    x = ca.SX.sym("x", STATE_SIZE)
    u = ca.SX.sym("u", INPUT_SIZE)
    mass_scale = ca.SX.sym("mass_scale")
    wind = ca.SX.sym("wind", 3)
    states = []
    xk = x
    for _ in range(substeps):
        xk = rk4_step(lambda s, a: f(s, a, mass_scale, wind), xk, u, dt)
        states.append(xk)
    return ca.Function(
        f"quad_rk4_{substeps}", [x, u, mass_scale, wind], [ca.horzcat(*states)], ["x", "u", "mass_scale", "wind"], ["X"]
    )


class Plant:
    """Simulates the quadrotor with RK4 at a fixed step, the input held between control steps.

    Args:
        params: physical parameters.
        dt: plant (integration) step in seconds, at most 0.01.
        substeps: plant steps per control step; one call of :meth:`advance` covers ``dt * substeps``.
        mass_scale: true mass / nominal mass (model mismatch the controllers do not know).
        wind: constant external force (N), the paper's ``F_e``.
    """

    MAX_DT = 0.01

    def __init__(self, params: QuadrotorParams, dt: float = 0.01, substeps: int = 5,
                 mass_scale: float = 1.0, wind=(0.0, 0.0, 0.0)):
        if not (math.isfinite(dt) and 0 < dt <= self.MAX_DT):
            raise ValueError(f"Plant.dt must be in (0, {self.MAX_DT}] s, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"Plant.substeps must be an integer >= 1, got {substeps}")
        self.params = params
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.mass_scale = float(mass_scale)
        self.wind = np.asarray(wind, dtype=float).reshape(3)
        self._advance = compiled(lambda: casadi_integrator(params, self.dt, self.substeps),
                                 key=(params, self.dt, self.substeps), name=f"quad_rk4_{self.substeps}",
                                 description="the plant's RK4 integrator")

    def advance(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States after each of the ``substeps`` plant steps, shape ``(substeps, 12)``."""
        # Written into the compiled function's buffers: a plain call's copies would cost more than
        # the arithmetic at 100 steps per second of flight.
        x_in, u_in, mass_in, wind_in = self._advance.inputs
        x_in[:], u_in[:], mass_in[0], wind_in[:] = x, u, self.mass_scale, self.wind
        (states,) = self._advance.evaluate()
        return states.reshape(self.substeps, STATE_SIZE).copy()

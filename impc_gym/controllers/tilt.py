"""The tilt both MPC families plan with: the feed-forward tilt and collective that realise a
reference acceleration, and the tilt cone's penalty.

Both families weigh their inputs relative to the feed-forward the target's motion requires (so that
a moving target leaves no steady lag), and both keep their plan inside a tilt cone by one quartic
penalty on the planned tilt beyond it.
"""

from __future__ import annotations

import casadi as ca

from impc_gym.core.plant import QuadrotorParams

CONE_WEIGHT = 3e4
"""Weight of the tilt-cone penalty ``CONE_WEIGHT * (excess / unit)^4`` (``excess`` the planned tilt
beyond ``max_tilt``, ``unit`` one normalised input unit): without it the plan leaves the cone while
catching up on a fast circle, the attitude loop is handed a scaled-down reference and the vehicle
overshoots. The quartic is as stiff as a quadratic of weight 100 at 0.05 rad over the cone and,
unlike it, has a continuous Jacobian, which Gauss-Newton and IPOPT need near the cone."""


def tilt_feedforward(params: QuadrotorParams, vel, acc, psi, force, mass_scale):
    """Roll, pitch and effective vertical acceleration that realise the reference acceleration
    against drag and the estimated external force, for the estimated mass (CasADi).

    Args:
        params: the nominal quadrotor.
        vel, acc: the reference's velocity and acceleration (3 each).
        psi: the yaw angle.
        force: the estimated external force (3), N.
        mass_scale: the estimated mass over the nominal one.
    """
    p = params
    m = p.mass * mass_scale
    ax = acc[0] + (p.linear_drag[0] * vel[0] - force[0]) / m
    ay = acc[1] + (p.linear_drag[1] * vel[1] - force[1]) / m
    g_eff = p.g + acc[2] + (p.linear_drag[2] * vel[2] - force[2]) / m
    a1 = ca.cos(psi) * ax + ca.sin(psi) * ay
    a2 = -ca.sin(psi) * ax + ca.cos(psi) * ay
    theta = ca.atan2(a1, g_eff)
    phi = ca.atan(-a2 * ca.cos(theta) / g_eff)
    return phi, theta, g_eff


def collective_feedforward(params: QuadrotorParams, phi, theta, g_eff, mass_scale):
    """Collective (mean rotor input) whose thrust gives vertical acceleration ``g_eff - g`` at this
    tilt, for the estimated mass (CasADi).

    Args:
        params: the nominal quadrotor.
        phi, theta: roll and pitch.
        g_eff: the effective vertical acceleration (:func:`tilt_feedforward`).
        mass_scale: the estimated mass over the nominal one.
    """
    p = params
    return mass_scale * p.mass * g_eff / (4 * p.thrust_coeff * ca.cos(phi) * ca.cos(theta))


def tilt_excess(phi, theta, max_tilt: float, unit: float):
    """The tilt ``sqrt(phi^2 + theta^2)`` beyond ``max_tilt`` (0 inside the cone), in ``unit``s: what
    the cone penalty raises to the fourth power (smoothed at zero tilt, where the root has no
    derivative)."""
    return ca.fmax(ca.sqrt(phi**2 + theta**2 + 1e-12) - max_tilt, 0) / unit

"""Discrete LQR baseline with the cascade split of the MPCs.

Each of the cascade's three sub-problems is replaced by an infinite-horizon discrete LQR on the same
sub-model linearised at hover, with the MPC's weights (``q`` on the tracked output, ``velocity_weight``
on the position's and altitude's rates as the MPC's velocity error, nothing on the angles' rates as
the paper's Q; ``r`` on the input in the paper's normalised units; weights of its own come from the
tuning protocol, the ``"tuned_lqr"`` preset of :data:`~impc_gym.controllers.PRESETS`):

* position, per axis: ``p'' = a - (A/m) p'``, input the horizontal acceleration correction (one
  normalised unit = the acceleration of one unit of the position MPC's tilt input, ``g * 2 max_tilt / 5``);
* altitude: ``z'' = (4 k / m) dc - (A_z/m) z'``, input the collective correction;
* attitude, per axis: ``angle'' = (torque per unit differential / inertia) d``, input the differential.

The reference exchange, the feed-forward (the target's acceleration against drag and the estimated
force, for the estimated mass), the tilt cone, the observer (force, and mass with ``mass_estimate``), and the mixer with its priorities and rate limits are the
cascade's own, so LQR and MPC differ only in the feedback law. A full-state LQR with the paper's Q
(no weight on rates) drives the vehicle into a tumble from the paper's 5 m start; the split keeps
the comparison about the control law, not about saturation handling.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from impc_gym.controllers.base import Controller
from impc_gym.controllers.cascade.problem import ACCELERATION_JUMP, CascadeProblems
from impc_gym.controllers.cascade.settings import MPCSettings
from impc_gym.controllers.observer import ForceObserver
from impc_gym.core.codegen import compiled
from impc_gym.core.plant import PAPER_INPUT_SCALE, QuadrotorParams, torque_for_euler_motion
from impc_gym.core.prediction import TargetTable, target_table


def double_integrator_lqr(gain: float, damping: float, q: float, r: float, dt: float, q_rate: float = 0.0) -> np.ndarray:
    """LQR gain ``K`` (1 x 2) of ``y'' = gain * w - damping * y'`` sampled with zero-order hold, weights
    ``q`` on ``y``, ``q_rate`` on ``y'`` and ``r`` on ``w``."""
    # SciPy's linalg takes a third of a second to import, longer than building an env whose compiled
    # functions are cached; only an LQR's construction needs it, so it is imported here.
    import scipy.linalg

    a = np.array([[0.0, 1.0], [0.0, -damping]])
    b = np.array([[0.0], [gain]])
    # Zero-order hold: the exponential of the augmented matrix, as scipy.signal.cont2discrete computes it
    # (scipy.signal itself takes most of a second to import).
    held = scipy.linalg.expm(dt * np.vstack((np.hstack((a, b)), np.zeros((1, 3)))))
    ad, bd = held[:2, :2], held[:2, 2:]
    p = scipy.linalg.solve_discrete_are(ad, bd, np.diag([q, q_rate]), np.array([[r]]))
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)


def differential_feedforward(params: QuadrotorParams) -> ca.Function:
    """``(eta, eta', eta'') -> differential inputs`` whose torques produce that Euler-angle motion."""
    eta, deta, ddeta = ca.SX.sym("eta", 3), ca.SX.sym("deta", 3), ca.SX.sym("ddeta", 3)
    tau = torque_for_euler_motion([eta[i] for i in range(3)], [deta[i] for i in range(3)],
                                  [ddeta[i] for i in range(3)], params)
    lk = params.arm_length * params.thrust_coeff
    diff = ca.vertcat(tau[0] / (2 * lk), tau[1] / (2 * lk), tau[2] / (4 * params.drag_coeff))
    return ca.Function("differential_feedforward", [eta, deta, ddeta], [diff])


class CascadeLQR(Controller):
    """Cascade of discrete LQRs with the MPC's weights (see the module docstring).

    Args:
        params: nominal quadrotor parameters.
        settings: the MPC settings whose ``control_dt``, ``q``, ``velocity_weight``, ``r``, ``yaw_weight``,
            ``max_tilt``, ``yaw_share``, ``attitude_reserve``, ``observer_gain`` and ``mass_estimate``
            the LQR shares.
        max_position_error: each horizontal position error the law sees is clipped to this, m.
    """

    name = "lqr"

    def __init__(self, params: QuadrotorParams | None = None, settings: MPCSettings | None = None,
                 max_position_error: float = 2.0):
        params = params or QuadrotorParams()
        self.settings = s = settings or MPCSettings()
        if not (math.isfinite(max_position_error) and max_position_error > 0):
            raise ValueError(f"CascadeLQR.max_position_error must be > 0 m, got {max_position_error!r}")
        self.max_position_error = float(max_position_error)
        super().__init__(params, s.control_dt)
        p = params
        unit = p.u_max / PAPER_INPUT_SCALE
        tilt_unit = p.g * 2 * s.max_tilt / PAPER_INPUT_SCALE
        dt = s.control_dt
        q_v = s.velocity_weight
        self.k_xy = [double_integrator_lqr(1.0, p.linear_drag[i] / p.mass, s.q, s.r / tilt_unit**2, dt, q_v)
                     for i in (0, 1)]
        self.k_z = double_integrator_lqr(4 * p.thrust_coeff / p.mass, p.linear_drag[2] / p.mass, s.q, s.r / unit**2, dt,
                                         q_v)
        torque_per_unit = (2 * p.arm_length * p.thrust_coeff, 2 * p.arm_length * p.thrust_coeff, 4 * p.drag_coeff)
        weights = (s.q, s.q, s.q * s.yaw_weight)
        self.k_att = [double_integrator_lqr(torque_per_unit[i] / p.inertia[i], 0.0, weights[i], s.attitude_r / unit**2, dt)
                      for i in range(3)]
        self.problems = CascadeProblems(params, s)
        # The mixer reads the plant and these three fields only (CascadeProblems.collective_bounds and
        # differential_box): every cascade structure with the same three shares it.
        mixer_key = (params, s.attitude_reserve, s.yaw_share, s.yaw_authority)
        self._mixer = compiled(self.problems.saturating_mixer, key=mixer_key, name="saturating_mixer",
                               description="the LQR's saturating mixer")
        self._torque_ff = compiled(lambda: differential_feedforward(params), key=params, name="differential_feedforward",
                                   description="the LQR's torque feed-forward")
        self.observer = ForceObserver(params, dt, s.observer_gain, s.mass_estimate)
        self._table: TargetTable | None = None

    def _tilt(self, accel: np.ndarray, psi: float) -> np.ndarray:
        """Roll, pitch (in the tilt cone) and zero yaw whose thrust gives horizontal ``accel``."""
        g_eff = self.params.g + accel[2]
        a1 = math.cos(psi) * accel[0] + math.sin(psi) * accel[1]
        a2 = -math.sin(psi) * accel[0] + math.cos(psi) * accel[1]
        theta = math.atan2(a1, g_eff)
        phi = math.atan(-a2 * math.cos(theta) / g_eff)
        norm = math.hypot(phi, theta)
        scale = min(1.0, self.settings.max_tilt / norm) if norm > 0 else 1.0
        return np.array([phi * scale, theta * scale, 0.0])

    def reset(self, target, u0=None) -> None:
        super().reset(target, u0)
        self.observer.reset()
        self._table = target_table(target, self.control_dt)

    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        p = self.params
        x = np.asarray(x, float)
        force = self.observer.update(x)
        mass = p.mass * self.observer.mass_scale
        rows = self._table.window(t, -1, 3)
        pos, vel, acc = np.split(rows[1], 3)
        # Feed-forward attitude motion (as the cascade's): the tilt the target's acceleration needs
        # one step before, now and one step after, and the torques that follow it.
        tilts = np.array([self._tilt(r[6:9] + (np.asarray(p.linear_drag) * r[3:6] - force) / mass, x[5]) for r in rows])
        rate_ff = (tilts[2] - tilts[0]) / (2 * self.control_dt)
        accel_ff = (tilts[2] - 2 * tilts[1] + tilts[0]) / self.control_dt**2
        (diff_ff,) = self._torque_ff(tilts[1], rate_ff, accel_ff)
        if np.abs(rows[2, 6:9] - 2 * rows[1, 6:9] + rows[0, 6:9]).max() > ACCELERATION_JUMP:
            # The target's acceleration jumps between these rows: the tilt steps, and its second
            # difference would ask for a torque impulse no rotor can give. As in the cascade, the
            # step is followed by feedback alone.
            diff_ff = np.zeros(3)
        # Desired acceleration: the target's, against drag and the force, plus the position LQRs.
        a = acc + (np.asarray(p.linear_drag) * vel - force) / mass
        for i in (0, 1):
            # Saturating the position error keeps a linear law in the region its linearisation holds.
            e = min(max(x[i] - pos[i], -self.max_position_error), self.max_position_error)
            a[i] -= (self.k_xy[i] @ np.array([e, x[6 + i] - vel[i]])).item()
        phi, theta, _ = self._tilt(a, x[5])
        collective = mass * (p.g + a[2]) / (4 * p.thrust_coeff * math.cos(phi) * math.cos(theta))
        collective -= (self.k_z @ np.array([x[2] - pos[2], x[8] - vel[2]])).item()
        refs = (phi, theta, 0.0)
        differential = [diff_ff[i] - (self.k_att[i] @ np.array([x[3 + i] - refs[i], x[9 + i] - rate_ff[i]])).item()
                        for i in range(3)]
        (u,) = self._mixer(self.u_prev, collective, differential)
        self.stats.steps += 1
        if np.isfinite(u).all():
            self.u_prev = u
        else:
            self.stats.failures += 1
        self.observer.record(x, self.u_prev)
        return self.u_prev.copy()

"""The paper's three-MPC cascade (Fig. 2): position x/y -> roll/pitch references, altitude z -> total
thrust, attitude (phi, theta, psi) -> torques, mixed into the four rotor commands.

Each sub-MPC is the paper's cost (section II-A) on its own nonlinear sub-model, taken from the plant's
equations, with prediction horizon ``N`` and control horizon ``N_u`` (move blocking: the input
correction is held constant from block ``N_u - 1`` on)::

    J = sum_{k=1}^{N-1} w_k |e_k|^2  +  p |e_N|^2  +  r sum_{j<N_u} |du_j|^2

* ``e_k`` are the tracked outputs minus the reference (x, y / z / phi, theta, psi); the state error
  at ``k = 0`` is measured, not decided, so it is left out.
* The decision ``du`` is the input *relative to the feed-forward input* that the target's motion
  requires on the same sub-model (tilt for its acceleration, thrust for its vertical motion, torques
  for the reference attitude's motion). Penalising the raw input would leave a steady lag of several
  centimetres behind a target moving at 6 m/s and the 1 cm flight-time metric would never be met.
* ``du`` is measured in the paper's normalised input units (the paper's printed range 0..5 spans
  each sub-MPC's input range), so the one weight ``r = 0.1`` means the same in all three.
* IMPC adds ``J_i``: ``w_k = q (1 + q_i |exp(-alpha (t_k - t_o)) - 1|)``, with ``t_k`` the current
  flight time ``t`` (the paper's wording, default) or ``t + k dt`` (``time_reading="per_stage"``),
  on the position and altitude MPCs, whose errors are the distance to the target (the attitude
  MPC too with ``impc_on_attitude``). MPC is the same controller with ``q_i = 0``; nothing else
  differs.

Rates and exchange of references: the position and altitude MPCs are solved every ``dt`` (0.05 s)
and their first moves held; the attitude MPC and the mixer run every ``control_dt`` (0.01 s). The
position MPC assumes the altitude loop delivers the vertical acceleration of the reference, so its
thrust is ``m g_eff / (cos phi cos theta)``; its planned tilt (scaled into a tilt cone) is the
attitude MPC's reference (``psi_ref = 0``) and the tilt the altitude MPC compensates. The altitude
MPC chooses the collective ``c`` (mean rotor input) inside a share of the rotors' rate-limited
windows; the attitude MPC then chooses the differential inputs inside a box that keeps every rotor
inside its bounds around that ``c``, yaw (the weakest torque) last. All three use a force estimate
(:mod:`impc_gym.controllers.observer`) in their models, as the paper's ``F_e``.

Solver: each problem is a small bound-constrained nonlinear least-squares problem. The fast path
(:class:`NewtonSolver`) iterates Newton (position, altitude) or Gauss-Newton (attitude) steps whose
bound-constrained QP is solved exactly, compiled to C, until the step is below 1e-4 normalised
units; :mod:`impc_gym.controllers.reference` hands the very same residuals, bounds and setups to
IPOPT. ``benchmarks/bench.py`` measures both.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Literal

import casadi as ca
import numpy as np

from impc_gym.codegen import NumericFunction, compiled
from impc_gym.controllers.base import Controller
from impc_gym.controllers.observer import force_update
from impc_gym.plant import PAPER_INPUT_SCALE, QuadrotorParams, rk4_step, state_derivative, torque_for_euler_motion
from impc_gym.scenarios import Target, TargetTable

TimeReading = Literal["current", "per_stage"]


def _clamp(x, lo, hi):
    """``x`` clipped into ``[lo, hi]`` (``hi`` when ``lo > hi``)."""
    return ca.fmin(ca.fmax(x, lo), hi)


@dataclass(frozen=True)
class MPCSettings:
    """Settings shared by MPC and IMPC (they differ only in ``q_i``).

    Attributes:
        control_dt: period of the attitude MPC and the mixer, s; the plant's rate limit applies per
            ``control_dt``.
        dt: prediction step and period of the position and altitude MPCs, s (horizon ``N dt``); a
            multiple of ``control_dt``.
        attitude_dt: prediction step of the attitude MPC, s (its dynamics are ~5x faster); divides
            ``control_dt``.
        horizon: prediction horizon ``N`` (steps), the paper's 18.
        control_horizon: control horizon ``N_u``, the paper's 1.
        q: weight ``Q`` on every tracked output (the paper's ones on the tracked states).
        p: terminal weight ``P`` (the paper's ``P = Q``).
        r: weight ``R`` on the normalised input correction (the paper's 0.1).
        q_i: IMPC weight ``Q_i``; 0 gives the standard MPC.
        t_o: IMPC optimal time, s.
        alpha: IMPC exponent rate, 1/s (the paper's 0.5).
        time_reading: ``"current"`` (t in J_i is the flight time) or ``"per_stage"`` (t + k dt).
        impc_on_attitude: also weight the attitude MPC's errors with J_i. Off by default: J_i is
            about reaching the target, whose errors the position and altitude MPCs track; scaling the
            inner loop's weights by up to e^(alpha t_o) would change its bandwidth, not the flight.
        max_tilt: bound on each of the roll and pitch references and on their combined tilt, rad.
        yaw_share: share of the per-step rate limit by which the yaw differential may move; roll and
            pitch keep the rest of each rotor's window.
        yaw_authority: largest yaw differential, as a share of the collective's distance to the nearer
            end of the input range. Without it the rate-limited yaw differential can build up over a
            few steps until two rotors sit at a bound and the pitch (or roll) torque is gone: on a
            large step the Euler yaw couples in, the yaw loop takes the rotors and the vehicle tumbles.
        attitude_reserve: share of each rotor's rate-limited window (and of ``u_max`` at both ends of
            the range) kept free of the collective, so a saturated altitude loop never starves the
            attitude loop.
        outer_iterations: most Newton iterations of the position and altitude problems per solve
            (each solve stops once its step is below 1e-4 normalised units, 2e-5 u_max).
        attitude_iterations: most Gauss-Newton iterations of the attitude problem per solve.
        observer_gain: gain of the external-force estimate (:mod:`impc_gym.controllers.observer`);
            0 makes the controller ignore unmodelled forces, as a plain MPC would.
        convergence_tol: a solve whose last Gauss-Newton step exceeds this (normalised input units)
            is applied but counted as unconverged in the controller's stats.
    """

    control_dt: float = 0.01
    dt: float = 0.05
    attitude_dt: float = 0.01
    horizon: int = 18
    control_horizon: int = 1
    q: float = 1.0
    p: float = 1.0
    r: float = 0.1
    q_i: float = 0.0
    t_o: float = 2.4
    alpha: float = 0.5
    time_reading: TimeReading = "current"
    impc_on_attitude: bool = False
    max_tilt: float = 0.9
    yaw_share: float = 0.5
    yaw_authority: float = 0.2
    yaw_weight: float = 0.3
    attitude_reserve: float = 0.25
    outer_iterations: int = 8
    attitude_iterations: int = 6
    observer_gain: float = 0.3
    convergence_tol: float = 1e-3

    def __post_init__(self) -> None:
        checks = {
            "control_dt": (self.control_dt, 1e-3, 0.5), "dt": (self.dt, 1e-3, 0.5), "attitude_dt": (self.attitude_dt, 1e-3, 0.5),
            "q": (self.q, 0.0, 1e6), "p": (self.p, 0.0, 1e6), "r": (self.r, 1e-9, 1e6),
            "q_i": (self.q_i, 0.0, 1e6), "t_o": (self.t_o, 0.0, 100.0), "alpha": (self.alpha, 0.0, 10.0),
            "max_tilt": (self.max_tilt, 0.05, 1.4), "yaw_share": (self.yaw_share, 0.0, 0.5),
            "yaw_authority": (self.yaw_authority, 0.0, 1.0),
            "attitude_reserve": (self.attitude_reserve, 0.0, 0.45),
            "convergence_tol": (self.convergence_tol, 0.0, 1e3), "observer_gain": (self.observer_gain, 0.0, 1.0),
        }
        for name, (value, lo, hi) in checks.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"MPCSettings.{name} must be in [{lo}, {hi}], got {value!r}")
        for name, value, lo, hi in (("horizon", self.horizon, 2, 200), ("control_horizon", self.control_horizon, 1, 200),
                                    ("outer_iterations", self.outer_iterations, 1, 100),
                                    ("attitude_iterations", self.attitude_iterations, 1, 100)):
            if int(value) != value or not lo <= value <= hi:
                raise ValueError(f"MPCSettings.{name} must be an integer in [{lo}, {hi}], got {value!r}")
        if self.control_horizon > self.horizon:
            raise ValueError(f"MPCSettings.control_horizon must be <= horizon ({self.horizon}), got {self.control_horizon}")
        for name, step in (("dt", self.dt), ("attitude_dt", self.attitude_dt)):
            ratio = step / self.control_dt if name == "dt" else self.control_dt / step
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"MPCSettings.{name} ({step}) and control_dt ({self.control_dt}) must be "
                                 f"{'a multiple of' if name == 'dt' else 'a divisor of'} control_dt")
        if self.time_reading not in ("current", "per_stage"):
            raise ValueError(f"MPCSettings.time_reading must be 'current' or 'per_stage', got {self.time_reading!r}")

    @property
    def structure(self) -> tuple:
        """What the compiled problem depends on (``t_o``, ``alpha``, ``q_i`` are run-time parameters)."""
        return replace(self, q_i=0.0, t_o=0.0, alpha=0.0)


def impc_weight(t, t_o, alpha, q_i):
    """The IMPC stage-weight multiplier ``1 + q_i |exp(-alpha (t - t_o)) - 1|`` (numbers or CasADi)."""
    return 1 + q_i * ca.fabs(ca.exp(-alpha * (t - t_o)) - 1)


@dataclass(frozen=True)
class SubProblem:
    """A bound-constrained least-squares problem ``min |r(d, p)|^2, lo <= d <= hi``."""

    name: str
    residual: ca.Function  # (d, p) -> r
    scale: float  # one normalised input unit, in the decision's physical unit


class Layout:
    """Named slices of a packed input vector (the compiled functions take one flat vector)."""

    def __init__(self, **sizes: int):
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in sizes.items():
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def unpack(self, z) -> dict:
        return {name: z[sl] for name, sl in self.slices.items()}


class CascadeProblems:
    """Symbolic construction of the three sub-problems, shared by the fast and reference solvers.

    Two packed inputs, one per rate of the cascade:

    * ``outer`` (position and altitude MPCs, every ``dt``): state, previous input, flight time ``t``,
      ``t_o``, ``alpha``, ``q_i``, force estimate, and the target's position at ``t + k dt`` with its
      velocity and acceleration at ``t + (k + 1/2) dt``, ``k = 0..N`` (9 per column).
    * ``inner`` (force observer, attitude MPC and mixer, every ``control_dt``): state, previous input,
      previous state and force estimate (for the observer), the target's velocity and acceleration
      at ``t + j attitude_dt``, ``j = -1..N+1`` (6 per column), and the outer MPCs' held first moves
      (roll/pitch and collective corrections).


    """

    def __init__(self, params: QuadrotorParams, settings: MPCSettings):
        self.params = params
        self.s = settings
        n, nu = settings.horizon, settings.control_horizon
        self.n_outer = n + 1
        self.n_inner = n + 3
        self.n_dec = {"position": 2 * nu, "altitude": nu, "attitude": 3 * nu}
        self.outer_layout = Layout(x=12, u_prev=4, t=1, t_o=1, alpha=1, q_i=1, force=3, outer=9 * self.n_outer)
        self.inner_layout = Layout(x=12, u_prev=4, x_prev=12, force=3, observe=1, inner=6 * self.n_inner,
                                   d_pos=2, d_alt=1)

    def unpack_outer(self, z) -> dict:
        v = self.outer_layout.unpack(z)
        v["outer"] = ca.reshape(v["outer"], 9, self.n_outer)  # column k: row k of the (n, 9) block
        return v

    def unpack_inner(self, z) -> dict:
        v = self.inner_layout.unpack(z)
        v["inner"] = ca.reshape(v["inner"], 6, self.n_inner)
        return v

    def weights(self, v, step, impc: bool = True):
        """Stage weights ``w_k``, k < N: ``q``, times the IMPC multiplier where ``impc``."""
        s = self.s
        if not impc:
            return [s.q] * s.horizon
        times = [v["t"] + (k * step if s.time_reading == "per_stage" else 0.0) for k in range(s.horizon)]
        return [s.q * impc_weight(tk, v["t_o"], v["alpha"], v["q_i"]) for tk in times]

    def block(self, k, step):
        """Index of the move-blocking block in force at prediction step ``k`` of size ``step``."""
        return min(int(math.floor(k * step / self.s.dt + 1e-9)), self.s.control_horizon - 1)

    def tilt_feedforward(self, vel, acc, psi, force):
        """Roll, pitch and effective vertical acceleration that realise the reference acceleration
        against drag and the estimated external force."""
        p = self.params
        m = p.mass
        ax = acc[0] + (p.linear_drag[0] * vel[0] - force[0]) / m
        ay = acc[1] + (p.linear_drag[1] * vel[1] - force[1]) / m
        g_eff = p.g + acc[2] + (p.linear_drag[2] * vel[2] - force[2]) / m
        a1 = ca.cos(psi) * ax + ca.sin(psi) * ay
        a2 = -ca.sin(psi) * ax + ca.cos(psi) * ay
        theta = ca.atan2(a1, g_eff)
        phi = ca.atan(-a2 * ca.cos(theta) / g_eff)
        return phi, theta, g_eff

    def limit_tilt(self, phi, theta):
        """Scale a roll/pitch reference into the tilt cone ``sqrt(phi^2 + theta^2) <= max_tilt``.

        The position MPC bounds each angle; both at their bound would tilt the thrust so far that it
        can no longer carry the weight, and the Euler-angle attitude loop would need more yaw
        torque than the rotors have. The cascade saturates the reference instead, as a mixer would.
        """
        norm = ca.sqrt(phi**2 + theta**2 + 1e-12)
        factor = ca.fmin(1.0, self.s.max_tilt / norm)
        return phi * factor, theta * factor

    def rotor_bounds(self, v):
        p = self.params
        lo = ca.fmax(0.0, v["u_prev"] - p.du_max)
        hi = ca.fmin(p.u_max, v["u_prev"] + p.du_max)
        return lo, hi

    def collective_bounds(self, v):
        """Attitude first: the collective may use only part of each rotor's rate-limited window and
        must stay clear of the ends of the range, so that the attitude loop always has room."""
        s, p = self.s, self.params
        lo_rot, hi_rot = self.rotor_bounds(v)
        reserve = s.attitude_reserve * (hi_rot - lo_rot)
        c_lo = ca.fmax(ca.sum1(lo_rot + reserve) / 4, s.attitude_reserve * p.u_max)
        c_hi = ca.fmin(ca.sum1(hi_rot - reserve) / 4, (1 - s.attitude_reserve) * p.u_max)
        return ca.fmin(c_lo, c_hi), c_hi

    def collective_feedforward(self, phi, theta, g_eff):
        """Collective (mean rotor input) whose thrust gives vertical acceleration ``g_eff - g`` at this tilt."""
        p = self.params
        return p.mass * g_eff / (4 * p.thrust_coeff * ca.cos(phi) * ca.cos(theta))

    # -- position ---------------------------------------------------------------------------------
    @cached_property
    def position(self) -> SubProblem:
        s, p = self.s, self.params
        n, nu = s.horizon, s.control_horizon
        d = ca.SX.sym("d", 2 * nu)
        # parameters: x, y, vx, vy, psi, force_x / m, force_y / m, then per k<N: phi_ff, theta_ff, g_eff;
        # per k=1..N: x_ref, y_ref; weights k<N
        o = 7
        par = ca.SX.sym("p", o + 3 * n + 2 * n + n)
        state = par[0:4]
        psi = par[4]
        ff = ca.reshape(par[o:o + 3 * n], 3, n)
        ref = ca.reshape(par[o + 3 * n:o + 5 * n], 2, n)
        w = par[o + 5 * n:]
        drag_x, drag_y = p.linear_drag[0] / p.mass, p.linear_drag[1] / p.mass

        def f(xs, acc):
            return ca.vertcat(xs[2], xs[3], acc[0] - drag_x * xs[2] + par[5], acc[1] - drag_y * xs[3] + par[6])

        res = []
        xs = state
        for k in range(n):
            j = self.block(k, s.dt)
            phi, theta, g_eff = ff[0, k] + d[2 * j], ff[1, k] + d[2 * j + 1], ff[2, k]
            # Thrust m g_eff / (cos phi cos theta) along the body z axis, constant over the step.
            thrust_acc = g_eff / (ca.cos(phi) * ca.cos(theta))
            acc = thrust_acc * ca.vertcat(ca.cos(psi) * ca.sin(theta) * ca.cos(phi) + ca.sin(psi) * ca.sin(phi),
                                          ca.sin(psi) * ca.sin(theta) * ca.cos(phi) - ca.cos(psi) * ca.sin(phi))
            xs = rk4_step(f, xs, acc, s.dt)
            err = xs[0:2] - ref[:, k]
            res.append(ca.sqrt(w[k + 1] if k + 1 < n else s.p) * err)
        scale = 2 * s.max_tilt / PAPER_INPUT_SCALE
        res.append(math.sqrt(s.r) * d / scale)
        return SubProblem("position", ca.Function("position_residual", [d, par], [ca.vertcat(*res)]), scale)

    def position_setup(self, v):
        s = self.s
        n, nu = s.horizon, s.control_horizon
        psi = v["x"][5]
        outer = v["outer"]
        ffs, lo, hi = [], [], []
        for k in range(n):
            phi, theta, g_eff = self.tilt_feedforward(outer[3:6, k], outer[6:9, k], psi, v["force"])
            ffs += [phi, theta, g_eff]
        for j in range(nu):
            for a in range(2):
                lo.append(-s.max_tilt - ffs[3 * j + a])
                hi.append(s.max_tilt - ffs[3 * j + a])
        refs = []
        for k in range(1, n + 1):
            refs += [outer[0, k], outer[1, k]]
        x = v["x"]
        force = v["force"] / self.params.mass
        par = ca.vertcat(x[0], x[1], x[6], x[7], psi, force[0], force[1], *ffs, *refs, *self.weights(v, s.dt))
        return par, ca.vertcat(*lo), ca.vertcat(*hi), ffs

    # -- altitude ---------------------------------------------------------------------------------
    @cached_property
    def altitude(self) -> SubProblem:
        s, p = self.s, self.params
        n, nu = s.horizon, s.control_horizon
        d = ca.SX.sym("d", nu)
        # parameters: z, vz, force_z / m, per k<N: c_ff, cos(phi) cos(theta); per k=1..N: z_ref; weights
        o = 3
        par = ca.SX.sym("p", o + 2 * n + n + n)
        ff = ca.reshape(par[o:o + 2 * n], 2, n)
        ref = par[o + 2 * n:o + 3 * n]
        w = par[o + 3 * n:]
        gain = 4 * p.thrust_coeff / p.mass
        drag = p.linear_drag[2] / p.mass

        def f(xs, a):
            return ca.vertcat(xs[1], gain * a[0] * a[1] - p.g - drag * xs[1] + par[2])

        res, xs = [], par[0:2]
        for k in range(n):
            j = self.block(k, s.dt)
            xs = rk4_step(f, xs, ca.vertcat(ff[0, k] + d[j], ff[1, k]), s.dt)
            res.append(ca.sqrt(w[k + 1] if k + 1 < n else s.p) * (xs[0] - ref[k]))
        scale = p.u_max / PAPER_INPUT_SCALE
        res.append(math.sqrt(s.r) * d / scale)
        return SubProblem("altitude", ca.Function("altitude_residual", [d, par], [ca.vertcat(*res)]), scale)

    def altitude_setup(self, v, pos_ff, d_pos):
        s, p = self.s, self.params
        n, nu = s.horizon, s.control_horizon
        outer = v["outer"]
        ffs = []
        for k in range(n):
            j = self.block(k, s.dt)
            phi, theta = self.limit_tilt(pos_ff[3 * k] + d_pos[2 * j], pos_ff[3 * k + 1] + d_pos[2 * j + 1])
            ffs += [self.collective_feedforward(phi, theta, pos_ff[3 * k + 2]), ca.cos(phi) * ca.cos(theta)]
        c_lo, c_hi = self.collective_bounds(v)
        lo = ca.vertcat(*[c_lo - ffs[2 * j] for j in range(nu)])
        hi = ca.vertcat(*[c_hi - ffs[2 * j] for j in range(nu)])
        x = v["x"]
        par = ca.vertcat(x[2], x[8], v["force"][2] / p.mass, *ffs, *[outer[2, k] for k in range(1, n + 1)],
                         *self.weights(v, s.dt))
        return par, lo, hi, ffs

    def held_collective(self, v):
        """The collective between two altitude solves: the held correction on the current feed-forward."""
        inner = v["inner"]
        phi, theta, g_eff = self.tilt_feedforward(inner[0:3, 1], inner[3:6, 1], v["x"][5], v["force"])
        phi, theta = self.limit_tilt(phi + v["d_pos"][0], theta + v["d_pos"][1])
        c_lo, c_hi = self.collective_bounds(v)
        return ca.fmin(ca.fmax(self.collective_feedforward(phi, theta, g_eff) + v["d_alt"], c_lo), c_hi)

    # -- attitude ---------------------------------------------------------------------------------
    @cached_property
    def attitude(self) -> SubProblem:
        s, p = self.s, self.params
        n, nu = s.horizon, s.control_horizon
        d = ca.SX.sym("d", 3 * nu)
        # parameters: eta, deta (6); per k<N: differential feed-forward (3); per k=1..N: angle refs (3); weights
        par = ca.SX.sym("p", 6 + 3 * n + 3 * n + n)
        ff = ca.reshape(par[6:6 + 3 * n], 3, n)
        ref = ca.reshape(par[6 + 3 * n:6 + 6 * n], 3, n)
        w = par[6 + 6 * n:]

        def f(xs, diff):
            # The plant's own equations; the collective does not enter the rotational dynamics.
            full = ca.vertcat(0, 0, 0, xs[0:3], 0, 0, 0, xs[3:6])
            u = ca.vertcat(-diff[1] + diff[2], -diff[0] - diff[2], diff[1] + diff[2], diff[0] - diff[2])
            xdot = state_derivative(full, u, p)
            return ca.vertcat(xdot[3:6], xdot[9:12])

        res, xs = [], par[0:6]
        h = s.attitude_dt
        for k in range(n):
            j = self.block(k, h)
            # Semi-implicit Euler: rates first, then angles with the new rates. A quarter of RK4's cost
            # (this rollout dominates the controller's arithmetic) and stable on the fast rotational modes.
            rates = xs[3:6] + h * f(xs, ff[:, k] + d[3 * j:3 * j + 3])[3:6]
            xs = ca.vertcat(xs[0:3] + h * rates, rates)
            res.append(ca.sqrt(w[k + 1] if k + 1 < n else s.p) * (xs[0:3] - ref[:, k]) * ca.DM([1, 1, s.yaw_weight]))
        scale = p.u_max / PAPER_INPUT_SCALE
        res.append(math.sqrt(s.r) * d / scale)
        return SubProblem("attitude", ca.Function("attitude_residual", [d, par], [ca.vertcat(*res)]), scale)

    def attitude_setup(self, v, collective):
        s, p = self.s, self.params
        n, nu = s.horizon, s.control_horizon
        h = s.attitude_dt
        inner = v["inner"]
        psi = v["x"][5]
        angles = []
        for j in range(self.n_inner):  # grid index j <-> time t + (j - 1) h
            phi, theta, _ = self.tilt_feedforward(inner[0:3, j], inner[3:6, j], psi, v["force"])
            # The position MPC's first move, held between its solves (psi_ref = 0).
            angles.append((*self.limit_tilt(phi + v["d_pos"][0], theta + v["d_pos"][1]), 0.0))
        ffs, refs = [], []
        for k in range(n):
            i = k + 1
            eta = angles[i]
            deta = [(angles[i + 1][a] - angles[i - 1][a]) / (2 * h) for a in range(3)]
            ddeta = [(angles[i + 1][a] - 2 * angles[i][a] + angles[i - 1][a]) / h**2 for a in range(3)]
            tau = torque_for_euler_motion(eta, deta, ddeta, p)
            ffs += [tau[0] / (2 * p.arm_length * p.thrust_coeff), tau[1] / (2 * p.arm_length * p.thrust_coeff),
                    tau[2] / (4 * p.drag_coeff)]
            refs += list(angles[k + 2])
        box_lo, box_hi = self.differential_box(v, collective)
        lo = ca.vertcat(*[box_lo[a] - ffs[3 * j + a] for j in range(nu) for a in range(3)])
        hi = ca.vertcat(*[box_hi[a] - ffs[3 * j + a] for j in range(nu) for a in range(3)])
        x = v["x"]
        par = ca.vertcat(x[3], x[4], x[5], x[9], x[10], x[11], *ffs, *refs, *self.weights(v, h, impc=s.impc_on_attitude))
        return par, lo, hi, ffs

    def differential_box(self, v, collective):
        """Bounds on the roll, pitch and yaw differential inputs that keep every rotor inside its
        rate-limited bounds around ``collective``.

        Rotor i gets ``c + (mixing row i) . (d_roll, d_pitch, d_yaw)`` (see :meth:`mix`). Yaw has the
        weakest torque and the lowest priority: its differential may move by only ``yaw_share`` of the
        rate limit per step, toward the range where both rotor pairs' sums stay in bounds and
        ``|d_yaw| <= yaw_authority * min(c, u_max - c)``, and roll and pitch get the box that keeps
        every rotor in bounds for any yaw differential in that range.
        """
        s, p = self.s, self.params
        lo_rot, hi_rot = self.rotor_bounds(v)
        c = collective
        lo1, lo2, lo3, lo4 = (lo_rot[i] for i in range(4))
        hi1, hi2, hi3, hi4 = (hi_rot[i] for i in range(4))
        y_lo = ca.fmax((lo1 + lo3) / 2 - c, c - (hi2 + hi4) / 2)
        y_hi = ca.fmax(ca.fmin((hi1 + hi3) / 2 - c, c - (lo2 + lo4) / 2), y_lo)
        u_prev = v["u_prev"]
        yaw_prev = (u_prev[0] - u_prev[1] + u_prev[2] - u_prev[3]) / 4
        step = s.yaw_share * p.du_max
        cap = s.yaw_authority * ca.fmax(ca.fmin(c, p.u_max - c), 0.0)
        allowed_lo = _clamp(-cap, y_lo, y_hi)
        allowed_hi = _clamp(cap, allowed_lo, y_hi)
        # Toward the allowed range at the yaw rate; the rotor bounds (Y) come first.
        yaw_lo = _clamp(_clamp(allowed_lo, yaw_prev - step, yaw_prev + step), y_lo, y_hi)
        yaw_hi = _clamp(_clamp(allowed_hi, yaw_prev - step, yaw_prev + step), y_lo, y_hi)
        roll_lo = ca.fmax(lo4 - c + yaw_hi, c - hi2 - yaw_lo)
        roll_hi = ca.fmin(hi4 - c + yaw_lo, c - lo2 - yaw_hi)
        pitch_lo = ca.fmax(lo3 - c - yaw_lo, c + yaw_hi - hi1)
        pitch_hi = ca.fmin(hi3 - c - yaw_hi, c + yaw_lo - lo1)
        box_lo, box_hi = [], []
        for lo_, hi_ in ((roll_lo, roll_hi), (pitch_lo, pitch_hi), (yaw_lo, yaw_hi)):
            mid = (lo_ + hi_) / 2
            box_lo.append(ca.fmin(lo_, mid))
            box_hi.append(ca.fmax(hi_, mid))
        return box_lo, box_hi

    def saturating_mixer(self) -> ca.Function:
        """``(u_prev, collective, differential) -> u``: the cascade's priorities and bounds applied to
        any collective and differential command (the LQR baseline uses it)."""
        u_prev, c, d = ca.SX.sym("u_prev", 4), ca.SX.sym("c"), ca.SX.sym("d", 3)
        v = {"u_prev": u_prev}
        c_lo, c_hi = self.collective_bounds(v)
        c_sat = ca.fmin(ca.fmax(c, c_lo), c_hi)
        box_lo, box_hi = self.differential_box(v, c_sat)
        d_sat = ca.fmin(ca.fmax(d, ca.vertcat(*box_lo)), ca.vertcat(*box_hi))
        return ca.Function("saturating_mixer", [u_prev, c, d], [self.mix(v, c_sat, d_sat)])

    def inner_setup(self, z):
        """From the packed inner input: the unpacked fields (with the updated force estimate), the
        held collective, and the attitude problem's parameters, bounds and feed-forward."""
        s = self.s
        v = self.unpack_inner(z)
        v["force"] = force_update(self.params, s.control_dt, s.observer_gain, v["x"], v["x_prev"], v["u_prev"],
                                  v["force"], v["observe"])
        collective = self.held_collective(v)
        par, lo, hi, att_ff = self.attitude_setup(v, collective)
        return v, collective, par, lo, hi, att_ff

    @cached_property
    def step_functions(self) -> dict[str, ca.Function]:
        """The symbolic parts of a control step, around the three solves (shared by every solver)."""
        z = ca.SX.sym("z", self.outer_layout.size)
        v = self.unpack_outer(z)
        par, lo, hi, pos_ff = self.position_setup(v)
        position_setup = ca.Function("position_setup", [z], [par, lo, hi])
        d_pos = ca.SX.sym("d_pos", self.n_dec["position"])
        par, lo, hi, _ = self.altitude_setup(v, pos_ff, d_pos)
        altitude_setup = ca.Function("altitude_setup", [z, d_pos], [par, lo, hi])
        z = ca.SX.sym("z", self.inner_layout.size)
        v, collective, par, lo, hi, att_ff = self.inner_setup(z)
        inner_setup = ca.Function("inner_setup", [z], [par, lo, hi, collective, ca.vertcat(*att_ff[0:3]), v["force"]])
        u_prev, c, d = ca.SX.sym("u_prev", 4), ca.SX.sym("c"), ca.SX.sym("d", 3)
        mix = ca.Function("mix", [u_prev, c, d], [self.mix({"u_prev": u_prev}, c, d)])
        return {"position_setup": position_setup, "altitude_setup": altitude_setup, "inner_setup": inner_setup,
                "mix": mix}

    def mix(self, v, collective, differential):
        lo_rot, hi_rot = self.rotor_bounds(v)
        c = collective
        dphi, dtheta, dpsi = differential[0], differential[1], differential[2]
        u = ca.vertcat(c - dtheta + dpsi, c - dphi - dpsi, c + dtheta + dpsi, c + dphi - dpsi)
        return ca.fmin(ca.fmax(u, lo_rot), hi_rot)

    def tables(self, target: Target) -> tuple[TargetTable, TargetTable]:
        """Lookup tables of ``target`` on the outer (``dt / 2``) and attitude (``attitude_dt``) grids."""
        return TargetTable(target, self.s.dt / 2), TargetTable(target, self.s.attitude_dt)

    def outer_inputs(self, z: np.ndarray, t, x, u_prev, table: TargetTable, t_o, alpha, q_i, force) -> None:
        """Write the outer (position, altitude) problems' packed input at flight time ``t`` into ``z``.

        Position at ``t + k dt``; velocity and acceleration at mid-interval ``t + (k + 1/2) dt``: the
        sub-models hold the input over each step, and the input that best reproduces the reference
        over ``[t_k, t_k + dt]`` is the one required at its middle.
        """
        sl = self.outer_layout.slices
        rows = table.window(t, 0, 2 * self.n_outer)
        z[sl["x"]], z[sl["u_prev"]], z[sl["force"]] = x, u_prev, force
        z[sl["t"]], z[sl["t_o"]], z[sl["alpha"]], z[sl["q_i"]] = t, t_o, alpha, q_i
        outer = z[sl["outer"]].reshape(self.n_outer, 9)
        outer[:, 0:3] = rows[0::2, 0:3]
        outer[:, 3:9] = rows[1::2, 3:9]

    def inner_inputs(self, z: np.ndarray, t, x, u_prev, x_prev, force, observe, table: TargetTable, held) -> None:
        """Write the attitude problem's packed input at flight time ``t`` into ``z``."""
        sl = self.inner_layout.slices
        z[sl["x"]], z[sl["u_prev"]], z[sl["x_prev"]], z[sl["force"]] = x, u_prev, x_prev, force
        z[sl["observe"]], z[sl["d_pos"]], z[sl["d_alt"]] = observe, held[:2], held[2]
        z[sl["inner"]].reshape(self.n_inner, 6)[:] = table.window(t, -1, self.n_inner)[:, 3:9]


def box_qp(h, g, lo, hi):
    """Exact minimiser of ``s' h s / 2 + g' s`` over ``lo <= s <= hi`` for small ``n`` (symbolic).

    Every pattern of free / at-lower / at-upper coordinates (``3^n`` of them) gives a candidate: the
    bound coordinates fixed, the free ones from the reduced Newton system. For a convex QP the best
    feasible candidate is the minimiser (the minimiser is one of them, and each is feasible), so no
    active-set iteration can stall and no multipliers are needed.
    """
    n = g.shape[0]
    best, best_value = ca.fmin(ca.fmax(ca.DM.zeros(n), lo), hi), None
    for pattern in itertools.product((0, 1, 2), repeat=n):
        free = ca.DM([1.0 if p == 0 else 0.0 for p in pattern])
        fixed = ca.vertcat(*[0 if p == 0 else (lo[i] if p == 1 else hi[i]) for i, p in enumerate(pattern)])
        rhs = free * (g + h @ fixed)
        h_free = ca.diag(free) @ h @ ca.diag(free) + ca.diag(1 - free)
        step = fixed - ca.solve(h_free, rhs) if sum(p == 0 for p in pattern) else fixed
        feasible = ca.logic_and(ca.mmin(step - lo) >= -1e-12, ca.mmin(hi - step) >= -1e-12)
        value = ca.if_else(feasible, 0.5 * ca.dot(step, h @ step) + ca.dot(g, step), ca.inf)
        if best_value is None:
            best, best_value = ca.if_else(feasible, step, best), value
        else:
            better = value < best_value
            best, best_value = ca.if_else(better, step, best), ca.fmin(value, best_value)
    return best


def positive_definite(h) -> ca.SX:
    """Symbolic test of Sylvester's criterion (all leading principal minors > 0), small ``n``."""
    n = h.shape[0]
    test = ca.SX(1)
    for k in range(1, n + 1):
        test = ca.logic_and(test, ca.det(h[:k, :k]) > 1e-12 * (1 + ca.mmax(ca.fabs(h))) ** k)
    return test


def newton_iteration(problem: SubProblem, exact_hessian: bool) -> ca.Function:
    """One (Gauss-)Newton iteration on ``|r(d, p)|^2`` over ``lo <= d <= hi``:
    ``(d, p, lo, hi) -> (d_next, step)``, ``step`` the largest change in normalised input units.

    The local quadratic model's bound-constrained QP is solved exactly (:func:`box_qp`), so the
    iteration's fixed points are the KKT points IPOPT finds. The model's Hessian is the Gauss-Newton
    ``J'J``, or with ``exact_hessian`` the true Hessian wherever it is positive definite (large
    residuals make Gauss-Newton crawl along flat valleys).
    """
    n = problem.residual.size1_in(0)
    d, par = ca.SX.sym("d", n), ca.SX.sym("p", problem.residual.size1_in(1))
    lo, hi = ca.SX.sym("lo", n), ca.SX.sym("hi", n)
    r = problem.residual(d, par)
    jac = ca.jacobian(r, d)
    hess = jac.T @ jac
    if exact_hessian:
        h_exact = ca.hessian(ca.sumsqr(r) / 2, d)[0]
        hess = ca.if_else(positive_definite(h_exact), h_exact, hess)
    d_next = d + box_qp(hess, jac.T @ r, lo - d, hi - d)
    step = ca.mmax(ca.fabs(d_next - d)) / problem.scale
    return ca.Function(f"{problem.name}_newton_iteration", [d, par, lo, hi], [d_next, step], {"cse": True})


def iterate_until_converged(iteration: ca.Function, max_iterations: int, step_tol: float) -> ca.Function:
    """``(d0, p, lo, hi) -> (d, step, iterations)``: ``iteration`` repeated from ``clip(d0, lo, hi)``
    until its step is below ``step_tol``, or the contraction of the last two steps predicts that the
    next would be (saving the iteration that would only confirm it), or ``max_iterations``.

    Built as a CasADi graph of conditional calls, so the compiled C code stops early by itself: no
    Python in the loop.
    """
    d0, par = ca.MX.sym("d0", iteration.size1_in(0)), ca.MX.sym("p", iteration.size1_in(1))
    lo, hi = ca.MX.sym("lo", iteration.size1_in(2)), ca.MX.sym("hi", iteration.size1_in(3))
    d_s, p_s, lo_s, hi_s, step_s = (ca.SX.sym(n, iteration.size1_in(i) if i < 4 else 1)
                                    for i, n in enumerate(("d", "p", "lo", "hi", "step")))
    d_next, step_next = iteration(d_s, p_s, lo_s, hi_s)
    run = ca.Function(f"{iteration.name()}_run", [d_s, p_s, lo_s, hi_s, step_s], [d_next, step_next])
    keep = ca.Function(f"{iteration.name()}_keep", [d_s, p_s, lo_s, hi_s, step_s], [d_s, step_s])
    maybe = ca.Function.conditional(f"{iteration.name()}_maybe", [keep, run], keep)
    d = ca.fmin(ca.fmax(d0, lo), hi)
    step, previous, active, count = ca.MX(ca.inf), ca.MX(ca.inf), ca.MX(1), ca.MX(0)
    for _ in range(max_iterations):
        d, new_step = maybe(active, d, par, lo, hi, step)
        count = count + active
        # "not >" also stops on NaN, which the caller rejects.
        converged = ca.logic_or(ca.logic_not(new_step > step_tol),
                                ca.logic_and(previous < ca.inf, new_step * new_step < 0.5 * step_tol * previous))
        previous = ca.if_else(active, new_step, previous)
        step = new_step
        active = ca.logic_and(active, ca.logic_not(converged))
    return ca.Function(f"{iteration.name()}_solve", [d0, par, lo, hi], [d, step, count])


class NewtonSolver:
    """The fast solver: :func:`newton_iteration` under :func:`iterate_until_converged`, compiled to C.

    ``step_tol`` is in normalised input units (1e-4 = 2e-5 ``u_max``)."""

    def __init__(self, problem: SubProblem, max_iterations: int, exact_hessian: bool, step_tol: float = 1e-4):
        self.function = iterate_until_converged(newton_iteration(problem, exact_hessian), max_iterations, step_tol)
        self.max_iterations = max_iterations
        self.step_tol = step_tol

    @cached_property
    def _solve(self) -> NumericFunction:
        # Compiled on first use only: in flight the cascade calls ``function`` inside its fused steps.
        return compiled(self.function)

    def solve(self, par: np.ndarray, lo: np.ndarray, hi: np.ndarray, warm: np.ndarray) -> tuple[np.ndarray, float]:
        """The solution and the size of its last step (a standalone solve, outside a control step)."""
        d, step, _ = self._solve(warm, par, lo, hi)
        return d, float(step[0])


class CascadeMPC(Controller):
    """Standard MPC (``q_i = 0``) or IMPC (``q_i > 0``) as the paper's three-MPC cascade.

    Two rates: the position and altitude MPCs are solved every ``dt`` and their first moves held; the
    attitude MPC and the mixer run every ``control_dt``. Everything symbolic (the packed inputs'
    unpacking, the feed-forward, the bounds, the residuals, the observer, the mixer) is built once
    per :class:`MPCSettings` structure and compiled to C; ``t_o``, ``alpha`` and ``q_i`` are run-time
    parameters, so setting :attr:`t_o` between or during flights rebuilds nothing. Each sub-problem
    is solved by a :class:`NewtonSolver` (:class:`~impc_gym.controllers.reference.ReferenceCascadeMPC`
    swaps in IPOPT and changes nothing else).

    A non-finite solution is a failure: the previous input (or the previous held outer moves) is kept
    and ``stats.failures`` counts it. A finite solution whose last step exceeds ``convergence_tol`` is
    feasible and applied; ``stats.unconverged`` counts it.
    """

    _cache: dict = {}
    builds = 0
    """How many compiled cascades this process has built (changing ``t_o`` must not add any)."""

    def __init__(self, params: QuadrotorParams | None = None, settings: MPCSettings | None = None):
        params = params or QuadrotorParams()
        settings = settings or MPCSettings()
        super().__init__(params, settings.control_dt)
        self.settings = settings
        self.problems = CascadeProblems(params, settings)
        self.name = "impc" if settings.q_i > 0 else "mpc"
        self._t_o = settings.t_o
        self._alpha = settings.alpha
        self._q_i = settings.q_i
        self.outer_every = round(settings.dt / settings.control_dt)
        self.solvers = self._make_solvers()
        self._steps = self._fused_steps()
        self._outer_z = np.zeros(self.problems.outer_layout.size)
        self._inner_z = self._inner_buffer()
        self._reset_memory()

    @property
    def _functions(self) -> dict[str, NumericFunction]:
        """The compiled setups and mixer on their own (the IPOPT reference solves between them);
        compiled on first use, since the fast path has them inside its fused steps."""
        key = ("setups", self.params, self.settings.structure)
        if key not in CascadeMPC._cache:
            CascadeMPC._cache[key] = {name: compiled(fn) for name, fn in self.problems.step_functions.items()}
        return CascadeMPC._cache[key]

    def _make_solvers(self) -> dict:
        key = ("solvers", self.params, self.settings.structure)
        if key not in CascadeMPC._cache:
            s, pr = self.settings, self.problems
            CascadeMPC._cache[key] = {
                "position": NewtonSolver(pr.position, s.outer_iterations, exact_hessian=True),
                "altitude": NewtonSolver(pr.altitude, s.outer_iterations, exact_hessian=True),
                "attitude": NewtonSolver(pr.attitude, s.attitude_iterations, exact_hessian=False),
            }
        return CascadeMPC._cache[key]

    @property
    def t_o(self) -> float | None:
        """The IMPC time parameter (``None`` for the standard MPC, whose ``q_i`` is 0)."""
        return self._t_o if self._q_i > 0 else None

    @t_o.setter
    def t_o(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and 0.0 <= value <= 100.0):
            raise ValueError(f"t_o must be a finite number in [0, 100] s, got {value!r}")
        self._t_o = value

    def reset(self, target, u0=None) -> None:
        super().reset(target, u0)
        self._outer_table, self._inner_table = self.problems.tables(target)
        self._reset_memory()

    def _reset_memory(self) -> None:
        self._warm_outer = np.zeros(self.problems.n_dec["position"] + self.problems.n_dec["altitude"])
        self._warm_attitude = np.zeros(self.problems.n_dec["attitude"])
        self._held = np.zeros(3)  # roll, pitch and collective corrections of the outer MPCs' first moves
        self._force = np.zeros(3)
        self._x_prev = np.zeros(12)
        self._calls = 0

    @property
    def force_estimate(self) -> np.ndarray:
        """The observer's current estimate of the external force, N."""
        return self._force.copy()

    def _fused_steps(self) -> dict[str, NumericFunction]:
        """The outer and inner control steps, each one compiled function: setups, solver (with its
        early stop) and mixer in C, so a control step costs one call from Python."""
        key = ("fused", self.params, self.settings.structure)
        if key not in CascadeMPC._cache:
            pr, fn, solvers = self.problems, self.problems.step_functions, self.solvers
            n_pos, n_alt = pr.n_dec["position"], pr.n_dec["altitude"]
            z, warm = ca.MX.sym("z", pr.outer_layout.size), ca.MX.sym("warm", n_pos + n_alt)
            par, lo, hi = fn["position_setup"](z)
            d_pos, step_pos, _ = solvers["position"].function(warm[:n_pos], par, lo, hi)
            par, lo, hi = fn["altitude_setup"](z, d_pos)
            d_alt, step_alt, _ = solvers["altitude"].function(warm[n_pos:], par, lo, hi)
            outer = ca.Function("cascade_outer_step", [z, warm], [ca.vertcat(d_pos, d_alt), ca.fmax(step_pos, step_alt)])
            z, warm = ca.MX.sym("z", pr.inner_layout.size), ca.MX.sym("warm", pr.n_dec["attitude"])
            par, lo, hi, collective, feedforward, force = fn["inner_setup"](z)
            d_att, step, _ = solvers["attitude"].function(warm, par, lo, hi)
            u = fn["mix"](z[pr.inner_layout.slices["u_prev"]], collective, feedforward + d_att[:3])
            inner = ca.Function("cascade_inner_step", [z, warm], [u, d_att, step, force])
            CascadeMPC._cache[key] = {"outer": compiled(outer), "inner": compiled(inner)}
            CascadeMPC.builds += 1
        return CascadeMPC._cache[key]

    def _inner_buffer(self) -> np.ndarray:
        """Where the packed inner input is written: straight into the compiled step's input."""
        return self._steps["inner"].inputs[0]

    def _solve_outer(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        """Position then altitude problem; returns their decisions and the larger last step."""
        step_fn = self._steps["outer"]
        step_fn.inputs[0][:] = z
        step_fn.inputs[1][:] = self._warm_outer
        decisions, step = step_fn.evaluate()
        return decisions.copy(), float(step[0])

    def _solve_inner(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        """Observer, attitude problem and mixer; returns input, decisions, last step, force estimate."""
        step_fn = self._steps["inner"]
        if z is not step_fn.inputs[0]:
            step_fn.inputs[0][:] = z
        step_fn.inputs[1][:] = self._warm_attitude
        u, d_att, step, force = step_fn.evaluate()
        return u.copy(), d_att.copy(), float(step[0]), force.copy()

    def compute(self, t: float, x: np.ndarray) -> np.ndarray:
        pr, tol = self.problems, self.settings.convergence_tol
        if self._calls % self.outer_every == 0:
            # The force estimate is the previous step's: the observer runs with the attitude MPC.
            pr.outer_inputs(self._outer_z, t, x, self.u_prev, self._outer_table, self._t_o, self._alpha, self._q_i,
                            self._force)
            decisions, step = self._solve_outer(self._outer_z)
            if math.isfinite(decisions.sum()):
                self._warm_outer = decisions
                self._held = np.array([decisions[0], decisions[1], decisions[pr.n_dec["position"]]])
                self.stats.unconverged += int(step > tol)
            else:
                self.stats.failures += 1
                self._warm_outer = np.zeros_like(self._warm_outer)
        pr.inner_inputs(self._inner_z, t, x, self.u_prev, self._x_prev, self._force, float(self._calls > 0),
                        self._inner_table, self._held)
        self._calls += 1
        u, decisions, step, force = self._solve_inner(self._inner_z)
        self.stats.steps += 1
        if math.isfinite(u.sum() + decisions.sum() + force.sum()):  # NaN and inf propagate through the sum
            self.u_prev = u
            self._warm_attitude = decisions
            self._force = force
            self.stats.unconverged += int(step > tol)
        else:
            self.stats.failures += 1
            self._warm_attitude = np.zeros_like(self._warm_attitude)
        self._x_prev = np.array(x, float)
        return self.u_prev.copy()

"""Formulation of the paper's three-MPC cascade (Fig. 2): the position x/y, altitude z and attitude
(phi, theta, psi) sub-problems, their feed-forward, bounds and reference exchange, and the mixer.

Each sub-MPC is the paper's cost (section II-A) on its own nonlinear sub-model, taken from the plant's
equations, with prediction horizon ``N`` and control horizon ``N_u`` (move blocking, :func:`block_starts`)::

    J = sum_{k=1}^{N-1} m_k (q |e_k|^2 + q_v |ev_k|^2)  +  p |e_N|^2 + q_v |ev_N|^2  +  r sum_{j<N_u} |du_j|^2

* ``e_k`` are the tracked outputs minus the reference (x, y / z / phi, theta, psi), ``ev_k`` the
  velocity error against the target's (position and altitude, weight ``velocity_weight``); the error
  at ``k = 0`` is measured, not decided, so it is left out. With the identified attitude model the
  position MPC adds a penalty on planned tilt beyond the cone (:data:`~impc_gym.controllers.tilt.CONE_WEIGHT`).
* The decision ``du`` is the input relative to the feed-forward input the target's motion requires on
  the same sub-model (tilt, thrust, torques): penalising the raw input leaves a steady lag behind a
  moving target. It is in the paper's normalised input units, so one weight means the same in all three.
* IMPC multiplies the stage weights of the position and altitude MPCs (and of the attitude MPC with
  ``impc_on_attitude``) by ``m_k = 1 + q_i |exp(-alpha (t_k - t_o)) - 1|`` (:mod:`impc_gym.controllers.impc`);
  MPC is the same controller with ``q_i = 0``.

The position MPC predicts the realised tilt as commanded (``attitude_model="instant"``) or as the
feed-forward tilt plus the attitude loop's identified second-order response to its correction
(``"identified"``, :mod:`impc_gym.controllers.cascade.identification`). The position and altitude MPCs
are solved every ``dt`` and their first moves held; the attitude MPC and the mixer run every
``control_dt``. The position MPC's first tilt correction is the attitude MPC's reference on top of the
feed-forward tilt (:mod:`impc_gym.controllers.tilt`); the altitude MPC chooses the collective inside a
share of the rotors' rate windows, compensating the predicted tilt; the attitude MPC chooses the
differentials inside the box that keeps every rotor in bounds, yaw last. All three use the force and
mass-scale estimate (:mod:`impc_gym.controllers.observer`). ``docs/controllers.md`` gives the reasons.
"""

from __future__ import annotations

import math
from functools import cached_property

import casadi as ca
import numpy as np

from impc_gym.controllers.cascade.settings import MPCSettings
from impc_gym.controllers.impc import ImpcTerm, stage_multipliers
from impc_gym.controllers.layout import Layout
from impc_gym.controllers.observer import ESTIMATE_SIZE, Transition, estimate_update
from impc_gym.controllers.solver import SubProblem
from impc_gym.controllers.tilt import CONE_WEIGHT, collective_feedforward, tilt_excess, tilt_feedforward
from impc_gym.core.plant import PAPER_INPUT_SCALE, QuadrotorParams, rk4_step, state_derivative, torque_for_euler_motion
from impc_gym.core.prediction import TargetTable, target_table
from impc_gym.core.scenarios import Target

ACCELERATION_JUMP = 0.05
"""Second difference of the target's acceleration over three attitude grid points (m/s^2) beyond which
it jumps between them (:meth:`CascadeProblems.acceleration_jump`), and the stage gets no torque
feed-forward. Why 0.05: a smooth target's second difference is ``h^2 a''``, some 2e-3 m/s^2 at most on
the sampler's targets, while the torque impulse of a jump grows by about 17 rotor rate limits per
m/s^2, so a jump below the threshold moves the feed-forward by less than one rate limit."""

RUNTIME_FIELDS = ("q", "p", "r", "velocity_weight", "attitude_r", "yaw_weight", "outer_iterations")
""":class:`MPCSettings` fields that are run-time inputs of the compiled functions, not part of their
code (:attr:`MPCSettings.structure`): every weight and the tilt cone a tuning varies, and the outer
problems' iteration cap (up to :data:`~impc_gym.controllers.cascade.settings.OUTER_ITERATION_CAPACITY`)."""

POSITION_WEIGHTS = ("q", "p", "velocity_weight", "r")
"""The run-time settings the position problem's residual reads, at the end of its parameters."""

OUTER_WEIGHTS = ("q", "p", "velocity_weight", "r")
"""The same for the altitude problem."""

ATTITUDE_WEIGHTS = ("q", "p", "yaw_weight", "attitude_r")
"""The same for the attitude problem."""

OUTER_COLUMN = 15
"""Target rows per outer grid point k: position at ``t + k dt``, velocity and acceleration at
``t + (k + 1/2) dt``, velocity and acceleration at ``t + k dt``."""

POSITION_SUBSTEP = 0.05
"""Largest RK4 step of the position model, s. The reason for this value: at the identified attitude
response's natural frequency (about 10 rad/s) it keeps ``omega * h`` near 0.5, where RK4's error per
step is ~1e-4 of the state change; halved steps double the position model's cost and moved flight
times only as much as any change moves a threshold crossing."""


def block_starts(horizon: int, control_horizon: int, spread: bool) -> list[int]:
    """First prediction step of each of the ``control_horizon`` move blocks over ``horizon`` steps.

    Args:
        horizon: prediction steps ``N``.
        control_horizon: moves ``N_u`` (``1 <= N_u <= N``).
        spread: ``False``: the paper's blocking, one step per move and the last move held to the end
            of the horizon. ``True``: block lengths that grow by one ratio ``r`` from one step, so the
            moves cover the whole horizon (``1 + r + ... + r^(N_u - 1) = N``; the block ends rounded
            down to whole steps, each block at least one step): the plan can still change its input
            late in the horizon, where the paper's blocking holds one move for ``N - N_u + 1`` steps.
    """
    if not spread or control_horizon in (1, horizon):
        return list(range(control_horizon))
    # The ratio is the root above 1 of r^N_u - N r + N - 1 = (r - 1) (1 + r + ... + r^(N_u - 1) - N).
    roots = np.roots([1.0] + [0.0] * (control_horizon - 2) + [-float(horizon), horizon - 1.0])
    ratio = float(max(root.real for root in roots if abs(root.imag) < 1e-9))
    ends = np.cumsum([ratio**j for j in range(control_horizon)])
    starts = [0]
    for j in range(1, control_horizon):
        # Rounded down, so rounding lengthens the later blocks; at least one step per block, and
        # room for one step for each block after it.
        starts.append(min(max(int(math.floor(ends[j - 1] + 1e-9)), starts[-1] + 1), horizon - (control_horizon - j)))
    return starts


def _clamp(x, lo, hi):
    """``x`` clipped into ``[lo, hi]`` (``hi`` when ``lo > hi``)."""
    return ca.fmin(ca.fmax(x, lo), hi)


class CascadeProblems:
    """Symbolic construction of the three sub-problems, shared by the fast and reference solvers.

    Two packed inputs, one per rate of the cascade:

    * ``outer`` (position and altitude MPCs, every ``dt``): state, previous input, flight time ``t``,
      ``t_o``, ``alpha``, ``q_i``, force and mass-scale estimate, the attitude response (gain,
      natural frequency, damping), and :data:`OUTER_COLUMN` target rows per ``k = 0..N``.
    * ``inner`` (observer, attitude MPC and mixer, every ``control_dt``): state, previous input,
      previous state and packed estimate (for the observer), the target's velocity and acceleration
      at ``t + j attitude_dt``, ``j = -1..N+1`` (6 per column), and the outer MPCs' held first moves
      (roll/pitch and collective corrections).
    """

    def __init__(self, params: QuadrotorParams, settings: MPCSettings):
        self.params = params
        self.s = settings
        n, nu = settings.horizon, settings.control_horizon
        self.n_outer = n + 1
        self.attitude_steps = settings.attitude_horizon or n
        self.n_inner = self.attitude_steps + 3
        self.n_dec = {"position": 2 * nu, "altitude": nu, "attitude": 3}
        self.outer_layout = Layout(x=12, u_prev=4, t=1, t_o=1, alpha=1, q_i=1, estimate=4, response=3,
                                   tuning=len(RUNTIME_FIELDS), outer=OUTER_COLUMN * self.n_outer)
        self.inner_layout = Layout(x=12, u_prev=4, x_prev=12, estimate=ESTIMATE_SIZE, observe=1,
                                   tuning=len(RUNTIME_FIELDS), inner=6 * self.n_inner, d_pos=2, d_alt=1)
        self.tuning = np.array([float(getattr(settings, name)) for name in RUNTIME_FIELDS])
        """The run-time settings (:data:`RUNTIME_FIELDS`) as the packed inputs carry them."""
        self.identified = settings.attitude_model == "identified"
        self.block_start = block_starts(n, nu, settings.move_blocking == "spread")
        self.block_of = [max(j for j, start in enumerate(self.block_start) if start <= k) for k in range(n)]
        """Block of each prediction step (the move in force there)."""

    def _outer_weights(self, runtime: dict) -> dict:
        """The position and altitude problems' weights: the run-time inputs ``runtime``, or the
        settings' own numbers where they are compiled in (:attr:`MPCSettings.outer_weights_at_run_time`)."""
        if self.s.outer_weights_at_run_time:
            return runtime
        return {name: getattr(self.s, name) for name in runtime}

    @staticmethod
    def _tuning(v) -> dict:
        return {name: v["tuning"][i] for i, name in enumerate(RUNTIME_FIELDS)}

    def unpack_outer(self, z) -> dict:
        v = self.outer_layout.unpack(z)
        v["w"] = self._tuning(v)
        v["outer"] = ca.reshape(v["outer"], OUTER_COLUMN, self.n_outer)  # column k: row k of the block
        v["force"], v["mass_scale"] = v["estimate"][0:3], v["estimate"][3]
        return v

    def unpack_inner(self, z) -> dict:
        v = self.inner_layout.unpack(z)
        v["w"] = self._tuning(v)
        v["inner"] = ca.reshape(v["inner"], 6, self.n_inner)
        return v

    def multipliers(self, v, step, impc: bool = True, steps: int | None = None):
        """Stage weight multipliers ``m_k``, k < ``steps`` (default ``N``): the IMPC term where
        ``impc``, else 1."""
        steps = steps or self.s.horizon
        if not impc:
            return [1.0] * steps
        return stage_multipliers(v["t"], v["t_o"], v["alpha"], v["q_i"], self.s.time_reading, step, steps)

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

    # -- position ---------------------------------------------------------------------------------
    POSITION_STATE = 16
    """Leading position parameters: x, y, vx, vy, psi, F_x / m, F_y / m, drag_x / m, drag_y / m (m the
    estimated mass), the attitude deviation state (roll, roll rate, pitch, pitch rate) and the response
    (gain, natural frequency, damping)."""

    def _position_parameters(self, par):
        n, o = self.s.horizon, self.POSITION_STATE
        w = o + 8 * n
        return {"state": par[0:4], "psi": par[4], "force": par[5:7], "drag": par[7:9], "deviation": par[9:13],
                "response": par[13:16], "ff": ca.reshape(par[o:o + 3 * n], 3, n),
                "ref": ca.reshape(par[o + 3 * n:o + 7 * n], 4, n), "m": par[o + 7 * n:w],
                "w": {name: par[w + i] for i, name in enumerate(POSITION_WEIGHTS)}}

    def position_rollout(self, par, d):
        """The position model from the packed parameters under the tilt corrections ``d``: states
        ``[x, y, vx, vy]`` at ``k = 1..N`` and the mean realised (roll, pitch) of each step ``k < N``."""
        s = self.s
        v = self._position_parameters(par)
        psi = v["psi"]
        gain, omega, damping = v["response"][0], v["response"][1], v["response"][2]

        def acceleration(phi, theta, g_eff):
            # Thrust m g_eff / (cos phi cos theta) along the body z axis.
            thrust_acc = g_eff / (ca.cos(phi) * ca.cos(theta))
            return thrust_acc * ca.vertcat(ca.cos(psi) * ca.sin(theta) * ca.cos(phi) + ca.sin(psi) * ca.sin(phi),
                                           ca.sin(psi) * ca.sin(theta) * ca.cos(phi) - ca.cos(psi) * ca.sin(phi))

        def translational(xs, acc):
            return ca.vertcat(xs[2], xs[3], acc[0] - v["drag"][0] * xs[2] + v["force"][0],
                              acc[1] - v["drag"][1] * xs[3] + v["force"][1])

        def with_response(xs, u):
            # u: corrections (2), feed-forward roll, pitch, g_eff; xs: position state and deviation.
            dev = xs[4:8]
            acc = acceleration(u[2] + dev[0], u[3] + dev[2], u[4])
            return ca.vertcat(translational(xs[0:4], acc),
                              dev[1], omega**2 * (gain * u[0] - dev[0]) - 2 * damping * omega * dev[1],
                              dev[3], omega**2 * (gain * u[1] - dev[2]) - 2 * damping * omega * dev[3])

        substeps = max(1, math.ceil(s.dt / POSITION_SUBSTEP - 1e-9))
        xs = ca.vertcat(v["state"], v["deviation"]) if self.identified else v["state"]
        states, tilts = [], []
        for k in range(s.horizon):
            j = self.block_of[k]
            ff = v["ff"][:, k]
            correction = d[2 * j:2 * j + 2]
            if self.identified:
                start = xs[4:8]
                u = ca.vertcat(correction, ff)
                for _ in range(substeps):
                    xs = rk4_step(with_response, xs, u, s.dt / substeps)
                tilts.append((ff[0] + (start[0] + xs[4]) / 2, ff[1] + (start[2] + xs[6]) / 2))
            else:
                phi, theta = ff[0] + correction[0], ff[1] + correction[1]
                xs = rk4_step(translational, xs, acceleration(phi, theta, ff[2]), s.dt)
                tilts.append((phi, theta))
            states.append(xs[0:4])
        return states, tilts

    @cached_property
    def position(self) -> SubProblem:
        s = self.s
        n = s.horizon
        d = ca.SX.sym("d", self.n_dec["position"])
        par = ca.SX.sym("p", self.POSITION_STATE + 8 * n + len(POSITION_WEIGHTS))
        v = self._position_parameters(par)
        w = self._outer_weights(v["w"])
        states, _ = self.position_rollout(par, d)
        res = []
        for k, xs in enumerate(states):
            last = k + 1 == n
            res.append(ca.sqrt(w["p"] if last else w["q"] * v["m"][k + 1]) * (xs[0:2] - v["ref"][0:2, k]))
            if s.velocity_weight > 0:
                res.append(ca.sqrt(w["velocity_weight"] * (1 if last else v["m"][k + 1])) * (xs[2:4] - v["ref"][2:4, k]))
        scale = 2 * s.max_tilt / PAPER_INPUT_SCALE
        res.append(ca.sqrt(w["r"]) * d / scale)
        residual = ca.Function("position_residual", [d, par], [ca.vertcat(*res)])
        if not self.identified:
            return SubProblem("position", residual, scale)
        # The attitude loop scales any reference into the tilt cone; a plan beyond it would be
        # realised differently from how it was predicted. A penalty keeps the plan inside (smooth
        # enough for Gauss-Newton, unlike modelling the scaling itself). The planned tilt is the
        # feed-forward plus the decision, so the penalty is convex in the decisions and the solver
        # takes its exact Hessian.
        penalty = 0
        for k in range(n):
            j = self.block_of[k]
            penalty += CONE_WEIGHT * tilt_excess(v["ff"][0, k] + d[2 * j], v["ff"][1, k] + d[2 * j + 1], s.max_tilt,
                                                 scale) ** 4
        return SubProblem("position", residual, scale, ca.Function("position_cone_penalty", [d, par], [penalty]))

    def position_setup(self, v):
        s, p = self.s, self.params
        n = s.horizon
        x, outer = v["x"], v["outer"]
        psi, force, mass_scale = x[5], v["force"], v["mass_scale"]
        ffs, lo, hi = [], [], []
        for k in range(n):
            ffs += [*tilt_feedforward(self.params, outer[3:6, k], outer[6:9, k], psi, force, mass_scale)]
        for start in self.block_start:
            for a in range(2):
                lo.append(-s.max_tilt - ffs[3 * start + a])
                hi.append(s.max_tilt - ffs[3 * start + a])
        # The attitude's deviation from the feed-forward tilt now, and its rate.
        now = tilt_feedforward(self.params, outer[9:12, 0], outer[12:15, 0], psi, force, mass_scale)
        rate = [(ffs[a] - now[a]) / (s.dt / 2) for a in range(2)]
        deviation = [x[3] - now[0], x[9] - rate[0], x[4] - now[1], x[10] - rate[1]]
        refs = []
        for k in range(1, n + 1):
            refs += [outer[0, k], outer[1, k], outer[9, k], outer[10, k]]
        m = p.mass * mass_scale
        par = ca.vertcat(x[0], x[1], x[6], x[7], psi, force[0] / m, force[1] / m, p.linear_drag[0] / m,
                         p.linear_drag[1] / m, *deviation, v["response"], *ffs, *refs, *self.multipliers(v, s.dt),
                         *(v["w"][name] for name in POSITION_WEIGHTS))
        return par, ca.vertcat(*lo), ca.vertcat(*hi), ffs

    # -- altitude ---------------------------------------------------------------------------------
    @cached_property
    def altitude(self) -> SubProblem:
        s, p = self.s, self.params
        n = s.horizon
        d = ca.SX.sym("d", self.n_dec["altitude"])
        # parameters: z, vz, F_z / m, drag_z / m, thrust per collective / m; per k<N: c_ff, cos(phi) cos(theta);
        # per k=1..N: z_ref, vz_ref; multipliers k<N; the weights (OUTER_WEIGHTS)
        o = 5
        par = ca.SX.sym("p", o + 2 * n + 2 * n + n + len(OUTER_WEIGHTS))
        ff = ca.reshape(par[o:o + 2 * n], 2, n)
        ref = ca.reshape(par[o + 2 * n:o + 4 * n], 2, n)
        m = par[o + 4 * n:o + 5 * n]
        w = self._outer_weights({name: par[o + 5 * n + i] for i, name in enumerate(OUTER_WEIGHTS)})

        def f(xs, a):
            return ca.vertcat(xs[1], par[4] * a[0] * a[1] - p.g - par[3] * xs[1] + par[2])

        res, xs = [], par[0:2]
        for k in range(n):
            j = self.block_of[k]
            last = k + 1 == n
            xs = rk4_step(f, xs, ca.vertcat(ff[0, k] + d[j], ff[1, k]), s.dt)
            res.append(ca.sqrt(w["p"] if last else w["q"] * m[k + 1]) * (xs[0] - ref[0, k]))
            if s.velocity_weight > 0:
                res.append(ca.sqrt(w["velocity_weight"] * (1 if last else m[k + 1])) * (xs[1] - ref[1, k]))
        scale = p.u_max / PAPER_INPUT_SCALE
        res.append(ca.sqrt(w["r"]) * d / scale)
        return SubProblem("altitude", ca.Function("altitude_residual", [d, par], [ca.vertcat(*res)]), scale)

    def altitude_setup(self, v, pos_par, pos_ff, d_pos):
        s, p = self.s, self.params
        n = s.horizon
        outer, mass_scale = v["outer"], v["mass_scale"]
        if self.identified:
            _, tilts = self.position_rollout(pos_par, d_pos)
        else:
            tilts = [self.limit_tilt(pos_ff[3 * k] + d_pos[2 * self.block_of[k]],
                                     pos_ff[3 * k + 1] + d_pos[2 * self.block_of[k] + 1])
                     for k in range(n)]
        ffs = []
        for k, (phi, theta) in enumerate(tilts):
            ffs += [collective_feedforward(self.params, phi, theta, pos_ff[3 * k + 2], mass_scale), ca.cos(phi) * ca.cos(theta)]
        # The first move within the rotors' rate-limited windows; later ones (5 control steps on) anywhere
        # in the range the attitude reserve leaves.
        c_lo, c_hi = self.collective_bounds(v)
        later = self.block_start[1:]
        lo = [c_lo - ffs[0]] + [s.attitude_reserve * p.u_max - ffs[2 * k] for k in later]
        hi = [c_hi - ffs[0]] + [(1 - s.attitude_reserve) * p.u_max - ffs[2 * k] for k in later]
        x = v["x"]
        m = p.mass * mass_scale
        refs = []
        for k in range(1, n + 1):
            refs += [outer[2, k], outer[11, k]]
        par = ca.vertcat(x[2], x[8], v["force"][2] / m, p.linear_drag[2] / m, 4 * p.thrust_coeff / m, *ffs, *refs,
                         *self.multipliers(v, s.dt), *(v["w"][name] for name in OUTER_WEIGHTS))
        return par, ca.vertcat(*lo), ca.vertcat(*hi), ffs

    def held_collective(self, v):
        """The collective between two altitude solves: the held correction on the current feed-forward.

        The feed-forward compensates the tilt the altitude MPC predicted: with the identified model
        the measured tilt (the reference leads it, and compensating the reference's tilt would climb),
        with the instant model the commanded one (the two are the same in that model).
        """
        inner = v["inner"]
        phi, theta, g_eff = tilt_feedforward(self.params, inner[0:3, 1], inner[3:6, 1], v["x"][5], v["force"], v["mass_scale"])
        if self.identified:
            phi, theta = v["x"][3], v["x"][4]
        else:
            phi, theta = self.limit_tilt(phi + v["d_pos"][0], theta + v["d_pos"][1])
        c_lo, c_hi = self.collective_bounds(v)
        return ca.fmin(ca.fmax(collective_feedforward(self.params, phi, theta, g_eff, v["mass_scale"]) + v["d_alt"], c_lo), c_hi)

    # -- attitude ---------------------------------------------------------------------------------
    @cached_property
    def attitude(self) -> SubProblem:
        s, p = self.s, self.params
        n = self.attitude_steps
        d = ca.SX.sym("d", 3)
        # parameters: eta, deta (6); per k<N: differential feed-forward (3); per k=1..N: angle refs (3); multipliers;
        # the weights (ATTITUDE_WEIGHTS)
        par = ca.SX.sym("p", 6 + 3 * n + 3 * n + n + len(ATTITUDE_WEIGHTS))
        ff = ca.reshape(par[6:6 + 3 * n], 3, n)
        ref = ca.reshape(par[6 + 3 * n:6 + 6 * n], 3, n)
        m = par[6 + 6 * n:6 + 7 * n]
        w = {name: par[6 + 7 * n + i] for i, name in enumerate(ATTITUDE_WEIGHTS)}

        def f(xs, diff):
            # The plant's own equations; the collective does not enter the rotational dynamics.
            full = ca.vertcat(0, 0, 0, xs[0:3], 0, 0, 0, xs[3:6])
            u = ca.vertcat(-diff[1] + diff[2], -diff[0] - diff[2], diff[1] + diff[2], diff[0] - diff[2])
            xdot = state_derivative(full, u, p)
            return ca.vertcat(xdot[3:6], xdot[9:12])

        res, xs = [], par[0:6]
        h = s.attitude_dt
        for k in range(n):
            # Semi-implicit Euler: rates first, then angles with the new rates. A quarter of RK4's cost
            # (this rollout dominates the controller's arithmetic) and stable on the fast rotational modes.
            rates = xs[3:6] + h * f(xs, ff[:, k] + d)[3:6]
            xs = ca.vertcat(xs[0:3] + h * rates, rates)
            weight = w["p"] if k + 1 == n else w["q"] * m[k + 1]
            res.append(ca.sqrt(weight) * (xs[0:3] - ref[:, k]) * ca.vertcat(1, 1, w["yaw_weight"]))
        scale = p.u_max / PAPER_INPUT_SCALE
        res.append(ca.sqrt(w["attitude_r"]) * d / scale)
        return SubProblem("attitude", ca.Function("attitude_residual", [d, par], [ca.vertcat(*res)]), scale)

    def attitude_setup(self, v, collective):
        s, p = self.s, self.params
        n = self.attitude_steps
        h = s.attitude_dt
        inner = v["inner"]
        psi = v["x"][5]
        angles = []
        for j in range(self.n_inner):  # grid index j <-> time t + (j - 1) h
            phi, theta, _ = tilt_feedforward(self.params, inner[0:3, j], inner[3:6, j], psi, v["force"], v["mass_scale"])
            # The position MPC's first move, held between its solves (psi_ref = 0).
            angles.append((*self.limit_tilt(phi + v["d_pos"][0], theta + v["d_pos"][1]), 0.0))
        ffs, refs = [], []
        for k in range(n):
            i = k + 1
            eta = angles[i]
            deta = [(angles[i + 1][a] - angles[i - 1][a]) / (2 * h) for a in range(3)]
            ddeta = [(angles[i + 1][a] - 2 * angles[i][a] + angles[i - 1][a]) / h**2 for a in range(3)]
            tau = torque_for_euler_motion(eta, deta, ddeta, p)
            stage_ff = [tau[0] / (2 * p.arm_length * p.thrust_coeff), tau[1] / (2 * p.arm_length * p.thrust_coeff),
                        tau[2] / (4 * p.drag_coeff)]
            # Where the target's acceleration jumps, the reference tilt steps and this torque is an
            # impulse of one stage, many times the rotors' range: a kick no rotor can give, whose
            # clipped remainder knocks the vehicle off the target at every jump (and tumbled it after
            # early ones). The stage then gets none; the attitude MPC follows the step by feedback.
            jump = self.acceleration_jump(v, i) > ACCELERATION_JUMP
            ffs += [ca.if_else(jump, 0.0, f, True) for f in stage_ff]
            refs += list(angles[k + 2])
        box_lo, box_hi = self.differential_box(v, collective)
        lo = ca.vertcat(*[box_lo[a] - ffs[a] for a in range(3)])
        hi = ca.vertcat(*[box_hi[a] - ffs[a] for a in range(3)])
        x = v["x"]
        par = ca.vertcat(x[3], x[4], x[5], x[9], x[10], x[11], *ffs, *refs,
                         *self.multipliers(v, h, impc=s.impc_on_attitude, steps=n),
                         *(v["w"][name] for name in ATTITUDE_WEIGHTS))
        return par, lo, hi, ffs

    def acceleration_jump(self, v, i):
        """The second difference of the target's acceleration over the attitude grid points
        ``i - 1, i, i + 1`` (the three the torque feed-forward of stage ``i - 1`` differentiates the
        reference tilt over), m/s^2, largest axis: zero for a piecewise-constant acceleration except
        around a jump, where it is the jump."""
        a = v["inner"][3:6, i - 1:i + 2]
        return ca.norm_inf(a[:, 2] - 2 * a[:, 1] + a[:, 0])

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
        """From the packed inner input: the unpacked fields (with the updated estimate), the held
        collective, and the attitude problem's parameters, bounds and feed-forward."""
        s = self.s
        v = self.unpack_inner(z)
        v["estimate"] = estimate_update(self.params, s.control_dt, s.observer_gain, s.mass_estimate,
                                        Transition(v["x"], v["x_prev"], v["u_prev"]), v["estimate"], v["observe"])
        v["force"], v["mass_scale"] = v["estimate"][0:3], v["estimate"][3]
        collective = self.held_collective(v)
        par, lo, hi, att_ff = self.attitude_setup(v, collective)
        return v, collective, par, lo, hi, att_ff

    @cached_property
    def step_functions(self) -> dict[str, ca.Function]:
        """The symbolic parts of a control step, around the three solves (shared by every solver)."""
        z = ca.SX.sym("z", self.outer_layout.size)
        v = self.unpack_outer(z)
        pos_par, lo, hi, pos_ff = self.position_setup(v)
        position_setup = ca.Function("position_setup", [z], [pos_par, lo, hi])
        d_pos = ca.SX.sym("d_pos", self.n_dec["position"])
        par, lo, hi, _ = self.altitude_setup(v, pos_par, pos_ff, d_pos)
        altitude_setup = ca.Function("altitude_setup", [z, d_pos], [par, lo, hi])
        z = ca.SX.sym("z", self.inner_layout.size)
        v, collective, par, lo, hi, att_ff = self.inner_setup(z)
        inner_setup = ca.Function("inner_setup", [z], [par, lo, hi, collective, ca.vertcat(*att_ff[0:3]), v["estimate"]])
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

    def outer_table(self, target: Target) -> TargetTable:
        """Lookup table of ``target`` on the outer grid (``dt / 2``), which :meth:`outer_inputs` reads
        (what the controller knows of it: :func:`impc_gym.core.prediction.target_table`)."""
        return target_table(target, self.s.dt / 2)

    def inner_table(self, target: Target) -> TargetTable:
        """Lookup table of ``target`` on the attitude grid (``attitude_dt``), which :meth:`inner_inputs` reads."""
        return target_table(target, self.s.attitude_dt)

    def outer_inputs(self, z: np.ndarray, t, x, u_prev, table: TargetTable, impc: ImpcTerm, estimate,
                     response) -> None:
        """Write the outer (position, altitude) problems' packed input at flight time ``t`` into ``z``:
        state ``x``, previous input ``u_prev``, the target from ``table``, the IMPC term, the estimate
        and the attitude ``response``.

        Position (and, for the velocity error, velocity) at ``t + k dt``; velocity and acceleration for
        the feed-forward at mid-interval ``t + (k + 1/2) dt``: the sub-models hold the input over each
        step, and the input that best reproduces the reference over ``[t_k, t_k + dt]`` is the one
        required at its middle.
        """
        sl = self.outer_layout.slices
        rows = table.window(t, 0, 2 * self.n_outer)
        z[sl["x"]], z[sl["u_prev"]], z[sl["estimate"]], z[sl["response"]] = x, u_prev, estimate[0:4], response
        z[sl["t"]], z[sl["t_o"]], z[sl["alpha"]], z[sl["q_i"]] = t, impc.t_o, impc.alpha, impc.q_i
        z[sl["tuning"]] = self.tuning
        outer = z[sl["outer"]].reshape(self.n_outer, OUTER_COLUMN)
        outer[:, 0:3] = rows[0::2, 0:3]
        outer[:, 3:9] = rows[1::2, 3:9]
        outer[:, 9:15] = rows[0::2, 3:9]

    def inner_inputs(self, z: np.ndarray, t, transition: Transition, estimate, observe, table: TargetTable,
                     held) -> None:
        """Write the attitude problem's packed input at flight time ``t`` into ``z``: the last
        ``transition`` and the estimate before it (``observe`` 0 on a flight's first step), the target
        from ``table`` and the ``held`` outer moves."""
        sl = self.inner_layout.slices
        z[sl["x"]], z[sl["x_prev"]], z[sl["u_prev"]] = transition
        z[sl["estimate"]] = estimate
        z[sl["observe"]], z[sl["d_pos"]], z[sl["d_alt"]] = observe, held[:2], held[2]
        z[sl["tuning"]] = self.tuning
        z[sl["inner"]].reshape(self.n_inner, 6)[:] = table.window(t, -1, self.n_inner)[:, 3:9]

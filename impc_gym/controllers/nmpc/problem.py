"""Formulation of the full-state nonlinear MPC: one 12-state problem over the four rotor inputs.

The plant's own equations (:func:`~impc_gym.core.plant.state_derivative`, with the observer's force and
mass-scale estimate in place of the unknown wind and mass) are integrated by RK4 over ``N`` stages of
``dt`` from the measured state (single shooting: the decisions are the inputs alone, so the problem
is a bound-constrained least-squares problem that :mod:`impc_gym.controllers.solver` solves).

Decisions: the ``4 N`` rotor inputs ``u_k``, each held over stage ``k``, in the paper's normalised
units (``u_max / 5``, for the problem's conditioning), in the boxes ``0 <= u_k <= 5``; the first move
also within the rate limit of the previous input. The later moves are ``dt`` apart, over which the rate
limit must allow the whole range, so that the box implies it; settings where it would not are refused
(:class:`NMPCProblem`). The cost, a sum of squares (Gauss-Newton applies)::

    J = sum_{k=1}^{N-1} m_k (q |p_k - p*_k|^2 + q_v |v_k - v*_k|^2) + p |p_N - p*_N|^2 + q_v |v_N - v*_N|^2
        + q sum_{k=1}^{N} (q_psi psi_k^2 + q_tilt |(phi_k, theta_k) - tilt_ff,k|^2)
        + r sum_{k<N} |u_k - u_ff,k|^2 + r_delta sum_{k<N} |u_k - u_(k-1)|^2
        + CONE_WEIGHT sum_{k=1}^{N} (excess_k / unit)^4

* ``p*``, ``v*``: the target's position and velocity at ``t + k dt``; the error at ``k = 0`` is measured,
  not decided, so it is left out (as in the cascade); ``u_(-1)`` is the previous input.
* ``u_ff,k``: the four equal rotor inputs whose thrust realises the target's acceleration (against drag
  and the estimated force, for the estimated mass) at the middle of stage ``k``
  (:func:`~impc_gym.controllers.tilt.tilt_feedforward`): no steady lag behind a moving target.
* ``tilt_ff,k``: the feed-forward tilt at the stage ending at node ``k`` (a flatness-based NMPC's reference).
* ``excess_k``: the planned tilt beyond ``max_tilt`` in normalised tilt units (``unit = 2 max_tilt / 5``),
  the cascade's tilt-cone penalty (:data:`~impc_gym.controllers.tilt.CONE_WEIGHT`), which keeps large
  IMPC weights from planning the vehicle past 90 degrees of roll.
* IMPC multiplies the stage weights by ``m_k = 1 + q_i |exp(-alpha (t_k - t_o)) - 1|`` (:mod:`impc_gym.controllers.impc`);
  ``q_i = 0`` is the standard NMPC.

``t_o``, ``alpha``, ``q_i``, the weights and the tilt cone (:data:`RUNTIME_FIELDS`) are run-time
parameters of the compiled functions: a tuning trial or a tuned preset flies the library of its structure.
"""

from __future__ import annotations

import math
from functools import cached_property

import casadi as ca
import numpy as np

from impc_gym.controllers.impc import ImpcTerm, stage_multipliers
from impc_gym.controllers.layout import Layout
from impc_gym.controllers.nmpc.settings import RUNTIME_FIELDS, NMPCSettings
from impc_gym.controllers.observer import ESTIMATE_SIZE, Transition, estimate_update
from impc_gym.controllers.solver import SubProblem
from impc_gym.controllers.tilt import CONE_WEIGHT, collective_feedforward, tilt_excess, tilt_feedforward
from impc_gym.core.plant import INPUT_SIZE, PAPER_INPUT_SCALE, STATE_SIZE, QuadrotorParams, rk4_step, state_derivative
from impc_gym.core.prediction import TargetTable, target_table

TARGET_ROWS = 12
"""Target rows per node k: position and velocity at ``t + k dt``, velocity and acceleration at
``t + (k + 1/2) dt`` (the feed-forward of stage k: the input is held over the stage, and the input that
best reproduces the reference over it is the one required at its middle)."""

TRACKED = (0, 1, 2, 6, 7, 8, 5, 3, 4)
"""State indices whose error the cost weighs: position, velocity, yaw, roll and pitch."""


class NMPCProblem:
    """Symbolic construction of the NMPC, shared by the real-time iteration and the IPOPT reference.

    Packed input ``z`` of a control step (:attr:`layout`): measured state, previous input, previous
    state and packed estimate (for the observer, which runs first in a control step), ``observe`` (0 on
    a flight's first step), flight time ``t``, ``t_o``, ``alpha``, ``q_i``, :data:`TARGET_ROWS`
    target rows per node ``k = 0..N`` and the settings read at run time (:data:`RUNTIME_FIELDS`).
    :meth:`setup` maps it to the least-squares problem's parameter
    and bounds, :attr:`problem` is that problem.

    Raises:
        ValueError: the rate limit between later stages would bind (see the module docstring).
    """

    PARAMETER_HEAD = 20
    """Leading entries of the problem's parameter: state (12), previous input (4, normalised), force
    estimate (3, N), mass-scale estimate."""

    def __init__(self, params: QuadrotorParams, settings: NMPCSettings):
        self.params = params
        self.s = settings
        n = settings.horizon
        self.n_nodes = n + 1
        self.n_dec = INPUT_SIZE * n
        self.layout = Layout(x=STATE_SIZE, u_prev=INPUT_SIZE, x_prev=STATE_SIZE, estimate=ESTIMATE_SIZE, observe=1,
                             t=1, t_o=1, alpha=1, q_i=1, target=TARGET_ROWS * self.n_nodes,
                             tuning=len(RUNTIME_FIELDS))
        self.tuning = np.array([getattr(settings, name) for name in RUNTIME_FIELDS])
        """The values of :data:`RUNTIME_FIELDS`, in that order."""
        self.unit = params.u_max / PAPER_INPUT_SCALE
        self.first_rate = params.rate_limit
        stage_rate = params.rate_limit * round(settings.dt / settings.control_dt)
        if stage_rate < PAPER_INPUT_SCALE - 1e-9:
            raise ValueError(f"NMPC: the rate limit allows {stage_rate:g} normalised units between stages dt apart "
                             f"(QuadrotorParams.rate_limit {params.rate_limit:g} x dt / control_dt), less than the "
                             f"input range {PAPER_INPUT_SCALE:g}: the box on the inputs would not imply it. "
                             "Use a longer NMPCSettings.dt or a larger rate limit.")

    # -- the problem ------------------------------------------------------------------------------
    def _parameters(self, par) -> dict:
        n, o = self.s.horizon, self.PARAMETER_HEAD
        w = o + 10 * n
        return {"x": par[0:12], "u_prev": par[12:16], "force": par[16:19], "mass_scale": par[19],
                "ff": par[o:o + n], "m": par[o + n:o + 2 * n], "ref": ca.reshape(par[o + 2 * n:o + 8 * n], 6, n),
                "tilt": ca.reshape(par[o + 8 * n:w], 2, n),
                "tuning": {name: par[w + i] for i, name in enumerate(RUNTIME_FIELDS)}}

    @property
    def parameter_size(self) -> int:
        """Entries of the problem's parameter (:meth:`setup`)."""
        return self.PARAMETER_HEAD + 10 * self.s.horizon + len(RUNTIME_FIELDS)

    @cached_property
    def stage_model(self) -> ca.Function:
        """``(x, u, force, mass_scale) -> x_next``: RK4 over one stage, normalised input ``u`` held."""
        s = self.s
        x, u = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("u", INPUT_SIZE)
        force, mass_scale = ca.SX.sym("force", 3), ca.SX.sym("mass_scale")

        def f(state, inputs):
            return state_derivative(state, inputs, self.params, mass_scale, [force[0], force[1], force[2]])

        x_next = x
        for _ in range(s.substeps):
            x_next = rk4_step(f, x_next, self.unit * u, s.dt / s.substeps)
        return ca.Function("nmpc_stage_model", [x, u, force, mass_scale], [x_next])

    def rollout(self, d, par) -> list:
        """The predicted states at ``k = 1..N`` under the normalised inputs ``d`` (stage-major)."""
        v = self._parameters(par)
        states, x = [], v["x"]
        for k in range(self.s.horizon):
            x = self.stage_model(x, d[4 * k:4 * k + 4], v["force"], v["mass_scale"])
            states.append(x)
        return states

    def max_tilt(self, par):
        """The tilt cone, rad, read from the problem's parameter ``par``."""
        return self._parameters(par)["tuning"]["max_tilt"]

    def weights(self, par) -> list:
        """Square roots of the state-error weights of each node ``k = 1..N``, in the order of
        :data:`TRACKED` (the IMPC multiplier included)."""
        v = self._parameters(par)
        w, out = v["tuning"], []
        for k in range(self.s.horizon):
            last = k + 1 == self.s.horizon
            position = ca.sqrt(w["p"] if last else w["q"] * v["m"][k])
            velocity = ca.sqrt(w["velocity_weight"] * (1 if last else v["m"][k]))
            tilt = ca.sqrt(w["q"] * w["tilt_weight"])
            out.append(ca.vertcat(position, position, position, velocity, velocity, velocity,
                                  ca.sqrt(w["q"] * w["yaw_weight"]), tilt, tilt))
        return out

    def tracked_references(self, par) -> list:
        """The references of the :data:`TRACKED` states at each node ``k = 1..N`` (yaw: 0)."""
        ref = self._parameters(par)["ref"]
        tilt = self._parameters(par)["tilt"]
        return [ca.vertcat(ref[:, k], 0, tilt[:, k]) for k in range(self.s.horizon)]

    def input_residuals(self, d, par):
        """The residuals on the inputs (linear in ``d``): deviation from the feed-forward, then change."""
        v = self._parameters(par)
        res, previous = [], v["u_prev"]
        root_r, root_change = ca.sqrt(v["tuning"]["r"]), ca.sqrt(v["tuning"]["input_change_weight"])
        for k in range(self.s.horizon):
            u = d[4 * k:4 * k + 4]
            res += [root_r * (u - v["ff"][k]), root_change * (u - previous)]
            previous = u
        return ca.vertcat(*res)

    @staticmethod
    def cone_unit(max_tilt):
        """The tilt cone's penalty unit, ``2 max_tilt / 5``: one normalised input unit of tilt."""
        return 2 * max_tilt / PAPER_INPUT_SCALE

    @staticmethod
    def inverse_unit(max_tilt):
        """The reciprocal of :meth:`cone_unit`, computed as ``1 / (2 max_tilt / 5)``."""
        return 1 / NMPCProblem.cone_unit(max_tilt)

    @staticmethod
    def tracked_residuals(x, weights, reference, max_tilt):
        """The residuals on one predicted state: the weighted :data:`TRACKED` errors and the tilt cone's
        (``max_tilt`` the cone, rad)."""
        excess = tilt_excess(x[3], x[4], max_tilt, NMPCProblem.cone_unit(max_tilt))
        return ca.vertcat(weights * (x[list(TRACKED)] - reference), math.sqrt(CONE_WEIGHT) * excess**2)

    @staticmethod
    def tracked_jacobian(x, weights, reference, max_tilt, inverse_unit):
        """The Jacobian of :meth:`tracked_residuals` in the state ``x``, with the cone's row written out
        (``inverse_unit``: :meth:`inverse_unit` of ``max_tilt``, given apart).

        Why by hand: CasADi differentiates a division by a constant into a product with the constant's
        reciprocal, and a division by a symbol (or a product with a reciprocal it can see) into a
        division, which rounds differently. The row is the product form with the reciprocal an input,
        so that a cone read at run time flies the numbers of a library compiled for that cone alone."""
        residuals = NMPCProblem.tracked_residuals(x, weights, reference, max_tilt)
        tracked = ca.jacobian(residuals[:len(TRACKED)], x)
        excess = tilt_excess(x[3], x[4], max_tilt, NMPCProblem.cone_unit(max_tilt))
        tilt = ca.sqrt(x[3] ** 2 + x[4] ** 2 + 1e-12)  # tilt_excess's tilt, whose derivative is x / tilt
        over = tilt - max_tilt
        beyond = 0 <= over
        slope = beyond / (beyond + (over <= 0))  # the derivative of fmax(over, 0), 1/2 at the kink
        row = ca.SX(1, STATE_SIZE)
        for index in (3, 4):
            row[0, index] = math.sqrt(CONE_WEIGHT) * ((2 * excess) * (inverse_unit * (slope * (x[index] / tilt))))
        return ca.vertcat(tracked, row)

    @cached_property
    def problem(self) -> SubProblem:
        """The NMPC as ``min |r(d, p)|^2, lo <= d <= hi`` (``d`` the normalised inputs, stage-major)."""
        d = ca.SX.sym("d", self.n_dec)
        par = ca.SX.sym("p", self.parameter_size)
        states = self.rollout(d, par)
        tracked = [self.tracked_residuals(x, w, ref, self.max_tilt(par))
                   for x, w, ref in zip(states, self.weights(par), self.tracked_references(par))]
        residual = ca.vertcat(self.input_residuals(d, par), *tracked)
        return SubProblem("nmpc", ca.Function("nmpc_residual", [d, par], [residual]), 1.0)

    def setup(self, z):
        """``(par, lo, hi, estimate)`` of the problem for the packed input ``z`` (CasADi): the observer's
        update first, then the feed-forward, the IMPC multipliers and the bounds with its estimate."""
        s, p = self.s, self.params
        n = s.horizon
        v = self.layout.unpack(z)
        target = ca.reshape(v["target"], TARGET_ROWS, self.n_nodes)
        estimate = estimate_update(p, s.control_dt, s.observer_gain, s.mass_estimate,
                                   Transition(v["x"], v["x_prev"], v["u_prev"]), v["estimate"], v["observe"])
        force, mass_scale = estimate[0:3], estimate[3]
        feedforward, tilts = [], []
        for k in range(n):
            phi, theta, g_eff = tilt_feedforward(p, target[6:9, k], target[9:12, k], v["x"][5], force, mass_scale)
            feedforward.append(collective_feedforward(p, phi, theta, g_eff, mass_scale) / self.unit)
            tilts += [phi, theta]
        # The multiplier of the state error at node k + 1 (stage k's end), as the cascade weighs node k.
        weights = stage_multipliers(v["t"], v["t_o"], v["alpha"], v["q_i"], s.time_reading, s.dt, n, first=1)
        refs = ca.reshape(target[0:6, 1:], 6 * n, 1)
        u_prev = v["u_prev"] / self.unit
        par = ca.vertcat(v["x"], u_prev, force, mass_scale, *feedforward, *weights, refs, *tilts, v["tuning"])
        top = PAPER_INPUT_SCALE
        lo = ca.vertcat(ca.fmax(0.0, u_prev - self.first_rate), ca.DM.zeros(self.n_dec - INPUT_SIZE))
        hi = ca.vertcat(ca.fmin(top, u_prev + self.first_rate), top * ca.DM.ones(self.n_dec - INPUT_SIZE))
        return par, lo, hi, estimate

    # -- run-time helpers (NumPy) -----------------------------------------------------------------
    @cached_property
    def _table_stride(self) -> int:
        """Rows of :meth:`table` per half stage: its grid divides both the control period (the flight
        times it is read at, so it reads rows instead of evaluating the target, several times
        cheaper) and the half stage (the times it is read for)."""
        half = self.s.dt / 2 / self.s.control_dt
        per_control = next((m for m in range(1, 101) if abs(half * m - round(half * m)) < 1e-9), None)
        return 1 if per_control is None else round(half * per_control)

    def table(self, target) -> TargetTable:
        """The target's kinematics on the grid :meth:`write_inputs` reads."""
        return target_table(target, self.s.dt / 2 / self._table_stride)

    def write_inputs(self, z: np.ndarray, t, transition: Transition, estimate, observe, table: TargetTable,
                     impc: ImpcTerm) -> None:
        """Write the packed input of the control step at flight time ``t`` into ``z``: the last
        ``transition`` and the estimate before it (``observe`` 0 on a flight's first step), the target
        from ``table``, the IMPC term and the settings read at run time."""
        sl = self.layout.slices
        z[sl["tuning"]] = self.tuning
        z[sl["x"]], z[sl["x_prev"]], z[sl["u_prev"]] = transition
        z[sl["estimate"]], z[sl["observe"]], z[sl["t"]] = estimate, observe, t
        z[sl["t_o"]], z[sl["alpha"]], z[sl["q_i"]] = impc
        stride = self._table_stride
        rows = table.window(t, 0, stride * (2 * self.n_nodes - 1) + 1)[::stride]
        target = z[sl["target"]].reshape(self.n_nodes, TARGET_ROWS)
        target[:, 0:6] = rows[0::2, 0:6]
        target[:, 6:12] = rows[1::2, 3:9]

    def shifted(self, d: np.ndarray) -> np.ndarray:
        """The previous solution ``control_dt`` later (interpolated between its stages, the last held):
        where the next real-time iteration starts."""
        share = self.s.control_dt / self.s.dt
        inputs = d.reshape(self.s.horizon, INPUT_SIZE)
        return np.vstack([(1 - share) * inputs[:-1] + share * inputs[1:], inputs[-1:]]).ravel()

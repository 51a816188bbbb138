"""Formulation of the full-state nonlinear MPC: one 12-state problem over the four rotor inputs.

The plant's own equations (:func:`~impc_gym.plant.state_derivative`, with the observer's force and
mass-scale estimate in place of the unknown wind and mass) are integrated by RK4 over ``N`` stages of
``dt`` from the measured state (single shooting: the decisions are the inputs alone, so the problem
is a bound-constrained least-squares problem that :mod:`impc_gym.controllers.solver` solves).

Decisions: the ``4 N`` rotor inputs ``u_k``, each held over stage ``k``, in the paper's normalised
units (``u_max / 5``; raw squared rotor speeds of ~4e5 beside positions in metres would ruin the
conditioning). Their bounds are boxes: ``0 <= u_k <= 5``, and the first move, which the plant receives
one ``control_dt`` after the previous input, inside the rate limit ``|u_0 - u_prev| <= rate_limit``.
The later moves are ``dt`` apart, ``dt / control_dt`` control steps in which the rate limit allows
``rate_limit * dt / control_dt`` units: with the defaults (1 unit per 0.01 s, dt = 0.05 s) that is 5, the
whole range, so the box implies them; settings where it would not are refused (:class:`NMPCProblem`)
rather than silently ignored. Input increments as decisions would make the rate limits boxes but the
rotor bounds general constraints, which the box QP cannot take.

The cost, a sum of squares (Gauss-Newton applies)::

    J = sum_{k=1}^{N-1} m_k (q |p_k - p*_k|^2 + q_v |v_k - v*_k|^2) + p |p_N - p*_N|^2 + q_v |v_N - v*_N|^2
        + q sum_{k=1}^{N} (q_psi psi_k^2 + q_tilt |(phi_k, theta_k) - tilt_ff,k|^2)
        + r sum_{k<N} |u_k - u_ff,k|^2 + r_delta sum_{k<N} |u_k - u_(k-1)|^2
        + CONE_WEIGHT sum_{k=1}^{N} (excess_k / unit)^4

* ``p*``, ``v*``: the target's position and velocity at ``t + k dt``; the state error at ``k = 0`` is
  measured, not decided, so it is left out (as in the cascade); ``u_(-1)`` is the previous input.
* ``u_ff,k``: the feed-forward input, the four equal rotor inputs whose thrust realises the target's
  acceleration (against drag and the estimated force, for the estimated mass) at the middle of stage
  ``k`` (the cascade's :meth:`~impc_gym.controllers.formulation.CascadeProblems.tilt_feedforward`):
  the cascade's reading of the input cost, so there is no steady lag behind a moving target. The
  torques of the feed-forward tilt's own motion are left to the feedback (on the paper's circle the
  tilt turns at 1 rad/s: a negligible torque).
* ``tilt_ff,k``: the feed-forward tilt (the roll and pitch whose thrust realises the target's
  acceleration at the middle of the stage ending at node ``k``), the attitude reference of a
  flatness-based quadrotor NMPC.
* ``excess_k``: the planned tilt ``sqrt(phi_k^2 + theta_k^2)`` beyond ``max_tilt``, ``unit`` one
  normalised tilt unit (``2 max_tilt / 5``): the cascade's tilt-cone penalty
  (:data:`~impc_gym.controllers.formulation.CONE_WEIGHT`). Without it the IMPC's large early weights
  (``m_k`` up to ~150 at ``t_o = 10``) planned the vehicle past 90 degrees of roll within a second.
* IMPC multiplies the stage weights by ``m_k = 1 + q_i |exp(-alpha (t_k - t_o)) - 1|`` (the cascade's
  :func:`~impc_gym.controllers.formulation.impc_weight`, ``t_k`` the flight time or ``t + k dt``);
  ``q_i = 0`` is the standard NMPC. ``t_o``, ``alpha``, ``q_i`` are run-time parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Literal

import casadi as ca
import numpy as np

from impc_gym.controllers.formulation import CONE_WEIGHT, CascadeProblems, Layout, impc_weight
from impc_gym.controllers.observer import ESTIMATE_SIZE, estimate_update
from impc_gym.controllers.settings import MPCSettings
from impc_gym.controllers.solver import SubProblem
from impc_gym.controllers.tuned_presets import with_tuned
from impc_gym.plant import INPUT_SIZE, PAPER_INPUT_SCALE, STATE_SIZE, QuadrotorParams, rk4_step, state_derivative
from impc_gym.prediction import target_table
from impc_gym.scenarios import TargetTable

TARGET_ROWS = 12
"""Target rows per node k: position and velocity at ``t + k dt``, velocity and acceleration at
``t + (k + 1/2) dt`` (the feed-forward of stage k: the input is held over the stage, and the input that
best reproduces the reference over it is the one required at its middle)."""

TimeReading = Literal["current", "per_stage"]

TRACKED = (0, 1, 2, 6, 7, 8, 5, 3, 4)
"""State indices whose error the cost weighs: position, velocity, yaw, roll and pitch."""

@dataclass(frozen=True)
class NMPCSettings:
    """Settings of the full-state NMPC and its IMPC (they differ only in ``q_i``).

    ``q``, ``p``, ``yaw_weight`` are the cascade's (:class:`~impc_gym.controllers.settings.MPCSettings`
    defaults). ``r`` and ``velocity_weight`` were chosen on the NMPC alone (``q_i = 0``) on the paper
    circle, before any IMPC flight, from the sweep in the README ("Full-state NMPC"): the cascade's
    0.1 and 0.15 first crossed at 3.08 s; ``r`` weighs here the four rotor inputs themselves, not a
    sub-MPC's tilt or collective, so the cascade's value carries no meaning over.

    Attributes:
        control_dt: control period, s; the NMPC is solved every control step and the plant's rate
            limit applies per ``control_dt``.
        dt: prediction step, s (horizon ``N dt``); a multiple of ``control_dt``.
        horizon: prediction horizon ``N``, the paper's 18.
        substeps: RK4 steps per prediction step.
        q: weight on the position error (the paper's Q).
        velocity_weight: weight on the velocity error against the target's.
        p: terminal weight on the position error (the paper's ``P = Q``).
        yaw_weight: weight on the yaw angle (reference 0), relative to ``q``: the cascade's yaw weight.
            Roll and pitch are weighted by ``tilt_weight`` against the feed-forward tilt only.
        tilt_weight: weight on roll and pitch against the feed-forward tilt, relative to ``q``. Without
            it (0) the horizon's last stages, where a tilt barely moves the position any more, swung
            the plan into the tilt cone and the cone's penalty held the paper circle 1.2 cm off the
            target (first crossing 2.86 s, settled at 6.65 s); 0.1 (and 1) removed that.
        max_tilt: tilt beyond which the cone penalty acts, rad: 1.2 keeps 0.37 rad (21 degrees) from the
            crash rule's 90 degrees and the Euler angles' singularity. The cascade's 0.9, which its
            attitude loop needs for yaw authority, slowed the paper circle to 3.53 s; 1.3 gave 2.47 s.
        r: weight on each normalised rotor input's deviation from the feed-forward input.
        input_change_weight: weight on the normalised input increments between stages: damps the
            plan's rotor chatter, which the rate limit alone allows (0.1, as the prototype that
            reached 2.38 s; its choice, fixed before any IMPC comparison).
        q_i, t_o, alpha, time_reading: the IMPC term (see the module docstring); ``q_i = 0`` is the NMPC.
        mass_estimate, observer_gain: the observer (force and mass-scale filter, or a lumped force
            with ``observer_gain``), the cascade's :mod:`~impc_gym.controllers.observer`.
        iterations: most Gauss-Newton iterations per control step; 1 is the pure real-time
            iteration (the next step continues from where this one stopped, on the shifted
            solution).
        step_tol: a control step's iterations stop once a step is below this (largest change of a
            normalised input; 0.1 is a tenth of the rate limit per control step): one iteration a
            step tracks the moving optimum and lags it, most in a flight's transient, where the
            steps are large. The IMPC's paper circle (``t_o = 2.4``) was first crossed at 2.21 s with
            one iteration a step, at 2.17 s (as IPOPT's closed loop) with 0.1 and up to 10, at 1.15
            iterations a step on average over a 5-s flight (0.2: 2.18 s, 1.06; 0.03: 2.17 s, 1.37).
        qp_iterations: most active-set iterations of the box QP of one iteration (40 left a QP
            unfinished often enough that the paper flight crashed, when each active-set iteration
            added or released a single bound).
    """

    control_dt: float = 0.01
    dt: float = 0.05
    horizon: int = 18
    substeps: int = 1
    q: float = 1.0
    velocity_weight: float = 0.05
    p: float = 1.0
    yaw_weight: float = 0.3
    max_tilt: float = 1.2
    tilt_weight: float = 0.1
    r: float = 0.01
    input_change_weight: float = 0.1
    q_i: float = 0.0
    t_o: float = 2.4
    alpha: float = 0.5
    time_reading: TimeReading = "current"
    mass_estimate: bool = True
    observer_gain: float = 0.3
    iterations: int = 10
    step_tol: float = 0.1
    qp_iterations: int = 150

    def __post_init__(self) -> None:
        checks = {"control_dt": (1e-3, 0.5), "dt": (1e-3, 0.5), "q": (0.0, 1e6), "velocity_weight": (0.0, 1e6),
                  "p": (0.0, 1e6), "yaw_weight": (0.0, 1e6), "max_tilt": (0.05, 1.4), "tilt_weight": (0.0, 1e6), "r": (1e-9, 1e6), "input_change_weight": (0.0, 1e6),
                  "q_i": (0.0, 1e6), "t_o": (0.0, 100.0), "alpha": (0.0, 10.0), "observer_gain": (0.0, 1.0),
                  "step_tol": (0.0, 5.0)}
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                    and lo <= value <= hi):
                raise ValueError(f"NMPCSettings.{name} must be in [{lo}, {hi}], got {value!r}")
        for name, lo, hi in (("horizon", 2, 200), ("substeps", 1, 20), ("iterations", 1, 1000),
                             ("qp_iterations", 1, 1000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise ValueError(f"NMPCSettings.{name} must be an integer in [{lo}, {hi}], got {value!r}")
        ratio = self.dt / self.control_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"NMPCSettings.dt ({self.dt}) must be a multiple of control_dt ({self.control_dt})")
        if self.time_reading not in ("current", "per_stage"):
            raise ValueError(f"NMPCSettings.time_reading must be 'current' or 'per_stage', got {self.time_reading!r}")
        if not isinstance(self.mass_estimate, bool):
            raise ValueError(f"NMPCSettings.mass_estimate must be true or false, got {self.mass_estimate!r}")

    @property
    def structure(self) -> NMPCSettings:
        """What the compiled functions depend on (``t_o``, ``alpha``, ``q_i`` are run-time parameters)."""
        return replace(self, q_i=0.0, t_o=0.0, alpha=0.0)



NMPC_PRESETS: dict[str, NMPCSettings] = with_tuned("nmpc", {"default": NMPCSettings()})
"""Named NMPC settings: ``"default"`` (the class defaults) and the tuning protocol's
(``impc_gym/tuned_presets.yml``): ``"tuned"`` and ``"tuned_impc"`` (the best fixed ``J_i`` on top of it)."""


def nmpc_settings_from(preset: str = "default", **changes) -> NMPCSettings:
    """The NMPC settings of ``preset`` with ``changes`` (``NMPCSettings`` fields) applied.

    Raises:
        ValueError: an unknown preset or field, or a field out of its range.
    """
    if preset not in NMPC_PRESETS:
        raise ValueError(f"nmpc preset must be one of {sorted(NMPC_PRESETS)}, got {preset!r}")
    try:
        return replace(NMPC_PRESETS[preset], **changes)
    except TypeError as error:
        raise ValueError(f"NMPCSettings: {error}") from None


class NMPCProblem:
    """Symbolic construction of the NMPC, shared by the real-time iteration and the IPOPT reference.

    Packed input ``z`` of a control step (:attr:`layout`): measured state, previous input, previous
    state and packed estimate (for the observer, which runs first in a control step), ``observe`` (0 on
    a flight's first step), flight time ``t``, ``t_o``, ``alpha``, ``q_i``, and :data:`TARGET_ROWS`
    target rows per node ``k = 0..N``. :meth:`setup` maps it to the least-squares problem's parameter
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
                             t=1, t_o=1, alpha=1, q_i=1, target=TARGET_ROWS * self.n_nodes)
        self.unit = params.u_max / PAPER_INPUT_SCALE
        self.first_rate = params.rate_limit
        stage_rate = params.rate_limit * round(settings.dt / settings.control_dt)
        if stage_rate < PAPER_INPUT_SCALE - 1e-9:
            raise ValueError(f"NMPC: the rate limit allows {stage_rate:g} normalised units between stages dt apart "
                             f"(QuadrotorParams.rate_limit {params.rate_limit:g} x dt / control_dt), less than the "
                             f"input range {PAPER_INPUT_SCALE:g}: the box on the inputs would not imply it. "
                             "Use a longer NMPCSettings.dt or a larger rate limit.")
        # The cascade's feed-forward tilt and collective (they read the params only).
        self._cascade = CascadeProblems(params, MPCSettings(control_dt=settings.control_dt, dt=settings.dt))

    # -- the problem ------------------------------------------------------------------------------
    def _parameters(self, par) -> dict:
        n, o = self.s.horizon, self.PARAMETER_HEAD
        return {"x": par[0:12], "u_prev": par[12:16], "force": par[16:19], "mass_scale": par[19],
                "ff": par[o:o + n], "m": par[o + n:o + 2 * n], "ref": ca.reshape(par[o + 2 * n:o + 8 * n], 6, n),
                "tilt": ca.reshape(par[o + 8 * n:o + 10 * n], 2, n)}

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

    def weights(self, par) -> list:
        """Square roots of the state-error weights of each node ``k = 1..N``, in the order of
        :data:`TRACKED` (the IMPC multiplier included)."""
        s, v = self.s, self._parameters(par)
        out = []
        for k in range(s.horizon):
            last = k + 1 == s.horizon
            position = ca.sqrt(s.p if last else s.q * v["m"][k])
            velocity = ca.sqrt(s.velocity_weight * (1 if last else v["m"][k]))
            tilt = math.sqrt(s.q * s.tilt_weight)
            out.append(ca.vertcat(position, position, position, velocity, velocity, velocity,
                                  math.sqrt(s.q * s.yaw_weight), tilt, tilt))
        return out

    def tracked_references(self, par) -> list:
        """The references of the :data:`TRACKED` states at each node ``k = 1..N`` (yaw: 0)."""
        ref = self._parameters(par)["ref"]
        tilt = self._parameters(par)["tilt"]
        return [ca.vertcat(ref[:, k], 0, tilt[:, k]) for k in range(self.s.horizon)]

    def input_residuals(self, d, par):
        """The residuals on the inputs (linear in ``d``): deviation from the feed-forward, then change."""
        s, v = self.s, self._parameters(par)
        res, previous = [], v["u_prev"]
        for k in range(s.horizon):
            u = d[4 * k:4 * k + 4]
            res += [math.sqrt(s.r) * (u - v["ff"][k]), math.sqrt(s.input_change_weight) * (u - previous)]
            previous = u
        return ca.vertcat(*res)

    def tracked_residuals(self, x, weights, reference):
        """The residuals on one predicted state: the weighted :data:`TRACKED` errors and the tilt cone's."""
        scale = 2 * self.s.max_tilt / PAPER_INPUT_SCALE
        excess = ca.fmax(ca.sqrt(x[3] ** 2 + x[4] ** 2 + 1e-12) - self.s.max_tilt, 0) / scale
        return ca.vertcat(weights * (x[list(TRACKED)] - reference), math.sqrt(CONE_WEIGHT) * excess**2)

    @cached_property
    def problem(self) -> SubProblem:
        """The NMPC as ``min |r(d, p)|^2, lo <= d <= hi`` (``d`` the normalised inputs, stage-major)."""
        d = ca.SX.sym("d", self.n_dec)
        par = ca.SX.sym("p", self.PARAMETER_HEAD + 10 * self.s.horizon)
        states = self.rollout(d, par)
        tracked = [self.tracked_residuals(x, w, ref)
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
        estimate = estimate_update(p, s.control_dt, s.observer_gain, s.mass_estimate, v["x"], v["x_prev"],
                                   v["u_prev"], v["estimate"], v["observe"])
        force, mass_scale = estimate[0:3], estimate[3]
        feedforward, tilts = [], []
        for k in range(n):
            phi, theta, g_eff = self._cascade.tilt_feedforward(target[6:9, k], target[9:12, k], v["x"][5], force,
                                                               mass_scale)
            feedforward.append(self._cascade.collective_feedforward(phi, theta, g_eff, mass_scale) / self.unit)
            tilts += [phi, theta]
        # The multiplier of the state error at node k + 1 (stage k's end), as the cascade weighs node k.
        times = [v["t"] + ((k + 1) * s.dt if s.time_reading == "per_stage" else 0.0) for k in range(n)]
        weights = [impc_weight(tk, v["t_o"], v["alpha"], v["q_i"]) for tk in times]
        refs = ca.reshape(target[0:6, 1:], 6 * n, 1)
        u_prev = v["u_prev"] / self.unit
        par = ca.vertcat(v["x"], u_prev, force, mass_scale, *feedforward, *weights, refs, *tilts)
        top = PAPER_INPUT_SCALE
        lo = ca.vertcat(ca.fmax(0.0, u_prev - self.first_rate), ca.DM.zeros(self.n_dec - INPUT_SIZE))
        hi = ca.vertcat(ca.fmin(top, u_prev + self.first_rate), top * ca.DM.ones(self.n_dec - INPUT_SIZE))
        return par, lo, hi, estimate

    # -- run-time helpers (NumPy) -----------------------------------------------------------------
    @cached_property
    def _table_stride(self) -> int:
        """Rows of :meth:`table` per half stage: its grid divides both the control period (the flight
        times it is read at, so it reads rows instead of evaluating the target: 25 against 8 us a
        step) and the half stage (the times it is read for)."""
        half = self.s.dt / 2 / self.s.control_dt
        per_control = next((m for m in range(1, 101) if abs(half * m - round(half * m)) < 1e-9), None)
        return 1 if per_control is None else round(half * per_control)

    def table(self, target) -> TargetTable:
        """The target's kinematics on the grid :meth:`write_inputs` reads."""
        return target_table(target, self.s.dt / 2 / self._table_stride)

    def write_inputs(self, z: np.ndarray, t, x, u_prev, x_prev, estimate, observe, table: TargetTable, t_o, alpha,
                     q_i) -> None:
        """Write the packed input of the control step at flight time ``t`` into ``z``."""
        sl = self.layout.slices
        z[sl["x"]], z[sl["u_prev"]], z[sl["x_prev"]], z[sl["estimate"]] = x, u_prev, x_prev, estimate
        z[sl["observe"]], z[sl["t"]], z[sl["t_o"]], z[sl["alpha"]], z[sl["q_i"]] = observe, t, t_o, alpha, q_i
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

"""Settings of the cascade MPC / IMPC (and of the LQR that shares them), and the named presets.

Hand-made presets, so that every table can show both, and the tuning protocol's (below ``PRESETS``):

* ``"damped"`` (the default of :func:`~impc_gym.controllers.make_controller` and of the envs): the
  position and altitude MPCs plan on the attitude loop's identified closed-loop response, weight the
  velocity error as well as the position error, have six free moves, and estimate the mass as well
  as the external force (offset-free under the scenario's mass and wind mismatch); their weights
  (``q_v = 0.05``, ``R = 0.02`` on the position and altitude MPCs, the yaw weight 1 of the attitude
  MPC) come from a tuning study (``studies/damped_settings.py``).
* ``"paper_literal"``: the paper's cascade read literally (``N_u = 1``, no weight on velocity, the
  paper's ``R = 0.1``, the commanded tilt taken as realised at once, a force estimate only).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Literal

from impc_gym.controllers.checks import check_number
from impc_gym.controllers.impc import TimeReading
from impc_gym.controllers.tuned_presets import Presets

AttitudeModel = Literal["instant", "identified"]
MoveBlocking = Literal["front", "spread"]


OUTER_ITERATION_CAPACITY = 50
"""Outer (position and altitude) iterations every compiled structure can run: the cap is a run-time
input up to it, so the default 20 and the tuning protocol's 50 share one library; a solve that
converges sooner skips the rest at the cost of a branch each."""


@dataclass(frozen=True)
class AttitudeResponse:
    """Closed-loop response of the attitude loop to a step of its roll or pitch reference, as the
    position MPC predicts it: ``delta'' = omega^2 (gain * ref - delta) - 2 damping omega delta'``.

    ``delta`` is the angle's deviation from the feed-forward tilt (the inner loop follows the
    feed-forward motion itself, with its torque feed-forward) and ``ref`` the position MPC's
    correction to it.
    """

    gain: float = 1.0
    natural_frequency: float = 15.0
    damping: float = 0.9

    def __post_init__(self) -> None:
        for name, lo, hi in (("gain", 0.2, 5.0), ("natural_frequency", 0.5, 500.0), ("damping", 0.05, 20.0)):
            check_number("AttitudeResponse", name, getattr(self, name), lo, hi)

    def as_tuple(self) -> tuple[float, float, float]:
        return (float(self.gain), float(self.natural_frequency), float(self.damping))


@dataclass(frozen=True)
class MPCSettings:
    """Settings shared by MPC and IMPC (they differ only in ``q_i``); the defaults are the
    ``"damped"`` preset.

    Attributes:
        control_dt: period of the attitude MPC and the mixer, s; the plant's rate limit applies per
            ``control_dt``.
        dt: prediction step and period of the position and altitude MPCs, s (horizon ``N dt``); a
            multiple of ``control_dt``.
        attitude_dt: prediction step of the attitude MPC, s (its dynamics are ~5x faster); divides
            ``control_dt``.
        horizon: prediction horizon ``N`` of the position and altitude MPCs (steps of ``dt``). The
            paper's is 18 (``paper_literal``); 30 (the default) settled the tuning scenarios sooner than
            18, at more CPU time, and 24 steps, or 15 of 0.1 s, did no better: the reason for the
            default (``studies/damped_settings.py``, round 3 and its tie-break).
        attitude_horizon: prediction horizon of the attitude MPC (steps of ``attitude_dt``), the paper's
            18: with its one move, this horizon sets the inner loop's bandwidth (longer horizons slow
            its identified response); ``None`` shares ``horizon``.
        control_horizon: control horizon ``N_u`` of the position and altitude MPCs (move blocking: the
            last move is held to the end of the horizon). The paper's is 1; ``N`` frees every move.
            6 (the default) settled the tuning scenarios fastest of 6 and 18 (``studies/damped_settings.py``,
            round 1) at a cheaper solve. The attitude MPC keeps one move (more free moves sped its
            identified response up only a little).
        move_blocking: where the ``N_u`` moves of the position and altitude MPCs act
            (:func:`~impc_gym.controllers.cascade.problem.block_starts`): ``"front"`` (the paper's) one
            prediction step each, the last held to the end of the horizon; ``"spread"`` blocks
            that grow by one ratio from one step so that the moves cover the whole horizon. The
            paper's stays the default: spread blocks first cross the tuning scenarios sooner but
            settle them later (``studies/damped_settings.py``, round 7).
        q: weight ``Q`` on every tracked position and angle (the paper's ones on the tracked states).
        velocity_weight: weight on the velocity error against the target's velocity (position and
            altitude MPCs, and the LQR). The paper's Q has none; without it a planner that can move
            freely has nothing that damps it; but the stage cost ``q |e|^2 + q_v |ev|^2`` also gives
            the closed loop a slow pole near ``sqrt(q / q_v)`` rad/s, the tail of every approach.
            0.05 with ``r = 0.02`` (the defaults) is the tuning study's choice (``studies/damped_settings.py``,
            round 6, the grid ``q_v`` 0.02-0.15 x ``r`` 0.02-0.1, searched again after the horizon, yaw
            weight and cone were fixed); ``r = 0.01`` beyond the grid's edge settled no sooner, at a
            dearer solve that strays further from IPOPT.
        p: terminal weight ``P`` on the position error, the paper's ``P = Q``; the terminal weight on
            the velocity error is ``velocity_weight`` (``P = Q`` again).
        r: weight ``R`` on the normalised input correction of the position and altitude MPCs. The
            paper's 0.1 was set for its planner with one move and no velocity weight; 0.02 (the
            default) is the tuning study's choice together with ``velocity_weight``
            (``paper_literal`` keeps 0.1).
        attitude_r: the attitude MPC's ``R``, the paper's 0.1. With ``yaw_weight = 1`` it ties
            with 0.05 on the tuning scenarios and the paper's value stays; smaller values let the
            fast solver stray from IPOPT beyond the 1e-4 ``u_max`` the protocol allows.
        q_i: IMPC weight ``Q_i``; 0 gives the standard MPC.
        t_o: IMPC optimal time, s.
        alpha: IMPC exponent rate, 1/s (the paper's 0.5).
        time_reading: ``"current"`` (t in J_i is the flight time) or ``"per_stage"`` (t + k dt).
        impc_on_attitude: also weight the attitude MPC's errors with J_i. Off by default: J_i is
            about reaching the target, whose errors the position and altitude MPCs track; scaling the
            inner loop's weights by up to e^(alpha t_o) would change its bandwidth, not the flight.
        attitude_model: how the position MPC predicts the realised tilt: ``"instant"`` (the commanded
            tilt at once, the paper's cascade read literally) or ``"identified"`` (the attitude
            loop's closed-loop response, :class:`AttitudeResponse`).
        attitude_response: the response the position MPC plans with; ``None`` identifies it from this
            controller's own attitude MPC and mixer when the controller is built
            (:mod:`impc_gym.controllers.cascade.identification`), so it follows the inner loop's settings.
        mass_estimate: estimate the vehicle's mass scale together with the external force (an
            extended Kalman filter, :mod:`impc_gym.controllers.observer`) and use it in every
            sub-model; off, one lumped force is estimated with ``observer_gain``.
        max_tilt: bound on each of the roll and pitch references and on their combined tilt, rad.
        yaw_share: share of the per-step rate limit by which the yaw differential may move; roll and
            pitch keep the rest of each rotor's window.
        yaw_authority: largest yaw differential, as a share of the collective's distance to the nearer
            end of the input range. Without it the rate-limited yaw differential can build up over a
            few steps until two rotors sit at a bound and the pitch (or roll) torque is gone: on a
            large step the Euler yaw couples in, the yaw loop takes the rotors and the vehicle tumbles.
        yaw_weight: weight of the yaw error relative to roll and pitch in the attitude MPC (and LQR).
            1 (the tuning study's round 4; ``paper_literal`` keeps the 0.3 it was built with): with
            0.3 the attitude cost is nearly flat along the yaw differential, so solutions almost
            equal in cost differ in their inputs, the fast solver strayed from IPOPT beyond 1e-4
            ``u_max``, and the catch-up's yaw excursions cost tilt authority; 1 settles the tuning
            scenarios sooner and agrees with IPOPT. 3 takes authority from roll and pitch.
        attitude_reserve: share of each rotor's rate-limited window (and of ``u_max`` at both ends of
            the range) kept free of the collective, so a saturated altitude loop never starves the
            attitude loop.
        outer_iterations: most (Gauss-)Newton iterations of the position and altitude problems per
            solve (each solve stops once its step is below ``step_tol``).
        newton_after: Gauss-Newton iterations of a position or altitude problem with more than three
            decisions before Newton's exact Hessian takes over (where positive definite); ``None``
            (default): generalised Gauss-Newton throughout. With the tilt-cone penalty's exact
            Hessian in the Gauss-Newton model (:mod:`impc_gym.controllers.solver`), the position
            problems need about as many iterations without Newton's Hessian as with it, each much
            cheaper.
        attitude_iterations: most Gauss-Newton iterations of the attitude problem per solve (8, the
            reason: with 6 an attitude solve of the paper flight stopped beyond 1e-4 ``u_max`` from IPOPT's).
        qp_iterations: most active-set iterations of one quadratic subproblem with more than three
            decisions (each adds or releases one bound; smaller problems are solved by enumeration).
        step_tol: a (Gauss-)Newton solve stops when its step is below this, normalised input units.
        observer_gain: gain of the lumped force estimate when ``mass_estimate`` is off; 0 makes the
            controller ignore unmodelled forces, as a plain MPC would.
        convergence_tol: a solve whose last Gauss-Newton step exceeds this (normalised input units)
            is applied but counted as unconverged in the controller's stats.
    """

    control_dt: float = 0.01
    dt: float = 0.05
    attitude_dt: float = 0.01
    horizon: int = 30
    attitude_horizon: int | None = 18
    control_horizon: int = 6
    move_blocking: MoveBlocking = "front"
    q: float = 1.0
    velocity_weight: float = 0.05
    p: float = 1.0
    r: float = 0.02
    attitude_r: float = 0.1
    q_i: float = 0.0
    t_o: float = 2.4
    alpha: float = 0.5
    time_reading: TimeReading = "current"
    impc_on_attitude: bool = False
    attitude_model: AttitudeModel = "identified"
    attitude_response: AttitudeResponse | None = None
    mass_estimate: bool = True
    max_tilt: float = 0.9
    yaw_share: float = 0.5
    yaw_authority: float = 0.2
    yaw_weight: float = 1.0
    attitude_reserve: float = 0.25
    outer_iterations: int = 20
    newton_after: int | None = None
    attitude_iterations: int = 8
    qp_iterations: int = 80
    step_tol: float = 1e-4
    observer_gain: float = 0.3
    convergence_tol: float = 1e-3

    def __post_init__(self) -> None:
        checks = {
            "control_dt": (self.control_dt, 1e-3, 0.5), "dt": (self.dt, 1e-3, 0.5), "attitude_dt": (self.attitude_dt, 1e-3, 0.5),
            "q": (self.q, 0.0, 1e6), "velocity_weight": (self.velocity_weight, 0.0, 1e6), "p": (self.p, 0.0, 1e6),
            "r": (self.r, 1e-9, 1e6), "attitude_r": (self.attitude_r, 1e-9, 1e6), "q_i": (self.q_i, 0.0, 1e6), "t_o": (self.t_o, 0.0, 100.0),
            "alpha": (self.alpha, 0.0, 10.0), "max_tilt": (self.max_tilt, 0.05, 1.4), "yaw_share": (self.yaw_share, 0.0, 0.5),
            "yaw_authority": (self.yaw_authority, 0.0, 1.0), "yaw_weight": (self.yaw_weight, 0.0, 1e6),
            "attitude_reserve": (self.attitude_reserve, 0.0, 0.45), "step_tol": (self.step_tol, 1e-12, 1.0),
            "convergence_tol": (self.convergence_tol, 0.0, 1e3), "observer_gain": (self.observer_gain, 0.0, 1.0),
        }
        for name, (value, lo, hi) in checks.items():
            check_number("MPCSettings", name, value, lo, hi)
        for name, value, lo, hi in (("horizon", self.horizon, 2, 200), ("control_horizon", self.control_horizon, 1, 200),
                                    ("outer_iterations", self.outer_iterations, 1, 100),
                                    *((("newton_after", self.newton_after, 0, 100),) if self.newton_after is not None else ()),
                                    ("attitude_iterations", self.attitude_iterations, 1, 100),
                                    ("qp_iterations", self.qp_iterations, 1, 1000),
                                    *((("attitude_horizon", self.attitude_horizon, 2, 200),)
                                      if self.attitude_horizon is not None else ())):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value or not lo <= value <= hi:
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
        if self.move_blocking not in ("front", "spread"):
            raise ValueError(f"MPCSettings.move_blocking must be 'front' or 'spread', got {self.move_blocking!r}")
        if self.attitude_model not in ("instant", "identified"):
            raise ValueError(f"MPCSettings.attitude_model must be 'instant' or 'identified', got {self.attitude_model!r}")
        if isinstance(self.attitude_response, dict):
            object.__setattr__(self, "attitude_response", AttitudeResponse(**self.attitude_response))
        if self.attitude_response is not None and not isinstance(self.attitude_response, AttitudeResponse):
            raise ValueError("MPCSettings.attitude_response must be None, an AttitudeResponse or a dict of its fields, "
                             f"got {self.attitude_response!r}")
        for name in ("impc_on_attitude", "mass_estimate"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"MPCSettings.{name} must be true or false, got {getattr(self, name)!r}")

    @property
    def structure(self) -> MPCSettings:
        """What the compiled problems' code depends on: these settings with every run-time input at one
        value. Run-time inputs are ``t_o``, ``alpha``, ``q_i``, the attitude response, the weights
        (:data:`~impc_gym.controllers.cascade.problem.RUNTIME_FIELDS`; the outer problems' only where
        :attr:`outer_weights_at_run_time`), so a tuning trial or a tuned preset reuses the library of
        its structure, and the outer iteration cap, whose compiled capacity is
        :data:`OUTER_ITERATION_CAPACITY` (or the cap, when larger). The tilt cone is compiled in: as
        a run-time input its input unit's derivative would round differently and move every flight's
        last digits. Whether ``velocity_weight`` is zero stays structural: a zero weight has no
        residual at all."""
        outer = {"q": 1.0, "p": 1.0, "r": 1.0, "velocity_weight": 1.0 if self.velocity_weight > 0 else 0.0}
        return replace(self, q_i=0.0, t_o=0.0, alpha=0.0, attitude_response=None, attitude_r=1.0, yaw_weight=1.0,
                       outer_iterations=max(self.outer_iterations, OUTER_ITERATION_CAPACITY),
                       **(outer if self.outer_weights_at_run_time else {}))

    @property
    def outer_weights_at_run_time(self) -> bool:
        """Whether the position and altitude problems read ``q``, ``p``, ``r`` and ``velocity_weight``
        at run time: where both are solved by Gauss-Newton throughout (more than three decisions each,
        so ``control_horizon >= 4``, and no ``newton_after``). Newton's exact Hessian of a run-time
        weight's term rounds differently from that of a compiled-in one (the same numbers to the last
        digit but one), so where a problem uses it the weights stay compiled in and every flight stays
        what it was."""
        return self.control_horizon > 3 and self.newton_after is None

    @property
    def without_impc(self) -> MPCSettings:
        """These settings without the IMPC term's parameters and a given attitude response: what the
        attitude loop's behaviour (and so its identified response) depends on."""
        return replace(self, q_i=0.0, t_o=0.0, alpha=0.0, attitude_response=None)


PRESETS: Mapping[str, MPCSettings] = Presets("cascade", {
    "damped": MPCSettings(),
    "paper_literal": MPCSettings(horizon=18, control_horizon=1, velocity_weight=0.0, r=0.1, attitude_model="instant",
                                 mass_estimate=False, yaw_weight=0.3, outer_iterations=8, attitude_iterations=6),
})
"""Named settings: ``"damped"`` (the default), ``"paper_literal"`` (see the module docstring) and the
tuning protocol's (``impc_gym/tuned_presets.yml``, read on first use): ``"tuned"`` (the cascade MPC), ``"tuned_lqr"``
(the LQR, which reads the cascade's settings) and ``"tuned_impc"`` (the best fixed ``J_i`` on top of
``"tuned"``)."""


def settings_from(preset: str = "damped", **changes) -> MPCSettings:
    """The settings of ``preset`` with ``changes`` (``MPCSettings`` fields) applied.

    Raises:
        ValueError: an unknown preset or field, or a field out of its range.
    """
    if preset not in PRESETS:
        raise ValueError(f"controller preset must be one of {sorted(PRESETS)}, got {preset!r}")
    known = {f.name for f in fields(MPCSettings)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise ValueError(f"unknown MPCSettings field(s) {unknown}; allowed: {sorted(known)}")
    return replace(PRESETS[preset], **changes)


def preset_name(settings: MPCSettings) -> str:
    """The preset whose structural choices ``settings`` shares (``"custom"`` if none)."""
    for name, preset in PRESETS.items():
        if all(getattr(settings, f) == getattr(preset, f)
               for f in ("control_horizon", "velocity_weight", "attitude_model", "mass_estimate")):
            return name
    return "custom"

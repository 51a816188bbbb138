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
    """Settings shared by the cascade's MPC and IMPC (they differ only in ``q_i``) and the LQR; the
    defaults are the ``"damped"`` preset. Each field's range is checked on construction. Why the
    defaults are what they are, and how they were chosen: ``docs/controllers.md`` (Presets).
    """

    control_dt: float = 0.01
    """Period of the attitude MPC and the mixer, s, in [0.001, 0.5]; the plant's rate limit applies per ``control_dt``."""
    dt: float = 0.05
    """Prediction step and period of the position and altitude MPCs, s, a multiple of ``control_dt``."""
    attitude_dt: float = 0.01
    """Prediction step of the attitude MPC, s, a divisor of ``control_dt`` (its dynamics are ~5x faster)."""
    horizon: int = 30
    """Prediction horizon ``N`` of the position and altitude MPCs, steps of ``dt`` in [2, 200] (the paper's 18)."""
    attitude_horizon: int | None = 18
    """Prediction horizon of the attitude MPC, steps of ``attitude_dt`` in [2, 200], the paper's 18: with its
    one move it sets the inner loop's bandwidth. ``None`` shares ``horizon``."""
    control_horizon: int = 6
    """Free moves ``N_u`` of the position and altitude MPCs, in [1, ``horizon``] (the paper's 1): the last
    move is held to the end of the horizon. The attitude MPC keeps one move."""
    move_blocking: MoveBlocking = "front"
    """Where the ``N_u`` moves act (:func:`~impc_gym.controllers.cascade.problem.block_starts`): ``"front"``
    (the paper's) one prediction step each; ``"spread"`` blocks growing by one ratio over the horizon."""
    q: float = 1.0
    """Weight ``Q`` on every tracked position and angle, in [0, 1e6] (the paper's ones)."""
    velocity_weight: float = 0.05
    """Weight ``q_v`` on the velocity error against the target's (position and altitude MPCs, LQR), in
    [0, 1e6]: without it a planner with free moves has nothing that damps it. The paper's Q has none."""
    p: float = 1.0
    """Terminal weight ``P`` on the position error, in [0, 1e6] (the paper's ``P = Q``); the terminal
    velocity weight is ``velocity_weight``."""
    r: float = 0.02
    """Weight ``R`` on the normalised input correction of the position and altitude MPCs, in [1e-9, 1e6]
    (the paper's 0.1, set for one move and no velocity weight)."""
    attitude_r: float = 0.1
    """The attitude MPC's ``R``, in [1e-9, 1e6], the paper's 0.1."""
    q_i: float = 0.0
    """IMPC weight ``Q_i``, in [0, 1e6]; 0 gives the standard MPC."""
    t_o: float = 2.4
    """IMPC optimal time ``t_o``, s, in [0, 100]."""
    alpha: float = 0.5
    """IMPC exponent rate ``alpha``, 1/s, in [0, 10] (the paper's 0.5)."""
    time_reading: TimeReading = "current"
    """The ``t`` of ``J_i``: ``"current"`` the flight time (the paper's words) or ``"per_stage"`` ``t + k dt``."""
    impc_on_attitude: bool = False
    """Also weight the attitude MPC's errors by ``J_i``. Off: ``J_i`` is about reaching the target, whose
    errors the outer MPCs track; scaling the inner weights would change its bandwidth, not the flight."""
    attitude_model: AttitudeModel = "identified"
    """How the position MPC predicts the realised tilt: ``"instant"`` (the commanded tilt at once, the
    paper read literally) or ``"identified"`` (the attitude loop's response, :class:`AttitudeResponse`)."""
    attitude_response: AttitudeResponse | None = None
    """The response the position MPC plans with; ``None`` identifies it from this controller's own attitude
    MPC and mixer (:mod:`~impc_gym.controllers.cascade.identification`), so it follows the inner settings."""
    mass_estimate: bool = True
    """Estimate the mass scale with the external force (an extended Kalman filter,
    :mod:`~impc_gym.controllers.observer`) and use both in every sub-model; off, one lumped force."""
    max_tilt: float = 0.9
    """Bound on each of the roll and pitch references and on their combined tilt, rad, in [0.05, 1.4]."""
    yaw_share: float = 0.5
    """Share of the per-step rate limit the yaw differential may move by, in [0, 0.5]; roll and pitch
    keep the rest of each rotor's window."""
    yaw_authority: float = 0.2
    """Largest yaw differential, as a share of the collective's distance to the nearer input bound, in
    [0, 1]: an unbounded yaw differential can take two rotors to a bound and the roll or pitch torque with them."""
    yaw_weight: float = 1.0
    """Weight of the yaw error relative to roll and pitch in the attitude MPC and the LQR, in [0, 1e6]:
    a small one leaves the attitude cost nearly flat along the yaw differential."""
    attitude_reserve: float = 0.25
    """Share of each rotor's rate window (and of ``u_max`` at both range ends) kept free of the
    collective, in [0, 0.45], so a saturated altitude loop never starves the attitude loop."""
    outer_iterations: int = 20
    """Most (Gauss-)Newton iterations of a position or altitude solve, in [1, 100]; a solve stops once
    its step is below ``step_tol``."""
    newton_after: int | None = None
    """Gauss-Newton iterations of an outer problem of more than three decisions before Newton's exact
    Hessian takes over, in [0, 100]; ``None``: generalised Gauss-Newton throughout."""
    attitude_iterations: int = 8
    """Most Gauss-Newton iterations of an attitude solve, in [1, 100]."""
    qp_iterations: int = 80
    """Most active-set iterations of one QP of more than three decisions, in [1, 1000] (each adds or
    releases one bound; smaller QPs are solved by enumeration)."""
    step_tol: float = 1e-4
    """A (Gauss-)Newton solve stops when its step is below this, normalised input units, in [1e-12, 1]."""
    observer_gain: float = 0.3
    """Gain of the lumped force estimate when ``mass_estimate`` is off, in [0, 1]; 0 ignores unmodelled
    forces, as a plain MPC would."""
    convergence_tol: float = 1e-3
    """A solve whose last step exceeds this (normalised input units, in [0, 1e3]) is applied but counted
    as unconverged in the controller's stats."""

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

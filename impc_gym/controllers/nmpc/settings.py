"""Settings of the full-state NMPC and its IMPC, and the named presets."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

from impc_gym.controllers.checks import check_number
from impc_gym.controllers.impc import TimeReading
from impc_gym.controllers.tuned_presets import Presets

QP_SOLVERS = ("daqp", "active_set")
"""The box-QP solvers of :attr:`NMPCSettings.qp_solver`."""


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of the full-state NMPC and its IMPC (they differ only in ``q_i``).

    ``q``, ``p``, ``yaw_weight`` are the cascade's (:class:`~impc_gym.controllers.cascade.settings.MPCSettings`
    defaults). ``r`` and ``velocity_weight`` were chosen on the NMPC alone (``q_i = 0``) on the paper
    circle, before any IMPC flight, from the sweep in the README ("Full-state NMPC"), where the
    cascade's values were slower; ``r`` weighs here the four rotor inputs themselves, not a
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
            the plan into the tilt cone and the cone's penalty held the paper circle about a centimetre
            off the target; 0.1 (the reason for the default; 1 as well) removed that.
        max_tilt: tilt beyond which the cone penalty acts, rad: 1.2 keeps 0.37 rad (21 degrees) from the
            crash rule's 90 degrees and the Euler angles' singularity. The cascade's 0.9, which its
            attitude loop needs for yaw authority, slowed the paper circle markedly.
        r: weight on each normalised rotor input's deviation from the feed-forward input.
        input_change_weight: weight on the normalised input increments between stages: damps the
            plan's rotor chatter, which the rate limit alone allows (0.1, the first prototype's choice,
            fixed before any IMPC comparison).
        q_i, t_o, alpha, time_reading: the IMPC term (see the module docstring); ``q_i = 0`` is the NMPC.
        mass_estimate, observer_gain: the observer (force and mass-scale filter, or a lumped force
            with ``observer_gain``), the cascade's :mod:`~impc_gym.controllers.observer`.
        iterations: most Gauss-Newton iterations per control step; 1 is the pure real-time
            iteration (the next step continues from where this one stopped, on the shifted
            solution).
        step_tol: a control step's iterations stop once a step is below this (largest change of a
            normalised input; 0.1 is a tenth of the rate limit per control step): one iteration a
            step tracks the moving optimum and lags it, most in a flight's transient, where the
            steps are large. With 0.1 and up to 10 iterations the IMPC's paper circle is first crossed
            as by IPOPT's closed loop, at little more than one iteration a step on average; one
            iteration a step crossed later, and tighter tolerances bought nothing.
        qp_solver: the solver of each iteration's box QP: ``"daqp"`` (the DAQP library's dual
            active-set method, whose factorisation is updated as bounds enter and leave the working
            set, so a QP that changes dozens of bounds, as a flight's first steps do, costs a fraction
            of the project's method; the reason for the default) or ``"active_set"`` (the project's
            primal active-set method, generated as C, :func:`~impc_gym.controllers.solver.active_set_box_qp`,
            which factorises the whole reduced Hessian at every iteration). Both solve the QP exactly;
            a QP DAQP does not solve is solved by the project's method (``stats.unconverged`` counts
            the ones neither finished).
        qp_iterations: most iterations of the project's active-set method on one QP (a cap of 40 left a
            QP unfinished often enough that the paper flight crashed, when each active-set iteration
            added or released a single bound: the reason for the larger default). DAQP keeps its own
            limit and cycling guard.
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
    qp_solver: str = "daqp"
    qp_iterations: int = 150

    def __post_init__(self) -> None:
        checks = {"control_dt": (1e-3, 0.5), "dt": (1e-3, 0.5), "q": (0.0, 1e6), "velocity_weight": (0.0, 1e6),
                  "p": (0.0, 1e6), "yaw_weight": (0.0, 1e6), "max_tilt": (0.05, 1.4), "tilt_weight": (0.0, 1e6), "r": (1e-9, 1e6), "input_change_weight": (0.0, 1e6),
                  "q_i": (0.0, 1e6), "t_o": (0.0, 100.0), "alpha": (0.0, 10.0), "observer_gain": (0.0, 1.0),
                  "step_tol": (0.0, 5.0)}
        for name, (lo, hi) in checks.items():
            check_number("NMPCSettings", name, getattr(self, name), lo, hi)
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
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"NMPCSettings.qp_solver must be one of {', '.join(QP_SOLVERS)}, got {self.qp_solver!r}")
        if not isinstance(self.mass_estimate, bool):
            raise ValueError(f"NMPCSettings.mass_estimate must be true or false, got {self.mass_estimate!r}")

    @property
    def structure(self) -> NMPCSettings:
        """What the compiled functions depend on (``t_o``, ``alpha``, ``q_i`` are run-time parameters)."""
        return replace(self, q_i=0.0, t_o=0.0, alpha=0.0)



NMPC_PRESETS: Mapping[str, NMPCSettings] = Presets("nmpc", {"default": NMPCSettings()})
"""Named NMPC settings: ``"default"`` (the class defaults) and the tuning protocol's
(``impc_gym/tuned_presets.yml``, read on first use): ``"tuned"`` and ``"tuned_impc"`` (the best fixed ``J_i`` on top of it)."""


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

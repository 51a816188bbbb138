"""Settings of the full-state NMPC and its IMPC, and the named presets."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

from impc_gym.controllers.checks import check_number
from impc_gym.controllers.impc import TimeReading
from impc_gym.controllers.tuned_presets import Presets

QP_SOLVERS = ("daqp", "active_set")
"""The box-QP solvers of :attr:`NMPCSettings.qp_solver`."""

RUNTIME_FIELDS = ("q", "velocity_weight", "p", "yaw_weight", "tilt_weight", "r", "input_change_weight", "max_tilt")
"""The settings the compiled functions read at run time, every weight and the tilt cone (the packed
input's ``tuning``, the problem parameter's last entries; :mod:`impc_gym.controllers.nmpc.problem`)."""


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of the full-state NMPC and its IMPC (they differ only in ``q_i``). Each field's range is
    checked on construction; how the defaults were chosen (on the NMPC alone, before any IMPC
    flight): ``docs/controllers.md`` (Full-state NMPC).
    """

    control_dt: float = 0.01
    """Control period, s, in [0.001, 0.5]: the NMPC is solved every control step, and the plant's rate
    limit applies per ``control_dt``."""
    dt: float = 0.05
    """Prediction step, s, a multiple of ``control_dt`` (the horizon is ``horizon * dt``)."""
    horizon: int = 18
    """Prediction horizon ``N``, steps of ``dt`` in [2, 200], the paper's 18."""
    substeps: int = 1
    """RK4 steps per prediction step, in [1, 20]."""
    q: float = 1.0
    """Weight on the position error, in [0, 1e6] (the paper's Q, as the cascade's)."""
    velocity_weight: float = 0.05
    """Weight on the velocity error against the target's, in [0, 1e6]."""
    p: float = 1.0
    """Terminal weight on the position error, in [0, 1e6] (the paper's ``P = Q``)."""
    yaw_weight: float = 0.3
    """Weight on the yaw angle (reference 0) relative to ``q``, in [0, 1e6] (the cascade's ``paper_literal``
    value)."""
    max_tilt: float = 1.2
    """Tilt beyond which the cone penalty acts, rad, in [0.05, 1.4]: 1.2 keeps 21 degrees from the crash
    rule's 90 and the Euler angles' singularity."""
    tilt_weight: float = 0.1
    """Weight on roll and pitch against the feed-forward tilt relative to ``q``, in [0, 1e6]: without it
    the horizon's last stages, where a tilt barely moves the position, swing the plan into the tilt cone."""
    r: float = 0.01
    """Weight on each normalised rotor input's deviation from the feed-forward input, in [1e-9, 1e6] (rotor
    inputs, not a sub-MPC's tilt or collective: the cascade's ``r`` carries no meaning over)."""
    input_change_weight: float = 0.1
    """Weight on the normalised input increments between stages, in [0, 1e6]: damps the rotor chatter the
    rate limit alone allows."""
    q_i: float = 0.0
    """IMPC weight ``Q_i``, in [0, 1e6]; 0 is the NMPC."""
    t_o: float = 2.4
    """IMPC optimal time ``t_o``, s, in [0, 100]."""
    alpha: float = 0.5
    """IMPC exponent rate ``alpha``, 1/s, in [0, 10] (the paper's 0.5)."""
    time_reading: TimeReading = "current"
    """The ``t`` of ``J_i``: ``"current"`` the flight time or ``"per_stage"`` ``t + k dt``."""
    mass_estimate: bool = True
    """Estimate the mass scale with the external force (the cascade's filter,
    :mod:`~impc_gym.controllers.observer`); off, one lumped force with ``observer_gain``."""
    observer_gain: float = 0.3
    """Gain of the lumped force estimate when ``mass_estimate`` is off, in [0, 1]."""
    iterations: int = 10
    """Most Gauss-Newton iterations per control step, in [1, 1000]; 1 is the pure real-time iteration."""
    step_tol: float = 0.1
    """A control step's iterations stop once a step (the largest change of a normalised input) is below
    this, in [0, 5]: 0.1 is a tenth of the rate limit per control step, so one iteration suffices once
    the optimum moves slowly and more follow it through a transient."""
    qp_solver: str = "daqp"
    """The box-QP solver of each iteration, one of :data:`QP_SOLVERS`: ``"daqp"`` (DAQP's dual active-set
    method, which updates its factorisation as bounds change, so a QP changing dozens of bounds stays
    cheap) or ``"active_set"`` (the project's generated-C method, which also solves any QP DAQP leaves)."""
    qp_iterations: int = 150
    """Most iterations of the project's active-set method on one QP, in [1, 1000] (each adds or releases
    one bound); DAQP keeps its own limit."""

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
        """What the compiled functions depend on: ``t_o``, ``alpha``, ``q_i``, the weights and the tilt
        cone (:data:`RUNTIME_FIELDS`) are run-time parameters, so a tuning trial or a tuned preset
        reuses the library of its structure, and the iterations' count, their stop and the choice of QP
        solver steer the Python loop that calls the functions, not the functions (``qp_iterations``
        stays: the project's QP unrolls them)."""
        return replace(self, q_i=0.0, t_o=0.0, alpha=0.0, iterations=1, step_tol=0.0, qp_solver="daqp",
                       **dict.fromkeys(RUNTIME_FIELDS, 1.0))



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

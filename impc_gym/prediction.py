"""What a controller knows of the target it chases: the whole trajectory, or measurements and a prediction.

With ``target_knowledge: "trajectory"`` (the paper's case) a controller reads the target's future from
a :class:`~impc_gym.scenarios.TargetTable`. With ``"measured"`` it is handed a :class:`MeasuredTarget`
instead, and :func:`target_table` gives it a :class:`PredictingTable` with the same ``window``
interface: asked at flight time ``t``, the table measures the target's position and velocity at ``t``
(the true values plus Gaussian noise), updates a Kalman filter and answers every requested row, past
or future, from the filter's estimate extrapolated by the scenario's ``prediction`` model. It never
evaluates the target at any time but the measurement's.

The models (one linear Kalman filter per axis; the axes share the model, so they share the covariance):

``constant_velocity``
    state (position, velocity) driven by white acceleration of density :data:`ACCEL_DENSITY`; the
    prediction is a straight line at the estimated velocity, with zero acceleration.
``constant_acceleration``
    state (position, velocity, acceleration) driven by white jerk of density :data:`JERK_DENSITY`; the
    acceleration is estimated from how the measured velocity changes, and the prediction is the
    parabola ``p + v d + a d^2 / 2``. Chosen over a constant turn rate because the manoeuvring target
    (:class:`~impc_gym.scenarios.ManoeuvringTarget`) holds a constant acceleration between its jumps,
    so this model is exact there and its filter is linear (a turn-rate model needs an extended filter
    and is exact only for turns at constant speed, which the manoeuvres are not).

Noise: the measurement at ``t`` draws from ``(measurement_seed, t in microseconds)``, so every table of
one controller sees the same measurement at the same time, and the same scenario flies the same.

:class:`TargetTracker` is what an observer beside the controller (an env's observation) may know of the
target at a control step: the present of a known trajectory, or the filter's estimate from the
measurements so far.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from impc_gym.scenarios import PREDICTION_MODELS, Scenario, Target, TargetTable

ACCEL_DENSITY = 4.0
"""White-acceleration density of the constant-velocity filter, m^2/s^3: about a 2 m/s^2 change of
the target's velocity per second, what the pursuit targets' manoeuvres do."""
JERK_DENSITY = 10.0
"""White-jerk density of the constant-acceleration filter, m^2/s^5: an acceleration jump of a few
m/s^2 about once a second, the pursuit sampler's manoeuvres."""
MIN_VARIANCE = 1e-12
"""Floor of the measurement variances: a noise-free measurement still leaves the filter's
innovation covariance invertible."""
INITIAL_ACCEL_STD = 5.0
"""Standard deviation of the unknown acceleration at the first measurement, m/s^2."""


@dataclass(frozen=True)
class MeasuredTarget:
    """A target as a controller with ``target_knowledge: "measured"`` is told of it.

    Args:
        truth: the target that flies; read only at a measurement's time.
        noise: standard deviations of the position (m) and velocity (m/s) measurements.
        prediction: the horizon model, one of :data:`~impc_gym.scenarios.PREDICTION_MODELS`.
        seed: the noise's seed (the scenario's ``measurement_seed``).
    """

    truth: Target
    noise: tuple[float, float] = (0.0, 0.0)
    prediction: str = "constant_velocity"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.prediction not in PREDICTION_MODELS:
            raise ValueError(f"prediction must be one of {list(PREDICTION_MODELS)}, got {self.prediction!r}")

    def measure(self, t: float) -> np.ndarray:
        """The measured position and velocity at flight time ``t`` (>= 0), a ``(2, 3)`` array."""
        pos, vel, _ = self.truth.kinematics(np.array([float(t)]))
        z = np.vstack([pos, vel])
        if any(self.noise):
            rng = np.random.default_rng([self.seed, round(t * 1e6)])
            z += np.asarray(self.noise)[:, None] * rng.standard_normal((2, 3))
        return z


def known_target(scenario: Scenario) -> Target | MeasuredTarget:
    """What a controller flying ``scenario`` is handed at ``reset``: the target itself when its
    trajectory is known, else a :class:`MeasuredTarget` of the scenario's noise, model and seed."""
    if scenario.target_knowledge == "trajectory":
        return scenario.target
    return MeasuredTarget(scenario.target, scenario.measurement_noise, scenario.prediction, scenario.measurement_seed)


def target_table(target: Target | MeasuredTarget, step: float) -> TargetTable | PredictingTable:
    """The rows a controller reads of ``target`` on the grid ``step`` (s): a :class:`TargetTable` of the
    true trajectory, or a :class:`PredictingTable` when ``target`` is a :class:`MeasuredTarget`.

    Args:
        target: what the controller was handed at ``reset`` (see :func:`known_target`).
        step: the spacing of the rows, s.
    """
    if isinstance(target, MeasuredTarget):
        return PredictingTable(target, step)
    return TargetTable(target, step)


def _model(prediction: str, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` and process-noise covariance ``Q`` of one axis over ``dt`` seconds."""
    if prediction == "constant_velocity":
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = ACCEL_DENSITY * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        return f, q
    f = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q = JERK_DENSITY * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                                 [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                                 [dt**3 / 6, dt**2 / 2, dt]])
    return f, q


class PredictingTable:
    """A :class:`~impc_gym.scenarios.TargetTable` for a measured target: ``window(t, first, count)``
    measures at ``t`` (once per new ``t``), filters, and predicts the rows at
    ``t + step * (first + arange(count))`` from the estimate (module docstring).

    Args:
        target: the measured target (noise, model, seed).
        step: the spacing of the rows, s.
    """

    def __init__(self, target: MeasuredTarget, step: float):
        self.target = target
        self.step = float(step)
        self._order = 2 if target.prediction == "constant_velocity" else 3
        variance = np.maximum(np.square(target.noise), MIN_VARIANCE)
        self._noise_covariance = np.diag(variance)
        self._observe = np.eye(2, self._order)
        self._t: float | None = None
        self._estimate = np.zeros((self._order, 3))  # rows: position, velocity(, acceleration); columns: axes
        self._covariance = np.zeros((self._order, self._order))

    def _update(self, t: float) -> None:
        """Fold the measurement at ``t`` into the estimate."""
        z = self.target.measure(t)
        if self._t is None:
            self._estimate[:2] = z
            self._covariance = np.diag([*np.diag(self._noise_covariance), INITIAL_ACCEL_STD**2][:self._order])
            self._t = t
            return
        if t < self._t:
            raise ValueError(f"the target was measured at t = {self._t:g} s already; asked at t = {t:g} s")
        f, q = _model(self.target.prediction, t - self._t)
        x, p = f @ self._estimate, f @ self._covariance @ f.T + q
        h = self._observe
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + self._noise_covariance)
        self._estimate = x + gain @ (z - h @ x)
        self._covariance = (np.eye(self._order) - gain @ h) @ p
        self._t = t

    def estimate(self, t: float) -> np.ndarray:
        """The filter's estimate at flight time ``t`` after the measurement at ``t``, ``(3, 3)``: rows
        position, velocity, acceleration (zero under ``constant_velocity``), columns x, y, z. It is
        where every predicted row starts from, so it is what the controller knows of the target at ``t``.

        Args:
            t: flight time, s, not before the last measurement.
        """
        return self.window(t, 0, 1)[0].reshape(3, 3)

    def window(self, t: float, first: int, count: int) -> np.ndarray:
        """``(count, 9)`` rows of predicted position, velocity, acceleration."""
        if t != self._t:
            self._update(float(t))
        d = (self.step * (first + np.arange(count)))[:, None]
        pos, vel = self._estimate[0], self._estimate[1]
        acc = self._estimate[2] if self._order == 3 else np.zeros(3)
        return np.hstack([pos + vel * d + 0.5 * acc * d * d, vel + acc * d, np.broadcast_to(acc, (count, 3))])


class TargetTracker:
    """What a controller knows of its target at each control step, for an observer that must show no
    more (the adaptive env's observation, the once-per-flight features of ``FlightTime-v0``).

    With a known trajectory: the target's position, velocity and acceleration at the step's time, the
    present (never a later time). With a :class:`MeasuredTarget`: the estimate of a filter fed the
    measurement at every control step ``k * control_dt`` up to the asked one. Those are the times, and
    so the noise draws, at which a controller measuring once per control step (the NMPC, the
    cascade's attitude loop) measures; the filter is the same, so its estimate is the controller's.
    Measurements skipped between two questions are folded in on the next one, so the answer does not
    depend on how often it is asked.

    Args:
        target: what the controller is handed at ``reset`` (:func:`known_target`).
        control_dt: the controller's control period, s.
    """

    def __init__(self, target: Target | MeasuredTarget, control_dt: float):
        if not control_dt > 0:
            raise ValueError(f"control_dt must be a positive number of seconds, got {control_dt!r}")
        self.target = target
        self.control_dt = float(control_dt)
        self._table = PredictingTable(target, self.control_dt) if isinstance(target, MeasuredTarget) else None
        self._steps = -1
        self._known = np.zeros((3, 3))

    @property
    def measured(self) -> bool:
        """Whether the target is only measured (its estimate is shown), not known."""
        return self._table is not None

    def at(self, steps: int) -> np.ndarray:
        """What is known at flight time ``steps * control_dt``, ``(3, 3)``: rows position, velocity,
        acceleration, columns x, y, z.

        Args:
            steps: control steps flown, not fewer than at the previous question of a measured target.
        """
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps must be a count of control steps (>= 0), got {steps}")
        if self._table is None:
            return np.vstack(self.target.kinematics(np.array([steps * self.control_dt])))
        if steps < self._steps:
            raise ValueError(f"the tracker has measured up to step {self._steps}; asked at step {steps}")
        for k in range(self._steps + 1, steps + 1):
            self._known = self._table.estimate(k * self.control_dt)
        self._steps = steps
        return self._known.copy()

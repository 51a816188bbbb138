"""What a controller knows of the target it chases: the whole trajectory, or measurements and a prediction.

With ``target_knowledge: "trajectory"`` (the paper's case) a controller reads the target's future from
a :class:`TargetTable`. With ``"measured"`` it is handed a :class:`MeasuredTarget` instead, and
:func:`target_table` gives it a :class:`PredictingTable` with the same ``window`` interface: asked at
flight time ``t``, the table measures the target's position and velocity at ``t`` (the true values plus
Gaussian noise), updates a Kalman filter and answers every requested row, past or future, from the
filter's estimate extrapolated by the scenario's ``prediction`` model. The estimate at ``t`` folds in
the measurements up to ``t`` and no later one (filtered ahead at a flight's known control times, with
the same numbers as when asked).

The models (one linear Kalman filter per axis; the axes share the model, so they share the covariance):

``constant_velocity``
    state (position, velocity) driven by white acceleration of density :data:`ACCEL_DENSITY`; the
    prediction is a straight line at the estimated velocity, with zero acceleration.
``constant_acceleration``
    state (position, velocity, acceleration) driven by white jerk of density :data:`JERK_DENSITY`; the
    prediction is the parabola ``p + v d + a d^2 / 2``. Chosen over a constant turn rate because the
    manoeuvring target (:class:`~impc_gym.core.scenarios.ManoeuvringTarget`) holds a constant
    acceleration between its jumps, so this model is exact there and its filter is linear.

Noise: the measurement at ``t`` draws from ``(measurement_seed, t in microseconds)``, so every table of
one controller sees the same measurement at the same time, and the same scenario flies the same.
:class:`TargetTracker` (built by :func:`target_tracker`) is what an observer beside the controller (an
env's observation) may know of the target at a control step: the present of a known trajectory, or
the filter's estimate from the measurements so far.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from impc_gym.core.scenarios import PREDICTION_MODELS, Scenario, Target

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


class TargetTable:
    """A target's kinematics sampled on the grid ``t = i * step``, extended on demand.

    Controllers ask for the target at many overlapping times every step; evaluating the closed form
    each time costs more than the optimisation. ``window(t, first, count)`` returns rows for times
    ``t + step * (first + arange(count))`` from the table when ``t`` lies on the grid, and evaluates
    the closed form otherwise.
    """

    CHUNK = 4096

    def __init__(self, target: Target, step: float):
        self.target = target
        self.step = float(step)
        self._start = -64  # grid index of row 0: a few steps of negative time for backward windows
        self._rows = np.empty((0, 9))

    def _extend(self, last_index: int) -> None:
        count = max(last_index - self._start + 1, self._rows.shape[0] + self.CHUNK)
        times = self.step * (self._start + np.arange(count))
        self._rows = np.hstack(self.target.kinematics(times))

    def window(self, t: float, first: int, count: int) -> np.ndarray:
        """``(count, 9)`` rows of position, velocity, acceleration."""
        ratio = t / self.step
        index = round(ratio)
        if abs(ratio - index) > 1e-6:
            return np.hstack(self.target.kinematics(t + self.step * (first + np.arange(count))))
        i0 = index + first - self._start
        if i0 < 0:
            return np.hstack(self.target.kinematics(t + self.step * (first + np.arange(count))))
        if i0 + count > self._rows.shape[0]:
            self._extend(index + first + count)
        return self._rows[i0:i0 + count]


@dataclass(frozen=True)
class MeasuredTarget:
    """A target as a controller with ``target_knowledge: "measured"`` is told of it.

    Args:
        truth: the target that flies; read only at a measurement's time.
        noise: standard deviations of the position (m) and velocity (m/s) measurements.
        prediction: the horizon model, one of :data:`~impc_gym.core.scenarios.PREDICTION_MODELS`.
        seed: the noise's seed (the scenario's ``measurement_seed``).
        control_times: the flight's control-step times (s, increasing), at which its controller
            will measure: a table measures and filters a few of them ahead and computes its rows for
            them at once (:class:`PredictingTable`). A question at any other time is answered too.
    """

    truth: Target
    noise: tuple[float, float] = (0.0, 0.0)
    prediction: str = "constant_velocity"
    seed: int = 0
    control_times: tuple[float, ...] = field(default=(), repr=False, compare=False)
    _control_index: dict[float, int] = field(init=False, repr=False, compare=False)
    _measured: dict[float, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.prediction not in PREDICTION_MODELS:
            raise ValueError(f"prediction must be one of {list(PREDICTION_MODELS)}, got {self.prediction!r}")
        object.__setattr__(self, "_control_index", {t: i for i, t in enumerate(self.control_times)})
        # The measurements taken, by time: a controller's tables measure at many of the same times
        # (the cascade's position loop at every fifth of its attitude loop's), and a noise draw
        # costs more than the filter's step.
        object.__setattr__(self, "_measured", {})

    def control_step(self, t: float) -> int | None:
        """The index of ``t`` in :attr:`control_times` (``None`` when it is not one of them)."""
        return self._control_index.get(t)

    def measure(self, t: float) -> np.ndarray:
        """The measured position and velocity at flight time ``t`` (>= 0), a read-only ``(2, 3)`` array."""
        t = float(t)
        z = self._measured.get(t)
        if z is None:
            z = self.truth.kinematics_at(t)[:2]
            if any(self.noise):
                rng = np.random.default_rng([self.seed, round(t * 1e6)])
                z += np.asarray(self.noise)[:, None] * rng.standard_normal((2, 3))
            z.flags.writeable = False
            self._measured[t] = z
        return z


def known_target(scenario: Scenario, control_times: tuple[float, ...] = ()) -> Target | MeasuredTarget:
    """What a controller flying ``scenario`` is handed at ``reset``: the target itself when its
    trajectory is known, else a :class:`MeasuredTarget` of the scenario's noise, model and seed.

    Args:
        scenario: the flight's scenario.
        control_times: the flight's control-step times, s (:attr:`MeasuredTarget.control_times`).
    """
    knowledge = scenario.target_knowledge
    if not knowledge.measured:
        return scenario.target
    return MeasuredTarget(scenario.target, knowledge.measurement_noise, knowledge.prediction, knowledge.measurement_seed,
                          tuple(control_times))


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


class _FilterStep:
    """One measurement in a filter's history of measurement times, with what it does to the estimate.

    A Kalman filter's covariance and gains depend on the model, the measurement variances and the
    times measured at, never on the measurements. Every flight of one controller measures at the same
    times, so the steps are computed once and shared: the step after this one at time ``t`` is
    ``following[t]``. Applying a step is then the estimate's update alone.

    Attributes:
        t: the measurement's time, s (``None`` at the root, before the first measurement).
        transition: the model's transition from the previous measurement (``None`` at the first).
        gain: the Kalman gain of this measurement (``None`` at the first).
        covariance: the estimate's covariance after this measurement.
        following: the steps measured next, by their time.
    """

    __slots__ = ("t", "transition", "gain", "covariance", "following")

    def __init__(self, t: float | None, transition: np.ndarray | None, gain: np.ndarray | None,
                 covariance: np.ndarray | None):
        self.t, self.transition, self.gain, self.covariance = t, transition, gain, covariance
        self.following: dict[float, _FilterStep] = {}


_FILTER_ROOTS: dict[tuple, _FilterStep] = {}
"""The shared histories (:class:`_FilterStep`), one root per model and measurement variances."""
MAX_SHARED_STEPS = 100_000
"""Most filter steps kept for sharing (about 1 kB each); beyond it the shared histories are dropped
and grown again, so memory stays bounded however many control grids and noise levels are flown."""
_shared_steps = 0


def _filter_root(prediction: str, variance: np.ndarray) -> _FilterStep:
    """The root of the shared history of a filter with model ``prediction`` and measurement ``variance``."""
    key = (prediction, *variance.tolist())
    if key not in _FILTER_ROOTS:
        _FILTER_ROOTS[key] = _FilterStep(None, None, None, None)
    return _FILTER_ROOTS[key]


class PredictingTable:
    """A :class:`TargetTable` for a measured target: ``window(t, first, count)``
    measures at ``t`` (once per new ``t``), filters, and predicts the rows at
    ``t + step * (first + arange(count))`` from the estimate (module docstring).

    When ``t`` is one of the target's ``control_times``, the table filters ahead: it measures at the
    control times that follow with the stride of its last two questions (every control step for a
    loop asked every step, every fifth for one asked every fifth), up to :attr:`MAX_AHEAD` of them,
    and computes a window's rows for all of them in one pass. Each question at a time of that run
    reads its rows; any other question drops the run and measures when asked. The numbers are the
    same either way: every estimate is computed by the same operations from the same measurements.

    Args:
        target: the measured target (noise, model, seed, control times).
        step: the spacing of the rows, s.
    """

    MAX_AHEAD = 64
    """Most control times filtered ahead at once; a run starts at 2 and doubles while it is read to
    its end, so a flight that stops early filters at most about as many steps again as it flew."""

    def __init__(self, target: MeasuredTarget, step: float):
        self.target = target
        self.step = float(step)
        self._order = 2 if target.prediction == "constant_velocity" else 3
        variance = np.maximum(np.square(target.noise), MIN_VARIANCE)
        self._noise_covariance = np.diag(variance)
        self._observe = np.eye(2, self._order)
        self._offsets: dict[tuple[int, int], np.ndarray] = {}
        # The run filtered ahead (the last question's step and estimate start it before the first):
        # its times, filter steps and estimates, its control-time indices, the rows of each window
        # asked of it (transposed: run, column, row), where the questions are in it and its length
        # to come.
        self._run_times: list[float | None] = [None]
        self._run_steps = [_filter_root(target.prediction, variance)]
        self._run_estimates = [np.zeros((self._order, 3))]  # rows: position, velocity(, acceleration); columns: axes
        self._run_indices: list[int | None] = [None]
        self._run_rows: dict[tuple[int, int], np.ndarray] = {}
        self._run_at = 0
        self._run_length = 1

    def _next_step(self, step: _FilterStep, t: float) -> _FilterStep:
        """The filter's step measuring at ``t`` after ``step``, computed on its first use."""
        global _shared_steps
        following = step.following.get(t)
        if following is not None:
            return following
        if step.t is None:
            covariance = np.diag([*np.diag(self._noise_covariance), INITIAL_ACCEL_STD**2][:self._order])
            following = _FilterStep(t, None, None, covariance)
        else:
            f, q = _model(self.target.prediction, t - step.t)
            p = f @ step.covariance @ f.T + q
            h = self._observe
            gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + self._noise_covariance)
            following = _FilterStep(t, f, gain, (np.eye(self._order) - gain @ h) @ p)
        if _shared_steps >= MAX_SHARED_STEPS:
            _FILTER_ROOTS.clear()
            _shared_steps = 0
        step.following[t] = following
        _shared_steps += 1
        return following

    def _update(self, t: float) -> None:
        """Fold the measurement at ``t`` into the estimate: from the run filtered ahead when ``t`` is
        its next time, else by filtering a new run from ``t`` (``t`` alone when it is no control time)."""
        at = self._run_at
        if at + 1 < len(self._run_times) and self._run_times[at + 1] == t:
            self._run_at = at + 1
            return
        last = self._run_times[at]
        if last is not None and t < last:
            raise ValueError(f"the target was measured at t = {last:g} s already; asked at t = {t:g} s")
        # A question off the run starts short again; a run read to its end doubles.
        self._run_length = 2 if at + 1 < len(self._run_times) else min(2 * self._run_length, self.MAX_AHEAD)
        index, previous = self.target.control_step(t), self._run_indices[at]
        times, indices = [t], [index]
        if index is not None:
            stride = 1 if previous is None else max(index - previous, 1)
            indices.extend(range(index + stride, len(self.target.control_times), stride)[:self._run_length - 1])
            times.extend(self.target.control_times[i] for i in indices[1:])
        estimate, step = self._run_estimates[at], self._run_steps[at]
        steps, estimates = [], []
        observe = self._observe
        for time in times:
            z = self.target.measure(time)
            step = self._next_step(step, time)
            if step.transition is None:
                estimate = estimate.copy()
                estimate[:2] = z
            else:
                x = step.transition @ estimate
                estimate = x + step.gain @ (z - observe @ x)
            steps.append(step)
            estimates.append(estimate)
        self._run_times, self._run_steps, self._run_estimates, self._run_indices = times, steps, estimates, indices
        self._run_rows, self._run_at = {}, 0

    def estimate(self, t: float) -> np.ndarray:
        """The filter's estimate at flight time ``t`` after the measurement at ``t``, ``(3, 3)``: rows
        position, velocity, acceleration (zero under ``constant_velocity``), columns x, y, z. It is
        where every predicted row starts from, so it is what the controller knows of the target at ``t``.

        Args:
            t: flight time, s, not before the last measurement.
        """
        return self.window(t, 0, 1)[0].reshape(3, 3)

    def window(self, t: float, first: int, count: int) -> np.ndarray:
        """``(count, 9)`` rows of predicted position, velocity, acceleration (read-only: the rows of
        the whole run filtered ahead are computed at once)."""
        if t != self._run_times[self._run_at]:
            self._update(float(t))
        rows = self._run_rows.get((first, count))
        if rows is None:
            rows = self._run_rows[first, count] = self._predict(first, count)
        return rows[self._run_at].T

    def _predict(self, first: int, count: int) -> np.ndarray:
        """The window ``(first, count)`` of every estimate of the run, transposed: ``(run, 9, count)``."""
        d = self._offsets.get((first, count))
        if d is None:
            d = self._offsets[first, count] = self.step * (first + np.arange(count))
        states = np.zeros((len(self._run_estimates), 9, 1))  # zero acceleration under constant_velocity
        states[:, :3 * self._order, 0] = np.reshape(self._run_estimates, (-1, 3 * self._order))
        # p + v d + a d^2 / 2, v + a d and a, each in the order of those formulas (the same bits as
        # evaluating them one by one), with the fewest NumPy calls (rows (p, v) + (v, a) d at once)
        # along the long axis, the window's rows.
        rows = np.empty((states.shape[0], 9, count))
        moving = rows[:, 0:6]
        np.multiply(states[:, 3:9], d, out=moving)
        np.add(states[:, 0:6], moving, out=moving)
        curve = 0.5 * states[:, 6:9] * d
        curve *= d
        rows[:, 0:3] += curve
        rows[:, 6:9] = states[:, 6:9]
        rows.flags.writeable = False
        return rows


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


def target_tracker(scenario: Scenario, control_dt: float) -> TargetTracker:
    """What the controller flying ``scenario`` knows of its target at each control step: a
    :class:`TargetTracker` of :func:`known_target`. The one way an observer (the envs' observations,
    the landscape's in-flight features) sees the target, so none can show more than the controller knows.

    Args:
        scenario: the flight's scenario.
        control_dt: the controller's control period, s (> 0).
    """
    return TargetTracker(known_target(scenario), control_dt)

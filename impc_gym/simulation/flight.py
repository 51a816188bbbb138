"""Closed loop: a controller flies the plant through a scenario; the flight log carries the paper's metrics.

Metrics (all on the position error ``p - p_target``, per axis):

* ``flight_time``: the first plant step at which ``|error| < tolerance`` on x, y and z at once
  (the paper's Table II); ``None`` when that never happens within ``duration``.
* ``settling_time``: the first time after which the error stays within tolerance until the end of
  the flight (``None`` if it does not); smoother in ``t_o`` than ``flight_time``.
* ``total_error``: per-axis sum of ``|error|`` over the control steps (the paper's Table I);
  ``min_error``: per-axis minimum over the control steps.
* ``crashed``: the state became non-finite, ``|roll|`` or ``|pitch|`` reached 90 degrees, or the
  quadrotor went farther than ``crash_distance`` from the target; the flight stops there.

:func:`run_flight` flies a whole scenario; :class:`Flight` is the same loop advanced piece by piece
(the adaptive environment changes ``t_o`` between pieces).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from impc_gym.controllers.base import Controller
from impc_gym.core.plant import Plant, QuadrotorParams
from impc_gym.core.prediction import known_target
from impc_gym.core.scenarios import Scenario, as_scenario


@dataclass(frozen=True)
class SimConfig:
    """Closed-loop settings.

    Attributes:
        plant_dt: RK4 step of the plant, s (at most 0.01).
        crash_distance: distance from the target beyond which the flight counts as crashed, m.
        stop_at_reach: end the flight at the first reach (learning needs only the flight time).
    """

    plant_dt: float = 0.01
    crash_distance: float = 50.0
    stop_at_reach: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.plant_dt) and 0 < self.plant_dt <= Plant.MAX_DT):
            raise ValueError(f"SimConfig.plant_dt must be in (0, {Plant.MAX_DT}] s, got {self.plant_dt}")
        if not (math.isfinite(self.crash_distance) and self.crash_distance > 0):
            raise ValueError(f"SimConfig.crash_distance must be > 0 m, got {self.crash_distance}")


@dataclass
class FlightLog:
    """Everything one flight produced. Arrays are indexed by plant step (``times``, ``states``,
    ``targets``) or by control step (``control_times``, ``inputs``, ``references``)."""

    scenario: Scenario
    controller: str
    t_o: float | None
    times: np.ndarray
    states: np.ndarray
    targets: np.ndarray
    control_times: np.ndarray
    inputs: np.ndarray
    references: np.ndarray
    crashed: bool
    solver_steps: int
    solver_failures: int
    metrics: dict = field(default_factory=dict)

    @property
    def flight_time(self) -> float | None:
        return self.metrics["flight_time"]

    @property
    def reached(self) -> bool:
        return self.metrics["flight_time"] is not None

    def summary(self) -> dict:
        """JSON-ready metrics of the flight."""
        return {"controller": self.controller, "t_o": self.t_o, **self.metrics, "crashed": self.crashed,
                "solver_steps": self.solver_steps, "solver_failures": self.solver_failures}


def compute_metrics(times, positions, targets, control_index, tolerance: float, duration: float) -> dict:
    """The paper's metrics from a log (see the module docstring).

    ``positions`` and ``targets`` are ``(n, 3)`` at ``times``; ``control_index`` selects the rows that
    are control steps (for ``total_error`` and ``min_error``).
    """
    error = np.abs(np.asarray(positions) - np.asarray(targets))
    inside = np.all(error < tolerance, axis=1)
    hits = np.flatnonzero(inside)
    flight_time = round(float(times[hits[0]]), 9) if hits.size else None
    settling_time = None
    if hits.size and inside[-1] and times[-1] >= duration - 1e-9:
        outside = np.flatnonzero(~inside)
        settling_time = round(float(times[outside[-1] + 1]) if outside.size else float(times[0]), 9)
    ctrl = error[np.asarray(control_index)]
    return {
        "flight_time": flight_time,
        "reached": flight_time is not None,
        "settling_time": settling_time,
        "total_error": ctrl.sum(axis=0).tolist(),
        "min_error": ctrl.min(axis=0).tolist(),
        "final_distance": float(np.linalg.norm(np.asarray(positions)[-1] - np.asarray(targets)[-1])),
    }


def run_flight(scenario: Scenario | dict | None, controller: Controller, config: SimConfig | None = None,
               params: QuadrotorParams | None = None) -> FlightLog:
    """Fly ``controller`` on the plant through ``scenario`` (the paper's when ``None``).

    ``params`` are the plant's physical parameters (the controller's by default), with the
    scenario's ``mass_scale`` and ``wind`` applied to the plant only.
    """
    flight = Flight(scenario, controller, config, params)
    flight.advance_until(flight.scenario.duration)
    return flight.log()


_PLANTS: dict = {}


def _plant(params: QuadrotorParams, dt: float, substeps: int, scenario: Scenario) -> Plant:
    """A plant with the scenario's mismatch. The compiled integrator is shared (built once per key);
    ``mass_scale`` and ``wind`` belong to the copy, so interleaved flights never see each other's."""
    key = (params, dt, substeps)
    if key not in _PLANTS:
        _PLANTS[key] = Plant(params, dt, substeps)
    plant = copy.copy(_PLANTS[key])
    plant.mass_scale = float(scenario.mass_scale)
    plant.wind = np.asarray(scenario.wind, float).copy()
    return plant


def check_start(scenario: Scenario, config: SimConfig) -> None:
    """``ValueError`` when ``scenario`` starts at or beyond ``config.crash_distance`` from its target:
    the flight would count as crashed before it began (a scenario may start up to 100 m away, so a
    valid scenario can still be one that ``config`` cannot fly)."""
    start_distance = math.dist(scenario.start, scenario.target.position(0.0))
    if start_distance >= config.crash_distance:
        raise ValueError(f"scenario.start is {start_distance:.1f} m from the target at t = 0, not within "
                         f"SimConfig.crash_distance ({config.crash_distance:g} m): the flight would count "
                         "as crashed before it began")


class Flight:
    """One flight of ``controller`` through ``scenario``, advanced on demand.

    Args:
        scenario: a :class:`~impc_gym.core.scenarios.Scenario`, a scenario dict, or ``None`` (the paper's).
        controller: any :class:`~impc_gym.controllers.base.Controller`; :meth:`Controller.reset` is
            called here, with what the scenario's ``target_knowledge`` lets it know of the target
            (:func:`~impc_gym.core.prediction.known_target`, told the flight's control times, at which a
            measured target's tables then filter ahead).
        config: :class:`~impc_gym.simulation.flight.SimConfig` (plant step, crash distance, stop at reach).
        params: the plant's physical parameters (the controller's by default); the scenario's
            ``mass_scale`` and ``wind`` apply to the plant only.

    Attributes:
        steps: control steps flown so far; the flight time is ``steps * control_dt``.
        n_control: control steps of the whole flight, ``ceil(duration / control_dt)``.
        crashed: the runner's crash rule fired (the flight stopped there).
        reach_index: plant-grid index of the first state within ``tolerance`` of the target on all
            three axes (``None`` until then).
    """

    def __init__(self, scenario: Scenario | dict | None, controller: Controller, config: SimConfig | None = None,
                 params: QuadrotorParams | None = None):
        self.scenario = as_scenario(scenario)
        self.controller = controller
        self.config = config or SimConfig()
        params = params or controller.params
        self.control_dt = float(controller.control_dt)
        substeps = round(self.control_dt / self.config.plant_dt)
        if substeps < 1 or not math.isclose(substeps * self.config.plant_dt, self.control_dt, rel_tol=1e-9):
            raise ValueError(f"controller.control_dt ({controller.control_dt} s) must be a multiple of "
                             f"SimConfig.plant_dt ({self.config.plant_dt} s)")
        self.substeps = substeps
        self.plant = _plant(params, self.config.plant_dt, substeps, self.scenario)
        self.n_control = int(math.ceil(self.scenario.duration / self.control_dt - 1e-9))
        controller.reset(known_target(self.scenario, tuple(i * self.control_dt for i in range(self.n_control))))

        # The target on the whole plant grid, computed once (the loop reads rows).
        self.all_times = self.config.plant_dt * np.arange(self.n_control * substeps + 1)
        self.all_targets, self.all_target_velocities, _ = self.scenario.target.kinematics(self.all_times)
        check_start(self.scenario, self.config)
        x = self.scenario.initial_state()
        self._states = [x]
        self._inputs: list[np.ndarray] = []
        self.steps = 0
        self.crashed = False
        self._stopped_at_reach = False
        tol = self.scenario.tolerance
        self.reach_index: int | None = 0 if np.all(np.abs(x[:3] - self.all_targets[0]) < tol) else None

    # ------------------------------------------------------------------ state of the flight
    @property
    def t(self) -> float:
        """Flight time reached so far, s (the time of the next control step)."""
        return self.steps * self.control_dt

    @property
    def state(self) -> np.ndarray:
        """The quadrotor's current state (12,), a copy."""
        return np.array(self._states[-1], float)

    @property
    def states(self) -> np.ndarray:
        """States on the plant grid so far, ``(plant_index + 1, 12)``, a copy."""
        return np.asarray(self._states, float)

    @property
    def plant_index(self) -> int:
        """Index of the current state on the plant grid (``all_times``)."""
        return len(self._states) - 1

    def target_now(self) -> tuple[np.ndarray, np.ndarray]:
        """The target's position and velocity at the current state's time, each (3,)."""
        i = self.plant_index
        return self.all_targets[i].copy(), self.all_target_velocities[i].copy()

    @property
    def reached(self) -> bool:
        return self.reach_index is not None

    @property
    def reach_time(self) -> float | None:
        """The paper's flight time so far: the first plant step within tolerance (``None`` if none)."""
        return None if self.reach_index is None else float(self.all_times[self.reach_index])

    @property
    def done(self) -> bool:
        """No more control steps: crashed, stopped at the reach, or the whole duration flown."""
        return self.crashed or self._stopped_at_reach or self.steps >= self.n_control

    @property
    def distance(self) -> float:
        """Current distance to the target, m (``inf`` when the state is not finite)."""
        d = float(np.linalg.norm(self._states[-1][:3] - self.all_targets[self.plant_index]))
        return d if math.isfinite(d) else math.inf

    # ------------------------------------------------------------------ flying
    def step(self) -> None:
        """One control step: ``u = controller.compute(t, x)`` held over ``substeps`` plant steps."""
        if self.done:
            raise RuntimeError("the flight is over (crashed, stopped at the reach, or the duration is flown)")
        i, sub = self.steps, self.substeps
        x = self._states[-1]
        u = self.controller.compute(i * self.control_dt, x)
        self._inputs.append(u)
        block = self.plant.advance(x, u)
        self._states.extend(block)
        self.steps += 1
        block_targets = self.all_targets[i * sub + 1:(i + 1) * sub + 1]
        # Plain floats: NumPy's reductions cost microseconds each on arrays this small. Non-finite
        # rows compare False, as in compute_metrics (which also counts a reach in the block that
        # crashed; the crash rule is checked first for stopping).
        tol = self.scenario.tolerance
        rows, targets = block.tolist(), block_targets.tolist()
        hit = None
        for j, (row, target) in enumerate(zip(rows, targets)):
            if abs(row[0] - target[0]) < tol and abs(row[1] - target[1]) < tol and abs(row[2] - target[2]) < tol:
                hit = j
                break
        if hit is not None and self.reach_index is None:
            self.reach_index = i * sub + 1 + hit
        if _crashed_rows(rows, targets[-1], self.config.crash_distance):
            self.crashed = True
        elif hit is not None and self.config.stop_at_reach:
            self._stopped_at_reach = True

    def advance_until(self, t_end: float) -> bool:
        """Fly control steps while their start time is before ``t_end`` (s) and the flight is not
        over; returns :attr:`reached`."""
        last = min(self.n_control, int(math.ceil(t_end / self.control_dt - 1e-9)))
        while self.steps < last and not self.done:
            self.step()
        return self.reached

    def advance_steps(self, count: int) -> bool:
        """Fly at most ``count`` more control steps (fewer when the flight ends); returns :attr:`reached`."""
        last = min(self.n_control, self.steps + int(count))
        while self.steps < last and not self.done:
            self.step()
        return self.reached

    # ------------------------------------------------------------------ results
    def log(self) -> FlightLog:
        """The flight so far as :func:`~impc_gym.simulation.flight.run_flight` would log it."""
        controller, sub = self.controller, self.substeps
        states = np.asarray(self._states)
        times = self.all_times[:len(states)]
        targets = self.all_targets[:len(states)]
        inputs = np.asarray(self._inputs) if self._inputs else np.zeros((0, 4))
        control_times = self.control_dt * np.arange(len(self._inputs))
        references = self.all_targets[np.arange(len(self._inputs)) * sub]
        finite = np.all(np.isfinite(states), axis=1)
        last = int(np.flatnonzero(finite)[-1]) + 1 if finite.any() else 1
        control_index = np.arange(len(control_times)) * sub
        control_index = control_index[control_index < last]
        if control_index.size == 0:  # nothing flown yet: the metrics of the initial state
            control_index = np.array([0])
        metrics = compute_metrics(times[:last], states[:last, :3], targets[:last], control_index,
                                  self.scenario.tolerance, self.scenario.duration if not self.crashed else math.inf)
        return FlightLog(self.scenario, controller.name, controller.t_o, times, states, targets, control_times,
                         inputs, references, self.crashed, controller.stats.steps, controller.stats.failures, metrics)


def crashed(block: np.ndarray, target: np.ndarray, crash_distance: float) -> bool:
    """The crash rule: a non-finite state, roll or pitch at 90 degrees, or farther than
    ``crash_distance`` from ``target`` at the end of ``block`` (plant states, one per row)."""
    return _crashed_rows(block.tolist(), list(target), crash_distance)


def _crashed_rows(rows: list, target: list, crash_distance: float) -> bool:
    # Plain floats: NumPy's reductions cost microseconds each on a few rows.
    for row in rows:
        if not all(map(math.isfinite, row)) or abs(row[3]) >= math.pi / 2 or abs(row[4]) >= math.pi / 2:
            return True
    return math.dist(rows[-1][:3], target) > crash_distance

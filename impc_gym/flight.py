"""A closed-loop flight that can be advanced piece by piece: the loop of
:func:`impc_gym.simulation.run_flight`, made steppable so that an agent can act during the flight.

``Flight(scenario, controller, config)`` resets the controller and starts at the scenario's initial
state; :meth:`Flight.advance_until` runs control steps (``controller.compute`` every
``controller.control_dt``, the input held over ``Plant.advance``) up to a flight time, and stops
early on a crash (:func:`impc_gym.simulation._crashed`, the runner's rule) or, with
``config.stop_at_reach``, at the first reach. :meth:`Flight.log` builds the same
:class:`~impc_gym.simulation.FlightLog` (and metrics, via
:func:`~impc_gym.simulation.compute_metrics`) that ``run_flight`` returns for the flight flown so
far: ``Flight(s, c, cfg).advance_until(s.duration)`` then ``.log()`` equals ``run_flight(s, c, cfg)``.

Between two calls the controller's parameters (``controller.t_o``) may change; the next control
step uses them.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from impc_gym.controllers.base import Controller
from impc_gym.plant import Plant, QuadrotorParams
from impc_gym.scenarios import Scenario, as_scenario
from impc_gym.simulation import FlightLog, SimConfig, _crashed, compute_metrics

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


class Flight:
    """One flight of ``controller`` through ``scenario``, advanced on demand.

    Args:
        scenario: a :class:`~impc_gym.scenarios.Scenario`, a scenario dict, or ``None`` (the paper's).
        controller: any :class:`~impc_gym.controllers.base.Controller`; :meth:`Controller.reset` is
            called here.
        config: :class:`~impc_gym.simulation.SimConfig` (plant step, crash distance, stop at reach).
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
        controller.reset(self.scenario.target)

        # The target on the whole plant grid, computed once (the loop reads rows).
        self.all_times = self.config.plant_dt * np.arange(self.n_control * substeps + 1)
        self.all_targets, self.all_target_velocities, _ = self.scenario.target.kinematics(self.all_times)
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
        # Non-finite rows compare False, as in compute_metrics (which also counts a reach in the block
        # that crashed; the crash rule is checked first for stopping, as in run_flight).
        inside = np.all(np.abs(block[:, :3] - block_targets) < self.scenario.tolerance, axis=1)
        if inside.any() and self.reach_index is None:
            self.reach_index = i * sub + 1 + int(np.argmax(inside))
        if _crashed(block, block_targets[-1], self.config.crash_distance):
            self.crashed = True
        elif inside.any() and self.config.stop_at_reach:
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
        """The flight so far as :func:`~impc_gym.simulation.run_flight` would log it."""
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

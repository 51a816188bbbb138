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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from impc_gym.controllers.base import Controller
from impc_gym.plant import Plant, QuadrotorParams
from impc_gym.scenarios import Scenario, as_scenario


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
    flight_time = float(times[hits[0]]) if hits.size else None
    settling_time = None
    if hits.size and inside[-1] and times[-1] >= duration - 1e-9:
        outside = np.flatnonzero(~inside)
        settling_time = float(times[outside[-1] + 1]) if outside.size else float(times[0])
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
    scenario = as_scenario(scenario)
    config = config or SimConfig()
    params = params or controller.params
    substeps = round(controller.control_dt / config.plant_dt)
    if substeps < 1 or not math.isclose(substeps * config.plant_dt, controller.control_dt, rel_tol=1e-9):
        raise ValueError(f"controller.control_dt ({controller.control_dt} s) must be a multiple of "
                         f"SimConfig.plant_dt ({config.plant_dt} s)")
    plant = _plant(params, config.plant_dt, substeps, scenario)
    n_control = int(math.ceil(scenario.duration / controller.control_dt - 1e-9))
    controller.reset(scenario.target)

    # The target on the whole plant grid, computed once (the loop reads rows).
    all_times = config.plant_dt * np.arange(n_control * substeps + 1)
    all_targets = scenario.target.kinematics(all_times)[0]
    x = scenario.initial_state()
    states = [x]
    inputs = []
    crashed = False
    tol = scenario.tolerance
    for i in range(n_control):
        t = i * controller.control_dt
        u = controller.compute(t, x)
        inputs.append(u)
        block = plant.advance(x, u)
        states.extend(block)
        x = block[-1]
        block_targets = all_targets[i * substeps + 1:(i + 1) * substeps + 1]
        if _crashed(block, block_targets[-1], config.crash_distance):
            crashed = True
            break
        if config.stop_at_reach and np.any(np.all(np.abs(block[:, :3] - block_targets) < tol, axis=1)):
            break
    states = np.asarray(states)
    times = all_times[:len(states)]
    targets = all_targets[:len(states)]
    control_times = controller.control_dt * np.arange(len(inputs))
    references = all_targets[np.arange(len(inputs)) * substeps]
    finite = np.all(np.isfinite(states), axis=1)
    last = int(np.flatnonzero(finite)[-1]) + 1 if finite.any() else 1
    control_index = np.arange(len(control_times)) * substeps
    control_index = control_index[control_index < last]
    metrics = compute_metrics(times[:last], states[:last, :3], targets[:last], control_index, tol,
                              scenario.duration if not crashed else math.inf)
    return FlightLog(scenario, controller.name, controller.t_o, times, states, targets, control_times,
                     np.asarray(inputs), references, crashed, controller.stats.steps, controller.stats.failures,
                     metrics)


_PLANTS: dict = {}


def _plant(params, dt, substeps, scenario) -> Plant:
    key = (params, dt, substeps)
    if key not in _PLANTS:
        _PLANTS[key] = Plant(params, dt, substeps)
    plant = _PLANTS[key]
    plant.mass_scale = scenario.mass_scale
    plant.wind = np.asarray(scenario.wind, float)
    return plant


def _crashed(block: np.ndarray, target: np.ndarray, crash_distance: float) -> bool:
    """Non-finite state, roll or pitch at 90 degrees, or too far from the target at the block's end."""
    if not np.isfinite(block).all():
        return True
    if np.abs(block[:, 3:5]).max() >= math.pi / 2:
        return True
    return math.dist(block[-1, :3], target) > crash_distance

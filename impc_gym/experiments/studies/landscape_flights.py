"""What one scenario of the landscape flies: the grid of arms and the task that flies the MPC and every
arm for the whole duration (no stop at the first crossing), recording per flight the measures of
:func:`impc_gym.core.rewards.flight_measures`.

Arms (:func:`arm_grid`): ``action="t_o"``, ``t_o`` over :data:`~impc_gym.core.schedule.T_O_RANGE` in
steps of ``t_o_step``, ``alpha`` and ``q_i`` the settings' (``q_i`` 1 when 0, as
``make_controller("impc")``); ``action="schedule"``, the full factorial grid :data:`SCHEDULE_T_OS` x
:data:`SCHEDULE_ALPHAS` x :data:`SCHEDULE_Q_IS`.

Re-choosing once (``switch_at=T``, action ``t_o`` only): every arm flies one base ``t_o`` (the
controller settings') until ``T``, then its own, set on the running controller as
``FlightTimeAdaptive-v0`` sets it; the features at ``T`` are what that env's agent sees of the base
flight (:func:`in_flight_features`), so a ceiling fitted on them bounds a policy that re-chooses
``t_o`` once, there.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from impc_gym.controllers import MPCSettings, NMPCSettings, make_controller
from impc_gym.core.prediction import target_tracker
from impc_gym.core.schedule import T_O_RANGE
from impc_gym.envs.adaptive import flight_observation
from impc_gym.envs.config import check_target_estimate, resolve_settings
from impc_gym.experiments.common.grids import grid_intervals
from impc_gym.simulation.flight import Flight, FlightLog, SimConfig, run_flight
from impc_gym.simulation.store import controller_flight, flight_record, recall, source_digest

ACTIONS = ("t_o", "schedule")
DEFAULT_T_O_STEP = 0.25
SCHEDULE_T_OS = (0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0)
SCHEDULE_ALPHAS = (0.25, 0.5, 1.0)
"""IMPC exponent rates of the schedule grid, 1/s (the paper's 0.5 in the middle)."""

SCHEDULE_Q_IS = (0.3, 1.0, 3.0)
"""IMPC weights ``Q_i`` of the schedule grid (the default 1 in the middle, a factor ~3 either way)."""

OBSERVATION_SOURCES = ("envs/adaptive.py", "envs/flight_time.py", "envs/base.py", "envs/config.py",
                       "experiments/studies/landscape_flights.py")
"""The files (relative to the package) whose code makes a switching flight's features: part of its
key in the flight store, beside the flight engine."""


def arm_grid(action: str, settings, t_o_step: float = DEFAULT_T_O_STEP) -> list[dict]:
    """The arms of ``action`` (module docstring) as ``{"t_o", "alpha", "q_i"}`` dicts, at most
    :data:`impc_gym.experiments.common.grids.MAX_GRID_POINTS` of them.

    Args:
        action: ``"t_o"`` or ``"schedule"``.
        settings: the :class:`~impc_gym.controllers.MPCSettings` whose ``alpha`` and ``q_i`` the
            ``t_o`` arms keep.
        t_o_step: step of the ``t_o`` grid over :data:`T_O_RANGE`, s.
    """
    if action not in ACTIONS:
        raise ValueError(f"landscape action must be one of {list(ACTIONS)}, got {action!r}")
    if action == "schedule":
        return [{"t_o": t, "alpha": a, "q_i": q} for t in SCHEDULE_T_OS for a in SCHEDULE_ALPHAS for q in SCHEDULE_Q_IS]
    lo, hi = T_O_RANGE
    n = grid_intervals(t_o_step, "--t-o-step", T_O_RANGE)
    return [{"t_o": round(lo + i * t_o_step, 10), "alpha": float(settings.alpha), "q_i": float(settings.q_i or 1.0)}
            for i in range(n + 1)]


def fly_landscape_task(task: dict) -> dict:
    """One scenario of the landscape (a task of :func:`impc_gym.experiments.common.tasks.run_tasks`): the MPC and
    every arm, full flights -> ``{"kind", "index", "mpc": measures, "arms": [measures per arm]}``;
    a failed flight is ``{"error": ...}`` in place of its measures."""
    family = task.get("controller", "cascade")
    settings = family_settings(task["controller_settings"], family)
    standard, impc = ("mpc", "impc") if family == "cascade" else ("nmpc", "nmpc-impc")
    config = SimConfig(stop_at_reach=False)
    switch_at = task.get("switch_at")
    seen: list[list[float]] = []  # the in-flight features at the switch, one per arm flown

    def fly(name: str, arm: dict | None) -> dict:
        try:
            changed = settings if arm is None else dataclasses.replace(settings, alpha=arm["alpha"], q_i=arm["q_i"])
            if arm is None or switch_at is None:
                t_o = None if arm is None else arm["t_o"]

                def fly_it() -> dict:
                    controller = make_controller(name, t_o=t_o, settings=changed)
                    return flight_record(run_flight(task["scenario"], controller, config), controller.params.u_hover,
                                         task["coarse_radius"])

                return recall(task["scenario"], controller_flight(name, changed, t_o, config, task["coarse_radius"]),
                              fly_it)["measures"]
            switch = {"at": switch_at, "t_o": arm["t_o"], "t_o_range": list(task["t_o_range"]),
                      "target_estimate": task["target_estimate"], "observation": source_digest(OBSERVATION_SOURCES)}

            def fly_switched() -> dict:
                controller = make_controller(name, t_o=settings.t_o, settings=changed)
                log, features = fly_switching(task["scenario"], controller, config, switch_at, arm["t_o"],
                                              tuple(task["t_o_range"]), task["target_estimate"])
                return flight_record(log, controller.params.u_hover, task["coarse_radius"], features=features.tolist())

            record = recall(task["scenario"], controller_flight(name, changed, settings.t_o, config, task["coarse_radius"],
                                                                switch=switch), fly_switched)
            seen.append(record["features"])
            return record["measures"]
        except Exception as e:  # a failed flight is an entry, not an abort
            return {"error": f"{type(e).__name__}: {e}"}

    result = {"kind": "landscape", "index": task["index"], "mpc": fly(standard, None),
              "arms": [fly(impc, arm) for arm in task["arms"]]}
    if switch_at is not None:
        result["features"] = seen[0] if seen else None
    return result


def fly_switching(scenario: dict, controller, config: SimConfig, switch_at: float, t_o: float,
                  t_o_range: tuple[float, float] = T_O_RANGE, target_estimate: bool = False) -> tuple[FlightLog, np.ndarray]:
    """One flight that re-chooses ``t_o`` once: ``controller`` flies with the ``t_o`` it was built with
    (the base) until ``switch_at``, then with ``t_o`` to the end -> ``(log, features)``, the features
    being :func:`in_flight_features` at ``switch_at`` (what an agent deciding there has seen).

    Args:
        scenario: the scenario (dict or :class:`~impc_gym.core.scenarios.Scenario`).
        controller: an IMPC controller, built with the base ``t_o``.
        config: the closed loop's settings.
        switch_at: flight time of the switch, s (the control steps that start before it fly the base).
        t_o: the ``t_o`` flown from ``switch_at`` on, s.
        t_o_range: the adaptive env's ``t_o_range`` (the bounds of the observation's ``t_o`` row).
        target_estimate: the env kwarg of the same name (four more feature rows).
    """
    base = controller.t_o
    flight = Flight(scenario, controller, config)
    flight.advance_until(switch_at)
    features = in_flight_features(flight, base, t_o_range, target_estimate)
    controller.t_o = t_o
    flight.advance_until(flight.scenario.duration)
    return flight.log(), features


def in_flight_features(flight: Flight, t_o: float, t_o_range: tuple[float, float] = T_O_RANGE,
                       target_estimate: bool = False) -> np.ndarray:
    """What ``FlightTimeAdaptive-v0``'s agent sees of ``flight`` now: the env's observation
    (:func:`~impc_gym.envs.adaptive.flight_observation`), its target rows from a
    :func:`~impc_gym.core.prediction.target_tracker` fed every control step's measurement so far (the
    env's, and so the controller's, estimate of a measured target).

    Args:
        flight: the flight at the time of the decision.
        t_o: the ``t_o`` flown so far.
        t_o_range: the env's ``t_o_range``.
        target_estimate: the env kwarg of the same name (four more rows).
    """
    tracker = target_tracker(flight.scenario, flight.control_dt)
    return flight_observation(flight, tracker, t_o, target_estimate, t_o_range)


def check_switch(switch_at: float | None, action: str, control_dt: float) -> float | None:
    """``switch_at`` as a float (``None`` stays ``None``) when valid for the landscape: the ``t_o``
    action, a positive, finite multiple of the controller's ``control_dt`` (so the switch falls on a
    control step, where the adaptive env decides); ``ValueError`` naming ``switch_at`` otherwise."""
    if switch_at is None:
        return None
    if action != "t_o":
        raise ValueError(f"switch_at needs the t_o action (alpha and q_i are built into the controller), got {action!r}")
    value = float(switch_at)
    steps = round(value / control_dt) if math.isfinite(value) else 0
    if steps < 1 or not math.isclose(steps * control_dt, value, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"switch_at must be a positive multiple of the control step {control_dt:g} s, got {switch_at!r}")
    return value


def family_settings(value, family: str):
    """The settings of the env's controller ``family`` (``"cascade"`` or ``"nmpc"``) from an env
    config's ``controller_settings`` (their defaults when ``None``)."""
    return resolve_settings(value, family) or (NMPCSettings() if family == "nmpc" else MPCSettings())


def switch_options(switch_at: float | None, env_kwargs: dict) -> dict:
    """The task fields of a switching landscape (none without ``switch_at``, so that the tasks, and the
    journal's keys, of a landscape flown from t = 0 stay as they were): the switch time, the env's
    ``t_o_range`` and its ``target_estimate`` (``ValueError`` unless a bool)."""
    if switch_at is None:
        return {}
    try:
        estimate = check_target_estimate(env_kwargs.get("target_estimate", False))
    except ValueError as error:
        raise ValueError(f"env kwargs: {error}") from None
    t_o_range = [float(v) for v in env_kwargs.get("t_o_range") or T_O_RANGE]
    return {"switch_at": switch_at, "t_o_range": t_o_range, "target_estimate": estimate}

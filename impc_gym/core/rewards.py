"""What a flight scores: its measures (times and error integrals) and the rewards built from them.

Measures of one flight (:func:`flight_measures`), all on the position error ``e(t) = p(t) - p_target(t)``
on the plant grid (0.01 s):

=================  =====================================================================================
``first_crossing``  the paper's flight time: the first time ``|e| < tolerance`` on x, y and z at once
                    (``None`` if never)
``settling_time``   the first time after which ``|e| < tolerance`` on every axis until the end of the
                    full ``duration`` (``None`` if the flight ends outside, crashed, or was not flown to
                    the end)
``coarse_time``     the first time ``||e|| < coarse_radius`` (default 0.1 m, a Euclidean ball)
``iae``             ``integral ||e|| dt`` over the flight flown (trapezoid on the plant grid), m s: the
                    paper's Table I "total error" in continuous form (Euclidean instead of per axis)
``itae``            ``integral t ||e|| dt``, m s^2: late errors weigh more
``effort``          ``sum_k mean_j ((u_kj - u_hover) / u_hover)^2 * control_dt`` over the control steps,
                    s: how hard the rotors were driven away from hover
``end_time``        the last finite state's time (``duration`` unless crashed)
=================  =====================================================================================

Rewards (higher is better; :data:`REWARDS`), each with a penalty for a flight that does not
deliver: :func:`reward_value`.
"""

from __future__ import annotations

import math

import numpy as np

REWARDS = ("flight_time", "settling_time", "iae", "itae")
"""The reward names the environments take (``reward=``) and the landscape study scores."""

DEFAULT_REWARD = "flight_time"
"""The environments' default (the paper's metric; the landscape study's reason is in
``docs/landscape.md``)."""

COARSE_RADIUS = 0.1
"""Radius of the coarse ball of ``coarse_time``, m."""

MEASURES = ("first_crossing", "settling_time", "coarse_time", "iae", "itae", "effort")


def check_reward(name: object, where: str = "reward") -> str:
    """``name`` when it is one of :data:`REWARDS`; ``ValueError`` naming ``where`` otherwise."""
    if not isinstance(name, str) or name not in REWARDS:
        raise ValueError(f"{where} must be one of {list(REWARDS)}, got {name!r}")
    return name


def needs_full_flight(reward: str) -> bool:
    """Whether the reward needs the flight beyond its first crossing (every reward but ``flight_time``)."""
    return check_reward(reward) != "flight_time"


def error_integrals(times: np.ndarray, positions: np.ndarray, targets: np.ndarray) -> tuple[float, float]:
    """``(iae, itae)``: trapezoid integrals of ``||e||`` and ``t ||e||`` over ``times`` (rows of the
    ``(n, 3)`` ``positions`` and ``targets``); ``(0, 0)`` for fewer than two rows."""
    times = np.asarray(times, float)
    if times.size < 2:
        return 0.0, 0.0
    error = np.linalg.norm(np.asarray(positions, float) - np.asarray(targets, float), axis=1)
    return float(np.trapezoid(error, times)), float(np.trapezoid(times * error, times))


def first_time_within(times: np.ndarray, positions: np.ndarray, targets: np.ndarray, radius: float) -> float | None:
    """The first time ``||p - p_target|| < radius`` (``None`` if never)."""
    error = np.linalg.norm(np.asarray(positions, float) - np.asarray(targets, float), axis=1)
    hits = np.flatnonzero(error < radius)
    return round(float(np.asarray(times)[hits[0]]), 9) if hits.size else None


def flight_measures(log, u_hover: float | None = None, coarse_radius: float = COARSE_RADIUS) -> dict:
    """The measures of the module docstring for a :class:`~impc_gym.simulation.flight.FlightLog`, with
    ``crashed``, ``duration``, ``final_distance`` and ``solver_failures`` (JSON-ready).

    Args:
        log: the flight (a full one for ``settling_time``; the error integrals cover what was flown).
        u_hover: the hover input of the controller's model (:attr:`QuadrotorParams.u_hover`);
            ``effort`` is ``None`` without it.
        coarse_radius: radius of the coarse ball, m.
    """
    finite = np.all(np.isfinite(log.states), axis=1)
    last = int(np.flatnonzero(finite)[-1]) + 1 if finite.any() else 1
    times, positions, targets = log.times[:last], log.states[:last, :3], log.targets[:last]
    iae, itae = error_integrals(times, positions, targets)
    inputs = np.asarray(log.inputs, float)
    control_dt = float(log.control_times[1] - log.control_times[0]) if len(log.control_times) > 1 else 0.0
    usable = inputs[np.all(np.isfinite(inputs), axis=1)] if inputs.size else inputs
    effort = None
    if u_hover is not None:
        effort = float(np.sum(np.mean(((usable - u_hover) / u_hover) ** 2, axis=1)) * control_dt) if usable.size else 0.0
    m = log.metrics
    return {"first_crossing": m["flight_time"], "settling_time": m["settling_time"],
            "coarse_time": first_time_within(times, positions, targets, coarse_radius), "iae": iae, "itae": itae,
            "effort": effort, "end_time": float(times[-1]), "crashed": bool(log.crashed),
            "duration": float(log.scenario.duration), "final_distance": float(m["final_distance"]),
            "solver_failures": int(log.solver_failures)}


def unreached_reward(duration: float, final_distance: float, crashed: bool, crash_distance: float) -> float:
    """The reward of a flight that did not reach (or settle): ``-(duration + 1 + d)`` with ``d`` the
    final distance clipped to ``crash_distance``, or ``crash_distance`` itself after a crash."""
    d = crash_distance if crashed or not math.isfinite(final_distance) else min(final_distance, crash_distance)
    return -(duration + 1.0 + d)


def reward_value(reward: str, measures: dict, crash_distance: float) -> float:
    """The reward ``reward`` (:data:`REWARDS`) of a finished flight from its :func:`flight_measures`,
    penalties included:

    =================  ===================  ======================================================
    reward             value                penalty
    =================  ===================  ======================================================
    ``flight_time``    ``-first_crossing``  never crossed: ``-(duration + 1 + d)``, ``d`` the final
                                            distance clipped to ``crash_distance`` (``crash_distance``
                                            after a crash, :func:`unreached_reward`)
    ``settling_time``  ``-settling_time``   never settled: the same ``-(duration + 1 + d)``
    ``iae``            ``-iae``             after a crash the error counts as ``D = crash_distance``
                                            for the rest: ``-(iae + D (duration - end_time))``
    ``itae``           ``-itae``            ``-(itae + D (duration^2 - end_time^2) / 2)``
    =================  ===================  ======================================================

    A crash after the first crossing does not change ``flight_time`` (the environments stop at the
    first crossing). ``iae`` and ``itae`` need no reach: a flight that never reaches has a large integral.

    Args:
        reward: the reward's name.
        measures: the flight's :func:`flight_measures`.
        crash_distance: as in :class:`~impc_gym.simulation.flight.SimConfig`, m.
    """
    check_reward(reward)
    m = measures
    duration, crashed = m["duration"], m["crashed"]
    if reward in ("flight_time", "settling_time"):
        value = m["first_crossing" if reward == "flight_time" else "settling_time"]
        if value is not None:
            return -float(value)
        return unreached_reward(duration, m["final_distance"], crashed, crash_distance)
    end = m["end_time"] if crashed else duration
    if reward == "iae":
        return -(m["iae"] + crash_distance * max(duration - end, 0.0))
    return -(m["itae"] + crash_distance * max(duration ** 2 - end ** 2, 0.0) / 2.0)


def running_reward(reward: str, measures: dict) -> float:
    """What ``reward`` has accrued by the middle of a flight (not ``flight_time``, whose environments
    count the time flown): ``-iae`` / ``-itae`` so far, 0 for ``settling_time`` (known at the end
    only). Per-decision rewards are differences of it, so that they sum to :func:`reward_value`."""
    if check_reward(reward) == "settling_time":
        return 0.0
    if reward == "flight_time":
        raise ValueError("running_reward: flight_time accrues the time flown; its environments count it themselves")
    return -float(measures[reward])

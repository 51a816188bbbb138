"""``impc_gym/FlightTime-v0``: choose the IMPC time parameter ``t_o`` once per flight."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from impc_gym.controllers import Controller, make_controller
from impc_gym.core.prediction import target_tracker
from impc_gym.core.rewards import flight_measures, reward_value, unreached_reward  # noqa: F401  (unreached_reward: re-exported)
from impc_gym.core.scenarios import Scenario
from impc_gym.envs.base import TimeParameterEnv, check_env_kwargs
from impc_gym.envs.config import normalized_kwargs
from impc_gym.envs.render import flight_frame
from impc_gym.simulation.flight import FlightLog, run_flight

# Observation bounds (see the class docstring); observations are clipped into them.
_SPEED_MAX, _ACCEL_MAX = 20.0 * math.sqrt(3), 50.0 * math.sqrt(3)
CONTEXT_HIGH = np.array([50.0] * 3 + [20.0] * 3 + [50.0] * 3 + [Scenario.MASS_SCALE_RANGE[1]] + [Scenario.MAX_WIND] * 3
                        + [50.0 * math.sqrt(3), _SPEED_MAX, _ACCEL_MAX, _SPEED_MAX], dtype=np.float32)
CONTEXT_LOW = np.array([-50.0] * 3 + [-20.0] * 3 + [-50.0] * 3 + [Scenario.MASS_SCALE_RANGE[0]] + [-Scenario.MAX_WIND] * 3
                       + [0.0, 0.0, 0.0, -_SPEED_MAX], dtype=np.float32)
N_CONTEXT = CONTEXT_HIGH.size


@dataclasses.dataclass(frozen=True)
class PendingFlight:
    """A flight :meth:`FlightTimeEnv.step` is about to fly: its scenario, its controller (set to the
    action) and the action's values (``t_o``, or the schedule) and whether they were clipped."""

    scenario: Scenario
    controller: Controller
    values: np.ndarray
    clipped: bool


def context_features(scenario: Scenario) -> np.ndarray:
    """The 17 features of :class:`FlightTimeEnv`'s observation, clipped into its box (float32).

    The target's features are what the controller knows of it at ``t = 0``
    (:func:`~impc_gym.core.prediction.target_tracker`): its true state with a known trajectory, the filter's
    estimate after the first measurement with a measured one (no acceleration yet; the true one, a
    circle's say, would show its future path).

    Args:
        scenario: the scenario about to be flown.
    """
    pos, vel, acc = target_tracker(scenario, 1.0).at(0)  # at t = 0 the control period does not matter
    offset = np.asarray(scenario.start) - pos
    distance = float(np.linalg.norm(offset))
    # The target's rate of approach to the (resting) start: what a linear model of the reward cannot
    # form from the offset and velocity components alone, and what sets how long the chase lasts.
    closing = float(offset @ vel) / distance if distance > 0 else 0.0
    invariant = [distance, np.linalg.norm(vel), np.linalg.norm(acc), closing]
    obs = np.concatenate([offset, vel, acc, [scenario.mass_scale], scenario.wind, invariant])
    return np.clip(obs.astype(np.float32), CONTEXT_LOW, CONTEXT_HIGH)


class FlightTimeEnv(TimeParameterEnv):
    """Choose the IMPC time parameter ``t_o`` for a whole flight (a contextual bandit).

    ## Description

    Each episode is one flight of the paper's three-MPC IMPC cascade (``make_controller("impc")``, the
    ``damped`` preset unless ``controller_settings`` says otherwise) toward a moving target. ``reset``
    draws the scenario and shows its features; the single ``step`` sets ``t_o`` and flies the whole
    flight, and the reward is minus the paper's flight time: the first time the position error is below
    the scenario's ``tolerance`` (1 cm) on x, y and z at once. The paper reports that the best ``t_o``
    lies close to the flight time itself, so it depends on the scenario: what the agent is to learn.

    ## Action Space

    ``Box(0.5, 10.0, (1,), float32)``: ``t_o`` in seconds (``t_o_range`` sets other bounds); with
    ``normalize_action=True`` ``Box(-1, 1, (1,), float32)``, mapped linearly onto the range. Out-of-range
    values are clipped (``info["t_o_clipped"]``); NaN, infinite or wrongly shaped actions raise
    ``ValueError``. A float64 action is used as is. ``action="schedule"`` (beyond the paper): ``(t_o,
    alpha, q_i)``, the whole IMPC weight schedule ``Q_i |exp(-alpha (t - t_o)) - 1|``, ``Box([0.5, 0.1,
    0.1], [10, 2, 10], (3,), float32)`` (or ``[-1, 1]^3`` normalised); ``info`` adds ``alpha`` and ``q_i``.

    ## Observation Space

    ``Box(low, high, (17,), float32)``, the scenario at ``t = 0``, clipped into the bounds:

    | Num   | Observation                                         | Unit   | Min   | Max  |
    |-------|-----------------------------------------------------|--------|-------|------|
    | 0-2   | start position minus target position (x, y, z)      | m      | -50   | 50   |
    | 3-5   | target velocity (x, y, z)                           | m/s    | -20   | 20   |
    | 6-8   | target acceleration (x, y, z)                       | m/s^2  | -50   | 50   |
    | 9     | mass scale (true mass / nominal mass)               | -      | 0.5   | 2    |
    | 10-12 | wind, a constant external force (x, y, z)           | N      | -5    | 5    |
    | 13    | distance from the start to the target, ``|0-2|``      | m      | 0     | 86.6 |
    | 14    | target speed ``|3-5|``                               | m/s    | 0     | 34.6 |
    | 15    | target acceleration magnitude ``|6-8|``              | m/s^2  | 0     | 86.6 |
    | 16    | closing speed ``(0-2) . (3-5) / |0-2|`` (> 0: toward) | m/s    | -34.6 | 34.6 |

    Features 13-16 do not change when the scene is rotated about the vertical: a linear model cannot
    form them from 0-8, and they carry what sets the length of the chase. The scenario is not otherwise
    observed; ``info["scenario"]`` has all of it. A pursuit (``target_knowledge: "measured"``) shows what
    the controller knows at ``t = 0`` (:func:`~impc_gym.core.prediction.target_tracker`): rows 0-5 from
    the first measurement (noise included), rows 6-8 the filter's acceleration, zero; nothing of the
    target's future (a ``manoeuvre``'s jumps, drawn from its ``seed``, are not observed).

    ## Rewards

    ``reward=`` one of :data:`impc_gym.core.rewards.REWARDS`, values and penalties as in
    :func:`~impc_gym.core.rewards.reward_value`: ``flight_time`` (default, ``-first crossing`` in s),
    ``settling_time``, ``iae`` (m s) and ``itae`` (m s^2). An unreached flight pays ``-(duration + 1 + d)``
    (``d`` the final distance clipped to ``crash_distance`` ``D``), a crash ``-(duration + 1 + D)`` (-59 on
    the paper's 8 s): every unreached flight is worse than every reached one, and a near miss beats a far
    one. ``flight_time`` stops the flight at the first crossing; the others fly the whole ``duration``.

    ## Starting State

    The quadrotor starts at the scenario's ``start``, at rest and level.

    ## Episode End

    Every episode is one step: ``terminated=True``, ``truncated=False``; call ``reset`` before the next
    ``step``. ``info`` at ``reset``: ``scenario`` (the dict flown, :meth:`Scenario.to_dict`); at ``step``:
    ``reward_name``, ``flight_time`` (s, ``None`` when not reached), ``settling_time``, ``iae``, ``itae``
    (over the flight flown), ``reached``, ``crashed``, ``final_distance`` (m), ``total_error`` and
    ``min_error`` (per axis, :func:`impc_gym.simulation.flight.compute_metrics`), ``solver_failures``,
    ``t_o`` (s, as flown), ``t_o_clipped``, ``scenario``. No wall-clock figures: equal seeds and actions
    give equal infos.

    ## Arguments

    ``gymnasium.make("impc_gym/FlightTime-v0", scenario_sampler=None, normalize_action=False,
    t_o_range=(0.5, 10.0), render_mode=None, sim_config=None, controller_settings=None, params=None,
    reward="flight_time", action="t_o", controller="cascade")``; see
    :class:`~impc_gym.envs.base.TimeParameterEnv` for each. ``reset(options={"scenario": {...}})`` flies
    that scenario dict (validated by :meth:`Scenario.from_dict`) instead of drawing one. ``render()``
    with ``render_mode="rgb_array"`` returns a ``uint8`` image (320 x 720 x 3) of the x-y path and the
    per-axis error of the last flight; ``"human"`` shows it in a matplotlib window.

    ## Version History

    * v0: the current version; a change of the default observation, action or reward bumps the id.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 1}
    env_id = "impc_gym/FlightTime-v0"
    """The registered id of the class (what its errors name)."""

    def __init__(self, **kwargs: Any):
        check_env_kwargs(self.env_id, kwargs)
        super().__init__(**kwargs)
        self.observation_space = spaces.Box(CONTEXT_LOW, CONTEXT_HIGH, dtype=np.float32)
        self._obs: np.ndarray | None = None
        self._log = None
        self._flown = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.scenario = self._next_scenario(options)
        self._obs = context_features(self.scenario)
        self._log = None
        self._flown = False
        self.render_human()
        return self._obs.copy(), {"scenario": self.scenario.to_dict()}

    def step(self, action):
        flight = self.flight_for(action)
        return self.outcome(run_flight(flight.scenario, flight.controller, self.sim_config), flight)

    def flight_for(self, action) -> PendingFlight:
        """What :meth:`step` flies for ``action``: the scenario, the controller set to the action's
        ``t_o`` (and schedule), and the action's values. :meth:`step` is ``outcome(run_flight(...))``
        of it; a vector env flies many of them at once (:mod:`impc_gym.simulation.batch`).

        Args:
            action: the step's action (see the class docstring).
        """
        if self.scenario is None or self._flown:
            raise RuntimeError("FlightTime-v0: call reset() before step() (every episode is one step)")
        values, clipped = self.values_from_action(action)
        t_o = float(values[0])
        if self.action_kind == "schedule":
            # alpha and q_i are settings of the controller, not attributes: a new one per flight (the
            # compiled problems are shared, so this costs well under a millisecond)
            alpha, q_i = float(values[1]), float(values[2])
            controller = make_controller(self.impc_name, t_o, self.params,
                                         dataclasses.replace(self.settings, alpha=alpha, q_i=q_i))
        else:
            controller = self.controller
            controller.t_o = t_o
        return PendingFlight(self.scenario, controller, values, clipped)

    def outcome(self, log: FlightLog, flight: PendingFlight):
        """:meth:`step`'s return for ``flight`` (from :meth:`flight_for`) flown into ``log``.

        Args:
            log: the flight's log.
            flight: what was flown.
        """
        controller, values, clipped, t_o = flight.controller, flight.values, flight.clipped, float(flight.values[0])
        self._log, self._flown = log, True
        m = log.metrics
        measures = flight_measures(log, controller.params.u_hover)
        reward = reward_value(self.reward_name, measures, self.sim_config.crash_distance)
        info = {
            "reward_name": self.reward_name,
            "flight_time": m["flight_time"],
            "settling_time": m["settling_time"],
            "iae": measures["iae"],
            "itae": measures["itae"],
            "reached": bool(m["reached"]),
            "crashed": bool(log.crashed),
            "final_distance": float(m["final_distance"]),
            "total_error": list(m["total_error"]),
            "min_error": list(m["min_error"]),
            "solver_failures": int(log.solver_failures),
            "t_o": t_o,
            "t_o_clipped": clipped,
            "scenario": self.scenario.to_dict(),
        }
        if self.action_kind == "schedule":
            info.update(alpha=float(values[1]), q_i=float(values[2]))
        self.render_human()
        return self._obs.copy(), float(reward), True, False, info

    def frame(self) -> np.ndarray | None:
        if self.scenario is None:
            return None
        s = self.scenario
        path = s.target.kinematics(np.linspace(0.0, s.duration, 400))[0]
        if self._log is None:
            start = np.asarray([s.start], float)
            return flight_frame(np.zeros(1), start, path[:1], path, s.tolerance, "FlightTime-v0: before the flight")
        log = self._log
        ft = log.metrics["flight_time"]
        title = (f"t_o = {log.t_o:.2f} s, " + (f"flight time {ft:.2f} s" if ft is not None else "not reached")
                 + (" (crashed)" if log.crashed else ""))
        return flight_frame(log.times, log.states[:, :3], log.targets, path, s.tolerance, title)


class FlightTimeNormalizedEnv(FlightTimeEnv):
    """``impc_gym/FlightTimeNormalized-v0``: :class:`FlightTimeEnv` with ``normalize_action=True`` fixed,
    for clients that pass no env kwargs: the action ``Box(-1, 1, (1,), float32)`` maps linearly onto
    ``t_o_range`` (``-1 -> 0.5 s``, ``1 -> 10 s``); ``normalize_action=False`` is refused in one line
    naming ``impc_gym/FlightTime-v0``. Every other argument as :class:`FlightTimeEnv`'s."""

    env_id = "impc_gym/FlightTimeNormalized-v0"

    def __init__(self, **kwargs: Any):
        super().__init__(**normalized_kwargs(self.env_id, kwargs))

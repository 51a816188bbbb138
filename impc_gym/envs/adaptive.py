"""``impc_gym/FlightTimeAdaptive-v0``: choose the IMPC time parameter ``t_o`` again every
``decision_period`` seconds of the flight."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
from gymnasium import spaces

from impc_gym.core.prediction import TargetTracker, target_tracker
from impc_gym.core.rewards import flight_measures, reward_value, running_reward, unreached_reward
from impc_gym.core.scenarios import Scenario
from impc_gym.core.schedule import T_O_RANGE
from impc_gym.envs.base import TimeParameterEnv, check_env_kwargs
from impc_gym.envs.config import check_target_estimate, normalized_kwargs
from impc_gym.envs.render import flight_frame
from impc_gym.simulation.flight import Flight
from impc_gym.utils.files import quoted

# Observation bounds (see the class docstring); observations are clipped into them.
_POS, _VEL, _ANGLE_RP, _ANGLE_Y, _RATE, _TARGET_VEL = 50.0, 30.0, math.pi / 2, math.pi, 20.0, 20.0
_TARGET_ACCEL = 50.0
N_OBSERVATION, N_TARGET_ESTIMATE = 17, 4
"""Rows of the observation, and the rows ``target_estimate=True`` adds (acceleration, knowledge flag)."""


def _bounds(t_o_low: float, t_o_high: float, target_estimate: bool = False) -> tuple[np.ndarray, np.ndarray]:
    high = np.array([_POS] * 3 + [_VEL] * 3 + [_ANGLE_RP, _ANGLE_RP, _ANGLE_Y] + [_RATE] * 3
                    + [Scenario.MAX_DURATION, t_o_high] + [_TARGET_VEL] * 3
                    + ([_TARGET_ACCEL] * 3 + [1.0] if target_estimate else []), dtype=np.float32)
    low = -high
    low[12], low[13] = 0.0, t_o_low
    if target_estimate:
        low[-1] = 0.0
    return low, high


ADAPTIVE_KWARGS = ("decision_period", "initial_t_o", "target_estimate")
"""The keyword arguments of this env beyond :class:`~impc_gym.envs.base.TimeParameterEnv`'s."""


def flight_observation(flight: Flight, tracker: TargetTracker, t_o: float, target_estimate: bool = False,
                       t_o_range: tuple[float, float] = T_O_RANGE) -> np.ndarray:
    """The env's observation (the class docstring's table) of ``flight`` at its current time: one
    function for the env and for whoever must see a flight as the env's agent does at that moment
    (the landscape's in-flight features, :mod:`impc_gym.experiments.studies.landscape`).

    Args:
        flight: the flight, at the time to observe (:attr:`~impc_gym.simulation.flight.Flight.t`).
        tracker: what the controller knows of the target (a :class:`~impc_gym.core.prediction.TargetTracker`
            of the flight's scenario; a measured target's rows show its estimate, never the truth).
        t_o: the ``t_o`` flown up to now (row 13).
        target_estimate: add rows 17-20 (the target's acceleration as known, and the knowledge flag).
        t_o_range: the env's ``t_o_range``, the bounds of row 13.
    """
    x = flight.state
    if tracker.measured:
        target_pos, target_vel, target_acc = tracker.at(flight.steps)
    else:
        target_pos, target_vel = flight.target_now()
        target_acc = tracker.at(flight.steps)[2] if target_estimate else None
    rows = [x[0:3] - target_pos, x[6:9] - target_vel, x[3:6], x[9:12], [flight.t, t_o], target_vel]
    if target_estimate:
        rows += [target_acc, [float(tracker.measured)]]
    obs = np.nan_to_num(np.concatenate(rows), nan=0.0, posinf=np.inf, neginf=-np.inf)
    low, high = _bounds(*t_o_range, target_estimate)
    return np.clip(obs, low, high).astype(np.float32)


class FlightTimeAdaptiveEnv(TimeParameterEnv):
    """Choose the IMPC time parameter ``t_o`` during the flight, every ``decision_period`` seconds.

    ## Description

    The same flight as ``impc_gym/FlightTime-v0`` (the paper's IMPC cascade toward a moving target,
    ending at the first time the position error is below the scenario's ``tolerance`` on x, y and z),
    but the agent sets ``t_o`` at ``t = 0`` and again every ``decision_period`` (default 0.25 s = 25
    control steps of 0.01 s). The controller keeps its state across a change (no rebuild, no reset):
    only the IMPC weight ``|exp(-alpha (t - t_o)) - 1|`` of the following steps changes.

    ## Action Space

    As ``FlightTime-v0``: ``Box(0.5, 10.0, (1,), float32)``, ``t_o`` in seconds, or ``Box(-1, 1, (1,),
    float32)`` with ``normalize_action=True``; clipped into the range (``info["t_o_clipped"]``), NaN,
    infinite or wrongly shaped values raise ``ValueError``. The action holds until the next step.

    ## Observation Space

    ``Box(low, high, (17,), float32)`` (``(21,)`` with ``target_estimate=True``) at flight time ``t``
    (errors: quadrotor minus target), clipped into the bounds (non-finite entries, after a crash, read 0):

    | Num   | Observation                                    | Unit   | Min      | Max       |
    |-------|------------------------------------------------|--------|----------|-----------|
    | 0-2   | position error (x, y, z)                       | m      | -50      | 50        |
    | 3-5   | velocity error (x, y, z)                       | m/s    | -30      | 30        |
    | 6-8   | attitude: roll, pitch, yaw                     | rad    | -pi/2, -pi/2, -pi | pi/2, pi/2, pi |
    | 9-11  | Euler angle rates (roll, pitch, yaw)           | rad/s  | -20      | 20        |
    | 12    | time since the start ``t``                     | s      | 0        | 120       |
    | 13    | current ``t_o`` (the last action's; at reset ``initial_t_o``) | s | 0.5 | 10  |
    | 14-16 | target velocity (x, y, z)                      | m/s    | -20      | 20        |
    | 17-19 | target acceleration (x, y, z), ``target_estimate=True`` only | m/s^2 | -50 | 50     |
    | 20    | 1 if the target is measured, 0 if its trajectory is known (``target_estimate=True`` only) | - | 0 | 1 |

    Row 13's bounds follow ``t_o_range``; mass scale and wind are not observed (their effect is). The
    target's rows show what the controller knows of it at ``t``, never a later time
    (:func:`~impc_gym.core.prediction.target_tracker`): with ``target_knowledge: "trajectory"`` its true
    state; with ``"measured"`` the controller's filter estimate after the measurement at ``t`` (what the
    controller plans from; acceleration zero with ``constant_velocity``). ``info["distance"]`` is true.

    ## Rewards

    ``reward=`` as in ``FlightTime-v0`` (:func:`~impc_gym.core.rewards.reward_value`), paid out so that an
    episode's return is the whole flight's reward. ``flight_time`` (default): ``-decision_period`` per
    step, and on the step of the reach the exact part of it until the first plant step within
    tolerance, so the return is ``-flight_time``; without a reach ``-(time flown)``; a crash makes the
    return ``-(duration + 1 + crash_distance)`` (-59 on the paper's 8 s flight), worse than any flight
    that does not crash. ``iae`` / ``itae``: minus the step's part of the integral (on a crash the rest
    of the duration's penalty with it); ``settling_time``: 0 until the last step, which pays it.

    ## Starting State

    The quadrotor starts at the scenario's ``start``, at rest and level, ``t = 0``.

    ## Episode End

    ``terminated`` when the target is reached (``flight_time``) or on a crash; ``truncated`` when the
    scenario's ``duration`` has been flown without either. The other rewards fly the whole ``duration``
    and are ``terminated`` at its end, never ``truncated``. ``info`` at ``reset``: ``scenario``, ``t``,
    ``t_o``; every ``step``: ``t`` (s), ``t_o`` (as flown), ``t_o_clipped``, ``reached``, ``crashed``,
    ``flight_time`` (s, ``None`` until reached), ``distance`` (m), ``solver_failures``; the last step adds
    ``total_error``, ``min_error``, ``final_distance`` and ``scenario``. No wall-clock figures.

    ## Arguments

    ``gymnasium.make("impc_gym/FlightTimeAdaptive-v0", decision_period=0.25, initial_t_o=2.4,
    target_estimate=False, ...)`` and :class:`~impc_gym.envs.base.TimeParameterEnv`'s arguments but
    ``action`` (only ``"t_o"``: ``alpha`` and ``q_i`` are built into the controller):

    * ``decision_period``: seconds between decisions, a positive multiple of ``control_dt`` (0.01 s).
    * ``initial_t_o``: the ``t_o`` shown at reset, within ``t_o_range`` (the first action sets the
      first period's); 2.4 s is the paper's best value.
    * ``target_estimate``: add rows 17-20; ``False`` (default) keeps 17 rows, so trained models still fit.
    ``reset(options={"scenario": {...}})`` flies that scenario dict. ``render()`` with
    ``render_mode="rgb_array"`` returns a ``uint8`` image (320 x 720 x 3) of the path so far, the
    per-axis error and the chosen ``t_o`` over time; ``"human"`` shows it in a matplotlib window.

    ## Version History

    * v0: the current version; a change of the default observation, action or reward bumps the id.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}
    env_id = "impc_gym/FlightTimeAdaptive-v0"
    """The registered id of the class (what its errors name)."""

    def __init__(self, decision_period: float = 0.25, initial_t_o: float = 2.4, target_estimate: bool = False,
                 **kwargs: Any):
        check_env_kwargs(self.env_id, kwargs, ADAPTIVE_KWARGS)
        self.target_estimate = check_target_estimate(target_estimate)
        super().__init__(**kwargs)
        if self.action_kind != "t_o":
            raise ValueError(f"{self.env_id}: action must be 't_o', got {self.action_kind!r} "
                             "(the schedule action is FlightTime-v0's)")
        control_dt = self.controller.control_dt
        for name, value in (("decision_period", decision_period), ("initial_t_o", initial_t_o)):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise ValueError(f"{name} must be a number of seconds, got {type(value).__name__} {quoted(value)}")
        period = float(decision_period)
        steps = round(period / control_dt) if math.isfinite(period) else 0
        if steps < 1 or not math.isclose(steps * control_dt, period, rel_tol=1e-9, abs_tol=1e-12):
            raise ValueError(f"decision_period must be a positive multiple of the control step {control_dt} s, "
                             f"got {quoted(decision_period)}")
        self.decision_period = period
        self.decision_steps = steps
        initial = float(initial_t_o)
        if not (math.isfinite(initial) and self.t_o_low <= initial <= self.t_o_high):
            raise ValueError(f"initial_t_o must be in t_o_range [{self.t_o_low:g}, {self.t_o_high:g}] s, "
                             f"got {quoted(initial_t_o)}")
        self.initial_t_o = initial
        low, high = _bounds(self.t_o_low, self.t_o_high, self.target_estimate)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.flight: Flight | None = None
        self._tracker: TargetTracker | None = None
        self._over = True
        self._t_o = initial
        self._t_o_history: list[tuple[float, float]] = []
        self._accrued = 0.0  # the running reward paid out so far (rewards other than flight_time)

    def _observation(self) -> np.ndarray:
        return flight_observation(self.flight, self._tracker, self._t_o, self.target_estimate,
                                  (self.t_o_low, self.t_o_high))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.scenario = self._next_scenario(options)
        self._t_o = self.initial_t_o
        self.controller.t_o = self._t_o
        self.flight = Flight(self.scenario, self.controller, self.sim_config)
        self._tracker = target_tracker(self.scenario, self.flight.control_dt)
        self._over = False
        self._t_o_history = []
        self._accrued = 0.0
        self.render_human()
        return self._observation(), {"scenario": self.scenario.to_dict(), "t": 0.0, "t_o": self._t_o}

    def step(self, action):
        if self.flight is None or self._over:
            raise RuntimeError("FlightTimeAdaptive-v0: call reset() before step() (the episode is over)")
        t_o, clipped = self.t_o_from_action(action)
        f = self.flight
        self._t_o = t_o
        self.controller.t_o = t_o
        t_start = f.t
        self._t_o_history.append((t_start, t_o))
        if self.reward_name == "flight_time":
            reward, terminated, truncated = self._fly_to_reach(t_start)
        else:
            reward, terminated, truncated = self._fly_accruing()
        self._over = terminated or truncated
        info = {
            "t": f.t,
            "t_o": t_o,
            "t_o_clipped": clipped,
            "reached": f.reached,
            "crashed": f.crashed,
            "flight_time": f.reach_time,
            "distance": f.distance,
            "solver_failures": int(self.controller.stats.failures),
        }
        if self._over:
            m = f.log().metrics
            info.update(total_error=list(m["total_error"]), min_error=list(m["min_error"]),
                        final_distance=float(m["final_distance"]), scenario=self.scenario.to_dict())
        self.render_human()
        return self._observation(), float(reward), terminated, truncated, info

    def _fly_to_reach(self, t_start: float) -> tuple[float, bool, bool]:
        """One decision period of a ``flight_time`` episode: ``(reward, terminated, truncated)``."""
        f = self.flight
        duration, crash_distance = self.scenario.duration, self.sim_config.crash_distance
        if not f.reached:  # a start within tolerance counts as reached at t = 0 (reward 0)
            f.advance_steps(self.decision_steps)
        if f.crashed:
            return unreached_reward(duration, math.inf, True, crash_distance) + t_start, True, False
        if f.reached:
            return -(f.reach_time - t_start), True, False
        if f.done:
            return -(f.t - t_start), False, True
        return -self.decision_period, False, False

    def _fly_accruing(self) -> tuple[float, bool, bool]:
        """One decision period of a whole-duration reward: the change of the running reward (the
        final reward, penalties included, on the last step), so that the return is the flight's."""
        f = self.flight
        f.advance_steps(self.decision_steps)
        measures = flight_measures(f.log(), self.controller.params.u_hover)
        over = f.done
        value = (reward_value(self.reward_name, measures, self.sim_config.crash_distance) if over
                 else running_reward(self.reward_name, measures))
        reward, self._accrued = value - self._accrued, value
        return reward, over, False

    def frame(self) -> np.ndarray | None:
        if self.flight is None:
            return None
        f, s = self.flight, self.scenario
        path = s.target.kinematics(np.linspace(0.0, s.duration, 400))[0]
        n = f.plant_index + 1
        states = f.states
        history = self._t_o_history
        times = [t for t, _ in history] + ([f.t] if history else [])
        values = [v for _, v in history] + ([history[-1][1]] if history else [])
        ft = f.reach_time
        title = (f"t = {f.t:.2f} s, t_o = {self._t_o:.2f} s"
                 + (f", flight time {ft:.2f} s" if ft is not None else "") + (" (crashed)" if f.crashed else ""))
        return flight_frame(f.all_times[:n], states[:, :3], f.all_targets[:n], path, s.tolerance, title,
                            times, values)


class FlightTimeAdaptiveNormalizedEnv(FlightTimeAdaptiveEnv):
    """``impc_gym/FlightTimeAdaptiveNormalized-v0``: :class:`FlightTimeAdaptiveEnv` with
    ``normalize_action=True`` fixed (the action in ``[-1, 1]`` maps linearly onto ``t_o_range``);
    ``normalize_action=False`` is refused in one line naming ``impc_gym/FlightTimeAdaptive-v0``. Every
    other argument as :class:`FlightTimeAdaptiveEnv`'s."""

    env_id = "impc_gym/FlightTimeAdaptiveNormalized-v0"

    def __init__(self, **kwargs: Any):
        super().__init__(**normalized_kwargs(self.env_id, kwargs))

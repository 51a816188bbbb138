"""What both environments share: the scenario source, the ``t_o`` action, the IMPC controller."""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from impc_gym.controllers import MPCSettings, NMPCSettings, make_controller
from impc_gym.core.plant import QuadrotorParams
from impc_gym.core.rewards import DEFAULT_REWARD, check_reward, needs_full_flight
from impc_gym.core.scenarios import Scenario, ScenarioSampler, as_scenario, paper_scenario
from impc_gym.core.schedule import ALPHA_RANGE, Q_I_RANGE, T_O_RANGE
from impc_gym.envs.config import (
    CONTROLLER_FAMILIES,
    check_action,
    check_flag,
    resolve_controller,
    resolve_sampler,
    resolve_settings,
)
from impc_gym.envs.render import FrameWindow
from impc_gym.simulation.flight import SimConfig, check_start
from impc_gym.utils.files import quoted

RESET_OPTIONS = ("scenario",)


def check_env_kwargs(env_name: str, kwargs: dict, own: tuple[str, ...] = ()) -> None:
    """``ValueError`` naming the keyword arguments of ``gymnasium.make(env_name, ...)`` that the env
    does not take (Python's ``TypeError`` would not say which are allowed)."""
    allowed = [*own, *(k for k in inspect.signature(TimeParameterEnv.__init__).parameters if k != "self")]
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        close = [m for k in unknown for m in difflib.get_close_matches(k, allowed, n=1)]
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ValueError(f"{env_name}: unknown keyword argument(s) {unknown}{hint}; allowed: {allowed}")


class TimeParameterEnv(gym.Env):
    """Base of the environments whose action is the IMPC time parameter ``t_o`` (see the subclasses).

    Arguments shared by both:
        scenario_sampler: where scenarios come from when ``reset`` gets no ``options["scenario"]``:
            ``None`` / ``False`` (default) the paper's experiment every episode; ``True`` random ones from
            :class:`~impc_gym.core.scenarios.ScenarioSampler` with its default ranges; a sampler, a dict
            of its fields or a preset name for others. Draws use ``self.np_random`` (``reset(seed=...)``).
        normalize_action: ``False`` (default): the action is ``t_o`` in seconds; ``True``: in ``[-1, 1]``,
            mapped linearly onto ``t_o_range``, the space Stable-Baselines3 and gymnasium's checker recommend.
        t_o_range: ``(t_o_low, t_o_high)``, s, within ``[0, 100]``; default ``(0.5, 10.0)``.
        render_mode: ``None``, ``"rgb_array"`` (``render()`` returns the frame) or ``"human"`` (a matplotlib
            window redrawn by every ``reset`` and ``step``).
        sim_config: :class:`~impc_gym.simulation.flight.SimConfig` (plant step, crash distance); its
            ``stop_at_reach`` is set by the reward (``True`` for ``flight_time`` only).
        reward: one of :data:`impc_gym.core.rewards.REWARDS`, default ``"flight_time"``
            (:func:`~impc_gym.core.rewards.reward_value` gives each one's value and penalty).
        action: ``"t_o"`` (default) or ``"schedule"`` (``FlightTime-v0`` only): ``(t_o, alpha, q_i)``, the
            whole IMPC weight schedule, in ``[t_o_low, 0.1, 0.1]..[t_o_high, 2, 10]`` (:data:`ALPHA_RANGE`,
            :data:`Q_I_RANGE`), or ``[-1, 1]^3`` mapped onto it with ``normalize_action``.
        controller: the IMPC whose ``t_o`` the agent chooses: ``"cascade"`` (default, the paper's cascade,
            ``make_controller("impc")``) or ``"nmpc"`` (``make_controller("nmpc-impc")``).
        controller_settings: the IMPC's :class:`~impc_gym.controllers.MPCSettings` (``NMPCSettings`` with
            ``controller="nmpc"``), or a dict of its fields, optionally with a ``preset`` the fields change
            (default ``"damped"``); ``q_i`` is 1 when it is 0, as in ``make_controller("impc")``.
        params: the quadrotor's :class:`~impc_gym.core.plant.QuadrotorParams` (defaults when ``None``).

    Actions out of the range are clipped into it (``info["t_o_clipped"]``); an action that is not
    finite numbers of shape ``(1,)`` or a scalar (``(3,)`` for ``"schedule"``) raises ``ValueError``.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(self, scenario_sampler: bool | ScenarioSampler | dict | None = None, normalize_action: bool = False,
                 t_o_range: tuple[float, float] = T_O_RANGE, render_mode: str | None = None,
                 sim_config: SimConfig | None = None, controller_settings: MPCSettings | NMPCSettings | dict | None = None,
                 params: QuadrotorParams | None = None, reward: str = DEFAULT_REWARD, action: str = "t_o",
                 controller: str = "cascade"):
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got "
                             f"{quoted(render_mode)}")
        self.render_mode = render_mode
        self._window = FrameWindow(type(self).__name__) if render_mode == "human" else None
        self.sampler = resolve_sampler(scenario_sampler)
        try:
            lo, hi = (float(v) for v in t_o_range)
        except (TypeError, ValueError) as e:
            raise ValueError(f"t_o_range must be two numbers (low, high) in s, got {quoted(t_o_range)}") from e
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi <= 100.0):
            raise ValueError(f"t_o_range must satisfy 0 <= low < high <= 100 s, got {quoted(t_o_range)}")
        self.t_o_low, self.t_o_high = lo, hi
        self.reward_name = check_reward(reward)
        self.action_kind = check_action(action)
        self.normalize_action = check_flag("normalize_action", normalize_action)
        self._action_low = np.array([lo] + ([ALPHA_RANGE[0], Q_I_RANGE[0]] if action == "schedule" else []))
        self._action_high = np.array([hi] + ([ALPHA_RANGE[1], Q_I_RANGE[1]] if action == "schedule" else []))
        size = self._action_low.size
        if self.normalize_action:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(size,), dtype=np.float32)
        else:
            self.action_space = spaces.Box(self._action_low.astype(np.float32), self._action_high.astype(np.float32),
                                           shape=(size,), dtype=np.float32)
        if sim_config is not None and not isinstance(sim_config, SimConfig):
            raise ValueError(f"sim_config must be a SimConfig, got {type(sim_config).__name__}")
        self.sim_config = dataclasses.replace(sim_config or SimConfig(), stop_at_reach=not needs_full_flight(reward))
        family = resolve_controller(controller)
        self.params = params
        self.impc_name = CONTROLLER_FAMILIES[family]
        self.settings = resolve_settings(controller_settings, family) or (NMPCSettings() if family == "nmpc"
                                                                           else MPCSettings())
        self.controller = make_controller(self.impc_name, params=params, settings=self.settings)
        self.scenario: Scenario | None = None

    # ------------------------------------------------------------------ helpers for the subclasses
    def _next_scenario(self, options: dict | None) -> Scenario:
        """``options["scenario"]`` (a scenario dict, validated, or a Scenario) or a drawn one."""
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"reset options has unknown key(s) {sorted(unknown)}; allowed: {list(RESET_OPTIONS)}")
        given = options.get("scenario")
        if given is not None:
            if not isinstance(given, (dict, Scenario)):
                raise ValueError(f"options['scenario'] must be a scenario dict or a Scenario, got {type(given).__name__}")
            scenario = as_scenario(given)
        else:
            scenario = paper_scenario() if self.sampler is None else self.sampler.sample(self.np_random)
        check_start(scenario, self.sim_config)  # at reset, not at the first step
        return scenario

    def action_range_text(self) -> str:
        names = (("t_o", " s"), ("alpha", " 1/s"), ("q_i", ""))[:self._action_low.size]
        box = ", ".join(f"{n} in [{a:g}, {b:g}]{unit}" for (n, unit), a, b in zip(names, self._action_low, self._action_high))
        shape = f"shape ({self._action_low.size},)"
        return f"{shape} in [-1, 1] (mapped linearly onto {box})" if self.normalize_action else f"{shape}, {box}"

    def values_from_action(self, action: Any) -> tuple[np.ndarray, bool]:
        """``(values, clipped)``: the action in physical units (``[t_o]``, or ``[t_o, alpha, q_i]`` for
        the ``"schedule"`` action) clipped into the range; ``ValueError`` if it is not finite real
        numbers of the action's shape (a string, a bool or a complex number is not one, even where
        numpy would convert it)."""
        try:
            a = np.asarray(action)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action {quoted(action)} is not a number; expected {self.action_range_text()}") from e
        if a.dtype.kind not in "iuf":
            raise ValueError(f"action {quoted(action)} is not a real number (dtype {a.dtype}); expected "
                             f"{self.action_range_text()}")
        a = a.astype(np.float64)
        size = self._action_low.size
        if a.shape not in ((size,),) + (((),) if size == 1 else ()):
            raise ValueError(f"action {quoted(action)} has shape {a.shape}; expected {self.action_range_text()}")
        value = a.reshape(-1)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"action {quoted(action)} is not finite; expected {self.action_range_text()}")
        lo, hi = self._action_low, self._action_high
        if self.normalize_action:
            clipped = bool(np.any((value < -1.0) | (value > 1.0)))
            value = lo + (np.clip(value, -1.0, 1.0) + 1.0) / 2.0 * (hi - lo)
        else:
            # The Box holds float32 bounds: a value inside them (or inside [lo, hi]) is not "clipped"
            # even where float32 rounding puts it a hair outside [lo, hi].
            box_lo, box_hi = self.action_space.low.astype(np.float64), self.action_space.high.astype(np.float64)
            clipped = bool(np.any((value < np.minimum(lo, box_lo)) | (value > np.maximum(hi, box_hi))))
        return np.minimum(np.maximum(value, lo), hi), clipped

    def t_o_from_action(self, action: Any) -> tuple[float, bool]:
        """``(t_o, clipped)`` for a ``"t_o"`` action (see :meth:`values_from_action`)."""
        if self.action_kind != "t_o":
            raise ValueError(f"t_o_from_action: the action is {self.action_kind!r}; use values_from_action")
        values, clipped = self.values_from_action(action)
        return float(values[0]), clipped

    def frame(self) -> np.ndarray | None:
        """The ``rgb_array`` image of the env's current state (``None`` before the first ``reset``)."""
        raise NotImplementedError

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: :meth:`frame`; ``"human"``: draws it in the window and returns
        ``None``; ``None`` without a render mode."""
        if self.render_mode is None:
            return None
        image = self.frame()
        if self.render_mode == "human":
            if image is not None:
                self._window.show(image)
            return None
        return image

    def render_human(self) -> None:
        """Redraw the window of ``render_mode="human"`` (what ``reset`` and ``step`` call; nothing otherwise)."""
        if self.render_mode == "human":
            self.render()

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
        super().close()

"""Gymnasium environments in which an agent chooses the IMPC time parameter ``t_o``.

=====================================  ==========================================================
``impc_gym/FlightTime-v0``             :class:`FlightTimeEnv`: one ``t_o`` per flight (contextual
                                       bandit); reward ``-flight_time``.
``impc_gym/FlightTimeAdaptive-v0``     :class:`FlightTimeAdaptiveEnv`: ``t_o`` again every
                                       ``decision_period`` s; reward ``-time spent`` per step.
=====================================  ==========================================================

Both are registered by ``import impc_gym``; the class docstrings are their manuals.
"""

from impc_gym.envs.adaptive import FlightTimeAdaptiveEnv
from impc_gym.envs.base import T_O_RANGE, TimeParameterEnv
from impc_gym.envs.flight_time import FlightTimeEnv

ENV_IDS = {"impc_gym/FlightTime-v0": FlightTimeEnv, "impc_gym/FlightTimeAdaptive-v0": FlightTimeAdaptiveEnv}

__all__ = ["ENV_IDS", "T_O_RANGE", "FlightTimeAdaptiveEnv", "FlightTimeEnv", "TimeParameterEnv"]

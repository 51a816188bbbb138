"""Gymnasium environments in which an agent chooses the IMPC time parameter ``t_o``.

=====================================  ==========================================================
``impc_gym/FlightTime-v0``             :class:`FlightTimeEnv`: one ``t_o`` per flight (contextual
                                       bandit); reward ``-flight_time``.
``impc_gym/FlightTimeAdaptive-v0``     :class:`FlightTimeAdaptiveEnv`: ``t_o`` again every
                                       ``decision_period`` s; reward ``-time spent`` per step.
=====================================  ==========================================================

``impc_gym/FlightTimeNormalized-v0`` and ``impc_gym/FlightTimeAdaptiveNormalized-v0`` are the two
with ``normalize_action=True`` fixed (:class:`FlightTimeNormalizedEnv`,
:class:`FlightTimeAdaptiveNormalizedEnv`). All are registered by ``import impc_gym``; the class
docstrings are their manuals. ``gymnasium.make_vec`` of any of them returns its native vector env
(:mod:`impc_gym.envs.vector`).
"""

from impc_gym.envs.adaptive import FlightTimeAdaptiveEnv, FlightTimeAdaptiveNormalizedEnv
from impc_gym.envs.base import T_O_RANGE, TimeParameterEnv
from impc_gym.envs.config import NORMALIZED_IDS
from impc_gym.envs.flight_time import FlightTimeEnv, FlightTimeNormalizedEnv

ENV_IDS = {"impc_gym/FlightTime-v0": FlightTimeEnv, "impc_gym/FlightTimeAdaptive-v0": FlightTimeAdaptiveEnv,
           "impc_gym/FlightTimeNormalized-v0": FlightTimeNormalizedEnv,
           "impc_gym/FlightTimeAdaptiveNormalized-v0": FlightTimeAdaptiveNormalizedEnv}

__all__ = ["ENV_IDS", "NORMALIZED_IDS", "T_O_RANGE", "FlightTimeAdaptiveEnv", "FlightTimeAdaptiveNormalizedEnv",
           "FlightTimeEnv", "FlightTimeNormalizedEnv", "TimeParameterEnv"]

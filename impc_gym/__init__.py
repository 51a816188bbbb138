"""impc_gym: quadrotor plant, MPC / IMPC / LQR controllers, and Gymnasium environments for ``t_o``.

``import impc_gym`` registers the environments (their modules load on ``gymnasium.make``):

* ``impc_gym/FlightTime-v0`` (:class:`impc_gym.envs.FlightTimeEnv`)
* ``impc_gym/FlightTimeAdaptive-v0`` (:class:`impc_gym.envs.FlightTimeAdaptiveEnv`)
* ``impc_gym/FlightTimeNormalized-v0``, ``impc_gym/FlightTimeAdaptiveNormalized-v0``: the same with the
  action in ``[-1, 1]`` mapped onto the ``t_o`` range (``normalize_action=True`` fixed by the id)

``gymnasium.make_vec(ID, num_envs=N)`` of each returns its native vector env
(:mod:`impc_gym.envs.vector`, same-step autoreset).
Without an import, ``gymnasium.make("impc_gym:impc_gym/FlightTime-v0")`` imports the package first
(gymnasium's ``module:id`` form; gymnasium 1.x no longer loads env plugins from entry points).
``python -m impc_gym`` lists what the package offers.
"""

import gymnasium as _gym

__version__ = "0.1.0"

# The env ends an episode at the scenario's duration itself; the limit only states the longest one:
# 120 s (the largest scenario duration) decided at every 0.01-s control step.
ADAPTIVE_MAX_EPISODE_STEPS = 12_000


ENV_ENTRY_POINTS = {
    "impc_gym/FlightTime-v0": ("flight_time:FlightTimeEnv", "FlightTimeVectorEnv", None),
    "impc_gym/FlightTimeAdaptive-v0": ("adaptive:FlightTimeAdaptiveEnv", "FlightTimeAdaptiveVectorEnv",
                                       ADAPTIVE_MAX_EPISODE_STEPS),
    "impc_gym/FlightTimeNormalized-v0": ("flight_time:FlightTimeNormalizedEnv", "FlightTimeNormalizedVectorEnv",
                                         None),
    "impc_gym/FlightTimeAdaptiveNormalized-v0": ("adaptive:FlightTimeAdaptiveNormalizedEnv",
                                                 "FlightTimeAdaptiveNormalizedVectorEnv", ADAPTIVE_MAX_EPISODE_STEPS),
}
"""Per registered id: its env class (in ``impc_gym.envs``), its vector env class (in
``impc_gym.envs.vector``) and its step limit."""


def _register_envs() -> None:
    for env_id, (entry_point, vector_entry_point, max_steps) in ENV_ENTRY_POINTS.items():
        if env_id not in _gym.registry:  # importlib.reload must not warn about overriding
            _gym.register(id=env_id, entry_point=f"impc_gym.envs.{entry_point}", max_episode_steps=max_steps,
                          vector_entry_point=f"impc_gym.envs.vector:{vector_entry_point}")


_register_envs()

"""impc_gym: quadrotor plant, MPC / IMPC / LQR controllers, and Gymnasium environments for ``t_o``.

``import impc_gym`` registers the environments (their modules load on ``gymnasium.make``):

* ``impc_gym/FlightTime-v0`` (:class:`impc_gym.envs.FlightTimeEnv`)
* ``impc_gym/FlightTimeAdaptive-v0`` (:class:`impc_gym.envs.FlightTimeAdaptiveEnv`)

Without an import, ``gymnasium.make("impc_gym:impc_gym/FlightTime-v0")`` imports the package first
(gymnasium's ``module:id`` form; gymnasium 1.x no longer loads env plugins from entry points).
``python -m impc_gym`` lists what the package offers.
"""

import gymnasium as _gym

__version__ = "0.1.0"

# The env ends an episode at the scenario's duration itself; the limit only states the longest one:
# 120 s (the largest scenario duration) decided at every 0.01-s control step.
ADAPTIVE_MAX_EPISODE_STEPS = 12_000


def _register_envs() -> None:
    for env_id, entry_point, max_steps in (
            ("impc_gym/FlightTime-v0", "impc_gym.envs.flight_time:FlightTimeEnv", None),
            ("impc_gym/FlightTimeAdaptive-v0", "impc_gym.envs.adaptive:FlightTimeAdaptiveEnv",
             ADAPTIVE_MAX_EPISODE_STEPS)):
        if env_id not in _gym.registry:  # importlib.reload must not warn about overriding
            _gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)


_register_envs()

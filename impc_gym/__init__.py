"""impc_gym: quadrotor plant, MPC / IMPC / LQR controllers, and Gymnasium environments for ``t_o``.

``import impc_gym`` registers the environments (their modules load on ``gymnasium.make``):

* ``impc_gym/FlightTime-v0`` (:class:`impc_gym.envs.FlightTimeEnv`)
* ``impc_gym/FlightTimeAdaptive-v0`` (:class:`impc_gym.envs.FlightTimeAdaptiveEnv`)
"""

import gymnasium as _gym


def _register_envs() -> None:
    for env_id, entry_point in (("impc_gym/FlightTime-v0", "impc_gym.envs.flight_time:FlightTimeEnv"),
                                ("impc_gym/FlightTimeAdaptive-v0", "impc_gym.envs.adaptive:FlightTimeAdaptiveEnv")):
        if env_id not in _gym.registry:  # importlib.reload must not warn about overriding
            _gym.register(id=env_id, entry_point=entry_point)


_register_envs()

"""stable-baselines3 PPO and SAC behind the :class:`~agents.base.Agent` interface.

Both environments work; make them with ``normalize_action=True`` (action ``[-1, 1]``, the space SB3
expects; ``learn`` refuses any other action space). ``FlightTime-v0`` episodes are one step with
``terminated=True``, so nothing bootstraps (``gamma`` is irrelevant there). ``steps`` counts env
steps (= flights on ``FlightTime-v0``); PPO collects whole rollouts of ``n_steps * n_envs``, so a
``learn`` call may run a few steps past ``steps``.

``learn`` accepts a gymnasium ``Env``, a gymnasium ``VectorEnv`` made with
``autoreset_mode=SAME_STEP`` (see :func:`make_vec_env`, e.g. ``gymnasium.make_vec(...,
vectorization_mode="async")``; adapted by :class:`GymVectorToSB3`), or an SB3 ``VecEnv``.

Files: SB3's own zip with an extra ``impc_agent.json`` member (kind, action map, steps).
**Loading an SB3 zip unpickles objects: load only files you trust.** SAC's replay buffer is not in
the zip; :meth:`SB3Agent.save_replay_buffer` writes it (pickle, trusted only) for resuming.
"""

from __future__ import annotations

import inspect
import json
import os
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import ActionMap, Agent, Callback

META_NAME = "impc_agent.json"
WRAPPER_KEYS = ("policy", "seed", "tensorboard_log", "device", "verbose")


def make_vec_env(env_id: str, n_envs: int, mode: str = "async", **env_kwargs) -> gym.vector.VectorEnv:
    """``gymnasium.make_vec`` with the same-step autoreset SB3 needs."""
    return gym.make_vec(env_id, num_envs=n_envs, vectorization_mode=mode,
                        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}, **env_kwargs)


def _index_info(info: dict, i: int) -> dict:
    """Element ``i`` of a gymnasium vector info dict (arrays with ``_key`` masks, nested dicts)."""
    out = {}
    for k, v in info.items():
        if k.startswith("_"):
            continue
        mask = info.get("_" + k)
        if mask is not None and not bool(np.asarray(mask)[i]):
            continue
        out[k] = _index_info(v, i) if isinstance(v, dict) else v[i]
    return out


def _sb3_vec_env_base():
    from stable_baselines3.common.vec_env import VecEnv
    return VecEnv


class GymVectorToSB3(_sb3_vec_env_base()):
    """A gymnasium ``VectorEnv`` (``autoreset_mode=SAME_STEP``) seen as an SB3 ``VecEnv``."""

    def __init__(self, venv: gym.vector.VectorEnv):
        mode = venv.metadata.get("autoreset_mode")
        if mode is not None and mode != gym.vector.AutoresetMode.SAME_STEP:
            raise ValueError(f"the vector env needs autoreset_mode=SAME_STEP for SB3, it has {mode}; "
                             f"use agents.sb3.make_vec_env")
        self.venv = venv
        self._actions = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self):
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        obs, self._reset_info = self.venv.reset(seed=seeds)
        self._reset_seeds()
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        dones = np.logical_or(term, trunc)
        infos = []
        for i in range(self.num_envs):
            if dones[i]:
                d = _index_info(info.get("final_info", {}), i)
                d["terminal_observation"] = info["final_obs"][i]
                d["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            else:
                d = _index_info(info, i)
            infos.append(d)
        return obs, np.asarray(rew, np.float32), dones, infos

    def close(self):
        self.venv.close()

    def get_attr(self, attr_name, indices=None):
        values = self.venv.get_attr(attr_name)
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        self.venv.set_attr(attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        values = self.venv.call(method_name, *method_args, **method_kwargs)
        return [values[i] for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


def as_sb3_vec_env(env):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
    if isinstance(env, VecEnv):
        return env
    if isinstance(env, gym.vector.VectorEnv):
        return GymVectorToSB3(env)
    return DummyVecEnv([lambda: env])


def _progress_callback(user_cb: Callback | None, agent: SB3Agent):
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def _on_training_start(self):
            # episode returns live on the agent, so an episode may span two learn calls
            if agent._returns is None or agent._returns.shape != (self.training_env.num_envs,):
                agent._returns = np.zeros(self.training_env.num_envs)
            self.returns = agent._returns

        def _on_step(self) -> bool:
            rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
            self.returns += rewards
            for i in np.flatnonzero(dones):
                info = infos[i]
                if user_cb is not None:
                    ft = info.get("flight_time")
                    user_cb({"step": int(self.num_timesteps), "reward": float(self.returns[i]),
                             "flight_time": None if ft is None else float(ft),
                             "t_o": None if info.get("t_o") is None else float(info["t_o"])})
                self.returns[i] = 0.0
            return True

    return Progress()


class SB3Agent(Agent):
    """Shared wrapper; ``algo_kwargs`` go to the SB3 algorithm (``policy="MlpPolicy"``)."""

    algo_name = ""

    @classmethod
    def algo_class(cls):
        import stable_baselines3
        return getattr(stable_baselines3, cls.algo_name)

    @classmethod
    def allowed_keys(cls) -> list[str]:
        params = inspect.signature(cls.algo_class().__init__).parameters
        return sorted(set(WRAPPER_KEYS) | {k for k in params if k not in ("self", "env", "_init_setup_model")})

    def __init__(self, policy: str = "MlpPolicy", seed: int | None = None, tensorboard_log: str | None = None,
                 device: str = "cpu", verbose: int = 0, **algo_kwargs: Any):
        unknown = sorted(set(algo_kwargs) - set(self.allowed_keys()))
        if unknown:
            raise ValueError(f"{self.name}: unknown hyperparameter(s) {unknown}; allowed: {self.allowed_keys()}")
        self.policy, self.seed, self.tensorboard_log, self.device, self.verbose = policy, seed, tensorboard_log, device, verbose
        self.algo_kwargs = algo_kwargs
        self.model = None
        self.action_map = ActionMap(normalized=True)
        self._returns: np.ndarray | None = None

    @property
    def num_steps(self) -> int:
        return 0 if self.model is None else int(self.model.num_timesteps)

    def learn(self, env, steps: int, callback: Callback | None = None) -> SB3Agent:
        am = ActionMap.from_env(env)
        if not am.normalized:
            raise ValueError(f"{self.name}: make the env with normalize_action=True (action in [-1, 1])")
        venv = as_sb3_vec_env(env)
        if self.model is None:
            self.action_map = am
            self.model = self.algo_class()(self.policy, venv, seed=self.seed, tensorboard_log=self.tensorboard_log,
                                           device=self.device, verbose=self.verbose, **self.algo_kwargs)
        elif self.model.get_env() is not venv:
            self.model.set_env(venv, force_reset=True)
        self.model.learn(int(steps), callback=_progress_callback(callback, self), reset_num_timesteps=False,
                         tb_log_name=self.name)
        return self

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        if self.model is None:
            raise ValueError(f"{self.name}: learn or load before predict")
        return self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)

    def save(self, path) -> None:
        if self.model is None:
            raise ValueError(f"{self.name}: nothing to save before learn")
        path = os.fspath(path)
        self.model.save(path)
        real = path if path.endswith(".zip") else path + ".zip"
        if real != path:
            os.replace(real, path)
        meta = {"format": "impc_gym.agents.sb3", "kind": self.name, "action_map": self.action_map.to_dict(),
                "policy": self.policy, "seed": self.seed, "algo_kwargs": _plain(self.algo_kwargs)}
        with zipfile.ZipFile(path, "a") as z:
            z.writestr(META_NAME, json.dumps(meta))

    def save_replay_buffer(self, path) -> None:
        if hasattr(self.model, "replay_buffer"):
            self.model.save_replay_buffer(path)

    def load_replay_buffer(self, path) -> None:
        if hasattr(self.model, "replay_buffer") and os.path.exists(path):
            self.model.load_replay_buffer(path)

    @classmethod
    def load(cls, path, device: str = "cpu") -> SB3Agent:
        """Trusted files only (SB3 unpickles). ``SB3Agent.load`` dispatches on the stored kind."""
        path = os.fspath(path)
        try:
            with zipfile.ZipFile(path) as z:
                meta = json.loads(z.read(META_NAME))
        except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: not an SB3 agent file of impc_gym.agents ({type(e).__name__}: {e})") from e
        kind = meta.get("kind")
        target = SB3_AGENTS.get(kind)
        if target is None:
            raise ValueError(f"{path}: unknown SB3 agent kind {kind!r}")
        if cls.algo_name and target is not cls:
            raise ValueError(f"{path}: holds a {kind!r} agent, not {cls.name!r}")
        agent = target(policy=meta.get("policy", "MlpPolicy"), seed=meta.get("seed"), device=device,
                       **meta.get("algo_kwargs", {}))
        try:
            agent.model = target.algo_class().load(path, device=device)
        except Exception as e:  # SB3 raises many kinds on a damaged zip
            raise ValueError(f"{path}: corrupted {kind!r} model ({type(e).__name__}: {e})") from e
        agent.action_map = ActionMap(**meta["action_map"])
        return agent


def _plain(d: dict) -> dict:
    try:
        json.dumps(d)
        return d
    except TypeError:
        return {k: v for k, v in d.items() if _is_json(v)}


def _is_json(v) -> bool:
    try:
        json.dumps(v)
        return True
    except TypeError:
        return False


class PPOAgent(SB3Agent):
    name = "ppo"
    algo_name = "PPO"

    def __init__(self, n_steps: int = 64, batch_size: int = 64, n_epochs: int = 10, learning_rate: float = 3e-4,
                 gamma: float = 0.99, ent_coef: float = 0.0, **kwargs):
        super().__init__(n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs, learning_rate=learning_rate,
                         gamma=gamma, ent_coef=ent_coef, **kwargs)


class SACAgent(SB3Agent):
    name = "sac"
    algo_name = "SAC"

    def __init__(self, learning_starts: int = 50, batch_size: int = 64, buffer_size: int = 100_000,
                 learning_rate: float = 3e-4, gamma: float = 0.99, **kwargs):
        super().__init__(learning_starts=learning_starts, batch_size=batch_size, buffer_size=buffer_size,
                         learning_rate=learning_rate, gamma=gamma, **kwargs)


SB3_AGENTS: dict[str, type[SB3Agent]] = {"ppo": PPOAgent, "sac": SACAgent}
__all__ = ["SB3_AGENTS", "GymVectorToSB3", "PPOAgent", "SACAgent", "SB3Agent", "as_sb3_vec_env", "make_vec_env"]

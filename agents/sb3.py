"""stable-baselines3 PPO and SAC behind the :class:`~agents.base.Agent` interface.

Both environments work; make them with ``normalize_action=True`` (action ``[-1, 1]``, the space SB3
expects; ``learn`` refuses any other action space). ``FlightTime-v0`` episodes are one step with
``terminated=True``, so nothing bootstraps (``gamma`` is irrelevant there). ``steps`` counts env
steps (= flights on ``FlightTime-v0``); PPO collects whole rollouts of ``n_steps * n_envs``, so a
``learn`` call may run a few steps past ``steps``.

``learn`` accepts a gymnasium ``Env`` (wrapped in SB3's ``Monitor`` and a ``DummyVecEnv``) or an SB3
``VecEnv``, e.g. ``stable_baselines3.common.env_util.make_vec_env("impc_gym:impc_gym/FlightTime-v0",
n_envs, vec_env_cls=SubprocVecEnv, env_kwargs={"normalize_action": True})``, which puts ``Monitor``
inside (the ``impc_gym:`` prefix makes a worker process import the package that registers the id).

Files: a zip that holds nothing to unpickle, so loading one never runs code from it:

* ``impc_agent.json``: kind, hyperparameters, the observation and action spaces (``Box`` bounds),
  the action map, SB3's counters and the random-number states that training continues from;
* ``parameters.pt``: the state dicts of SB3's ``get_parameters()`` (networks and optimizers), its
  torch variables (SAC's entropy coefficient) and torch's RNG state, read with
  ``torch.load(weights_only=True)``;
* ``replay_buffer.npz`` (SAC): the filled part of the replay buffer, read with
  ``numpy.load(allow_pickle=False)``.

:meth:`SB3Agent.load` rebuilds the SB3 algorithm from the JSON (as ``stable_baselines3``'s own
``load`` does after unpickling its ``data`` member) and puts the parameters in place. SB3's own zips,
whose ``data`` member is pickled, are refused with a ``ValueError`` that says why.
"""

from __future__ import annotations

import inspect
import io
import json
import os
import random
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import ActionMap, Agent, Callback, check_int, check_number, check_seed, state_array
from impc_gym.utils.files import atomic_file, parse_json, quoted, read_zip_member

META_NAME = "impc_agent.json"
PARAMS_NAME = "parameters.pt"
BUFFER_NAME = "replay_buffer.npz"
FORMAT = "impc_gym.agents.sb3"
FORMAT_VERSION = 2
WRAPPER_KEYS = ("policy", "seed", "tensorboard_log", "device", "verbose")
# Type and range of the SB3 hyperparameters a YAML file sets most; the others reach SB3 as given and
# any error of SB3's is reported when the model is built (:meth:`SB3Agent.build`).
INT_HYPERPARAMS = {"n_steps": 1, "batch_size": 1, "n_epochs": 1, "learning_starts": 0, "buffer_size": 1,
                   "gradient_steps": -1, "verbose": 0, "stats_window_size": 1}
NUMBER_HYPERPARAMS = {"learning_rate": (0.0, np.inf, True), "gamma": (0.0, 1.0, False),
                      "gae_lambda": (0.0, 1.0, False), "vf_coef": (0.0, np.inf, False),
                      "max_grad_norm": (0.0, np.inf, True), "clip_range": (0.0, np.inf, True),
                      "tau": (0.0, 1.0, True)}
BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def check_sb3_hyperparams(values: dict) -> None:
    """``ValueError`` naming the first hyperparameter of :data:`INT_HYPERPARAMS` /
    :data:`NUMBER_HYPERPARAMS` (and ``ent_coef``) of the wrong type or out of its range."""
    for key, value in values.items():
        if key in INT_HYPERPARAMS:
            check_int(key, value, INT_HYPERPARAMS[key])
        elif key in NUMBER_HYPERPARAMS:
            low, high, low_open = NUMBER_HYPERPARAMS[key]
            check_number(key, value, low, high, low_open)
        elif key == "ent_coef" and not (isinstance(value, str) and value.startswith("auto")):
            check_number(key, value, 0.0)  # SAC also takes "auto" / "auto_<init>"


def _space_to_dict(space) -> dict:
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"only Box spaces can be saved, got {space}")
    return {"low": space.low.tolist(), "high": space.high.tolist(), "dtype": str(space.dtype)}


def _space_from_dict(data: Any, name: str) -> gym.spaces.Box:
    if not isinstance(data, dict) or data.get("dtype") not in ("float32", "float64"):
        raise ValueError(f"{name} must be a Box with dtype float32 or float64, got {data!r:.200}")
    low, high = np.asarray(data.get("low"), dtype=float), np.asarray(data.get("high"), dtype=float)
    if low.shape != high.shape or low.ndim != 1 or np.isnan(low).any() or np.isnan(high).any() or (low > high).any():
        raise ValueError(f"{name} needs 1-d low <= high of one shape, got {data!r:.200}")
    return gym.spaces.Box(low.astype(data["dtype"]), high.astype(data["dtype"]), dtype=data["dtype"])


def as_sb3_vec_env(env):
    """``env`` as an SB3 ``VecEnv``: a ``VecEnv`` as it is (make several with SB3's
    ``make_vec_env``, which wraps each in ``Monitor``), a gymnasium ``Env`` in a one-env
    ``DummyVecEnv``, behind ``Monitor`` unless it has one (its episode statistics are
    ``rollout/ep_rew_mean``)."""
    from stable_baselines3.common.env_util import is_wrapped
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

    if isinstance(env, VecEnv):
        return env
    if isinstance(env, gym.vector.VectorEnv):
        raise ValueError("a gymnasium VectorEnv is not an SB3 VecEnv; make several envs with "
                         "stable_baselines3.common.env_util.make_vec_env")
    monitored = env if is_wrapped(env, Monitor) else Monitor(env)
    return DummyVecEnv([lambda: monitored])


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
        if not isinstance(policy, str):
            raise ValueError(f"hyperparameter policy must be the name of an SB3 policy, got {quoted(policy)}")
        for key, value in algo_kwargs.items():
            try:
                json.dumps(value, allow_nan=False)
            except (TypeError, ValueError):
                raise ValueError(f"hyperparameter {key} must be plain data (numbers, strings, lists, dicts) so "
                                 f"that the model can be saved and rebuilt, got {quoted(value)}") from None
        check_sb3_hyperparams({**algo_kwargs, "verbose": verbose})
        self.policy, self.seed, self.tensorboard_log, self.device = policy, check_seed(seed), tensorboard_log, device
        self.verbose = verbose
        self.algo_kwargs = algo_kwargs
        self.model = None
        self.action_map = ActionMap(normalized=True)
        self._returns: np.ndarray | None = None
        self._saved_rng: dict | None = None  # restored at the next learn, so a reloaded run continues exactly

    @property
    def num_steps(self) -> int:
        return 0 if self.model is None else int(self.model.num_timesteps)

    def build(self, env) -> SB3Agent:
        """Make the SB3 model on ``env`` (the first :meth:`learn` does it otherwise); errors of SB3's
        about the hyperparameters surface here as ``ValueError``."""
        am = ActionMap.from_env(env)
        if not am.normalized:
            raise ValueError(f"{self.name}: make the env with normalize_action=True (action in [-1, 1])")
        venv = as_sb3_vec_env(env)
        if self.model is None:
            self.action_map = am
            try:
                self.model = self.algo_class()(self.policy, venv, seed=self.seed, tensorboard_log=self.tensorboard_log,
                                               device=self.device, verbose=self.verbose, **self.algo_kwargs)
            except (TypeError, ValueError, AssertionError, KeyError) as e:
                raise ValueError(f"{self.name}: stable-baselines3 refuses the hyperparameters "
                                 f"({type(e).__name__}: {e})") from e
        elif self.model.get_env() is not venv:
            self.model.set_env(venv, force_reset=True)
        return self

    def restart_episodes(self) -> None:
        """Start the next :meth:`learn` with a reset of the env (SB3 otherwise carries its last
        observation over): a run then continues from a checkpoint exactly as a reloaded one does."""
        if self.model is not None:
            self.model._last_obs = None
        self._returns = None

    def learn(self, env, steps: int, callback: Callback | None = None) -> SB3Agent:
        self.build(env)
        if self._saved_rng is not None:
            _set_rng_states(self.model, self._saved_rng)
            self._saved_rng = None
        self.model.learn(int(steps), callback=_progress_callback(callback, self), reset_num_timesteps=False,
                         tb_log_name=self.name)
        return self

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        if self.model is None:
            raise ValueError(f"{self.name}: learn or load before predict")
        return self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)

    def save(self, path) -> None:
        """Write the zip described in the module docstring, atomically."""
        if self.model is None:
            raise ValueError(f"{self.name}: nothing to save before learn")
        import torch

        m = self.model
        rng = dict(self._saved_rng or _rng_states(m))
        params = {"params": m.get_parameters(),
                  "variables": {name: _recursive_getattr(m, name) for name in m._get_torch_save_params()[1]},
                  "torch_rng": rng.pop("torch")}
        buf = io.BytesIO()
        torch.save(params, buf)
        meta = {"format": FORMAT, "version": FORMAT_VERSION, "kind": self.name, "policy": self.policy,
                "seed": self.seed, "algo_kwargs": self.algo_kwargs, "verbose": self.verbose,
                "action_map": self.action_map.to_dict(), "observation_space": _space_to_dict(m.observation_space),
                "action_space": _space_to_dict(m.action_space), "n_envs": int(m.n_envs),
                "counters": {"num_timesteps": int(m.num_timesteps), "n_updates": int(m._n_updates),
                             "episode_num": int(m._episode_num)},
                "rng": rng}
        members = {META_NAME: json.dumps(meta, allow_nan=False).encode(), PARAMS_NAME: buf.getvalue()}
        if getattr(m, "replay_buffer", None) is not None:
            members[BUFFER_NAME] = _buffer_bytes(m.replay_buffer)
        with atomic_file(path, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
            for member, data in members.items():
                # a fixed timestamp: the same agent gives the same bytes (a resumed run's model equals
                # an uninterrupted one's)
                z.writestr(zipfile.ZipInfo(member, date_time=(1980, 1, 1, 0, 0, 0)), data, zipfile.ZIP_DEFLATED)

    @classmethod
    def load(cls, path, device: str = "cpu") -> SB3Agent:
        """Rebuild an agent from :meth:`save`'s zip without unpickling anything (module docstring);
        ``ValueError`` naming the file for a wrong kind, an SB3 zip or a damaged file.
        ``SB3Agent.load`` dispatches on the stored kind."""
        path = os.fspath(path)
        try:
            with zipfile.ZipFile(path) as z:
                names = set(z.namelist())
                if META_NAME not in names:
                    raise ValueError(f"{path}: not an SB3 agent file of impc_gym.agents (no {META_NAME} member)")
                meta = parse_json(read_zip_member(z, META_NAME, path), f"{path}:{META_NAME}")
                if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
                    old = isinstance(meta, dict) and meta.get("format") == FORMAT and "data" in names
                    raise ValueError(
                        f"{path}: " + ("stable-baselines3's own zip, whose 'data' member is pickled: loading it "
                                       "could run code from the file, so it is refused; retrain the run" if old else
                                       f"not an SB3 agent file of {FORMAT} version {FORMAT_VERSION}"))
                if PARAMS_NAME not in names:
                    raise ValueError(f"{path}: no {PARAMS_NAME} member")
                params_bytes = read_zip_member(z, PARAMS_NAME, path)
                buffer_bytes = read_zip_member(z, BUFFER_NAME, path) if BUFFER_NAME in names else None
        except zipfile.BadZipFile as e:
            raise ValueError(f"{path}: not an SB3 agent file of impc_gym.agents (BadZipFile: {e})") from e
        except (OSError, EOFError, zipfile.LargeZipFile, NotImplementedError) as e:
            raise ValueError(f"{path}: cannot read the zip ({type(e).__name__}: {e})") from e
        kind = meta.get("kind")
        target = SB3_AGENTS.get(kind)
        if target is None:
            raise ValueError(f"{path}: unknown SB3 agent kind {quoted(kind)}")
        if cls.algo_name and target is not cls:
            raise ValueError(f"{path}: holds a {quoted(kind)} agent, not {cls.name!r}")
        try:
            agent = target._rebuild(meta, params_bytes, buffer_bytes, device)
        except Exception as e:  # torch and SB3 raise many kinds on a damaged file
            raise ValueError(f"{path}: corrupted {kind!r} model ({type(e).__name__}: {e})") from e
        return agent

    @classmethod
    def _rebuild(cls, meta: dict, params_bytes: bytes, buffer_bytes: bytes | None, device: str) -> SB3Agent:
        import pickle

        import torch

        if not isinstance(meta.get("algo_kwargs"), dict):
            raise ValueError("algo_kwargs must be an object")
        agent = cls(policy=meta["policy"], seed=meta["seed"], device=device, verbose=meta.get("verbose", 0),
                    **meta["algo_kwargs"])
        agent.action_map = ActionMap(**meta["action_map"])
        from stable_baselines3.common.vec_env import DummyVecEnv

        observation_space = _space_from_dict(meta["observation_space"], "observation_space")
        action_space = _space_from_dict(meta["action_space"], "action_space")
        # one instance per env: SB3 refuses a DummyVecEnv whose envs are the same object
        venv = DummyVecEnv([lambda: _SpacesOnly(observation_space, action_space)]
                           * check_int("n_envs", meta["n_envs"], 1, 1024))
        model = cls.algo_class()(agent.policy, venv, seed=agent.seed, device=device, verbose=agent.verbose,
                                 **agent.algo_kwargs)
        try:
            saved = torch.load(io.BytesIO(params_bytes), map_location=device, weights_only=True)
        except pickle.UnpicklingError as e:
            raise ValueError(f"{PARAMS_NAME} holds more than tensors (refused by torch.load(weights_only=True): "
                             f"{str(e).splitlines()[0]})") from None
        if not isinstance(saved, dict) or set(saved) != {"params", "variables", "torch_rng"}:
            raise ValueError(f"{PARAMS_NAME} must map params, variables and torch_rng")
        model.set_parameters(saved["params"], exact_match=True, device=device)
        expected = set(model._get_torch_save_params()[1])
        if set(saved["variables"]) != expected:
            raise ValueError(f"{PARAMS_NAME} variables {sorted(saved['variables'])}, expected {sorted(expected)}")
        for name, value in saved["variables"].items():
            _recursive_getattr(model, name).data.copy_(value.data)
        counters = meta["counters"]
        model.num_timesteps = check_int("num_timesteps", counters["num_timesteps"])
        model._n_updates = check_int("n_updates", counters["n_updates"])
        model._episode_num = check_int("episode_num", counters["episode_num"])
        if buffer_bytes is not None:
            if getattr(model, "replay_buffer", None) is None:
                raise ValueError(f"{BUFFER_NAME} in a model without a replay buffer")
            _load_buffer(model.replay_buffer, buffer_bytes)
        rng = meta["rng"]
        if not isinstance(rng, dict) or set(rng) != {"numpy", "python", "action_space"}:
            raise ValueError("rng must hold the numpy, python and action_space states")
        agent._saved_rng = {**rng, "torch": saved["torch_rng"]}
        agent.model = model
        return agent


class _SpacesOnly(gym.Env):
    """What a rebuilt model is made on: the saved spaces and nothing to fly (:meth:`SB3Agent.learn`
    puts the real env in its place)."""

    def __init__(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Box):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        raise RuntimeError("a loaded SB3 agent learns only on an env passed to learn()")

    def step(self, action):
        raise RuntimeError("a loaded SB3 agent learns only on an env passed to learn()")


def _recursive_getattr(obj, name: str):
    from stable_baselines3.common.save_util import recursive_getattr

    return recursive_getattr(obj, name)


def _rng_states(model) -> dict:
    """The random-number states an SB3 model's training draws from (torch's as a tensor, the others
    as JSON)."""
    import torch

    kind, key, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {"torch": torch.get_rng_state(), "numpy": [kind, key.tolist(), pos, has_gauss, gauss],
            "python": [version, list(internal), gauss_next],
            "action_space": model.action_space.np_random.bit_generator.state}


def _set_rng_states(model, rng: dict) -> None:
    import torch

    kind, key, pos, has_gauss, gauss = rng["numpy"]
    np.random.set_state((kind, np.asarray(key, dtype=np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = rng["python"]
    random.setstate((version, tuple(internal), gauss_next))
    torch.set_rng_state(rng["torch"])
    model.action_space.np_random.bit_generator.state = rng["action_space"]


def _buffer_bytes(buffer) -> bytes:
    n = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:n] for name in BUFFER_ARRAYS if getattr(buffer, name, None) is not None}
    out = io.BytesIO()
    np.savez(out, pos=np.int64(buffer.pos), full=np.bool_(buffer.full), **arrays)
    return out.getvalue()


def _load_buffer(buffer, data: bytes) -> None:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        pos, full = int(z["pos"]), bool(z["full"])
        n = buffer.buffer_size if full else pos
        if not 0 <= pos < buffer.buffer_size + (0 if full else 1):
            raise ValueError(f"{BUFFER_NAME}: pos {pos} outside the buffer of {buffer.buffer_size}")
        for name in BUFFER_ARRAYS:
            target = getattr(buffer, name, None)
            if target is None:
                continue
            value = z[name]
            if value.shape != (n, *target.shape[1:]):
                raise ValueError(f"{BUFFER_NAME}: {name} has shape {value.shape}, expected {(n, *target.shape[1:])}")
            state_array(f"replay_buffer.{name}", value)
            target[:n] = value
        buffer.pos, buffer.full = pos, full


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
__all__ = ["SB3_AGENTS", "PPOAgent", "SACAgent", "SB3Agent", "as_sb3_vec_env"]

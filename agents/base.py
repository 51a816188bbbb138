"""One interface for every agent that chooses the IMPC time parameter ``t_o``.

:class:`Agent` is the abstract base: ``learn(env, steps, callback=None) -> self``,
``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)`` in
stable-baselines3's shape (a single observation ``(17,)`` gives an action ``(1,)``, a batch
``(n, 17)`` gives ``(n, 1)``, so :func:`stable_baselines3.common.evaluation.evaluate_policy` accepts
every agent), ``save(path)`` and ``classmethod load(path)``.

Actions are returned in the units of the env the agent learned on: seconds for
``FlightTime-v0``'s default ``Box([0.5], [10])``, or ``[-1, 1]`` when the env was made with
``normalize_action=True`` (detected from the env, stored with the agent, see :class:`ActionMap`).

:class:`EpisodicAgent` is the shared loop of the bandit and policy-search agents: each episode it
resets the env, chooses one ``t_o`` (seconds) from the reset observation, holds it until the
episode ends (``FlightTime-v0`` has one step per episode) and learns from the episode's return.
There ``steps`` counts episodes (= flights). They save to JSON (never pickle); loading a file of
the wrong kind or a corrupted one raises ``ValueError``.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from impc_gym.core.schedule import T_O_RANGE
from impc_gym.utils.files import atomic_write_text, quoted, read_json

FORMAT = "impc_gym.agents"
FORMAT_VERSION = 1

Callback = Callable[[dict], Any]
"""Called after each finished episode with ``{"step", "reward", "flight_time", "t_o"}``."""


@dataclass
class ActionMap:
    """How ``t_o`` in seconds maps to the env's action: identity (``normalized=False``) or the
    linear map of ``[low, high]`` onto ``[-1, 1]`` of ``normalize_action=True``."""

    low: float = T_O_RANGE[0]
    high: float = T_O_RANGE[1]
    normalized: bool = False

    def __post_init__(self) -> None:
        # read back from files: a map with low > high would turn every action into nonsense
        self.low = check_number("action_map.low", self.low, 0.0, 100.0)
        self.high = check_number("action_map.high", self.high, 0.0, 100.0)
        if not self.low < self.high:
            raise ValueError(f"action_map needs low < high, got low={self.low!r}, high={self.high!r}")
        if not isinstance(self.normalized, (bool, np.bool_)):
            raise ValueError(f"action_map.normalized must be true or false, got {quoted(self.normalized)}")
        self.normalized = bool(self.normalized)

    @classmethod
    def from_env(cls, env) -> ActionMap:
        """Read the env's ``t_o_low``/``t_o_high``/``normalize_action`` (through wrappers and vector
        envs when they expose them), else infer from the action space: ``Box(-1, 1)`` is normalized
        onto the default range (``t_o`` is never negative), any other ``Box`` is ``t_o`` in seconds."""
        names = ("t_o_low", "t_o_high", "normalize_action")
        if hasattr(env, "get_attr") and hasattr(env, "env_method"):  # an SB3 VecEnv (in subprocesses, maybe)
            try:
                low, high, normalized = (env.get_attr(a, indices=[0])[0] for a in names)
                return cls(float(low), float(high), bool(normalized))
            except AttributeError:
                pass
        base = getattr(env, "unwrapped", env)
        if all(hasattr(base, a) for a in names):
            return cls(float(base.t_o_low), float(base.t_o_high), bool(base.normalize_action))
        space = getattr(env, "single_action_space", None) or env.action_space
        low, high = float(np.min(space.low)), float(np.max(space.high))
        if low == -1.0 and high == 1.0:
            return cls(*T_O_RANGE, True)
        return cls(low, high, False)

    def to_env(self, t_o) -> np.ndarray:
        t = np.clip(np.asarray(t_o, dtype=np.float64), self.low, self.high)
        if self.normalized:
            t = 2.0 * (t - self.low) / (self.high - self.low) - 1.0
        return t.astype(np.float32)

    def to_seconds(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if self.normalized:
            a = self.low + (np.clip(a, -1.0, 1.0) + 1.0) / 2.0 * (self.high - self.low)
        return np.clip(a, self.low, self.high)

    def to_dict(self) -> dict:
        return {"low": self.low, "high": self.high, "normalized": self.normalized}


class Agent(ABC):
    """Abstract base of every agent (see the module docstring)."""

    name: ClassVar[str] = ""

    @abstractmethod
    def learn(self, env, steps: int, callback: Callback | None = None) -> Agent:
        """Train for ``steps`` more steps (episodes for the episodic agents, env steps for SB3);
        calls may be repeated and continue where the last one stopped."""

    @abstractmethod
    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """``(action, state)`` as stable-baselines3: batched when ``obs`` is, ``state`` passed through."""

    @abstractmethod
    def save(self, path: str | os.PathLike) -> None:
        """Write the agent to ``path``."""

    @classmethod
    @abstractmethod
    def load(cls, path: str | os.PathLike) -> Agent:
        """Read an agent written by :meth:`save`; ``ValueError`` for a wrong kind or a corrupted file."""

    @property
    @abstractmethod
    def num_steps(self) -> int:
        """Steps learned so far (episodes for the episodic agents)."""


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def read_agent_json(path: str | os.PathLike) -> dict:
    """The parsed JSON of an agent file, checked for this package's format; ``ValueError`` otherwise."""
    data = read_json(path, "agent file")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not an agent file of {FORMAT} (missing or wrong 'format' field)")
    if data.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: agent file version {data.get('version')!r}, this code reads {FORMAT_VERSION}")
    for key in ("kind", "hyperparams", "state"):
        if key not in data:
            raise ValueError(f"{path}: agent file has no {key!r} field")
    return data


class Standardizer:
    """Feature standardisation ``(obs - mean) / std`` (features with ``std == 0`` read 0), fitted on
    observations of ``env.reset()`` before learning (resets draw scenarios; they fly nothing)."""

    def __init__(self, mean=None, std=None):
        self.mean = None if mean is None else np.asarray(mean, float)
        self.std = None if std is None else np.asarray(std, float)

    @property
    def fitted(self) -> bool:
        return self.mean is not None

    def fit(self, obs: np.ndarray) -> None:
        """Mean and standard deviation of an ``(n, d)`` batch of observations."""
        self.mean, self.std = obs.mean(axis=0), obs.std(axis=0)

    def fit_env(self, env, n: int) -> None:
        self.fit(np.array([np.asarray(env.reset()[0], float).reshape(-1) for _ in range(max(int(n), 2))]))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``(n, d)`` standardized features of an ``(n, d)`` batch."""
        scale = np.where(self.std > 1e-9, self.std, np.inf)
        return (obs - self.mean) / scale

    def to_dict(self) -> dict:
        return {"mean": _jsonable(self.mean), "std": _jsonable(self.std)}

    @classmethod
    def from_dict(cls, data: dict) -> Standardizer:
        """The inverse of :meth:`to_dict` (unfitted when ``mean`` is null), checked finite."""
        if data["mean"] is None:
            return cls()
        mean = state_array("standardizer.mean", data["mean"])
        return cls(mean, state_array("standardizer.std", data["std"], mean.shape, nonnegative=True))


class EpisodicAgent(Agent):
    """The bandit and policy-search agents: one ``t_o`` per episode, JSON save/load.

    Subclasses implement ``_explore(obs) -> (t_o_seconds, aux)`` (aux: JSON-able, e.g. the arm),
    ``_observe(obs, t_o, aux, ret)`` (``t_o`` as drawn by ``_explore``; the env flies it clipped into
    its range), ``_greedy(obs_batch) -> t_o (n,)`` and optionally ``_sample``
    (``deterministic=False``), plus ``_get_state``/``_set_state`` for the learned statistics.
    Hyperparameters are the constructor's keyword arguments (``seed`` among them).
    """

    contextual: ClassVar[bool] = False

    def __init__(self, seed: int | None = None):
        self.seed = check_seed(seed)
        self.rng = np.random.default_rng(self.seed)
        self.action_map = ActionMap()
        self.obs_dim: int | None = None
        self._num_steps = 0

    # ------------------------------------------------------------------ subclass hooks
    def hyperparams(self) -> dict:
        return dict(self._hyperparams)

    def _bind(self, env) -> None:
        """First learn: read the action map and observation size; subclasses extend (allocate)."""
        self.action_map = ActionMap.from_env(env)
        shape = getattr(env.observation_space, "shape", None)
        self.obs_dim = int(np.prod(shape)) if shape else None

    @abstractmethod
    def _explore(self, obs: np.ndarray) -> tuple[float, Any]: ...

    @abstractmethod
    def _observe(self, obs: np.ndarray, t_o: float, aux: Any, ret: float) -> None: ...

    @abstractmethod
    def _greedy(self, obs: np.ndarray) -> np.ndarray: ...

    def _sample(self, obs: np.ndarray) -> np.ndarray:
        return np.array([self._explore(o)[0] for o in obs])

    @abstractmethod
    def _get_state(self) -> dict: ...

    @abstractmethod
    def _set_state(self, state: dict) -> None: ...

    @property
    def num_steps(self) -> int:
        return self._num_steps

    # ------------------------------------------------------------------ the interface
    def learn(self, env, steps: int, callback: Callback | None = None) -> EpisodicAgent:
        if hasattr(env, "num_envs"):
            raise ValueError(f"{self.name}: learns on a single gymnasium env, not a vector env (n_envs=1)")
        if self._num_steps == 0 and not self._bound:
            self._bind(env)
            self._bound = True
        for _ in range(int(steps)):
            obs, _ = env.reset()
            obs = np.asarray(obs, dtype=np.float64).reshape(-1)
            sample, aux = self._explore(obs)
            t_o = float(np.clip(sample, self.action_map.low, self.action_map.high))
            action = self.action_map.to_env([t_o])
            ret, info = 0.0, {}
            while True:
                _, r, terminated, truncated, info = env.step(action)
                ret += float(r)
                if terminated or truncated:
                    break
            # The agent learns from its own draw: refitting a Gaussian to values clipped at a bound
            # would drag its mean away from that bound even when the bound is the best t_o.
            self._observe(obs, float(sample), aux, ret)
            self._num_steps += 1
            if callback is not None:
                callback({"step": self._num_steps, "reward": ret, "flight_time": info.get("flight_time"),
                          "t_o": float(info.get("t_o", t_o))})
        return self

    _bound = False

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        o = np.asarray(obs, dtype=np.float64)
        single = o.ndim <= 1
        batch = o.reshape(1, -1) if single else o.reshape(o.shape[0], -1)
        t_o = self._greedy(batch) if deterministic else self._sample(batch)
        action = self.action_map.to_env(np.asarray(t_o, float).reshape(-1, 1))
        return (action[0] if single else action), state

    def save(self, path: str | os.PathLike) -> None:
        data = {"format": FORMAT, "version": FORMAT_VERSION, "kind": self.name,
                "hyperparams": _jsonable(self.hyperparams()),
                "state": _jsonable({"num_steps": self._num_steps, "bound": self._bound, "obs_dim": self.obs_dim,
                                    "action_map": self.action_map.to_dict(),
                                    "rng": self.rng.bit_generator.state, **self._get_state()})}
        atomic_write_text(path, json.dumps(data, allow_nan=False))

    @classmethod
    def load(cls, path: str | os.PathLike) -> EpisodicAgent:
        data = read_agent_json(path)
        if cls.name and data["kind"] != cls.name:
            raise ValueError(f"{path}: holds a {data['kind']!r} agent, not {cls.name!r}")
        if not cls.name:
            raise TypeError("EpisodicAgent.load: a saved agent of any kind loads through agents.load_agent")
        if not isinstance(data["hyperparams"], dict) or not isinstance(data["state"], dict):
            raise ValueError(f"{path}: corrupted {cls.name!r} agent file (hyperparams and state must be objects)")
        try:
            agent = cls(**data["hyperparams"])
            st = data["state"]
            agent._num_steps = check_int("num_steps", st["num_steps"])
            agent._bound = bool(st["bound"])
            agent.obs_dim = st["obs_dim"]
            agent.action_map = ActionMap(**st["action_map"])
            agent.rng.bit_generator.state = st["rng"]
            agent._set_state(st)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: corrupted {cls.name!r} agent file ({type(e).__name__}: {e})") from e
        return agent


def state_array(name: str, value: Any, shape: tuple[int, ...] | None = None, nonnegative: bool = False) -> np.ndarray:
    """A learned statistic read back from a file: finite numbers (``>= 0`` with ``nonnegative``) of
    ``shape``; ``ValueError`` naming the statistic otherwise (a NaN count must not steer an agent)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"state {name} must hold numbers, got {quoted(value)}") from None
    if shape is not None and a.shape != shape:
        raise ValueError(f"state {name} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"state {name} has non-finite values")
    if nonnegative and (a < 0).any():
        raise ValueError(f"state {name} has negative values")
    return a


def _interval(low: float, high: float, low_open: bool, high_open: bool) -> str:
    return f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def check_number(name: str, value: Any, low: float = -math.inf, high: float = math.inf, low_open: bool = False,
                 high_open: bool = False) -> float:
    """``value`` as a float when it is a finite real number (not a bool or a string) in the interval
    from ``low`` to ``high`` (open ends as flagged); else ``ValueError`` naming the hyperparameter."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {type(value).__name__} {quoted(value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float range
        v = math.inf
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {quoted(value)}")
    if v < low or v > high or (low_open and v == low) or (high_open and v == high):
        raise ValueError(f"{name} must be in {_interval(low, high, low_open, high_open)}, got {quoted(value)}")
    return v


def check_int(name: str, value: Any, low: int = 0, high: float = math.inf) -> int:
    """``value`` when it is an integer (not a bool, not a float) in ``[low, high]``; else ``ValueError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {type(value).__name__} {quoted(value)}")
    if not low <= value <= high:
        raise ValueError(f"{name} must be an integer in {_interval(low, high, False, False)}, "
                         f"got {quoted(value)}")
    return int(value)


def check_seed(value: Any) -> int | None:
    """A seed: ``None`` or an integer >= 0."""
    return None if value is None else check_int("seed", value)

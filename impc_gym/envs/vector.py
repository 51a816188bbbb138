"""Native vector envs: ``gymnasium.make_vec(ENV_ID, num_envs=N)`` of every impc_gym id.

Registered as each id's ``vector_entry_point``, so ``make_vec`` without ``vectorization_mode`` (or
with ``"vector_entry_point"``) returns one. They declare and implement gymnasium's same-step
autoreset: the one-step episodes of ``FlightTime-v0`` never give a reset step of reward 0, which
gymnasium's default next-step autoreset (``SyncVectorEnv`` / ``AsyncVectorEnv``) would.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate
from gymnasium.wrappers import TimeLimit

from impc_gym.envs.adaptive import FlightTimeAdaptiveEnv, FlightTimeAdaptiveNormalizedEnv
from impc_gym.envs.base import TimeParameterEnv
from impc_gym.envs.flight_time import FlightTimeEnv, FlightTimeNormalizedEnv
from impc_gym.simulation.batch import fly


class TimeParameterVectorEnv(VectorEnv):
    """``num_envs`` lanes of one impc_gym env, stepped together, with same-step autoreset.

    ``metadata["autoreset_mode"]`` is ``AutoresetMode.SAME_STEP``: a step returns, per lane, the
    reward, ``terminated`` and ``truncated`` of the step just flown; for a lane whose episode ended
    in it (every lane, every step, on ``FlightTime-v0``), the observation is already the next
    episode's (the lane is reset within the step), and ``infos["final_obs"]`` / ``infos["final_info"]``
    (masked by ``infos["_final_obs"]`` / ``infos["_final_info"]``) hold the ended episode's last
    observation and info; the other keys of ``infos`` are the reset's info for those lanes. This is
    what ``SyncVectorEnv(..., autoreset_mode=AutoresetMode.SAME_STEP)`` returns, and what
    stable-baselines3's VecEnvs do.

    **Seeds**: ``reset(seed=s)`` resets lane ``i`` with seed ``s + i`` (a list seeds lane by lane, as
    gymnasium's vector envs do); the lanes' later resets are unseeded and continue each lane's own
    random stream. So lane ``i`` flies exactly the flights of a plain ``gymnasium.make`` env reset with
    ``seed=s + i`` and then reset without a seed after each episode: bit-identical rewards and infos.

    Each lane is a plain env (:attr:`lane_class`) in this process; :meth:`_fly_lanes` is all the
    flying a step does, so that an engine flying the lanes at once can take its place.

    Args:
        num_envs: the number of lanes, >= 1.
        max_episode_steps: the id's step limit (``gymnasium.wrappers.TimeLimit`` on each lane, as
            ``gymnasium.make`` applies it), or ``None``.
        **kwargs: the env's keyword arguments, the same for every lane.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}
    lane_class: type[TimeParameterEnv]
    """The env class of the lanes."""

    def __init__(self, num_envs: int, max_episode_steps: int | None = None, **kwargs: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.lanes = [self.lane_class(**kwargs) for _ in range(self.num_envs)]
        self._limited = [TimeLimit(lane, max_episode_steps) if max_episode_steps else lane for lane in self.lanes]
        first = self.lanes[0]
        self.single_observation_space, self.single_action_space = first.observation_space, first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._observations = create_empty_array(self.single_observation_space, self.num_envs)
        self._needs_reset = np.ones(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every lane: lane ``i`` with ``seed + i`` (or ``seed[i]``), each with ``options``
        (``{"scenario": {...}}`` flies that scenario in every lane)."""
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: {len(seeds)} seeds for num_envs={self.num_envs}")
        super().reset(seed=seeds[0])
        infos: dict[str, Any] = {}
        observations = []
        for i, (lane, lane_seed) in enumerate(zip(self._limited, seeds)):
            obs, info = lane.reset(seed=lane_seed, options=options)
            observations.append(obs)
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, observations, self._observations)
        self._needs_reset[:] = False
        return self._observations.copy(), infos

    def step(self, actions):
        """Fly one step in every lane and reset the lanes whose episode ended (class docstring)."""
        if self._needs_reset.any():
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions of shape {actions.shape}: expected ({self.num_envs}, ...), one row per lane "
                             f"(the action space is {self.action_space})")
        observations, rewards, terminations, truncations, lane_infos = self._fly_lanes(actions)
        infos: dict[str, Any] = {}
        for i, info in enumerate(lane_infos):
            if terminations[i] or truncations[i]:
                infos = self._add_info(infos, {"final_obs": observations[i], "final_info": info}, i)
                observations[i], info = self._limited[i].reset()
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, observations, self._observations)
        return self._observations.copy(), rewards, terminations, truncations, infos

    def _fly_lanes(self, actions: np.ndarray) -> tuple[list, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Step every lane with its row of ``actions``: ``(observations, rewards, terminations,
        truncations, infos)``, a list of per-lane observations, three ``(num_envs,)`` arrays and a list
        of per-lane infos, exactly what each lane's ``step`` returns."""
        results = [lane.step(action) for lane, action in zip(self._limited, iterate(self.action_space, actions))]
        observations, rewards, terminations, truncations, infos = zip(*results)
        return (list(observations), np.array(rewards, dtype=np.float64), np.array(terminations, dtype=bool),
                np.array(truncations, dtype=bool), list(infos))

    def close_extras(self, **kwargs: Any) -> None:
        for lane in self.lanes:
            lane.close()


class FlightTimeVectorEnv(TimeParameterVectorEnv):
    """``make_vec("impc_gym/FlightTime-v0", num_envs=N)``: N :class:`FlightTimeEnv` lanes (see
    :class:`TimeParameterVectorEnv`), whose flights are flown together: one compiled call per control
    step for every lane (:func:`impc_gym.simulation.batch.fly`, on ``threads`` OpenMP threads), each lane's
    flight bit-identical to the plain env's. Lanes the batch cannot fly together (another controller
    family, a measured target) are flown one by one, with the same results.

    Args:
        num_envs: the number of lanes, >= 1.
        max_episode_steps: as :class:`TimeParameterVectorEnv`.
        threads: threads of each batched call, >= 1 (default: the cores this process may use, at
            most ``num_envs``).
        **kwargs: the env's keyword arguments, the same for every lane.
    """

    lane_class = FlightTimeEnv

    def __init__(self, num_envs: int, max_episode_steps: int | None = None, threads: int | None = None,
                 **kwargs: Any):
        super().__init__(num_envs, max_episode_steps, **kwargs)
        if threads is None:
            threads = min(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1,
                          self.num_envs)
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
        self.threads = int(threads)

    def _fly_lanes(self, actions: np.ndarray) -> tuple[list, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        if any(limited is not lane for limited, lane in zip(self._limited, self.lanes)):
            return super()._fly_lanes(actions)
        pending = [lane.flight_for(action) for lane, action in zip(self.lanes, iterate(self.action_space, actions))]
        logs = fly([p.scenario for p in pending], [p.controller for p in pending], self.lanes[0].sim_config,
                   threads=self.threads)
        observations, rewards, terminations, truncations, infos = zip(
            *(lane.outcome(log, p) for lane, log, p in zip(self.lanes, logs, pending)))
        return (list(observations), np.array(rewards, dtype=np.float64), np.array(terminations, dtype=bool),
                np.array(truncations, dtype=bool), list(infos))


class FlightTimeNormalizedVectorEnv(FlightTimeVectorEnv):
    """``make_vec("impc_gym/FlightTimeNormalized-v0", num_envs=N)``: N :class:`FlightTimeNormalizedEnv` lanes,
    flown together as :class:`FlightTimeVectorEnv`'s."""

    lane_class = FlightTimeNormalizedEnv


class FlightTimeAdaptiveVectorEnv(TimeParameterVectorEnv):
    """``make_vec("impc_gym/FlightTimeAdaptive-v0", num_envs=N)``: N :class:`FlightTimeAdaptiveEnv` lanes."""

    lane_class = FlightTimeAdaptiveEnv


class FlightTimeAdaptiveNormalizedVectorEnv(TimeParameterVectorEnv):
    """``make_vec("impc_gym/FlightTimeAdaptiveNormalized-v0", num_envs=N)``: N
    :class:`FlightTimeAdaptiveNormalizedEnv` lanes."""

    lane_class = FlightTimeAdaptiveNormalizedEnv

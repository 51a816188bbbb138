"""The evaluation's worker: every flight of one scenario, in a process of a pool or of Ray.

A ``test`` task flies each one-shot policy at its ``t_o``, each adaptive policy through
``FlightTimeAdaptive-v0``, the shared-weights baselines (``lqr``, ``mpc``, ``nmpc``), the tuned
protocol's baselines, the IMPC at every fixed ``t_o``, the oracle's sweep and the time-optimal bound;
a ``tune`` task flies the fixed ``t_o`` grid only (the tuning set of the best fixed ``t_o``).
Controllers are built once per process and reset by every flight, so the rows depend neither on the
backend, nor on the number of workers, nor on the order of the tasks. A failing flight is a row with
its ``error``, never an abort.
"""

from __future__ import annotations

import dataclasses
import json
import os
import traceback
from typing import Any

import numpy as np

from agents.base import EpisodicAgent
from agents.foreign import load_policy
from impc_gym.bound import time_optimal_bound
from impc_gym.controllers import make_controller
from impc_gym.envs.adaptive import FlightTimeAdaptiveEnv
from impc_gym.envs.base import CONTROLLER_FAMILIES, resolve_settings
from impc_gym.experiments.baselines import PROTOCOLS
from impc_gym.rewards import flight_measures, needs_full_flight, reward_value
from impc_gym.simulation import SimConfig, run_flight
from impc_gym.utils.files import strict_json

BASELINES = ("lqr", "mpc", "nmpc")
TUNED = "tuned"

# Per-process caches of the worker: controllers keyed by their settings, adaptive policies by model and settings.
_WORKER: dict[Any, dict] = {}


def _controllers(settings: dict) -> dict:
    """LQR, MPC, NMPC and the IMPC, built once per process. ``settings``: ``{"controller": the env's
    controller family, "fields": its settings (a dict of fields)}``; the family's own controllers fly
    those settings, the other family's fly their defaults."""
    key = json.dumps(settings, sort_keys=True)
    if key not in _WORKER:
        family, fields = settings["controller"], settings["fields"]
        own = resolve_settings(fields, family)
        cascade, nmpc = (own, None) if family == "cascade" else (None, own)
        _WORKER[key] = {name: make_controller(name, settings=cascade) for name in ("lqr", "mpc")}
        _WORKER[key]["nmpc"] = make_controller("nmpc", settings=nmpc)
        _WORKER[key]["impc"] = make_controller(CONTROLLER_FAMILIES[family], settings=own)
    return _WORKER[key]


def env_reward(log, crash_distance: float, reward: str = "flight_time") -> float:
    """The env's reward ``reward`` (:data:`impc_gym.rewards.REWARDS`) of a flight log."""
    return float(reward_value(reward, flight_measures(log), crash_distance))


def flight_row(index: int, method: str, t_o, log=None, crash_distance: float = 50.0, error: str | None = None,
               reward: str = "flight_time") -> dict:
    """A row of the evaluation: one method's flight of scenario ``index``, or without ``log`` an empty
    row (a failed flight, with its ``error``), so that every row has the same fields.

    Args:
        index: the scenario's index in the evaluation set.
        method: the row's method (``policy:NAME``, ``mpc``, ``impc@T``, ...).
        t_o: the ``t_o`` flown (``None`` for controllers without one).
        log: the flight's :class:`~impc_gym.simulation.FlightLog`.
        crash_distance: of the reward (:func:`impc_gym.rewards.reward_value`).
        error: what went wrong, if anything.
        reward: the reward's name.
    """
    if log is None:
        return {"scenario": index, "method": method, "t_o": t_o, "flight_time": None, "settling_time": None,
                "duration": None, "reached": False,
                "crashed": False, "total_error": None, "min_error": None, "final_distance": None, "reward": None,
                "error": error}
    m = log.metrics
    return {"scenario": index, "method": method, "t_o": None if t_o is None else float(t_o),
            "flight_time": m["flight_time"], "settling_time": m["settling_time"], "duration": log.scenario.duration,
            "reached": bool(m["reached"]), "crashed": bool(log.crashed),
            "total_error": [float(v) for v in m["total_error"]], "min_error": [float(v) for v in m["min_error"]],
            "final_distance": float(m["final_distance"]), "reward": env_reward(log, crash_distance, reward), "error": error}


def _fly(index, method, name, scenario, t_o, config, settings, reward="flight_time") -> dict:
    try:
        ctrl = _controllers(settings)[name]
        if t_o is not None:
            ctrl.t_o = float(t_o)
        log = run_flight(scenario, ctrl, config)
        return flight_row(index, method, t_o, log, config.crash_distance, reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return flight_row(index, method, t_o, error=f"{type(e).__name__}: {e}")


def _fly_baseline(index, role: str, baseline: dict, scenario, config, reward="flight_time") -> dict:
    """One flight of the tuned protocol's baseline ``role``; ``baseline`` is :func:`tuned_baselines`'
    entry of it (the controller and its settings' fields), built once per process; the row's method is
    ``<role>:tuned``."""
    method = f"{role}:{TUNED}"
    try:
        key = ("baseline", json.dumps(baseline, sort_keys=True))
        if key not in _WORKER:
            settings = resolve_settings(baseline["fields"], baseline["family"])
            _WORKER[key] = {"controller": make_controller(baseline["controller"], settings=settings)}
        controller = _WORKER[key]["controller"]
        t_o = baseline["fields"]["t_o"] if baseline["controller"].endswith("impc") else None
        log = run_flight(scenario, controller, config)
        return flight_row(index, method, t_o, log, config.crash_distance, reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return flight_row(index, method, None, error=f"{type(e).__name__}: {e}")


def tuned_baselines() -> dict[str, dict]:
    """The tuned protocol's baselines as task data: ``{role: {"controller", "family", "fields"}}``, so a
    task's key (and an evaluation's ``--resume``) changes with the shipped presets."""
    return {role: {"controller": b.controller, "family": "nmpc" if b.family == "nmpc" else "cascade",
                   "fields": json.loads(strict_json(dataclasses.asdict(b.settings)))}
            for role, b in PROTOCOLS[TUNED].items()}


def _adaptive_policy(model_path: str, settings: dict, reward: str = "flight_time", target_estimate: bool = False):
    """``(agent, FlightTimeAdaptive-v0 env)`` for an adaptive run, built once per process and version
    of the model file (a model rewritten in place is loaded again); ``target_estimate`` as the run
    was trained with (the env's observation rows)."""
    stat = os.stat(model_path) if os.path.isfile(model_path) else None
    version = None if stat is None else (stat.st_ino, stat.st_size, stat.st_mtime_ns)
    key = ("adaptive", model_path, version, json.dumps(settings, sort_keys=True), reward, target_estimate)
    if key not in _WORKER:
        agent = load_policy(model_path)
        am = agent.action_map
        env = FlightTimeAdaptiveEnv(normalize_action=am.normalized, t_o_range=(am.low, am.high),
                                    controller=settings["controller"], controller_settings=settings["fields"] or None,
                                    reward=reward, target_estimate=target_estimate)
        _WORKER[key] = {"agent": agent, "env": env}
    return _WORKER[key]["agent"], _WORKER[key]["env"]


def _fly_adaptive(index, method, model_path, scenario, settings, reward="flight_time", target_estimate=False) -> dict:
    """One flight of a ``FlightTimeAdaptive-v0`` policy, acting as in training: SB3 policies choose at
    every decision, episodic agents once at reset (held). The row's ``t_o`` is the mean of the choices;
    the env stops the flight at the first reach, so its total errors cover that part only."""
    try:
        agent, env = _adaptive_policy(model_path, settings, reward, target_estimate)
        obs, _ = env.reset(options={"scenario": scenario})
        action = None
        chosen = []
        while True:
            if action is None or not isinstance(agent, EpisodicAgent):
                action = agent.predict(obs, deterministic=True)[0]
            obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float64).reshape(-1))
            chosen.append(info["t_o"])
            if terminated or truncated:
                break
        return flight_row(index, method, float(np.mean(chosen)), env.flight.log(), env.sim_config.crash_distance,
                    reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return flight_row(index, method, None, error=f"{type(e).__name__}: {e}")


def fly_evaluation_task(task: dict) -> dict:
    """One scenario (the module docstring): ``{"kind": "test"|"tune", "index", "scenario", ...}`` ->
    ``{"kind", "index", "rows", "oracle_rewards"}`` (test) or ``{"kind", "index", "rewards"}`` (tune)."""
    index, scenario = task["index"], task["scenario"]
    settings = {"controller": task.get("controller", "cascade"), "fields": task["controller_settings"]}
    reward = task.get("reward", "flight_time")
    # the sweeps stop at the first crossing only when the reward ends there
    full, short = SimConfig(stop_at_reach=False), SimConfig(stop_at_reach=not needs_full_flight(reward))
    try:
        if task["kind"] == "tune":
            rewards = {}
            for t in task["fixed"]:
                r = _fly(index, f"impc@{t:g}", "impc", scenario, t, short, settings, reward)
                rewards[f"{t:g}"] = r["reward"]
            return {"kind": "tune", "index": index, "rewards": rewards}
        rows = []
        for name, t in task["policies"].items():
            rows.append(_fly(index, f"policy:{name}", "impc", scenario, t, full, settings, reward))
        for name, path in task.get("adaptive_policies", {}).items():
            rows.append(_fly_adaptive(index, f"policy:{name}", path, scenario, settings, reward,
                                      name in task.get("target_estimate_policies", ())))
        for b in BASELINES:
            rows.append(_fly(index, b, b, scenario, None, full, settings, reward))
        for role, baseline in task.get("tuned", {}).items():
            rows.append(_fly_baseline(index, role, baseline, scenario, full, reward))
        fixed = {}
        for t in task["fixed"]:
            r = _fly(index, f"impc@{t:g}", "impc", scenario, t, full, settings, reward)
            rows.append(r)
            fixed[round(float(t), 10)] = r
        curve = []
        for t in task["oracle_grid"]:
            r = fixed.get(round(t, 10)) or _fly(index, "oracle_sweep", "impc", scenario, t, short, settings, reward)
            curve.append(r["reward"])
        valid = [(rw, i) for i, rw in enumerate(curve) if rw is not None]
        if valid:
            best = max(rw for rw, _ in valid)
            t_best = task["oracle_grid"][min(i for rw, i in valid if rw == best)]
            r = fixed.get(round(t_best, 10)) or _fly(index, "oracle", "impc", scenario, t_best, full, settings, reward)
            rows.append({**r, "method": "oracle"})
        else:
            rows.append(flight_row(index, "oracle", None, error="every oracle flight failed"))
        if task["bound"]:
            rows.append(bound_row(index, scenario, task["bound_intervals"], task["bound_budget"], reward))
        return {"kind": "test", "index": index, "rows": rows, "oracle_rewards": curve}
    except Exception as e:
        return {"kind": task["kind"], "index": index, "rows": [flight_row(index, "task", None, error=f"{type(e).__name__}: {e}\n"
                                                                    + traceback.format_exc(limit=3))],
                "rewards": {}, "oracle_rewards": []}


def bound_row(index, scenario, intervals, budget, reward="flight_time") -> dict:
    row = flight_row(index, "bound", None)
    try:
        res = time_optimal_bound(scenario, "intercept", intervals=int(intervals), time_budget=float(budget))
        if res.success and res.flight_time is not None:
            # the bound is one of the first crossing; it has no settling time or error integral
            row.update(flight_time=float(res.flight_time), reached=True,
                       reward=-float(res.flight_time) if reward == "flight_time" else None)
        else:
            row["error"] = f"bound not solved: {res.status}"
    except Exception as e:
        row["error"] = f"{type(e).__name__}: {e}"
    return row



def failed_flights(result: dict) -> int:
    """How many flights of a task's result failed (an error row other than an unsolved bound, or a tuning
    flight without a reward): such a result is journalled but not reused by ``resume``, which flies it
    again (the failure may have been the machine's: a compile that broke, memory)."""
    rows = sum(bool(r.get("error")) and r.get("method") != "bound" for r in result.get("rows", []))
    return rows + sum(v is None for v in result.get("rewards", {}).values())


def lost_task(task: dict, error: BaseException) -> dict:
    """The result of a task whose worker died: one error row, so that its scenario counts as failed."""
    return {"kind": task["kind"], "index": task["index"], "rewards": {}, "oracle_rewards": [],
            "rows": [flight_row(task["index"], "task", None, error=f"{type(error).__name__}: {error}")]}


def reusable(result: dict) -> bool:
    """Whether a journalled result is reused by ``resume``: not when a flight of it failed."""
    return not failed_flights(result)

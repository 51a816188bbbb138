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
from impc_gym.controllers import flown_settings, make_controller
from impc_gym.core.rewards import needs_full_flight, reward_value
from impc_gym.envs.adaptive import FlightTimeAdaptiveEnv
from impc_gym.envs.config import CONTROLLER_FAMILIES, resolve_settings
from impc_gym.experiments.evaluation.baselines import PROTOCOLS
from impc_gym.simulation.batch import fly
from impc_gym.simulation.bound import time_optimal_bound
from impc_gym.simulation.flight import SimConfig, run_flight
from impc_gym.simulation.store import (
    canonical_json,
    controller_flight,
    flight_record,
    is_known,
    recall,
    scenario_sha256,
)
from impc_gym.utils.files import strict_json

BASELINES = ("lqr", "mpc", "nmpc")
TUNED = "tuned"

# Per-process caches of the worker: controllers keyed by their settings, adaptive policies by model and settings.
_WORKER: dict[Any, dict] = {}
# Records flown by fly_together for fly_recorded, by their scenario's hash and their flight's canonical
# JSON (each taken once; emptied after each task).
_BATCHED: dict[str, dict] = {}


def _controller_of(settings: dict, row: str) -> tuple[str, Any]:
    """The :func:`~impc_gym.controllers.make_controller` name and settings of the row's controller
    ``row`` (``"lqr"``, ``"mpc"``, ``"nmpc"`` or ``"impc"``). ``settings``: ``{"controller": the env's
    controller family, "fields": its settings (a dict of fields)}``; the family's own controllers fly
    those settings, the other family's fly their defaults (``None``)."""
    family, fields = settings["controller"], settings["fields"]
    key = ("settings", json.dumps(settings, sort_keys=True))
    if key not in _WORKER:
        _WORKER[key] = {"own": resolve_settings(fields, family)}
    own = _WORKER[key]["own"]
    if row == "impc":
        return CONTROLLER_FAMILIES[family], own
    return row, own if (family == "nmpc") == (row == "nmpc") else None


def _controller(name: str, settings) -> Any:
    """``make_controller(name, settings=settings)``, built once per process (and reset by every flight)."""
    key = ("controller", name, json.dumps(None if settings is None else dataclasses.asdict(settings), sort_keys=True))
    if key not in _WORKER:
        _WORKER[key] = {"controller": make_controller(name, settings=settings)}
    return _WORKER[key]["controller"]


def flight_row(index: int, method: str, t_o, record: dict | None = None, crash_distance: float = 50.0,
               error: str | None = None, reward: str = "flight_time") -> dict:
    """A row of the evaluation: one method's flight of scenario ``index``, or without ``record`` an
    empty row (a failed flight, with its ``error``), so that every row has the same fields.

    Args:
        index: the scenario's index in the evaluation set.
        method: the row's method (``policy:NAME``, ``mpc``, ``impc@T``, ...).
        t_o: the ``t_o`` flown (``None`` for controllers without one).
        record: the flight's :func:`~impc_gym.simulation.store.flight_record` (flown or stored).
        crash_distance: of the reward (:func:`impc_gym.core.rewards.reward_value`).
        error: what went wrong, if anything.
        reward: the reward's name.
    """
    if record is None:
        return {"scenario": index, "method": method, "t_o": t_o, "flight_time": None, "settling_time": None,
                "duration": None, "reached": False,
                "crashed": False, "total_error": None, "min_error": None, "final_distance": None, "reward": None,
                "error": error}
    m, measures = record["summary"], record["measures"]
    return {"scenario": index, "method": method, "t_o": None if t_o is None else float(t_o),
            "flight_time": m["flight_time"], "settling_time": m["settling_time"], "duration": measures["duration"],
            "reached": bool(m["reached"]), "crashed": bool(m["crashed"]),
            "total_error": [float(v) for v in m["total_error"]], "min_error": [float(v) for v in m["min_error"]],
            "final_distance": float(m["final_distance"]),
            "reward": float(reward_value(reward, measures, crash_distance)), "error": error}


def fly_together(scenario: dict, name: str, settings, flights: list[tuple[float, SimConfig]]) -> None:
    """Fly the ``(t_o, config)`` flights of ``make_controller(name, settings=settings)`` on ``scenario``
    that the flight store does not hold all at once (:func:`impc_gym.simulation.batch.fly`: one compiled call per
    control step for all of them, each lane the very flight :func:`fly_recorded` would fly), and
    leave their records for :func:`fly_recorded`, which then flies none of them again.

    Args:
        scenario: the scenario dict flown.
        name: the :func:`~impc_gym.controllers.make_controller` name.
        settings: its settings.
        flights: the ``t_o`` and closed-loop settings of each flight.
    """
    wanted: dict[SimConfig, dict[tuple[str, str], float]] = {}
    scenario_sha = scenario_sha256(scenario)
    for t_o, config in flights:
        flight = controller_flight(name, settings, t_o, config)
        key = (scenario_sha, canonical_json(flight))
        if key not in _BATCHED and not is_known(scenario, flight):
            wanted.setdefault(config, {})[key] = t_o
    for config, lanes in wanted.items():
        controllers = [make_controller(name, t_o, settings=settings) for t_o in lanes.values()]
        try:
            logs = fly([scenario] * len(controllers), controllers, config)
        except Exception:  # noqa: BLE001  (each flight is then flown alone, and its failure is its row)
            continue
        for key, log, controller in zip(lanes, logs, controllers):
            _BATCHED[key] = flight_record(log, controller.params.u_hover)


def fly_recorded(scenario: dict, name: str, settings, t_o: float | None, config: SimConfig) -> dict:
    """The record of ``make_controller(name, settings=settings)`` flying ``scenario`` at ``t_o``
    (``None``: the settings') with ``config``: from the flight store
    (:func:`~impc_gym.simulation.store.recall`, no controller built), from :func:`fly_together`, or flown
    by this process's controller."""
    flight = controller_flight(name, settings, t_o, config)

    def fly() -> dict:
        # Only a task that flew some flights together hashes its scenario here.
        batched = _BATCHED.pop((scenario_sha256(scenario), canonical_json(flight)), None) if _BATCHED else None
        if batched is not None:
            return batched
        controller = _controller(name, settings)
        if controller.t_o is not None:  # an IMPC: this flight's t_o, whatever its last flight flew
            controller.t_o = flown_settings(name, settings, t_o).t_o
        return flight_record(run_flight(scenario, controller, config), controller.params.u_hover)

    return recall(scenario, flight, fly)


def _fly(index, method, row, scenario, t_o, config, settings, reward="flight_time") -> dict:
    try:
        record = fly_recorded(scenario, *_controller_of(settings, row), t_o, config)
        return flight_row(index, method, t_o, record, config.crash_distance, reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return flight_row(index, method, t_o, error=f"{type(e).__name__}: {e}")


def _fly_baseline(index, role: str, baseline: dict, scenario, config, reward="flight_time") -> dict:
    """One flight of the tuned protocol's baseline ``role``; ``baseline`` is :func:`tuned_baselines`'
    entry of it (the controller and its settings' fields); the row's method is ``<role>:tuned``."""
    method = f"{role}:{TUNED}"
    try:
        key = ("baseline", json.dumps(baseline, sort_keys=True))
        if key not in _WORKER:
            _WORKER[key] = {"settings": resolve_settings(baseline["fields"], baseline["family"])}
        t_o = baseline["fields"]["t_o"] if baseline["controller"].endswith("impc") else None
        record = fly_recorded(scenario, baseline["controller"], _WORKER[key]["settings"], None, config)
        return flight_row(index, method, t_o, record, config.crash_distance, reward=reward)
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
        log = env.flight.log()
        return flight_row(index, method, float(np.mean(chosen)), flight_record(log, env.controller.params.u_hover),
                          env.sim_config.crash_distance, reward=reward)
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
        impc = _controller_of(settings, "impc")
        if task["kind"] == "tune":
            fly_together(scenario, *impc, [(t, short) for t in task["fixed"]])
            rewards = {}
            for t in task["fixed"]:
                r = _fly(index, f"impc@{t:g}", "impc", scenario, t, short, settings, reward)
                rewards[f"{t:g}"] = r["reward"]
            return {"kind": "tune", "index": index, "rewards": rewards}
        fixed_t = {round(float(t), 10) for t in task["fixed"]}
        fly_together(scenario, *impc, [(t, full) for t in (*task["policies"].values(), *task["fixed"])]
                     + [(t, short) for t in task["oracle_grid"] if round(t, 10) not in fixed_t])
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
    finally:
        _BATCHED.clear()


class BoundNotSolved(Exception):
    """A bound solve that failed (not stored: the wall-time cap may have been the machine's)."""


def bound_row(index, scenario, intervals, budget, reward="flight_time") -> dict:
    """The ``bound`` row of scenario ``index``: the time-optimal intercept bound with ``intervals``
    shooting intervals and a wall-time cap of ``budget`` s, solved or taken from the flight store
    (a solved bound only)."""
    row = flight_row(index, "bound", None)

    def solve() -> dict:
        res = time_optimal_bound(scenario, "intercept", intervals=int(intervals), time_budget=float(budget))
        if not (res.success and res.flight_time is not None):
            raise BoundNotSolved(f"bound not solved: {res.status}")
        return {"bound": {"flight_time": float(res.flight_time)}}

    try:
        flight = {"bound": "intercept", "intervals": int(intervals), "time_budget": float(budget)}
        flight_time = recall(scenario, flight, solve)["bound"]["flight_time"]
        # the bound is one of the first crossing; it has no settling time or error integral
        row.update(flight_time=flight_time, reached=True, reward=-flight_time if reward == "flight_time" else None)
    except BoundNotSolved as e:
        row["error"] = str(e)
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

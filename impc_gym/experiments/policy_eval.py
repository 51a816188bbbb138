"""Evaluation of learned ``t_o`` policies against fixed baselines, an oracle and the bound.

:func:`evaluate_policies` flies, on exactly the same scenarios:

* each policy (a run directory of ``train.py``: ``model.json`` or ``model.zip``; or one trained
  elsewhere, :mod:`agents.foreign`: an rl-zoo3 folder, an SB3 zip, a callable): the observation is
  the one ``FlightTime-v0`` returns from ``reset(options={"scenario": ...})`` and the action is
  ``agent.predict(obs, deterministic=True)``, turned into ``t_o`` by the env's own
  ``t_o_from_action`` (clipping included), so the policy sees and acts exactly as in training. A
  run trained on ``FlightTimeAdaptive-v0`` (its ``config.yml`` says so) flies through that env
  instead, choosing ``t_o`` as it did in training (:func:`_fly_adaptive`); its reward is computed
  from its flight log like every other row's;
* ``lqr``, ``mpc`` (the cascade's) and ``nmpc`` (the full-state NMPC, :class:`~impc_gym.controllers.NMPController`;
  with the env config's ``controller: nmpc`` the IMPC rows below are its IMPC's, on its settings, and
  LQR and MPC keep the cascade's defaults);
* ``impc@T`` for each ``T`` of the fixed grid (default :data:`DEFAULT_T_O_GRID`);
* ``best_fixed``: the fixed ``t_o`` with the best mean reward on a separate *tuning set* (``random:N``
  scenarios: ``--tuning`` of them, default 50, from the tuning seed stream; for ``paper`` the paper's
  scenario itself), then flown on the evaluation scenarios (its rows copy the ``impc@T`` rows);
* ``contextual_fit`` (random tuning sets only): LinUCB's model, a per-arm ridge regression of the
  reward on the standardised ``FlightTime-v0`` observation (:data:`CONTEXTUAL_FIT`, the settings of
  ``hyperparams/linucb.yml``), fitted with *full information* on the tuning set (every fixed ``t_o``
  flown on every tuning scenario, :meth:`agents.bandits.LinUCB.fit_offline`), then its greedy
  choice flown on the evaluation scenarios (rows copied from ``impc@T``). It is the ceiling of
  what a linear contextual bandit can learn from that many scenarios: if it does not beat
  ``best_fixed``, no exploring agent of that class will;
* ``contextual_knn`` (random tuning sets only): the nonlinear counterpart, from the same sweep: per
  evaluation scenario the fixed ``t_o`` with the best mean reward over its ``k`` nearest tuning
  scenarios (:data:`CONTEXTUAL_KNN`; Euclidean distance between observations standardised on the
  tuning set). A local average that needs no model class: it finds any structure that is smooth in
  the features, given enough tuning scenarios;
* ``oracle``: per scenario the best ``t_o`` of a fine grid (0.5..10 step 0.1, merged with the fixed
  grid so that the oracle is never below any fixed ``t_o``), the ceiling of every one-shot policy;
  the sweep uses ``stop_at_reach=True`` (the reward needs only the flight time), the chosen ``t_o``
  is flown again in full for the error totals;
* ``bound``: the time-optimal intercept bound (:func:`impc_gym.bound.time_optimal_bound`) with a
  wall-time cap; a failed solve is a row with ``reached=False`` and an ``error``, never fatal.

Flights other than the oracle sweep run the whole scenario duration (``stop_at_reach=False``) so that
``total_error`` / ``min_error`` are over the whole flight; the flight time (first reach) is the same
either way. The reward is ``FlightTime-v0``'s ``reward`` of the env config (``flight_time`` by
default: ``-flight_time`` when reached, else :func:`impc_gym.rewards.unreached_reward`; a crash after
a reach does not change it), computed by :func:`impc_gym.rewards.reward_value` from each flight's
log; the tuning and oracle sweeps stop at the first reach only for ``flight_time``. The ``bound`` row
has a reward for ``flight_time`` only.

Seed streams (:mod:`impc_gym.seeding`). ``random:N`` with seed ``S`` draws from
``numpy.random.default_rng(SeedSequence(S, spawn_key=(TEST_STREAM,)))`` and the tuning set from
``SeedSequence(S, spawn_key=(TUNE_STREAM,))``; ``train.py``'s streams have other first spawn-key
words, so no evaluation scenario is drawn from a training stream, whatever the seeds.

Parallelism: scenarios are independent tasks of :func:`impc_gym.utils.parallel.map_tasks` (a process pool,
or Ray on this machine or a cluster) whose module-level worker :func:`_run_task` builds its
controllers once per process; every flight resets its controller, so the rows do not depend on the
backend, the number of workers or the order of the tasks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import time
import traceback
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from impc_gym import seeding
from impc_gym.baselines import COMPARISONS, METRICS, PROTOCOL_LABELS, PROTOCOLS, ROLE_LABELS, ROLES, flight_score
from impc_gym.controllers import make_controller
from impc_gym.controllers.settings import MPCSettings, preset_name
from impc_gym.envs.base import resolve_settings
from impc_gym.rewards import DEFAULT_REWARD
from impc_gym.scenarios import MAX_SCENARIOS
from impc_gym.schedule import DEFAULT_T_O_GRID, T_O_RANGE
from impc_gym.utils.files import (
    RowAppender,
    atomic_write_text,
    check_output,
    holds_output,
    parse_json,
    prepare_output,
    read_json,
    read_text,
    read_yaml,
    strict_json,
    truncate_to,
)
from impc_gym.utils.progress import progress_bar, save_figure

DEFAULT_ORACLE_STEP = 0.1
MAX_GRID_POINTS = 1000
"""Most ``t_o`` values of a grid (the oracle's, the fixed one, the landscape's): each is a flight per
scenario, and 1000 is a step of 0.0095 s over 0.5..10 s, finer than any reward can tell apart."""
DEFAULT_TUNING = 50
DEFAULT_BOUND_INTERVALS = 30
DEFAULT_BOUND_BUDGET = 4.0
TEST_STREAM = seeding.TEST
TUNE_STREAM = seeding.TUNE
N_BOOT = 9999
BASELINES = ("lqr", "mpc", "nmpc")
TUNED = "tuned"
TUNED_METHODS = tuple(f"{role}:{TUNED}" for role in ROLES)
"""The tuned protocol's baselines (:mod:`impc_gym.baselines`), flown on every evaluation scenario."""
CONTEXTUAL_FIT = {"ridge": 1.0, "reward_floor": -15.0}
CONTEXTUAL_KNN = {"k": 25}
CEILINGS = ("contextual_fit", "contextual_knn")


# ---------------------------------------------------------------------------------------------- scenarios
def random_scenarios(n: int, seed: int, stream: int = TEST_STREAM, sampler=None) -> list[dict]:
    """``n`` scenario dicts of ``sampler`` (a :class:`~impc_gym.scenarios.ScenarioSampler`, its
    defaults when ``None``) from the seed stream."""
    from impc_gym.scenarios import ScenarioSampler

    if not 0 <= n <= MAX_SCENARIOS:
        raise ValueError(f"{n} scenarios asked for; at most {MAX_SCENARIOS} are drawn at a time")
    rng = seeding.stream_rng(seed, stream)
    sampler = sampler or ScenarioSampler()
    return [sampler.sample(rng).to_dict() for _ in range(int(n))]


def load_scenarios(spec: str, seed: int, sampler=None) -> list[dict]:
    """``paper``, ``random:N`` or a JSON file (a list of scenario dicts, or ``{"scenarios": [...]}``)."""
    from impc_gym.scenarios import paper_scenario

    if spec == "paper":
        return [paper_scenario().to_dict()]
    if spec.startswith("random:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError as e:
            raise ValueError(f"--scenarios {spec!r}: expected random:N with an integer N") from e
        if not 1 <= n <= MAX_SCENARIOS:
            raise ValueError(f"--scenarios {spec!r}: N must be in [1, {MAX_SCENARIOS}]")
        return random_scenarios(n, seed, TEST_STREAM, sampler)
    if not Path(spec).is_file():
        raise ValueError(f"--scenarios {spec!r}: not 'paper', 'random:N' or an existing JSON file")
    return scenario_file(Path(spec))


def scenario_file(path: Path) -> list[dict]:
    """The scenario dicts of a JSON file (a list, or ``{"scenarios": [...]}``), each checked by
    :meth:`~impc_gym.scenarios.Scenario.from_dict`; errors name the file and the item."""
    from impc_gym.scenarios import Scenario

    data = read_json(path, "scenario file")
    if isinstance(data, dict) and "scenarios" in data:
        data = data["scenarios"]
    if not isinstance(data, list) or not data or len(data) > MAX_SCENARIOS:
        raise ValueError(f"{path}: expected a non-empty JSON list of at most {MAX_SCENARIOS} scenario dicts")
    out = []
    for i, d in enumerate(data):
        try:
            out.append(Scenario.from_dict(d).to_dict())
        except ValueError as e:
            raise ValueError(f"{path}: scenario [{i}]: {e}") from None
    return out


def tuning_scenarios(spec: str, seed: int, n: int, test: list[dict], sampler=None) -> tuple[list[dict], str]:
    if spec == "paper":
        return test, "the paper scenario itself"
    return (random_scenarios(n, seed, TUNE_STREAM, sampler),
            f"random:{n}, seed {seed}, stream TUNE_STREAM={TUNE_STREAM:#x}")


def resolve_env_config(run_dirs: list[str], env_kwargs: dict | None) -> dict:
    """The env keyword arguments to evaluate with: ``env_kwargs`` (``--env-config``) or, when ``None``,
    the ``env_kwargs`` the runs were trained with (their ``config.yml``). Runs trained with other
    env kwargs than the evaluation's raise ``ValueError``: their baselines would not be comparable."""
    # a policy whose files do not state its env config (an SB3 zip, a callable, a model without config.yml)
    # takes the evaluation's
    configs = {str(run): run_config(run) for run in run_dirs}
    trained = {run: cfg.get("env_kwargs") or {} for run, cfg in configs.items() if "env_kwargs" in cfg}
    chosen = env_kwargs if env_kwargs is not None else next(iter(trained.values()), {})
    differ = [run for run, kw in trained.items() if kw != chosen]
    if differ:
        raise ValueError(f"--policy {', '.join(differ)}: trained with env kwargs {[trained[r] for r in differ]}, "
                         f"not the evaluation's {chosen}; evaluate runs of one env config together "
                         f"(or pass the same --env-config)")
    return dict(chosen)


def grid_intervals(step: float, option: str, span: tuple[float, float] = T_O_RANGE) -> int:
    """The intervals of a ``t_o`` grid of ``step`` over ``span``; ``ValueError`` naming ``option`` when
    the step is not a positive number or the grid would have more than :data:`MAX_GRID_POINTS` points."""
    if isinstance(step, bool) or not (isinstance(step, numbers.Real) and math.isfinite(step) and step > 0):
        raise ValueError(f"{option} must be a number > 0 s, got {step!r}")
    count = (span[1] - span[0]) / step
    if not count < MAX_GRID_POINTS:
        raise ValueError(f"{option} {step:g}: more than {MAX_GRID_POINTS} points over {span[0]:g}..{span[1]:g} s; "
                         f"the step must be at least {(span[1] - span[0]) / (MAX_GRID_POINTS - 1):.4g} s")
    return int(math.floor(count + 1e-9))


def oracle_grid(step: float, fixed: tuple[float, ...] | list[float]) -> list[float]:
    """The oracle's ``t_o`` grid: :data:`T_O_RANGE` in steps of ``step`` with the ``fixed`` grid added."""
    lo, hi = T_O_RANGE
    n = grid_intervals(step, "--oracle-step")
    grid = {round(lo + i * step, 10) for i in range(n + 1)} | {round(float(t), 10) for t in fixed}
    return sorted(grid)


# ---------------------------------------------------------------------------------------------- policies
def find_model(run_dir: str | os.PathLike) -> Path | str:
    """The model of a ``--policy``: a ``train.py`` run's ``model.json`` / ``model.zip`` (or the file
    named), an rl-zoo3 folder's zip, an SB3 zip, or a ``module:NAME`` spec as given
    (:func:`agents.foreign.foreign_model`)."""
    from agents.foreign import foreign_model

    foreign = foreign_model(run_dir)
    if foreign is not None:
        return foreign
    run = Path(run_dir)
    if run.is_file():
        return run
    for name in ("model.json", "model.zip"):
        if (run / name).is_file():
            return run / name
    raise ValueError(f"--policy {run_dir}: no model.json or model.zip in it")


ADAPTIVE_ENV = "impc_gym/FlightTimeAdaptive-v0"


def run_config(run_dir: str | os.PathLike) -> dict:
    """The resolved configuration ``train.py`` wrote beside the run's model (``{}`` when there is none),
    or for a policy from elsewhere its env id, action map and, where its files state them, env kwargs
    (:func:`agents.foreign.foreign_config`); a run's ``config.yml`` is checked as ``train.py`` checks it
    (:func:`impc_gym.train.check_config`): one that ``train.py --resume`` would refuse is refused here too."""
    from agents.foreign import foreign_config
    from impc_gym.train import check_config

    model = find_model(run_dir)
    foreign = foreign_config(model)
    if foreign is not None:
        return foreign
    cfg_path = model.parent / "config.yml"
    if not cfg_path.is_file():
        return {}
    return check_config(read_yaml(cfg_path, "run configuration"), str(cfg_path))


def content_hash(value: Any) -> str:
    """The SHA-256 of a file's bytes (``value`` a :class:`~pathlib.Path`) or of a JSON value: what a
    resumed evaluation compares, so that a retrained policy or a changed configuration is flown again."""
    data = value.read_bytes() if isinstance(value, Path) else json.dumps(value, sort_keys=True).encode()
    return hashlib.sha256(data).hexdigest()


def run_env_id(run_dir: str | os.PathLike) -> str:
    """The env id a run was trained on (``FlightTime-v0`` when its configuration does not say)."""
    return run_config(run_dir).get("env", "impc_gym/FlightTime-v0")


def policy_names(run_dirs: list[str]) -> list[str]:
    """One name per run: its directory's name (or the model file's directory; an SB3 zip's own name,
    a ``module:NAME`` spec's ``NAME``), primed when repeated."""
    from agents.foreign import is_callable_spec
    from agents.sb3_zip import is_sb3_zip

    names: list[str] = []
    for run in run_dirs:
        if is_callable_spec(run):
            name = str(run).rsplit(":", 1)[1]
        elif Path(run).is_dir() or is_sb3_zip(run):
            name = Path(run).stem
        else:
            name = Path(run).parent.name
        while name in names:
            name += "'"
        names.append(name)
    return names


def policy_t_os(runs: dict[str, str], scenarios: list[dict]) -> dict[str, list[float]]:
    """``{policy name: [t_o per scenario]}`` for ``{policy name: run dir}`` of ``FlightTime-v0`` runs,
    with that env's observation and action handling."""
    from agents.foreign import load_policy
    from impc_gym.envs.flight_time import FlightTimeEnv

    out: dict[str, list[float]] = {}
    envs: dict[tuple, Any] = {}
    for name, run in runs.items():
        agent = load_policy(find_model(run))
        am = agent.action_map
        key = (am.low, am.high, am.normalized)
        if key not in envs:
            envs[key] = FlightTimeEnv(normalize_action=am.normalized, t_o_range=(am.low, am.high))
        env = envs[key]
        t_os = []
        for s in scenarios:
            obs, _ = env.reset(options={"scenario": s})
            action, _ = agent.predict(obs, deterministic=True)
            t_os.append(env.t_o_from_action(np.asarray(action, dtype=np.float64).reshape(-1))[0])
        out[name] = t_os
    for env in envs.values():
        env.close()
    return out


# ---------------------------------------------------------------------------------------------- worker
# Per-process caches of the worker: controllers keyed by their settings, adaptive policies by model and settings.
_WORKER: dict[Any, dict] = {}


def _controllers(settings: dict) -> dict:
    """LQR, MPC, NMPC and the IMPC, built once per process. ``settings``: ``{"controller": the env's
    controller family, "fields": its settings (a dict of fields)}``; the family's own controllers fly
    those settings, the other family's fly their defaults."""
    key = json.dumps(settings, sort_keys=True)
    if key not in _WORKER:
        from impc_gym.controllers import make_controller
        from impc_gym.envs.base import CONTROLLER_FAMILIES, resolve_settings

        family, fields = settings["controller"], settings["fields"]
        own = resolve_settings(fields, family)
        cascade, nmpc = (own, None) if family == "cascade" else (None, own)
        _WORKER[key] = {name: make_controller(name, settings=cascade) for name in ("lqr", "mpc")}
        _WORKER[key]["nmpc"] = make_controller("nmpc", settings=nmpc)
        _WORKER[key]["impc"] = make_controller(CONTROLLER_FAMILIES[family], settings=own)
    return _WORKER[key]


def env_reward(log, crash_distance: float, reward: str = "flight_time") -> float:
    """The env's reward ``reward`` (:data:`impc_gym.rewards.REWARDS`) of a flight log."""
    from impc_gym.rewards import flight_measures, reward_value

    return float(reward_value(reward, flight_measures(log), crash_distance))


def _row(index: int, method: str, t_o, log=None, crash_distance: float = 50.0, error: str | None = None,
         reward: str = "flight_time") -> dict:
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
    from impc_gym.simulation import run_flight

    try:
        ctrl = _controllers(settings)[name]
        if t_o is not None:
            ctrl.t_o = float(t_o)
        log = run_flight(scenario, ctrl, config)
        return _row(index, method, t_o, log, config.crash_distance, reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return _row(index, method, t_o, error=f"{type(e).__name__}: {e}")


def _fly_baseline(index, role: str, baseline: dict, scenario, config, reward="flight_time") -> dict:
    """One flight of the tuned protocol's baseline ``role``; ``baseline`` is :func:`tuned_baselines`'
    entry of it (the controller and its settings' fields), built once per process; the row's method is
    ``<role>:tuned``."""
    from impc_gym.simulation import run_flight

    method = f"{role}:{TUNED}"
    try:
        key = ("baseline", json.dumps(baseline, sort_keys=True))
        if key not in _WORKER:
            settings = resolve_settings(baseline["fields"], baseline["family"])
            _WORKER[key] = {"controller": make_controller(baseline["controller"], settings=settings)}
        controller = _WORKER[key]["controller"]
        t_o = baseline["fields"]["t_o"] if baseline["controller"].endswith("impc") else None
        log = run_flight(scenario, controller, config)
        return _row(index, method, t_o, log, config.crash_distance, reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return _row(index, method, None, error=f"{type(e).__name__}: {e}")


def tuned_baselines() -> dict[str, dict]:
    """The tuned protocol's baselines as task data: ``{role: {"controller", "family", "fields"}}``, so a
    task's key (and an evaluation's ``--resume``) changes with the shipped presets."""
    return {role: {"controller": b.controller, "family": "nmpc" if b.family == "nmpc" else "cascade",
                   "fields": json.loads(strict_json(dataclasses.asdict(b.settings)))}
            for role, b in PROTOCOLS[TUNED].items()}


def _adaptive_policy(model_path: str, settings: dict, reward: str = "flight_time"):
    """``(agent, FlightTimeAdaptive-v0 env)`` for an adaptive run, built once per process and version
    of the model file (a model rewritten in place is loaded again)."""
    stat = os.stat(model_path) if os.path.isfile(model_path) else None
    version = None if stat is None else (stat.st_ino, stat.st_size, stat.st_mtime_ns)
    key = ("adaptive", model_path, version, json.dumps(settings, sort_keys=True), reward)
    if key not in _WORKER:
        from agents.foreign import load_policy
        from impc_gym.envs.adaptive import FlightTimeAdaptiveEnv

        agent = load_policy(model_path)
        am = agent.action_map
        env = FlightTimeAdaptiveEnv(normalize_action=am.normalized, t_o_range=(am.low, am.high),
                                    controller=settings["controller"], controller_settings=settings["fields"] or None,
                                    reward=reward)
        _WORKER[key] = {"agent": agent, "env": env}
    return _WORKER[key]["agent"], _WORKER[key]["env"]


def _fly_adaptive(index, method, model_path, scenario, settings, reward="flight_time") -> dict:
    """One flight of a ``FlightTimeAdaptive-v0`` policy, acting as in training: SB3 policies choose at
    every decision, episodic agents once at reset (held). The row's ``t_o`` is the mean of the choices;
    the env stops the flight at the first reach, so its total errors cover that part only."""
    from agents.base import EpisodicAgent

    try:
        agent, env = _adaptive_policy(model_path, settings, reward)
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
        return _row(index, method, float(np.mean(chosen)), env.flight.log(), env.sim_config.crash_distance,
                    reward=reward)
    except Exception as e:  # a failing flight is a row, not an abort
        return _row(index, method, None, error=f"{type(e).__name__}: {e}")


def _run_task(task: dict) -> dict:
    """One scenario: ``{"kind": "test"|"tune", "index", "scenario", ...}`` -> ``{"index", "rows", ...}``;
    ``"landscape"`` tasks are :func:`impc_gym.landscape.fly_landscape_task`'s."""
    from impc_gym.rewards import needs_full_flight
    from impc_gym.simulation import SimConfig

    if task["kind"] == "landscape":
        from impc_gym.landscape import fly_landscape_task

        return fly_landscape_task(task)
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
            rows.append(_fly_adaptive(index, f"policy:{name}", path, scenario, settings, reward))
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
            rows.append(_row(index, "oracle", None, error="every oracle flight failed"))
        if task["bound"]:
            rows.append(_bound_row(index, scenario, task["bound_intervals"], task["bound_budget"], reward))
        return {"kind": "test", "index": index, "rows": rows, "oracle_rewards": curve}
    except Exception as e:
        return {"kind": task["kind"], "index": index, "rows": [_row(index, "task", None, error=f"{type(e).__name__}: {e}\n"
                                                                    + traceback.format_exc(limit=3))],
                "rewards": {}, "oracle_rewards": []}


def _bound_row(index, scenario, intervals, budget, reward="flight_time") -> dict:
    from impc_gym.bound import time_optimal_bound

    row = _row(index, "bound", None)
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


TASKS_FILE = "tasks.jsonl"


def failed_flights(result: dict) -> int:
    """How many flights of a task's result failed (an error row other than an unsolved bound, or a tuning
    flight without a reward): such a result is journalled but not reused by ``resume``, which flies it
    again (the failure may have been the machine's: a compile that broke, memory)."""
    rows = sum(bool(r.get("error")) and r.get("method") != "bound" for r in result.get("rows", []))
    return rows + sum(v is None for v in result.get("rewards", {}).values())


class TaskJournal:
    """``tasks.jsonl`` in the output directory: one JSON line per finished task (``{"key": SHA-256 of
    the task, "result": ...}``), appended and fsynced as each finishes, so an interrupted evaluation
    keeps what it flew and ``resume`` reuses the results of tasks with the same key, except those
    with a failed flight (:func:`failed_flights`)."""

    def __init__(self, out: Path, resume: bool):
        self.path = out / TASKS_FILE
        self.done: dict[str, dict] = self._read() if resume and self.path.is_file() else {}
        self._rows = RowAppender(self.path)

    def _read(self) -> dict[str, dict]:
        text = read_text(self.path, "task journal")
        lines = text.split("\n")
        done = {}
        for number, line in enumerate(lines, start=1):
            if line == "" or (number == len(lines) and not text.endswith("\n")):
                continue  # the end, or a line cut by a kill: that task is flown again
            entry = parse_json(line, f"{self.path}: line {number}")
            if not (isinstance(entry, dict) and isinstance(entry.get("key"), str) and isinstance(entry.get("result"), dict)):
                raise ValueError(f"{self.path}: line {number}: expected {{\"key\": ..., \"result\": {{...}}}}")
            if not failed_flights(entry["result"]):  # a task with a failed flight is flown again
                done[entry["key"]] = entry["result"]
        if text and not text.endswith("\n"):
            # drop the cut line now, or the next append would continue it
            truncate_to(self.path, len(text.encode()) - len(lines[-1].encode()))
        return done

    @staticmethod
    def key(task: dict) -> str:
        return hashlib.sha256(json.dumps(task, sort_keys=True).encode()).hexdigest()

    def record(self, task: dict, result: dict) -> None:
        self._rows.write(strict_json({"key": self.key(task), "result": result}))

    def close(self) -> None:
        self._rows.close()


def run_tasks(tasks: list[dict], workers: int, progress: bool, desc: str, journal: TaskJournal | None = None,
              backend: str = "process", address: str | None = None) -> list[dict]:
    """Results of :func:`_run_task` in task order, run by :func:`impc_gym.utils.parallel.map_tasks`.

    Args:
        tasks: the task dicts (see :func:`_run_task`).
        workers: processes (``backend="process"``; 1 = this process) or the CPUs of a local Ray.
        progress: show a progress bar of the tasks.
        desc: the bar's label.
        journal: each result is recorded there as it comes, and tasks it already holds are not flown;
            a task lost with its worker is an error row here but is not recorded (a resume flies it).
        backend: ``"process"`` or ``"ray"``.
        address: a Ray cluster's address (``None``: a local Ray); only with ``backend="ray"``.
    """
    from impc_gym.utils.parallel import Backend, map_tasks

    where = Backend(backend, workers, address)
    bar = progress_bar(len(tasks), desc, "scenario", progress)
    results: list[dict | None] = [None] * len(tasks)
    pending = []
    for i, t in enumerate(tasks):
        reused = journal.done.get(TaskJournal.key(t)) if journal is not None else None
        if reused is None:
            pending.append(i)
        else:
            results[i] = reused
            bar.update(1)

    lost: set[int] = set()

    def finish(j: int, result: dict) -> None:
        results[pending[j]] = result
        if journal is not None and j not in lost:  # a lost task is flown again by a resume
            journal.record(tasks[pending[j]], result)
        bar.update(1)

    def failed(j: int, e: BaseException) -> dict:  # e.g. its worker died (on Ray: on every retry)
        lost.add(j)
        t = tasks[pending[j]]
        return {"kind": t["kind"], "index": t["index"], "rewards": {}, "oracle_rewards": [],
                "rows": [_row(t["index"], "task", None, error=f"{type(e).__name__}: {e}")]}

    try:
        map_tasks(_run_task, [tasks[i] for i in pending], where, on_result=finish, on_failure=failed)
    finally:
        bar.close()
    return results  # type: ignore[return-value]


def contextual_fits(tune: list[dict], tune_rewards: list[dict], fixed: list[float],
                    scenarios: list[dict]) -> dict[str, dict]:
    """The full-information ceilings fitted on the tuning sweep (see the module docstring):
    ``{"contextual_fit": ..., "contextual_knn": ...}``, each ``{"t_o": [per evaluation scenario],
    "n_fit", "settings"}``; empty when fewer than two tuning scenarios have every fixed ``t_o`` flown."""
    from agents.bandits import LinUCB
    from agents.base import Standardizer
    from impc_gym.envs.flight_time import context_features
    from impc_gym.scenarios import Scenario

    keys = [f"{t:g}" for t in fixed]
    complete = [(s, d) for s, d in zip(tune, tune_rewards) if all(d.get(k) is not None for k in keys)]
    if len(complete) < 2:
        return {}
    obs = np.array([context_features(Scenario.from_dict(s)) for s, _ in complete], float)
    rewards = np.array([[d[k] for k in keys] for _, d in complete], float)
    test_obs = np.array([context_features(Scenario.from_dict(s)) for s in scenarios], float)

    model = LinUCB(grid=fixed, alpha=0.0, **CONTEXTUAL_FIT).fit_offline(obs, rewards)
    predicted = np.asarray(model.predict(test_obs)[0], float).reshape(-1)
    # back onto the grid value itself (predict rounds to float32 and clips into [0.5, 10] s)
    linear = [fixed[int(np.argmin(np.abs(np.asarray(fixed) - p)))] for p in predicted]

    std = Standardizer()
    std.fit(obs)
    z, z_test = std(obs), std(test_obs)
    k = min(CONTEXTUAL_KNN["k"], len(complete))
    knn = []
    for q in z_test:
        nearest = np.argsort(np.linalg.norm(z - q, axis=1), kind="stable")[:k]
        knn.append(fixed[int(np.argmax(rewards[nearest].mean(axis=0)))])
    n = len(complete)
    return {"contextual_fit": {"t_o": linear, "n_fit": n, "settings": dict(CONTEXTUAL_FIT)},
            "contextual_knn": {"t_o": knn, "n_fit": n, "settings": {"k": k}}}


# ---------------------------------------------------------------------------------------------- statistics
def _interval(samples: tuple[np.ndarray, ...], statistic, n: int, seed: int) -> tuple[float | None, float | None]:
    """95 % BCa interval of ``statistic`` over the paired ``samples`` (resampled together, scenario by
    scenario). A sample without spread (every flight reached, say) has a point interval: each
    resample gives the same value, and BCa's acceleration would divide by zero."""
    from scipy.stats import bootstrap

    if samples[0].size < 2 or all(np.ptp(x) == 0 for x in samples):
        value = float(statistic(*samples, axis=-1))
        return value, value
    from scipy.stats import DegenerateDataWarning

    with warnings.catch_warnings():
        # a statistic that no resample changes (a policy that always flies the best fixed t_o, say)
        # has no BCa interval; it is the point interval below
        warnings.simplefilter("ignore", DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # BCa's acceleration 0/0 on such a statistic
        res = bootstrap(samples, statistic, n_resamples=n, paired=True, vectorized=True, method="BCa",
                        confidence_level=0.95, rng=np.random.default_rng(seed))
    if np.ptp(res.bootstrap_distribution) == 0:
        value = float(res.bootstrap_distribution[0])
        return value, value
    lo, hi = (float(v) for v in (res.confidence_interval.low, res.confidence_interval.high))
    return (lo if math.isfinite(lo) else None), (hi if math.isfinite(hi) else None)


def bootstrap_mean(x, n: int = N_BOOT, seed: int = 0) -> dict | None:
    """Mean of the finite values of ``x`` with its 95 % BCa bootstrap interval (``n`` resamples).
    A paired difference is the mean of the per-scenario differences."""
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if x.size == 0:
        return None
    lo, hi = _interval((x,), np.mean, n, seed)
    return {"mean": float(x.mean()), "lo": lo, "hi": hi, "n": int(x.size)}


def _share(pol: np.ndarray, best: np.ndarray, orc: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return (pol.mean(axis) - best.mean(axis)) / (orc.mean(axis) - best.mean(axis))


def gain_share(pol, best, orc, n: int = N_BOOT, seed: int = 0) -> dict | None:
    """``(mean pol - mean best) / (mean oracle - mean best)`` with a paired 95 % BCa bootstrap interval
    (the three rewards of a scenario are resampled together)."""
    a = np.array([pol, best, orc], float)
    if a.shape[1] == 0:
        return None
    if not a[2].mean() - a[1].mean() > 1e-12:
        return {"mean": None, "lo": None, "hi": None, "n": int(a.shape[1]), "note": "oracle gain is zero"}
    lo, hi = _interval(tuple(a), _share, n, seed)
    return {"mean": float(_share(*a)), "lo": lo, "hi": hi, "n": int(a.shape[1])}


def summarize(rows: list[dict], methods: list[str], n_scen: int) -> dict:
    by = {m: {} for m in methods}
    for r in rows:
        if r["method"] in by:
            by[r["method"]][r["scenario"]] = r
    out: dict[str, Any] = {}
    ref = {k: by.get(k, {}) for k in ("best_fixed", "mpc", "lqr", "oracle")}
    for m in methods:
        rs = [by[m][i] for i in sorted(by[m])]
        ok = [r for r in rs if r.get("error") is None or r["method"] == "bound"]
        s: dict[str, Any] = {"n": len(rs), "errors": sum(r.get("error") is not None for r in rs)}
        s["flight_time"] = bootstrap_mean([r["flight_time"] for r in ok if r["reached"]])
        s["settling_time"] = bootstrap_mean([r.get("settling_time") for r in ok if not r["crashed"]])
        s["success_rate"] = bootstrap_mean([float(r["reached"]) for r in ok if r.get("error") is None]) \
            if m != "bound" else bootstrap_mean([float(r["reached"]) for r in rs])
        s["crash_rate"] = bootstrap_mean([float(r["crashed"]) for r in ok if r.get("error") is None])
        s["reward"] = bootstrap_mean([r["reward"] for r in ok if r.get("reward") is not None])
        s["total_error"] = [bootstrap_mean([r["total_error"][k] for r in ok if r.get("total_error")]) for k in range(3)]
        s["t_o_mean"] = bootstrap_mean([r["t_o"] for r in rs if r.get("t_o") is not None])
        for name, refrows in (("best_fixed", ref["best_fixed"]), ("mpc", ref["mpc"]), ("lqr", ref["lqr"])):
            common = [i for i in by[m] if i in refrows and by[m][i].get("reward") is not None
                      and refrows[i].get("reward") is not None]
            s[f"diff_vs_{name}"] = bootstrap_mean([by[m][i]["reward"] - refrows[i]["reward"] for i in common])
        if m.startswith("policy:") or m in CEILINGS:
            common = [i for i in by[m] if all(i in ref[k] and ref[k][i].get("reward") is not None for k in ("best_fixed", "oracle"))
                      and by[m][i].get("reward") is not None]
            s["oracle_gain_share"] = gain_share([by[m][i]["reward"] for i in common],
                                                [ref["best_fixed"][i]["reward"] for i in common],
                                                [ref["oracle"][i]["reward"] for i in common])
        out[m] = s
    return out


def protocol_methods(family: str) -> dict[str, dict[str, str]]:
    """``{protocol: {role: method}}``: the evaluation's methods that are each protocol's baselines. Under
    shared weights the best fixed ``J_i`` is ``best_fixed`` (the family's IMPC at the paper's
    ``alpha`` and ``q_i``, ``t_o`` chosen on the tuning set); the other family's IMPC has no row."""
    shared = {"lqr": "lqr", "mpc": "mpc", "nmpc": "nmpc",
              ("best_ji" if family == "cascade" else "nmpc_best_ji"): "best_fixed"}
    return {"shared": shared, TUNED: {role: f"{role}:{TUNED}" for role in ROLES}}


def protocol_comparison(rows: list[dict], family: str) -> dict:
    """Per protocol, per comparison of :data:`impc_gym.baselines.COMPARISONS` and per metric: the paired
    mean difference (first - second, s) over the scenarios where neither flight failed, each flight
    scored by :func:`impc_gym.baselines.flight_score`, with its 95 % BCa interval; ``None`` where a
    protocol has no row of a role."""
    by = {(r["scenario"], r["method"]): r for r in rows if r.get("error") is None}
    scenarios = sorted({r["scenario"] for r in rows})
    out: dict[str, Any] = {}
    for protocol, methods in protocol_methods(family).items():
        out[protocol] = {}
        for first, second in COMPARISONS:
            key = f"{first}-{second}"
            if first not in methods or second not in methods:
                out[protocol][key] = None
                continue
            pairs = [(by[(i, methods[first])], by[(i, methods[second])]) for i in scenarios
                     if (i, methods[first]) in by and (i, methods[second]) in by]
            out[protocol][key] = {
                "methods": [methods[first], methods[second]], "pairs": len(pairs),
                **{metric: bootstrap_mean([flight_score(a[metric], a["crashed"], a["duration"])
                                           - flight_score(b[metric], b["crashed"], b["duration"]) for a, b in pairs])
                   for metric in METRICS}}
    return out


def protocol_markdown(comparison: dict) -> str:
    """The table of :func:`protocol_comparison`: one row per comparison and metric, one column per protocol."""
    lines = ["| difference (s, paired) | metric | " + " | ".join(PROTOCOL_LABELS[p] for p in comparison) + " |",
             "|" + "---|" * (2 + len(comparison))]
    for first, second in COMPARISONS:
        key = f"{first}-{second}"
        for metric in METRICS:
            cells = [("—" if comparison[p][key] is None else _ci(comparison[p][key][metric])) for p in comparison]
            lines.append(f"| {ROLE_LABELS[first]} − {ROLE_LABELS[second]} | {metric.replace('_', ' ')} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def tuning_budgets() -> dict[str, dict]:
    """What each tuned baseline's study used (``impc_gym/tuned_presets.yml``): its command and flights."""
    from impc_gym.controllers.tuned_presets import tuned_presets

    return {role: tuned_presets(b.family)[b.preset]["study"] for role, b in PROTOCOLS[TUNED].items()}


# ---------------------------------------------------------------------------------------------- output
def _ci(c, fmt="{:.2f}") -> str:
    if c is None or c.get("mean") is None:
        return "—"

    def bound(v):
        return "—" if v is None else fmt.format(v)

    return f"{fmt.format(c['mean'])} [{bound(c['lo'])}, {bound(c['hi'])}]"


def markdown_table(summary: dict) -> str:
    head = ("| method | flight time (s, reached) | settling time (s, settled) | success | crashes | reward "
            "| Δreward vs best fixed | Δreward vs MPC | Δreward vs LQR | total error x | total error y | total error z "
            "| oracle gain captured |")
    lines = [head, "|" + "---|" * 13]
    for m, s in summary.items():
        pct = "{:.0%}"
        lines.append("| " + " | ".join([
            m, _ci(s["flight_time"]), _ci(s["settling_time"]), _ci(s["success_rate"], pct), _ci(s["crash_rate"], pct),
            _ci(s["reward"]), _ci(s["diff_vs_best_fixed"]),
            _ci(s["diff_vs_mpc"]), _ci(s["diff_vs_lqr"]), *(_ci(c, "{:.1f}") for c in s["total_error"]),
            _ci(s.get("oracle_gain_share"), pct) if "oracle_gain_share" in s else ""]) + " |")
    return "\n".join(lines)


def plots(out: Path, rows: list[dict], methods: list[str], policies: list[str], run_dirs: list[str]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    data = [[r["flight_time"] for r in rows if r["method"] == m and r["reached"] and r["flight_time"] is not None]
            for m in methods]
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(methods) + 2), 4.5))
    keep = [(m, d) for m, d in zip(methods, data) if d]
    if keep:
        ax.boxplot([d for _, d in keep], showmeans=True)
        ax.set_xticks(range(1, len(keep) + 1), [m for m, _ in keep], rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("flight time (s), reached flights")
    ax.set_title("flight time per method")
    made.append(save_figure(fig, out, "flight_times.png"))

    if policies:
        orc = {r["scenario"]: r["t_o"] for r in rows if r["method"] == "oracle"}
        fig, axes = plt.subplots(1, len(policies), figsize=(4.2 * len(policies), 4), squeeze=False)
        for ax, p in zip(axes[0], policies):
            pr = [(orc[r["scenario"]], r["t_o"]) for r in rows if r["method"] == f"policy:{p}"
                  and orc.get(r["scenario"]) is not None and r["t_o"] is not None]
            if pr:
                x, y = np.array(pr).T
                ax.scatter(x, y, s=12, alpha=0.6)
            ax.plot(T_O_RANGE, T_O_RANGE, "k--", lw=0.8)
            ax.set_xlabel("oracle t_o (s)")
            ax.set_ylabel("policy t_o (s)")
            ax.set_title(p, fontsize=9)
        made.append(save_figure(fig, out, "t_o_vs_oracle.png"))

    trained = [(run, p) for run, p in zip(run_dirs, policies) if (Path(run) / "progress.csv").is_file()]
    if trained:
        from impc_gym.plot import plot_learning_curves

        plot_learning_curves([r for r, _ in trained], out / "learning_curves.png", labels=[p for _, p in trained])
        made.append("learning_curves.png")
    return made


# ---------------------------------------------------------------------------------------------- driver
@holds_output("out_dir")
def evaluate_policies(run_dirs: list[str], spec: str, seed: int, out_dir: str | os.PathLike, workers: int = 1,
                      t_o_grid=DEFAULT_T_O_GRID, oracle_step: float = DEFAULT_ORACLE_STEP, tuning: int = DEFAULT_TUNING,
                      bound: bool = True, bound_intervals: int = DEFAULT_BOUND_INTERVALS,
                      bound_budget: float = DEFAULT_BOUND_BUDGET, progress: bool = True, echo: bool = True,
                      make_plots: bool = True, env_kwargs: dict | None = None, resume: bool = False,
                      overwrite: bool = False, backend: str = "process", address: str | None = None) -> dict:
    """Fly every method on the scenarios of ``spec`` and write ``results.{json,md}`` and the plots into
    ``out_dir`` (see the module docstring). ``env_kwargs`` (``scenario_sampler``,
    ``controller_settings``, as ``--env-config``) default to those the runs were trained with: the
    random scenarios are drawn from that sampler and every controller flies those settings.

    ``out_dir`` is held for the whole call (:func:`impc_gym.utils.files.output_lock`) and checked writable
    before anything flies; each finished scenario goes to its ``tasks.jsonl`` at once
    (:class:`TaskJournal`), keyed by the task with the content hashes of the policies and of the
    resolved configuration. An ``out_dir`` holding an evaluation is refused unless ``resume`` (reuse
    its finished tasks) or ``overwrite`` (move it aside to ``<out>.old-N``, once every input is checked).
    ``results.json`` is strict JSON (non-finite values written as null and listed under ``nonfinite``).
    ``backend`` (``"process"`` or ``"ray"``), ``workers`` and ``address`` say where the scenarios fly
    (:class:`impc_gym.utils.parallel.Backend`); the rows are the same on every backend."""
    from impc_gym.envs.base import resolve_controller, resolve_sampler, resolve_settings
    from impc_gym.utils.parallel import Backend, import_ray

    where = Backend(backend, workers, address)
    if where.name == "ray":
        import_ray()  # a missing extra is an error before anything is written

    t_start = time.time()
    out = Path(out_dir)
    held = [n for n in ("results.json", TASKS_FILE) if (out / n).exists()]
    check_output(out, held, resume, overwrite, "an evaluation")
    fixed = [float(t) for t in t_o_grid]
    if not 1 <= len(fixed) <= MAX_GRID_POINTS:
        raise ValueError(f"--t-o-grid: {len(fixed)} values; between 1 and {MAX_GRID_POINTS} are allowed")
    run_dirs = list(run_dirs)
    env_kwargs = resolve_env_config(run_dirs, env_kwargs)
    sampler = resolve_sampler(env_kwargs.get("scenario_sampler") or True)
    family = resolve_controller(env_kwargs.get("controller"))
    settings = resolve_settings(env_kwargs.get("controller_settings"), family)
    preset = preset_name(settings or MPCSettings()) if family == "cascade" else "nmpc"
    settings = {} if settings is None else dataclasses.asdict(settings)
    scenarios = load_scenarios(spec, seed, sampler)
    if not 1 <= tuning <= MAX_SCENARIOS:
        raise ValueError(f"--tuning must be in [1, {MAX_SCENARIOS}], got {tuning}")
    tune, tune_desc = tuning_scenarios(spec, seed, tuning, scenarios, sampler)
    names = policy_names(run_dirs)
    adaptive = {n: str(find_model(r)) for n, r in zip(names, run_dirs) if run_env_id(r) == ADAPTIVE_ENV}
    pol = policy_t_os({n: r for n, r in zip(names, run_dirs) if n not in adaptive}, scenarios)
    grid = oracle_grid(oracle_step, fixed)
    reward = env_kwargs.get("reward", DEFAULT_REWARD)
    if env_kwargs.get("action", "t_o") != "t_o":
        raise ValueError(f"--policy: runs with action {env_kwargs['action']!r} are not evaluated here yet (t_o only)")
    common = {"fixed": fixed, "controller": family, "controller_settings": settings, "reward": reward, "oracle_grid": grid, "bound": bound, "bound_intervals": bound_intervals,
              "bound_budget": bound_budget, "tuned": tuned_baselines()}
    configuration = content_hash(env_kwargs)
    models = {n: {"model": content_hash(find_model(r)), "config": content_hash(run_config(r))}
              for n, r in zip(names, run_dirs)}
    tasks = [{"kind": "test", "index": i, "scenario": s, "policies": {n: t[i] for n, t in pol.items()},
              "adaptive_policies": adaptive, "policy_sha256": models, "config_sha256": configuration, **common}
             for i, s in enumerate(scenarios)]
    same = tune is scenarios
    if not same:
        tasks += [{"kind": "tune", "index": i, "scenario": s, "fixed": fixed, "controller": family,
                   "controller_settings": settings, "reward": reward, "config_sha256": configuration}
                  for i, s in enumerate(tune)]
    out = prepare_output(out, held, overwrite, "an evaluation", echo)
    journal = TaskJournal(out, resume)
    try:
        results = run_tasks(tasks, workers, progress, "evaluate", journal, backend=backend, address=address)
    finally:
        journal.close()
    test = [r for r in results if r["kind"] == "test"]
    rows = [row for r in test for row in r["rows"]]

    # best fixed t_o on the tuning set
    if same:
        tune_rewards = [{f"{t:g}": next((x["reward"] for x in r["rows"] if x["method"] == f"impc@{t:g}"), None)
                         for t in fixed} for r in test]
    else:
        tune_rewards = [r.get("rewards", {}) for r in results if r["kind"] == "tune"]

    def tmean(key):
        v = [d.get(key) for d in tune_rewards]
        v = [x for x in v if x is not None]
        return float(np.mean(v)) if v else -math.inf

    tune_means = {f"{t:g}": tmean(f"{t:g}") for t in fixed}
    best_key = max(tune_means, key=lambda k: (tune_means[k], -float(k)))
    rows += [{**r, "method": "best_fixed"} for r in list(rows) if r["method"] == f"impc@{best_key}"]
    fits = {} if same else contextual_fits(tune, tune_rewards, fixed, scenarios)
    by_key = {(r["scenario"], r["method"]): r for r in rows}
    for name, fit in fits.items():
        rows += [{**by_key[(i, f"impc@{t:g}")], "method": name} for i, t in enumerate(fit["t_o"])]
    rows.sort(key=lambda r: r["scenario"])

    methods = ([f"policy:{n}" for n in names] + ["best_fixed"] + list(fits)
               + ["oracle", *BASELINES, *TUNED_METHODS] + [f"impc@{t:g}" for t in fixed] + (["bound"] if bound else []))
    summary = summarize(rows, methods, len(scenarios))
    protocols = protocol_comparison(rows, family)
    budgets = tuning_budgets()
    # the sure invariant: the oracle grid contains the fixed grid
    bound_viol = []
    for i in range(len(scenarios)):
        b = next((r for r in rows if r["scenario"] == i and r["method"] == "bound" and r["reached"]), None)
        if b:
            worse = [r["method"] for r in rows if r["scenario"] == i and r["method"] != "bound" and r["reached"]
                     and r["flight_time"] is not None and r["flight_time"] < b["flight_time"]]
            if worse:
                bound_viol.append({"scenario": i, "bound": b["flight_time"], "faster": worse})
    wall = time.time() - t_start
    result = {
        "scenarios_spec": spec, "seed": seed, "n_scenarios": len(scenarios), "policies": dict(zip(names, run_dirs)),
        "env_kwargs": env_kwargs, "controller_preset": preset, "fixed_grid": fixed, "oracle_grid": grid, "oracle_step": oracle_step,
        "tuning": {"set": tune_desc, "n": len(tune), "mean_reward": tune_means, "best_fixed_t_o": float(best_key)},
        **{name: ({k: v for k, v in fits[name].items() if k != "t_o"} if name in fits else None) for name in CEILINGS},
        "seed_streams": {"test": TEST_STREAM, "tune": TUNE_STREAM,
                         "rule": "default_rng(SeedSequence(seed, spawn_key=(stream,)))"},
        "bound": {"mode": "intercept", "intervals": bound_intervals, "time_budget_s": bound_budget, "enabled": bound,
                  "faster_than_bound": bound_viol},
        "protocols": protocols, "tuning_budgets": budgets,
        "workers": workers, "backend": where.describe(), "wall_time_s": round(wall, 1), "summary": summary, "rows": rows,
        "oracle_rewards": [r["oracle_rewards"] for r in test], "scenarios": scenarios,
    }
    table = markdown_table(summary)
    md = [f"# Policy evaluation: {spec} (seed {seed}, {len(scenarios)} scenarios)", "",
          f"Env kwargs (scenario sampler, controller settings of every controller): {env_kwargs or 'the defaults'}; "
          f"controller preset: `{preset}`.", "",
          f"Policies: {', '.join(f'`{n}` ({d})' for n, d in zip(names, run_dirs)) or 'none'}. "
          f"Best fixed t_o = {best_key} s, chosen on the tuning set ({tune_desc}). Oracle: best t_o of "
          f"{grid[0]:g}..{grid[-1]:g} step {oracle_step:g} (plus the fixed grid) per scenario. Bound: time-optimal "
          f"intercept, {bound_intervals} intervals, {bound_budget:g} s cap.", "",
          f"Mean [95 % bootstrap CI]. Reward = FlightTime-v0's `{reward}` (impc_gym/rewards.py, penalties included); "
          "Δreward: paired per scenario (positive = better than the reference); total errors over the whole "
          "flight; oracle gain captured = (policy - best fixed) / (oracle - best fixed) in mean reward.", "",
          table, "",
          "## Baselines under both protocols", "",
          "Shared weights: the LQR and MPC fly the env config's cascade settings, the NMPC its own, best fixed J_i "
          "is `best_fixed`. Each tuned: every controller's preset of `impc-tune` (the same objective, tuning "
          "scenarios and flights for each), best fixed J_i with t_o, alpha and q_i tuned on the tuned MPC / NMPC. "
          "Each flight scored as the tuning objective scores it (never reached / settled: duration + 1 s; crash: "
          "2 x duration); negative: the first is faster.", "",
          protocol_markdown(protocols), "",
          "Tuning flights per controller: " + "; ".join(
              f"{ROLE_LABELS[role]} {b['flights']} ({b['trials']} trials x {b['scenarios']} scenarios)"
              for role, b in budgets.items()) + ".", "",
          f"Tuning-set mean reward per fixed t_o: {', '.join(f'{k}: {v:.3f}' for k, v in tune_means.items())}.", "",
          *([f"contextual_fit: LinUCB's per-arm ridge model ({fits['contextual_fit']['settings']}); contextual_knn: "
             f"the best fixed t_o over the {fits['contextual_knn']['settings']['k']} nearest tuning scenarios; both "
             f"fitted with full information on {fits['contextual_fit']['n_fit']} tuning scenarios x {len(fixed)} "
             f"fixed t_o = {fits['contextual_fit']['n_fit'] * len(fixed)} flights.", ""] if fits else []),
          f"Rows with errors: {sum(r.get('error') is not None and r['method'] != 'bound' for r in rows)}; "
          f"bound failures: {sum(r['method'] == 'bound' and not r['reached'] for r in rows)}; "
          f"scenarios where a flight beat the bound: {len(bound_viol)}.", "",
          f"Wall time {wall:.1f} s ({where.describe()})."]
    if make_plots:
        made = plots(out, rows, methods, names, list(run_dirs))
        md += ["", "Plots: " + ", ".join(f"`{p}`" for p in made) + "."]
        result["plots"] = made
    atomic_write_text(out / "results.md", "\n".join(md) + "\n")
    atomic_write_text(out / "results.json", strict_json(result, indent=1))
    if echo:
        print("\n".join(md))
    return result

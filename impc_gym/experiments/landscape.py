"""The ``t_o`` landscape: every scenario flown on a fine grid of IMPC settings, and how much of a
per-scenario oracle's gain a predictor could capture from the scenario's features.

:func:`run_landscape` (``evaluate.py --landscape``) flies each scenario with the MPC (the reference)
and with the IMPC at every *arm* of a grid, for the whole ``duration`` (no stop at the first
crossing), and records per flight the measures of :func:`impc_gym.core.rewards.flight_measures`
(first crossing, settling time, coarse 10-cm reach, IAE, ITAE, effort). Arms:

* ``action="t_o"``: ``t_o`` from 0.5 to 10 s in steps of ``t_o_step`` (0.25 s), ``alpha`` and ``q_i``
  the settings' (``q_i`` 1 when 0, as ``make_controller("impc")``);
* ``action="schedule"``: the whole IMPC weight schedule, the full factorial grid
  :data:`SCHEDULE_T_OS` x :data:`SCHEDULE_ALPHAS` x :data:`SCHEDULE_Q_IS` (63 arms).

Then, per reward of :data:`impc_gym.core.rewards.REWARDS` (the reward of every arm from the same
flights), :func:`analyse` reports the best fixed arm (highest mean reward over all scenarios), the
oracle (the best arm per scenario) and its gain over the best fixed arm (absolute and in % of the
best fixed arm's mean, paired BCa CI over scenarios), the curves' smoothness (interior extrema per
scenario along ``t_o``, :func:`interior_extrema`), and the **full-information ceiling**: the scenarios are split into two
halves (seeded); on each half a predictor is fitted on the other half's whole reward curves (each
curve minus its scenario's mean, so that long and short chases weigh alike) from the scenarios' t = 0
features (the 17 of ``FlightTime-v0``'s observation, :func:`~impc_gym.envs.flight_time.context_features`)
and chooses, per held-out scenario, the arm of the best predicted reward; the best fixed arm is chosen
on the other half too. The share of the oracle's gain captured, ``(mean chosen - mean fixed) /
(mean oracle - mean fixed)`` over all held-out scenarios, comes with a paired 95 % BCa interval over
scenarios (:func:`impc_gym.experiments.stats.gain_share`). Predictors (:data:`PREDICTORS`, scikit-learn,
the ``study`` extra): ``knn`` (k nearest neighbours on standardised features, k = 10), ``forest``
(a random forest, 200 trees, at least 3 scenarios per leaf) and ``gp`` (Gaussian-process regression
on standardised features, the contextual GP agent's kernel :func:`agents.contextual_gp.gp_kernel`,
its hyperparameters fitted by maximum marginal likelihood, one kernel for all arms' outputs). Every policy that sees only t = 0
features and is trained on that many scenarios is bounded by what these full-information fits reach,
up to their model class.

**Re-choosing once during the flight** (``switch_at=T``, ``evaluate.py --landscape --switch-at T``,
action ``t_o`` only): every arm is flown with one *base* ``t_o``, the controller settings' ``t_o``
(2.4 s by default; the counterpart of ``FlightTimeAdaptive-v0``'s ``initial_t_o``), until flight
time ``T``, then with the arm's ``t_o`` to the end, through the controller's ``t_o`` as the adaptive
env sets it (no rebuild). Until ``T`` every arm is the same flight, so a scenario first crossed by
then has equal ``flight_time`` rewards in every arm: it is kept (its flat row adds no oracle gain) and
counted (``reached_before_switch``). The ceiling's features are then what the adaptive env's agent
sees at ``T``: its observation of the base flight (:func:`~impc_gym.envs.adaptive.flight_observation`,
17 rows), and with the env kwarg ``target_estimate`` four more (the target's acceleration as known, a flag). The
ceiling so bounds a policy that flies the base ``t_o`` and re-chooses ``t_o`` once, at ``T``, from
what it has seen by then; the MPC reference is flown whole, as without a switch.

Flights go through :func:`impc_gym.experiments.tasks.run_tasks` (one task per scenario, a process pool,
the ``tasks.jsonl`` journal, so an interrupted run resumes) and the flight store
(:mod:`impc_gym.simulation.store`: a flight already flown is not flown again); a failed flight is an
``error`` entry and its scenario is left out of the analysis (counted), never an abort.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from agents.contextual_gp import gp_kernel
from impc_gym.controllers import MPCSettings, NMPCSettings, make_controller
from impc_gym.controllers.cascade.settings import preset_name
from impc_gym.core.prediction import target_tracker
from impc_gym.core.rewards import COARSE_RADIUS, REWARDS, reward_value
from impc_gym.core.scenarios import Scenario
from impc_gym.core.schedule import T_O_RANGE
from impc_gym.envs.adaptive import N_OBSERVATION, N_TARGET_ESTIMATE, flight_observation
from impc_gym.envs.base import check_target_estimate, resolve_controller, resolve_sampler, resolve_settings
from impc_gym.envs.flight_time import context_features
from impc_gym.experiments.grids import grid_intervals
from impc_gym.experiments.scenario_sets import load_scenarios
from impc_gym.experiments.stats import above_zero, bootstrap_mean, format_interval, gain_share
from impc_gym.experiments.tasks import TASKS_FILE, TaskJournal, run_tasks
from impc_gym.simulation.flight import Flight, FlightLog, SimConfig, run_flight
from impc_gym.simulation.store import FlightStore, StoreStats, controller_flight, flight_record, recall, source_digest
from impc_gym.utils.files import atomic_write_text, check_output, holds_output, prepare_output, strict_json
from impc_gym.utils.progress import save_figure

ACTIONS = ("t_o", "schedule")
DEFAULT_T_O_STEP = 0.25
SCHEDULE_T_OS = (0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0)
SCHEDULE_ALPHAS = (0.25, 0.5, 1.0)
"""IMPC exponent rates of the schedule grid, 1/s (the paper's 0.5 in the middle)."""
SCHEDULE_Q_IS = (0.3, 1.0, 3.0)
"""IMPC weights ``Q_i`` of the schedule grid (the default 1 in the middle, a factor ~3 either way)."""
PREDICTORS = ("knn", "forest", "gp")
PREDICTOR_LABELS = {"knn": "k-NN", "forest": "forest", "gp": "GP"}
KNN_NEIGHBOURS = 10
FOREST = {"n_estimators": 200, "min_samples_leaf": 3}
LANDSCAPE_FILE = "landscape.json"
PLOTTED_SCENARIOS = 12
OBSERVATION_SOURCES = ("envs/adaptive.py", "envs/flight_time.py", "envs/base.py", "experiments/landscape.py")
"""The files (relative to the package) whose code makes a switching flight's features: part of its
key in the flight store, beside the flight engine."""


# ---------------------------------------------------------------------------------------------- the grid
def arm_grid(action: str, settings, t_o_step: float = DEFAULT_T_O_STEP) -> list[dict]:
    """The arms of ``action`` (module docstring) as ``{"t_o", "alpha", "q_i"}`` dicts, at most
    :data:`impc_gym.experiments.grids.MAX_GRID_POINTS` of them.

    Args:
        action: ``"t_o"`` or ``"schedule"``.
        settings: the :class:`~impc_gym.controllers.MPCSettings` whose ``alpha`` and ``q_i`` the
            ``t_o`` arms keep.
        t_o_step: step of the ``t_o`` grid over :data:`T_O_RANGE`, s.
    """
    if action not in ACTIONS:
        raise ValueError(f"landscape action must be one of {list(ACTIONS)}, got {action!r}")
    if action == "schedule":
        return [{"t_o": t, "alpha": a, "q_i": q} for t in SCHEDULE_T_OS for a in SCHEDULE_ALPHAS for q in SCHEDULE_Q_IS]
    lo, hi = T_O_RANGE
    n = grid_intervals(t_o_step, "--t-o-step", T_O_RANGE)
    return [{"t_o": round(lo + i * t_o_step, 10), "alpha": float(settings.alpha), "q_i": float(settings.q_i or 1.0)}
            for i in range(n + 1)]


# ---------------------------------------------------------------------------------------------- flights
def fly_landscape_task(task: dict) -> dict:
    """One scenario of the landscape (a task of :func:`impc_gym.experiments.tasks.run_tasks`): the MPC and
    every arm, full flights -> ``{"kind", "index", "mpc": measures, "arms": [measures per arm]}``;
    a failed flight is ``{"error": ...}`` in place of its measures."""
    family = task.get("controller", "cascade")
    settings = family_settings(task["controller_settings"], family)
    standard, impc = ("mpc", "impc") if family == "cascade" else ("nmpc", "nmpc-impc")
    config = SimConfig(stop_at_reach=False)
    switch_at = task.get("switch_at")
    seen: list[list[float]] = []  # the in-flight features at the switch, one per arm flown

    def fly(name: str, arm: dict | None) -> dict:
        try:
            changed = settings if arm is None else dataclasses.replace(settings, alpha=arm["alpha"], q_i=arm["q_i"])
            if arm is None or switch_at is None:
                t_o = None if arm is None else arm["t_o"]

                def fly_it() -> dict:
                    controller = make_controller(name, t_o=t_o, settings=changed)
                    return flight_record(run_flight(task["scenario"], controller, config), controller.params.u_hover,
                                         task["coarse_radius"])

                return recall(task["scenario"], controller_flight(name, changed, t_o, config, task["coarse_radius"]),
                              fly_it)["measures"]
            switch = {"at": switch_at, "t_o": arm["t_o"], "t_o_range": list(task["t_o_range"]),
                      "target_estimate": task["target_estimate"], "observation": source_digest(OBSERVATION_SOURCES)}

            def fly_switched() -> dict:
                controller = make_controller(name, t_o=settings.t_o, settings=changed)
                log, features = fly_switching(task["scenario"], controller, config, switch_at, arm["t_o"],
                                              tuple(task["t_o_range"]), task["target_estimate"])
                return flight_record(log, controller.params.u_hover, task["coarse_radius"], features=features.tolist())

            record = recall(task["scenario"], controller_flight(name, changed, settings.t_o, config, task["coarse_radius"],
                                                                switch=switch), fly_switched)
            seen.append(record["features"])
            return record["measures"]
        except Exception as e:  # a failed flight is an entry, not an abort
            return {"error": f"{type(e).__name__}: {e}"}

    result = {"kind": "landscape", "index": task["index"], "mpc": fly(standard, None),
              "arms": [fly(impc, arm) for arm in task["arms"]]}
    if switch_at is not None:
        result["features"] = seen[0] if seen else None
    return result


def fly_switching(scenario: dict, controller, config: SimConfig, switch_at: float, t_o: float,
                  t_o_range: tuple[float, float] = T_O_RANGE, target_estimate: bool = False) -> tuple[FlightLog, np.ndarray]:
    """One flight that re-chooses ``t_o`` once: ``controller`` flies with the ``t_o`` it was built with
    (the base) until ``switch_at``, then with ``t_o`` to the end -> ``(log, features)``, the features
    being :func:`in_flight_features` at ``switch_at`` (what an agent deciding there has seen).

    Args:
        scenario: the scenario (dict or :class:`~impc_gym.core.scenarios.Scenario`).
        controller: an IMPC controller, built with the base ``t_o``.
        config: the closed loop's settings.
        switch_at: flight time of the switch, s (the control steps that start before it fly the base).
        t_o: the ``t_o`` flown from ``switch_at`` on, s.
        t_o_range: the adaptive env's ``t_o_range`` (the bounds of the observation's ``t_o`` row).
        target_estimate: the env kwarg of the same name (four more feature rows).
    """
    base = controller.t_o
    flight = Flight(scenario, controller, config)
    flight.advance_until(switch_at)
    features = in_flight_features(flight, base, t_o_range, target_estimate)
    controller.t_o = t_o
    flight.advance_until(flight.scenario.duration)
    return flight.log(), features


def in_flight_features(flight: Flight, t_o: float, t_o_range: tuple[float, float] = T_O_RANGE,
                       target_estimate: bool = False) -> np.ndarray:
    """What ``FlightTimeAdaptive-v0``'s agent sees of ``flight`` now: the env's observation
    (:func:`~impc_gym.envs.adaptive.flight_observation`), its target rows from a
    :class:`~impc_gym.core.prediction.TargetTracker` fed every control step's measurement so far (the
    env's, and so the controller's, estimate of a measured target).

    Args:
        flight: the flight at the time of the decision.
        t_o: the ``t_o`` flown so far.
        t_o_range: the env's ``t_o_range``.
        target_estimate: the env kwarg of the same name (four more rows).
    """
    return flight_observation(flight, target_tracker(flight.scenario, flight.control_dt), t_o, target_estimate, t_o_range)


def check_switch(switch_at: float | None, action: str, control_dt: float) -> float | None:
    """``switch_at`` as a float (``None`` stays ``None``) when valid for the landscape: the ``t_o``
    action, a positive, finite multiple of the controller's ``control_dt`` (so the switch falls on a
    control step, where the adaptive env decides); ``ValueError`` naming ``switch_at`` otherwise."""
    if switch_at is None:
        return None
    if action != "t_o":
        raise ValueError(f"switch_at needs the t_o action (alpha and q_i are built into the controller), got {action!r}")
    value = float(switch_at)
    steps = round(value / control_dt) if math.isfinite(value) else 0
    if steps < 1 or not math.isclose(steps * control_dt, value, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"switch_at must be a positive multiple of the control step {control_dt:g} s, got {switch_at!r}")
    return value


def family_settings(value, family: str):
    """The settings of the env's controller ``family`` (``"cascade"`` or ``"nmpc"``) from an env
    config's ``controller_settings`` (their defaults when ``None``)."""
    return resolve_settings(value, family) or (NMPCSettings() if family == "nmpc" else MPCSettings())


# ---------------------------------------------------------------------------------------------- statistics
def interior_extrema(curve: np.ndarray, rel_tol: float = 0.05) -> int:
    """Turning points strictly inside ``curve`` (a 1-D array along ``t_o``), counted with
    hysteresis: a reversal counts once the curve has retraced more than ``rel_tol`` of its range
    from the last extreme, so that the 0.01-s quantisation of the flight times and slow drifts on a
    plateau are no extrema while a genuine dip or bump is one."""
    curve = np.asarray(curve, float)
    tol = rel_tol * float(np.ptp(curve)) if curve.size else 0.0
    if tol == 0.0:
        return 0
    count, direction = 0, 0  # direction: +1 rising, -1 falling, 0 not yet decided
    low = high = extreme = curve[0]
    for value in curve[1:]:
        if direction == 0:
            low, high = min(low, value), max(high, value)
            if value - low > tol or high - value > tol:
                direction, extreme = (1 if value - low > tol else -1), value
        elif (value - extreme) * direction > 0:
            extreme = value
        elif (extreme - value) * direction > tol:
            count, direction, extreme = count + 1, -direction, value
    return count


def make_predictor(name: str, seed: int, n_fit: int, n_features: int):
    """A fresh scikit-learn regressor of :data:`PREDICTORS` (multi-output: a whole curve per scenario).

    Args:
        name: one of :data:`PREDICTORS`.
        seed: of the forest.
        n_fit: the scenarios it is fitted on (k-NN's k is at most that).
        n_features: the features per scenario (the GP's length scales).
    """
    try:
        from sklearn.ensemble import RandomForestRegressor
        from sklearn.neighbors import KNeighborsRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
    except ImportError as e:
        raise ImportError("the landscape's predictors need scikit-learn: pip install 'impc-gym[study]'") from e
    if name == "knn":
        return make_pipeline(StandardScaler(), KNeighborsRegressor(n_neighbors=min(KNN_NEIGHBOURS, n_fit)))
    if name == "forest":
        return RandomForestRegressor(**FOREST, random_state=seed, n_jobs=1)
    if name == "gp":
        from sklearn.gaussian_process import GaussianProcessRegressor

        return make_pipeline(StandardScaler(), GaussianProcessRegressor(gp_kernel(n_features), normalize_y=True,
                                                                        n_restarts_optimizer=0))
    raise ValueError(f"predictor must be one of {list(PREDICTORS)}, got {name!r}")


def fit_predictor(name: str, seed: int, features: np.ndarray, targets: np.ndarray):
    """:func:`make_predictor` ``name`` fitted on ``features`` ``(n, d)`` -> ``targets`` ``(n, arms)``.

    Args:
        name: one of :data:`PREDICTORS`.
        seed: of the forest.
        features: the scenarios' features.
        targets: their reward curves.
    """
    model = make_predictor(name, seed, features.shape[0], features.shape[1])
    with warnings.catch_warnings():
        # a GP length scale at its bound (a feature without influence) is an answer, not a failure
        warnings.filterwarnings("ignore", message=".*close to the specified (upper|lower) bound.*")
        return model.fit(features, targets)


def cross_fitted_choices(features: np.ndarray, rewards: np.ndarray, predictor: str,
                         seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(chosen arm, best fixed arm)`` per scenario, each fitted on the other half of a seeded
    split (module docstring). ``features`` ``(n, d)``, ``rewards`` ``(n, arms)``, higher is better."""
    features, rewards = np.asarray(features, float), np.asarray(rewards, float)
    n = rewards.shape[0]
    if n < 4:
        raise ValueError(f"the ceiling needs at least 4 scenarios (two halves of 2), got {n}")
    order = np.random.default_rng(seed).permutation(n)
    halves = (order[: n // 2], order[n // 2:])
    chosen, fixed = np.zeros(n, int), np.zeros(n, int)
    for fit, held in (halves, halves[::-1]):
        fixed[held] = int(np.argmax(rewards[fit].mean(axis=0)))
        centred = rewards[fit] - rewards[fit].mean(axis=1, keepdims=True)
        model = fit_predictor(predictor, seed, features[fit], centred)
        chosen[held] = np.argmax(np.asarray(model.predict(features[held])).reshape(held.size, -1), axis=1)
    return chosen, fixed


def ceiling(features: np.ndarray, rewards: np.ndarray, predictor: str, seed: int = 0) -> dict:
    """The full-information ceiling of ``predictor``: the share of the oracle's gain captured on
    held-out halves with its paired 95 % BCa CI (``share``), and the held-out gain of the choices over
    the fixed arm in reward units (``gain``, paired CI)."""
    rewards = np.asarray(rewards, float)
    chosen, fixed = cross_fitted_choices(features, rewards, predictor, seed)
    rows = np.arange(rewards.shape[0])
    pol, best, orc = rewards[rows, chosen], rewards[rows, fixed], rewards.max(axis=1)
    return {"predictor": predictor, "share": gain_share(pol, best, orc, seed=seed),
            "gain": bootstrap_mean(pol - best, seed=seed), "held_out_oracle_gain": bootstrap_mean(orc - best, seed=seed),
            "chosen": chosen.tolist()}


def analyse(arms: list[dict], features: np.ndarray, rewards: np.ndarray, mpc: np.ndarray | None = None,
            seed: int = 0, predictors: tuple[str, ...] = PREDICTORS) -> dict:
    """The table row of one reward (module docstring).

    Args:
        arms: the arms (``{"t_o", "alpha", "q_i"}``), one per column of ``rewards``.
        features: ``(n, d)`` t = 0 features per scenario.
        rewards: ``(n, arms)`` rewards, higher is better.
        mpc: ``(n,)`` the MPC's rewards (the reference), or ``None``.
        seed: of the split and of the bootstrap.
        predictors: names of :data:`PREDICTORS`.
    """
    rewards = np.asarray(rewards, float)
    means = rewards.mean(axis=0)
    best = int(np.argmax(means))
    oracle = rewards.max(axis=1)
    oracle_arm = np.argmax(rewards, axis=1)
    gain = bootstrap_mean(oracle - rewards[:, best], seed=seed)
    out: dict[str, Any] = {
        "n": int(rewards.shape[0]), "best_fixed": arms[best], "best_fixed_reward": float(means[best]),
        "oracle_reward": float(oracle.mean()), "oracle_gain": gain,
        "oracle_gain_pct": 100.0 * gain["mean"] / abs(float(means[best])) if means[best] != 0 else None,
        "oracle_t_o_median": float(np.median([arms[i]["t_o"] for i in oracle_arm])),
        "oracle_at_grid_ends": float(np.mean([arms[i]["t_o"] in (arms[0]["t_o"], arms[-1]["t_o"]) for i in oracle_arm])),
        "mpc_reward": None if mpc is None else float(np.mean(mpc)),
        "best_fixed_vs_mpc": None if mpc is None else bootstrap_mean(rewards[:, best] - np.asarray(mpc), seed=seed),
    }
    groups = _t_o_groups(arms)
    if len(groups) == 1:  # the t_o action: smoothness along t_o, and the paper's "best t_o near the flight time"
        extrema = [interior_extrema(row) for row in rewards]
        out["interior_extrema_mean"] = float(np.mean(extrema))  # per scenario, along t_o
        out["two_or_more_extrema"] = float(np.mean([e >= 2 for e in extrema]))
        if mpc is not None and np.ptp(mpc) > 0 and np.ptp(oracle_arm) > 0:
            out["spearman_best_t_o_vs_mpc"] = float(spearmanr([arms[i]["t_o"] for i in oracle_arm], -np.asarray(mpc))[0])
    out["ceilings"] = {name: ceiling(features, rewards, name, seed) for name in predictors}
    return out


def _t_o_groups(arms: list[dict]) -> dict[tuple, list[int]]:
    """Column indices of the arms grouped by ``(alpha, q_i)``, each group in the order of ``t_o``."""
    groups: dict[tuple, list[int]] = {}
    for i, arm in enumerate(arms):
        groups.setdefault((arm["alpha"], arm["q_i"]), []).append(i)
    return {k: sorted(v, key=lambda i: arms[i]["t_o"]) for k, v in groups.items()}


# ---------------------------------------------------------------------------------------------- driver
def reward_matrix(entries: list[list[dict]], reward: str, crash_distance: float) -> np.ndarray:
    """``(n, arms)`` rewards of ``reward`` from the measures of complete scenarios."""
    return np.array([[reward_value(reward, m, crash_distance) for m in row] for row in entries], float)


@holds_output("out_dir")
def run_landscape(spec: str, seed: int, out_dir: str | os.PathLike, env_kwargs: dict | None = None,
                  action: str = "t_o", t_o_step: float = DEFAULT_T_O_STEP, workers: int = 1, progress: bool = True,
                  echo: bool = True, make_plots: bool = True, resume: bool = False, overwrite: bool = False,
                  backend: str = "process", address: str | None = None, switch_at: float | None = None,
                  store: bool = True) -> dict:
    """Fly the landscape of ``spec``'s scenarios and write ``landscape.json`` (the curves),
    ``summary.json`` and ``landscape.md`` (the table) and ``landscape_<reward>.png`` into ``out_dir``.

    Args:
        spec: ``random:N`` (drawn from the env config's sampler), ``paper`` or a JSON scenario file, as
            :func:`impc_gym.experiments.scenario_sets.load_scenarios`.
        seed: seed of ``random:N`` (the TEST stream), of the halves' split and of the bootstrap.
        out_dir: output directory, held for the whole call (:func:`impc_gym.utils.files.output_lock`); one
            holding a landscape is refused unless ``resume`` (reuse its ``tasks.jsonl``) or
            ``overwrite`` (move it aside to ``<out>.old-N`` once every input is checked).
        env_kwargs: ``scenario_sampler``, ``controller`` (``"cascade"`` or ``"nmpc"``) and
            ``controller_settings`` (an env config's); others are ignored.
        action: ``"t_o"`` or ``"schedule"`` (:func:`arm_grid`).
        t_o_step: step of the ``t_o`` grid, s.
        workers: processes of :func:`~impc_gym.experiments.tasks.run_tasks`, or the CPUs of a local Ray.
        backend: ``"process"`` or ``"ray"`` (:mod:`impc_gym.utils.parallel`; one task per scenario, its
            whole grid); the curves do not depend on it.
        address: with ``backend="ray"``, a running cluster's address (``None``: a local Ray).
        switch_at: ``None`` (the arms flown from t = 0, the t = 0 features), or the flight time (s) at
            which each arm's ``t_o`` replaces the base (module docstring); the ceiling then fits the
            in-flight features at that time (with ``target_estimate`` from ``env_kwargs``, 21 rows).
        store: read and write the flight store (:mod:`impc_gym.simulation.store`); ``False`` flies
            everything. What it gave is ``flight_store`` in ``summary.json`` and ``landscape.json``.
    """
    t_start = time.time()
    out = Path(out_dir)
    held = [n for n in (LANDSCAPE_FILE, TASKS_FILE) if (out / n).exists()]
    check_output(out, held, resume, overwrite, "a landscape or evaluation")
    env_kwargs = dict(env_kwargs or {})
    sampler = resolve_sampler(env_kwargs.get("scenario_sampler") or True)
    family = resolve_controller(env_kwargs.get("controller"))
    settings = family_settings(env_kwargs.get("controller_settings"), family)
    arms = arm_grid(action, settings, t_o_step)
    switch_at = check_switch(switch_at, action, settings.control_dt)
    switching = switch_options(switch_at, env_kwargs)
    scenarios = load_scenarios(spec, seed, sampler)
    crash_distance = SimConfig().crash_distance
    settings_dict = dataclasses.asdict(settings)
    tasks = [{"kind": "landscape", "index": i, "scenario": s, "controller": family, "controller_settings": settings_dict,
              "arms": arms, **switching,
              "coarse_radius": COARSE_RADIUS} for i, s in enumerate(scenarios)]
    out = prepare_output(out, held, overwrite, "a landscape or evaluation", echo)
    journal = TaskJournal(out, resume)
    reused = sum(TaskJournal.key(t) in journal.done for t in tasks)
    flights = FlightStore() if store else None
    try:
        results = run_tasks(fly_landscape_task, tasks, workers, progress, "landscape", journal, backend=backend,
                            address=address, store=flights)
    finally:
        journal.close()
    kept = [r for r in results if complete(r)]
    meta = {"scenarios_spec": spec, "seed": seed, "n_scenarios": len(scenarios), "n_complete": len(kept),
            "failed_scenarios": [r["index"] for r in results if not complete(r)], "env_kwargs": env_kwargs,
            "sampler": dataclasses.asdict(sampler),
            "controller_preset": preset_name(settings) if family == "cascade" else "nmpc", "action": action,
            "t_o_step": t_o_step if action == "t_o" else None, "arms": arms, "coarse_radius": COARSE_RADIUS,
            "crash_distance": crash_distance, "flights": sum(1 + len(arms) for _ in scenarios),
            "reused_scenarios": reused, "workers": workers,
            "flight_store": None if flights is None else dataclasses.asdict(flights.stats)}
    if switch_at is not None:
        meta.update(switch_meta(switch_at, settings.t_o, switching["target_estimate"], kept))
    table = reward_table(arms, ceiling_features(scenarios, kept, switch_at), kept, crash_distance, seed,
                         count_flat=switch_at is not None)
    meta["wall_time_s"] = round(time.time() - t_start, 1)
    return write_landscape(out, meta, table, scenarios, results, kept, make_plots, echo)


def complete(result: dict) -> bool:
    """Whether every flight of a landscape task's ``result`` succeeded (else its scenario is left out)."""
    return "arms" in result and "error" not in result["mpc"] and all("error" not in m for m in result["arms"])


def switch_options(switch_at: float | None, env_kwargs: dict) -> dict:
    """The task fields of a switching landscape (none without ``switch_at``, so that the tasks, and the
    journal's keys, of a landscape flown from t = 0 stay as they were): the switch time, the env's
    ``t_o_range`` and its ``target_estimate`` (``ValueError`` unless a bool)."""
    if switch_at is None:
        return {}
    try:
        estimate = check_target_estimate(env_kwargs.get("target_estimate", False))
    except ValueError as error:
        raise ValueError(f"env kwargs: {error}") from None
    t_o_range = [float(v) for v in env_kwargs.get("t_o_range") or T_O_RANGE]
    return {"switch_at": switch_at, "t_o_range": t_o_range, "target_estimate": estimate}


def switch_meta(switch_at: float, base_t_o: float, target_estimate: bool, kept: list[dict]) -> dict:
    """What a switching landscape states: the switch time, the base ``t_o``, the feature set, and how
    many complete scenarios were first crossed by the switch (the same flight in every arm until then)."""
    reached = sum(1 for r in kept if r["arms"] and r["arms"][0]["first_crossing"] is not None
                  and r["arms"][0]["first_crossing"] <= switch_at + 1e-9)
    return {"switch_at": switch_at, "base_t_o": float(base_t_o), "features": "in_flight",
            "n_features": N_OBSERVATION + (N_TARGET_ESTIMATE if target_estimate else 0),
            "target_estimate": target_estimate, "reached_before_switch": reached}


def ceiling_features(scenarios: list[dict], kept: list[dict], switch_at: float | None) -> np.ndarray:
    """``(n, d)`` features of the complete scenarios ``kept`` for the ceiling: the t = 0 features of
    ``FlightTime-v0`` without a switch, else the in-flight features each task recorded at the switch."""
    if switch_at is None:
        return np.array([context_features(Scenario.from_dict(scenarios[r["index"]])) for r in kept], float)
    return np.array([r["features"] for r in kept], float).reshape(len(kept), -1)


def reward_table(arms: list[dict], features: np.ndarray, kept: list[dict], crash_distance: float,
                 seed: int, count_flat: bool = False) -> dict:
    """Per reward of :data:`impc_gym.core.rewards.REWARDS`, :func:`analyse`'s row of the complete scenarios'
    results ``kept`` (``None`` with fewer than 4 of them).

    Args:
        arms: the arms.
        features: ``(len(kept), d)`` the ceiling's features (:func:`ceiling_features`).
        kept: the complete scenarios' task results.
        crash_distance: of the rewards' crash penalty, m.
        seed: of the split and of the bootstrap.
        count_flat: add ``flat_rows``, the scenarios whose reward is the same in every arm.
    """
    entries = [r["arms"] for r in kept]
    table = {}
    for reward in REWARDS:
        rewards = reward_matrix(entries, reward, crash_distance)
        mpc = np.array([reward_value(reward, r["mpc"], crash_distance) for r in kept], float)
        table[reward] = analyse(arms, features, rewards, mpc, seed) if len(kept) >= 4 else None
        if count_flat and table[reward] is not None:
            table[reward]["flat_rows"] = int(np.sum(np.ptp(rewards, axis=1) == 0))
    return table


def write_landscape(out: Path, meta: dict, table: dict, scenarios: list[dict], results: list[dict],
                    kept: list[dict], make_plots: bool, echo: bool) -> dict:
    """Write ``landscape.json``, ``summary.json``, ``landscape.md`` and the plots into ``out``; returns
    the summary.

    Args:
        out: the output folder (absolute).
        meta: what was flown (the fields both files share).
        table: :func:`reward_table`'s.
        scenarios: the scenario dicts.
        results: every task's result, in order.
        kept: the complete ones.
        make_plots: draw :func:`plot_curves`.
        echo: print the table.
    """
    curves = {**meta, "scenarios": scenarios, "results": results}
    summary = {**meta, "table": table}
    md = markdown(summary)
    if make_plots and kept:
        summary["plots"] = plot_curves(out, meta["arms"], kept, meta["crash_distance"])
        md += "\nPlots: " + ", ".join(f"`{p}`" for p in summary["plots"]) + ".\n"
    atomic_write_text(out / LANDSCAPE_FILE, strict_json(curves))
    atomic_write_text(out / "summary.json", strict_json(summary, indent=1))
    atomic_write_text(out / "landscape.md", md)
    if echo:
        print(md)
    return summary


# ---------------------------------------------------------------------------------------------- output
SIGNED = "{:+.3f}"
"""The format of the landscape's gains (s), signed: a gain and a loss read apart."""


def _arm_text(arm: dict, action: str) -> str:
    return f"{arm['t_o']:g}" if action == "t_o" else f"{arm['t_o']:g} / {arm['alpha']:g} / {arm['q_i']:g}"


def feature_set(summary: dict) -> str:
    """The ceiling's feature set of a landscape summary, short: ``t = 0`` or ``at T s (rows)``."""
    if summary.get("switch_at") is None:
        return "t = 0"
    return f"at {summary['switch_at']:g} s ({summary['n_features']})"


def feature_text(summary: dict) -> str:
    """The ceiling's feature set of a landscape summary, in words."""
    if summary.get("switch_at") is None:
        return "t = 0 features"
    extra = " + the target's estimated acceleration and a measured flag" if summary["target_estimate"] else ""
    return (f"in-flight features at t = {summary['switch_at']:g} s (FlightTimeAdaptive-v0's observation of the "
            f"base flight{extra}: {summary['n_features']} rows)")


def switch_text(summary: dict) -> str:
    """The markdown sentences of a switching landscape (empty without a switch)."""
    if summary.get("switch_at") is None:
        return ""
    flat = {reward: row["flat_rows"] for reward, row in summary["table"].items() if row and "flat_rows" in row}
    return (f" Every arm flew t_o = {summary['base_t_o']:g} s (the settings' t_o) until t = {summary['switch_at']:g} s, "
            f"then its own t_o: the ceiling bounds a policy that re-chooses t_o once, there. "
            f"{summary['reached_before_switch']} of {summary['n_complete']} scenarios were first crossed by then "
            "(kept, flat in flight_time); scenarios with the same reward in every arm: "
            + (", ".join(f"{reward} {n}" for reward, n in flat.items()) or "none") + ".")


def store_text(summary: dict) -> str:
    """The sentence on the flight store of a landscape summary (empty for those that predate it)."""
    if "flight_store" not in summary:
        return ""
    store = summary["flight_store"]
    return " " + (StoreStats(**store).describe() if store else "Flight store not used.")


def markdown(summary: dict) -> str:
    """The landscape table (one row per reward) with how it was made."""
    action = summary["action"]
    shown = shown_predictors([summary])
    arm_head = "best fixed t_o (s)" if action == "t_o" else "best fixed t_o / alpha / q_i"
    lines = [f"# Landscape: {summary['scenarios_spec']} (seed {summary['seed']}), controller "
             f"`{summary['controller_preset']}`, action `{action}`", "",
             f"{summary['n_complete']} of {summary['n_scenarios']} scenarios complete, {len(summary['arms'])} arms + MPC, "
             f"{summary['flights']} full flights in {summary['wall_time_s']:.0f} s with {summary['workers']} worker(s)"
             f"{' (' + str(summary['reused_scenarios']) + ' scenarios read from tasks.jsonl)' if summary['reused_scenarios'] else ''}. "
             f"Sampler: {summary['sampler']}.{store_text(summary)}", "",
             "Rewards are minus the metric (s, m s or m s^2), penalties for unreached flights included "
             "(impc_gym/core/rewards.py). Oracle gain: mean over scenarios of (best arm per scenario - best fixed arm), "
             "paired 95 % BCa CI; % of the best fixed arm's mean. Ceiling share: the share of the oracle's gain over "
             f"the best fixed arm captured on held-out halves by {' / '.join(PREDICTOR_LABELS[p] for p in shown)} fitted "
             f"on the other half's curves from the {feature_text(summary)}, 95 % BCa CI.{switch_text(summary)}", "",
             f"| reward | MPC | {arm_head} | best fixed | oracle | oracle gain [CI] | gain % | extrema (mean; >= 2) | "
             + " | ".join(f"ceiling {PREDICTOR_LABELS[p]} [CI]" for p in shown) + " |", "|" + "---|" * (8 + len(shown))]
    for reward, row in summary["table"].items():
        if row is None:
            lines.append(f"| {reward} | too few complete scenarios |" + " |" * (6 + len(shown)))
            continue
        extrema = (f"{row['interior_extrema_mean']:.1f}; {row['two_or_more_extrema']:.0%}"
                   if "interior_extrema_mean" in row else "—")
        ceilings = [format_interval(row["ceilings"][p]["share"], "{:.2f}") if p in row["ceilings"] else "—" for p in shown]
        lines.append("| " + " | ".join([
            reward, "—" if row["mpc_reward"] is None else f"{row['mpc_reward']:.3f}",
            _arm_text(row["best_fixed"], action), f"{row['best_fixed_reward']:.3f}", f"{row['oracle_reward']:.3f}",
            format_interval(row["oracle_gain"], SIGNED), "—" if row["oracle_gain_pct"] is None else f"{row['oracle_gain_pct']:.1f} %",
            extrema, *ceilings]) + " |")
    return "\n".join(lines) + "\n"


def plot_curves(out: Path, arms: list[dict], kept: list[dict], crash_distance: float) -> list[str]:
    """One figure per reward: the metric (minus the reward) against ``t_o`` for the first
    :data:`PLOTTED_SCENARIOS` complete scenarios, one line per ``(alpha, q_i)``, the MPC dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _t_o_groups(arms)
    shown = kept[:PLOTTED_SCENARIOS]
    cols = 4
    rows = int(math.ceil(len(shown) / cols))
    made = []
    for reward in REWARDS:
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
        for ax, r in zip(axes.flat, shown):
            for (alpha, q_i), idx in groups.items():
                ax.plot([arms[i]["t_o"] for i in idx], [-reward_value(reward, r["arms"][i], crash_distance) for i in idx],
                        lw=1, label=None if len(groups) == 1 else f"a {alpha:g}, q {q_i:g}")
            ax.axhline(-reward_value(reward, r["mpc"], crash_distance), color="k", ls="--", lw=0.8)
            ax.set_title(f"scenario {r['index']}", fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(shown):]:
            ax.set_visible(False)
        if len(groups) > 1:
            axes.flat[0].legend(fontsize=5)
        fig.supxlabel("t_o (s)")
        fig.supylabel(f"{reward} (minus the reward; MPC dashed)")
        made.append(save_figure(fig, out, f"landscape_{reward}.png"))
    return made


# ---------------------------------------------------------------------------------------------- several runs
QUALIFYING_GAIN_PCT = 5.0
"""Oracle gain (% of the best fixed arm) from which a cell is worth an agent study (with a ceiling
share whose CI lies above 0)."""


def qualifies(row: dict) -> bool:
    """Whether a table row has an oracle gain of at least :data:`QUALIFYING_GAIN_PCT` % and a
    predictor whose ceiling share has a CI above 0."""
    return (row["oracle_gain_pct"] or 0.0) >= QUALIFYING_GAIN_PCT and any(above_zero(c["share"]) for c in row["ceilings"].values())


def controller_label(summary: dict) -> str:
    """The controller of a landscape's ``summary.json`` for a table: the cascade's structural preset
    (or ``nmpc``), and the env config's named preset where it names another (``tuned (tuned_impc)``),
    since the structural preset alone does not say which weights, ``alpha`` and ``q_i`` flew."""
    settings = (summary.get("env_kwargs") or {}).get("controller_settings")
    named = settings.get("preset") if isinstance(settings, dict) else None
    base = summary["controller_preset"]
    return base if named in (None, base) else f"{base} ({named})"


def shown_predictors(summaries: list[dict]) -> list[str]:
    """The :data:`PREDICTORS` whose ceiling some row of ``summaries`` holds (a landscape made before a
    predictor existed has no column of it), in their order."""
    held = {p for s in summaries for row in s["table"].values() if row for p in row.get("ceilings", {})}
    return [p for p in PREDICTORS if p in held]


def combined_table(summaries: list[dict]) -> str:
    """One markdown table of several landscapes' ``summary.json`` (controller x sampler x reward)."""
    shown = shown_predictors(summaries)
    lines = ["| controller | sampler | action | features | N | reward | best fixed | best fixed - MPC [CI] | oracle gain [CI] "
             "| gain % | >= 2 extrema | " + " | ".join(f"ceiling {PREDICTOR_LABELS[p]} [CI]" for p in shown) + " | qualifies |",
             "|" + "---|" * (12 + len(shown))]
    for s in summaries:
        sampler = s["env_kwargs"].get("scenario_sampler")
        sampler = sampler if isinstance(sampler, str) else ("default" if sampler in (None, True) else "custom")
        for reward, row in s["table"].items():
            if row is None:
                continue
            extrema = f"{row['two_or_more_extrema']:.0%}" if "two_or_more_extrema" in row else "—"
            lines.append("| " + " | ".join([
                controller_label(s), sampler, s["action"], feature_set(s), str(row["n"]), reward, _arm_text(row["best_fixed"], s["action"]),
                format_interval(row["best_fixed_vs_mpc"], SIGNED), format_interval(row["oracle_gain"], SIGNED), f"{row['oracle_gain_pct']:.1f}", extrema,
                *(format_interval(row["ceilings"][p]["share"], "{:.2f}") if p in row["ceilings"] else "—" for p in shown),
                "yes" if qualifies(row) else "no"]) + " |")
    return "\n".join(lines) + "\n"


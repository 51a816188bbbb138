"""The ``t_o`` landscape (``evaluate.py landscape``): every scenario flown with the MPC and with the
IMPC at every arm of a grid of settings, and how much of a per-scenario oracle's gain a predictor
could capture from the scenario's features.

:func:`run_landscape` loads the scenarios, flies one task per scenario through
:func:`impc_gym.experiments.common.tasks.run_tasks` (a process pool or Ray, the ``tasks.jsonl``
journal so an interrupted run resumes, the flight store so a flight is flown once), and writes the
curves and the table. The parts, one job each:

* :mod:`.landscape_flights`: the arms (``t_o`` alone, or ``t_o`` x ``alpha`` x ``q_i``) and one
  scenario's full flights, optionally re-choosing ``t_o`` once at ``switch_at``;
* :mod:`.landscape_analysis`: per reward, the best fixed arm, the oracle and its gain, the curves'
  smoothness and the full-information ceilings (:mod:`impc_gym.experiments.common.ceilings`);
* :mod:`.landscape_report`: ``landscape.json``, ``summary.json``, ``landscape.md``, the plots, and the
  table of several landscapes.

A failed flight is an ``error`` entry and its scenario is left out of the analysis (counted), never
an abort. What the study found, and how to read its table, is ``docs/landscape.md``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

from impc_gym.controllers.cascade.settings import preset_name
from impc_gym.core.rewards import COARSE_RADIUS
from impc_gym.envs.adaptive import N_OBSERVATION, N_TARGET_ESTIMATE
from impc_gym.envs.base import resolve_controller, resolve_sampler
from impc_gym.experiments.common.scenario_sets import load_scenarios
from impc_gym.experiments.common.tasks import TASKS_FILE, TaskJournal, run_tasks
from impc_gym.experiments.studies.landscape_analysis import ceiling_features, complete, reward_table
from impc_gym.experiments.studies.landscape_flights import (
    DEFAULT_T_O_STEP,
    arm_grid,
    check_switch,
    family_settings,
    fly_landscape_task,
    switch_options,
)
from impc_gym.experiments.studies.landscape_report import LANDSCAPE_FILE, write_landscape
from impc_gym.simulation.flight import SimConfig
from impc_gym.simulation.store import FlightStore
from impc_gym.utils.files import check_output, holds_output, prepare_output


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
            :func:`impc_gym.experiments.common.scenario_sets.load_scenarios`.
        seed: seed of ``random:N`` (the TEST stream), of the halves' split and of the bootstrap.
        out_dir: output directory, held for the whole call (:func:`impc_gym.utils.files.output_lock`); one
            holding a landscape is refused unless ``resume`` (reuse its ``tasks.jsonl``) or
            ``overwrite`` (move it aside to ``<out>.old-N`` once every input is checked).
        env_kwargs: ``scenario_sampler``, ``controller`` (``"cascade"`` or ``"nmpc"``) and
            ``controller_settings`` (an env config's); others are ignored.
        action: ``"t_o"`` or ``"schedule"`` (:func:`arm_grid`).
        t_o_step: step of the ``t_o`` grid, s.
        workers: processes of :func:`~impc_gym.experiments.common.tasks.run_tasks`, or the CPUs of a local Ray.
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


def switch_meta(switch_at: float, base_t_o: float, target_estimate: bool, kept: list[dict]) -> dict:
    """What a switching landscape states: the switch time, the base ``t_o``, the feature set, and how
    many complete scenarios were first crossed by the switch (the same flight in every arm until then)."""
    reached = sum(1 for r in kept if r["arms"] and r["arms"][0]["first_crossing"] is not None
                  and r["arms"][0]["first_crossing"] <= switch_at + 1e-9)
    return {"switch_at": switch_at, "base_t_o": float(base_t_o), "features": "in_flight",
            "n_features": N_OBSERVATION + (N_TARGET_ESTIMATE if target_estimate else 0),
            "target_estimate": target_estimate, "reached_before_switch": reached}

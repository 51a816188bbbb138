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
from impc_gym.envs.config import resolve_controller, resolve_sampler
from impc_gym.experiments.common.options import RunOptions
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


@dataclasses.dataclass(frozen=True)
class LandscapeOptions:
    """What a landscape flies and writes (``evaluate.py landscape``' options beyond
    :class:`~impc_gym.experiments.common.options.RunOptions`)."""

    action: str = "t_o"
    """``"t_o"`` (the ``t_o`` grid) or ``"schedule"`` (``t_o`` x ``alpha`` x ``q_i``; :func:`~.landscape_flights.arm_grid`)."""
    t_o_step: float = DEFAULT_T_O_STEP
    """Step of the ``t_o`` grid over :data:`~impc_gym.core.schedule.T_O_RANGE`, s (action ``t_o``)."""
    switch_at: float | None = None
    """``None``: the arms flown from t = 0 and the ceilings fitted on the t = 0 features; else the flight
    time (s, a multiple of the control step) at which each arm's ``t_o`` replaces the base, the ceilings
    fitted on the in-flight features then (21 rows with the env kwarg ``target_estimate``)."""
    make_plots: bool = True
    """Draw one figure per reward."""
    echo: bool = True
    """Print the table."""
    store: bool = True
    """Read and write the flight store (:mod:`impc_gym.simulation.store`); ``False`` flies everything."""


@holds_output("out_dir")
def run_landscape(spec: str, seed: int, out_dir: str | os.PathLike, env_kwargs: dict | None = None,
                  options: LandscapeOptions = LandscapeOptions(), run: RunOptions = RunOptions()) -> dict:
    """Fly the landscape of ``spec``'s scenarios and write ``landscape.json`` (the curves),
    ``summary.json`` and ``landscape.md`` (the table) and ``landscape_<reward>.png`` into ``out_dir``.

    Args:
        spec: ``random:N`` (drawn from the env config's sampler), ``paper`` or a JSON scenario file, as
            :func:`impc_gym.experiments.common.scenario_sets.load_scenarios`.
        seed: seed of ``random:N`` (the TEST stream), of the halves' split and of the bootstrap.
        out_dir: output directory, held for the whole call (:func:`impc_gym.utils.files.output_lock`); one
            holding a landscape is refused unless ``run.resume`` (reuse its ``tasks.jsonl``) or
            ``run.overwrite`` (move it aside to ``<out>.old-N`` once every input is checked).
        env_kwargs: ``scenario_sampler``, ``controller`` (``"cascade"`` or ``"nmpc"``) and
            ``controller_settings`` (an env config's); others are ignored.
        options: the grid, the switch and the outputs (:class:`LandscapeOptions`).
        run: where the scenarios fly (one task per scenario, its whole grid; the curves do not depend
            on it) and the progress bar.
    """
    t_start = time.time()
    out = Path(out_dir)
    held = [n for n in (LANDSCAPE_FILE, TASKS_FILE) if (out / n).exists()]
    check_output(out, held, run.resume, run.overwrite, "a landscape or evaluation")
    env_kwargs = dict(env_kwargs or {})
    sampler = resolve_sampler(env_kwargs.get("scenario_sampler") or True)
    family = resolve_controller(env_kwargs.get("controller"))
    settings = family_settings(env_kwargs.get("controller_settings"), family)
    action = options.action
    arms = arm_grid(action, settings, options.t_o_step)
    switch_at = check_switch(options.switch_at, action, settings.control_dt)
    switching = switch_options(switch_at, env_kwargs)
    scenarios = load_scenarios(spec, seed, sampler)
    crash_distance = SimConfig().crash_distance
    settings_dict = dataclasses.asdict(settings)
    tasks = [{"kind": "landscape", "index": i, "scenario": s, "controller": family, "controller_settings": settings_dict,
              "arms": arms, **switching,
              "coarse_radius": COARSE_RADIUS} for i, s in enumerate(scenarios)]
    out = prepare_output(out, held, run.overwrite, "a landscape or evaluation", options.echo)
    journal = TaskJournal(out, run.resume)
    reused = sum(TaskJournal.key(t) in journal.done for t in tasks)
    flights = FlightStore() if options.store else None
    try:
        results = run_tasks(fly_landscape_task, tasks, run, "landscape", journal, store=flights)
    finally:
        journal.close()
    kept = [r for r in results if complete(r)]
    meta = {"scenarios_spec": spec, "seed": seed, "n_scenarios": len(scenarios), "n_complete": len(kept),
            "failed_scenarios": [r["index"] for r in results if not complete(r)], "env_kwargs": env_kwargs,
            "sampler": dataclasses.asdict(sampler),
            "controller_preset": preset_name(settings) if family == "cascade" else "nmpc", "action": action,
            "t_o_step": options.t_o_step if action == "t_o" else None, "arms": arms, "coarse_radius": COARSE_RADIUS,
            "crash_distance": crash_distance, "flights": sum(1 + len(arms) for _ in scenarios),
            "reused_scenarios": reused, "workers": run.workers,
            "flight_store": None if flights is None else dataclasses.asdict(flights.stats)}
    if switch_at is not None:
        meta.update(switch_meta(switch_at, settings.t_o, switching["target_estimate"], kept))
    table = reward_table(arms, ceiling_features(scenarios, kept, switch_at), kept, crash_distance, seed,
                         count_flat=switch_at is not None)
    meta["wall_time_s"] = round(time.time() - t_start, 1)
    return write_landscape(out, meta, table, scenarios, results, kept, options.make_plots, options.echo)


def switch_meta(switch_at: float, base_t_o: float, target_estimate: bool, kept: list[dict]) -> dict:
    """What a switching landscape states: the switch time, the base ``t_o``, the feature set, and how
    many complete scenarios were first crossed by the switch (the same flight in every arm until then)."""
    reached = sum(1 for r in kept if r["arms"] and r["arms"][0]["first_crossing"] is not None
                  and r["arms"][0]["first_crossing"] <= switch_at + 1e-9)
    return {"switch_at": switch_at, "base_t_o": float(base_t_o), "features": "in_flight",
            "n_features": N_OBSERVATION + (N_TARGET_ESTIMATE if target_estimate else 0),
            "target_estimate": target_estimate, "reached_before_switch": reached}

"""Evaluation of learned ``t_o`` policies against fixed baselines, an oracle and the bound
(``evaluate.py policies``).

:func:`evaluate_policies` flies, on exactly the same scenarios:

* each policy (a ``train.py`` run, or one trained elsewhere, :mod:`agents.foreign`), seeing and
  acting exactly as in training: ``FlightTime-v0``'s observation and action map, or
  ``FlightTimeAdaptive-v0``'s for a run trained there (:mod:`.evaluation_flights`);
* the baselines of both protocols (:mod:`.baselines`: LQR, the cascade MPC, the full-state NMPC) and
  the IMPC at each ``t_o`` of the fixed grid;
* ``best_fixed``: the fixed ``t_o`` of the best mean reward on a separate tuning set;
* with a random tuning set, the contextual ceilings fitted with full information on the tuning sweep
  (:mod:`.contextual`): what a contextual policy could learn from that many scenarios;
* ``oracle``: per scenario the best ``t_o`` of a fine grid merged with the fixed one, the ceiling of
  every one-shot policy;
* ``bound``: the time-optimal intercept bound (:func:`impc_gym.simulation.bound.time_optimal_bound`);
  a failed solve is a row with an ``error``, never fatal.

Flights run the whole scenario duration, so that the error totals cover the whole flight (the sweeps
that only need the first crossing stop there). The reward is the env config's (``flight_time`` by
default), computed from each flight's log by :func:`impc_gym.core.rewards.reward_value`. Scenarios and
the tuning set come from their own seed streams (:mod:`impc_gym.core.seeding`), never a training one.

Three steps, each its own function: :func:`plan_evaluation` checks every input and builds the tasks
(one per scenario, :func:`~.evaluation_flights.fly_evaluation_task` through
:func:`~impc_gym.experiments.common.tasks.run_tasks`), :func:`choose_best_fixed` picks the best fixed
``t_o`` on the tuning set, and :func:`write_results` writes ``results.{json,md}`` and the figures.
``docs/evaluation.md`` says what every row means and how to read the tables.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np

from impc_gym.controllers.cascade.settings import MPCSettings, preset_name
from impc_gym.core import seeding
from impc_gym.core.rewards import DEFAULT_REWARD
from impc_gym.core.scenarios import MAX_SCENARIOS
from impc_gym.core.schedule import DEFAULT_T_O_GRID
from impc_gym.envs.config import resolve_controller, resolve_sampler, resolve_settings
from impc_gym.experiments.common.grids import DEFAULT_ORACLE_STEP, MAX_GRID_POINTS, oracle_grid
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.scenario_sets import load_scenarios, random_scenarios
from impc_gym.experiments.common.tasks import TASKS_FILE, TaskJournal, run_tasks
from impc_gym.experiments.evaluation.baselines import ROLE_LABELS
from impc_gym.experiments.evaluation.contextual import CEILINGS, contextual_fits
from impc_gym.experiments.evaluation.evaluation_flights import (
    BASELINES,
    fly_evaluation_task,
    lost_task,
    reusable,
    tuned_baselines,
)
from impc_gym.experiments.evaluation.evaluation_report import (
    TUNED_METHODS,
    markdown_table,
    plots,
    protocol_comparison,
    protocol_markdown,
    summarize,
    tuning_budgets,
)
from impc_gym.experiments.evaluation.policies import (
    ADAPTIVE_ENV,
    content_hash,
    find_model,
    observes_target_estimate,
    policy_content_hash,
    policy_names,
    policy_t_os,
    resolve_env_config,
    run_config,
    run_env_id,
)
from impc_gym.simulation.store import FlightStore, StoreStats
from impc_gym.utils.files import atomic_write_text, check_output, holds_output, prepare_output, strict_json
from impc_gym.utils.parallel import Backend, import_ray

DEFAULT_TUNING = 50
DEFAULT_BOUND_INTERVALS = 30
DEFAULT_BOUND_BUDGET = 4.0


@dataclasses.dataclass(frozen=True)
class EvaluationOptions:
    """What :func:`evaluate_policies` flies and writes (``evaluate.py policies``' options beyond
    :class:`~impc_gym.experiments.common.options.RunOptions`).

    Attributes:
        t_o_grid: the fixed IMPC ``t_o`` baselines, s.
        oracle_step: step of the oracle's ``t_o`` grid, s.
        tuning: size of the tuning set of a ``random:N`` evaluation.
        bound: fly the time-optimal bound.
        bound_intervals: its shooting intervals.
        bound_budget: its wall-time cap per solve, s.
        echo: print the markdown report.
        make_plots: write the figures.
        env_kwargs: ``scenario_sampler``, ``controller``, ``controller_settings``, ``reward`` (an env
            config's); ``None``: those the policies were trained with. Its ``target_estimate`` applies
            only to adaptive policies whose files do not say how they were trained.
        store: read and write the flight store (:mod:`impc_gym.simulation.store`, at its
            :func:`~impc_gym.simulation.store.store_root`): a flight already flown with the same engine,
            scenario and settings is taken from it; ``False`` flies everything.
    """

    t_o_grid: tuple[float, ...] = tuple(DEFAULT_T_O_GRID)
    oracle_step: float = DEFAULT_ORACLE_STEP
    tuning: int = DEFAULT_TUNING
    bound: bool = True
    bound_intervals: int = DEFAULT_BOUND_INTERVALS
    bound_budget: float = DEFAULT_BOUND_BUDGET
    echo: bool = True
    make_plots: bool = True
    env_kwargs: dict | None = None
    store: bool = True

    def flight_store(self) -> FlightStore | None:
        """The flight store these options fly with (``None``: none)."""
        return FlightStore() if self.store else None


@dataclasses.dataclass(frozen=True)
class EvaluationPlan:
    """Everything an evaluation flies, checked before anything flies (see :func:`plan_evaluation`)."""

    spec: str
    seed: int
    run_dirs: list[str]
    names: list[str]
    env_kwargs: dict
    family: str
    preset: str
    reward: str
    fixed: list[float]
    oracle_grid: list[float]
    scenarios: list[dict]
    tune: list[dict]
    tune_desc: str
    tasks: list[dict]

    @property
    def same(self) -> bool:
        """Whether the tuning set is the evaluation set itself (``paper``)."""
        return self.tune is self.scenarios


def tuning_scenarios(spec: str, seed: int, n: int, test: list[dict], sampler=None) -> tuple[list[dict], str]:
    """The tuning set of the best fixed ``t_o`` and its description: for ``paper`` the evaluation set
    ``test`` itself, else ``n`` scenarios of ``sampler`` from the TUNE stream of ``seed``."""
    if spec == "paper":
        return test, "the paper scenario itself"
    return (random_scenarios(n, seed, seeding.TUNE, sampler),
            f"random:{n}, seed {seed}, stream TUNE_STREAM={seeding.TUNE:#x}")


def plan_evaluation(run_dirs: list[str], spec: str, seed: int, options: EvaluationOptions) -> EvaluationPlan:
    """Check every input of an evaluation and build its tasks (one ``test`` task per evaluation
    scenario, one ``tune`` task per tuning scenario when the two sets differ); ``ValueError`` on a bad
    input. The one-shot policies choose their ``t_o`` here, so a task holds plain numbers.

    Args:
        run_dirs: the ``--policy`` paths.
        spec: the ``--scenarios`` spec (:func:`~impc_gym.experiments.common.scenario_sets.load_scenarios`).
        seed: of ``random:N`` and of the tuning set.
        options: the evaluation's options.
    """
    fixed = [float(t) for t in options.t_o_grid]
    if not 1 <= len(fixed) <= MAX_GRID_POINTS:
        raise ValueError(f"--t-o-grid: {len(fixed)} values; between 1 and {MAX_GRID_POINTS} are allowed")
    run_dirs = list(run_dirs)
    env_kwargs = resolve_env_config(run_dirs, options.env_kwargs)
    sampler = resolve_sampler(env_kwargs.get("scenario_sampler") or True)
    family = resolve_controller(env_kwargs.get("controller"))
    settings = resolve_settings(env_kwargs.get("controller_settings"), family)
    preset = preset_name(settings or MPCSettings()) if family == "cascade" else "nmpc"
    settings = {} if settings is None else dataclasses.asdict(settings)
    scenarios = load_scenarios(spec, seed, sampler)
    if not 1 <= options.tuning <= MAX_SCENARIOS:
        raise ValueError(f"--tuning must be in [1, {MAX_SCENARIOS}], got {options.tuning}")
    tune, tune_desc = tuning_scenarios(spec, seed, options.tuning, scenarios, sampler)
    names = policy_names(run_dirs)
    adaptive = {n: str(find_model(r)) for n, r in zip(names, run_dirs) if run_env_id(r) == ADAPTIVE_ENV}
    pol = policy_t_os({n: r for n, r in zip(names, run_dirs) if n not in adaptive}, scenarios)
    grid = oracle_grid(options.oracle_step, fixed)
    reward = env_kwargs.get("reward", DEFAULT_REWARD)
    if env_kwargs.get("action", "t_o") != "t_o":
        raise ValueError(f"--policy: runs with action {env_kwargs['action']!r} are not evaluated here yet (t_o only)")
    common = {"fixed": fixed, "controller": family, "controller_settings": settings, "reward": reward,
              "oracle_grid": grid, "bound": options.bound, "bound_intervals": options.bound_intervals,
              "bound_budget": options.bound_budget, "tuned": tuned_baselines()}
    estimating = sorted(n for n, r in zip(names, run_dirs) if n in adaptive and observes_target_estimate(r, options.env_kwargs))
    if estimating:  # only then: the tasks of every other evaluation keep their keys
        common["target_estimate_policies"] = estimating
    configuration = content_hash(env_kwargs)
    models = {n: {"model": policy_content_hash(find_model(r)), "config": content_hash(run_config(r))}
              for n, r in zip(names, run_dirs)}
    tasks = [{"kind": "test", "index": i, "scenario": s, "policies": {n: t[i] for n, t in pol.items()},
              "adaptive_policies": adaptive, "policy_sha256": models, "config_sha256": configuration, **common}
             for i, s in enumerate(scenarios)]
    if tune is not scenarios:
        tasks += [{"kind": "tune", "index": i, "scenario": s, "fixed": fixed, "controller": family,
                   "controller_settings": settings, "reward": reward, "config_sha256": configuration}
                  for i, s in enumerate(tune)]
    return EvaluationPlan(spec, seed, run_dirs, names, env_kwargs, family, preset, reward, fixed, grid,
                          scenarios, tune, tune_desc, tasks)


def choose_best_fixed(plan: EvaluationPlan, results: list[dict]) -> tuple[list[dict], dict[str, float], str]:
    """The best fixed ``t_o``: the highest mean reward on the tuning set (ties to the smaller ``t_o``).

    Args:
        plan: the evaluation's plan.
        results: the results of its tasks, in task order.

    Returns:
        The tuning rewards per tuning scenario (``{f"{t_o:g}": reward}``), the mean reward per fixed
        ``t_o`` and the best one's key.
    """
    if plan.same:
        tune_rewards = [{f"{t:g}": next((x["reward"] for x in r["rows"] if x["method"] == f"impc@{t:g}"), None)
                         for t in plan.fixed} for r in results if r["kind"] == "test"]
    else:
        tune_rewards = [r.get("rewards", {}) for r in results if r["kind"] == "tune"]

    def tmean(key):
        v = [d.get(key) for d in tune_rewards]
        v = [x for x in v if x is not None]
        return float(np.mean(v)) if v else -math.inf

    tune_means = {f"{t:g}": tmean(f"{t:g}") for t in plan.fixed}
    best_key = max(tune_means, key=lambda k: (tune_means[k], -float(k)))
    return tune_rewards, tune_means, best_key


def evaluation_rows(plan: EvaluationPlan, test: list[dict], best_key: str, fits: dict) -> list[dict]:
    """The rows of every method, by scenario: the flown ones, and those that copy a fixed ``t_o``'s
    rows (``best_fixed`` and the contextual ceilings)."""
    rows = [row for r in test for row in r["rows"]]
    rows += [{**r, "method": "best_fixed"} for r in list(rows) if r["method"] == f"impc@{best_key}"]
    by_key = {(r["scenario"], r["method"]): r for r in rows}
    for name, fit in fits.items():
        rows += [{**by_key[(i, f"impc@{t:g}")], "method": name} for i, t in enumerate(fit["t_o"])]
    rows.sort(key=lambda r: r["scenario"])
    return rows


def bound_violations(rows: list[dict], n_scenarios: int) -> list[dict]:
    """The scenarios where a flight reached its target before the time-optimal bound said it could."""
    violations = []
    for i in range(n_scenarios):
        b = next((r for r in rows if r["scenario"] == i and r["method"] == "bound" and r["reached"]), None)
        if b:
            worse = [r["method"] for r in rows if r["scenario"] == i and r["method"] != "bound" and r["reached"]
                     and r["flight_time"] is not None and r["flight_time"] < b["flight_time"]]
            if worse:
                violations.append({"scenario": i, "bound": b["flight_time"], "faster": worse})
    return violations


@holds_output("out_dir")
def evaluate_policies(run_dirs: list[str], spec: str, seed: int, out_dir: str | os.PathLike,
                      options: EvaluationOptions = EvaluationOptions(), run: RunOptions = RunOptions()) -> dict:
    """Fly every method on the scenarios of ``spec`` and write ``results.{json,md}`` and the plots into
    ``out_dir`` (see the module docstring); returns the content of ``results.json``.

    ``out_dir`` is held for the whole call (:func:`impc_gym.utils.files.output_lock`) and checked writable
    before anything flies; each finished scenario goes to its ``tasks.jsonl`` at once
    (:class:`~impc_gym.experiments.common.tasks.TaskJournal`), keyed by the task with the content hashes of the
    policies and of the resolved configuration. An ``out_dir`` holding an evaluation is refused unless
    ``run.resume`` (reuse its finished tasks) or ``run.overwrite`` (move it aside to
    ``<out>.old-N``, once every input is checked). ``results.json`` is strict JSON (non-finite values
    written as null and listed under ``nonfinite``). The rows are the same on every backend.

    Args:
        run_dirs: the policies (``--policy``).
        spec: the evaluation scenarios (``paper``, ``random:N`` or a JSON file).
        seed: of ``random:N`` and of the tuning set.
        out_dir: the output folder.
        options: what to fly and write (:class:`EvaluationOptions`).
        run: where the tasks fly, the progress bar, and ``resume`` / ``overwrite`` of ``out_dir``.
    """
    where = run.parallel()
    if where.name == "ray":
        import_ray()  # a missing extra is an error before anything is written
    t_start = time.time()
    out = Path(out_dir)
    held = [n for n in ("results.json", TASKS_FILE) if (out / n).exists()]
    check_output(out, held, run.resume, run.overwrite, "an evaluation")
    plan = plan_evaluation(run_dirs, spec, seed, options)
    out = prepare_output(out, held, run.overwrite, "an evaluation", options.echo)
    journal = TaskJournal(out, run.resume, reusable)
    store = options.flight_store()
    try:
        results = run_tasks(fly_evaluation_task, plan.tasks, run, "evaluate", journal, lost=lost_task, store=store)
    finally:
        journal.close()
    return write_results(out, plan, options, results, where, t_start, None if store is None else store.stats)


def write_results(out: Path, plan: EvaluationPlan, options: EvaluationOptions, results: list[dict],
                  where: Backend, t_start: float, store: StoreStats | None = None) -> dict:
    """Summarise the tasks' ``results`` and write ``results.{json,md}`` and the figures into ``out``;
    returns the content of ``results.json``.

    Args:
        out: the output folder (absolute).
        plan: the evaluation's plan.
        options: its options.
        results: its tasks' results, in task order.
        where: where the tasks flew.
        t_start: ``time.time()`` at the start, for the wall time.
        store: what the tasks got from the flight store (``None``: flown without it); recorded as
            ``flight_store`` (:class:`~impc_gym.simulation.store.StoreStats`' fields, or null).
    """
    test = [r for r in results if r["kind"] == "test"]
    tune_rewards, tune_means, best_key = choose_best_fixed(plan, results)
    fits = {} if plan.same else contextual_fits(plan.tune, tune_rewards, plan.fixed, plan.scenarios)
    rows = evaluation_rows(plan, test, best_key, fits)
    methods = ([f"policy:{n}" for n in plan.names] + ["best_fixed"] + list(fits)
               + ["oracle", *BASELINES, *TUNED_METHODS] + [f"impc@{t:g}" for t in plan.fixed]
               + (["bound"] if options.bound else []))
    summary = summarize(rows, methods, len(plan.scenarios))
    protocols = protocol_comparison(rows, plan.family)
    budgets = tuning_budgets()
    bound_viol = bound_violations(rows, len(plan.scenarios))  # the sure invariant
    wall = time.time() - t_start
    result = {
        "scenarios_spec": plan.spec, "seed": plan.seed, "n_scenarios": len(plan.scenarios),
        "policies": dict(zip(plan.names, plan.run_dirs)), "env_kwargs": plan.env_kwargs,
        "controller_preset": plan.preset, "fixed_grid": plan.fixed, "oracle_grid": plan.oracle_grid,
        "oracle_step": options.oracle_step,
        "tuning": {"set": plan.tune_desc, "n": len(plan.tune), "mean_reward": tune_means,
                   "best_fixed_t_o": float(best_key)},
        **{name: ({k: v for k, v in fits[name].items() if k != "t_o"} if name in fits else None) for name in CEILINGS},
        "seed_streams": {"test": seeding.TEST, "tune": seeding.TUNE,
                         "rule": "default_rng(SeedSequence(seed, spawn_key=(stream,)))"},
        "bound": {"mode": "intercept", "intervals": options.bound_intervals, "time_budget_s": options.bound_budget,
                  "enabled": options.bound, "faster_than_bound": bound_viol},
        "protocols": protocols, "tuning_budgets": budgets,
        "workers": where.workers, "backend": where.describe(), "wall_time_s": round(wall, 1),
        "flight_store": None if store is None else dataclasses.asdict(store), "summary": summary,
        "rows": rows, "oracle_rewards": [r["oracle_rewards"] for r in test], "scenarios": plan.scenarios,
    }
    md = results_markdown(plan, options, result, fits, wall, where)
    if options.make_plots:
        made = plots(out, rows, methods, plan.names, list(plan.run_dirs))
        md += ["", "Plots: " + ", ".join(f"`{p}`" for p in made) + "."]
        result["plots"] = made
    atomic_write_text(out / "results.md", "\n".join(md) + "\n")
    atomic_write_text(out / "results.json", strict_json(result, indent=1))
    if options.echo:
        print("\n".join(md))
    return result


def results_markdown(plan: EvaluationPlan, options: EvaluationOptions, result: dict, fits: dict, wall: float,
                     where: Backend) -> list[str]:
    """The lines of ``results.md`` (before the list of figures): what was flown, the results table, the
    protocols' comparison and the tuning set's choice."""
    rows, grid, budgets = result["rows"], plan.oracle_grid, result["tuning_budgets"]
    tune_means, best_key = result["tuning"]["mean_reward"], f"{result['tuning']['best_fixed_t_o']:g}"
    return [f"# Policy evaluation: {plan.spec} (seed {plan.seed}, {len(plan.scenarios)} scenarios)", "",
            f"Env kwargs (scenario sampler, controller settings of every controller): {plan.env_kwargs or 'the defaults'}; "
            f"controller preset: `{plan.preset}`.", "",
            f"Policies: {', '.join(f'`{n}` ({d})' for n, d in zip(plan.names, plan.run_dirs)) or 'none'}. "
            f"Best fixed t_o = {best_key} s, chosen on the tuning set ({plan.tune_desc}). Oracle: best t_o of "
            f"{grid[0]:g}..{grid[-1]:g} step {options.oracle_step:g} (plus the fixed grid) per scenario. Bound: "
            f"time-optimal intercept, {options.bound_intervals} intervals, {options.bound_budget:g} s cap.", "",
            f"Mean [95 % bootstrap CI]. Reward = FlightTime-v0's `{plan.reward}` (impc_gym/core/rewards.py, penalties "
            "included); Δreward: paired per scenario (positive = better than the reference); total errors over the "
            "whole flight; oracle gain captured = (policy - best fixed) / (oracle - best fixed) in mean reward.", "",
            markdown_table(result["summary"]), "",
            "## Baselines under both protocols", "",
            "Shared weights: the LQR and MPC fly the env config's cascade settings, the NMPC its own, best fixed J_i "
            "is `best_fixed`. Each tuned: every controller's preset of `impc-tune` (the same objective, tuning "
            "scenarios and flights for each), best fixed J_i with t_o, alpha and q_i tuned on the tuned MPC / NMPC. "
            "Each flight scored as the tuning objective scores it (never reached / settled: duration + 1 s; crash: "
            "2 x duration); negative: the first is faster.", "",
            protocol_markdown(result["protocols"]), "",
            "Tuning flights per controller: " + "; ".join(
                f"{ROLE_LABELS[role]} {b['flights']} ({b['trials']} trials x {b['scenarios']} scenarios)"
                for role, b in budgets.items()) + ".", "",
            f"Tuning-set mean reward per fixed t_o: {', '.join(f'{k}: {v:.3f}' for k, v in tune_means.items())}.", "",
            *([f"contextual_fit: LinUCB's per-arm ridge model ({fits['contextual_fit']['settings']}); contextual_knn: "
               f"the best fixed t_o over the {fits['contextual_knn']['settings']['k']} nearest tuning scenarios; "
               "contextual_gpr: GP regression of the reward curves; all "
               f"fitted with full information on {fits['contextual_fit']['n_fit']} tuning scenarios x "
               f"{len(plan.fixed)} fixed t_o = {fits['contextual_fit']['n_fit'] * len(plan.fixed)} flights.", ""]
              if fits else []),
            f"Rows with errors: {sum(r.get('error') is not None and r['method'] != 'bound' for r in rows)}; "
            f"bound failures: {sum(r['method'] == 'bound' and not r['reached'] for r in rows)}; "
            f"scenarios where a flight beat the bound: {len(result['bound']['faster_than_bound'])}.", "",
            f"Wall time {wall:.1f} s ({where.describe()}). "
            + (StoreStats(**result["flight_store"]).describe() if result["flight_store"] else "Flight store not used.")]

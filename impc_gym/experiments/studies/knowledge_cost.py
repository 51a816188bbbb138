"""The cost of not knowing the target's future: every baseline flies each scenario twice, as drawn
(a ``target_knowledge: "measured"`` scenario: the controller sees measurements and predicts) and as
its *trajectory twin* (the same scenario with the knowledge fields removed: the whole future known).
Everything else of the two flights is the same: the scenario, its seeds, the controller and its
settings, so the per-scenario difference is what the knowledge alone changes.

The flights are the policy evaluation's (:mod:`impc_gym.experiments.evaluation.policy_eval`), without policies,
bound or oracle sweep: its plan, its worker (:func:`~impc_gym.experiments.evaluation.evaluation_flights.fly_evaluation_task`),
its task journal and resume, and its two protocols' baselines
(:func:`~impc_gym.experiments.evaluation.evaluation_report.protocol_methods`; under shared weights the best
fixed ``J_i`` is the ``t_o`` of the fixed grid that is best on the tuning set, which is flown as
drawn only, and the twin flies that same ``t_o``).

Per protocol and baseline, for each knowledge: reach rate (with its interval), crashes, mean first
crossing over the reached flights and mean settling time over the settled ones; and the paired
difference ``measured - trajectory`` of each metric over the scenarios where both flights got there,
with its 95 % BCa interval (:func:`~impc_gym.experiments.common.stats.bootstrap_mean`). Each metric's
scenarios fall in exactly one *pair set*: both got there, only the measured flight, only the twin,
neither, or a flight failed; their counts add up to the number of scenarios.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

from impc_gym.core.scenarios import KNOWLEDGE_DEFAULTS
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.stats import bootstrap_mean, format_interval, format_rate
from impc_gym.experiments.common.tasks import TASKS_FILE, TaskJournal, run_tasks
from impc_gym.experiments.evaluation.baselines import METRICS, PROTOCOL_LABELS, ROLE_LABELS, ROLES
from impc_gym.experiments.evaluation.evaluation_flights import fly_evaluation_task as fly_task
from impc_gym.experiments.evaluation.evaluation_flights import lost_task, reusable
from impc_gym.experiments.evaluation.evaluation_report import protocol_methods
from impc_gym.experiments.evaluation.policy_eval import (
    EvaluationOptions,
    EvaluationPlan,
    choose_best_fixed,
    evaluation_rows,
    plan_evaluation,
)
from impc_gym.simulation.store import StoreStats
from impc_gym.utils.files import atomic_write_text, check_output, holds_output, prepare_output, strict_json
from impc_gym.utils.parallel import import_ray

KNOWLEDGE = ("measured", "trajectory")
"""The two flights of a scenario: as drawn (measured) and its trajectory twin."""
PAIR_SETS = ("both", "measured_only", "trajectory_only", "neither", "failed")
"""Where each scenario falls for a metric (module docstring)."""
METRIC_LABELS = {"flight_time": "first crossing", "settling_time": "settling time"}


def trajectory_twin(scenario: dict) -> dict:
    """``scenario`` (a scenario dict) without its knowledge fields: the same flight with the target's
    whole future known, every other field (and so every seed) unchanged."""
    return {key: value for key, value in scenario.items() if key not in KNOWLEDGE_DEFAULTS}


def plan_knowledge_cost(spec: str, seed: int, options: EvaluationOptions) -> tuple[EvaluationPlan, list[dict]]:
    """The policy evaluation's plan of ``spec`` without policies and bound, and the tasks: every
    evaluation scenario as drawn, then every twin, then the tuning set (as drawn); ``ValueError`` when
    no scenario is measured (its twin would be itself).

    Args:
        spec: the ``--scenarios`` spec.
        seed: of ``random:N`` and of the tuning set.
        options: the evaluation's options (``bound`` and ``oracle_step`` are not used: the oracle
            rows the worker writes are those of the fixed grid).
    """
    plan = plan_evaluation([], spec, seed, dataclasses.replace(options, bound=False))
    if not any(scenario.get("target_knowledge") == "measured" for scenario in plan.scenarios):
        raise ValueError(f"--scenarios {spec}: no scenario has target_knowledge 'measured', so flying it with the "
                         "trajectory known changes nothing; use --sampler pursuit or a scenario file of measured ones")
    tests = [{**task, "oracle_grid": plan.fixed, "knowledge": KNOWLEDGE[0]} for task in plan.tasks if task["kind"] == "test"]
    twins = [{**task, "scenario": trajectory_twin(task["scenario"]), "knowledge": KNOWLEDGE[1]} for task in tests]
    return plan, tests + twins + [task for task in plan.tasks if task["kind"] == "tune"]


def got_there(row: dict, metric: str) -> bool:
    """Whether a flight (a row without error) has ``metric``: it reached (first crossing), or it
    settled without crashing (settling time)."""
    return row[metric] is not None and not (metric == "settling_time" and row["crashed"])


def pair_set(measured: dict | None, trajectory: dict | None, metric: str) -> str:
    """Which of :data:`PAIR_SETS` a scenario's two flights fall in for ``metric`` (:func:`got_there`);
    a failed or missing flight makes it ``failed``."""
    if measured is None or trajectory is None or measured.get("error") or trajectory.get("error"):
        return "failed"
    return {(True, True): "both", (True, False): "measured_only", (False, True): "trajectory_only",
            (False, False): "neither"}[(got_there(measured, metric), got_there(trajectory, metric))]


def knowledge_stats(rows: list[dict | None]) -> dict:
    """One knowledge's figures of one baseline from its rows (``None``: missing): flights, failures,
    reached and crashed counts, the reach rate and the mean of each metric over its own flights that
    got there (:func:`got_there`), whatever the twin did."""
    flown = [row for row in rows if row is not None and not row.get("error")]
    out: dict[str, Any] = {"flights": len(flown), "failed": len(rows) - len(flown),
                           "reached": sum(row["reached"] for row in flown), "crashed": sum(row["crashed"] for row in flown),
                           "reach_rate": bootstrap_mean([float(row["reached"]) for row in flown])}
    for metric in METRICS:
        out[metric] = bootstrap_mean([row[metric] for row in flown if got_there(row, metric)])
    return out


def role_cost(measured: list[dict | None], trajectory: list[dict | None]) -> dict:
    """A baseline's figures (module docstring) from its rows per scenario, as drawn and as twins
    (``None`` for a missing row)."""
    sets = {metric: [pair_set(m, t, metric) for m, t in zip(measured, trajectory)] for metric in METRICS}
    cost = {}
    for metric in METRICS:
        both = [(m, t) for m, t, where in zip(measured, trajectory, sets[metric]) if where == "both"]
        cost[metric] = {"difference": bootstrap_mean([m[metric] - t[metric] for m, t in both]),
                        "pair_sets": {name: sets[metric].count(name) for name in PAIR_SETS}}
    return {"n": len(measured), **{knowledge: knowledge_stats(rows) for knowledge, rows in zip(KNOWLEDGE, (measured, trajectory))},
            "cost": cost}


def knowledge_summary(rows: list[dict], n_scenarios: int, family: str) -> dict:
    """``{protocol: {role: role_cost(...) or None}}`` of :func:`protocol_methods` (``None``: the
    protocol has no row of that role, as the NMPC's best fixed ``J_i`` under shared weights).

    Args:
        rows: the flights, each with its ``knowledge``.
        n_scenarios: the number of evaluation scenarios.
        family: the env config's controller family.
    """
    by = {(row["knowledge"], row["scenario"], row["method"]): row for row in rows}
    out: dict[str, Any] = {}
    for protocol, methods in protocol_methods(family).items():
        out[protocol] = {role: None if role not in methods else role_cost(
            *([by.get((knowledge, i, methods[role])) for i in range(n_scenarios)] for knowledge in KNOWLEDGE))
            for role in ROLES}
    return out


def knowledge_cost_table(summary: dict) -> str:
    """The markdown table of :func:`knowledge_summary`: per protocol and baseline, reached and crashed
    (measured / trajectory; crashes with their rate's 95 % Wilson interval), and per metric the two means and the paired cost with its pair count."""
    header = ["protocol", "baseline", "reached (measured / trajectory)", "crashed, % [Wilson 95 % CI] (measured / trajectory)"]
    for metric in METRICS:
        label = METRIC_LABELS[metric]
        header += [f"{label}, measured (s)", f"{label}, trajectory (s)", f"{label}: measured − trajectory (s) [pairs]"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for protocol, roles in summary.items():
        for role in (r for r in ROLES if roles.get(r) is not None):
            figures = roles[role]
            measured, trajectory = figures["measured"], figures["trajectory"]
            cells = [PROTOCOL_LABELS[protocol], ROLE_LABELS[role],
                     f"{measured['reached']}/{figures['n']} / {trajectory['reached']}/{figures['n']}",
                     f"{format_rate(measured['crashed'], measured['flights'])} / {format_rate(trajectory['crashed'], trajectory['flights'])}"]
            for metric in METRICS:
                cost = figures["cost"][metric]
                cells += [format_interval(measured[metric]), format_interval(trajectory[metric]),
                          f"{format_interval(cost['difference'])} [{cost['pair_sets']['both']}]"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


@holds_output("out_dir")
def run_knowledge_cost(spec: str, seed: int, out_dir: str | os.PathLike, options: EvaluationOptions,
                       run: RunOptions = RunOptions(), command: str | None = None) -> dict:
    """Fly every baseline on the scenarios of ``spec`` as drawn and as trajectory twins, and write
    ``results.json`` (the rows, each with its ``knowledge``, and the summary) and ``results.md`` into
    ``out_dir``; returns the content of ``results.json``.

    The output folder follows the evaluation's rules: held for the call, refused when it holds
    results unless ``run.resume`` (finished tasks of its ``tasks.jsonl`` are reused) or
    ``run.overwrite`` (moved aside once the inputs are checked).

    Args:
        spec: the scenarios (``random:N`` of a sampler with measured targets, or a JSON file).
        seed: of ``random:N`` and of the tuning set.
        out_dir: the output folder.
        options: how to fly (:class:`~impc_gym.experiments.evaluation.policy_eval.EvaluationOptions`; its
            ``t_o_grid`` and ``tuning`` choose the shared-weights best fixed ``t_o``).
        run: where the tasks fly, the progress bar, and ``resume`` / ``overwrite`` of ``out_dir``.
        command: the command line, recorded in the results.
    """
    where = run.parallel()
    if where.name == "ray":
        import_ray()
    started = time.time()
    out = Path(out_dir)
    held = [name for name in ("results.json", TASKS_FILE) if (out / name).exists()]
    check_output(out, held, run.resume, run.overwrite, "a knowledge-cost evaluation")
    plan, tasks = plan_knowledge_cost(spec, seed, options)
    out = prepare_output(out, held, run.overwrite, "a knowledge-cost evaluation", options.echo)
    journal = TaskJournal(out, run.resume, reusable)
    store = options.flight_store()
    try:
        results = run_tasks(fly_task, tasks, run, "knowledge cost", journal, lost=lost_task, store=store)
    finally:
        journal.close()
    return write_knowledge_cost(out, plan, tasks, results, command, f"{where.describe()}, {time.time() - started:.1f} s",
                                options.echo, None if store is None else store.stats)


def write_knowledge_cost(out: Path, plan: EvaluationPlan, tasks: list[dict], results: list[dict], command: str | None,
                         wall: str, echo: bool, store: StoreStats | None = None) -> dict:
    """Summarise the results of :func:`plan_knowledge_cost`'s ``tasks`` and write ``results.{json,md}``.

    Args:
        out: the output folder.
        plan: the evaluation's plan.
        tasks: its tasks, in order; ``results``: their results.
        command: the command line, recorded.
        wall: where and how long it flew, for ``results.md`` only.
        echo: print ``results.md``.
        store: what the tasks got from the flight store (``None``: flown without it), recorded as
            ``flight_store``.
    """
    n = len(plan.scenarios)
    drawn = [r for r, task in zip(results, tasks) if task["kind"] == "test" and task["knowledge"] == KNOWLEDGE[0]]
    _, tune_means, best_key = choose_best_fixed(plan, drawn + [r for r in results if r["kind"] == "tune"])
    methods = set().union(*(m.values() for m in protocol_methods(plan.family).values()))
    rows = [{**row, "knowledge": knowledge} for knowledge, offset in zip(KNOWLEDGE, (0, n))
            for row in evaluation_rows(plan, results[offset:offset + n], best_key, {}) if row["method"] in methods]
    summary = knowledge_summary(rows, n, plan.family)
    result = {"command": command, "scenarios_spec": plan.spec, "seed": plan.seed, "n_scenarios": n,
              "measured_scenarios": sum(s.get("target_knowledge") == "measured" for s in plan.scenarios),
              "env_kwargs": plan.env_kwargs, "controller_preset": plan.preset, "fixed_grid": plan.fixed,
              "tuning": {"set": plan.tune_desc, "n": len(plan.tune), "mean_reward": tune_means,
                         "best_fixed_t_o": float(best_key)},
              "flight_store": None if store is None else dataclasses.asdict(store),
              "summary": summary, "rows": rows, "scenarios": plan.scenarios}
    lines = [f"# The cost of not knowing the future: {plan.spec} (seed {plan.seed}, {n} scenarios, "
             f"{result['measured_scenarios']} measured)", "",
             *([f"Command: `{command}`.", ""] if command else []),
             "Each scenario flown as drawn (measured) and with the trajectory known, everything else identical. "
             f"Shared-weights best fixed J_i: t_o = {best_key} s, best on the tuning set ({plan.tune_desc}). "
             "Mean [95 % BCa CI]; first crossing over the reached flights, settling time over the settled ones; the "
             "cost is paired per scenario over the [pairs] that got there both ways.", "",
             knowledge_cost_table(summary), "",
             f"Flown on {wall}. " + (store.describe() if store is not None else "Flight store not used.")]
    atomic_write_text(out / "results.md", "\n".join(lines) + "\n")
    atomic_write_text(out / "results.json", strict_json(result, indent=1))
    if echo:
        print("\n".join(lines))
    return result

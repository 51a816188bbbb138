"""evaluate.py knowledge-cost: each scenario flown as drawn and as its trajectory twin, paired per
baseline; a prediction that is exact costs nothing, the pair sets partition the scenarios, and a
resumed run equals an uninterrupted one."""

from __future__ import annotations

import dataclasses
import importlib
import json

import pytest

from impc_gym.core.scenarios import Scenario, ScenarioSampler, TargetKnowledge
from impc_gym.experiments.common.scenario_sets import random_scenarios
from impc_gym.experiments.evaluation.baselines import METRICS, PROTOCOLS, ROLES
from impc_gym.experiments.evaluation.policy_eval import EvaluationOptions
from impc_gym.experiments.studies import knowledge_cost

MEASURED = {"target_knowledge": "measured", "prediction": "constant_velocity"}
EXACT = [  # a line measured without noise: the constant-velocity prediction is exact
    {"target": {"kind": "line", "start": [1.0, -0.5, 0.5], "velocity": [0.3, 0.0, 0.0]}, "duration": 2.5,
     "wind": [0.1, 0.0, 0.0], **MEASURED},
]
EVENTS = ("flight_time", "settling_time", "reached", "crashed")
"""Equal exactly when the prediction is exact; the error integrals differ in rounding only (the filter
extrapolates ``p + v d`` where the line is evaluated at ``start + v t``)."""
ERRORS = ("total_error", "min_error", "final_distance")


def _manoeuvre() -> dict:
    """A pursuit scenario (a manoeuvring target, constant-acceleration prediction), cut to 2.5 s."""
    scenario = random_scenarios(1, 2026, sampler=ScenarioSampler.preset("pursuit"))[0]
    return {**scenario, "duration": 2.5}


def _arguments(spec, out) -> list[str]:
    return ["knowledge-cost", "--scenarios", str(spec), "--t-o-grid", "2.4", "--tuning", "1", "--no-progress",
            "--out", str(out)]


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("knowledge")
    spec = tmp / "scenarios.json"
    spec.write_text(json.dumps([*EXACT, _manoeuvre()]))
    evaluate = importlib.import_module("impc_gym.cli.evaluate")
    assert evaluate.main(_arguments(spec, tmp / "run")) == 0
    return {"tmp": tmp, "spec": spec, "evaluate": evaluate, "result": json.loads((tmp / "run" / "results.json").read_text())}


def test_the_twin_differs_only_in_what_the_controller_knows():
    scenarios = random_scenarios(3, 2026, sampler=ScenarioSampler.preset("pursuit"))
    for scenario in scenarios:
        drawn, twin = Scenario.from_dict(scenario), Scenario.from_dict(knowledge_cost.trajectory_twin(scenario))
        assert drawn.target_knowledge.measured and twin.target_knowledge == TargetKnowledge()
        assert twin == dataclasses.replace(drawn, target_knowledge=TargetKnowledge())
    _, tasks = knowledge_cost.plan_knowledge_cost("random:3", 2026, EvaluationOptions(
        t_o_grid=(2.4,), tuning=1, env_kwargs={"scenario_sampler": "pursuit"}))
    tests = [task for task in tasks if task["kind"] == "test"]
    drawn, twins = tests[:3], tests[3:]
    assert [task["scenario"] for task in drawn] == scenarios
    for measured, twin in zip(drawn, twins):
        assert twin["scenario"] == knowledge_cost.trajectory_twin(measured["scenario"])
        assert {k: v for k, v in twin.items() if k not in ("scenario", "knowledge")} == \
            {k: v for k, v in measured.items() if k not in ("scenario", "knowledge")}


def test_an_exact_prediction_flies_exactly_as_the_known_trajectory(flown):
    rows = flown["result"]["rows"]
    by = {(row["knowledge"], row["scenario"], row["method"]): row for row in rows}
    exact = [(i, method) for _, i, method in by if i < len(EXACT)]
    assert len(exact) == 2 * len(EXACT) * 9  # 4 shared-weights and 5 tuned baselines, both ways
    for i, method in exact:
        measured, known = by[("measured", i, method)], by[("trajectory", i, method)]
        assert measured["error"] is None and measured["reached"], (i, method)
        assert {k: measured[k] for k in EVENTS} == {k: known[k] for k in EVENTS}, (i, method)
        for key in ERRORS:
            assert measured[key] == pytest.approx(known[key], rel=1e-5, abs=1e-9), (i, method, key)


def test_the_pair_sets_partition_the_scenarios_and_the_cost_is_their_paired_mean(flown):
    result = flown["result"]
    n = result["n_scenarios"]
    by = {(row["knowledge"], row["scenario"], row["method"]): row for row in result["rows"]}
    assert set(result["summary"]) == set(PROTOCOLS)
    for protocol, roles in result["summary"].items():
        assert set(roles) == set(ROLES)
        for role, figures in roles.items():
            if figures is None:  # shared weights fly no NMPC best fixed J_i
                assert (protocol, role) == ("shared", "nmpc_best_ji")
                continue
            for knowledge in knowledge_cost.KNOWLEDGE:
                assert figures[knowledge]["flights"] + figures[knowledge]["failed"] == n
            for metric in METRICS:
                cost = figures["cost"][metric]
                assert sum(cost["pair_sets"].values()) == n
                both = cost["pair_sets"]["both"]
                assert (cost["difference"] or {"n": 0})["n"] == both
                there = figures["measured"][metric]
                assert (there or {"n": 0})["n"] == both + cost["pair_sets"]["measured_only"]
    # the paired mean is the mean of the per-scenario differences, recomputed from the rows
    method = "mpc:tuned"
    pairs = [(by[("measured", i, method)], by[("trajectory", i, method)]) for i in range(n)]
    differences = [m["flight_time"] - t["flight_time"] for m, t in pairs if m["reached"] and t["reached"]]
    mean = result["summary"]["tuned"]["mpc"]["cost"]["flight_time"]["difference"]["mean"]
    assert mean == pytest.approx(sum(differences) / len(differences), abs=1e-12)


def test_a_resumed_run_equals_an_uninterrupted_one_and_flies_only_what_is_missing(flown):
    tmp, evaluate = flown["tmp"], flown["evaluate"]
    run = tmp / "run"
    with pytest.raises(SystemExit) as refused:  # an --out holding results needs --resume or --overwrite
        evaluate.main(_arguments(flown["spec"], run))
    assert refused.value.code == 2
    journal = run / "tasks.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    (run / "results.json").unlink()
    journal.write_text("".join(lines[:2]) + lines[2][:40])  # two tasks kept, the third cut by the kill
    assert evaluate.main([*_arguments(flown["spec"], run), "--resume"]) == 0
    resumed = json.loads((run / "results.json").read_text())
    assert len(journal.read_text().splitlines()) == len(lines)  # the two were not flown again
    for key in ("rows", "summary", "tuning", "scenarios"):
        assert resumed[key] == flown["result"][key], key


def test_scenarios_whose_trajectory_is_known_are_refused_naming_the_field(tmp_path, capsys):
    spec = tmp_path / "known.json"
    spec.write_text(json.dumps([{key: value for key, value in EXACT[0].items() if key not in MEASURED}]))
    evaluate = importlib.import_module("impc_gym.cli.evaluate")
    with pytest.raises(SystemExit) as refused:
        evaluate.main(_arguments(spec, tmp_path / "out"))
    assert refused.value.code == 2 and "target_knowledge 'measured'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()

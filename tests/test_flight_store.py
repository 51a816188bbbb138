"""The flight store: a stored flight is the flight flown again, a changed input misses, malformed lines
are skipped and counted, concurrent writers leave a valid store, and a second evaluation with another
policy flies only that policy, with the rows of an evaluation without the store."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from impc_gym.controllers import PRESETS, MPCSettings
from impc_gym.core.codegen import interpreted
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.evaluation import evaluation_flights
from impc_gym.experiments.studies import landscape
from impc_gym.experiments.studies.landscape_report import LANDSCAPE_FILE
from impc_gym.experiments.tuning import tuning
from impc_gym.simulation import store as flight_store
from impc_gym.simulation.flight import SimConfig
from impc_gym.simulation.store import (
    SHIPPED,
    FlightStore,
    controller_flight,
    engine_fingerprint,
    flight_key,
    read_store_file,
    scenario_sha256,
    store_file,
    stored_worker,
)
from impc_gym.utils.files import strict_json
from impc_gym.utils.parallel import Backend

SCENARIO = {"target": {"kind": "point", "position": [0.6, 0.3, 0.4]}, "duration": 1.0}
SCENARIOS = [
    {"target": {"kind": "point", "position": [0.8, 0.4, 0.5]}, "duration": 2.5},
    {"target": {"kind": "line", "start": [0.8, -0.4, 0.5], "velocity": [0.3, 0.0, 0.0]}, "duration": 2.5},
]
GRID = [1.0, 2.4, 5.0]


def fly_lqr(task: dict) -> dict:
    """A worker: the LQR's record of the task's scenario (from the store when shipped with it)."""
    return evaluation_flights.fly_recorded(task["scenario"], "lqr", None, None, SimConfig())


def synthetic_entry(flight: dict, scenario: dict = SCENARIO, engine: str | None = None) -> dict:
    """A well-formed line of the store for ``flight`` (a record of plausible values, not flown)."""
    engine = engine or engine_fingerprint()
    sha = scenario_sha256(scenario)
    summary = {"controller": "lqr", "t_o": None, "flight_time": 0.5, "reached": True, "settling_time": None,
               "total_error": [1.0, 2.0, 3.0], "min_error": [0.0, 0.0, 0.0], "final_distance": 0.01, "crashed": False,
               "solver_steps": 100, "solver_failures": 0}
    measures = {"first_crossing": 0.5, "settling_time": None, "coarse_time": 0.4, "iae": 0.2, "itae": 0.1,
                "effort": 0.3, "end_time": 1.0, "crashed": False, "duration": 1.0, "final_distance": 0.01,
                "solver_failures": 0}
    return {"key": flight_key(engine, sha, flight), "engine": engine, "scenario_sha256": sha, "flight": flight,
            "record": {"summary": summary, "measures": measures}}


# ---------------------------------------------------------------------------------------------- hits and misses
def test_a_stored_flight_is_the_flight_flown_again(tmp_path):
    task = {"scenario": SCENARIO}
    first_store = FlightStore(tmp_path)
    first = first_store.keep(stored_worker(fly_lqr)(first_store.ship(task)))
    assert (first_store.stats.hits, first_store.stats.flown, first_store.stats.written) == (0, 1, 1)

    again = FlightStore(tmp_path)  # another command: it reads the file
    shipped = again.ship(task)
    assert len(shipped[SHIPPED]) == 1
    stored = again.keep(stored_worker(fly_lqr)(shipped))
    assert (again.stats.hits, again.stats.flown, again.stats.written) == (1, 0, 0)
    assert stored == first == fly_lqr(task)  # outside a stored worker it flies: the same numbers
    row = evaluation_flights.flight_row(0, "lqr", None, stored)
    assert row["reward"] == evaluation_flights.flight_row(0, "lqr", None, fly_lqr(task))["reward"]


def test_a_changed_setting_t_o_scenario_or_engine_is_another_key(monkeypatch):
    base = controller_flight("impc", MPCSettings(), 2.0, SimConfig())
    changed = [controller_flight("impc", MPCSettings(), 2.5, SimConfig()),
               controller_flight("impc", dataclasses.replace(MPCSettings(), alpha=0.25), 2.0, SimConfig()),
               controller_flight("impc", MPCSettings(), 2.0, SimConfig(stop_at_reach=True)),
               controller_flight("mpc", MPCSettings(), 2.0, SimConfig()),
               controller_flight("impc", MPCSettings(), 2.0, SimConfig(), coarse_radius=0.2),
               controller_flight("impc", MPCSettings(), 2.0, SimConfig(), switch={"at": 1.0, "t_o": 3.0})]
    engine, sha = engine_fingerprint(), scenario_sha256(SCENARIO)
    key = flight_key(engine, sha, base)
    assert key == flight_key(engine, sha, controller_flight("impc", MPCSettings(), 2, SimConfig()))
    assert all(flight_key(engine, sha, other) != key for other in changed)
    assert flight_key(engine, scenario_sha256({**SCENARIO, "duration": 1.5}), base) != key

    with interpreted():  # the CasADi virtual machine: another engine
        assert engine_fingerprint() != engine
    monkeypatch.setattr(flight_store, "source_digest", lambda globs: "edited source")
    assert engine_fingerprint() != engine
    monkeypatch.undo()
    monkeypatch.setattr(flight_store.casadi, "__version__", "0.0.0")
    assert engine_fingerprint() != engine


def test_another_engine_reads_none_of_the_stored_flights(tmp_path):
    task = {"scenario": SCENARIO}
    store = FlightStore(tmp_path)
    store.keep(stored_worker(fly_lqr)(store.ship(task)))
    assert FlightStore(tmp_path).ship(task)[SHIPPED]
    with interpreted():
        assert FlightStore(tmp_path).ship(task)[SHIPPED] == {}


@settings(max_examples=60, deadline=None)
@given(first=st.floats(0.0, 100.0), second=st.floats(0.0, 100.0), seed=st.integers(0, 2**32 - 1))
def test_keys_depend_on_the_content_alone(first, second, seed):
    keys = list(SCENARIO) + ["wind", "start"]
    scenario = {"wind": [0.1, 0.0, 0.0], "start": [0.0, 0.0, 0.0], **SCENARIO}
    random.Random(seed).shuffle(keys)
    shuffled = {k: scenario[k] for k in keys}
    assert scenario_sha256(shuffled) == scenario_sha256(scenario)  # the canonical JSON: key order is not content
    engine = engine_fingerprint()
    a = flight_key(engine, scenario_sha256(scenario), controller_flight("impc", None, first))
    b = flight_key(engine, scenario_sha256(shuffled), controller_flight("impc", None, second))
    assert (a == b) == (first == second)


# ---------------------------------------------------------------------------------------------- files
def test_malformed_lines_are_skipped_counted_and_named_and_a_cut_line_is_ended(tmp_path, capsys):
    good = [synthetic_entry({"n": n}) for n in range(3)]
    wrong_key = {**synthetic_entry({"n": 10}), "key": "0" * 64}
    wrong_type = synthetic_entry({"n": 11})
    wrong_type["record"]["summary"]["reached"] = "yes"
    lines = [json.dumps(good[0]), "{not json", json.dumps(wrong_key), json.dumps(wrong_type), json.dumps(good[1])]
    path = store_file(tmp_path, engine_fingerprint())
    path.write_text("\n".join(lines) + "\n" + json.dumps(good[2])[:40])  # the last line cut by a kill

    store = FlightStore(tmp_path)
    records = store.ship({"scenario": SCENARIO})[SHIPPED]
    assert set(records) == {good[0]["key"], good[1]["key"]}
    assert store.stats.skipped_lines == 3
    warning = capsys.readouterr().err
    assert str(path) in warning and "skipped 3 malformed line(s)" in warning and "line 2, 3, 4" in warning

    store.keep({"result": None, "hits": 0, "flown": [good[2]]})  # the next writer ends the cut line first
    by_scenario, skipped = read_store_file(path, engine_fingerprint())
    assert set(by_scenario[scenario_sha256(SCENARIO)]) == {good[0]["key"], good[1]["key"], good[2]["key"]}
    assert skipped == [2, 3, 4, 6]


def write_entries(root: str, tag: str, batches: int) -> None:
    """One command's writes: ``batches`` appends of 8 entries (about 6 kB each, past an atomic pipe write)."""
    store = FlightStore(root)
    for b in range(batches):
        entries = [synthetic_entry({"tag": tag, "batch": b, "i": i, "padding": "x" * 400}) for i in range(8)]
        store.keep({"result": None, "hits": 0, "flown": entries})


def test_two_processes_writing_at_once_leave_a_valid_store(tmp_path):
    context = multiprocessing.get_context("spawn")
    writers = [context.Process(target=write_entries, args=(str(tmp_path), tag, 60)) for tag in ("a", "b")]
    for w in writers:
        w.start()
    for w in writers:
        w.join(120)
        assert w.exitcode == 0
    path = store_file(tmp_path, engine_fingerprint())
    assert all(json.loads(line) for line in path.read_text().splitlines())
    by_scenario, skipped = read_store_file(path, engine_fingerprint())
    assert skipped == [] and len(by_scenario[scenario_sha256(SCENARIO)]) == 2 * 60 * 8


# ---------------------------------------------------------------------------------------------- consumers
def test_the_tuner_flies_the_same_settings_on_the_same_scenario_once(tmp_path):
    fields = json.loads(strict_json(dataclasses.asdict(PRESETS["damped"])))
    tasks = [{"controller": "lqr", "family": "cascade", "fields": fields, "compile": False, "index": i, "scenario": s}
             for i, s in enumerate(SCENARIOS)]
    seen = []
    first = FlightStore(tmp_path)
    rows = tuning.fly_tasks(tasks, Backend(), first, lambda i, row: seen.append(i))
    second = FlightStore(tmp_path)
    again = tuning.fly_tasks(tasks, Backend(), second, lambda i, row: seen.append(i))
    bare = tuning.fly_tasks(tasks, Backend(), None, lambda i, row: None)
    assert (first.stats.flown, second.stats.hits, second.stats.flown) == (2, 2, 0)
    assert sorted(seen) == [0, 0, 1, 1]

    def outcome(rows):
        return [{k: v for k, v in r.items() if k != "cpu_s"} for r in rows]
    assert outcome(rows) == outcome(again) == outcome(bare)
    assert all(r["error"] is None for r in rows)


def test_a_second_landscape_takes_every_flight_from_the_store(tmp_path, monkeypatch):
    monkeypatch.setenv(flight_store.STORE_ENV, str(tmp_path / "store"))
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(SCENARIOS))
    options, run = landscape.LandscapeOptions(t_o_step=4.75, echo=False, make_plots=False), RunOptions(progress=False)
    first = landscape.run_landscape(str(spec), 0, tmp_path / "a", None, options, run)
    second = landscape.run_landscape(str(spec), 0, tmp_path / "b", None, options, run)
    flights = 2 * (1 + 3)  # the MPC and three arms per scenario
    assert first["flight_store"]["flown"] == flights and first["flight_store"]["hits"] == 0
    assert second["flight_store"]["hits"] == flights and second["flight_store"]["flown"] == 0
    curves = [json.loads((tmp_path / d / LANDSCAPE_FILE).read_text())["results"] for d in "ab"]
    assert curves[0] == curves[1]


@pytest.fixture(scope="module")
def two_policies(tmp_path_factory):
    """Two UCB runs in train.py's layout, on arms that never coincide (nor with the evaluation's grid)."""
    from impc_gym.cli import train

    tmp = tmp_path_factory.mktemp("store-policies")
    runs = []
    for name, grid in (("p1", GRID), ("p2", [1.5, 3.0])):
        cfg = tmp / f"{name}.yml"
        cfg.write_text(f"impc_gym/FlightTime-v0:\n  grid: {grid}\n  c: 0.5\n")
        run = tmp / name
        train.main(["--agent", "ucb", "--steps", "4", "--seed", "0", "--config", str(cfg), "--out", str(run),
                    "--checkpoint-every", "4", "--no-progress-bar"])
        runs.append(run)
    return tmp, runs


def test_a_second_evaluation_with_another_policy_flies_only_that_policy(two_policies, tmp_path, monkeypatch):
    from impc_gym.cli import evaluate

    _, (p1, p2) = two_policies
    monkeypatch.setenv(flight_store.STORE_ENV, str(tmp_path / "store"))
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(SCENARIOS))
    common = ["--scenarios", str(spec), "--seed", "1", "--t-o-grid", *map(str, GRID), "--oracle-step", "2.0",
              "--tuning", "2", "--no-bound", "--no-plots", "--no-progress"]

    def evaluate_one(policy, out, *extra):
        assert evaluate.main(["policies", "--policy", str(policy), *common, "--out", str(tmp_path / out), *extra]) == 0
        return json.loads((tmp_path / out / "results.json").read_text())

    first = evaluate_one(p1, "first")
    second = evaluate_one(p2, "second")
    path = store_file(tmp_path / "store", engine_fingerprint())
    stored = path.read_text()
    bare = evaluate_one(p2, "bare", "--no-store")
    assert bare["flight_store"] is None and path.read_text() == stored  # neither read nor written
    store = second["flight_store"]
    assert store["flown"] == len(SCENARIOS)  # the policy's one flight per scenario, every other one stored
    assert store["hits"] == first["flight_store"]["hits"] + first["flight_store"]["flown"] - len(SCENARIOS)
    assert store["written"] == len(SCENARIOS) and store["skipped_lines"] == 0
    assert second["rows"] == bare["rows"] and second["summary"] == bare["summary"]
    assert second["protocols"] == bare["protocols"] and second["tuning"] == bare["tuning"]
    assert "taken from it" in (tmp_path / "second" / "results.md").read_text()

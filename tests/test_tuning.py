"""The controller tuning protocol (impc-tune): its study folder, its scenarios, its presets."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from impc_gym.controllers import NMPC_PRESETS, PRESETS, make_controller
from impc_gym.controllers.tuned_presets import tuned_presets, with_tuned
from impc_gym.core import seeding
from impc_gym.core.codegen import interpreted
from impc_gym.core.scenarios import Scenario, paper_scenario
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.scenario_sets import random_scenarios
from impc_gym.experiments.evaluation import baselines
from impc_gym.experiments.tuning import tuning
from impc_gym.experiments.tuning.tuning import (
    CRASH_FACTOR,
    PRESET_NAMES,
    STRESS_ALTITUDES,
    STRESS_MASS_SCALES,
    STRESS_WIND,
    VALIDATION_BATCH,
    TuneConfig,
    is_paper_circle,
    load_spaces,
    scenario_sha,
    tune,
    tuning_scenarios,
    validation_scenarios,
)
from impc_gym.simulation.flight import run_flight
from impc_gym.utils.files import RowAppender

ROOT = Path(__file__).resolve().parents[1]
TINY = {"controller": "lqr", "trials": 2, "scenarios": "random:2", "validation": 2, "seed": 3}


def _outcome(trial: dict) -> dict:
    return {k: v for k, v in trial.items() if k not in ("trial", "cpu_s")}


def _tiny_command(out: Path) -> list[str]:
    return [sys.executable, "-m", "impc_gym.cli.tune", "--controller", "lqr", "--trials", "2", "--scenarios", "random:2",
            "--validation", "2", "--seed", "3", "--out", str(out), "--no-progress"]


def test_a_tiny_study_killed_and_resumed_ends_as_an_uninterrupted_one_and_flies_no_evaluation_scenario(tmp_path):
    whole = tune(TuneConfig(out=tmp_path / "whole", run=RunOptions(progress=False), **TINY))
    out = tmp_path / "killed"
    process = subprocess.Popen(_tiny_command(out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / "flights.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (journal.is_file() and journal.read_text().count("\n") >= 1):
        time.sleep(0.005)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (out / "summary.json").exists(), "the kill came after the study had finished: nothing was tested"
    resumed = tune(TuneConfig(out=out, run=RunOptions(progress=False, resume=True), **TINY))
    for key in ("chosen", "base_trial"):  # the same trials; their numbers and CPU times differ
        assert _outcome(resumed[key]) == _outcome(whole[key])
    assert resumed["flights"] == 4 and resumed["flights_flown"] >= 7  # plus the killed trial's and the validation's

    flights = [json.loads(line) for line in journal.read_text().splitlines()]
    flown = {f["sha256"] for f in flights}
    tuning_set = {scenario_sha(s) for s in tuning_scenarios("random:2", 3)}
    validation_set = {scenario_sha(s) for s in validation_scenarios(2, 3)}
    assert {f["sha256"] for f in flights if "check" not in f} == tuning_set
    assert {f["sha256"] for f in flights if f.get("check") == "validation"} == validation_set
    checks = json.loads((out / "checks.json").read_text())
    assert checks[str(resumed["chosen"]["trial"])]["validation"] == {"asked": 2, "n": 2, "reached": 2, "crashed": 0,
                                                                     "errors": 0, "passed": True}
    evaluation = {scenario_sha(s) for seed in (3, 2026) for s in random_scenarios(200, seed, seeding.TEST)}
    assert not flown & evaluation
    scenarios = json.loads((out / "scenarios.json").read_text())
    assert not any(is_paper_circle(s) for s in scenarios)
    assert {scenario_sha(s) for s in scenarios} == tuning_set


def test_the_tuning_set_is_the_tune_stream_and_never_the_paper_circle(tmp_path):
    assert tuning_scenarios("random:3", 5) == random_scenarios(3, 5, seeding.TUNE)
    assert not {scenario_sha(s) for s in tuning_scenarios("random:3", 5)} & {
        scenario_sha(s) for s in random_scenarios(3, 5, seeding.TEST)}
    with pytest.raises(ValueError, match="paper circle"):
        tuning_scenarios("paper", 0)
    circle = {**paper_scenario().to_dict(), "duration": 4.0}
    (tmp_path / "s.json").write_text(json.dumps([random_scenarios(1, 0)[0], circle]))
    with pytest.raises(ValueError, match=r"s\.json: scenario \[1\]: the paper circle"):
        tuning_scenarios(str(tmp_path / "s.json"), 0)
    with pytest.raises(ValueError, match="random:N"):
        tuning_scenarios("random:0", 0)


def test_a_study_folder_is_refused_without_resume_and_moved_aside_with_overwrite(tmp_path):
    out = tmp_path / "study"
    first = tune(TuneConfig(out=out, run=RunOptions(progress=False), **{**TINY, "trials": 1}))
    before = (out / "study.db").read_bytes()
    with pytest.raises(ValueError, match="holds a study already"):
        tune(TuneConfig(out=out, run=RunOptions(progress=False), **{**TINY, "trials": 1}))
    assert (out / "study.db").read_bytes() == before
    with pytest.raises(ValueError, match="other scenarios"):
        tune(TuneConfig(out=out, run=RunOptions(progress=False, resume=True), **{**TINY, "trials": 1, "scenarios": "random:3"}))
    again = tune(TuneConfig(out=out, run=RunOptions(progress=False, overwrite=True), **{**TINY, "trials": 1}))
    assert (tmp_path / "study.old-1" / "study.db").read_bytes() == before
    assert _outcome(again["chosen"]) == _outcome(first["chosen"])  # same seed, same study


def test_the_shipped_search_spaces_hold_every_controller_with_reasons_and_their_bases():
    spaces = load_spaces()
    assert set(spaces) == {"lqr", "mpc", "impc", "nmpc", "nmpc-impc"}
    raw = yaml.safe_load((ROOT / "impc_gym" / "controller_spaces.yml").read_text())
    for name, entry in raw.items():
        assert all(spec["why"].strip() for spec in entry["space"].values()), name
    # bounded compute: the cascade's horizon and moves stay within what its benchmarks time
    assert max(raw["mpc"]["space"]["horizon"]["choices"]) <= 30 and raw["mpc"]["space"]["control_horizon"]["high"] <= 8


def test_a_bad_search_space_names_the_file_entry_and_field(tmp_path):
    raw = yaml.safe_load((ROOT / "impc_gym" / "controller_spaces.yml").read_text())
    raw["lqr"]["space"]["r"]["low"] = 0.5
    raw["lqr"]["space"]["r"]["high"] = 0.1
    (tmp_path / "bad.yml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match=r"bad\.yml: lqr: space: r: low and high"):
        load_spaces(tmp_path / "bad.yml")
    raw = yaml.safe_load((ROOT / "impc_gym" / "controller_spaces.yml").read_text())
    raw["mpc"]["space"]["max_tilt"]["low"] = 0.95  # the base's 0.9 falls outside
    (tmp_path / "base.yml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match=r"mpc: space: max_tilt: the base's value 0.9 is outside"):
        load_spaces(tmp_path / "base.yml", only="mpc")
    del raw["mpc"]["space"]["max_tilt"]["why"]
    (tmp_path / "why.yml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match="max_tilt: why must give the range's reason"):
        load_spaces(tmp_path / "why.yml", only="mpc")


def test_every_tuned_baseline_is_shipped_with_its_command_and_the_same_budget():
    studies = {}
    for role, baseline in baselines.PROTOCOLS["tuned"].items():
        presets = PRESETS if baseline.family == "cascade" else NMPC_PRESETS
        assert baseline.preset in presets, role
        study = tuned_presets(baseline.family)[baseline.preset]["study"]
        assert study["command"].startswith(f"impc-tune --controller {baseline.controller} ")
        assert PRESET_NAMES[baseline.controller] == baseline.preset
        assert study["flights"] == study["trials"] * study["scenarios"]
        assert study["objective"] <= study["base_objective"]  # trial 0 is the base
        studies[role] = study
    assert len({s["flights"] for s in studies.values()}) == 1, studies  # one budget for all
    # the hand-made presets stay
    assert {"damped", "paper_literal"} <= set(PRESETS) and "default" in NMPC_PRESETS


def test_a_tuned_preset_file_with_an_unknown_base_or_field_is_an_error_naming_it(tmp_path):
    path = tmp_path / "tuned.yml"
    path.write_text(yaml.safe_dump({"cascade": {"mine": {"base": "nope", "fields": {}, "study": {}}}}))
    with pytest.raises(ValueError, match=r"tuned\.yml: cascade: mine: base 'nope'"):
        with_tuned("cascade", dict(PRESETS), path)
    path.write_text(yaml.safe_dump({"cascade": {"mine": {"base": "damped", "fields": {"max_tilt": 9.0}, "study": {}}}}))
    with pytest.raises(ValueError, match=r"cascade: mine: fields: MPCSettings.max_tilt"):
        with_tuned("cascade", dict(PRESETS), path)


@given(settle=st.floats(0.0, 60.0), duration=st.floats(1.001, 120.0))
def test_a_crash_scores_worse_than_no_settling_which_scores_worse_than_settling(settle, duration):
    settle = min(settle, duration)
    settled = baselines.flight_score(settle, False, duration)
    unsettled = baselines.flight_score(None, False, duration)
    crashed = baselines.flight_score(settle, True, duration)
    assert settled < unsettled < crashed == CRASH_FACTOR * duration


@pytest.mark.parametrize("name", ["lqr", "mpc", "impc", "nmpc", "nmpc-impc"])
def test_the_interpreted_path_flies_the_paper_flight_as_the_compiled_one(name, monkeypatch):
    scenario = paper_scenario()
    compiled = run_flight(scenario, make_controller(name, t_o=2.4 if "impc" in name else None))
    monkeypatch.setenv("IMPC_GYM_JIT", "0")  # what a machine without a compiler gets
    vm = run_flight(scenario, make_controller(name, t_o=2.4 if "impc" in name else None))
    if compiled.flight_time is None:  # the damped LQR never reaches the circle: the same flight all the same
        assert vm.flight_time is None
        assert vm.metrics["final_distance"] == pytest.approx(compiled.metrics["final_distance"], abs=1e-6)
    else:
        assert vm.flight_time == pytest.approx(compiled.flight_time, abs=0.01)
    u_max = make_controller("lqr").params.u_max
    assert np.abs(vm.inputs[0] - compiled.inputs[0]).max() <= 1e-9 * u_max


def test_interpreted_functions_are_not_the_compiled_ones():
    with interpreted():
        vm = make_controller("mpc")
        vm_steps = [vm._fused_step(which) for which in ("outer", "inner")]
    steps = [make_controller("mpc")._fused_step(which) for which in ("outer", "inner")]
    assert not any(f.compiled for f in vm_steps) and all(f.compiled for f in steps)


def test_a_study_folder_held_by_another_command_is_refused_and_left_alone(tmp_path):
    from impc_gym.utils.files import output_lock

    out = tmp_path / "held"
    with output_lock(out):
        with pytest.raises(ValueError, match="in use by another command"):
            tune(TuneConfig(out=out, run=RunOptions(progress=False), **TINY))
    assert not out.exists()


def test_the_validation_set_is_harder_than_the_samplers_and_the_same_for_every_seed_run():
    scenarios = validation_scenarios(40, 5)
    assert scenarios == validation_scenarios(40, 5) and scenarios != validation_scenarios(40, 6)
    assert not {scenario_sha(s) for s in scenarios} & {scenario_sha(s) for s in tuning_scenarios("random:40", 5)}
    assert {s["mass_scale"] for s in scenarios} == set(STRESS_MASS_SCALES)
    assert all(abs(s["wind"][0]) == abs(s["wind"][1]) == STRESS_WIND and s["wind"][2] == 0.0 for s in scenarios)
    # the default sampler's flights (the even ones) start at the origin, the wide sampler's away from it
    assert all(s["start"] == [0.0, 0.0, 0.0] for s in scenarios[0::2])
    assert all(s["start"] != [0.0, 0.0, 0.0] and s["duration"] == 12.0 for s in scenarios[1::2])
    altitudes = [Scenario.from_dict(s).target.position(0.0)[2] for s in scenarios]
    assert max(altitudes) > 2.0 and min(altitudes) >= STRESS_ALTITUDES[0]


def test_a_validation_stops_after_the_first_batch_with_a_failure(tmp_path, monkeypatch):
    flown = []

    def fly(tasks, backend, store, on_row):
        flown.extend(task["index"] for task in tasks)
        return [{"flight_time": None if task["index"] == VALIDATION_BATCH + 3 else 2.0, "crashed": False,
                 "error": None} for task in tasks]

    monkeypatch.setattr(tuning, "fly_tasks", fly)
    space = load_spaces(only="lqr")["lqr"]
    trial = type("Trial", (), {"number": 0, "params": space.base_params()})()
    config = TuneConfig(controller="lqr", out=tmp_path)
    journal = RowAppender(tmp_path / "flights.jsonl")
    outcome = tuning.validate(space, trial, validation_scenarios(4 * VALIDATION_BATCH, 0), config, journal)
    journal.close()
    assert flown == list(range(2 * VALIDATION_BATCH))  # the second batch decided; no third was flown
    assert outcome == {"asked": 4 * VALIDATION_BATCH, "n": 2 * VALIDATION_BATCH, "reached": 2 * VALIDATION_BATCH - 1,
                       "crashed": 0, "errors": 0, "passed": False}

"""train.py --seeds / --tune on the process backend: run folders, the study files, refusal and resume."""

from __future__ import annotations

import csv

import pytest
import yaml

pytest.importorskip("optuna", reason="train.py --tune needs Optuna: pip install 'impc-gym[tune]'")

from agents import AGENT_NAMES  # noqa: E402
from impc_gym.cli import train  # noqa: E402
from impc_gym.experiments.training import sweeps  # noqa: E402

TINY = ["--agent", "linucb", "--random-scenarios", "--steps", "6", "--checkpoint-every", "6", "--eval-episodes", "2",
        "--no-progress-bar"]


def trials(out):
    with open(out / "trials.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_search_writes_its_trials_and_a_usable_best_config_and_resumes(tmp_path):
    out = tmp_path / "tune"
    record = train.main([*TINY, "--tune", "2", "--out", str(out)])
    rows = trials(out)
    space = sweeps.search_space("linucb")
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    for r in rows:  # every searched value inside its range, the objective the run's final evaluation
        for name, spec in space.items():
            assert spec["low"] <= float(r[name]) <= spec["high"]
        final = sweeps.final_evaluation(tmp_path / "tune" / f"trial-000{r['number']}")
        assert float(r["objective"]) == pytest.approx(final["mean_reward"])
    best = yaml.safe_load((out / "best.yml").read_text())["impc_gym/FlightTime-v0"]
    assert {k: best[k] for k in space} == record["best"]["params"]
    assert best["n_standardize"] == 200  # the hyperparameters not searched keep the agent's file's values
    assert float(rows[record["best"]["number"]]["objective"]) == max(float(r["objective"]) for r in rows)
    with pytest.raises(ValueError, match="holds a study already"):
        train.main([*TINY, "--tune", "3", "--out", str(out)])
    train.main([*TINY, "--tune", "3", "--out", str(out), "--resume"])
    assert [r["number"] for r in trials(out)] == ["0", "1", "2"]  # the two kept, one more asked
    train.main([*TINY, "--steps", "2", "--config", str(out / "best.yml"), "--out", str(tmp_path / "with-best")])


def test_the_search_space_file_is_checked_naming_agent_and_field(tmp_path):
    bad = {"{linucb: {alpha: {type: float, low: 1.0, high: 0.5}}}": "linucb: alpha: low and high",
           "{linucb: {alpha: {type: normal}}}": "linucb: alpha: must be a mapping with type",
           "{linucb: {alpha: {type: float, low: 0.0, high: 1.0, log: true}}}": "log must be",
           "{linucb: {grid: {type: categorical, choices: []}}}": "choices must be",
           "{linucb: {alpha: {type: int, low: 1, high: 3, step: 2}}}": "unknown field"}
    for text, named in bad.items():
        path = tmp_path / "space.yml"
        path.write_text(text)
        with pytest.raises(ValueError, match=named):
            sweeps.search_space("linucb", path)
    with pytest.raises(ValueError, match="no search space for agent 'ucb'"):
        path.write_text("{linucb: {alpha: {type: float, low: 0.1, high: 1.0}}}")
        sweeps.search_space("ucb", path)
    for agent in AGENT_NAMES:  # the packaged file is valid for every agent
        assert sweeps.search_space(agent)


def test_options_of_many_runs_are_refused_on_one_and_an_eval_is_needed(tmp_path):
    with pytest.raises(ValueError, match="--backend, --address, --workers"):
        train.main([*TINY, "--workers", "2", "--out", str(tmp_path / "one")])
    with pytest.raises(ValueError, match="--eval-every must be >= 1"):
        train.main([*TINY, "--seeds", "0", "1", "--eval-every", "0", "--out", str(tmp_path / "s")])
    with pytest.raises(ValueError, match="distinct"):
        train.main([*TINY, "--seeds", "0", "0", "--out", str(tmp_path / "s")])
    assert not (tmp_path / "s").exists() and not (tmp_path / "one").exists()

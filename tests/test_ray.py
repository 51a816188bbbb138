"""The Ray backend on a local Ray of two CPUs: the same rows as the process pool, killed workers retried,
Ctrl-C keeping the finished rows."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the Ray backend's tests need Ray: pip install 'impc-gym[ray]'")

from impc_gym.experiments.common.options import RunOptions  # noqa: E402
from impc_gym.experiments.common.tasks import TASKS_FILE, TaskJournal, run_tasks  # noqa: E402
from impc_gym.experiments.evaluation import evaluation_flights  # noqa: E402
from impc_gym.simulation.store import STORE_ENV  # noqa: E402
from impc_gym.utils import parallel  # noqa: E402

SCENARIOS = [
    {"target": {"kind": "point", "position": [1.0, 0.5, 0.5]}, "duration": 3.0},
    {"target": {"kind": "line", "start": [1.0, -0.5, 0.5], "velocity": [0.3, 0.0, 0.0]}, "duration": 3.0},
    {"target": {"kind": "point", "position": [-0.8, 0.8, 0.3]}, "duration": 3.0, "wind": [0.1, 0.0, 0.0]},
]
RAY_TWO = RunOptions(workers=2, backend="ray", progress=False)
"""Tasks on the local Ray's two CPUs, no bar."""


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray of two CPUs for the module; the backend uses it (and leaves it running) when initialised."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="warning")
    # the worker processes cannot import this test module: its functions travel by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    ray.shutdown()


def sweep_tasks(n: int) -> list[dict]:
    """``n`` one-scenario t_o sweeps (evaluate.py's tuning tasks: two short flights each)."""
    return [{"kind": "tune", "index": i, "scenario": SCENARIOS[i % len(SCENARIOS)], "fixed": [1.0, 2.4 + 0.1 * i],
             "controller_settings": {}} for i in range(n)]


def test_evaluate_rows_are_identical_to_the_process_pool(local_ray, tmp_path, monkeypatch):
    from impc_gym.cli.evaluate import main

    monkeypatch.setenv(STORE_ENV, str(tmp_path / "store"))  # Ray flies every flight, through an empty store
    spec = tmp_path / "scenarios.json"
    spec.write_text(json.dumps(SCENARIOS[1:]))  # a moving target, and a point in wind
    common = ["policies", "--scenarios", str(spec), "--seed", "3", "--t-o-grid", "1", "2.4", "5", "--oracle-step", "1.5",
              "--tuning", "2", "--no-bound", "--no-plots", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "pool"), "--workers", "1", "--no-store"]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    pool, on_ray = (json.loads((tmp_path / name / "results.json").read_text()) for name in ("pool", "ray"))
    assert on_ray["flight_store"]["hits"] + on_ray["flight_store"]["flown"] > 0 and pool["flight_store"] is None
    # lqr, mpc, nmpc, the five tuned baselines, 3 fixed, best fixed, 3 ceilings, oracle per scenario
    assert len(pool["rows"]) == 2 * 16
    assert on_ray["rows"] == pool["rows"]
    assert on_ray["oracle_rewards"] == pool["oracle_rewards"] and on_ray["tuning"] == pool["tuning"]
    assert "Ray" in on_ray["backend"] and pool["backend"] == "this process"


def fly_or_die(task: dict) -> dict:
    """The sweep task, but the first run of a task listed in ``kill`` SIGKILLs its own worker process
    (a marker file, holding that process id, says it happened). Returns the result and the process id."""
    marker = Path(task["markers"]) / f"killed-{task['task']['index']}"
    if task["task"]["index"] in task["kill"] and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return {"result": evaluation_flights.fly_evaluation_task(task["task"]), "pid": os.getpid()}


def test_a_killed_worker_has_its_tasks_retried_with_every_row_once(local_ray, tmp_path):
    sweeps = sweep_tasks(6)
    expected = [evaluation_flights.fly_evaluation_task(t) for t in sweeps]
    killed = [1, 4]
    tasks = [{"task": t, "markers": str(tmp_path), "kill": killed} for t in sweeps]
    journal = TaskJournal(tmp_path, resume=False)
    results = parallel.map_tasks(fly_or_die, tasks, parallel.Backend("ray"),
                                 on_result=lambda i, r: journal.record(sweeps[i], r["result"]))
    journal.close()
    for i in killed:  # the worker really died: the task finished in another process
        assert int((tmp_path / f"killed-{i}").read_text()) != results[i]["pid"]
    assert [r["result"] for r in results] == expected
    lines = [json.loads(line) for line in (tmp_path / TASKS_FILE).read_text().splitlines()]
    assert sorted(entry["key"] for entry in lines) == sorted(TaskJournal.key(t) for t in sweeps)
    assert {entry["key"]: entry["result"] for entry in lines} == {TaskJournal.key(t): r for t, r in zip(sweeps, expected)}


class StopAfter(TaskJournal):
    """A journal that raises ``KeyboardInterrupt`` (Ctrl-C) once it has recorded ``n`` results."""

    def __init__(self, out: Path, n: int):
        super().__init__(out, resume=False)
        self.n = n

    def record(self, task: dict, result: dict) -> None:
        super().record(task, result)
        self.n -= 1
        if self.n == 0:
            raise KeyboardInterrupt


def test_ctrl_c_keeps_the_finished_rows_and_resume_flies_the_rest(local_ray, tmp_path):
    tasks = sweep_tasks(6)
    expected = [evaluation_flights.fly_evaluation_task(t) for t in tasks]
    journal = StopAfter(tmp_path, 2)
    with pytest.raises(KeyboardInterrupt):
        run_tasks(evaluation_flights.fly_evaluation_task, tasks, RAY_TWO, "sweep", journal)
    journal.close()
    assert (tmp_path / TASKS_FILE).read_text().count("\n") == 2
    resumed = TaskJournal(tmp_path, resume=True)
    assert len(resumed.done) == 2
    assert run_tasks(evaluation_flights.fly_evaluation_task, tasks, RAY_TWO, "sweep", resumed) == expected
    resumed.close()
    assert (tmp_path / TASKS_FILE).read_text().count("\n") == 6
    assert ray.is_initialized()  # the caller's session is left running


def test_a_seed_study_on_ray_gives_each_seed_the_run_it_gets_alone(local_ray, tmp_path):
    from impc_gym.cli import train

    common = ["--agent", "ucb", "--steps", "4", "--checkpoint-every", "4", "--eval-every", "4", "--no-progress-bar"]
    study = train.main([*common, "--seeds", "0", "1", "--backend", "ray", "--out", str(tmp_path / "study")])
    train.main([*common, "--seed", "1", "--out", str(tmp_path / "alone")])
    assert [r["seed"] for r in study["runs"]] == [0, 1] and study["failed"] == 0
    for name in ("progress.csv", "eval.csv", "model.json"):
        assert (tmp_path / "study" / "seed-1" / name).read_bytes() == (tmp_path / "alone" / name).read_bytes(), name
    saved = json.loads((tmp_path / "study" / "seeds.json").read_text())
    rewards = [r["final"]["mean_reward"] for r in saved["runs"]]
    assert saved["across_seeds"]["mean_reward"]["mean"] == pytest.approx(sum(rewards) / 2)
    assert "Across seeds" in (tmp_path / "study" / "seeds.md").read_text()


def test_landscape_curves_are_identical_to_the_process_pool(local_ray, tmp_path, monkeypatch):
    from impc_gym.cli.evaluate import main
    from impc_gym.experiments.studies.landscape_report import LANDSCAPE_FILE

    monkeypatch.setenv(STORE_ENV, str(tmp_path / "store"))
    config = tmp_path / "short.yml"
    config.write_text("scenario_sampler: {duration: 1.0}\n")
    common = ["landscape", "--scenarios", "random:3", "--env-config", str(config), "--t-o-step", "4.75",
              "--seed", "1", "--no-progress", "--no-plots"]
    assert main([*common, "--out", str(tmp_path / "pool"), "--no-store"]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    pool, on_ray = (json.loads((tmp_path / name / LANDSCAPE_FILE).read_text()) for name in ("pool", "ray"))
    assert len(pool["results"]) == 3 and on_ray["results"] == pool["results"]

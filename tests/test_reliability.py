"""Bad input to train.py, evaluate.py and the loaders: every failure is a ValueError naming the file,
the item and the field; no run or result is lost or changed; no file executes code when loaded; a
run killed at any moment and resumed equals an uninterrupted one."""

from __future__ import annotations

import base64
import hashlib
import importlib
import io
import json
import os
import pickle
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import impc_gym  # noqa: F401
from agents import load_agent
from impc_gym.core.scenarios import Scenario
from impc_gym.utils.files import parse_json, read_json, read_yaml, strict_json

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
from impc_gym.cli import train  # noqa: E402
from impc_gym.experiments.common import run_config, run_dir  # noqa: E402
from impc_gym.experiments.common.run_dir import ProgressWriter  # noqa: E402
from impc_gym.experiments.evaluation import evaluation_flights, policy_eval  # noqa: E402

GRID = [1.0, 2.4, 5.0]
SCENARIOS = [
    {"target": {"kind": "point", "position": [1.0, 0.5, 0.5]}, "duration": 2.0},
    {"target": {"kind": "line", "start": [1.0, -0.5, 0.5], "velocity": [0.3, 0.0, 0.0]}, "duration": 2.0},
]


def evaluate_module():
    return importlib.import_module("impc_gym.cli.evaluate")


def snapshot(directory: Path) -> dict[str, bytes]:
    """Every file under ``directory`` with its bytes: "nothing changed" is an equal snapshot."""
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def ucb_config(tmp: Path) -> Path:
    cfg = tmp / "ucb.yml"
    cfg.write_text(f"impc_gym/FlightTime-v0:\n  grid: {GRID}\n  c: 0.5\n")
    return cfg


def train_ucb(tmp: Path, out: Path, steps: int = 6, every: int = 3) -> dict:
    return train.main(["--agent", "ucb", "--steps", str(steps), "--checkpoint-every", str(every), "--out", str(out),
                       "--config", str(ucb_config(tmp)), "--no-progress-bar"])


@pytest.fixture(scope="module")
def ucb_run(tmp_path_factory) -> Path:
    """A finished 6-step UCB run with checkpoints every 3 steps (the checkpoint holds step 6)."""
    tmp = tmp_path_factory.mktemp("ucbrun")
    out = tmp / "run"
    train_ucb(tmp, out)
    return out


def resume(out: Path) -> None:
    train.main(["--resume", "--out", str(out), "--no-progress-bar"])


def command(tool: str, *argv, cwd: Path | None = None, limits=None, timeout: float = 120) -> subprocess.CompletedProcess:
    """``python <tool> argv`` of this tree in a child process (``limits``: its ``resource`` limits)."""
    def preexec():
        for which, value in (limits or {}).items():
            resource.setrlimit(which, (value, value))

    return subprocess.run([sys.executable, str(ROOT / tool), *map(str, argv)], capture_output=True, text=True,
                          env=ENV, cwd=cwd, timeout=timeout, preexec_fn=preexec if limits else None)


def assert_one_line_error(proc: subprocess.CompletedProcess, *named: str) -> str:
    """Exit code 2, no traceback, and one ``error:`` line naming every text of ``named``."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, proc.stderr
    for text in named:
        assert text in errors[0], f"{text!r} not in {errors[0]!r}"
    return errors[0]



def wait_for(condition, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {seconds} s")
        time.sleep(0.1)


def assert_refused(call, *named: str) -> str:
    with pytest.raises(ValueError) as info:
        call()
    for text in named:
        assert text in str(info.value), f"{text!r} not in {str(info.value)!r}"
    return str(info.value)


# ---------------------------------------------------------------------------------------- 1. runs are never wiped
def test_an_existing_run_is_refused_and_overwrite_moves_it_aside(ucb_run, tmp_path):
    out = tmp_path / "R"
    shutil.copytree(ucb_run, out)
    before = snapshot(out)
    assert_refused(lambda: train_ucb(tmp_path, out, steps=5), str(out), "--resume", "--overwrite")
    assert snapshot(out) == before
    train.main(["--agent", "ucb", "--steps", "2", "--checkpoint-every", "2", "--out", str(out), "--overwrite",
                "--config", str(ucb_config(tmp_path)), "--no-progress-bar"])
    assert snapshot(tmp_path / "R.old-1") == before  # moved aside whole, not deleted
    assert (out / "progress.csv").read_text().count("\n") == 3


def test_a_typo_in_env_leaves_nothing_behind(tmp_path):
    out = tmp_path / "typo"
    assert_refused(lambda: train.main(["--agent", "ucb", "--env", "impc_gym/FlightTim-v0", "--out", str(out),
                                       "--no-progress-bar"]), "FlightTim-v0", "--env")
    assert not out.exists()


def test_bad_hyperparameters_leave_nothing_behind(tmp_path):
    cfg = tmp_path / "ppo.yml"
    cfg.write_text("impc_gym/FlightTime-v0:\n  n_steps: 0\n")
    out = tmp_path / "ppo"
    assert_refused(lambda: train.main(["--agent", "ppo", "--config", str(cfg), "--out", str(out), "--no-progress-bar"]),
                   str(cfg), "n_steps")
    assert not out.exists()


# ---------------------------------------------------------------------------------------- 2. no code from a file
class _Marker:
    """Unpickling this creates the marker file: what a crafted model would do to whoever loads it."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def sb3_style_zip(path: Path, marker: Path) -> None:
    """SB3's own zip layout (pickled ``policy_class`` in ``data``) with the member the old loader read."""
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>",
                             ":serialized:": base64.b64encode(pickle.dumps(_Marker(marker))).decode()}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("impc_agent.json", json.dumps({"format": "impc_gym.agents.sb3", "kind": "ppo",
                                                  "action_map": {"low": 0.5, "high": 10.0, "normalized": True}}))


def own_style_zip(valid: Path, path: Path, marker: Path, member: str) -> None:
    """A valid agent zip whose tensor file (or replay buffer) is replaced by a pickle that creates the marker."""
    import torch

    buf = io.BytesIO()
    if member == "parameters.pt":
        torch.save({"params": _Marker(marker), "variables": {}, "torch_rng": torch.get_rng_state()}, buf)
    else:
        np.savez(buf, pos=np.int64(1), full=np.bool_(False), observations=np.array([_Marker(marker)], dtype=object))
    with zipfile.ZipFile(valid) as src, zipfile.ZipFile(path, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, buf.getvalue() if name == member else src.read(name))
        if member not in src.namelist():
            dst.writestr(member, buf.getvalue())


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("pporun")
    cfg = tmp / "ppo.yml"
    cfg.write_text("impc_gym/FlightTime-v0:\n  n_steps: 4\n  batch_size: 4\n  n_epochs: 1\n")
    out = tmp / "run"
    train.main(["--agent", "ppo", "--steps", "8", "--checkpoint-every", "4", "--out", str(out), "--config", str(cfg),
                "--no-progress-bar"])
    return out


def crafted_files(ppo_run: Path, tmp: Path, marker: Path) -> list[Path]:
    sb3 = tmp / "sb3.zip"
    sb3_style_zip(sb3, marker)
    files = [sb3]
    for member in ("parameters.pt", "replay_buffer.npz"):
        files.append(tmp / f"own-{member}.zip")
        own_style_zip(ppo_run / "model.zip", files[-1], marker, member)
    return files


def test_the_crafted_payloads_are_real(ppo_run, tmp_path):
    """The payloads do create the marker when unpickled the way SB3's own loader and torch's default do."""
    import torch
    from stable_baselines3.common.save_util import json_to_data

    marker = tmp_path / "marker"
    sb3, own, _ = crafted_files(ppo_run, tmp_path, marker)
    with zipfile.ZipFile(sb3) as z:
        json_to_data(z.read("data").decode())
    assert marker.exists()
    marker.unlink()
    with zipfile.ZipFile(own) as z:
        torch.load(io.BytesIO(z.read("parameters.pt")), weights_only=False)
    assert marker.exists()


def test_a_crafted_model_never_runs_code_from_evaluate_or_resume(ppo_run, tmp_path):
    marker = tmp_path / "marker"
    ev = evaluate_module()
    scen = tmp_path / "scenarios.json"
    scen.write_text(json.dumps(SCENARIOS[:1]))
    for i, crafted in enumerate(crafted_files(ppo_run, tmp_path, marker)):
        # evaluate.py policies --policy DIR
        policy = tmp_path / f"policy-{i}"
        policy.mkdir()
        shutil.copy(crafted, policy / "model.zip")
        with pytest.raises(SystemExit) as info:
            ev.main(["policies", "--policy", str(policy), "--scenarios", str(scen), "--out", str(tmp_path / f"ev-{i}"),
                     "--no-bound", "--no-plots", "--no-progress", "--tuning", "2", "--t-o-grid", "2.4"])
        assert info.value.code == 2
        # train.py --resume, with state.json updated so that the hash check lets the loader see the file
        run = tmp_path / f"run-{i}"
        shutil.copytree(ppo_run, run)
        state_path = run / "checkpoint" / "state.json"
        state = json.loads(state_path.read_text())
        shutil.copy(crafted, run / "checkpoint" / state["model"])
        state["model_sha256"] = hashlib.sha256(crafted.read_bytes()).hexdigest()
        state_path.write_text(json.dumps(state))
        before = snapshot(run)
        assert_refused(lambda run=run: resume(run), state["model"])
        assert snapshot(run) == before
        assert not marker.exists(), f"{crafted.name} ran code"


def test_sb3_agents_round_trip_through_the_safe_format(ppo_run):
    agent = load_agent(ppo_run / "model.zip")
    with zipfile.ZipFile(ppo_run / "model.zip") as z:
        assert sorted(z.namelist()) == ["impc_agent.json", "parameters.pt"]
    obs = np.zeros((3, 17), np.float32)
    again = load_agent(ppo_run / "model.zip")
    np.testing.assert_array_equal(agent.predict(obs)[0], again.predict(obs)[0])
    assert agent.num_steps == 8


# ---------------------------------------------------------------------------------------- 3. evaluations are kept
def eval_args(run: Path, scen: Path, out: Path) -> list[str]:
    return ["policies", "--policy", str(run), "--scenarios", str(scen), "--out", str(out), "--t-o-grid", *map(str, GRID),
            "--oracle-step", "2.0", "--tuning", "2", "--no-bound", "--no-plots", "--no-progress"]


def test_an_unwritable_out_is_refused_before_flying(ucb_run, tmp_path, monkeypatch):

    flown = []
    monkeypatch.setattr(policy_eval, "fly_evaluation_task", lambda task: flown.append(task))
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    scen = tmp_path / "s.json"
    scen.write_text(json.dumps(SCENARIOS))
    with pytest.raises(SystemExit):
        evaluate_module().main(eval_args(ucb_run, scen, blocker / "out"))
    assert flown == []


def test_an_interrupted_evaluation_keeps_its_rows_and_resumes(ucb_run, tmp_path, monkeypatch):

    scen = tmp_path / "s.json"
    scen.write_text(json.dumps(SCENARIOS))
    ev = evaluate_module()
    whole = tmp_path / "whole"
    assert ev.main(eval_args(ucb_run, scen, whole)) == 0
    real, calls = evaluation_flights.fly_evaluation_task, []

    def stop_at_third(task):
        calls.append(task["index"])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(policy_eval, "fly_evaluation_task", stop_at_third)
    cut = tmp_path / "cut"
    with pytest.raises(SystemExit) as interrupted:
        ev.main(eval_args(ucb_run, scen, cut))
    assert interrupted.value.code == 130
    assert (cut / "tasks.jsonl").read_text().count("\n") == 2
    with pytest.raises(SystemExit):  # neither --resume nor --overwrite: the partial evaluation is kept
        ev.main(eval_args(ucb_run, scen, cut))
    calls.clear()
    monkeypatch.setattr(policy_eval, "fly_evaluation_task", lambda task: calls.append(task) or real(task))
    assert ev.main([*eval_args(ucb_run, scen, cut), "--resume"]) == 0
    assert len(calls) == 2  # four tasks (2 test + 2 tuning scenarios), two reused
    strict = json.loads((cut / "results.json").read_text(), parse_constant=pytest.fail)
    assert strict["rows"] == json.loads((whole / "results.json").read_text())["rows"]
    assert ev.main([*eval_args(ucb_run, scen, cut), "--overwrite"]) == 0
    assert (tmp_path / "cut.old-1" / "results.json").is_file()


# ---------------------------------------------------------------------------------------- 4. damaged runs
def damage(run: Path, relative: str, edit) -> None:
    path = run / relative
    path.write_bytes(edit(path.read_bytes()))


def with_model_hash(run: Path) -> None:
    """Make state.json agree with the (edited) checkpoint model, so that the model's content is what is checked."""
    state_path = run / "checkpoint" / "state.json"
    state = json.loads(state_path.read_text())
    state["model_sha256"] = hashlib.sha256((run / "checkpoint" / state["model"]).read_bytes()).hexdigest()
    state_path.write_text(json.dumps(state))


def model_json(run: Path) -> Path:
    return next((run / "checkpoint").glob("model-*.json"))


def edit_model(run: Path, edit) -> None:
    path = model_json(run)
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))  # Python writes NaN as the non-JSON NaN, as a careless tool would
    with_model_hash(run)


DAMAGES = {
    "cut mid-row": (lambda r: damage(r, "progress.csv", lambda b: b[:b.index(b"\n4,") + 5]),
                    ["progress.csv", "line 5", "cut mid-row"]),
    "row deleted": (lambda r: damage(r, "progress.csv", lambda b: b.replace(b.split(b"\n")[3] + b"\n", b"")),
                    ["progress.csv", "line 4", "contiguous"]),
    "row edited": (lambda r: damage(r, "progress.csv", lambda b: b.replace(b"\n2,-", b"\n2,-1")),
                   ["progress.csv", "differ"]),
    "bad header": (lambda r: damage(r, "progress.csv", lambda b: b"step,reward\n" + b.split(b"\n", 1)[1]),
                   ["progress.csv", "line 1", "header"]),
    "model steps != state": (lambda r: edit_model(r, lambda d: d["state"].update(num_steps=300)),
                             ["model-", "300", "6"]),
    "NaN count": (lambda r: edit_model(r, lambda d: d["state"]["counts"].__setitem__(0, float("nan"))),
                  ["model-", "non-finite"]),
    "null count": (lambda r: edit_model(r, lambda d: d["state"]["counts"].__setitem__(0, None)),
                   ["model-", "counts", "non-finite"]),
    "negative count": (lambda r: edit_model(r, lambda d: d["state"]["counts"].__setitem__(0, -1)),
                       ["model-", "counts", "negative"]),
    "action map low > high": (lambda r: edit_model(r, lambda d: d["state"]["action_map"].update(low=10.0, high=0.5)),
                              ["model-", "action_map"]),
    "model replaced": (lambda r: damage(r, "checkpoint/state.json", lambda b: b.replace(b'"model_sha256": "', b'"model_sha256": "0')),
                       ["model-", "SHA-256"]),
    "state.json missing": (lambda r: (r / "checkpoint" / "state.json").unlink(), ["state.json", "missing"]),
    "checkpoint missing": (lambda r: shutil.rmtree(r / "checkpoint"), ["state.json", "missing"]),
    "state.json broken": (lambda r: damage(r, "checkpoint/state.json", lambda b: b[:-7]),
                          ["state.json", "not valid JSON", "line 1"]),
    "config.yml broken": (lambda r: damage(r, "config.yml", lambda b: b + b"\nsteps: [unclosed\n"),
                          ["config.yml", "not valid YAML", "line"]),
    "config.yml steps": (lambda r: damage(r, "config.yml", lambda b: b.replace(b"steps: 6", b"steps: -6")),
                         ["config.yml", "steps"]),
    "config.yml agent": (lambda r: damage(r, "config.yml", lambda b: b.replace(b"agent: ucb", b"agent: thompson")),
                         ["config.yml", "hyperparams", "'thompson'"]),
}


@pytest.mark.parametrize("name", list(DAMAGES))
def test_a_damaged_run_is_refused_naming_file_and_line_and_nothing_changes(ucb_run, tmp_path, name):
    run = tmp_path / "run"
    shutil.copytree(ucb_run, run)
    edit, named = DAMAGES[name]
    edit(run)
    before = snapshot(run)
    assert_refused(lambda: train.main(["--resume", "--out", str(run), "--steps", "9", "--no-progress-bar"]), *named)
    assert snapshot(run) == before


def test_rows_after_the_checkpoint_and_a_cut_last_row_are_flown_again(tmp_path, monkeypatch):
    out = tmp_path / "run"
    original = ProgressWriter.__call__

    def half_row_at_5(self, rec):
        if rec["step"] == 5:  # what a kill in the middle of a write leaves
            self.rows._f.write("5,-3.1")
            self.rows._f.flush()
            raise KeyboardInterrupt
        original(self, rec)

    monkeypatch.setattr(ProgressWriter, "__call__", half_row_at_5)
    with pytest.raises(KeyboardInterrupt):
        train_ucb(tmp_path, out)
    monkeypatch.setattr(ProgressWriter, "__call__", original)
    resume(out)
    reference = tmp_path / "reference"
    train_ucb(tmp_path, reference)
    assert (out / "progress.csv").read_bytes() == (reference / "progress.csv").read_bytes()
    assert (out / "model.json").read_bytes() == (reference / "model.json").read_bytes()


# ---------------------------------------------------------------------------------------- 5. valid output only
def with_field(path: tuple, value) -> dict:
    data = json.loads(json.dumps(SCENARIOS[1]))
    node = data
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    return data


@pytest.mark.parametrize(("data", "field"), [
    ({"start": [1000.0, 0.0, 1.0]}, "scenario.start"),
    ({"start": [0.0, 0.0, -100.0]}, "scenario.start[2]"),
    ({"target": {"kind": "circle", "radius": 5.0, "period": 0.001}}, "scenario.target.period"),
    ({"target": {"kind": "circle", "radius": 50.0, "period": 0.5}}, "peak target speed"),
    ({"target": {"kind": "line", "start": [1.0, 0.0, 0.5], "velocity": [1e300, 0.0, 0.0]}}, "scenario.target.velocity"),
    ({"target": {"kind": "line", "start": [1.0, 0.0, 0.5], "velocity": [0.0, 0.0, -1.0]}}, "scenario.target.velocity[2]"),
    ({"target": {"kind": "point", "position": [1e300, 0.0, 0.5]}}, "scenario.target.position[0]"),
    ({"target": {"kind": "circle", "radius": 1e300}}, "scenario.target.radius"),
    ({"target": {"kind": "circle", "altitude": -1.0}}, "scenario.target.altitude"),
    ({"target": {"kind": "circle", "phase": 1e300}}, "scenario.target.phase"),
    ({"duration": 1e-300}, "scenario.duration"),
    ({"tolerance": 1e300}, "scenario.tolerance"),
])
def test_implausible_scenarios_are_refused_naming_the_field(data, field):
    assert_refused(lambda: Scenario.from_dict(data), field)


def test_the_paper_scenario_and_the_samplers_stay_valid():
    from impc_gym.core.scenarios import ScenarioSampler, paper_scenario
    from impc_gym.envs.config import load_env_config, resolve_sampler

    paper_scenario()
    conservative = resolve_sampler(load_env_config(ROOT / "env_configs" / "conservative.yml")["scenario_sampler"])
    rng = np.random.default_rng(7)
    for sampler in (ScenarioSampler(), conservative):
        for _ in range(2000):
            sampler.sample(rng)
    assert_refused(lambda: ScenarioSampler(altitude_range=(-1.0, 2.0)), "scenario_sampler.altitude_range[0]")
    assert_refused(lambda: ScenarioSampler(center_span=200.0), "scenario_sampler")


def test_results_json_is_strict_and_flags_non_finite_values():
    text = strict_json({"a": [1.0, float("inf")], "b": {"c": float("nan")}, "d": np.float32(2.5)})
    data = json.loads(text, parse_constant=pytest.fail)
    assert data == {"a": [1.0, None], "b": {"c": None}, "d": 2.5, "nonfinite": ["a[1]", "b.c"]}


# ---------------------------------------------------------------------------------------- 6. errors say where
def test_yaml_and_json_syntax_errors_name_file_and_line(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("impc_gym/FlightTime-v0:\n  c: [0.5\n")
    assert_refused(lambda: run_config.load_hyperparams(bad, "ucb", "impc_gym/FlightTime-v0"), str(bad), "line 3")
    scen = tmp_path / "s.json"
    scen.write_text('[{"duration": 2.0},\n {"duration": }]')
    from impc_gym.experiments.common.scenario_sets import load_scenarios

    assert_refused(lambda: load_scenarios(str(scen), 0), str(scen), "line 2")
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    assert_refused(lambda: load_agent(deep), str(deep), "nested too deeply")
    assert_refused(lambda: read_yaml(tmp_path / "none.yml"), "none.yml", "no such")


@pytest.mark.parametrize(("text", "named"), [
    ('c: "abc"', ["c must be a number", "'abc'"]),
    ("c: -5", ["c must be in [0, inf]", "-5"]),
    ("c: .nan", ["c must be finite"]),
    ("c: true", ["c must be a number"]),
    ("grid: [1.0, x]", ["grid[1]"]),
    ("seed: 1.5", ["seed must be an integer"]),
])
def test_hyperparameter_values_are_type_and_range_checked(tmp_path, text, named):
    cfg = tmp_path / "ucb.yml"
    cfg.write_text(f"impc_gym/FlightTime-v0:\n  {text}\n")
    assert_refused(lambda: run_config.load_hyperparams(cfg, "ucb", "impc_gym/FlightTime-v0"), str(cfg),
                   "'impc_gym/FlightTime-v0'", *named)


def test_sb3_hyperparameters_and_a_misspelt_env_section(tmp_path):
    cfg = tmp_path / "ppo.yml"
    cfg.write_text("impc_gym/FlightTime-v0:\n  learning_rate: -1\n")
    assert_refused(lambda: run_config.load_hyperparams(cfg, "ppo", "impc_gym/FlightTime-v0"), str(cfg), "learning_rate")
    cfg.write_text("impc_gym/FlightTime-v0:\n  n_epochs: 2.5\n")
    assert_refused(lambda: run_config.load_hyperparams(cfg, "ppo", "impc_gym/FlightTime-v0"), "n_epochs", "integer")
    typo = tmp_path / "typo.yml"
    typo.write_text("impc_gym/FlightTim-v0:\n  c: 0.1\n")
    assert_refused(lambda: run_config.load_hyperparams(typo, "ucb", "impc_gym/FlightTime-v0"), str(typo), "FlightTim-v0",
                   "not a registered env")


def test_a_bad_scenario_in_a_list_names_its_index(tmp_path):
    from impc_gym.experiments.common.scenario_sets import load_scenarios

    scen = tmp_path / "s.json"
    scen.write_text(json.dumps([SCENARIOS[0], SCENARIOS[1], {"target": {"kind": "circle", "radius": -1.0}}]))
    assert_refused(lambda: load_scenarios(str(scen), 0), str(scen), "scenario [2]", "scenario.target.radius")


@pytest.mark.parametrize("env_id", ["impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0"])
def test_unknown_make_kwargs_and_non_real_actions_are_value_errors(env_id):
    assert_refused(lambda: gym.make(env_id, foo=1), "foo", "allowed")
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0, options={"scenario": SCENARIOS[0]})
    for action in ("2", ["2"], True, np.array([True]), 1 + 1j, np.array([1 + 1j]), None, object()):
        assert_refused(lambda action=action: env.unwrapped.t_o_from_action(action), "action")
    assert env.unwrapped.t_o_from_action(np.array([2], dtype=np.int64)) == (2.0, False)


def test_strict_json_reader_refuses_nan_and_names_the_source(tmp_path):
    path = tmp_path / "x.json"
    path.write_text('{"a": NaN}')
    assert_refused(lambda: read_json(path), str(path), "non-finite")
    assert_refused(lambda: parse_json(b"\xff", "src"), "src", "UTF-8")


# ---------------------------------------------------------------------------------------- kill -9
@pytest.mark.slow
@pytest.mark.parametrize(("agent", "steps", "every"), [("linucb", 40, 10), ("ppo", 24, 8)])
def test_kill_9_then_resume_equals_an_uninterrupted_run(tmp_path, agent, steps, every):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_kill_resume import kill_resume_trials

    config = None
    if agent == "ppo":
        config = tmp_path / "ppo.yml"
        config.write_text("impc_gym/FlightTime-v0:\n  n_steps: 4\n  batch_size: 4\n  n_epochs: 1\n")
    # One trial, killed mid-run (asserted); benchmarks/bench_kill_resume.py runs 20.
    res = kill_resume_trials(1, agent, steps, every, seed=3, work=tmp_path, config=config, rng_seed=5)
    assert res["identical"], res["results"]
    assert res["killed_mid_run"] >= 1


# ---------------------------------------------------------------------------------------- malformed files
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**400, 10**400) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)
FIELD_NAMES = st.sampled_from(["target", "kind", "radius", "period", "start", "velocity", "position", "duration",
                               "tolerance", "mass_scale", "wind", "c", "grid", "seed", "n_steps", "learning_rate",
                               "alpha", "step", "rows", "model", "env", "agent", "counts", "state"])


def mutate(data: bytes, draw) -> bytes:
    """A damaged copy of a valid file: cut, bytes flipped, a field's value replaced, or random content."""
    how = draw(st.sampled_from(["cut", "flip", "replace", "random", "json"]))
    if how == "cut":
        return data[:draw(st.integers(0, max(len(data) - 1, 0)))]
    if how == "flip":
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1:]
    if how == "replace":
        field = draw(FIELD_NAMES).encode()
        value = json.dumps(draw(JSON_VALUES)).encode()
        return data.replace(b'"' + field + b'": ', b'"' + field + b'": ' + value + b", \"_\": ", 1) \
            if b'"' + field + b'"' in data else data.replace(field + b": ", field + b": " + value + b" #", 1)
    if how == "random":
        return draw(st.binary(max_size=80))
    return json.dumps(draw(JSON_VALUES)).encode()


MALFORMED = settings(max_examples=150, deadline=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def assert_value_error_naming(call, path: Path) -> None:
    try:
        call()
    except ValueError as e:
        assert str(path) in str(e), f"{path} not named in {e!r}"


@MALFORMED
@given(data=st.data())
def test_malformed_scenario_files_give_value_errors_naming_the_file(tmp_path, data):
    from impc_gym.experiments.common.scenario_sets import load_scenarios

    path = tmp_path / "scenarios.json"
    path.write_bytes(mutate(json.dumps(SCENARIOS, indent=1).encode(), data.draw))
    assert_value_error_naming(lambda: load_scenarios(str(path), 0), path)


@MALFORMED
@given(data=st.data())
def test_malformed_hyperparameter_files_give_value_errors_naming_the_file(tmp_path, data):
    agent = data.draw(st.sampled_from(["ucb", "linucb", "cem", "linear_gaussian", "ppo", "sac"]))
    path = tmp_path / "hp.yml"
    valid = (ROOT / "hyperparams" / f"{agent}.yml").read_bytes()
    path.write_bytes(mutate(valid, data.draw))
    assert_value_error_naming(lambda: run_config.load_hyperparams(path, agent, "impc_gym/FlightTime-v0"), path)


@MALFORMED
@given(data=st.data())
def test_malformed_run_folders_give_value_errors_naming_the_file_and_change_nothing(ucb_run, tmp_path_factory, data):
    run = tmp_path_factory.mktemp("malformed") / "run"
    shutil.copytree(ucb_run, run)
    files = sorted(str(p.relative_to(run)) for p in run.rglob("*") if p.is_file() and p.name != "model.json")
    target = run / data.draw(st.sampled_from(files))
    target.write_bytes(mutate(target.read_bytes(), data.draw))
    before = snapshot(run)

    def validate():
        run_dir.load_checkpoint(run_config.resumed_config(run))

    assert_value_error_naming(validate, target)
    assert snapshot(run) == before


# ---------------------------------------------------------------------------------------- symlinks, bounds, interrupts
@pytest.mark.slow
def test_a_symlink_to_a_running_commands_out_finds_its_lock(tmp_path):
    out, config = tmp_path / "R", ucb_config(tmp_path)
    first = subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--agent", "ucb", "--random-scenarios",
                              "--steps", "1000000", "--checkpoint-every", "5", "--out", "R", "--config", str(config),
                              "--no-progress-bar"], cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: (out / "checkpoint" / "state.json").is_file() or first.poll() is not None, 120,
                 "the first run checkpointed")
        assert first.poll() is None, first.stderr.read().decode()
        (tmp_path / "link").symlink_to("R")  # as `ln -s R link`
        (tmp_path / "parent").symlink_to(tmp_path)
        for via in ("link", "parent/R", "parent/link"):
            assert_one_line_error(command("train.py", "--resume", "--out", via, "--no-progress-bar", cwd=tmp_path),
                                  f"--out {via}", f"pid {first.pid}")
        assert_one_line_error(command("tune.py", "--controller", "lqr", "--resume", "--out", "link", "--no-progress",
                                      cwd=tmp_path), f"pid {first.pid}")
        assert_one_line_error(command("evaluate.py", "landscape", "--scenarios", "random:2", "--resume", "--out",
                                      "link", "--no-progress", cwd=tmp_path), f"pid {first.pid}")
        assert first.poll() is None
    finally:
        first.terminate()
        first.wait()
    assert first.returncode == 128 + signal.SIGTERM
    steps = [int(line.split(",")[0]) for line in (out / "progress.csv").read_text().splitlines()[1:]]
    assert steps == list(range(1, len(steps) + 1))  # one writer: every step once, in order
    run_dir.load_checkpoint(run_config.resumed_config(out))  # and it resumes


BOUNDED_READ = """
import json, resource, signal, sys, time
from pathlib import Path
from agents.foreign import read_zoo_yaml
held = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmSize:"))
resource.setrlimit(resource.RLIMIT_AS, (held + (300 << 20), resource.getrlimit(resource.RLIMIT_AS)[1]))
signal.alarm(5)  # SIGALRM ends the process: a read that takes 5 s fails the test
start = time.perf_counter()
try:
    read_zoo_yaml(Path(sys.argv[1]))
except ValueError as e:
    print(json.dumps({"error": str(e), "seconds": time.perf_counter() - start}))
"""


def alias_bomb(path: Path) -> Path:
    """rl-zoo3's config.yml whose env_kwargs.scenario_sampler expands to 10**10 values (under 1 kB)."""
    levels = ["- &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"] + [f"- &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 10)]
    path.write_text("!!python/object/apply:collections.OrderedDict\n- - - bomb\n    - " + "\n      ".join(levels)
                    + "\n  - - env_kwargs\n    - scenario_sampler: *a9\n")
    return path


def sparse_2_gb(path: Path) -> Path:
    """A file of 2 GB that holds no data blocks (a hole): cheap to make, expensive to read whole."""
    with open(path, "wb") as f:
        f.truncate(2 << 30)
    return path


@pytest.mark.parametrize("make", [alias_bomb, sparse_2_gb], ids=["alias bomb", "2 GB sparse"])
def test_a_foreign_config_is_refused_within_5_s_and_300_mb(tmp_path, make):
    path = make(tmp_path / "config.yml")
    proc = subprocess.run([sys.executable, "-c", BOUNDED_READ, str(path)], capture_output=True, text=True, env=ENV,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout, (proc.returncode, proc.stderr[-2000:])
    error = json.loads(proc.stdout)["error"]
    assert error.startswith(str(path)) and ("aliases" in error or "bytes" in error) and len(error) < 300, error


def test_bad_values_are_quoted_short_however_large(tmp_path):
    from impc_gym.envs.config import check_env_config

    bomb = [1] * 10
    for _ in range(9):
        bomb = [bomb] * 10  # 10**10 values, shared
    for value in (bomb, "x" * 10**7, list(range(10**6))):
        message = assert_refused(lambda value=value: check_env_config({"scenario_sampler": value}, "cfg"), "cfg", "scenario_sampler")
        assert len(message) < 400, message
    deep = "[" * 150 + "]" * 150
    (tmp_path / "deep.yml").write_text(deep)
    assert_refused(lambda: read_yaml(tmp_path / "deep.yml"), str(tmp_path / "deep.yml"), "nested more than 100")
    assert_refused(lambda: parse_json(deep, "deep.json"), "deep.json", "nested more than 100")


class _ClassName:
    """A class reference written into a pickle by name (the class need not exist here)."""

    def __init__(self, module: str, name: str):
        self.module, self.name = module, name

    def __call__(self):
        raise AssertionError("never called: only pickled")


class _Instance:
    """An instance of the class ``name`` with ``state``, as pickle writes one."""

    def __init__(self, name: _ClassName, state: dict):
        self.name, self.state = name, state

    def __reduce__(self):
        return self.name, (), self.state


class _Writer(pickle._Pickler):
    dispatch = {**pickle._Pickler.dispatch,
                _ClassName: lambda self, c: self.write(pickle.GLOBAL + f"{c.module}\n{c.name}\n".encode())}


class _Unfilled:
    """An array of ``n`` float64 made at load by ``numpy.ndarray(shape)``: 1.6 GB announced in a few bytes."""

    def __init__(self, n: int):
        self.n = n

    def __reduce__(self):
        return np.ndarray, ((self.n,),)


def vecnormalize_pickle(path: Path, mean, var) -> Path:
    """A ``vecnormalize.pkl`` of admitted names only, with ``obs_rms`` holding ``mean`` and ``var``."""
    rms = _Instance(_ClassName("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
                    {"mean": mean, "var": var, "count": 1.0})
    top = _Instance(_ClassName("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
                    {"obs_rms": rms, "norm_obs": True, "epsilon": 1e-8, "clip_obs": 10.0})
    buffer = io.BytesIO()
    _Writer(buffer, protocol=4).dump(top)
    path.write_bytes(buffer.getvalue())
    return path


def test_vecnormalize_statistics_must_fit_the_envs_observations(tmp_path):
    from agents.vecnormalize import read_vecnormalize

    n = 17
    space = gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)  # FlightTime-v0's observations
    good = read_vecnormalize(vecnormalize_pickle(tmp_path / "ok.pkl", np.zeros(n), np.ones(n)), space)
    assert good(np.ones(n, dtype=np.float32)).shape == (n,)
    for name, mean, var, named in [("huge", _Unfilled(200_000_000), np.ones(n), ["obs_rms.mean", "(200000000,)"]),
                                   ("long", np.zeros(n), np.ones(n + 1), ["obs_rms.var", f"({n + 1},)", f"({n},)"]),
                                   ("ints", np.zeros(n, dtype=np.int64), np.ones(n), ["obs_rms.mean", "float"])]:
        path = vecnormalize_pickle(tmp_path / f"{name}.pkl", mean, var)
        assert path.stat().st_size < 4096
        assert_refused(lambda path=path: read_vecnormalize(path, space), str(path), *named)


def test_an_empty_file_is_refused_wherever_a_mapping_is_required(tmp_path, capsys):
    from impc_gym.cli import tune as tune_cli

    empty = tmp_path / "empty.yml"
    empty.write_text("# nothing but a comment\n")
    out = str(tmp_path / "out")
    for name, run in [("train --env-config", lambda: train.cli(["--agent", "ucb", "--env-config", str(empty),
                                                                  "--out", out, "--no-progress-bar"])),
                      ("train --config", lambda: train.cli(["--agent", "ucb", "--config", str(empty), "--out", out,
                                                              "--no-progress-bar"])),
                      ("evaluate --env-config", lambda: evaluate_module().main(["policies", "--scenarios", "random:2",
                                                                                "--env-config", str(empty), "--out",
                                                                                out, "--no-progress"])),
                      ("tune --spaces", lambda: tune_cli.cli(["--controller", "lqr", "--spaces", str(empty), "--out",
                                                              out, "--no-progress"]))]:
        try:
            code = run()
        except SystemExit as e:
            code = e.code
        lines = capsys.readouterr().err.splitlines()
        assert code == 2 and len(lines) == 1, (name, code, lines)
        assert f"{empty}: the " in lines[0] and "it is empty" in lines[0], (name, lines)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.yml"]


def interrupt_case(tool: str, tmp: Path) -> tuple[list[str], Path]:
    """A small command of ``tool`` run in ``tmp`` and the file whose first line (a run: whose being) says it
    has something to resume."""
    if tool == "train.py":
        return ["--agent", "ucb", "--random-scenarios", "--steps", "60", "--checkpoint-every", "5", "--seed", "4",
                "--out", "R", "--config", str(ucb_config(tmp)), "--no-progress-bar"], tmp / "R" / "checkpoint" / "state.json"
    if tool == "evaluate.py":
        return ["policies", "--scenarios", "random:2", "--out", "E", "--tuning", "1", "--no-bound", "--no-plots", "--t-o-grid",
                "1", "2", "4", "--oracle-step", "2.5", "--no-progress"], tmp / "E" / "tasks.jsonl"
    return ["--controller", "lqr", "--trials", "3", "--scenarios", "random:3", "--validation", "2", "--seed", "3",
            "--out", "T", "--no-progress"], tmp / "T" / "flights.jsonl"


@pytest.mark.slow
@pytest.mark.parametrize(("tool", "signum"), [("train.py", signal.SIGINT), ("evaluate.py", signal.SIGTERM),
                                              ("tune.py", signal.SIGINT)])
def test_an_interrupt_is_one_line_naming_the_resume_that_then_completes(tmp_path, tool, signum):
    argv, log = interrupt_case(tool, tmp_path)
    # Ctrl-C at its default in the command, as in a terminal: a test runner started in the background
    # of a non-interactive shell ignores SIGINT, and a child would inherit that and never see it.
    process = subprocess.Popen([sys.executable, str(ROOT / tool), *argv], cwd=tmp_path, env=ENV,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    wait_for(lambda: (log.is_file() and (log.suffix == ".json" or "\n" in log.read_text())) or process.poll() is not None,
             120,
             f"{tool} under way")
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signum, err[-2000:]
    assert "Traceback" not in err and len(err.splitlines()) == 1, err[-2000:]
    assert f": interrupted; resume with python {ROOT / tool} " in err, err
    resume = shlex.split(err.split("resume with ", 1)[1])
    assert resume[-1] == "--resume" and resume[2:-1] == argv
    again = subprocess.run([sys.executable, *resume[1:]], cwd=tmp_path, env=ENV, capture_output=True, text=True,
                           timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    if tool == "train.py":  # every step once, as an uninterrupted run writes them
        whole = tmp_path / "whole"
        train.main([*argv[:argv.index("--out")], "--out", str(whole), *argv[argv.index("--out") + 2:]])
        assert (tmp_path / "R" / "progress.csv").read_bytes() == (whole / "progress.csv").read_bytes()


def test_a_write_that_fails_names_its_file(tmp_path, monkeypatch):
    from impc_gym.utils import files

    rows = files.RowAppender("/dev/full")
    with pytest.raises(OSError) as full:
        rows.write("a row")
    assert full.value.filename == "/dev/full" and files.os_error_text(full.value).startswith("/dev/full: No space")
    with pytest.raises(OSError):
        rows.close()  # its buffer still holds the row: closing fails as writing did, naming the file too
    target = tmp_path / "results.json"
    target.write_text("old")

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", disk_full)
    with pytest.raises(OSError) as failed:
        files.atomic_write_text(target, "new")
    assert files.os_error_text(failed.value) == f"{target}: No space left on device"
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


@pytest.mark.parametrize("env_id", ["impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0"])
@pytest.mark.parametrize("value", ["yes", "no", 1, None])
def test_env_flags_are_strict_booleans(env_id, value):
    assert_refused(lambda: gym.make(env_id, normalize_action=value), "normalize_action", "true or false")
    assert gym.make(env_id, normalize_action=np.bool_(True)).unwrapped.normalize_action is True

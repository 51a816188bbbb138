"""Output folders and user input, as a new user meets them: one command per folder at a time (two
real processes), nothing moved aside unless asked and only after the inputs are checked, resumed
evaluations that notice a changed policy, bounded counts, steps and sizes, huge integers, and every
plain mistake a one-line error (exit code 2) with every file's bytes unchanged."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_reliability import (
    ENV,
    GRID,
    SCENARIOS,
    assert_one_line_error,
    command,
    eval_args,
    snapshot,
    ucb_config,
    wait_for,
)

import impc_gym  # noqa: F401  (registers the envs)
from impc_gym.cli import evaluate, train
from impc_gym.core.scenarios import PAPER_SCENARIO, Scenario
from impc_gym.experiments.common import run_config, run_dir
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.evaluation import policies, policy_eval
from impc_gym.experiments.studies import landscape
from impc_gym.experiments.training import training
from impc_gym.utils import files

ROOT = Path(__file__).resolve().parents[1]
NINES = int("9" * 400)


def usage_error(main, argv: list[str], capsys, *named: str) -> str:
    """``main(argv)`` in this process ends in exit code 2 with one ``error:`` line naming ``named``."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    return assert_one_line_error(subprocess.CompletedProcess([], 2, "", err), *named)


def train_cli(argv: list[str]) -> None:
    """``impc-train``: exit codes as ``SystemExit``, like evaluate.py's."""
    code = train.cli([*argv, "--no-progress-bar"])
    if code:
        raise SystemExit(code)


@contextlib.contextmanager
def capped(seconds: float = 120, memory: int = 3 << 30):
    """The block gets ``seconds`` of wall time (then ``TimeoutError``) and ``memory`` bytes of data
    beyond what the process holds now (then ``MemoryError``): a hang or a blow-up fails the test
    instead of the machine."""
    def expire(*_):
        raise TimeoutError(f"still running after {seconds} s")

    held = next(int(line.split()[1]) * 1024 for line in Path("/proc/self/status").read_text().splitlines()
                if line.startswith("VmData:"))
    old_limit = resource.getrlimit(resource.RLIMIT_DATA)
    cap = held + memory if old_limit[1] == resource.RLIM_INFINITY else min(held + memory, old_limit[1])
    old_handler = signal.signal(signal.SIGALRM, expire)
    resource.setrlimit(resource.RLIMIT_DATA, (cap, old_limit[1]))
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old_handler)
        resource.setrlimit(resource.RLIMIT_DATA, old_limit)


def scenario_file(tmp: Path, scenarios=SCENARIOS, name: str = "s.json") -> Path:
    path = tmp / name
    path.write_text(json.dumps(scenarios))
    return path


@pytest.fixture(scope="module")
def ucb_run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("run")
    out = tmp / "run"
    train.main(["--agent", "ucb", "--steps", "4", "--checkpoint-every", "2", "--out", str(out), "--config",
                str(ucb_config(tmp)), "--no-progress-bar"])
    return out


# ---------------------------------------------------------------------------------------- 1. one command per folder
@pytest.mark.slow
def test_a_second_command_on_a_held_run_folder_is_refused_naming_the_holder(tmp_path):
    out, config = tmp_path / "R", ucb_config(tmp_path)
    first = subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--agent", "ucb", "--random-scenarios",
                              "--steps", "1000000", "--checkpoint-every", "10", "--seed", "1", "--out", str(out),
                              "--config", str(config), "--no-progress-bar"],
                             env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: (out / "checkpoint" / "state.json").is_file() or first.poll() is not None, 120,
                 "the first run checkpointed")
        assert first.poll() is None, first.stderr.read().decode()
        for extra in ([], ["--overwrite"], ["--resume"]):
            second = command("train.py", "--agent", "ucb", "--random-scenarios", "--steps", "30", "--seed", "2",
                             "--out", out, "--config", config, "--no-progress-bar", *extra)
            assert_one_line_error(second, str(out), f"pid {first.pid}")
        landscape = command("evaluate.py", "landscape", "--scenarios", "random:4", "--out", out, "--no-progress")
        assert_one_line_error(landscape, f"pid {first.pid}")
        assert first.poll() is None
    finally:
        first.kill()
        first.wait()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".R.lock", "R", "ucb.yml"]  # nothing moved aside
    cfg = yaml.safe_load((out / "config.yml").read_text())
    assert (cfg["seed"], cfg["steps"]) == (1, 1000000)  # the first run's, whole
    before = snapshot(out)
    run_dir.load_checkpoint(run_config.resumed_config(out))  # it validates
    with files.output_lock(out):  # a killed holder holds nothing: its stale lock file is taken over
        pass
    assert snapshot(out) == before and not (tmp_path / ".R.lock").exists()


def test_output_lock_refuses_a_second_holder_and_leaves_nothing_behind(tmp_path):
    out = tmp_path / "new" / "E"
    with files.output_lock(out):
        with pytest.raises(ValueError, match=rf"in use by another command \(pid {os.getpid()}"):
            with files.output_lock(tmp_path / "new" / "." / "E"):
                pass
    assert list(tmp_path.iterdir()) == []  # the parent it made, the empty folder and the lock file are gone


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["evaluate", "landscape"])
def test_kill_9_then_resume_of_an_evaluation_equals_an_uninterrupted_one(tmp_path, mode):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_kill_resume import kill_evaluation_trials

    res = kill_evaluation_trials(1, mode, scenarios=3, seed=3, work=tmp_path, rng_seed=1)
    assert res["identical"], res["results"]
    assert res["killed_mid_run"] >= 1, res["results"]


# ---------------------------------------------------------------------------------------- 3. stale resumes
def adaptive_run(tmp: Path, name: str, t_o: float) -> Path:
    """A 3-step UCB run on FlightTimeAdaptive-v0 whose only arm is ``t_o``."""
    config = tmp / f"{name}.yml"
    config.write_text(f"impc_gym/FlightTimeAdaptive-v0:\n  grid: [{t_o}]\n")
    train.main(["--agent", "ucb", "--env", "impc_gym/FlightTimeAdaptive-v0", "--config", str(config), "--steps", "3",
                "--checkpoint-every", "3", "--out", str(tmp / name), "--no-progress-bar"])
    return tmp / name


def policy_rows(out: Path) -> list[dict]:
    return [r for r in json.loads((out / "results.json").read_text())["rows"] if r["method"].startswith("policy:")]


def test_a_resumed_evaluation_flies_a_changed_policy_again(tmp_path):
    run, other = adaptive_run(tmp_path, "run", 1.0), adaptive_run(tmp_path, "other", 5.0)
    scen = scenario_file(tmp_path)
    assert evaluate.main(eval_args(run, scen, tmp_path / "E")) == 0
    assert {r["t_o"] for r in policy_rows(tmp_path / "E")} == {1.0}
    for name in ("model.json", "config.yml"):  # the run's policy changes in place (retrained, say)
        shutil.copy(other / name, run / name)
    assert evaluate.main([*eval_args(run, scen, tmp_path / "E"), "--resume"]) == 0
    assert evaluate.main(eval_args(run, scen, tmp_path / "fresh")) == 0
    assert policy_rows(tmp_path / "E") == policy_rows(tmp_path / "fresh")
    assert {r["t_o"] for r in policy_rows(tmp_path / "E")} == {5.0}


def test_resume_keys_hold_the_content_of_the_policies_and_of_the_configuration(ucb_run, tmp_path, monkeypatch):
    tasks = []

    def seen(worker, t, *args, **kwargs):
        tasks.extend(t)
        raise Started

    monkeypatch.setattr(policy_eval, "run_tasks", seen)
    with pytest.raises(Started):
        policy_eval.evaluate_policies([str(ucb_run)], str(scenario_file(tmp_path)), 0, tmp_path / "E", policy_eval.EvaluationOptions(t_o_grid=GRID,
                             oracle_step=2.0, tuning=2, bound=False, echo=False, make_plots=False), RunOptions(progress=False))
    digest = policies.content_hash(ucb_run / "model.json")
    test = [t for t in tasks if t["kind"] == "test"]
    assert test and all(t["policy_sha256"]["run"]["model"] == digest for t in test)
    assert all(t["config_sha256"] == policies.content_hash({}) for t in tasks)


# ---------------------------------------------------------------------------------------- 4. unbounded inputs
def billion_laughs(path: Path) -> Path:
    levels = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    levels += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 10)]
    path.write_text("impc_gym/FlightTime-v0:\n  c: 0.5\n" + "".join(f"  {line}\n" for line in levels))
    return path


@pytest.mark.parametrize(("tool", "argv", "named"), [
    ("evaluate", ["policies", "--scenarios", "random:99999999999999999999"], ["--scenarios", "100000"]),
    ("evaluate", ["policies", "--scenarios", "random:4", "--oracle-step", "1e-9"], ["--oracle-step", "1000"]),
    ("evaluate", ["landscape", "--scenarios", "random:4", "--t-o-step", "1e-9"], ["--t-o-step", "1000"]),
    ("train", ["--agent", "ucb", "--eval-every", "1", "--eval-episodes", "100000000000000"], ["--eval-episodes"]),
    ("train", ["--agent", "ucb", "--steps", str(10**30)], ["--steps"]),
    ("train", ["--agent", "ucb", "--seed", str(2**64)], ["--seed"]),
])
def test_a_huge_count_or_a_tiny_step_is_refused_before_any_work(tmp_path, capsys, tool, argv, named):
    out = tmp_path / "out"
    with capped(seconds=60, memory=1 << 30):
        usage_error(evaluate.main if tool == "evaluate" else train_cli, [*argv, "--out", str(out)], capsys, *named)
    assert list(tmp_path.iterdir()) == []


def test_a_yaml_file_of_expanding_aliases_is_refused_as_it_is_read(tmp_path, capsys):
    path = billion_laughs(tmp_path / "laughs.yml")  # under 1 kB, 10**10 values expanded
    with capped(seconds=30, memory=1 << 30):
        usage_error(train_cli, ["--agent", "ucb", "--config", str(path), "--out", str(tmp_path / "out")], capsys,
                    str(path), "aliases")
    (tmp_path / "big.yml").write_text("# " + "x" * files.MAX_YAML_BYTES + "\n")
    with pytest.raises(ValueError, match="more than"):
        files.read_yaml(tmp_path / "big.yml")
    (tmp_path / "self.yml").write_text("a: &a [*a]\n")
    with pytest.raises(ValueError, match="itself"):
        files.read_yaml(tmp_path / "self.yml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.yml", "laughs.yml", "self.yml"]


def test_a_model_zip_with_a_member_that_inflates_past_the_bound_is_refused_unread(tmp_path, capsys):
    from agents.sb3 import META_NAME

    run = tmp_path / "run"
    run.mkdir()
    zeros = bytes(1 << 20)
    with zipfile.ZipFile(run / "model.zip", "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open(META_NAME, "w", force_zip64=True) as member:
            for _ in range((files.MAX_ZIP_MEMBER_BYTES >> 20) + 1):
                member.write(zeros)
    assert (run / "model.zip").stat().st_size < 8 << 20
    before = snapshot(tmp_path)
    with capped(seconds=60, memory=1 << 30):  # inflating it would need more than this
        usage_error(evaluate.main, ["policies", "--policy", str(run), "--scenarios", "paper", "--out", str(tmp_path / "E")], capsys,
                    str(run / "model.zip"), META_NAME, "inflates")
    assert snapshot(tmp_path) == before and not (tmp_path / "E").exists()


# ---------------------------------------------------------------------------------------- 5. huge integers
def test_integers_beyond_any_float_are_named_errors_everywhere(tmp_path, capsys):
    with pytest.raises(ValueError, match="scenario.duration"):
        Scenario.from_dict({**PAPER_SCENARIO, "duration": NINES})
    env = gym.make("impc_gym/FlightTime-v0")
    with pytest.raises(ValueError, match="scenario.target.radius"):
        env.reset(options={"scenario": {**PAPER_SCENARIO, "target": {**PAPER_SCENARIO["target"], "radius": NINES}}})
    env.close()
    scen = tmp_path / "s.json"
    scen.write_text(json.dumps([{**SCENARIOS[0], "duration": NINES}]))
    envcfg = tmp_path / "env.yml"
    envcfg.write_text(f"controller_settings:\n  q: {NINES}\n")
    before = snapshot(tmp_path)
    usage_error(evaluate.main, ["policies", "--scenarios", str(scen), "--out", str(tmp_path / "E")], capsys, str(scen), "duration")
    usage_error(evaluate.main, ["landscape", "--scenarios", "random:4", "--env-config", str(envcfg), "--out",
                                str(tmp_path / "L")], capsys, str(envcfg), "q", "bits")
    usage_error(train_cli, ["--agent", "ucb", "--env-config", str(envcfg), "--out", str(tmp_path / "R")], capsys,
                str(envcfg), "bits")
    assert snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["env.yml", "s.json"]


# ---------------------------------------------------------------------------------------- 6. inputs before the move
def test_overwrite_checks_every_input_before_moving_anything(tmp_path, capsys):
    for name in ("E", "L"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "tasks.jsonl").write_text("")
        (tmp_path / name / "results.json").write_text("{}")
    bad = tmp_path / "bad.json"
    bad.write_text('[{"duration": "long"}]')
    before = snapshot(tmp_path)
    usage_error(evaluate.main, ["policies", "--policy", str(tmp_path / "does-not-exist"), "--scenarios", "paper", "--out",
                                str(tmp_path / "E"), "--overwrite"], capsys, "does-not-exist")
    usage_error(evaluate.main, ["landscape", "--scenarios", str(bad), "--out", str(tmp_path / "L"), "--overwrite"],
                capsys, str(bad), "duration")
    usage_error(evaluate.main, ["policies", "--scenarios", "paper", "--out", str(tmp_path / "E")], capsys, "--overwrite")
    assert snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["E", "L", "bad.json"]


# ---------------------------------------------------------------------------------------- 7. plain mistakes
def test_plain_mistakes_are_one_line_errors_that_change_nothing(tmp_path, capsys):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    before = snapshot(tmp_path)
    usage_error(evaluate.main, ["--quick", "--out", str(a_file)], capsys, str(a_file))
    usage_error(evaluate.main, ["policies", "--scenarios", "paper", "--out", "/proc/nonexistent/x"], capsys, "/proc/nonexistent/x")
    usage_error(train_cli, ["--agent", "ucb", "--out", "/proc/nonexistent/x"], capsys, "/proc/nonexistent/x")
    usage_error(train_cli, ["--agent", "ucb", "--out", str(a_file)], capsys, str(a_file), "is a file")
    assert snapshot(tmp_path) == before and [p.name for p in tmp_path.iterdir()] == ["a-file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="permissions do not stop root")
def test_a_read_only_run_or_parent_is_a_one_line_error(ucb_run, tmp_path, capsys):
    run = tmp_path / "parent" / "run"
    shutil.copytree(ucb_run, run)
    before = snapshot(tmp_path)
    run.chmod(0o555)
    try:
        usage_error(train_cli, ["--resume", "--out", str(run), "--steps", "6"], capsys, str(run))
        run.chmod(0o755)
        run.parent.chmod(0o555)
        usage_error(train_cli, ["--agent", "ucb", "--out", str(run), "--overwrite", "--config",
                                str(ucb_run.parent / "ucb.yml")], capsys, str(run))
    finally:
        run.parent.chmod(0o755)
        run.chmod(0o755)
    assert snapshot(tmp_path) == before


def test_overwrite_without_the_right_to_rename_is_a_one_line_error(ucb_run, tmp_path, capsys, monkeypatch):
    run = tmp_path / "run"
    shutil.copytree(ucb_run, run)
    before = snapshot(tmp_path)

    def refused(source, target):  # what a folder without write permission (or a busy mount) answers
        raise PermissionError(13, "Permission denied", str(source), None, str(target))

    monkeypatch.setattr(os, "rename", refused)
    usage_error(train_cli, ["--agent", "ucb", "--steps", "2", "--out", str(run), "--overwrite", "--config",
                            str(ucb_config(tmp_path))], capsys, "--overwrite", str(run), "Permission denied")
    (tmp_path / "ucb.yml").unlink()
    assert snapshot(tmp_path) == before


def test_a_write_past_the_file_size_limit_is_a_one_line_error(tmp_path):
    config = ucb_config(tmp_path)
    proc = command("train.py", "--agent", "ucb", "--steps", "40", "--checkpoint-every", "40", "--out", tmp_path / "R",
                   "--config", config, "--no-progress-bar", limits={resource.RLIMIT_FSIZE: 600})
    assert_one_line_error(proc, "File too large", str(tmp_path / "R"))  # the file that hit the limit is named


# ---------------------------------------------------------------------------------------- 8. a run's config.yml
@pytest.mark.parametrize(("field", "value"), [("env_kwargs", {"foo": 1}), ("agent", 42), ("env", [1, 2])])
def test_evaluate_checks_a_runs_config_as_train_does(ucb_run, tmp_path, capsys, field, value):
    run = tmp_path / "run"
    shutil.copytree(ucb_run, run)
    cfg = yaml.safe_load((run / "config.yml").read_text())
    (run / "config.yml").write_text(yaml.safe_dump({**cfg, field: value}))
    before = snapshot(tmp_path)
    usage_error(evaluate.main, ["policies", "--policy", str(run), "--scenarios", "paper", "--out", str(tmp_path / "E")], capsys,
                str(run / "config.yml"), field)
    assert snapshot(tmp_path) == before and not (tmp_path / "E").exists()


# ---------------------------------------------------------------------------------------- and the small ones
def test_a_start_beyond_the_crash_distance_is_refused_at_reset():
    far = {**PAPER_SCENARIO, "target": {"kind": "point", "position": [60.0, 0.0, 0.5]}}
    Scenario.from_dict(far)  # a valid scenario (within the 100-m file limit) ...
    for env_id in ("impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0"):
        env = gym.make(env_id)
        with pytest.raises(ValueError, match="crash_distance"):  # ... that no env can fly: refused at reset
            env.reset(options={"scenario": far})
        env.close()


def test_an_empty_out_is_refused_not_the_default(tmp_path, capsys):
    usage_error(train_cli, ["--agent", "ucb", "--out", ""], capsys, "--out")
    usage_error(evaluate.main, ["policies", "--scenarios", "paper", "--out", ""], capsys, "--out")
    assert not (Path.cwd() / "runs" / "ucb-0").exists()


def test_out_dot_with_overwrite_moves_the_working_folder_aside(ucb_run, tmp_path):
    work = tmp_path / "work"
    shutil.copytree(ucb_run, work)
    before = snapshot(work)
    proc = command("train.py", "--agent", "ucb", "--steps", "2", "--checkpoint-every", "2", "--out", ".", "--overwrite",
                   "--config", ucb_config(tmp_path), "--no-progress-bar", cwd=work)
    assert proc.returncode == 0, proc.stderr
    assert snapshot(tmp_path / "work.old-1") == before
    assert (work / "progress.csv").read_text().count("\n") == 3


def test_resume_may_raise_the_steps_but_not_lower_them(ucb_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(ucb_run, run)
    before = snapshot(run)
    usage_error(train_cli, ["--resume", "--out", str(run), "--steps", "2"], capsys, "--steps", "4")
    assert snapshot(run) == before


def test_atomic_files_get_the_mode_of_every_other_file(tmp_path):
    files.atomic_write_text(tmp_path / "atomic", "x")
    rows = files.RowAppender(tmp_path / "rows")
    rows.close()
    assert (tmp_path / "atomic").stat().st_mode == (tmp_path / "rows").stat().st_mode


def test_a_refused_evaluation_leaves_no_empty_folder(tmp_path, capsys):
    bad = scenario_file(tmp_path, [{"duration": -1}], "bad.json")
    usage_error(evaluate.main, ["policies", "--scenarios", str(bad), "--out", str(tmp_path / "a" / "E")], capsys, str(bad))
    usage_error(evaluate.main, ["landscape", "--scenarios", str(bad), "--out", str(tmp_path / "L")], capsys, str(bad))
    assert [p.name for p in tmp_path.iterdir()] == ["bad.json"]


# ---------------------------------------------------------------------------------------- bounds, fuzzed
class Started(Exception):
    """Raised where the flying would begin: every check before it has passed."""


NUMBERS = (st.integers(-5, 300) | st.floats(-1.0, 20.0) | st.integers() | st.integers(-10**500, 10**500)
           | st.floats(allow_nan=True, allow_infinity=True)
           | st.sampled_from([0, 1, -1, 2**63, 2**64, 10**5, 10**6, 1e-9, 1e-300, 5e-324, 1e308]))
TRAIN_OPTIONS = ("--steps", "--seed", "--n-envs", "--checkpoint-every", "--eval-every", "--eval-episodes")
EVALUATE_OPTIONS = ("--seed", "--workers", "--t-o-grid", "--oracle-step", "--tuning", "--bound-budget",
                    "--bound-intervals", "--scenarios random:")
LANDSCAPE_OPTIONS = ("--seed", "--workers", "--t-o-step", "--scenarios random:")
PAPER_OPTIONS = ("--duration", "--t-o", "--bound-intervals")
MODES = {"policies": (EVALUATE_OPTIONS, ["policies", "--scenarios", "random:2", "--tuning", "2", "--no-bound", "--t-o-grid", "1", "2"]),
         "landscape": (LANDSCAPE_OPTIONS, ["landscape", "--scenarios", "random:4"]), "paper": (PAPER_OPTIONS, [])}
FUZZ = settings(max_examples=120, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def numeric_argv(option: str, value) -> list[str]:
    text = repr(value) if isinstance(value, float) else str(value)
    return ["--scenarios", f"random:{text}"] if option == "--scenarios random:" else [option, text]


def ends_cleanly(call, what) -> None:
    """``call()`` reaches :class:`Started` or is a usage error (exit 2) / ``ValueError``, within the
    caps: never another exception, a hang or a blow-up."""
    with capped(seconds=120, memory=3 << 30):
        try:
            call()
        except (Started, ValueError):
            pass
        except SystemExit as e:
            assert e.code == 2, what


@FUZZ
@given(option=st.sampled_from(TRAIN_OPTIONS), value=NUMBERS)
def test_every_numeric_option_of_train_ends_in_a_start_or_a_clear_error(tmp_path_factory, monkeypatch, option, value):
    monkeypatch.setattr(training, "progress_bar", lambda *a, **k: (_ for _ in ()).throw(Started()))
    out = tmp_path_factory.mktemp("fuzz") / "R"
    argv = ["--agent", "ucb", "--steps", "4", "--out", str(out), *numeric_argv(option, value)]
    ends_cleanly(lambda: train_cli(argv), argv)


@FUZZ
@given(mode=st.sampled_from(sorted(MODES)), data=st.data())
def test_every_numeric_option_of_evaluate_ends_in_a_start_or_a_clear_error(tmp_path_factory, monkeypatch, mode, data):
    def start(*args, **kwargs):
        raise Started

    monkeypatch.setattr(policy_eval, "run_tasks", start)
    monkeypatch.setattr(landscape, "run_tasks", start)
    monkeypatch.setattr(evaluate, "reproduce_paper", start)
    options, base = MODES[mode]
    out = tmp_path_factory.mktemp("fuzz") / "E"
    argv = [*base, "--no-progress", "--out", str(out), *numeric_argv(data.draw(st.sampled_from(options)),
                                                                     data.draw(NUMBERS))]
    ends_cleanly(lambda: evaluate.main(argv if mode == "paper" else [*argv, "--no-plots"]), argv)


SCENARIO_FIELDS = [("duration",), ("tolerance",), ("mass_scale",), ("wind", 0), ("start", 2), ("target", "radius"),
                   ("target", "period"), ("target", "altitude"), ("target", "phase"), ("target", "center", 1)]


@FUZZ
@given(path=st.sampled_from(SCENARIO_FIELDS), value=NUMBERS)
def test_every_numeric_scenario_field_gives_a_scenario_or_a_clear_error(path, value):
    data = json.loads(json.dumps(PAPER_SCENARIO))
    holder = data
    for key in path[:-1]:
        holder = holder[key]
    holder[path[-1]] = value
    ends_cleanly(lambda: Scenario.from_dict(data), data)

"""The package among the tools its users have: SB3's Monitor and TensorBoard scalars, held-out
evaluations, rl-zoo3, console scripts from a non-editable install, gymnasium's module:id form, the
examples, impc-plot, scipy's bootstrap and the seed streams."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from impc_gym.cli import train
from impc_gym.core import seeding
from impc_gym.experiments.common import run_config, run_dir, stats
from impc_gym.experiments.common.run_config import RunConfig
from impc_gym.experiments.training import training

ROOT = Path(__file__).resolve().parents[1]
SHORT_GRID = [1.0, 2.4, 5.0]
# a short scenario family: flights of at most 2 s keep the held-out evaluations cheap
SHORT_SAMPLER = {"duration": 2.0}


def run(argv: list[str], cwd: Path, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run a command; its output is in the assertion message when it fails."""
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})
    assert done.returncode == 0, f"{argv} exited {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def scalar_tags(tb_dir: Path) -> set[str]:
    """Every scalar tag in the TensorBoard event files under ``tb_dir``, read with tensorboard's reader."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in tb_dir.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


@pytest.fixture(scope="module")
def env_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("envcfg") / "short.yml"
    path.write_text(yaml.safe_dump({"scenario_sampler": SHORT_SAMPLER}))
    return path


# ---------------------------------------------------------------------------------------------- SB3 + TensorBoard
@pytest.mark.parametrize("algo, hyperparams", [
    ("ppo", {"n_steps": 8, "batch_size": 8, "n_epochs": 1}),
    ("sac", {"learning_starts": 4, "batch_size": 4, "gradient_steps": 1}),
])
def test_sb3_tensorboard_has_the_episode_reward_and_the_evaluation(tmp_path, env_config, algo, hyperparams):
    cfg = tmp_path / f"{algo}.yml"
    cfg.write_text(yaml.safe_dump({"impc_gym/FlightTime-v0": hyperparams}))
    out = tmp_path / "run"
    train.main(["--algo", algo, "-n", "16", "--checkpoint-every", "8", "--eval-every", "8", "--eval-episodes", "2",
                "--env-config", str(env_config), "--config", str(cfg), "--out", str(out), "-tb", str(tmp_path / "tb"),
                "--no-progress-bar"])
    tags = scalar_tags(tmp_path / "tb")
    assert "rollout/ep_rew_mean" in tags, tags  # Monitor inside make_vec_env
    assert {"eval/mean_reward", "eval/success_rate", "eval/mean_t_o"} <= tags, tags
    evals = rows(out / "eval.csv")
    assert [int(r["step"]) for r in evals] == [8, 16]
    assert all(-10.0 < float(r["mean_reward"]) < 0.0 for r in evals)


def test_n_envs_2_learns_on_a_subproc_vec_env_of_monitors(tmp_path, env_config):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import SubprocVecEnv

    cfg = train.config_from_args(train.parse_args(
        ["--agent", "ppo", "--n-envs", "2", "--env-config", str(env_config), "--out", str(tmp_path / "r")]))
    venv = training.make_env(RunConfig.from_dict(yaml.safe_load(yaml.safe_dump(cfg.to_dict())), "config.yml"))
    try:
        assert isinstance(venv, SubprocVecEnv)
        assert venv.env_is_wrapped(Monitor) == [True, True]
        venv.set_attr("t_o_high", 7.0, indices=[1])  # indices reach the one subprocess named
        assert venv.get_attr("t_o_high") == [10.0, 7.0]
    finally:
        venv.close()


@pytest.mark.slow
def test_a_ppo_run_on_two_subproc_envs_loads_and_resumes_to_the_same_files(tmp_path, env_config, monkeypatch):
    from agents import load_agent

    cfg = tmp_path / "ppo.yml"
    cfg.write_text(yaml.safe_dump({"impc_gym/FlightTime-v0": {"n_steps": 4, "batch_size": 8, "n_epochs": 1}}))
    argv = ["--agent", "ppo", "--n-envs", "2", "-n", "16", "--checkpoint-every", "8", "--env-config", str(env_config),
            "--config", str(cfg), "--no-progress-bar"]
    train.main([*argv, "--out", str(tmp_path / "whole")])
    assert load_agent(tmp_path / "whole" / "model.zip").model.n_envs == 2
    original = run_dir.save_checkpoint

    def killed_at_16(agent, out, env_rng):
        if agent.num_steps == 16:
            raise KeyboardInterrupt("killed")
        original(agent, out, env_rng)

    monkeypatch.setattr(training, "save_checkpoint", killed_at_16)
    with pytest.raises(KeyboardInterrupt):
        train.main([*argv, "--out", str(tmp_path / "cut")])
    monkeypatch.setattr(training, "save_checkpoint", original)
    train.main(["--resume", "--out", str(tmp_path / "cut"), "--no-progress-bar"])
    for name in ("progress.csv", "model.zip"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


# ---------------------------------------------------------------------------------------------- held-out evaluation
def test_a_killed_run_with_evaluations_resumes_to_the_same_files(tmp_path, env_config, monkeypatch):
    cfg = tmp_path / "ucb.yml"
    cfg.write_text(yaml.safe_dump({"impc_gym/FlightTime-v0": {"grid": SHORT_GRID}}))
    argv = ["--agent", "ucb", "--steps", "8", "--checkpoint-every", "2", "--eval-every", "4", "--eval-episodes", "2",
            "--env-config", str(env_config), "--config", str(cfg), "--no-progress-bar"]
    train.main([*argv, "--out", str(tmp_path / "whole")])
    original = run_dir.save_checkpoint

    def killed_before_the_last_checkpoint(agent, out, env_rng):
        if agent.num_steps == 8:  # its evaluation's eval.csv row is written, the checkpoint is not
            raise KeyboardInterrupt("killed")
        original(agent, out, env_rng)

    monkeypatch.setattr(training, "save_checkpoint", killed_before_the_last_checkpoint)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        train.main([*argv, "--out", str(cut)])
    assert [int(r["step"]) for r in rows(cut / "eval.csv")] == [4, 8]
    monkeypatch.setattr(training, "save_checkpoint", original)
    train.main(["--resume", "--out", str(cut), "--no-progress-bar"])
    for name in ("progress.csv", "eval.csv", "model.json"):
        assert (cut / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


def test_evaluations_touch_no_training_state(tmp_path, env_config):
    cfg = tmp_path / "ucb.yml"
    cfg.write_text(yaml.safe_dump({"impc_gym/FlightTime-v0": {"grid": SHORT_GRID}}))
    common = ["--agent", "ucb", "--steps", "6", "--checkpoint-every", "2", "--env-config", str(env_config),
              "--config", str(cfg), "--no-progress-bar"]
    train.main([*common, "--out", str(tmp_path / "plain")])
    train.main([*common, "--eval-every", "2", "--eval-episodes", "2", "--out", str(tmp_path / "evaluated")])
    for name in ("progress.csv", "model.json"):
        assert (tmp_path / "plain" / name).read_bytes() == (tmp_path / "evaluated" / name).read_bytes()
    held_out = training.eval_scenarios(RunConfig.from_dict(yaml.safe_load((tmp_path / "evaluated" / "config.yml")
                                                                          .read_text()), "config.yml"))
    assert len(held_out) == 2 and held_out[0]["duration"] == 2.0


def test_a_resumed_config_is_checked_like_a_fresh_one(tmp_path):
    out = tmp_path / "run"
    train.main(["--agent", "ucb", "--steps", "2", "--checkpoint-every", "2", "--out", str(out), "--no-progress-bar"])
    cfg = yaml.safe_load((out / "config.yml").read_text())
    for field, value in (("eval_every", -1), ("tensorboard", str(tmp_path / "tb"))):
        (out / "config.yml").write_text(yaml.safe_dump({**cfg, field: value}))
        with pytest.raises(ValueError, match=rf"{out / 'config.yml'}.*{field}"):
            train.main(["--resume", "--out", str(out), "--no-progress-bar"])
        with pytest.raises(ValueError, match=rf"the command line: {field}"):
            RunConfig.from_dict({**cfg, field: value}, "the command line")


# ---------------------------------------------------------------------------------------------- rl-zoo3 and its spellings
def test_shipped_ppo_hyperparams_are_rl_zoo3s_format():
    section = run_config.load_hyperparams(None, "ppo", "impc_gym/FlightTime-v0")
    assert {"n_timesteps", "policy", "normalize"} <= set(section)
    cfg = train.config_from_args(train.parse_args(["--algo", "ppo", "--out", "x"]))
    assert cfg.steps == section["n_timesteps"]  # n_timesteps is the default budget
    assert "n_timesteps" not in cfg.hyperparams and cfg.hyperparams["policy"] == "MlpPolicy"


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_shipped_sb3_hyperparams_train_on_the_random_scenarios_evaluations_fly(algo):
    """rl-zoo3 makes its env with the file's env_kwargs; train.py reads scenario_sampler as --random-scenarios."""
    for env_id in ("impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0"):
        section = run_config.load_hyperparams(None, algo, env_id)
        assert section["env_kwargs"] == {"normalize_action": True, "scenario_sampler": True}
    cfg = train.config_from_args(train.parse_args(["--algo", algo, "--out", "x"]))
    assert cfg.random_scenarios and cfg.gym_kwargs()["scenario_sampler"] is True


@pytest.mark.parametrize("text, named", [
    ("normalize: true", "normalize"),
    ("env_kwargs: {scenario_sampler: true}", "env_kwargs"),
    ("n_timesteps: -5", "n_timesteps"),
])
def test_zoo_keys_train_py_cannot_honour_are_refused(tmp_path, text, named):
    cfg = tmp_path / "ppo.yml"
    cfg.write_text(f"impc_gym/FlightTime-v0:\n  {text}\n")
    with pytest.raises(ValueError, match=rf"{cfg}.*{named}"):
        run_config.load_hyperparams(cfg, "ppo", "impc_gym/FlightTime-v0")


def test_rl_zoo3_spellings_mean_the_same(tmp_path):
    args = train.parse_args(["--algo", "ucb", "-n", "4", "-f", str(tmp_path / "logs"), "--seed", "3"])
    cfg = train.config_from_args(args)
    assert (cfg.agent, cfg.steps, cfg.out) == ("ucb", 4, str(tmp_path / "logs" / "ucb-3"))
    cfg = train.config_from_args(train.parse_args(["--algo", "ppo", "-tb", str(tmp_path / "tb"), "--out", "x"]))
    assert cfg.tensorboard == str(tmp_path / "tb")
    with pytest.raises(ValueError, match="tensorboard"):
        train.config_from_args(train.parse_args(["--agent", "ucb", "-tb", str(tmp_path / "tb")]))


@pytest.fixture(scope="module")
def zoo_logs(tmp_path_factory) -> Path:
    """rl-zoo3's log folder of one PPO run, trained by the README's command with the shipped
    hyperparameters for one of their rollouts (and its update): the zoo tests below
    share it (one training, each rl-zoo3 tool on its output)."""
    pytest.importorskip("rl_zoo3")
    work = tmp_path_factory.mktemp("zoo")
    t0 = time.time()
    run([sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "impc_gym/FlightTime-v0",
         "--gym-packages", "impc_gym", "-n", "64", "-conf", str(ROOT / "impc_gym" / "hyperparams" / "ppo.yml"),
         "-f", str(work / "logs"), "--eval-freq", "-1"], cwd=work)
    print(f"rl-zoo3 -n 64: {time.time() - t0:.1f} s")
    return work / "logs"


@pytest.mark.slow
@pytest.mark.xdist_group("zoo")
def test_rl_zoo3_trains_with_the_shipped_hyperparameters(zoo_logs):
    saved = list((zoo_logs / "ppo").glob("impc_gym-FlightTime-v0_*/impc_gym-FlightTime-v0.zip"))
    assert saved, list(zoo_logs.rglob("*"))
    monitor = (saved[0].parent / "0.monitor.csv").read_text().splitlines()
    assert len(monitor) - 2 >= 64, len(monitor)  # one row per flight after the two header lines


@pytest.mark.slow
@pytest.mark.xdist_group("zoo")
def test_rl_zoo3_then_evaluate_gives_the_table(zoo_logs, tmp_path):
    """The README's two commands: rl-zoo3 trains, evaluate.py policies --policy reads its log folder."""
    done = run([sys.executable, str(ROOT / "evaluate.py"), "policies", "--policy",
                str(zoo_logs / "ppo" / "impc_gym-FlightTime-v0_1"), "--scenarios", "random:1", "--tuning", "1",
                "--no-bound", "--t-o-grid", "2.4", "--oracle-step", "9.5", "--no-plots", "--no-progress",
                "--out", str(tmp_path / "ev")], cwd=tmp_path)
    assert "| policy:impc_gym-FlightTime-v0_1 |" in done.stdout and "| oracle |" in done.stdout


# ---------------------------------------------------------------------------------------------- packaging
@pytest.mark.slow
def test_console_scripts_work_from_a_non_editable_install(tmp_path):
    t0 = time.time()
    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp_path)
    # The dependencies come from this interpreter's site-packages (a path file; installing them again
    # would take a minute and test pip): what is tested is the package as its wheel ships it, which
    # must be the copy the commands run (asserted below). --no-compile: the few modules the commands
    # import are compiled as they are.
    site = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    (site / "dependencies.pth").write_text("\n".join(p for p in sys.path if p.endswith("site-packages")) + "\n")
    # The wheel is built by this interpreter's setuptools and installed alone by its pip.
    run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "--wheel-dir",
         str(tmp_path / "wheel"), str(ROOT)], cwd=tmp_path, timeout=900)
    run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--quiet", "--no-compile",
         "--no-deps", *map(str, (tmp_path / "wheel").glob("impc_gym-*.whl"))], cwd=tmp_path, timeout=900)
    installed = time.time() - t0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run([str(venv / "bin" / "impc-train"), "--agent", "ucb", "--steps", "50", "--out", "X", "--no-progress-bar"],
        cwd=elsewhere)
    assert len(rows(elsewhere / "X" / "progress.csv")) == 50 and (elsewhere / "X" / "model.json").is_file()
    run([str(venv / "bin" / "impc-evaluate"), "policies", "--scenarios", "random:1", "--tuning", "1", "--t-o-grid", "2.4",
         "--oracle-step", "9.5", "--no-bound", "--out", "Y", "--no-progress"], cwd=elsewhere)
    assert (elsewhere / "Y" / "results.md").is_file()
    answer = run([str(venv / "bin" / "python"), "-m", "impc_gym"], cwd=elsewhere).stdout
    assert "impc-train" in answer and "impc_gym/FlightTimeAdaptive-v0" in answer
    found = run([str(venv / "bin" / "python"), "-c", "import impc_gym, os; print(impc_gym.__file__)"], cwd=elsewhere)
    assert str(venv) in found.stdout  # the installed copy, not the checkout
    run([str(venv / "bin" / "python"), "-c", "from impc_gym.experiments.training import sweeps; sweeps.search_space('linucb')"],
        cwd=elsewhere)  # the search spaces of train.py --tune are shipped
    run([str(venv / "bin" / "impc-tune"), "--help"], cwd=elsewhere)
    run([str(venv / "bin" / "python"), "-c", "from impc_gym.experiments.tuning.tuning import load_spaces; from impc_gym.controllers import "
         "NMPC_PRESETS, PRESETS; assert len(load_spaces()) == 5 and 'tuned_impc' in PRESETS and 'tuned' in NMPC_PRESETS"],
        cwd=elsewhere)  # the controller spaces and the tuned presets are shipped (a study needs the tune extra)
    print(f"fresh venv + pip install .: {installed:.1f} s; all: {time.time() - t0:.1f} s")


def test_the_version_and_the_shipped_files():
    import importlib.metadata

    import impc_gym
    from impc_gym.envs.config import load_env_config

    assert impc_gym.__version__ == importlib.metadata.version("impc-gym")
    assert (ROOT / "impc_gym" / "py.typed").is_file() and "MIT License" in (ROOT / "LICENSE").read_text()
    pyproject = (ROOT / "pyproject.toml").read_text()  # tomllib is Python 3.11's; the package runs on 3.10
    assert 'license = "MIT"' in pyproject and "authors = " in pyproject and '"Typing :: Typed"' in pyproject
    assert 'impc_gym = ["py.typed"' in pyproject
    assert load_env_config("conservative") == load_env_config(ROOT / "impc_gym" / "env_configs" / "conservative.yml")
    with pytest.raises(ValueError, match="conservative"):
        load_env_config("no-such-config")


def test_gymnasium_finds_the_envs_without_an_import_and_the_adaptive_one_is_limited(tmp_path):
    code = ("import gymnasium as gym; env = gym.make('impc_gym:impc_gym/FlightTimeAdaptive-v0'); "
            "print(env.spec.max_episode_steps)")
    out = run([sys.executable, "-c", code], cwd=tmp_path).stdout
    assert int(out.strip()) == 12_000


# ---------------------------------------------------------------------------------------------- examples and impc-plot
@pytest.mark.slow
def test_examples_run(tmp_path):
    done = run([sys.executable, str(ROOT / "examples" / "train_ppo_sb3.py"), "64"], cwd=tmp_path)
    assert "t_o = " in done.stdout
    run([sys.executable, str(ROOT / "examples" / "fly_controllers.py"), "--duration", "1.5", "--out", "f.png"],
        cwd=tmp_path)
    assert (tmp_path / "f.png").stat().st_size > 10_000
    train.main(["--agent", "ucb", "--steps", "4", "--random-scenarios", "--out", str(tmp_path / "run"),
                "--no-progress-bar"])
    done = run([sys.executable, str(ROOT / "examples" / "evaluate_run.py"), str(tmp_path / "run"), "--episodes", "2"],
               cwd=tmp_path)
    assert "reward" in done.stdout and "over 2 flights" in done.stdout
    assert len((ROOT / "examples" / "train_ppo_sb3.py").read_text().splitlines()) < 15


def test_impc_plot_draws_runs_and_names_a_bad_file(tmp_path, env_config):
    from impc_gym.cli import plot
    from impc_gym.experiments.training import curves

    a, b = tmp_path / "a", tmp_path / "b"
    common = ["--agent", "ucb", "--steps", "6", "--checkpoint-every", "2", "--env-config", str(env_config),
              "--no-progress-bar"]
    train.main([*common, "--out", str(a), "--eval-every", "2", "--eval-episodes", "1"])
    train.main([*common, "--out", str(b)])
    read = curves.read_curves(a)
    assert list(read["eval_flights"]) == [2, 4, 6] and read["flights"][-1] == 6
    assert plot.cli([str(a), str(b), "--out", str(tmp_path / "c.png"), "--window", "2"]) == 0
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(b / "progress.csv", "a") as f:
        f.write("7,not-a-number,,\n")
    with pytest.raises(SystemExit):
        plot.cli([str(b), "--out", str(tmp_path / "d.png")])
    with pytest.raises(ValueError, match=rf"{b / 'progress.csv'}: line 8"):
        curves.read_curves(b)


# ---------------------------------------------------------------------------------------------- statistics and seeds
def test_intervals_are_scipys_paired_bca_bootstrap():
    from scipy.stats import bootstrap


    x = np.random.default_rng(4).normal(0.03, 0.2, 120)
    got = stats.bootstrap_mean(x)
    want = bootstrap((x,), np.mean, n_resamples=9999, method="BCa", rng=np.random.default_rng(0)).confidence_interval
    assert stats.N_BOOT >= 9999 and (got["lo"], got["hi"]) == pytest.approx((want.low, want.high))
    assert stats.bootstrap_mean(x) == got  # same seed, same interval
    assert stats.bootstrap_mean([1.0] * 30) == {"mean": 1.0, "lo": 1.0, "hi": 1.0, "n": 30}
    best = np.random.default_rng(5).normal(-4.0, 0.5, 120)
    share = stats.gain_share(best + 0.5 * (x + 0.2), best, best + x + 0.2)
    assert share["lo"] < share["mean"] < share["hi"]
    # a policy that always flies the best fixed t_o: no resample moves its share off 0
    assert stats.gain_share(best, best, best + x + 0.2) == {"mean": 0.0, "lo": 0.0, "hi": 0.0, "n": 120}


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 2000), data=st.data())
def test_rates_have_wilson_intervals_that_bound_a_rate_a_bootstrap_would_call_zero(n, data):
    k = data.draw(st.integers(0, n))
    r = stats.rate_interval(k, n)
    z2 = 1.959963984540054 ** 2
    centre, half = (k + z2 / 2) / (n + z2), np.sqrt(z2) / (n + z2) * np.sqrt(k * (n - k) / n + z2 / 4)
    assert (r["lo"], r["hi"]) == pytest.approx((centre - half, centre + half), abs=1e-12)  # Wilson's score interval
    assert r["lo"] <= k / n <= r["hi"] and (k > 0 or r["hi"] > 0)  # 0 of n still bounds the rate above 0
    assert stats.count_of({"mean": k / n, "n": n}, "x") == k
    assert stats.format_rate(k, n).startswith(f"{k}/{n} (")


def test_a_mean_that_is_no_count_is_refused_naming_it():
    with pytest.raises(ValueError, match="tuned lqr crash_rate: mean 0.0123 of n = 200 is not a count"):
        stats.format_rate_stat({"mean": 0.0123, "n": 200}, "tuned lqr crash_rate")
    assert stats.format_rate(0, 200) == "0/200 (0.0 % [0.0, 1.9])" and stats.format_rate(0, 0) == "—"


def test_train_seeds_are_seed_sequence_children():
    want = np.random.SeedSequence(7, spawn_key=(seeding.TRAIN, 50)).generate_state(1, np.uint64)[0]
    assert training.env_seed(7, 50) == int(want)
    assert len({training.env_seed(7, s) for s in range(100)}) == 100
    assert training.agent_seed(7) < 2**32
    keys = (seeding.AGENT, seeding.TRAIN, seeding.EVAL, seeding.TEST, seeding.TUNE)
    assert len(set(keys)) == len(keys)


@pytest.mark.slow
@pytest.mark.xdist_group("zoo")
def test_the_zoo_shim_records_a_video_of_a_zoo_ppo_and_enjoy_runs_it(zoo_logs, tmp_path):
    """``python -m impc_gym.zoo record_video`` (rl-zoo3's has no --gym-packages, nor the run's
    env_kwargs) writes the video of a PPO rl-zoo3 trained with the shipped hyperparameters; enjoy
    replays it."""
    run([sys.executable, "-m", "impc_gym.zoo", "record_video", "--algo", "ppo", "--env", "impc_gym/FlightTime-v0",
         "-f", str(zoo_logs), "-n", "2", "-o", str(tmp_path / "videos")], cwd=tmp_path)
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000, videos
    done = run([sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", "impc_gym/FlightTime-v0",
                "--gym-packages", "impc_gym", "-f", str(zoo_logs), "-n", "2", "--no-render"], cwd=tmp_path)
    assert "2 Episodes" in done.stdout


def test_the_zoo_shim_names_its_commands(capsys):
    from impc_gym import zoo

    assert zoo.main(["play"]) == 2
    assert "record_video" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- evaluate.py --quick
def test_a_quick_policy_look_is_small_and_names_the_full_protocol(monkeypatch, capsys):
    from impc_gym.cli import evaluate

    seen = {}
    monkeypatch.setattr(evaluate, "evaluate_policies", lambda runs, spec, seed, out, options, run: seen.update(
        runs=runs, spec=spec, options=options, run=run) or {})
    assert evaluate.main(["policies", "--policy", "runs/a b", "--quick", "--workers", "2", "--seed", "7", "--tuning", "3"]) == 0
    options = seen["options"]
    assert seen["spec"] == "random:10" and options.oracle_step == 0.5 and not options.bound
    assert options.tuning == 3 and seen["run"].workers == 2  # an explicit option wins
    out = capsys.readouterr().out.splitlines()
    assert out[-1].strip() == ("python evaluate.py policies --policy 'runs/a b' --scenarios random:200 --seed 7 "
                               "--workers 2 --out results/policies-full")
    evaluate.main(["policies", "--policy", "p", "--scenarios", "random:40", "--quick"])
    assert seen["spec"] == "random:40" and "--scenarios random:40" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        evaluate.main(["policies", "--policy", "p", "--quick", "--duration", "3"])  # an option of paper alone


@pytest.mark.parametrize(("old", "new"), [
    (["--policy", "runs/a", "--seed", "7"], "policies --policy runs/a --seed 7"),
    (["--scenarios", "random:6", "--workers", "2"], "policies --scenarios random:6 --workers 2"),
    (["--landscape", "--scenarios", "random:8", "--landscape-action", "schedule"],
     "landscape --scenarios random:8 --action schedule"),
    (["--knowledge-cost", "--sampler", "pursuit"], "knowledge-cost --sampler pursuit"),
])
def test_an_old_mode_option_is_refused_in_one_line_naming_its_command(monkeypatch, capsys, old, new):
    from impc_gym.cli import evaluate

    monkeypatch.setattr(sys, "argv", ["evaluate.py"])
    monkeypatch.setattr(evaluate, "reproduce_paper", lambda *a, **k: pytest.fail("the paper reproduction ran"))
    with pytest.raises(SystemExit) as refused:
        evaluate.main(old)
    lines = capsys.readouterr().err.splitlines()
    assert refused.value.code == 2 and len(lines) == 1
    assert lines[0].endswith(f"now: python evaluate.py {new}"), lines


def test_the_cleanrl_style_loop_logs_one_episode_per_flight(tmp_path):
    done = run([sys.executable, str(ROOT / "examples" / "vector_episodes.py"), "--num-envs", "2", "--steps", "2"],
               cwd=tmp_path)
    episodes = [line for line in done.stdout.splitlines() if line.startswith("global_step=")]
    assert [line.split(",")[0] for line in episodes] == ["global_step=2"] * 2 + ["global_step=4"] * 2
    assert all(float(line.split("episodic_return=")[1].split(",")[0]) < 0 for line in episodes)

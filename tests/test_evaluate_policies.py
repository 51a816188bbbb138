"""evaluate.py policies --policy: a tiny trained bandit on three short scenarios, outputs and invariants."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest
import yaml

from impc_gym.core import seeding
from impc_gym.experiments.common import scenario_sets, tasks
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.evaluation import contextual, evaluation_flights, evaluation_report, policies, policy_eval
from impc_gym.experiments.evaluation.baselines import COMPARISONS, METRICS, PROTOCOLS, ROLES, flight_score

SCENARIOS = [
    {"target": {"kind": "point", "position": [1.0, 0.5, 0.5]}, "duration": 3.5},
    {"target": {"kind": "line", "start": [1.0, -0.5, 0.5], "velocity": [0.3, 0.0, 0.0]}, "duration": 3.5},
    {"target": {"kind": "point", "position": [-0.8, 0.8, 0.3]}, "duration": 3.0, "wind": [0.1, 0.0, 0.0]},
]
GRID = [1.0, 2.4, 5.0]
ROW_KEYS = {"scenario", "method", "t_o", "flight_time", "reached", "crashed", "total_error", "min_error", "reward",
            "error"}


def _evaluate_module():
    return importlib.import_module("impc_gym.cli.evaluate")


def _evaluations(tmp):
    """A UCB run dir in train.py's layout (train.py itself, 6 flights of a short scenario), a scenario
    file and its evaluation, with one worker and the bound (``w1``) and with two and no store (``w2``)."""
    from impc_gym.cli import train

    cfg = tmp / "ucb.yml"
    cfg.write_text("impc_gym/FlightTime-v0:\n  grid: [1.0, 2.4, 5.0]\n  c: 0.5\n")
    run = tmp / "runs" / "ucb-tiny"
    train.main(["--agent", "ucb", "--steps", "6", "--seed", "0", "--config", str(cfg), "--out", str(run),
                "--checkpoint-every", "6", "--no-progress-bar"])
    assert (run / "model.json").is_file() and (run / "progress.csv").is_file()
    spec = tmp / "scenarios.json"
    spec.write_text(json.dumps(SCENARIOS))
    common = ["policies", "--policy", str(run), "--scenarios", str(spec), "--seed", "3", "--t-o-grid", *map(str, GRID),
              "--oracle-step", "1.0", "--tuning", "2", "--bound-intervals", "20", "--bound-budget", "3",
              "--no-progress"]
    ev = _evaluate_module()
    assert ev.main([*common, "--out", str(tmp / "w1"), "--workers", "1"]) == 0
    # w2 flies everything (no store), in two processes: the rows are the flights', not the store's
    assert ev.main([*common, "--out", str(tmp / "w2"), "--workers", "2", "--no-bound", "--no-plots", "--no-store"]) == 0


@pytest.fixture(scope="module")
def setup(built_once):
    """The evaluations of :func:`_evaluations`, flown once per test session (``built_once``)."""
    tmp = built_once("evalpol", _evaluations)
    run = tmp / "runs" / "ucb-tiny"
    return {"tmp": tmp, "run": run,
            "w1": json.loads((tmp / "w1" / "results.json").read_text()),
            "w2": json.loads((tmp / "w2" / "results.json").read_text())}


def test_both_protocols_are_flown_and_compared_pair_by_pair(setup):
    res = setup["w1"]
    rows = {(r["scenario"], r["method"]): r for r in res["rows"]}
    tuned = PROTOCOLS["tuned"]
    for i in range(3):
        mpc = rows[(i, "mpc:tuned")]
        assert mpc["error"] is None
        assert mpc["settling_time"] is None or mpc["settling_time"] >= mpc["flight_time"]
        assert rows[(i, "best_ji:tuned")]["t_o"] == tuned["best_ji"].settings.t_o  # the tuned J_i, not the grid's
    methods = {"shared": {"lqr": "lqr", "mpc": "mpc", "nmpc": "nmpc", "best_ji": "best_fixed"},
               "tuned": {role: f"{role}:tuned" for role in ROLES}}
    for protocol, names in methods.items():
        for first, second in COMPARISONS:
            got = res["protocols"][protocol][f"{first}-{second}"]
            if first not in names or second not in names:
                assert got is None  # the cascade's evaluation has no shared NMPC IMPC
                continue
            assert got["pairs"] == 3
            for metric in METRICS:
                want = np.mean([flight_score(rows[(i, names[first])][metric], rows[(i, names[first])]["crashed"],
                                             rows[(i, names[first])]["duration"])
                                - flight_score(rows[(i, names[second])][metric], rows[(i, names[second])]["crashed"],
                                               rows[(i, names[second])]["duration"]) for i in range(3)])
                assert got[metric]["mean"] == pytest.approx(want) and got[metric]["lo"] <= want <= got[metric]["hi"]
    assert {b["flights"] for b in res["tuning_budgets"].values()} == {800}
    assert "## Baselines under both protocols" in (setup["tmp"] / "w1" / "results.md").read_text()


def test_outputs_and_structure(setup):
    out, res = setup["tmp"] / "w1", setup["w1"]
    for name in ("results.json", "results.md", "flight_times.png", "t_o_vs_oracle.png", "learning_curves.png"):
        assert (out / name).is_file(), name
    assert res["n_scenarios"] == 3 and len(res["scenarios"]) == 3
    assert res["oracle_grid"][0] == 0.5 and set(GRID) <= set(res["oracle_grid"])
    methods = {"policy:ucb-tiny", "lqr", "mpc", "nmpc", "best_fixed", "contextual_fit", "contextual_knn", "contextual_gpr",
               "oracle", "bound",
               *(f"impc@{t:g}" for t in GRID), *(f"{role}:tuned" for role in ROLES)}
    assert set(res["summary"]) == methods
    for i in range(3):
        assert {r["method"] for r in res["rows"] if r["scenario"] == i} == methods
    for r in res["rows"]:
        assert ROW_KEYS <= set(r)
        if r["method"] != "bound":
            assert r["error"] is None, r
            assert len(r["total_error"]) == 3 and len(r["min_error"]) == 3
    for s in res["summary"].values():
        assert {"flight_time", "success_rate", "reward", "total_error", "diff_vs_best_fixed", "diff_vs_mpc"} <= set(s)
        assert s["reward"]["lo"] <= s["reward"]["mean"] <= s["reward"]["hi"]
    assert "oracle_gain_share" in res["summary"]["policy:ucb-tiny"]
    assert res["tuning"]["best_fixed_t_o"] in GRID and res["tuning"]["n"] == 2
    # the ceilings are fitted on the full tuning sweep; their rows are the impc@T rows of their choice
    assert res["contextual_fit"]["n_fit"] == 2 and res["contextual_knn"] == {"n_fit": 2, "settings": {"k": 2}}
    rows = {(r["scenario"], r["method"]): r for r in res["rows"]}
    for name in ("contextual_fit", "contextual_knn", "contextual_gpr"):
        for i in range(3):
            fit = rows[(i, name)]
            assert fit["t_o"] in GRID and {**fit, "method": "x"} == {**rows[(i, f"impc@{fit['t_o']:g}")], "method": "x"}
        assert "oracle_gain_share" in res["summary"][name]
    md = (out / "results.md").read_text()
    assert "| policy:ucb-tiny |" in md and "oracle gain captured" in md


def test_reward_is_the_env_definition(setup):
    """Rows' rewards: -flight_time when reached; the policy's t_o is the trained agent's greedy arm."""
    res = setup["w1"]
    for r in res["rows"]:
        if r["method"] != "bound" and r["reached"]:
            assert r["reward"] == pytest.approx(-r["flight_time"])
        elif r["method"] != "bound":
            assert r["reward"] < -3.0  # -(duration + 1 + d)
    pol = [r["t_o"] for r in res["rows"] if r["method"] == "policy:ucb-tiny"]
    assert all(min(abs(t - g) for g in GRID) < 1e-6 for t in pol), pol  # actions are float32


def test_oracle_dominates_every_fixed_t_o(setup):
    res = setup["w1"]
    rew = {(r["scenario"], r["method"]): r["reward"] for r in res["rows"]}
    for i in range(3):
        for t in GRID:
            assert rew[(i, "oracle")] >= rew[(i, f"impc@{t:g}")]
        assert rew[(i, "oracle")] == pytest.approx(max(res["oracle_rewards"][i]))
    oracle_mean = res["summary"]["oracle"]["reward"]["mean"]
    assert all(oracle_mean >= res["summary"][f"impc@{t:g}"]["reward"]["mean"] for t in GRID)
    assert oracle_mean >= res["summary"]["best_fixed"]["reward"]["mean"]
    assert oracle_mean >= res["summary"]["policy:ucb-tiny"]["reward"]["mean"]


def test_bound_below_every_reached_flight(setup):
    res = setup["w1"]
    for i in range(3):
        b = next(r for r in res["rows"] if r["scenario"] == i and r["method"] == "bound")
        if not b["reached"]:
            assert b["error"]  # a failed bound is reported, not fatal
            continue
        for r in res["rows"]:
            if r["scenario"] == i and r["method"] != "bound" and r["reached"]:
                assert b["flight_time"] <= r["flight_time"], (r["method"], r["flight_time"], b["flight_time"])
    assert res["bound"]["faster_than_bound"] == []


def test_two_workers_give_identical_rows(setup):
    # The bound (wall-time capped, so load-dependent in principle) is off in the two-worker run.
    a = [r for r in setup["w1"]["rows"] if r["method"] != "bound"]
    b = setup["w2"]["rows"]
    assert a == b
    assert setup["w1"]["tuning"] == setup["w2"]["tuning"]


def test_failing_flight_is_a_row_not_an_abort(monkeypatch):
    real = evaluation_flights.run_flight

    def flaky(scenario, controller, config=None, params=None):
        if type(controller).__name__ == "CascadeLQR":
            raise RuntimeError("boom")
        return real(scenario, controller, config, params)

    monkeypatch.setattr(evaluation_flights, "run_flight", flaky)  # the worker's own reference
    task = {"kind": "test", "index": 0, "scenario": SCENARIOS[0], "policies": {}, "fixed": [2.4], "controller_settings": {},
            "oracle_grid": [1.0, 2.4], "bound": False, "bound_intervals": 20, "bound_budget": 1.0}
    out = evaluation_flights.fly_evaluation_task(task)
    by = {r["method"]: r for r in out["rows"]}
    assert "RuntimeError: boom" in by["lqr"]["error"] and by["lqr"]["reward"] is None
    assert by["mpc"]["error"] is None and by["oracle"]["reward"] is not None


def test_seed_streams_and_spec_errors(tmp_path):

    a = scenario_sets.load_scenarios("random:3", 5)
    assert a == scenario_sets.load_scenarios("random:3", 5)
    assert a != scenario_sets.random_scenarios(3, 5, seeding.TUNE)
    # training's env stream: reset(seed=s) draws from default_rng(SeedSequence(s)), not this one
    from impc_gym.core.scenarios import ScenarioSampler
    assert a[0] != ScenarioSampler().sample(np.random.default_rng(5)).to_dict()
    assert len(scenario_sets.load_scenarios("paper", 0)) == 1
    with pytest.raises(ValueError):
        scenario_sets.load_scenarios("random:x", 0)
    with pytest.raises(ValueError):
        scenario_sets.load_scenarios(str(tmp_path / "missing.json"), 0)


def test_no_arguments_still_runs_the_paper(monkeypatch):
    ev = _evaluate_module()
    called = {}
    monkeypatch.setattr(ev, "run_paper", lambda args: called.setdefault("out", args.out))
    monkeypatch.setattr(ev, "run_policies", lambda args: pytest.fail("policy mode without --policy/--scenarios"))
    assert ev.main([]) == 0 and "out" in called
    with pytest.raises(SystemExit):
        ev.main(["policies", "--scenarios", "paper", "--quick", "--duration", "3"])


def test_an_env_config_reaches_training_and_every_evaluated_controller(tmp_path):
    """``--env-config`` is stored in the run, shapes its env, and evaluate.py flies the run's scenarios
    and baselines with it; a run is never evaluated against baselines of another config."""
    from impc_gym.cli import train
    from impc_gym.controllers import MPCSettings, make_controller
    from impc_gym.experiments.common.run_config import RunConfig
    from impc_gym.experiments.training import training
    from impc_gym.simulation.flight import SimConfig, run_flight

    env_cfg = tmp_path / "env.yml"
    env_cfg.write_text("scenario_sampler: {tolerance: 0.05, duration: 1.5}\ncontroller_settings: {r: 10.0}\n")
    agent_cfg = tmp_path / "ucb.yml"
    agent_cfg.write_text("impc_gym/FlightTime-v0:\n  grid: [1.0, 5.0]\n")
    run = tmp_path / "run"
    train.main(["--agent", "ucb", "--steps", "2", "--config", str(agent_cfg), "--env-config", str(env_cfg),
                "--out", str(run), "--no-progress-bar"])
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["env_kwargs"] == {"scenario_sampler": {"tolerance": 0.05, "duration": 1.5},
                                 "controller_settings": {"r": 10.0}}
    env = training.make_env(RunConfig.from_dict(cfg, "config.yml")).unwrapped
    assert env.controller.settings.r == 10.0 and env.sampler.tolerance == 0.05

    res = policy_eval.evaluate_policies([str(run)], "random:1", 5, tmp_path / "eval", policy_eval.EvaluationOptions(t_o_grid=[1.0], oracle_step=9.5,
                               tuning=1, bound=False, echo=False, make_plots=False), RunOptions(progress=False))
    assert res["env_kwargs"] == cfg["env_kwargs"]
    scenario = res["scenarios"][0]
    assert scenario["tolerance"] == 0.05 and scenario["duration"] == 1.5
    mpc_row = next(r for r in res["rows"] if r["method"] == "mpc")
    direct = run_flight(scenario, make_controller("mpc", settings=MPCSettings(r=10.0)), SimConfig(stop_at_reach=False))
    assert mpc_row["final_distance"] == float(direct.metrics["final_distance"])
    default = run_flight(scenario, make_controller("mpc"), SimConfig(stop_at_reach=False))
    assert mpc_row["final_distance"] != float(default.metrics["final_distance"])

    with pytest.raises(ValueError, match="trained with env kwargs"):
        policy_eval.evaluate_policies([str(run)], "random:1", 5, tmp_path / "eval2", policy_eval.EvaluationOptions(env_kwargs={}, echo=False), RunOptions(progress=False))


@pytest.mark.parametrize("text, named", [("controller: {r: 1}\n", "controller"),
                                         ("controller_settings: {rr: 1}\n", "rr"),
                                         ("controller_settings: {r: -1}\n", "MPCSettings.r"),
                                         ("scenario_sampler: {toleranc: 0.1}\n", "toleranc")])
def test_a_bad_env_config_names_the_field(tmp_path, text, named):
    from impc_gym.envs.config import load_env_config

    path = tmp_path / "env.yml"
    path.write_text(text)
    with pytest.raises(ValueError, match=named):
        load_env_config(path)


def test_the_nearest_neighbour_ceiling_follows_a_planted_structure(monkeypatch):
    """Tuning scenarios: points at 2-8 m whose best t_o is 1 s when near and 5 s when far (a step in
    the distance feature, which a per-arm linear model can only approximate); the k-NN ceiling picks
    1 s for near evaluation scenarios and 5 s for far ones, and so does the GP regression's."""

    monkeypatch.setitem(contextual.CONTEXTUAL_KNN, "k", 5)
    rng = np.random.default_rng(0)

    def point(d):
        return {"target": {"kind": "point", "position": [float(d), 0.0, 0.5]}}

    distances = rng.uniform(2.0, 8.0, 60)
    tune = [point(d) for d in distances]
    tune_rewards = [{"1": -3.0 if d < 5 else -4.0, "5": -3.5} for d in distances]
    test = [point(d) for d in (2.5, 3.5, 6.5, 7.5)]
    fits = contextual.contextual_fits(tune, tune_rewards, [1.0, 5.0], test)
    assert fits["contextual_knn"]["t_o"] == [1.0, 1.0, 5.0, 5.0]
    assert fits["contextual_gpr"]["t_o"] == [1.0, 1.0, 5.0, 5.0]
    assert fits["contextual_knn"]["n_fit"] == 60 and fits["contextual_fit"]["n_fit"] == 60
    assert contextual.contextual_fits(tune[:1], tune_rewards[:1], [1.0, 5.0], test) == {}


def test_an_adaptive_run_flies_through_its_own_env(tmp_path):
    """A PPO run of FlightTimeAdaptive-v0 is evaluated by re-choosing t_o at every decision, as in
    training; its row is the env's flight, scored with FlightTime-v0's reward like every other row."""
    import gymnasium as gym

    from agents import load_agent
    from impc_gym.cli import train

    cfg = tmp_path / "ppo.yml"
    cfg.write_text("impc_gym/FlightTimeAdaptive-v0:\n  n_steps: 8\n  batch_size: 8\n  n_epochs: 1\n")
    run = tmp_path / "ppo-adaptive"
    train.main(["--agent", "ppo", "--env", policies.ADAPTIVE_ENV, "--steps", "8", "--config", str(cfg), "--out", str(run),
                "--no-progress-bar"])
    assert policies.run_env_id(run) == policies.ADAPTIVE_ENV
    spec = tmp_path / "scenarios.json"
    spec.write_text(json.dumps(SCENARIOS[:2]))
    res = policy_eval.evaluate_policies([str(run)], str(spec), 0, tmp_path / "eval", policy_eval.EvaluationOptions(t_o_grid=[2.4], oracle_step=9.5,
                               tuning=1, bound=False, echo=False, make_plots=False), RunOptions(progress=False))
    rows = [r for r in res["rows"] if r["method"] == "policy:ppo-adaptive"]
    agent = load_agent(run / "model.zip")
    env = gym.make(policies.ADAPTIVE_ENV, normalize_action=True).unwrapped
    for row, scenario in zip(rows, SCENARIOS[:2]):
        obs, _ = env.reset(options={"scenario": scenario})
        ret, chosen, done = 0.0, [], False
        while not done:
            obs, r, terminated, truncated, info = env.step(agent.predict(obs, deterministic=True)[0])
            ret, done = ret + r, terminated or truncated
            chosen.append(info["t_o"])
        assert row["error"] is None and row["flight_time"] == info["flight_time"]
        assert row["t_o"] == pytest.approx(np.mean(chosen))
        if info["reached"]:
            assert row["reward"] == pytest.approx(ret)
        else:
            assert row["reward"] < -scenario["duration"] <= ret + 1e-9


def test_a_journalled_task_with_a_failed_flight_is_flown_again_on_resume(tmp_path):
    journal = tasks.TaskJournal(tmp_path, resume=False)
    ok = {"kind": "test", "index": 0, "rows": [{"method": "mpc", "error": None}, {"method": "bound", "error": "cap"}]}
    bad = {"kind": "test", "index": 1, "rows": [{"method": "nmpc", "error": "RuntimeError: no compiler"}]}
    journal.record({"index": 0}, ok)
    journal.record({"index": 1}, bad)
    journal.record({"index": 2}, {"kind": "tune", "index": 2, "rewards": {"1": -2.0, "2.4": None}})
    journal.close()
    resumed = tasks.TaskJournal(tmp_path, resume=True, reusable=evaluation_flights.reusable)
    resumed.close()
    assert list(resumed.done.values()) == [ok]


def test_the_agent_table_shows_each_method_the_evaluation_has_once_with_its_intervals():
    """The agent study's table: an agent's ``policy:`` row and the fixed rivals, in the table's order,
    a method the evaluation lacks left out, the best fixed row naming its ``t_o``, crashes as a count
    with the rate's Wilson interval."""
    def stat(mean):
        return {"mean": mean, "lo": mean - 0.1, "hi": mean + 0.1}

    summary = {
        "policy:linucb": {"reward": stat(-2.3), "success_rate": stat(0.99), "crash_rate": {"mean": 0.005, "n": 200},
                          "diff_vs_best_fixed": stat(-0.02),
                          "diff_vs_mpc": stat(0.01), "oracle_gain_share": stat(0.25)},
        "best_fixed": {"reward": stat(-2.28), "success_rate": stat(1.0), "diff_vs_best_fixed": None,
                       "diff_vs_mpc": stat(0.03)},
        "mpc": {"reward": stat(-2.31), "success_rate": stat(1.0)},
    }
    table = evaluation_report.agent_table({"tuned-pursuit": {"summary": summary, "tuning": {"best_fixed_t_o": 1.5}}})
    rows = table.splitlines()[2:]
    assert [row.split(" | ")[1] for row in rows] == ["linucb", "best_fixed (`t_o = 1.5`)", "mpc"]
    assert rows[0] == ("| tuned-pursuit | linucb | -2.30 [-2.40, -2.20] | 99 % | 1/200 (0.5 % [0.1, 2.8]) | -0.02 [-0.12, +0.08] "
                       "| +0.01 [-0.09, +0.11] | 25% [15%, 35%] |")
    assert rows[1].endswith("| 100 % | — | — | +0.03 [-0.07, +0.13] | — |")


def test_the_agent_verdict_credits_an_agent_only_with_half_of_a_supported_ceiling():
    """A setting qualifies with an oracle gain of at least 5 % of the best fixed reward and a ceiling
    whose CI lies above 0; the best agent (by mean reward, not by share) learned ``t_o`` only if it
    then captures half of that ceiling's share with a CI above 0."""
    def stat(mean, lo):
        return {"mean": mean, "lo": lo, "hi": mean + 0.1}

    def summary(gain, agent_share, agent_lo, ceiling_lo=0.2):
        return {
            "best_fixed": {"reward": stat(-2.0, -2.1)},
            "oracle": {"reward": stat(-2.0 + gain, -2.1 + gain), "diff_vs_best_fixed": stat(gain, gain / 2)},
            "contextual_knn": {"reward": stat(-1.9, -2.0), "oracle_gain_share": stat(0.6, ceiling_lo)},
            "contextual_fit": {"reward": stat(-2.0, -2.1), "oracle_gain_share": stat(0.1, -0.3)},
            "policy:best": {"reward": stat(-1.9, -2.0), "oracle_gain_share": stat(agent_share, agent_lo),
                            "diff_vs_best_fixed": stat(0.05, agent_lo)},
            "policy:worse": {"reward": stat(-1.95, -2.0), "oracle_gain_share": stat(0.9, 0.5),
                             "diff_vs_best_fixed": stat(0.09, 0.04)},
        }

    verdict = evaluation_report.agent_verdict(summary(gain=0.2, agent_share=0.35, agent_lo=0.1))
    assert verdict["oracle_gain_pct"] == pytest.approx(10.0) and verdict["qualifies"]
    assert verdict["best_agent"] == "best" and verdict["learned"] and verdict["beat_best_fixed"] == ["best", "worse"]
    assert not evaluation_report.agent_verdict(summary(gain=0.2, agent_share=0.25, agent_lo=0.1))["learned"]
    assert not evaluation_report.agent_verdict(summary(gain=0.2, agent_share=0.35, agent_lo=-0.1))["learned"]
    unsupported = evaluation_report.agent_verdict(summary(gain=0.2, agent_share=0.35, agent_lo=0.1, ceiling_lo=0.0))
    assert not unsupported["qualifies"] and not unsupported["learned"]
    small = evaluation_report.agent_verdict(summary(gain=0.08, agent_share=0.9, agent_lo=0.5))
    assert small["oracle_gain_pct"] == pytest.approx(4.0)
    assert not small["qualifies"] and not small["learned"]
    assert evaluation_report.agent_verdict(summary(gain=0.08, agent_share=0.9, agent_lo=-0.1))["beat_best_fixed"] == ["worse"]


def test_an_adaptive_run_that_sees_the_target_estimate_is_evaluated_beside_a_bandit(tmp_path, setup):
    """``target_estimate`` shapes only the adaptive env's observation: a run trained with it is
    evaluated together with a once-per-flight run (the env kwargs otherwise equal), each policy
    observing as it was trained, and the evaluation's env kwargs do not carry the key."""
    from impc_gym.cli import train

    hyper = tmp_path / "ppo.yml"
    hyper.write_text("impc_gym/FlightTimeAdaptive-v0:\n  n_steps: 8\n  batch_size: 8\n  n_epochs: 1\n")
    env_config = tmp_path / "estimate.yml"
    env_config.write_text("target_estimate: true\n")
    run = tmp_path / "ppo-estimate"
    train.main(["--agent", "ppo", "--env", policies.ADAPTIVE_ENV, "--steps", "8", "--config", str(hyper),
                "--env-config", str(env_config), "--out", str(run), "--no-progress-bar"])
    assert policies.observes_target_estimate(run, None)
    assert not policies.observes_target_estimate(setup["run"], {"target_estimate": True})  # its config says
    assert policies.resolve_env_config([str(run), str(setup["run"])], None) == {}
    spec = tmp_path / "scenarios.json"
    spec.write_text(json.dumps(SCENARIOS[:1]))
    res = policy_eval.evaluate_policies([str(run), str(setup["run"])], str(spec), 0, tmp_path / "eval",
                                        policy_eval.EvaluationOptions(t_o_grid=[2.4], oracle_step=9.5, tuning=1, bound=False,
                                                                      echo=False, make_plots=False), RunOptions(progress=False))
    rows = {r["method"]: r for r in res["rows"]}
    assert rows["policy:ppo-estimate"]["error"] is None and rows["policy:ucb-tiny"]["error"] is None

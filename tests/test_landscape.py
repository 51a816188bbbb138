"""Flight measures and rewards, the landscape's ceiling on synthetic landscapes, the rewards in the
environments, the wide scenario sampler and the landscape command end to end."""

from __future__ import annotations

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import impc_gym  # noqa: F401  (registers the environments)
from impc_gym.cli import evaluate
from impc_gym.controllers import MPCSettings, make_controller
from impc_gym.core.plant import QuadrotorParams
from impc_gym.core.rewards import REWARDS, flight_measures, reward_value
from impc_gym.core.scenarios import Scenario, ScenarioSampler, as_scenario
from impc_gym.envs.adaptive import N_OBSERVATION, N_TARGET_ESTIMATE
from impc_gym.experiments.common.ceilings import ceiling
from impc_gym.experiments.studies.landscape import switch_meta
from impc_gym.experiments.studies.landscape_analysis import ceiling_features, interior_extrema
from impc_gym.experiments.studies.landscape_flights import arm_grid, fly_switching, switch_options
from impc_gym.experiments.studies.landscape_report import (
    LANDSCAPE_FILE,
    combined_table,
    controller_label,
    shown_predictors,
)
from impc_gym.simulation.flight import FlightLog, SimConfig, compute_metrics

pytest.importorskip("sklearn", reason="the landscape's predictors need scikit-learn (the study extra)")

BANDIT = "impc_gym/FlightTime-v0"
ADAPTIVE = "impc_gym/FlightTimeAdaptive-v0"
DT = 0.01
U_HOVER = QuadrotorParams().u_hover


# ---------------------------------------------------------------------------------------------- measures
def synthetic_log(error_x: np.ndarray, duration: float, crashed: bool = False, inputs=None) -> FlightLog:
    """A log whose position error is ``error_x`` along x on the plant grid, target at the origin."""
    n = error_x.size
    times = DT * np.arange(n)
    states = np.zeros((n, 12))
    states[:, 0] = error_x
    targets = np.zeros((n, 3))
    inputs = np.full((n - 1, 4), U_HOVER) if inputs is None else inputs
    metrics = compute_metrics(times, states[:, :3], targets, np.arange(n - 1), 0.01, math.inf if crashed else duration)
    scenario = as_scenario({"target": {"kind": "point", "position": [0.0, 0.0, 1.0]}, "start": [0.5, 0.0, 1.0],
                            "duration": duration})
    return FlightLog(scenario, "synthetic", None, times, states, targets, DT * np.arange(n - 1), inputs,
                     targets[:-1], crashed, 0, 0, metrics)


def test_measures_of_a_decaying_error_with_a_late_excursion():
    # e(t) = 0.5 exp(-2 t), with a 3-cm excursion over [2.5, 2.7) s: it first crosses 1 cm before it.
    t = DT * np.arange(401)
    error = 0.5 * np.exp(-2 * t) + np.where((t >= 2.5) & (t < 2.7), 0.03, 0.0)
    m = flight_measures(synthetic_log(error, 4.0), U_HOVER)
    assert m["first_crossing"] == pytest.approx(math.ceil(math.log(50) / 2 / DT) * DT)  # 0.5 e^-2t < 0.01
    assert m["settling_time"] == pytest.approx(2.7)  # the first time after which it stays inside
    assert m["coarse_time"] == pytest.approx(math.ceil(math.log(5) / 2 / DT) * DT)  # the 10-cm ball
    iae = 0.25 * (1 - math.exp(-8)) + 0.03 * 0.2
    itae = 0.5 * (0.25 - math.exp(-8) * 9 / 4) + 0.03 * (2.7 ** 2 - 2.5 ** 2) / 2
    assert m["iae"] == pytest.approx(iae, rel=2e-3)  # the trapezoid against the closed form
    assert m["itae"] == pytest.approx(itae, rel=2e-3)
    assert m["effort"] == 0.0  # hovering inputs throughout


def test_effort_counts_the_relative_input_deviation():
    inputs = np.full((100, 4), 1.1 * U_HOVER)
    m = flight_measures(synthetic_log(np.zeros(101), 1.0, inputs=inputs), U_HOVER)
    assert m["effort"] == pytest.approx(0.01 * 1.0)  # (0.1)^2 per second for one second


def test_rewards_and_their_penalties():
    reached = flight_measures(synthetic_log(0.5 * np.exp(-2 * DT * np.arange(401)), 4.0))
    assert reward_value("flight_time", reached, 50.0) == -reached["first_crossing"]
    assert reward_value("settling_time", reached, 50.0) == -reached["settling_time"]
    assert reward_value("iae", reached, 50.0) == -reached["iae"]
    never = flight_measures(synthetic_log(np.full(101, 0.3), 1.0))  # 30 cm off all along
    for name in ("flight_time", "settling_time"):
        assert reward_value(name, never, 50.0) == pytest.approx(-(1.0 + 1.0 + 0.3))
    crashed = flight_measures(synthetic_log(np.full(51, 0.3), 2.0, crashed=True))  # crashed at 0.5 s of 2
    assert reward_value("flight_time", crashed, 50.0) == -(2.0 + 1.0 + 50.0)
    assert reward_value("iae", crashed, 50.0) == pytest.approx(-(0.3 * 0.5 + 50.0 * 1.5))
    assert reward_value("itae", crashed, 50.0) == pytest.approx(-(0.3 * 0.125 + 50.0 * (4.0 - 0.25) / 2))
    with pytest.raises(ValueError, match="reward must be one of"):
        reward_value("speed", reached, 50.0)


# ---------------------------------------------------------------------------------------------- the ceiling
ARMS = [{"t_o": t, "alpha": 0.5, "q_i": 1.0} for t in np.arange(0.5, 10.01, 0.25)]
T_OS = np.array([a["t_o"] for a in ARMS])


def synthetic_landscape(structured: bool, n: int = 80, seed: int = 3):
    rng = np.random.default_rng(seed)
    features = rng.uniform(0, 1, (n, 4))  # one informative feature and three of noise
    if structured:  # the best t_o is a known function of feature 0
        best = 0.5 + 9.5 * features[:, 0]
        rewards = -0.05 * (T_OS[None, :] - best[:, None]) ** 2 + rng.normal(0, 0.02, (n, 1))
    else:  # per-scenario noise, unrelated to the features
        rewards = rng.normal(0, 1, (n, T_OS.size))
    return features, rewards


@pytest.mark.parametrize("predictor", ["knn", "forest", "gp"])
def test_ceiling_captures_a_learnable_landscape(predictor):
    features, rewards = synthetic_landscape(True)
    share = ceiling(features, rewards, predictor)["share"]
    assert share["mean"] > 0.7 and share["lo"] > 0.5


@pytest.mark.parametrize("predictor", ["knn", "forest", "gp"])
def test_ceiling_is_near_zero_on_noise(predictor):
    features, rewards = synthetic_landscape(False)
    share = ceiling(features, rewards, predictor)["share"]
    assert abs(share["mean"]) < 0.2 and share["lo"] < 0 < share["hi"]


def test_interior_extrema():
    assert interior_extrema(-(T_OS - 4.0) ** 2) == 1  # one peak
    assert interior_extrema(T_OS) == 0  # monotone
    assert interior_extrema(np.sin(T_OS)) == 3  # peaks near pi/2, 5 pi/2, a trough near 3 pi/2
    assert interior_extrema(T_OS + 1e-2 * np.sin(50 * T_OS)) == 0  # wiggles below 5 % of the range
    assert interior_extrema(np.r_[3.0, 2.9, 3.3, 3.34, 3.33, 3.34]) == 1  # a dip, then a plateau's 0.01 s


def test_in_flight_features_reach_the_ceiling_and_t0_features_do_not():
    # The best arm is a function of a feature seen only during the flight; at t = 0 nothing tells it.
    features, rewards = synthetic_landscape(True)
    kept = [{"index": i, "features": row.tolist()} for i, row in enumerate(features)]
    seen = ceiling_features([], kept, switch_at=1.0)
    np.testing.assert_array_equal(seen, features)
    at_zero = np.random.default_rng(9).uniform(0, 1, features.shape)  # unrelated to the curves
    assert ceiling(seen, rewards, "knn")["share"]["lo"] > 0.5
    assert ceiling(at_zero, rewards, "knn")["share"]["lo"] < 0


def test_arm_grids():
    t_o = arm_grid("t_o", MPCSettings())
    assert [a["t_o"] for a in t_o][:3] == [0.5, 0.75, 1.0] and len(t_o) == 39 and t_o[-1]["t_o"] == 10.0
    schedule = arm_grid("schedule", MPCSettings())
    assert len(schedule) == 63 and len({(a["t_o"], a["alpha"], a["q_i"]) for a in schedule}) == 63


# ---------------------------------------------------------------------------------------------- the switch
SWITCH_AT = 0.5
PURSUIT = {"target": {"kind": "manoeuvre", "start": [2.0, -1.0, 0.5], "velocity": [1.0, 0.5], "jump_rate": 2.0,
                      "max_accel": 3.0, "max_speed": 4.0, "seed": 11, "horizon": 20.0},
           "duration": 1.0, "target_knowledge": "measured", "measurement_noise": [0.01, 0.02],
           "prediction": "constant_acceleration", "measurement_seed": 5}


def switched(t_o: float):
    controller = make_controller("impc", t_o=MPCSettings().t_o)
    return fly_switching(PURSUIT, controller, SimConfig(), SWITCH_AT, t_o)


def test_switched_arms_are_the_base_flight_until_the_switch():
    base, base_features = switched(MPCSettings().t_o)
    other, other_features = switched(8.0)
    n = round(SWITCH_AT / DT)  # plant index of the switch; the state there is the last one the base t_o made
    np.testing.assert_array_equal(other.states[:n + 1], base.states[:n + 1])
    np.testing.assert_array_equal(other.inputs[:n], base.inputs[:n])
    assert np.abs(other.states[n + 1:] - base.states[n + 1:]).max() > 1e-6  # the new t_o flies differently
    np.testing.assert_array_equal(other_features, base_features)


@pytest.mark.parametrize("target_estimate", [False, True])
def test_in_flight_features_are_the_adaptive_envs_observation(target_estimate):
    """The landscape's features at the switch are exactly what the adaptive env's agent sees there, with
    or without the target-estimate rows (a measured, noisy target: its estimate, never the truth)."""
    env = gym.make(ADAPTIVE, reward="iae", decision_period=0.25, initial_t_o=MPCSettings().t_o,
                   target_estimate=target_estimate).unwrapped
    env.reset(options={"scenario": PURSUIT})
    for _ in range(round(SWITCH_AT / 0.25)):
        obs, *_, info = env.step(np.array([MPCSettings().t_o]))
    assert info["t"] == pytest.approx(SWITCH_AT)
    controller = make_controller("impc", t_o=MPCSettings().t_o)
    _, features = fly_switching(PURSUIT, controller, SimConfig(), SWITCH_AT, 3.0, target_estimate=target_estimate)
    assert features.shape == (N_OBSERVATION + (N_TARGET_ESTIMATE if target_estimate else 0),)
    assert features[12] == pytest.approx(SWITCH_AT)
    np.testing.assert_array_equal(features, obs)


def test_the_switch_options_carry_target_estimate_only_when_switching():
    options = switch_options(SWITCH_AT, {"target_estimate": True})
    assert options == {"switch_at": SWITCH_AT, "t_o_range": [0.5, 10.0], "target_estimate": True}
    assert switch_meta(SWITCH_AT, 2.4, True, [])["n_features"] == N_OBSERVATION + N_TARGET_ESTIMATE
    assert switch_options(None, {"target_estimate": True}) == {}  # a landscape from t = 0 keeps its tasks
    with pytest.raises(ValueError, match="target_estimate must be true or false"):
        switch_options(SWITCH_AT, {"target_estimate": "yes"})


# ---------------------------------------------------------------------------------------------- the envs
SHORT = {"duration": 1.0}


@pytest.mark.parametrize("reward", REWARDS)
def test_check_env_with_every_reward(reward):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(gym.make(BANDIT, reward=reward, scenario_sampler=SHORT).unwrapped)
        gym_check_env(gym.make(ADAPTIVE, reward=reward, scenario_sampler=SHORT).unwrapped)
        gym_check_env(gym.make(BANDIT, reward=reward, action="schedule", normalize_action=True,
                               scenario_sampler=SHORT).unwrapped)


NEAR = {"target": {"kind": "point", "position": [2.0, 0.0, 1.0]}, "duration": 3.0}


@pytest.mark.parametrize("reward", ["settling_time", "iae", "itae"])
def test_adaptive_return_is_the_flights_reward(reward):
    bandit = gym.make(BANDIT, reward=reward).unwrapped
    bandit.reset(options={"scenario": NEAR})
    expected = bandit.step(np.array([2.0]))[1]
    env = gym.make(ADAPTIVE, reward=reward, decision_period=0.5).unwrapped
    env.reset(options={"scenario": NEAR})
    total, steps, over = 0.0, 0, False
    while not over:
        _, r, terminated, truncated, _ = env.step(np.array([2.0]))
        total, steps, over = total + r, steps + 1, terminated or truncated
        assert not truncated  # the whole-duration rewards end by termination
    assert steps == 6  # the whole 3 s, no stop at the first crossing
    assert total == pytest.approx(expected, abs=1e-9)


def test_unreached_flights_get_the_penalties():
    never = {**NEAR, "tolerance": 1e-5, "duration": 1.0}  # 1e-5 m is never reached in 1 s
    for reward in ("flight_time", "settling_time"):
        env = gym.make(BANDIT, reward=reward).unwrapped
        env.reset(options={"scenario": never})
        _, r, *_, info = env.step(np.array([2.0]))
        assert r == pytest.approx(-(1.0 + 1.0 + info["final_distance"]))
    env = gym.make(BANDIT, reward="iae").unwrapped
    env.reset(options={"scenario": never})
    _, r, *_, info = env.step(np.array([2.0]))
    assert r == pytest.approx(-info["iae"]) and info["iae"] > 0.5  # most of 2 m over most of 1 s


def test_schedule_action_reaches_the_controller():
    env = gym.make(BANDIT, action="schedule", reward="iae").unwrapped
    env.reset(options={"scenario": NEAR})
    same = env.step(np.array([2.0, 0.5, 1.0]))
    plain = gym.make(BANDIT, reward="iae").unwrapped
    plain.reset(options={"scenario": NEAR})
    assert same[1] == plain.step(np.array([2.0]))[1]  # the defaults' schedule is the t_o action's
    env.reset(options={"scenario": NEAR})
    assert env.step(np.array([2.0, 0.5, 5.0]))[1] != same[1]  # a larger Q_i flies differently
    env.reset(options={"scenario": NEAR})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([2.0]))
    with pytest.raises(ValueError, match="action must be 't_o'"):
        gym.make(ADAPTIVE, action="schedule")
    with pytest.raises(ValueError, match="reward must be one of"):
        gym.make(BANDIT, reward="speed")


# ---------------------------------------------------------------------------------------------- samplers
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_wide_sampler_ranges(seed):
    rng = np.random.default_rng(seed)
    wide = ScenarioSampler.preset("wide")
    for _ in range(10):
        d = wide.sample_dict(rng)
        s = Scenario.from_dict(d)  # every draw a valid scenario
        assert 0.5 <= math.dist(s.start, s.target.position(0.0)) <= 15.0 + 1e-9
        assert s.duration == 12.0 and s.start[2] == pytest.approx(s.target.position(0.0)[2])
        if d["target"]["kind"] == "line":
            assert 0.0 <= math.hypot(*d["target"]["velocity"]) <= 7.0 + 1e-9
    default = ScenarioSampler().sample_dict(np.random.default_rng(seed))
    assert default["start"] == [0.0, 0.0, 0.0]  # the default keeps the paper's start


def test_sampler_presets_from_env_configs():
    from impc_gym.envs.config import check_env_config, resolve_sampler

    assert resolve_sampler("wide") == ScenarioSampler.preset("wide")
    assert resolve_sampler({"preset": "wide", "duration": 10.0}).duration == 10.0
    assert check_env_config({"scenario_sampler": "wide", "reward": "iae"}, "cfg")
    with pytest.raises(ValueError, match="cfg: .*preset must be one of"):
        check_env_config({"scenario_sampler": "narrow"}, "cfg")
    with pytest.raises(ValueError, match="cfg: reward must be one of"):
        check_env_config({"reward": "speed"}, "cfg")
    with pytest.raises(ValueError, match="start_distance_range"):
        ScenarioSampler(start_distance_range=(2.0, 1.0))


# ---------------------------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_landscape_command(tmp_path, capsys):
    config = tmp_path / "short.yml"
    config.write_text("scenario_sampler: {duration: 1.0}\n")
    out = tmp_path / "land"
    argv = ["landscape", "--scenarios", "random:4", "--env-config", str(config), "--t-o-step", "4.75",
            "--seed", "1", "--no-progress", "--out", str(out)]
    assert evaluate.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_complete"] == 4 and [a["t_o"] for a in summary["arms"]] == [0.5, 5.25, 10.0]
    assert set(summary["table"]) == set(REWARDS)
    curves = json.loads((out / LANDSCAPE_FILE).read_text())
    row = curves["results"][0]
    assert len(row["arms"]) == 3 and row["arms"][0]["end_time"] == pytest.approx(1.0)  # flown to the end
    for cells in summary["table"].values():
        assert cells["oracle_reward"] >= cells["best_fixed_reward"]
    assert (out / "landscape_iae.png").is_file() and "| itae |" in (out / "landscape.md").read_text()
    with pytest.raises(SystemExit):  # an existing landscape is not overwritten
        evaluate.main(argv)
    assert "holds a landscape" in capsys.readouterr().err
    assert evaluate.main(argv + ["--resume", "--no-plots"]) == 0  # every scenario from the journal
    assert json.loads((out / "summary.json").read_text())["table"] == summary["table"]
    assert "switch_at" not in summary and "features" not in row  # from t = 0: the files as before
    switching = tmp_path / "switch"
    argv = [*argv[:-1], str(switching), "--switch-at", "0.5", "--no-plots"]
    assert evaluate.main(argv) == 0
    summary = json.loads((switching / "summary.json").read_text())
    assert summary["switch_at"] == 0.5 and summary["base_t_o"] == 2.4 and summary["n_features"] == N_OBSERVATION
    results = json.loads((switching / LANDSCAPE_FILE).read_text())["results"]
    assert all(len(r["features"]) == N_OBSERVATION and r["features"][12] == 0.5 for r in results)
    reached = sum(r["arms"][0]["first_crossing"] is not None and r["arms"][0]["first_crossing"] <= 0.5 for r in results)
    assert summary["reached_before_switch"] == reached <= summary["table"]["flight_time"]["flat_rows"]
    assert "until t = 0.5 s" in (switching / "landscape.md").read_text()
    assert "| at 0.5 s (17) |" in combined_table([summary])
    with pytest.raises(SystemExit):  # the schedule's alpha and q_i cannot change midway
        evaluate.main([*argv[:-4], str(tmp_path / "schedule"), "--switch-at", "0.5", "--action", "schedule"])
    assert "switch_at needs the t_o action" in capsys.readouterr().err


def test_the_combined_table_names_the_env_configs_preset_beside_the_structural_one():
    """A landscape of the fair protocol's best fixed ``J_i`` reads ``tuned (tuned_impc)``: the cascade's
    structural preset alone would not say that the tuned weights, ``alpha`` and ``q_i`` flew."""
    assert controller_label({"controller_preset": "tuned", "env_kwargs": {"controller_settings": {"preset": "tuned_impc"}}}) \
        == "tuned (tuned_impc)"
    assert controller_label({"controller_preset": "damped", "env_kwargs": {}}) == "damped"
    assert controller_label({"controller_preset": "paper_literal",
                             "env_kwargs": {"controller_settings": {"preset": "paper_literal", "alpha": 2.0}}}) \
        == "paper_literal"


def test_the_tables_show_a_ceiling_column_for_each_predictor_a_landscape_holds():
    """A landscape made before the GP ceiling existed keeps its columns; one with it shows the GP's."""
    old = {"table": {"iae": {"ceilings": {"knn": {}, "forest": {}}}, "itae": None}}
    new = {"table": {"iae": {"ceilings": {"knn": {}, "forest": {}, "gp": {}}}}}
    assert shown_predictors([old]) == ["knn", "forest"]
    assert shown_predictors([old, new]) == ["knn", "forest", "gp"]

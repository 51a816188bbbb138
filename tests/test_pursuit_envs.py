"""What the envs observe of a target the controller only measures: its present as the controller's
filter knows it, never its future, and the trajectory default unchanged."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_pursuit import MANOEUVRE, DivergingTarget

import impc_gym  # noqa: F401  (registers the envs)
from impc_gym.core.prediction import MeasuredTarget, TargetTracker, known_target
from impc_gym.core.scenarios import Scenario, TargetKnowledge, paper_scenario, target_from_dict
from impc_gym.envs.flight_time import context_features
from impc_gym.experiments.common.run_config import RunRequest, new_config

ADAPTIVE = "impc_gym/FlightTimeAdaptive-v0"
LINE = {"kind": "line", "start": [1.0, 0.0, 1.0], "velocity": [1.0, 0.5, 0.0]}
KNOWLEDGE = TargetKnowledge("measured", (0.01, 0.02), "constant_acceleration", 5)
SWITCH = 0.8


def episode(env, scenario: Scenario, t_o: float = 2.4) -> list[np.ndarray]:
    """The observations of one episode flown at a fixed ``t_o``."""
    obs, _ = env.reset(options={"scenario": scenario})
    seen = [obs]
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, _ = env.step(np.array([t_o]))
        seen.append(obs)
    return seen


# ---------------------------------------------------------------- never the future

def test_adaptive_observation_is_the_same_until_the_target_changes_course():
    env = gym.make(ADAPTIVE, target_estimate=True, decision_period=0.2)
    base = target_from_dict(MANOEUVRE)
    runs = [episode(env, Scenario(target=target, duration=SWITCH + 0.4, target_knowledge=KNOWLEDGE))
            for target in (base, DivergingTarget(base, SWITCH))]
    times = [obs[12] for obs in runs[0]]
    before = [k for k, t in enumerate(times) if t <= SWITCH + 1e-6]
    assert len(before) == 5  # t = 0, 0.2, ..., 0.8
    for k in before:
        np.testing.assert_array_equal(runs[0][k], runs[1][k])
    # After the change the estimate sees it: the test can tell the two targets apart.
    assert not np.array_equal(runs[0][len(before)], runs[1][len(before)])
    assert all(obs[20] == 1.0 for obs in runs[0])


def test_measured_rows_show_the_estimate_not_the_truth():
    """With noise the target rows are the filter's (position error against the estimate), and the
    estimate is the one the cascade's attitude loop holds, which measures at every control step."""
    env = gym.make(ADAPTIVE, target_estimate=True)
    scenario = Scenario(target=target_from_dict(MANOEUVRE), duration=2.0, target_knowledge=KNOWLEDGE)
    env.reset(options={"scenario": scenario})
    obs, *_ = env.step(np.array([2.4]))
    flight = env.unwrapped.flight
    truth_pos, truth_vel = flight.target_now()
    assert not np.allclose(obs[14:17], truth_vel, atol=1e-6)
    np.testing.assert_allclose(obs[14:17], truth_vel, atol=0.1)  # noise of 0.02 m/s, filtered
    tracker = TargetTracker(known_target(scenario), flight.control_dt)
    last = flight.steps - 1  # the controller's last measurement
    np.testing.assert_array_equal(tracker.at(last).ravel(),
                                  env.unwrapped.controller._inner_table.estimate(last * flight.control_dt).ravel())
    estimate = tracker.at(flight.steps)
    np.testing.assert_allclose(obs[0:3], (flight.state[0:3] - estimate[0]).astype(np.float32), rtol=1e-6)


@settings(max_examples=10, deadline=None)
@given(accel=st.tuples(*[st.floats(-4.0, 4.0)] * 3), seed=st.integers(0, 2**32 - 1))
def test_the_estimate_converges_to_a_constant_acceleration(accel, seed):
    """Exact without noise once the filter has seen the velocity change; unbiased with noise."""
    target = DivergingTarget(target_from_dict(LINE), 0.0, accel)
    quiet = TargetTracker(MeasuredTarget(target, (0.0, 0.0), "constant_acceleration", seed), 0.01)
    np.testing.assert_allclose(quiet.at(100)[2], accel, atol=1e-6)
    noisy = TargetTracker(MeasuredTarget(target, (0.01, 0.02), "constant_acceleration", seed), 0.01)
    estimates = np.array([noisy.at(k)[2] for k in range(800)])
    np.testing.assert_allclose(estimates[200:].mean(axis=0), accel, atol=0.05)
    # Asking rarely folds in the same measurements: the answer does not depend on how often it is asked.
    rare = TargetTracker(MeasuredTarget(target, (0.01, 0.02), "constant_acceleration", seed), 0.01)
    np.testing.assert_array_equal(rare.at(799)[2], estimates[-1])
    with pytest.raises(ValueError, match="measured up to step 799"):
        rare.at(10)


def test_adaptive_acceleration_rows_follow_a_constant_acceleration_target():
    env = gym.make(ADAPTIVE, target_estimate=True)
    accel = (1.5, -2.0, 0.0)
    scenario = Scenario(target=DivergingTarget(target_from_dict(LINE), 0.0, accel), duration=1.0,
                        target_knowledge=dataclasses.replace(KNOWLEDGE, measurement_noise=(0.0, 0.0)))
    observations = episode(env, scenario)
    np.testing.assert_array_equal(observations[0][17:20], 0.0)  # no velocity change seen at t = 0
    np.testing.assert_allclose(observations[-1][17:20], accel, atol=1e-5)


# ---------------------------------------------------------------- the trajectory default

def test_default_observation_is_the_first_rows_of_the_extended_one():
    plain, extended = gym.make(ADAPTIVE), gym.make(ADAPTIVE, target_estimate=True)
    assert plain.observation_space.shape == (17,) and extended.observation_space.shape == (21,)
    np.testing.assert_array_equal(extended.observation_space.low[:17], plain.observation_space.low)
    scenario = paper_scenario()
    short = dataclasses.replace(scenario, duration=1.0)
    for a, b in zip(episode(plain, short), episode(extended, short)):
        np.testing.assert_array_equal(a, b[:17])
        t = float(b[12])
        true_accel = scenario.target.kinematics(np.array([t]))[2][0]
        np.testing.assert_allclose(b[17:20], true_accel, atol=1e-4)  # the present, float32
        assert b[20] == 0.0
    assert np.linalg.norm(b[17:19]) == pytest.approx(4 * np.pi**2 * 5 / 25, rel=1e-5)  # the circle's


@pytest.mark.parametrize("sampler", [True, "pursuit"])
@pytest.mark.parametrize("target_estimate", [False, True])
def test_checkers_pass_with_and_without_the_estimate(sampler, target_estimate):
    env = gym.make(ADAPTIVE, normalize_action=True, scenario_sampler=sampler, target_estimate=target_estimate)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_target_estimate_is_checked_and_passes_through_a_training_config(tmp_path):
    with pytest.raises(ValueError, match="target_estimate must be true or false"):
        gym.make(ADAPTIVE, target_estimate="yes")
    with pytest.raises(ValueError, match=r"unknown keyword argument\(s\) \['target_estimate'\]"):
        gym.make("impc_gym/FlightTime-v0", target_estimate=True)
    config = tmp_path / "pursuit.yml"
    config.write_text("scenario_sampler: pursuit\ntarget_estimate: true\n")
    cfg = new_config(RunRequest("ppo", env=ADAPTIVE, steps=64, env_config=config, out=str(tmp_path / "run")))
    kwargs = cfg.gym_kwargs()
    assert kwargs["target_estimate"] is True
    assert gym.make(ADAPTIVE, **kwargs).observation_space.shape == (21,)
    with pytest.raises(ValueError, match="target_estimate is an argument of impc_gym/FlightTimeAdaptive-v0 only"):
        new_config(RunRequest("linucb", env="impc_gym/FlightTime-v0", env_config=config, out=str(tmp_path / "run2")))
    config.write_text("target_estimate: 1\n")
    with pytest.raises(ValueError, match="pursuit.yml: target_estimate must be true or false"):
        new_config(RunRequest("ppo", env=ADAPTIVE, env_config=config, out=str(tmp_path / "run3")))


# ---------------------------------------------------------------- once per flight

@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), noise=st.sampled_from([(0.0, 0.0), (0.05, 0.1)]))
def test_bandit_features_of_a_manoeuvre_show_nothing_of_its_future(seed, noise):
    """The jumps drawn from the target's seed are its future: the features do not depend on them."""
    def features(target_seed):
        target = target_from_dict({**MANOEUVRE, "seed": target_seed})
        return context_features(Scenario(target=target, target_knowledge=dataclasses.replace(KNOWLEDGE, measurement_noise=noise)))
    np.testing.assert_array_equal(features(seed), features(MANOEUVRE["seed"]))


def test_bandit_features_of_a_measured_target_are_its_first_estimate():
    circle = paper_scenario()
    measured = dataclasses.replace(circle, target_knowledge=KNOWLEDGE)
    known, seen = context_features(circle), context_features(measured)
    assert np.linalg.norm(known[6:9]) > 7  # the circle's acceleration shows its radius, its future path
    np.testing.assert_array_equal(seen[6:9], 0.0)
    first = MeasuredTarget(circle.target, KNOWLEDGE.measurement_noise, seed=5).measure(0.0)
    np.testing.assert_allclose(seen[0:3], np.asarray(circle.start) - first[0], rtol=1e-6)
    np.testing.assert_allclose(seen[3:6], first[1], rtol=1e-6)
    # A noise-free measured target at t = 0 with no acceleration shows what its trajectory would.
    quiet = Scenario(target=target_from_dict(MANOEUVRE),
                     target_knowledge=dataclasses.replace(KNOWLEDGE, measurement_noise=(0.0, 0.0)))
    np.testing.assert_array_equal(context_features(quiet),
                                  context_features(dataclasses.replace(quiet, target_knowledge=TargetKnowledge())))


def test_the_tracker_of_a_known_trajectory_is_its_present():
    scenario = paper_scenario()
    tracker = TargetTracker(known_target(scenario), 0.01)
    assert not tracker.measured
    np.testing.assert_array_equal(tracker.at(37), np.vstack(scenario.target.kinematics(np.array([0.37]))))
    assert tracker.at(3).shape == (3, 3)  # a known trajectory can be asked at any step, in any order

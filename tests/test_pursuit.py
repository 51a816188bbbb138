"""Pursuit: measured targets and their prediction, the manoeuvring target, and the pursuit sampler."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import impc_gym.controllers.cascade.problem as cascade_problem
import impc_gym.controllers.lqr as lqr
import impc_gym.controllers.nmpc.problem as nmpc_problem
import impc_gym.simulation.flight as simulation
from impc_gym.controllers import make_controller
from impc_gym.core.prediction import MeasuredTarget, PredictingTable, TargetTable, known_target, target_table
from impc_gym.core.scenarios import (
    PAPER_SCENARIO,
    ManoeuvringTarget,
    Scenario,
    ScenarioSampler,
    Target,
    TargetKnowledge,
    paper_scenario,
    target_from_dict,
)
from impc_gym.simulation.flight import run_flight

MANOEUVRE = {"kind": "manoeuvre", "start": [3.0, -2.0, 1.0], "velocity": [1.0, 0.5], "jump_rate": 1.0,
             "max_accel": 3.0, "max_speed": 4.0, "seed": 11, "horizon": 20.0}
MEASURED = {"target_knowledge": "measured", "measurement_noise": [0.01, 0.02], "prediction": "constant_acceleration",
            "measurement_seed": 5}


def measured_scenario(target: dict = MANOEUVRE, duration: float = 3.0, **knowledge) -> dict:
    return {"target": dict(target), "duration": duration, **MEASURED, **knowledge}


# ---------------------------------------------------------------- the predictor reads only the present

class SpyTarget(Target):
    """A line target that records every time it is evaluated at."""

    kind = "spy"

    def __init__(self):
        self.asked: list[float] = []

    def kinematics(self, t):
        t = np.asarray(t, float)
        self.asked.extend(t.tolist())
        return target_from_dict({"kind": "line", "start": [1.0, 0.0, 1.0], "velocity": [1.0, 0.5, 0.0]}).kinematics(t)

    def to_dict(self):
        return {"kind": "spy"}


@pytest.mark.parametrize("prediction", ["constant_velocity", "constant_acceleration"])
def test_predicting_table_evaluates_the_target_only_at_the_measurement_time(prediction):
    spy = SpyTarget()
    table = target_table(MeasuredTarget(spy, (0.0, 0.0), prediction), 0.05)
    assert isinstance(table, PredictingTable)
    for k in range(40):
        t = 0.01 * k
        rows = table.window(t, -1, 30)
        assert max(spy.asked) <= t + 1e-12
        assert rows.shape == (30, 9)
    # A line is predicted exactly once the filter has seen it move (no noise).
    truth = np.hstack(spy.kinematics(0.39 + 0.05 * (-1 + np.arange(30))))
    np.testing.assert_allclose(rows, truth, atol=1e-3)


def test_predicting_table_refuses_to_go_back_in_time():
    table = target_table(MeasuredTarget(SpyTarget()), 0.1)
    table.window(0.5, 0, 3)
    with pytest.raises(ValueError, match="measured at t = 0.5"):
        table.window(0.2, 0, 3)


@dataclass(frozen=True)
class DivergingTarget(Target):
    """``base`` until ``switch`` (s), then a different constant acceleration from the state there."""

    base: Target
    switch: float
    accel: tuple[float, float, float] = (2.0, -1.5, 0.0)
    kind: str = "diverging"

    def kinematics(self, t):
        t = np.asarray(t, float)
        pos, vel, acc = (np.array(a) for a in self.base.kinematics(t))
        p0, v0, _ = (a[0] for a in self.base.kinematics(np.array([self.switch])))
        late = t > self.switch
        d = (t[late] - self.switch)[:, None]
        a = np.asarray(self.accel)
        pos[late], vel[late], acc[late] = p0 + v0 * d + 0.5 * a * d * d, v0 + a * d, a
        return pos, vel, acc

    def to_dict(self):
        return self.base.to_dict()


SWITCH = 0.8


@pytest.mark.parametrize("name", ["lqr", "mpc", "impc", "nmpc"])
def test_a_target_whose_future_changes_is_flown_identically_until_the_change(name):
    base = target_from_dict(MANOEUVRE)
    controller = make_controller(name)
    measured = TargetKnowledge("measured", (0.01, 0.02), "constant_acceleration", 5)
    logs = {}
    for label, target in (("base", base), ("diverging", DivergingTarget(base, SWITCH))):
        for known in ("trajectory", "measured"):
            knowledge = measured if known == "measured" else TargetKnowledge()
            logs[label, known] = run_flight(Scenario(target=target, duration=SWITCH + 0.4, target_knowledge=knowledge),
                                            controller)
    # The input at t = SWITCH still sees the same target (it changes just after), so the states agree
    # until one control step later; a controller that reads the future already differs there.
    until = logs["base", "measured"].times <= SWITCH + controller.control_dt + 1e-9
    np.testing.assert_array_equal(logs["base", "measured"].states[until], logs["diverging", "measured"].states[until])
    assert not np.array_equal(logs["base", "measured"].states, logs["diverging", "measured"].states)
    # With the trajectory known the controller sees the change coming: the test can tell the two apart.
    assert not np.array_equal(logs["base", "trajectory"].states[until], logs["diverging", "trajectory"].states[until])


# ---------------------------------------------------------------- the trajectory default is today's path

def test_trajectory_knowledge_hands_the_controller_the_target_and_a_plain_table():
    scenario = paper_scenario()
    assert scenario.target_knowledge == TargetKnowledge()
    assert known_target(scenario) is scenario.target
    assert type(target_table(scenario.target, 0.05)) is TargetTable
    assert scenario.to_dict() == PAPER_SCENARIO


@pytest.mark.parametrize("name", ["lqr", "mpc"])
def test_trajectory_default_flies_the_paper_as_reading_the_target_directly(name, monkeypatch):
    controller = make_controller(name)
    new = run_flight(None, controller)
    # The code path before measured targets existed: the target itself and a TargetTable of it.
    monkeypatch.setattr(simulation, "known_target", lambda scenario, control_times=(): scenario.target)
    for module in (cascade_problem, lqr, nmpc_problem):
        monkeypatch.setattr(module, "target_table", TargetTable)
    old = run_flight(None, controller)
    np.testing.assert_array_equal(new.states, old.states)
    np.testing.assert_array_equal(new.inputs, old.inputs)
    assert new.summary() == old.summary()


# ---------------------------------------------------------------- same seed, same flight

def test_same_scenario_same_flight_and_the_seed_changes_the_noise():
    controller = make_controller("lqr")
    a = run_flight(measured_scenario(), controller)
    b = run_flight(measured_scenario(), controller)
    np.testing.assert_array_equal(a.states, b.states)
    assert a.summary() == b.summary()
    c = run_flight(measured_scenario(measurement_seed=6), controller)
    assert not np.array_equal(a.states, c.states)
    quiet = run_flight(measured_scenario(measurement_noise=[0.0, 0.0]), controller)
    assert not np.array_equal(a.states, quiet.states)


def test_measured_target_noise_is_seeded_by_time_and_has_its_scale():
    truth = target_from_dict(MANOEUVRE)
    sensor = MeasuredTarget(truth, (0.1, 0.3), "constant_velocity", 4)
    np.testing.assert_array_equal(sensor.measure(0.37), sensor.measure(0.37))
    errors = np.array([sensor.measure(0.01 * k) - np.vstack(truth.kinematics(np.array([0.01 * k]))[:2])
                       for k in range(3000)])
    np.testing.assert_allclose(errors.std(axis=(0, 2)), [0.1, 0.3], rtol=0.05)
    assert np.abs(errors.mean(axis=(0, 2))).max() < 0.02


# ---------------------------------------------------------------- the manoeuvre model

def test_manoeuvre_statistics_match_their_parameters():
    rate, max_accel, max_speed, horizon = 2.0, 3.0, 4.0, 120.0
    gaps, magnitudes, speeds, accels = [], [], [], []
    for seed in range(40):
        target = ManoeuvringTarget((0.0, 0.0, 1.0), (1.0, 0.0), rate, max_accel, max_speed, seed, horizon)
        times, drawn = target.jumps()
        gaps.append(np.diff(np.concatenate([[0.0], times])))
        magnitudes.append(np.linalg.norm(drawn, axis=1))
        _, vel, acc = target.kinematics(np.linspace(0.0, horizon, 12001))
        speeds.append(np.linalg.norm(vel, axis=1))
        accels.append(np.linalg.norm(acc, axis=1))
    gaps, magnitudes = np.concatenate(gaps), np.concatenate(magnitudes)
    count = gaps.size  # about rate * horizon * 40 = 9600 jumps
    assert abs(count - 40 * rate * horizon) < 4 * math.sqrt(40 * rate * horizon)
    assert abs(gaps.mean() - 1 / rate) < 4 * (1 / rate) / math.sqrt(count)  # exponential gaps
    assert abs(np.median(gaps) - math.log(2) / rate) < 0.03
    assert magnitudes.max() <= max_accel
    assert abs(magnitudes.mean() - max_accel / 2) < 4 * max_accel / math.sqrt(12 * count)  # uniform
    assert np.concatenate(speeds).max() <= max_speed * (1 + 1e-9)
    assert np.concatenate(speeds).max() > 0.99 * max_speed  # the limit binds
    assert np.concatenate(accels).max() <= max_accel


@settings(max_examples=40, deadline=None)
@given(rate=st.floats(0.0, 5.0), accel=st.floats(0.0, 20.0), speed=st.floats(0.5, 30.0), seed=st.integers(0, 2**40))
def test_manoeuvre_kinematics_are_consistent_and_within_the_speed_limit(rate, accel, speed, seed):
    target = ManoeuvringTarget((0.0, 0.0, 2.0), (0.3 * speed, 0.0), rate, accel, speed, seed, 10.0)
    t = np.linspace(-0.5, 12.0, 2501)
    pos, vel, acc = target.kinematics(t)
    assert np.linalg.norm(vel, axis=1).max() <= speed * (1 + 1e-9)
    np.testing.assert_allclose(pos[:, 2], 2.0)
    # Position is continuous and its derivative is the velocity (trapezoid rule, exact between knots).
    np.testing.assert_allclose(np.diff(pos, axis=0), (vel[1:] + vel[:-1]) / 2 * np.diff(t)[:, None],
                               atol=accel * 0.005**2 * 2 + 1e-9)
    assert target.horizontal_extent() <= 1.0 + 0.3 * speed * 10.0 + speed * 10.0


def test_manoeuvre_round_trips_and_is_checked_for_plausibility():
    data = {**PAPER_SCENARIO, **measured_scenario()}
    scenario = Scenario.from_dict(data)
    assert isinstance(scenario.target, ManoeuvringTarget)
    assert scenario.to_dict() == data
    again = Scenario.from_dict(json.loads(scenario.to_json()))
    assert again == scenario and again.to_json() == scenario.to_json()
    assert target_from_dict({"kind": "manoeuvre"}) == ManoeuvringTarget()
    bad = {"jump_rate": 11.0, "max_accel": -1.0, "max_speed": 400.0, "seed": -1, "horizon": 0.0}
    for key, value in bad.items():
        with pytest.raises(ValueError, match=f"scenario.target.{key}"):
            Scenario.from_dict(measured_scenario({**MANOEUVRE, key: value}))
    with pytest.raises(ValueError, match="scenario.target.velocity"):
        Scenario.from_dict(measured_scenario({**MANOEUVRE, "velocity": [5.0, 0.0]}))
    with pytest.raises(ValueError, match="scenario.target reaches"):
        target_from_dict({**MANOEUVRE, "max_speed": 300.0, "velocity": [300.0, 0.0], "horizon": 10.0})
    with pytest.raises(ValueError, match="scenario.target.horizon"):
        Scenario.from_dict(measured_scenario({**MANOEUVRE, "horizon": 2.0}))


def test_knowledge_fields_are_validated_naming_the_field():
    cases = {"target_knowledge": "guessed", "prediction": "constant_turn", "measurement_noise": [0.1, -0.1],
             "measurement_seed": 1.5}
    for key, value in cases.items():
        with pytest.raises(ValueError, match=f"scenario.{key}"):
            Scenario.from_dict(measured_scenario(**{key: value}))
    with pytest.raises(ValueError, match="scenario.prediction applies only with target_knowledge 'measured'"):
        Scenario.from_dict({"prediction": "constant_velocity"})


# ---------------------------------------------------------------- the pursuit sampler

def test_pursuit_sampler_draws_measured_manoeuvring_targets_reproducibly():
    sampler = ScenarioSampler.preset("pursuit")
    first = [sampler.sample_dict(np.random.default_rng(2026)) for _ in range(2)]
    assert first[0] == first[1]
    rng = np.random.default_rng(7)
    draws = [sampler.sample_dict(rng) for _ in range(50)]
    assert len({json.dumps(d, sort_keys=True) for d in draws}) == 50
    for data in draws:
        scenario = Scenario.from_dict(data)
        assert scenario.to_dict() == data
        assert scenario.target.kind == "manoeuvre" and scenario.target_knowledge.measured
        assert sampler.manoeuvre_rate_range[0] <= scenario.target.jump_rate <= sampler.manoeuvre_rate_range[1]
        assert scenario.target.horizon == scenario.duration
    with pytest.raises(ValueError, match="scenario_sampler.measurement_noise"):
        ScenarioSampler.preset("pursuit", measurement_noise=(-1.0, 0.0))

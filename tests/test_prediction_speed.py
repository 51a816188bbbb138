"""The measured target's fast path keeps every number: the filter run ahead over the control times, its
gains shared between tables and flights, and the windows computed for a run at once equal a plain
Kalman filter stepped at each question; a manoeuvre's kinematics at one time equal the array form."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_pursuit import SWITCH, DivergingTarget

import impc_gym.core.prediction as prediction
import impc_gym.simulation.flight as simulation
from impc_gym.controllers import make_controller
from impc_gym.core.prediction import INITIAL_ACCEL_STD, MIN_VARIANCE, MeasuredTarget, PredictingTable
from impc_gym.core.scenarios import ManoeuvringTarget, Scenario, ScenarioSampler, target_from_dict
from impc_gym.simulation.flight import run_flight


class PlainFilter:
    """The table's filter written straight: one predict and update per question, then the window."""

    def __init__(self, target: MeasuredTarget, step: float):
        self.target, self.step = target, step
        self.order = 2 if target.prediction == "constant_velocity" else 3
        self.noise_covariance = np.diag(np.maximum(np.square(target.noise), MIN_VARIANCE))
        self.observe = np.eye(2, self.order)
        self.t = None
        self.estimate = np.zeros((self.order, 3))
        self.covariance = np.zeros((self.order, self.order))

    def window(self, t: float, first: int, count: int) -> np.ndarray:
        if t != self.t:
            z = self.target.measure(t)
            if self.t is None:
                self.estimate[:2] = z
                self.covariance = np.diag([*np.diag(self.noise_covariance), INITIAL_ACCEL_STD**2][:self.order])
            else:
                f, q = prediction._model(self.target.prediction, t - self.t)
                x, p = f @ self.estimate, f @ self.covariance @ f.T + q
                h = self.observe
                gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + self.noise_covariance)
                self.estimate = x + gain @ (z - h @ x)
                self.covariance = (np.eye(self.order) - gain @ h) @ p
            self.t = t
        d = (self.step * (first + np.arange(count)))[:, None]
        pos, vel = self.estimate[0], self.estimate[1]
        acc = self.estimate[2] if self.order == 3 else np.zeros(3)
        return np.hstack([pos + vel * d + 0.5 * acc * d * d, vel + acc * d, np.broadcast_to(acc, (count, 3))])


def manoeuvre(seed: int) -> ManoeuvringTarget:
    rng = np.random.default_rng(seed)
    return ManoeuvringTarget((float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5)), 1.0),
                             (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2))), float(rng.uniform(0.5, 3.0)),
                             float(rng.uniform(1, 5)), 6.0, seed, 20.0)


# Runs of questions: each asks every ``gap``-th control time ``repeats`` times (the first of them
# between two control times when ``between``), reading one window shape; a new run changes the stride.
question_runs = st.lists(st.tuples(st.integers(1, 6), st.integers(1, 80), st.booleans(),
                                   st.sampled_from([(-1, 21), (0, 62), (0, 1), (-1, 3)])), min_size=1, max_size=6)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32), prediction_model=st.sampled_from(["constant_velocity", "constant_acceleration"]),
       noise=st.sampled_from([(0.0, 0.0), (0.02, 0.05), (0.3, 0.0)]), control_dt=st.sampled_from([0.01, 0.02, 0.005]),
       step=st.sampled_from([0.01, 0.025]), runs=question_runs)
def test_the_table_answers_as_a_plain_filter_asked_at_the_same_times(seed, prediction_model, noise, control_dt, step,
                                                                      runs):
    """Questions at control times in runs of changing strides (each change drops what was filtered
    ahead; long runs read runs of up to MAX_AHEAD), between control times, and windows of several
    shapes: every row equal, bit for bit, to the plain filter's."""
    truth = manoeuvre(seed)
    times = tuple(i * control_dt for i in range(6 * 80 * 6 + 1))  # room for the longest runs
    planned = MeasuredTarget(truth, noise, prediction_model, seed, times)
    fast, plain = PredictingTable(planned, step), PlainFilter(planned, step)
    unplanned = PredictingTable(MeasuredTarget(truth, noise, prediction_model, seed), step)
    index = 0
    for gap, repeats, between, (first, count) in runs:
        for k in range(repeats):
            index += gap
            t = times[index] + (control_dt / 3 if between and k == 0 else 0.0)
            expected = plain.window(t, first, count)
            assert np.array_equal(fast.window(t, first, count), expected)
            assert np.array_equal(unplanned.window(t, first, count), expected)
            assert np.array_equal(fast.estimate(t), plain.window(t, 0, 1)[0].reshape(3, 3))


def test_the_rows_handed_out_cannot_be_written():
    table = PredictingTable(MeasuredTarget(manoeuvre(1), control_times=(0.0, 0.01, 0.02)), 0.01)
    rows = table.window(0.0, 0, 5)
    with pytest.raises(ValueError, match="read-only"):
        rows[0, 0] = 1.0


def test_a_measurement_is_taken_once_per_time_and_cannot_be_written():
    sensor = MeasuredTarget(manoeuvre(2), (0.1, 0.3), "constant_velocity", 4)
    z = sensor.measure(0.37)
    assert sensor.measure(0.37) is z
    assert np.array_equal(z, MeasuredTarget(manoeuvre(2), (0.1, 0.3), "constant_velocity", 4).measure(0.37))
    with pytest.raises(ValueError, match="read-only"):
        z[0, 0] = 1.0


def test_filtering_ahead_never_reads_the_future_into_an_answer():
    """Tables of a target and of its twin that changes course at SWITCH, both filtering ahead past it,
    answer the same until SWITCH and differently after it."""
    base = target_from_dict({"kind": "manoeuvre", "start": [3.0, -2.0, 1.0], "velocity": [1.0, 0.5], "seed": 11})
    times = tuple(i * 0.01 for i in range(200))
    tables = [PredictingTable(MeasuredTarget(target, (0.01, 0.02), "constant_acceleration", 5, times), 0.01)
              for target in (base, DivergingTarget(base, SWITCH))]
    for i in range(0, 120, 3):
        a, b = (table.window(times[i], -1, 21) for table in tables)
        assert np.array_equal(a, b) == (times[i] <= SWITCH)


# ---------------------------------------------------------------- the manoeuvre at one time

@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32), t=st.floats(-1.0, 25.0, allow_nan=False), on_a_knot=st.booleans())
def test_manoeuvre_kinematics_at_one_time_equal_the_array_form(seed, t, on_a_knot):
    target = manoeuvre(seed)
    knots = target.segments()[0]
    if on_a_knot:
        t = float(knots[int(abs(t) * 7) % len(knots)])
    assert np.array_equal(target.kinematics_at(t), np.vstack(target.kinematics(np.array([t]))))


def test_other_targets_answer_at_one_time_with_their_array_form():
    circle = target_from_dict({"kind": "lemniscate", "radius": 3.0, "period": 4.0})
    for t in (0.0, 0.37, 11.9):
        assert np.array_equal(circle.kinematics_at(t), np.vstack(circle.kinematics(np.array([t]))))


# ---------------------------------------------------------------- whole flights

def pursuit_scenarios(n: int, **changes) -> list[dict]:
    rng = np.random.default_rng(4)
    sampler = ScenarioSampler.preset("pursuit", duration=2.0, **changes)
    return [sampler.sample_dict(rng) for _ in range(n)]


def unplanned_known_target(scenario: Scenario, control_times=()):
    """:func:`~impc_gym.core.prediction.known_target` without the control times: every table measures when asked."""
    return prediction.known_target(scenario)


@pytest.mark.parametrize("name", ["mpc", "lqr"])
def test_a_flight_filtering_ahead_is_the_flight_measuring_when_asked(name, monkeypatch):
    """Whole flights (noise-free and noisy, both models) with and without the control times: every
    state, input and metric equal; flown twice (the second reads the shared gains), the same."""
    controller = make_controller(name)
    scenarios = pursuit_scenarios(2) + pursuit_scenarios(1, measurement_noise=(0.05, 0.1),
                                                         prediction="constant_velocity")
    fast = [run_flight(s, controller) for s in scenarios]
    again = [run_flight(s, controller) for s in scenarios]
    monkeypatch.setattr(simulation, "known_target", unplanned_known_target)
    plain = [run_flight(s, controller) for s in scenarios]
    for a, b, c in zip(fast, again, plain):
        for log in (b, c):
            for name_ in ("states", "inputs", "targets", "references"):
                assert np.array_equal(getattr(a, name_), getattr(log, name_))
            assert a.summary() == log.summary()


def test_flights_are_the_same_when_the_shared_gains_are_dropped_midway(monkeypatch):
    controller = make_controller("lqr")
    scenario = pursuit_scenarios(1, measurement_noise=(0.01, 0.02))[0]
    before = run_flight(scenario, controller)
    # From no shared gains, with room for 50 steps: the 200-step flight drops them four times.
    monkeypatch.setattr(prediction, "_FILTER_ROOTS", {})
    monkeypatch.setattr(prediction, "_shared_steps", 0)
    monkeypatch.setattr(prediction, "MAX_SHARED_STEPS", 50)
    after = run_flight(scenario, controller)
    assert np.array_equal(before.states, after.states) and before.summary() == after.summary()
    assert prediction._shared_steps <= 50

"""Scenarios and targets: defaults, round trips, kinematics, validation and the sampler."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from impc_gym.core.scenarios import (
    KNOWLEDGE_MODES,
    PAPER_SCENARIO,
    PREDICTION_MODELS,
    SAMPLER_PRESETS,
    LineTarget,
    PeriodicTarget,
    PointTarget,
    Scenario,
    ScenarioSampler,
    TargetKnowledge,
    as_scenario,
    paper_scenario,
    target_from_dict,
)
from impc_gym.simulation.store import scenario_sha256

TARGETS = {
    "circle": {"kind": "circle", "radius": 3.0, "period": 6.0, "altitude": 1.2, "center": [0.5, -1.0], "phase": 0.3},
    "lemniscate": {"kind": "lemniscate", "radius": 4.0, "period": -7.0, "altitude": 0.8, "center": [-1.0, 2.0],
                   "phase": 1.1},
    "line": {"kind": "line", "start": [1.0, 2.0, 0.5], "velocity": [0.3, -1.5, 0.2]},
    "point": {"kind": "point", "position": [2.0, -3.0, 1.5]},
}


def scenario_dict(target: dict) -> dict:
    return {"target": copy.deepcopy(target), "start": [0.5, -0.5, 0.0], "mass_scale": 1.1,
            "wind": [0.2, -0.1, 0.0], "duration": 6.5, "tolerance": 0.02}


# ---------------------------------------------------------------- defaults and round trips

def test_defaults_are_the_paper_scenario():
    assert PAPER_SCENARIO == {
        "target": {"kind": "circle", "radius": 5.0, "period": 5.0, "altitude": 0.5, "center": [0.0, 0.0],
                   "phase": 0.0},
        "start": [0.0, 0.0, 0.0], "mass_scale": 1.0, "wind": [0.0, 0.0, 0.0], "duration": 8.0, "tolerance": 0.01,
    }
    assert Scenario.from_dict({}).to_dict() == PAPER_SCENARIO
    assert Scenario().to_dict() == PAPER_SCENARIO
    assert paper_scenario().to_dict() == PAPER_SCENARIO
    assert as_scenario(None) == paper_scenario()
    assert target_from_dict({}).to_dict() == PAPER_SCENARIO["target"]


def test_paper_target_follows_the_paper_equations():
    target = paper_scenario().target
    t = np.linspace(0, 10, 101)
    pos = target.kinematics(t)[0]
    np.testing.assert_allclose(pos[:, 0], 5 * np.cos(2 * np.pi * t / 5), atol=1e-12)
    np.testing.assert_allclose(pos[:, 1], 5 * np.sin(2 * np.pi * t / 5), atol=1e-12)
    np.testing.assert_allclose(pos[:, 2], 0.5)
    np.testing.assert_allclose(paper_scenario().initial_state(), np.zeros(12))


@pytest.mark.parametrize("kind", sorted(TARGETS))
def test_round_trip_through_dict_and_json(kind):
    data = scenario_dict(TARGETS[kind])
    scenario = Scenario.from_dict(data)
    assert scenario.target.kind == kind
    assert scenario.to_dict() == data
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    again = Scenario.from_dict(json.loads(scenario.to_json()))
    assert again == scenario
    assert again.to_json() == scenario.to_json()
    assert as_scenario(data) == scenario
    assert as_scenario(scenario) is scenario
    np.testing.assert_allclose(scenario.initial_state(), [0.5, -0.5, 0.0] + [0.0] * 9)


@pytest.mark.parametrize("kind", sorted(TARGETS))
def test_missing_target_fields_take_defaults(kind):
    target = target_from_dict({"kind": kind})
    assert target.kind == kind
    assert target_from_dict(target.to_dict()) == target


def test_target_classes_match_kinds():
    assert isinstance(target_from_dict(TARGETS["circle"]), PeriodicTarget)
    assert isinstance(target_from_dict(TARGETS["lemniscate"]), PeriodicTarget)
    assert isinstance(target_from_dict(TARGETS["line"]), LineTarget)
    assert isinstance(target_from_dict(TARGETS["point"]), PointTarget)


# ---------------------------------------------------------------- kinematics

@pytest.mark.parametrize("kind", sorted(TARGETS))
def test_velocity_and_acceleration_match_finite_differences(kind):
    target = target_from_dict(TARGETS[kind])
    t = np.linspace(0.0, 9.0, 37)
    h = 1e-5
    pos, vel, acc = target.kinematics(t)
    assert pos.shape == vel.shape == acc.shape == (len(t), 3)
    p_plus, v_plus, _ = target.kinematics(t + h)
    p_minus, v_minus, _ = target.kinematics(t - h)
    np.testing.assert_allclose((p_plus - p_minus) / (2 * h), vel, rtol=0, atol=1e-5)
    np.testing.assert_allclose((v_plus - v_minus) / (2 * h), acc, rtol=0, atol=1e-5)
    for i in (0, 5, 36):
        np.testing.assert_allclose(target.position(t[i]), pos[i], atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(kind=st.sampled_from(["circle", "lemniscate"]),
       radius=st.floats(0.1, 10), period=st.floats(1.0, 20) | st.floats(-20, -1.0), phase=st.floats(-7, 7),
       t=st.floats(0, 30))
def test_periodic_finite_differences_for_random_parameters(kind, radius, period, phase, t):
    target = target_from_dict({"kind": kind, "radius": radius, "period": period, "phase": phase})
    h = 1e-5
    ts = np.array([t - h, t, t + h])
    pos, vel, acc = target.kinematics(ts)
    np.testing.assert_allclose((pos[2] - pos[0]) / (2 * h), vel[1], rtol=0, atol=1e-5)
    np.testing.assert_allclose((vel[2] - vel[0]) / (2 * h), acc[1], rtol=0, atol=1e-5)


@pytest.mark.parametrize("kind", ["circle", "lemniscate"])
def test_negative_period_reverses_direction(kind):
    forward = target_from_dict({"kind": kind, "radius": 3.0, "period": 4.0, "phase": 0.7})
    backward = target_from_dict({"kind": kind, "radius": 3.0, "period": -4.0, "phase": 0.7})
    t = np.linspace(0, 8, 81)
    p_f, v_f, _ = forward.kinematics(t)
    p_b2, v_b2, _ = backward.kinematics(t)
    # Running the clockwise target forward retraces the counter-clockwise one backward in time.
    np.testing.assert_allclose(backward.kinematics(t)[0], forward.kinematics(-t)[0], atol=1e-12)
    np.testing.assert_allclose(v_b2, -forward.kinematics(-t)[1], atol=1e-12)
    if kind == "circle":
        ang_f = p_f[:, 0] * v_f[:, 1] - p_f[:, 1] * v_f[:, 0]
        ang_b = p_b2[:, 0] * v_b2[:, 1] - p_b2[:, 1] * v_b2[:, 0]
        assert np.all(ang_f > 0) and np.all(ang_b < 0)


def test_circle_speed_and_radius():
    target = target_from_dict({"kind": "circle", "radius": 5.0, "period": 5.0, "center": [1.0, 2.0]})
    t = np.linspace(0, 5, 51)
    pos, vel, acc = target.kinematics(t)
    np.testing.assert_allclose(np.hypot(pos[:, 0] - 1, pos[:, 1] - 2), 5.0)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), 2 * np.pi)
    np.testing.assert_allclose(np.linalg.norm(acc, axis=1), 5 * (2 * np.pi / 5) ** 2)


def test_line_and_point_kinematics():
    line = target_from_dict(TARGETS["line"])
    np.testing.assert_allclose(line.position(2.0), [1.0 + 0.6, 2.0 - 3.0, 0.5 + 0.4])
    point = target_from_dict(TARGETS["point"])
    pos, vel, acc = point.kinematics(np.array([0.0, 3.0]))
    np.testing.assert_allclose(pos, [[2.0, -3.0, 1.5]] * 2)
    np.testing.assert_allclose(vel, 0.0)
    np.testing.assert_allclose(acc, 0.0)


# ---------------------------------------------------------------- validation

NON_NUMBERS = st.one_of(
    st.text(max_size=5),
    st.booleans(),
    st.none(),
    st.lists(st.floats(allow_nan=False), max_size=3),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
BAD_NUMBER = NON_NUMBERS | NON_FINITE

# (path into the scenario dict, field name in the message, base target kind)
NUMBER_FIELDS = [
    (("mass_scale",), "scenario.mass_scale", "circle"),
    (("duration",), "scenario.duration", "circle"),
    (("tolerance",), "scenario.tolerance", "circle"),
    (("target", "radius"), "scenario.target.radius", "circle"),
    (("target", "period"), "scenario.target.period", "circle"),
    (("target", "altitude"), "scenario.target.altitude", "circle"),
    (("target", "phase"), "scenario.target.phase", "circle"),
    (("target", "radius"), "scenario.target.radius", "lemniscate"),
    (("target", "period"), "scenario.target.period", "lemniscate"),
]
VECTOR_FIELDS = [
    (("start",), "scenario.start", 3, "circle"),
    (("wind",), "scenario.wind", 3, "circle"),
    (("target", "center"), "scenario.target.center", 2, "circle"),
    (("target", "start"), "scenario.target.start", 3, "line"),
    (("target", "velocity"), "scenario.target.velocity", 3, "line"),
    (("target", "position"), "scenario.target.position", 3, "point"),
]


def with_value(path: tuple[str, ...], value, kind: str = "circle") -> dict:
    data = scenario_dict(TARGETS[kind])
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


def assert_rejected(data, field: str) -> None:
    with pytest.raises(ValueError) as info:
        Scenario.from_dict(data)
    assert field in str(info.value), f"{field!r} not in {str(info.value)!r}"


@settings(max_examples=150, deadline=None)
@given(spec=st.sampled_from(NUMBER_FIELDS), value=BAD_NUMBER)
def test_bad_numbers_are_rejected_naming_the_field(spec, value):
    path, field, kind = spec
    assert_rejected(with_value(path, value, kind), field)


def bad_vectors(size: int):
    wrong_length = st.integers(0, 6).filter(lambda n: n != size).flatmap(
        lambda n: st.lists(st.floats(-10, 10), min_size=n, max_size=n))
    bad_entry = st.tuples(st.integers(0, size - 1), BAD_NUMBER).map(
        lambda iv: [iv[1] if i == iv[0] else 0.0 for i in range(size)])
    return st.one_of(wrong_length, bad_entry, st.text(max_size=4), st.none(), st.booleans(), st.floats(), st.integers())


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_bad_vectors_are_rejected_naming_the_field(data):
    path, field, size, kind = data.draw(st.sampled_from(VECTOR_FIELDS))
    value = data.draw(bad_vectors(size))
    assert_rejected(with_value(path, value, kind), field)


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_out_of_range_values_are_rejected_naming_the_field(data):
    path, field, kind, strategy = data.draw(st.sampled_from([
        (("target", "radius"), "scenario.target.radius", "circle", st.floats(max_value=0.0, allow_nan=False,
                                                                             allow_infinity=False)),
        (("target", "radius"), "scenario.target.radius", "lemniscate", st.floats(-5, 0.0)),
        (("target", "period"), "scenario.target.period", "circle", st.floats(-9.9e-4, 9.9e-4)),
        (("duration",), "scenario.duration", "circle", st.floats(max_value=0.0, allow_nan=False,
                                                                  allow_infinity=False)),
        (("duration",), "scenario.duration", "circle", st.floats(120.001, 1e6)),
        (("tolerance",), "scenario.tolerance", "circle", st.floats(max_value=0.0, allow_nan=False,
                                                                   allow_infinity=False)),
        (("mass_scale",), "scenario.mass_scale", "circle", st.floats(-10, 0.4999)),
        (("mass_scale",), "scenario.mass_scale", "circle", st.floats(2.0001, 100)),
        (("wind",), "scenario.wind", "circle", st.floats(5.0001, 100).map(lambda w: [0.0, -w, 0.0])),
    ]))
    assert_rejected(with_value(path, data.draw(strategy), kind), field)


@pytest.mark.parametrize(("path", "value", "field"), [
    (("target", "radius"), 0, "scenario.target.radius"),
    (("target", "period"), 0, "scenario.target.period"),
    (("target", "period"), 0.0, "scenario.target.period"),
    (("duration",), 0, "scenario.duration"),
    (("tolerance",), 0.0, "scenario.tolerance"),
    (("mass_scale",), 0.0, "scenario.mass_scale"),
])
def test_boundary_values_are_rejected(path, value, field):
    assert_rejected(with_value(path, value), field)


@pytest.mark.parametrize(("path", "value"), [
    (("mass_scale",), 0.5), (("mass_scale",), 2.0), (("duration",), 120.0), (("wind",), [5.0, -5.0, 0.0]),
    (("target", "period"), -0.1), (("target", "radius"), 1e-6), (("duration",), 1), (("duration",), 0.01),
    (("tolerance",), 1e-5), (("tolerance",), 10.0), (("start",), [0.0, 0.0, 0.0]), (("target", "altitude"), 0.0),
])
def test_boundary_values_are_accepted(path, value):
    Scenario.from_dict(with_value(path, value))


IDENTIFIER = st.text(st.characters(min_codepoint=97, max_codepoint=122), min_size=1, max_size=8)


@settings(max_examples=60, deadline=None)
@given(key=IDENTIFIER.filter(lambda k: k not in PAPER_SCENARIO))
def test_unknown_scenario_keys_are_rejected(key):
    data = scenario_dict(TARGETS["circle"])
    data[key] = 1.0
    with pytest.raises(ValueError, match="scenario") as info:
        Scenario.from_dict(data)
    assert key in str(info.value)


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from(sorted(TARGETS)), key=IDENTIFIER)
def test_unknown_target_keys_are_rejected(kind, key):
    target = copy.deepcopy(TARGETS[kind])
    if key in target:
        return
    target[key] = 0.0
    with pytest.raises(ValueError, match=r"scenario\.target") as info:
        Scenario.from_dict(scenario_dict(target))
    assert key in str(info.value)


@pytest.mark.parametrize("kind", ["velocity", "position"])
def test_fields_of_another_kind_are_unknown(kind):
    target = {**TARGETS["circle"], kind: [0.0, 0.0, 0.0]}
    assert_rejected(scenario_dict(target), "scenario.target")


@pytest.mark.parametrize("kind", ["square", "", None, 3, ["circle"], True])
def test_unknown_target_kind_is_rejected(kind):
    assert_rejected(scenario_dict({"kind": kind}), "scenario.target.kind")


@pytest.mark.parametrize("value", [None, [], "circle", 5, [1, 2]])
def test_non_dict_scenario_and_target_are_rejected(value):
    assert_rejected(value, "scenario")
    assert_rejected({"target": value}, "scenario.target")


# ---------------------------------------------------------------- sampler

def test_sampler_is_reproducible_and_seed_dependent():
    sampler = ScenarioSampler()
    a = [sampler.sample_dict(np.random.default_rng(123)) for _ in range(3)]
    assert a[0] == a[1] == a[2]
    rng1, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    seq1 = [sampler.sample_dict(rng1) for _ in range(20)]
    seq2 = [sampler.sample_dict(rng2) for _ in range(20)]
    assert seq1 == seq2
    assert json.dumps(seq1) == json.dumps(seq2)  # plain JSON types only
    seq3 = [sampler.sample_dict(np.random.default_rng(6)) for _ in range(1)]
    assert seq3[0] != seq1[0]
    assert len({json.dumps(s, sort_keys=True) for s in seq1}) == 20


def test_sampled_scenarios_validate_and_cover_all_kinds():
    sampler = ScenarioSampler()
    rng = np.random.default_rng(2024)
    kinds = []
    for _ in range(200):
        data = sampler.sample_dict(rng)
        scenario = Scenario.from_dict(data)
        assert scenario.to_dict() == data
        kinds.append(scenario.target.kind)
        lo, hi = sampler.mass_scale_range
        assert lo <= scenario.mass_scale <= hi
        assert max(abs(w) for w in scenario.wind) <= sampler.wind_max
        assert scenario.duration == sampler.duration and scenario.tolerance == sampler.tolerance
        target = scenario.target
        if target.kind in ("circle", "lemniscate"):
            assert sampler.radius_range[0] <= target.radius <= sampler.radius_range[1]
            # The period follows from the drawn peak acceleration and the speed cap.
            _, vel, acc = target.kinematics(np.linspace(0.0, abs(target.period), 400))
            assert np.linalg.norm(acc, axis=1).max() <= sampler.peak_accel_range[1] * 1.15
            assert np.linalg.norm(vel, axis=1).max() <= sampler.max_speed * 1.15
            assert sampler.altitude_range[0] <= target.altitude <= sampler.altitude_range[1]
        else:
            p0 = target.position(0.0)
            assert 2.0 - 1e-9 <= np.linalg.norm(p0[:2]) <= 8.0 + 1e-9
    assert set(kinds) == {"circle", "lemniscate", "line", "point"}
    assert sampler.sample(np.random.default_rng(1)) == Scenario.from_dict(sampler.sample_dict(np.random.default_rng(1)))


# ---------------------------------------------------------------- validated on construction

MEASURED_KNOWLEDGE = st.builds(
    lambda noise, prediction: {"target_knowledge": "measured", "measurement_noise": noise, "prediction": prediction},
    st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 10.0)), st.sampled_from(PREDICTION_MODELS))


@settings(max_examples=80, deadline=None)
@given(preset=st.sampled_from(sorted(SAMPLER_PRESETS)), knowledge=st.just({}) | MEASURED_KNOWLEDGE,
       seed=st.integers(0, 2**32 - 1))
def test_any_valid_scenario_dict_round_trips(preset, knowledge, seed):
    data = ScenarioSampler.preset(preset, **knowledge).sample_dict(np.random.default_rng(seed))
    scenario = Scenario.from_dict(data)
    assert scenario.to_dict() == data
    assert scenario_sha256(Scenario.from_dict(json.loads(scenario.to_json())).to_dict()) == scenario_sha256(data)
    # Built from its own fields (validated again), it is the same scenario.
    assert Scenario(**{f.name: getattr(scenario, f.name) for f in dataclasses.fields(Scenario)}) == scenario
    assert TargetKnowledge.from_dict(data) == scenario.target_knowledge


def test_the_dict_format_and_its_hash_are_the_flight_stores():
    # The flight store keys flights by the SHA-256 of this exact dict: its layout must not change.
    data = Scenario.from_dict({"target": {"kind": "point", "position": [1.0, 2.0, 0.5]}, "target_knowledge": "measured",
                               "measurement_noise": [0.05, 0.1], "measurement_seed": 3}).to_dict()
    assert list(data) == ["target", "start", "mass_scale", "wind", "duration", "tolerance", "target_knowledge",
                          "measurement_noise", "prediction", "measurement_seed"]
    assert scenario_sha256(paper_scenario().to_dict()) == \
        "2e2fc59c6438ec477ff1475a0a4c4479d413527fc195429888d32e3795e323a2"
    assert "target_knowledge" not in paper_scenario().to_dict()


BAD_KNOWLEDGE = st.one_of(
    st.tuples(st.just("target_knowledge"), st.text(max_size=10).filter(lambda v: v not in KNOWLEDGE_MODES)),
    st.tuples(st.just("prediction"), st.text(max_size=10).filter(lambda v: v not in PREDICTION_MODELS)),
    st.tuples(st.just("measurement_noise"), st.one_of(
        st.tuples(st.floats(max_value=-1e-9, allow_nan=False), st.just(0.0)),
        st.tuples(st.just(0.0), st.floats(min_value=10.001, allow_infinity=False)),
        st.lists(st.floats(0.0, 1.0), min_size=3, max_size=4).map(tuple))),
    st.tuples(st.just("measurement_seed"), st.integers(max_value=-1) | st.integers(min_value=2**63) | st.just(1.5)),
)
FIELD_OF = {"target_knowledge": "mode", "measurement_noise": "measurement_noise", "prediction": "prediction",
            "measurement_seed": "measurement_seed"}


@settings(max_examples=120, deadline=None)
@given(bad=BAD_KNOWLEDGE)
def test_an_invalid_knowledge_value_raises_naming_the_field(bad):
    name, value = bad
    data = {"target_knowledge": "measured", name: list(value) if isinstance(value, tuple) else value}
    with pytest.raises(ValueError, match=rf"scenario\.{name}"):
        Scenario.from_dict(data)
    with pytest.raises(ValueError, match=rf"scenario\.{name}"):
        TargetKnowledge(**{"mode": "measured", FIELD_OF[name]: value})


def test_a_scenario_built_directly_is_validated():
    with pytest.raises(ValueError, match=r"scenario\.target_knowledge.*'trajectory', 'measured'") as info:
        Scenario(target_knowledge="mesured")
    assert "mesured" in str(info.value)
    with pytest.raises(ValueError, match=r"scenario\.target_knowledge must be one of \['trajectory', 'measured'\]"):
        Scenario(target_knowledge=TargetKnowledge("mesured"))
    with pytest.raises(ValueError, match=r"scenario\.measurement_noise applies only with target_knowledge 'measured'"):
        TargetKnowledge("trajectory", (0.1, 0.0))
    for changes, field in [({"mass_scale": 3.0}, "scenario.mass_scale"), ({"wind": (9.0, 0.0, 0.0)}, "scenario.wind"),
                           ({"duration": 0.0}, "scenario.duration"), ({"start": (0.0, 0.0, -1.0)}, "scenario.start"),
                           ({"start": (200.0, 0.0, 0.0)}, "scenario.start"), ({"target": "circle"}, "scenario.target")]:
        with pytest.raises(ValueError, match=re.escape(field)):
            Scenario(**changes)
    # Lists are read as the tuples from_dict makes: the same scenario either way.
    assert Scenario(start=[0, 0, 0], wind=[0.1, 0, 0]) == Scenario(start=(0.0, 0.0, 0.0), wind=(0.1, 0.0, 0.0))
    assert TargetKnowledge("measured", [0.1, 0.2]).measurement_noise == (0.1, 0.2)

"""Property tests: random valid scenarios (every target kind, extreme but valid values) and random
actions through both environments never raise, give finite rewards and observations inside the space.

``IMPC_GYM_PROPERTY_EXAMPLES`` sets the number of examples per test (200 by default; thousands for a
long run).
"""

from __future__ import annotations

import math
import os

import gymnasium as gym
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import impc_gym  # noqa: F401  (registers the environments)
from impc_gym.core.scenarios import Scenario

EXAMPLES = int(os.environ.get("IMPC_GYM_PROPERTY_EXAMPLES", "200"))
PROPERTY = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

coordinate = st.floats(-20.0, 20.0, allow_nan=False)
altitude = st.floats(0.0, 20.0)  # z >= 0: nothing flies below ground (impc_gym.core.scenarios)
vector3 = st.tuples(coordinate, coordinate, altitude).map(list)


@st.composite
def targets(draw, duration: float):
    kind = draw(st.sampled_from(["circle", "lemniscate", "line", "point"]))
    if kind in ("circle", "lemniscate"):
        sign = draw(st.sampled_from([-1.0, 1.0]))
        return {"kind": kind, "radius": draw(st.floats(0.05, 15.0)), "period": sign * draw(st.floats(0.5, 60.0)),
                "altitude": draw(st.floats(0.0, 10.0)), "center": draw(st.lists(coordinate, min_size=2, max_size=2)),
                "phase": draw(st.floats(-10.0, 10.0))}
    if kind == "line":
        start = draw(vector3)
        # a descending line stays above ground for the whole flight
        vz = draw(st.floats(max(-8.0, -start[2] / duration), 8.0))
        return {"kind": "line", "start": start, "velocity": [*draw(st.lists(st.floats(-8.0, 8.0), min_size=2,
                                                                             max_size=2)), vz]}
    return {"kind": "point", "position": draw(vector3)}


@st.composite
def scenarios(draw):
    lo, hi = Scenario.MASS_SCALE_RANGE
    # Short flights keep the test fast; the controller sees the same extremes.
    duration = draw(st.floats(0.05, 1.5))
    return {"target": draw(targets(duration)), "start": draw(vector3), "mass_scale": draw(st.floats(lo, hi)),
            "wind": draw(st.lists(st.floats(-Scenario.MAX_WIND, Scenario.MAX_WIND), min_size=3, max_size=3)),
            "duration": duration, "tolerance": draw(st.floats(1e-4, 1.0))}


actions = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
_ENVS: dict[str, gym.Env] = {}


def env(env_id: str) -> gym.Env:
    if env_id not in _ENVS:
        _ENVS[env_id] = gym.make(env_id, disable_env_checker=True)
    return _ENVS[env_id]


def assert_inside(space: gym.spaces.Box, obs: np.ndarray) -> None:
    assert obs.dtype == np.float32 and obs.shape == space.shape
    assert np.isfinite(obs).all()
    assert space.contains(obs)


@PROPERTY
@given(scenario=scenarios(), t_o=actions)
def test_flight_time_env_never_fails_on_valid_input(scenario, t_o):
    e = env("impc_gym/FlightTime-v0")
    obs, _ = e.reset(seed=0, options={"scenario": scenario})
    assert_inside(e.observation_space, obs)
    obs, reward, terminated, truncated, info = e.step(np.array([t_o]))
    assert terminated and not truncated
    assert math.isfinite(reward)
    assert_inside(e.observation_space, obs)
    lo, hi = e.unwrapped.t_o_low, e.unwrapped.t_o_high
    assert lo <= info["t_o"] <= hi
    assert info["t_o_clipped"] == (not lo <= t_o <= hi)


@PROPERTY
@given(scenario=scenarios(), t_os=st.lists(actions, min_size=1, max_size=8))
def test_adaptive_env_never_fails_on_valid_input(scenario, t_os):
    e = env("impc_gym/FlightTimeAdaptive-v0")
    obs, _ = e.reset(seed=0, options={"scenario": scenario})
    assert_inside(e.observation_space, obs)
    for t_o in t_os:
        obs, reward, terminated, truncated, _ = e.step(np.array([t_o]))
        assert math.isfinite(reward)
        assert_inside(e.observation_space, obs)
        if terminated or truncated:
            break

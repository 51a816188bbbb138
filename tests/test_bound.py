"""The time-optimal bound: symbolic target kinematics, plausibility on a point target, the two readings."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from impc_gym.controllers import make_controller
from impc_gym.core.plant import QuadrotorParams
from impc_gym.core.scenarios import Scenario, target_from_dict
from impc_gym.simulation.bound import BoundResult, target_position_expr, target_velocity_expr, time_optimal_bound
from impc_gym.simulation.flight import run_flight

TARGETS = [
    {"kind": "circle", "radius": 5.0, "period": 5.0, "altitude": 0.5, "center": [0.0, 0.0], "phase": 0.0},
    {"kind": "circle", "radius": 2.3, "period": -7.1, "altitude": 1.7, "center": [-1.2, 0.4], "phase": 2.1},
    {"kind": "lemniscate", "radius": 3.7, "period": 9.0, "altitude": 0.3, "center": [0.5, -1.5], "phase": 4.0},
    {"kind": "line", "start": [5.0, -2.0, 0.5], "velocity": [-0.3, 1.2, 0.1]},
    {"kind": "point", "position": [1.5, -2.0, 0.8]},
    {"kind": "manoeuvre", "start": [1.0, 2.0, 1.5], "velocity": [0.5, -1.0], "jump_rate": 1.5, "max_accel": 4.0,
     "max_speed": 3.0, "seed": 9, "horizon": 30.0},
]


@pytest.mark.parametrize("data", TARGETS, ids=lambda d: d["kind"])
def test_symbolic_target_matches_kinematics(data):
    target = target_from_dict(data)
    t = ca.SX.sym("t")
    f = ca.Function("target", [t], [target_position_expr(target, t), target_velocity_expr(target, t)])
    times = np.random.default_rng(1).uniform(0.0, 30.0, 25)
    pos, vel, _ = target.kinematics(times)
    for i, ti in enumerate(times):
        p, v = (np.asarray(a, float).ravel() for a in f(ti))
        np.testing.assert_allclose(p, pos[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, vel[i], rtol=0, atol=1e-12)
    # Numbers as well as symbols.
    np.testing.assert_allclose(np.asarray(target_position_expr(target, times[0]), float).ravel(), pos[0], atol=1e-12)


POINT = {"target": {"kind": "point", "position": [2.0, 0.0, 0.0]}, "duration": 3.0}


@pytest.fixture(scope="module")
def point_bounds():
    rendezvous = time_optimal_bound(POINT, "rendezvous", intervals=30)
    intercept = time_optimal_bound(POINT, "intercept", intervals=30, warm_start=rendezvous)
    return intercept, rendezvous


def test_point_intercept_is_physically_plausible(point_bounds):
    intercept, _ = point_bounds
    p = QuadrotorParams()
    assert intercept.success, intercept.attempts
    # From rest the speed grows at most as fast as thrust plus gravity allow (drag only slows it), so
    # 2 m take at least sqrt(2 d / a_max) with a_max = (thrust-to-weight + 1) g.
    a_max = (p.thrust_to_weight + 1.0) * p.g
    assert intercept.flight_time >= math.sqrt(2 * 2.0 / a_max)
    # ... and a point mass at half the full-thrust horizontal acceleration would need under 1 s.
    assert intercept.flight_time < 1.0
    assert intercept.final_error is not None and max(intercept.final_error) <= 0.01
    assert intercept.integration_error < 1e-3


def test_point_bound_below_the_controllers(point_bounds):
    intercept, rendezvous = point_bounds
    assert intercept.flight_time <= rendezvous.flight_time + 1e-9
    for name in ("mpc", "lqr"):
        log = run_flight(POINT, make_controller(name))
        assert log.reached, name
        assert intercept.flight_time <= log.flight_time, name


def test_bound_result_shapes_and_limits(point_bounds):
    _, res = point_bounds
    p = QuadrotorParams()
    assert isinstance(res, BoundResult) and res.mode == "rendezvous" and res.success
    n = res.inputs.shape[0]
    assert res.states.shape == (n + 1, 12) and res.times.shape == (n + 1,)
    assert res.times[-1] == pytest.approx(res.flight_time)
    np.testing.assert_allclose(res.states[0], Scenario.from_dict(POINT).initial_state(), atol=1e-12)
    assert res.inputs.min() >= -1e-6 * p.u_max and res.inputs.max() <= p.u_max * (1 + 1e-6)
    h = res.flight_time / n
    du = np.diff(np.vstack([p.hover_input(), res.inputs]), axis=0)
    assert np.abs(du).max() <= p.du_max * h / 0.01 * (1 + 1e-6) + 1e-6 * p.u_max
    assert np.abs(res.states[:, 3:5]).max() <= math.radians(80) + 1e-6
    # Rendezvous: the velocity matches the (fixed) target's, zero.
    np.testing.assert_allclose(res.states[-1, 6:9], 0.0, atol=1e-5)


def test_unreachable_target_returns_failure_without_raising():
    # A target running away at 100 m/s: faster than the drag-limited top speed of the quadrotor.
    res = time_optimal_bound({"target": {"kind": "line", "start": [5.0, 0.0, 0.5], "velocity": [100.0, 0.0, 0.0]}},
                             "intercept", intervals=10, time_budget=1.0)
    assert not res.success and res.flight_time is None
    assert res.status and res.attempts


def test_bad_mode_is_rejected():
    with pytest.raises(ValueError, match="mode"):
        time_optimal_bound(POINT, "land")

"""Controllers: behaviour in closed loop, the IMPC term, the fast solver against IPOPT, robustness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from impc_gym.controllers import CascadeMPC, MPCSettings, make_controller
from impc_gym.controllers.cascade import NewtonSolver, box_qp, impc_weight
from impc_gym.controllers.reference import IpoptSubProblem
from impc_gym.plant import PAPER_INPUT_SCALE, QuadrotorParams
from impc_gym.scenarios import Scenario, paper_scenario
from impc_gym.simulation import run_flight

P = QuadrotorParams()
OFFSET_POINT = {"target": {"kind": "point", "position": [1.0, -0.5, 0.5]}, "duration": 6.0, "wind": [0.0, 0.0, 0.0]}
SLOW_CIRCLE = {"target": {"kind": "circle", "radius": 2.0, "period": 20.0, "altitude": 1.0}, "duration": 10.0}


@pytest.mark.parametrize("name", ["lqr", "mpc", "impc"])
def test_each_controller_brings_the_plant_from_an_offset_to_hover_and_holds_it(name):
    log = run_flight(OFFSET_POINT, make_controller(name, t_o=2.4))
    assert not log.crashed and log.reached
    final = log.states[-1]
    assert np.linalg.norm(final[:3] - [1.0, -0.5, 0.5]) < 0.01
    assert np.linalg.norm(final[6:9]) < 0.02  # at rest
    assert np.abs(final[3:6]).max() < 0.01  # level, yaw held
    # Held: within tolerance for the whole last second.
    last_second = log.times > log.times[-1] - 1.0
    assert np.abs(log.states[last_second, :3] - log.targets[last_second]).max() < 0.01
    assert log.inputs.min() >= 0 and log.inputs.max() <= P.u_max


@pytest.mark.parametrize("name", ["lqr", "mpc", "impc"])
def test_each_controller_tracks_a_slow_circle_with_bounded_error(name):
    log = run_flight(SLOW_CIRCLE, make_controller(name, t_o=2.4))
    assert not log.crashed
    after_transient = log.times >= 6.0
    error = np.linalg.norm(log.states[after_transient, :3] - log.targets[after_transient], axis=1)
    assert error.max() < 0.02


def test_rate_limit_and_bounds_hold_in_a_hard_flight():
    log = run_flight(None, make_controller("impc", t_o=2.4))
    inputs = np.vstack([P.hover_input(), log.inputs])
    assert inputs.min() >= 0 and inputs.max() <= P.u_max * (1 + 1e-12)
    assert np.abs(np.diff(inputs, axis=0)).max() <= P.du_max * (1 + 1e-9)


def test_impc_with_zero_q_i_applies_exactly_the_mpc_inputs():
    mpc = run_flight(None, make_controller("mpc"))
    impc_zero = run_flight(None, CascadeMPC(settings=MPCSettings(q_i=0.0, t_o=7.0)))
    np.testing.assert_array_equal(mpc.inputs, impc_zero.inputs)


def test_impc_weight_is_the_papers_term():
    # |exp(-alpha (t - t_o)) - 1|: large at the start, zero at t_o, rising again after it.
    assert float(impc_weight(0.0, 2.4, 0.5, 1.0)) == pytest.approx(1 + math.exp(1.2) - 1)
    assert float(impc_weight(2.4, 2.4, 0.5, 1.0)) == pytest.approx(1.0)
    assert float(impc_weight(5.0, 2.4, 0.5, 1.0)) == pytest.approx(1 + 1 - math.exp(-1.3))
    assert float(impc_weight(0.0, 5.0, 0.5, 1.0)) > float(impc_weight(0.0, 2.4, 0.5, 1.0))


def test_a_larger_t_o_raises_the_early_control_effort():
    # A small step, so that no bound is active: the early effort then grows with the early weight.
    small_step = {"target": {"kind": "point", "position": [0.3, 0.0, 0.1]}, "duration": 0.3}

    def early_effort(t_o):
        log = run_flight(small_step, make_controller("impc", t_o=t_o))
        lo, hi = log.inputs.min(), log.inputs.max()
        assert 0 < lo and hi < P.u_max  # the bounds leave room
        return np.abs(log.inputs - P.u_hover).sum()

    efforts = [early_effort(t_o) for t_o in (0.5, 2.0, 5.0)]
    assert efforts[0] < efforts[1] < efforts[2]


def test_changing_t_o_rebuilds_nothing():
    controller = make_controller("impc", t_o=2.4)
    builds = CascadeMPC.builds
    first = run_flight(None, controller).inputs
    controller.t_o = 5.0
    second = run_flight(None, controller).inputs
    make_controller("impc", t_o=1.0)  # same structure: the compiled functions are shared
    assert CascadeMPC.builds == builds
    assert not np.array_equal(first, second)  # and t_o does change the flight


def test_mpc_settings_reject_bad_values_naming_the_field():
    for field, value in [("horizon", 1), ("dt", 0.0), ("r", -1.0), ("alpha", math.nan), ("time_reading", "later"),
                         ("control_horizon", 50), ("dt", 0.055)]:
        with pytest.raises(ValueError, match=field):
            MPCSettings(**{field: value})
    with pytest.raises(ValueError, match="t_o"):
        make_controller("impc").t_o = math.inf
    with pytest.raises(ValueError, match="controller name"):
        make_controller("pid")


def test_box_qp_matches_brute_force_on_random_problems():
    import casadi as ca

    h_sym, g_sym = ca.SX.sym("h", 3, 3), ca.SX.sym("g", 3)
    lo_sym, hi_sym = ca.SX.sym("lo", 3), ca.SX.sym("hi", 3)
    solve = ca.Function("qp", [h_sym, g_sym, lo_sym, hi_sym], [box_qp(h_sym, g_sym, lo_sym, hi_sym)])
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 41)] * 3), -1).reshape(-1, 3)
    for _ in range(30):
        a = rng.normal(size=(3, 3))
        h = a @ a.T + 0.1 * np.eye(3)
        g = rng.normal(size=3) * 3
        lo = -rng.uniform(0.1, 1, 3)
        hi = rng.uniform(0.1, 1, 3)
        s = np.asarray(solve(h, g, lo, hi)).ravel()
        assert np.all(s >= lo - 1e-12) and np.all(s <= hi + 1e-12)
        candidates = lo + grid * (hi - lo)
        values = 0.5 * np.einsum("ni,ij,nj->n", candidates, h, candidates) + candidates @ g
        assert 0.5 * s @ h @ s + g @ s <= values.min() + 1e-12


def _random_cases(controller: CascadeMPC, count: int, rng: np.random.Generator):
    """Packed outer and inner inputs at random states and references along random flights."""
    pr = controller.problems
    for _ in range(count):
        scenario = Scenario.from_dict({"target": {"kind": "circle", "radius": float(rng.uniform(1, 5)),
                                                  "period": float(rng.choice([-1, 1]) * rng.uniform(5, 15)),
                                                  "altitude": float(rng.uniform(0, 2)),
                                                  "phase": float(rng.uniform(0, 6.28))}})
        controller.reset(scenario.target)
        t = float(rng.integers(0, 200)) * controller.control_dt
        x = np.zeros(12)
        x[:3] = scenario.target.position(t) + rng.normal(scale=0.5, size=3)
        x[3:6] = rng.normal(scale=0.2, size=3)
        x[6:9] = rng.normal(scale=1.0, size=3)
        x[9:12] = rng.normal(scale=0.5, size=3)
        u_prev = np.clip(P.u_hover * (1 + rng.normal(scale=0.15, size=4)), 0, P.u_max)
        force = rng.normal(scale=0.2, size=3)
        z_outer = np.zeros(pr.outer_layout.size)
        pr.outer_inputs(z_outer, t, x, u_prev, controller._outer_table, float(rng.uniform(0.5, 10)), 0.5, 1.0, force)
        held = np.array([rng.normal(scale=0.2), rng.normal(scale=0.2), rng.normal(scale=0.05) * P.u_hover])
        x_prev = x - 0.01 * np.concatenate([x[6:12], np.zeros(6)])
        z_inner = np.zeros(pr.inner_layout.size)
        pr.inner_inputs(z_inner, t, x, u_prev, x_prev, force, 1.0, controller._inner_table, held)
        yield z_outer, z_inner


def test_fast_solver_matches_ipopt_on_random_states_and_references():
    controller = make_controller("impc")
    fn = controller._functions
    pr = controller.problems
    ipopt = {name: IpoptSubProblem(getattr(pr, name)) for name in ("position", "altitude", "attitude")}
    # The fast solver from a cold start, with its flight iteration cap doubled (a warm start is
    # what keeps it low in flight); the accuracy must be the flight's: 1e-4 u_max on the inputs.
    s = controller.settings
    fast = {"position": NewtonSolver(pr.position, 2 * s.outer_iterations, True),
            "altitude": NewtonSolver(pr.altitude, 2 * s.outer_iterations, True),
            "attitude": NewtonSolver(pr.attitude, 2 * s.attitude_iterations, False)}
    rng = np.random.default_rng(7)
    compared = 0
    for z_outer, z_inner in _random_cases(controller, 50, rng):
        par, lo, hi = fn["position_setup"](z_outer)
        d_fast, _ = fast["position"].solve(par, lo, hi, np.zeros(2))
        d_ref, _ = ipopt["position"].solve(par, lo, hi, np.zeros(2))
        assert np.abs(d_fast - d_ref).max() / pr.position.scale < 1e-4 * PAPER_INPUT_SCALE
        par, lo, hi = fn["altitude_setup"](z_outer, d_ref)
        d_fast, _ = fast["altitude"].solve(par, lo, hi, np.zeros(1))
        d_ref, _ = ipopt["altitude"].solve(par, lo, hi, np.zeros(1))
        assert np.abs(d_fast - d_ref).max() < 1e-4 * P.u_max
        par, lo, hi, collective, feedforward, _ = fn["inner_setup"](z_inner)
        d_fast, _ = fast["attitude"].solve(par, lo, hi, np.zeros(3))
        d_ref, _ = ipopt["attitude"].solve(par, lo, hi, np.zeros(3))
        u_prev = z_inner[pr.inner_layout.slices["u_prev"]]
        (u_fast,) = fn["mix"](u_prev, collective, feedforward + d_fast)
        (u_ref,) = fn["mix"](u_prev, collective, feedforward + d_ref)
        assert np.abs(u_fast - u_ref).max() < 1e-4 * P.u_max
        compared += 1
    assert compared == 50
    assert sum(solver.failures for solver in ipopt.values()) == 0


def test_a_failing_solver_never_raises_and_the_log_counts_it(monkeypatch):
    controller = make_controller("impc", t_o=2.4)
    real_inner, real_outer = controller._solve_inner, controller._solve_outer
    calls = {"inner": 0, "outer": 0}

    def flaky_inner(z):
        calls["inner"] += 1
        u, d, step, force = real_inner(z)
        return (np.full_like(u, np.nan), d, step, force) if calls["inner"] % 7 == 0 else (u, d, step, force)

    def flaky_outer(z):
        calls["outer"] += 1
        decisions, step = real_outer(z)
        return (np.full_like(decisions, np.inf), step) if calls["outer"] % 5 == 0 else (decisions, step)

    monkeypatch.setattr(controller, "_solve_inner", flaky_inner)
    monkeypatch.setattr(controller, "_solve_outer", flaky_outer)
    log = run_flight(OFFSET_POINT, controller)
    assert log.solver_failures == controller.stats.failures
    assert log.solver_failures == calls["inner"] // 7 + calls["outer"] // 5
    assert np.isfinite(log.inputs).all()
    assert not log.crashed and log.reached


def test_the_same_inputs_every_time():
    a = run_flight(paper_scenario(), make_controller("impc", t_o=2.4))
    b = run_flight(paper_scenario(), make_controller("impc", t_o=2.4))
    np.testing.assert_array_equal(a.inputs, b.inputs)


def test_per_stage_time_reading_changes_the_flight_and_is_a_parameter():
    settings = dataclasses.replace(MPCSettings(), time_reading="per_stage")
    current = run_flight(None, make_controller("impc", t_o=2.4))
    per_stage = run_flight(None, make_controller("impc", t_o=2.4, settings=settings))
    assert not np.array_equal(current.inputs, per_stage.inputs)


# A climbing diagonal step toward a passing target: the roll and pitch references together drag the
# Euler yaw along; before the yaw differential was capped (MPCSettings.yaw_authority) the yaw loop
# built it up until two rotors sat at u_max, the pitch torque was gone and the vehicle tumbled.
YAW_COUPLING_STEP = {"target": {"kind": "line", "start": [-1.94, 5.17, 1.24], "velocity": [1.88, 0.69, 0.0]},
                     "mass_scale": 1.16, "wind": [-0.09, 0.24, 0.0], "duration": 8.0}


@pytest.mark.parametrize("t_o", [0.5, 2.0, 2.4, 10.0])
def test_a_large_diagonal_step_keeps_the_attitude_in_the_tilt_cone(t_o):
    settings = MPCSettings()
    log = run_flight(YAW_COUPLING_STEP, make_controller("impc", t_o=t_o))
    assert not log.crashed and log.reached
    tilt = np.hypot(log.states[:, 3], log.states[:, 4])
    assert tilt.max() < settings.max_tilt + 0.15
    u = log.inputs
    yaw_differential = np.abs(u[:, 0] - u[:, 1] + u[:, 2] - u[:, 3]) / 4
    collective = u.mean(axis=1)
    cap = settings.yaw_authority * np.minimum(collective, P.u_max - collective)
    assert (yaw_differential <= cap + P.du_max * settings.yaw_share + 1e-9).all()

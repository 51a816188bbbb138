"""Controllers: behaviour in closed loop, the IMPC term, the fast solver against IPOPT, robustness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from impc_gym.controllers import CascadeMPC, MPCSettings, lqr, make_controller, settings_from
from impc_gym.controllers.cascade.attitude_loop import STALLED_COST, InnerSolve
from impc_gym.controllers.cascade.identification import identified_response
from impc_gym.controllers.cascade.ipopt_reference import ReferenceCascadeMPC, max_input_difference
from impc_gym.controllers.cascade.problem import block_starts
from impc_gym.controllers.impc import ImpcTerm, impc_weight
from impc_gym.controllers.ipopt import IpoptSubProblem
from impc_gym.controllers.observer import Transition, initial_estimate
from impc_gym.controllers.solver import NewtonSolver
from impc_gym.core.codegen import interpreted
from impc_gym.core.plant import PAPER_INPUT_SCALE, QuadrotorParams
from impc_gym.core.scenarios import Scenario, ScenarioSampler, as_scenario, paper_scenario
from impc_gym.simulation.flight import run_flight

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
                         ("control_horizon", 50), ("dt", 0.055), ("move_blocking", "back")]:
        with pytest.raises(ValueError, match=field):
            MPCSettings(**{field: value})
    with pytest.raises(ValueError, match="t_o"):
        make_controller("impc").t_o = math.inf
    with pytest.raises(ValueError, match="controller name"):
        make_controller("pid")


@given(st.integers(2, 120), st.data())
def test_move_blocks_cover_the_horizon_from_a_one_step_first_block(horizon, data):
    control_horizon = data.draw(st.integers(1, horizon))
    front = block_starts(horizon, control_horizon, spread=False)
    spread = block_starts(horizon, control_horizon, spread=True)
    assert front == list(range(control_horizon))  # the paper's: one step per move, the last held
    assert len(spread) == control_horizon and spread[0] == 0
    assert all(b > a for a, b in zip(spread, spread[1:])) and spread[-1] < horizon
    if control_horizon > 1:
        assert spread[1] == 1  # the first move is the one held until the next solve
    lengths = np.diff([*spread, horizon])
    if control_horizon < horizon:
        assert lengths[-1] > 1  # the last move is not the only one that reaches the horizon's end alone
        assert spread[-1] >= front[-1]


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
        estimate = initial_estimate()
        estimate[0:3] = rng.normal(scale=0.2, size=3)
        if controller.settings.mass_estimate:
            estimate[3] = rng.uniform(0.8, 1.2)
        z_outer = np.zeros(pr.outer_layout.size)
        pr.outer_inputs(z_outer, t, x, u_prev, controller._outer_table, ImpcTerm(float(rng.uniform(0.5, 10)), 0.5, 1.0), estimate,
                        controller.attitude_response.as_tuple())
        held = np.array([rng.normal(scale=0.2), rng.normal(scale=0.2), rng.normal(scale=0.05) * P.u_hover])
        x_prev = x - 0.01 * np.concatenate([x[6:12], np.zeros(6)])
        z_inner = np.zeros(pr.inner_layout.size)
        pr.inner_inputs(z_inner, t, Transition(x, x_prev, u_prev), estimate, 1.0, controller._inner_table, held)
        yield z_outer, z_inner


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["damped", "paper_literal"])
def test_fast_solver_matches_ipopt_on_random_states_and_references(preset):
    controller = make_controller("impc", settings=settings_from(preset))
    pr = controller.problems
    ipopt = {name: IpoptSubProblem(getattr(pr, name)) for name in ("position", "altitude", "attitude")}
    # The fast solver from a cold start, with its flight iteration cap tripled and a tenth of its step
    # tolerance (a warm start is what keeps the count low in flight): the first moves must agree to
    # 1e-4 of the decision's range on the outer problems and 1e-4 u_max on the inputs.
    s = controller.settings
    outer = {"max_iterations": 3 * s.outer_iterations, "exact_hessian": True, "step_tol": s.step_tol / 10,
             "qp_iterations": s.qp_iterations}
    fast = {"position": NewtonSolver(pr.position, **outer), "altitude": NewtonSolver(pr.altitude, **outer),
            "attitude": NewtonSolver(pr.attitude, 2 * s.attitude_iterations, False)}
    rng = np.random.default_rng(7)
    # These solver variants are no flight's structure: CasADi's virtual machine evaluates them (the same
    # arithmetic as their compiled code) instead of a minute of compiling that no flight would reuse.
    with interpreted():
        _compare_with_ipopt(controller, fast, ipopt, rng)
    assert sum(solver.failures for solver in ipopt.values()) == 0


def _compare_with_ipopt(controller, fast: dict, ipopt: dict, rng: np.random.Generator) -> None:
    """The first moves of ``fast`` and ``ipopt`` on 30 random problems agree (the caller's comment)."""
    fn, pr = controller._functions, controller.problems
    n_pos, n_alt = pr.n_dec["position"], pr.n_dec["altitude"]
    compared = 0
    for z_outer, z_inner in _random_cases(controller, 30, rng):
        par, lo, hi = fn["position_setup"](z_outer)
        d_fast, _ = fast["position"].solve(par, lo, hi, np.zeros(n_pos))
        d_ref, _ = ipopt["position"].solve(par, lo, hi, np.zeros(n_pos))
        assert np.abs(d_fast[:2] - d_ref[:2]).max() / pr.position.scale < 1e-4 * PAPER_INPUT_SCALE
        par, lo, hi = fn["altitude_setup"](z_outer, d_ref)
        d_fast, _ = fast["altitude"].solve(par, lo, hi, np.zeros(n_alt))
        d_ref, _ = ipopt["altitude"].solve(par, lo, hi, np.zeros(n_alt))
        assert abs(d_fast[0] - d_ref[0]) < 1e-4 * P.u_max
        par, lo, hi, collective, feedforward, _ = fn["inner_setup"](z_inner)
        d_fast, _ = fast["attitude"].solve(par, lo, hi, np.zeros(3))
        d_ref, _ = ipopt["attitude"].solve(par, lo, hi, np.zeros(3))
        u_prev = z_inner[pr.inner_layout.slices["u_prev"]]
        (u_fast,) = fn["mix"](u_prev, collective, feedforward + d_fast)
        (u_ref,) = fn["mix"](u_prev, collective, feedforward + d_ref)
        assert np.abs(u_fast - u_ref).max() < 1e-4 * P.u_max
        compared += 1
    assert compared == 30


@pytest.mark.slow
def test_fast_cascade_stays_with_ipopt_along_a_random_flight():
    # From IPOPT's memory at every control step of its own flight (the catch-up of a random scenario,
    # at the tilt cone), the compiled cascade's inputs stay within 1e-4 u_max of IPOPT's: the default
    # settings' problems are well enough conditioned for the fast solver's early stops.
    scenario = ScenarioSampler().sample(np.random.default_rng(3))
    scenario = Scenario.from_dict({**scenario.to_dict(), "duration": 1.5})
    reference = ReferenceCascadeMPC()
    log = run_flight(scenario, reference)
    assert max_input_difference(make_controller("mpc"), reference, log) < 1e-4
    assert reference.ipopt_failures == 0


def test_a_failing_solver_never_raises_and_the_log_counts_it(monkeypatch):
    controller = make_controller("impc", t_o=2.4)
    real_inner, real_outer = controller._solve_inner, controller._solve_outer
    calls = {"inner": 0, "outer": 0}

    def flaky_inner(z, warm=None):
        calls["inner"] += 1
        solve = real_inner(z, warm)
        return solve._replace(u=np.full_like(solve.u, np.nan)) if calls["inner"] % 7 == 0 else solve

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
    # Two seconds on CasADi's virtual machine (identical numbers): the readings differ from the first
    # solve on, and a compile of the per-stage structure would cost more than the flights.
    settings = dataclasses.replace(MPCSettings(), time_reading="per_stage")
    short = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 2.0})
    with interpreted():
        current = run_flight(short, make_controller("impc", t_o=2.4))
        per_stage = run_flight(short, make_controller("impc", t_o=2.4, settings=settings))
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


def test_the_paper_literal_preset_is_the_landed_cascade():
    # The paper's cascade read literally (N_u = 1, no velocity weight, instant tilt, force estimate
    # only): Table II's MPC and IMPC (t_o = 1) flight times on the paper's circle as first measured.
    literal = settings_from("paper_literal")
    scenario = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 10.0})
    assert run_flight(scenario, make_controller("mpc", settings=literal)).flight_time == pytest.approx(5.67)
    assert run_flight(scenario, make_controller("impc", t_o=1.0, settings=literal)).flight_time == pytest.approx(5.52)


def test_the_identified_attitude_model_reproduces_the_inner_loops_steps():
    identification = identified_response(P, MPCSettings())
    # Second order: within 10 mrad rms over steps of 0.05-0.6 rad, several times better than first order.
    assert identification.rms < 0.01
    assert identification.rms < identification.first_order_rms / 3
    assert identification.response.gain == pytest.approx(1.0, abs=0.05)
    # The steps settle at the reference (no offset of the inner loop).
    final = identification.measured[:, -1]
    amplitudes = np.concatenate([identification.amplitudes] * 2)
    np.testing.assert_allclose(final, amplitudes, rtol=0.1)


@pytest.mark.parametrize("name", ["mpc", "impc"])
def test_free_moves_converge_on_random_scenarios(name):
    from impc_gym.core.scenarios import ScenarioSampler

    controller = make_controller(name, t_o=1.0)
    assert controller.settings.control_horizon > 1
    rng = np.random.default_rng(2024)
    for _ in range(8):
        log = run_flight(ScenarioSampler().sample(rng), controller)
        assert not log.crashed and log.reached
        assert log.metrics["settling_time"] is not None  # converged: within 1 cm to the end


CIRCLE_7MS = {"target": {"kind": "circle", "radius": 7.0, "period": 2 * math.pi, "altitude": 1.0}}


@pytest.mark.parametrize("target, mass_scale, wind", [
    (paper_scenario().target.to_dict(), 1.0, [0.0, 0.0, 0.0]),
    (paper_scenario().target.to_dict(), 0.8, [0.3, 0.0, 0.0]),
    (CIRCLE_7MS["target"], 1.2, [0.0, -0.3, 0.0]),
    (CIRCLE_7MS["target"], 0.8, [0.21, 0.21, 0.0]),
    (CIRCLE_7MS["target"], 1.2, [0.0, 0.0, 0.0]),
])
def test_offset_free_tracking_of_fast_circles_under_mass_and_wind_mismatch(target, mass_scale, wind):
    scenario = {"target": target, "mass_scale": mass_scale, "wind": wind, "duration": 10.0}
    controller = make_controller("mpc")
    log = run_flight(scenario, controller)
    last = log.times >= 8.0
    error = np.linalg.norm(log.states[last, :3] - log.targets[last], axis=1)
    assert not log.crashed
    assert error.max() <= 0.003  # steady error at most 3 mm: the 1-cm metric measures arrival
    assert controller.mass_scale_estimate == pytest.approx(mass_scale, rel=0.02)
    np.testing.assert_allclose(controller.force_estimate[:2], wind[:2], atol=0.03)


# A manoeuvring target whose trajectory is known (the pursuit sampler's scenario 151 of random:200, seed
# 2026, as its trajectory twin): 2.8 m off at 2.3 m/s, its acceleration jumping by 0.18 m/s^2 at 0.084 s.
EARLY_JUMP = {"target": {"kind": "manoeuvre", "start": [1.705558776364618, 2.2049410088020176, 1.933177355095049],
                         "velocity": [2.080684582273044, -1.0744819059324964], "jump_rate": 0.28879779418481555,
                         "max_accel": 1.0558618648842233, "max_speed": 7.0, "seed": 7112677132320786352, "horizon": 12.0},
              "mass_scale": 0.9141068647548785, "wind": [0.28865359314578215, -0.17840434426698468, 0.0], "duration": 3.0}


def test_a_known_acceleration_jump_does_not_tumble_the_cascade():
    # The jump steps the reference tilt, whose second difference made the attitude feed-forward an
    # impulse of several times the rotors' range: its kick, and the warm start relative to it, drove
    # the pitch rate up until the attitude solver stalled where its Euler-angle model is singular,
    # the inputs repeated and the vehicle tumbled 0.26 s in.
    target = as_scenario(EARLY_JUMP).target
    assert 0 < target.jumps()[0][0] < 0.1
    controller = make_controller("mpc")
    log = run_flight(EARLY_JUMP, controller)
    assert not log.crashed and log.reached
    assert np.abs(log.states[:, 3:5]).max() < controller.settings.max_tilt + 0.2


def test_the_lqr_follows_a_known_acceleration_jump_without_a_torque_impulse(monkeypatch):
    # The LQR's torque feed-forward differentiates the reference tilt as the cascade's does; at a jump
    # of a known target's acceleration the tilt steps and the feed-forward would be an impulse. With
    # it gated off, the rotors' largest change around the jump is well below the ungated one's.
    def largest_change_at_the_jump():
        log = run_flight(EARLY_JUMP, make_controller("lqr"))
        steps = np.abs(np.diff(np.asarray(log.inputs), axis=0)).max(axis=1)
        return steps[5:12].max()  # control steps 0.05-0.12 s, around the jump at 0.084 s

    gated = largest_change_at_the_jump()
    monkeypatch.setattr(lqr, "ACCELERATION_JUMP", np.inf)
    assert gated < 0.6 * largest_change_at_the_jump()


def test_a_hover_needs_no_restart_and_holds():
    controller = make_controller("mpc")
    log = run_flight({"target": {"kind": "point", "position": [0.0, 0.0, 0.0]}, "duration": 2.0}, controller)
    assert controller.stats.restarts == 0 and controller.stats.failures == 0
    assert np.abs(log.states[:, 0:3]).max() < 1e-3


def test_a_stalled_attitude_solve_is_solved_again_and_the_cheapest_start_kept(monkeypatch):
    # A stall (a cost no prediction within half a turn of the reference reaches) is solved again from
    # the feed-forward and each corner of the box; a sane solve is applied as it is.
    controller = make_controller("mpc")
    lo, hi = -np.ones(3), np.ones(3)

    def solve(z, warm=None):
        decisions = np.full(3, 0.5) if warm is None else np.asarray(warm, float)
        cost = 10 * STALLED_COST if warm is None else 1.0 + float(np.sum((decisions - np.array([1.0, -1.0, 1.0])) ** 2))
        return InnerSolve(np.zeros(4), decisions, 0.0, np.zeros(4), cost, lo, hi)

    monkeypatch.setattr(controller, "_solve_inner", solve)
    best = controller._safeguarded_solve(np.zeros(1))
    np.testing.assert_array_equal(best.decisions, [1.0, -1.0, 1.0])
    assert best.cost == 1.0 and controller.stats.restarts == 1
    monkeypatch.setattr(controller, "_solve_inner", lambda z, warm=None: solve(z, np.zeros(3)))
    assert controller._safeguarded_solve(np.zeros(1)).cost < STALLED_COST and controller.stats.restarts == 1


RUNTIME_CHANGES = st.fixed_dictionaries({
    "q": st.floats(0.1, 10.0), "p": st.floats(0.1, 10.0), "r": st.floats(1e-3, 1.0),
    "velocity_weight": st.floats(1e-3, 1.0), "attitude_r": st.floats(1e-3, 1.0), "yaw_weight": st.floats(0.1, 3.0),
    "outer_iterations": st.integers(1, 50)})


@given(changes=RUNTIME_CHANGES)
def test_weights_tilt_cone_and_iteration_cap_are_not_part_of_the_structure(changes):
    base = settings_from("damped")
    assert dataclasses.replace(base, **changes).structure == base.structure


def test_every_tuned_cascade_preset_reuses_the_library_of_its_structure():
    # tuned_impc flies tuned's structure; the tuned cascade and LQR differ from damped in their
    # weights (run-time inputs) and their tilt cones only, which are compiled in.
    assert settings_from("tuned_impc").structure == settings_from("tuned").structure
    for name in ("tuned", "tuned_lqr"):
        tuned = settings_from(name)
        assert dataclasses.replace(settings_from("damped"), max_tilt=tuned.max_tilt).structure == tuned.structure


UNSEEN_LEMNISCATE = {"target": {"kind": "lemniscate", "radius": 2.527, "period": 10.931, "altitude": 2.433,
                                 "center": [-0.411, -0.949], "phase": 3.902}, "start": [0.153, 0.259, 0.0],
                     "mass_scale": 1.017, "wind": [-0.044, 0.481, 0.0], "duration": 10.0, "tolerance": 0.01}
"""A scenario drawn apart from every seed stream of the package, on which the tuned LQR chosen with a
300-flight validation tumbled within 0.3 s (crash declared at 1.64 s)."""


def test_the_tuned_lqr_reaches_an_unseen_lemniscate_its_less_validated_choice_crashed_on():
    log = run_flight(UNSEEN_LEMNISCATE, make_controller("lqr", settings=settings_from("tuned_lqr")))
    assert not log.crashed and log.reached


def test_runtime_weights_reach_the_compiled_steps():
    scenario = as_scenario({**paper_scenario().to_dict(), "duration": 1.5})
    base = run_flight(scenario, make_controller("mpc", settings=settings_from("damped"))).inputs
    builds = CascadeMPC.builds
    for change in ({"attitude_r": 0.5}, {"r": 0.2}, {"yaw_weight": 3.0}, {"q": 4.0}, {"outer_iterations": 1}):
        other = run_flight(scenario, make_controller("mpc", settings=settings_from("damped", **change))).inputs
        assert not np.array_equal(base, other), change
    assert CascadeMPC.builds == builds  # one structure, no new step built


def test_spread_move_blocking_equals_the_root_finder():
    import scipy.optimize

    def reference(horizon, control_horizon):
        if control_horizon in (1, horizon):
            return list(range(control_horizon))
        ratio = scipy.optimize.brentq(lambda r: sum(r**j for j in range(control_horizon)) - horizon, 1.0 + 1e-12,
                                      float(horizon))
        ends = np.cumsum([ratio**j for j in range(control_horizon)])
        starts = [0]
        for j in range(1, control_horizon):
            starts.append(min(max(int(math.floor(ends[j - 1] + 1e-9)), starts[-1] + 1), horizon - (control_horizon - j)))
        return starts

    for horizon in range(2, 81):
        for control_horizon in range(1, min(horizon, 20) + 1):
            assert block_starts(horizon, control_horizon, True) == reference(horizon, control_horizon)


@given(gain=st.floats(0.01, 50.0), damping=st.floats(0.0, 5.0), dt=st.floats(1e-3, 0.2))
def test_lqr_zero_order_hold_equals_scipy_signal(gain, damping, dt):
    import scipy.linalg
    import scipy.signal

    a = np.array([[0.0, 1.0], [0.0, -damping]])
    b = np.array([[0.0], [gain]])
    ad, bd, *_ = scipy.signal.cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), dt)
    p = scipy.linalg.solve_discrete_are(ad, bd, np.diag([1.0, 0.1]), np.array([[0.05]]))
    expected = np.linalg.solve(0.05 + bd.T @ p @ bd, bd.T @ p @ ad)
    assert np.array_equal(lqr.double_integrator_lqr(gain, damping, 1.0, 0.05, dt, 0.1), expected)

"""The full-state NMPC and its IMPC: the real-time iteration against IPOPT on the same problem, bounds
and rate limits, the IMPC term, closed-loop flights."""

from __future__ import annotations

import dataclasses

import casadi as ca
import daqp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from impc_gym.controllers import NMPC, NMPCSettings, make_controller, nmpc_settings_from
from impc_gym.controllers.impc import ImpcTerm
from impc_gym.controllers.nmpc.controller import condensed_gauss_newton_model
from impc_gym.controllers.nmpc.ipopt_reference import ReferenceNMPC
from impc_gym.controllers.nmpc.problem import NMPCProblem
from impc_gym.controllers.observer import Transition, initial_estimate
from impc_gym.core.plant import PAPER_INPUT_SCALE, QuadrotorParams
from impc_gym.core.scenarios import Scenario, paper_scenario
from impc_gym.simulation.flight import run_flight

P = QuadrotorParams()
UNIT = P.u_max / PAPER_INPUT_SCALE
"""One normalised input unit: the NMPC's plans are in these units, ``u_max`` is 5 of them."""


@pytest.fixture(scope="module")
def reference() -> ReferenceNMPC:
    return ReferenceNMPC(settings=NMPCSettings(q_i=1.0, t_o=2.0))


@pytest.fixture(scope="module")
def flight():
    """A flight of the NMPC's IMPC on the paper circle: where the random states are drawn around."""
    return run_flight(Scenario.from_dict({**paper_scenario().to_dict(), "duration": 4.0}),
                      make_controller("nmpc-impc", t_o=2.0))


def _random_problem(rng, controller, flight) -> tuple[np.ndarray, np.ndarray]:
    """A packed problem input at a random state of ``flight``, perturbed (5 cm, 0.05 rad, 0.2 m/s,
    0.2 rad/s), with that step's previous input, and the plan that holds it (the warm start). Far
    from any flight (1 m, 0.3 rad off) the problem has several local minima, and IPOPT and the
    iterations may each end in another."""
    i = int(rng.integers(1, len(flight.inputs)))
    t = float(flight.control_times[i])
    x = flight.states[i] + np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.05, 0.05, 3),
                                           rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.2, 3)])
    u_prev = flight.inputs[i - 1]
    z = np.zeros(controller.problem.layout.size)
    controller.problem.write_inputs(z, t, Transition(x, x, u_prev), initial_estimate(), 0.0,
                                    controller.problem.table(paper_scenario().target), ImpcTerm(2.0, 0.5, 1.0))
    return z, np.tile(u_prev / UNIT, controller.settings.horizon)


@pytest.fixture(scope="module")
def converged() -> NMPC:
    """The real-time iteration's model and QP iterated to convergence (steps below 1e-7 units)."""
    return NMPC(settings=NMPCSettings(q_i=1.0, t_o=2.0, iterations=50, step_tol=1e-7))


def test_the_condensed_model_is_the_residuals_gauss_newton_model(flight):
    """The stage-by-stage Hessian and gradient equal ``J'J`` and ``J'r`` of the whole problem's residuals
    differentiated by CasADi, at random states, with inputs randomly off the hover plan."""
    controller = NMPC(settings=NMPCSettings(q_i=1.0, t_o=2.0))
    residual = controller.problem.problem.residual
    d, par = ca.MX.sym("d", residual.size1_in(0)), ca.MX.sym("p", residual.size1_in(1))
    jacobian = ca.Function("jacobian", [d, par], [ca.jacobian(residual(d, par), d), residual(d, par)])
    model = condensed_gauss_newton_model(controller.problem)
    rng = np.random.default_rng(3)
    for _ in range(4):
        z, warm = _random_problem(rng, controller, flight)
        parameter = controller._setup()(z)[0]
        inputs = np.clip(warm + rng.uniform(-0.5, 0.5, warm.size), 0.0, PAPER_INPUT_SCALE)
        jac, res = (np.asarray(v) for v in jacobian(inputs, parameter))
        hess, grad = (np.asarray(v) for v in model(inputs, parameter))
        assert np.isfinite(jac).all() and np.isfinite(res).all()
        np.testing.assert_allclose(hess, jac.T @ jac, rtol=0, atol=1e-12 * np.abs(hess).max())
        np.testing.assert_allclose(grad.ravel(), jac.T @ res.ravel(), rtol=0, atol=1e-12 * np.abs(grad).max())


def test_converged_iterations_find_ipopts_solution_on_random_states(reference, flight, converged):
    """The real-time iteration's Gauss-Newton model and QP, iterated to convergence, reach the same
    KKT point as IPOPT on the same problem from the same start: every planned input within 1e-4 u_max
    (IPOPT stops at tolerance 1e-12, the iterations at steps below 1e-7 units)."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        z, warm = _random_problem(rng, converged, flight)
        plan, _ = converged._solve(z, warm)
        expected, _ = reference._solve(z, warm)
        assert np.abs(plan - expected).max() * UNIT <= 1e-4 * P.u_max


@pytest.mark.slow
def test_the_fast_path_from_the_solution_of_a_moment_before_tracks_ipopt(reference, flight, converged):
    """In flight each iteration starts from the previous step's solution: started from IPOPT's solution
    of the same state 0.01 s earlier in the target's time (the target has moved 6 cm), one iteration's
    first input, and the default's (more iterations while the steps are large), are within 0.2 % of
    u_max of IPOPT's converged one: a Gauss-Newton step contracts the warm start's distance to the
    optimum, it does not remove it, and what is left is caught up in the next steps (the closed loops'
    flight times are compared in ``benchmarks/bench_nmpc.py``). At the optimum itself the iteration stays
    put (1e-4 u_max). Compared only where the iterations, converged, reach IPOPT's KKT point: at some
    perturbed states the problem has another minimum near the start, where IPOPT and the converged
    iterations end far apart (the comparison would then be of local minima) and IPOPT spends its
    whole iteration budget; the five states drawn here are states where they agree (asserted)."""
    one = NMPC(settings=NMPCSettings(q_i=1.0, t_o=2.0, iterations=1))
    default = NMPC(settings=NMPCSettings(q_i=1.0, t_o=2.0))
    rng = np.random.default_rng(4)
    sl = one.problem.layout.slices
    for _ in range(5):
        z, warm = _random_problem(rng, one, flight)
        before = z.copy()
        target = paper_scenario().target
        one.problem.write_inputs(before, float(z[sl["t"]][0]) - 0.01, Transition(z[sl["x"]], z[sl["x"]], z[sl["u_prev"]]),
                                 initial_estimate(), 0.0, one.problem.table(target), ImpcTerm(2.0, 0.5, 1.0))
        start, _ = reference._solve(before, warm)
        expected, _ = reference._solve(z, start)
        assert np.abs(converged._solve(z, start)[0] - expected).max() * UNIT <= 1e-4 * P.u_max  # one KKT point
        for controller in (one, default):
            plan, _ = controller._solve(z, start)
            assert np.abs(plan[:4] - expected[:4]).max() * UNIT <= 0.002 * P.u_max
        at_optimum, _ = one._solve(z, expected)
        assert np.abs(at_optimum - expected).max() * UNIT <= 1e-4 * P.u_max


def test_daqp_and_the_projects_active_set_method_fly_the_same_flight():
    """Both QP solvers solve each iteration's box QP exactly, so the closed loops agree to rounding
    (DAQP stops at its tolerances, the project's method at its own): the paper circle's IMPC flight,
    whose first steps change dozens of bounds per QP, within 1e-9 u_max and first crossed at the same
    time; neither leaves a QP unsolved."""
    scenario = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 3.0})
    logs, controllers = {}, {}
    for solver in ("daqp", "active_set"):
        controllers[solver] = make_controller("nmpc-impc", t_o=2.4, settings=NMPCSettings(q_i=1.0, qp_solver=solver))
        logs[solver] = run_flight(scenario, controllers[solver])
    assert np.abs(logs["daqp"].inputs - logs["active_set"].inputs).max() <= 1e-9 * P.u_max
    assert logs["daqp"].flight_time == logs["active_set"].flight_time is not None
    assert controllers["daqp"].stats.unconverged == controllers["active_set"].stats.unconverged == 0
    assert controllers["daqp"].qp_fallbacks == 0


def test_a_qp_daqp_leaves_unsolved_is_solved_by_the_projects_method_and_counted(monkeypatch):
    """DAQP reporting a failure (exit flag below 1) on every QP: each is solved by the project's
    active-set method instead, counted, and the flight is the active-set flight."""
    scenario = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 0.3})
    expected = run_flight(scenario, make_controller("nmpc", settings=NMPCSettings(qp_solver="active_set")))
    solve = daqp.solve
    monkeypatch.setattr(daqp, "solve", lambda *args, **kwargs: (*solve(*args, **kwargs)[:2], -4, {}))
    controller = make_controller("nmpc")
    log = run_flight(scenario, controller)
    assert controller.qp_fallbacks >= controller.stats.steps == len(log.inputs)
    np.testing.assert_array_equal(log.inputs, expected.inputs)
    assert log.solver_failures == 0


def test_an_unknown_qp_solver_is_refused():
    with pytest.raises(ValueError, match="NMPCSettings.qp_solver"):
        NMPCSettings(qp_solver="osqp")


def test_bounds_and_rate_limits_hold_in_a_hard_flight():
    controller = make_controller("nmpc")
    log = run_flight(None, controller)
    inputs = np.vstack([P.hover_input(), log.inputs])
    assert inputs.min() >= 0 and inputs.max() <= P.u_max * (1 + 1e-12)
    assert np.abs(np.diff(inputs, axis=0)).max() <= P.du_max * (1 + 1e-9)
    assert controller.plan.min() >= -1e-9 and controller.plan.max() <= P.u_max * (1 + 1e-9)
    assert log.solver_failures == 0


def test_the_nmpc_reaches_the_paper_circle_by_2_4_s_and_stays():
    log = run_flight(paper_scenario(), make_controller("nmpc"))
    assert not log.crashed
    assert log.flight_time <= 2.4
    assert log.metrics["settling_time"] <= log.flight_time + 0.1


def test_impc_with_zero_q_i_or_alpha_applies_exactly_the_nmpc_inputs():
    scenario = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 2.0})
    nmpc = run_flight(scenario, make_controller("nmpc"))
    for changes in ({"q_i": 0.0, "t_o": 7.0}, {"q_i": 3.0, "alpha": 0.0}):
        other = run_flight(scenario, NMPC(settings=NMPCSettings(**changes)))
        np.testing.assert_array_equal(nmpc.inputs, other.inputs)


def test_t_o_is_a_run_time_parameter_and_changes_the_flight():
    controller = make_controller("nmpc-impc", t_o=1.0)
    scenario = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 2.0})
    first = run_flight(scenario, controller)
    builds = NMPC.builds
    controller.t_o = 5.0
    second = run_flight(scenario, controller)
    assert NMPC.builds == builds
    assert controller.t_o == 5.0 and second.t_o == 5.0
    assert np.abs(first.inputs - second.inputs).max() > 1e-3 * P.u_max


RUNTIME_CHANGES = st.fixed_dictionaries({
    "q": st.floats(0.1, 10.0), "velocity_weight": st.floats(1e-3, 1.0), "p": st.floats(0.1, 10.0),
    "yaw_weight": st.floats(0.1, 3.0), "tilt_weight": st.floats(1e-3, 1.0), "r": st.floats(1e-4, 1.0),
    "input_change_weight": st.floats(0.0, 1.0), "max_tilt": st.floats(0.05, 1.4)})


@given(changes=RUNTIME_CHANGES)
def test_weights_and_tilt_cone_are_not_part_of_the_structure(changes):
    assert dataclasses.replace(NMPCSettings(), **changes).structure == NMPCSettings().structure


def test_every_tuned_nmpc_preset_flies_the_library_of_the_default():
    assert {nmpc_settings_from(name).structure for name in ("default", "tuned", "tuned_impc")} == {
        NMPCSettings().structure}


def test_runtime_weights_and_cone_reach_the_compiled_step():
    scenario = Scenario.from_dict({**paper_scenario().to_dict(), "duration": 1.5})
    base = run_flight(scenario, make_controller("nmpc")).inputs
    builds = NMPC.builds
    for change in ({"q": 3.0}, {"velocity_weight": 0.5}, {"p": 5.0}, {"yaw_weight": 3.0}, {"tilt_weight": 1.0},
                   {"r": 0.1}, {"input_change_weight": 1.0}, {"max_tilt": 0.3}):
        other = run_flight(scenario, make_controller("nmpc", settings=NMPCSettings(**change))).inputs
        assert not np.array_equal(base, other), change
    assert NMPC.builds == builds  # one structure, no new step built


@settings(max_examples=50, deadline=None)
@given(max_tilt=st.floats(0.05, 1.4), roll=st.floats(-1.5, 1.5), pitch=st.floats(-1.5, 1.5),
       rates=st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12))
def test_the_written_out_cone_jacobian_rounds_as_casadis_of_a_compiled_in_cone(max_tilt, roll, pitch, rates):
    # The run-time cone's hand-written row against CasADi's derivative with the cone a constant, to the bit.
    x, weights, reference = ca.SX.sym("x", 12), ca.SX.sym("w", 9), ca.SX.sym("ref", 9)
    cone, inverse_unit = ca.SX.sym("max_tilt"), ca.SX.sym("inverse_unit")
    written = ca.Function("written", [x, weights, reference, cone, inverse_unit],
                          [NMPCProblem.tracked_jacobian(x, weights, reference, cone, inverse_unit)])
    constant = ca.Function("constant", [x, weights, reference], [
        ca.jacobian(NMPCProblem.tracked_residuals(x, weights, reference, max_tilt), x)])
    state = np.array(rates)
    state[3:5] = roll, pitch
    args = state, np.linspace(0.1, 2.0, 9), np.zeros(9)
    ours = written(*args, max_tilt, NMPCProblem.inverse_unit(max_tilt))
    assert ours.sparsity() == constant(*args).sparsity()
    np.testing.assert_array_equal(ours.full(), constant(*args).full())


def test_mass_and_wind_mismatch_are_tracked_offset_free():
    scenario = {"target": {"kind": "circle", "radius": 2.0, "period": 8.0, "altitude": 1.0}, "duration": 8.0,
                "mass_scale": 1.2, "wind": [0.3, -0.2, 0.0]}
    log = run_flight(scenario, make_controller("nmpc"))
    last = log.times >= 6.0
    assert not log.crashed
    assert np.abs(log.states[last, :3] - log.targets[last]).max() < 0.005


@settings(max_examples=30, deadline=None)
@given(field=st.sampled_from(["q", "r", "velocity_weight", "input_change_weight", "dt", "alpha"]),
       value=st.one_of(st.floats(max_value=-1e-3), st.just(float("nan")), st.just(float("inf"))))
def test_settings_out_of_range_raise_an_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"NMPCSettings.{field}"):
        NMPCSettings(**{field: value})


def test_a_rate_limit_the_box_would_not_imply_is_refused():
    with pytest.raises(ValueError, match="rate limit"):
        NMPC(params=dataclasses.replace(P, rate_limit=0.5))


def test_the_env_flies_the_nmpcs_impc_with_controller_nmpc():
    import gymnasium as gym

    import impc_gym  # noqa: F401  (registers the envs)

    env = gym.make("impc_gym/FlightTime-v0", controller="nmpc", controller_settings={"alpha": 0.7})
    scenario = {"target": {"kind": "point", "position": [1.0, 0.0, 0.5]}, "duration": 4.0}
    env.reset(options={"scenario": scenario})
    assert isinstance(env.unwrapped.controller, NMPC)
    assert env.unwrapped.controller.settings.alpha == 0.7
    _, reward, terminated, _, info = env.step(np.array([2.0], dtype=np.float32))
    assert terminated and info["t_o"] == 2.0 and -4.0 < reward < 0.0
    with pytest.raises(ValueError, match="controller must be one of"):
        gym.make("impc_gym/FlightTime-v0", controller="lqr")
    with pytest.raises(ValueError, match="NMPCSettings fields"):
        gym.make("impc_gym/FlightTime-v0", controller="nmpc", controller_settings={"control_horizon": 3})

"""The quadrotor plant: physics sanity, the two evaluation paths, the compiled integrator, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import numpy_rk4, rotor_inputs
from hypothesis import given, settings
from hypothesis import strategies as st

from impc_gym.core.plant import (
    Plant,
    QuadrotorParams,
    casadi_dynamics,
    state_derivative_numpy,
    torque_for_euler_motion,
)

P = QuadrotorParams()
G = P.g
M = P.mass
A = P.linear_drag[0]


def rollout(plant: Plant, x0, u, calls: int) -> np.ndarray:
    """States at every plant step, the initial one included: shape ``(calls * substeps + 1, 12)``."""
    states = [np.asarray(x0, float)]
    x = states[0]
    for _ in range(calls):
        block = plant.advance(x, u)
        states.extend(block)
        x = block[-1]
    return np.array(states)


def times_of(plant: Plant, n_states: int) -> np.ndarray:
    return plant.dt * np.arange(n_states)


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant(P, dt=0.01, substeps=5)


def test_hover_holds_position_and_attitude(plant):
    x0 = np.zeros(12)
    x0[:6] = [1.0, -2.0, 3.0, 0.0, 0.0, 0.4]  # any position, level, any yaw
    states = rollout(plant, x0, P.hover_input(), calls=100)  # 5 s
    assert states.shape == (501, 12)
    np.testing.assert_allclose(states, np.tile(x0, (501, 1)), rtol=0, atol=1e-9)


def test_zero_input_falls_at_g_without_drag():
    params = P.replace(linear_drag=(0.0, 0.0, 0.0))
    plant = Plant(params, dt=0.01, substeps=5)
    states = rollout(plant, np.zeros(12), np.zeros(4), calls=10)  # 0.5 s
    t = times_of(plant, len(states))
    np.testing.assert_allclose(states[:, 2], -G * t**2 / 2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(states[:, 8], -G * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(states[:, [0, 1, 3, 4, 5, 6, 7, 9, 10, 11]], 0.0, atol=0)


def test_zero_input_falls_with_linear_drag_exactly(plant):
    states = rollout(plant, np.zeros(12), np.zeros(4), calls=40)  # 2 s
    t = times_of(plant, len(states))
    tau = M / A
    z_exact = -(G * M / A) * (t - tau * (1 - np.exp(-t / tau)))
    vz_exact = -(G * M / A) * (1 - np.exp(-t / tau))
    np.testing.assert_allclose(states[:, 2], z_exact, rtol=0, atol=1e-6)
    np.testing.assert_allclose(states[:, 8], vz_exact, rtol=0, atol=1e-6)
    # For small t the fall is the drag-free one: z = -g t^2 / 2 (1 - A t / (3 m) + O(t^2)).
    early = (t > 0) & (t <= 0.05)
    ratio = states[early, 2] / (-G * t[early] ** 2 / 2)
    np.testing.assert_allclose(ratio, 1 - A * t[early] / (3 * M), rtol=0, atol=1e-3)
    assert np.all(np.abs(ratio - 1) < 0.01)


def test_thrust_step_accelerates_at_one_fifth_g(plant):
    u = 1.2 * P.hover_input()
    xdot = state_derivative_numpy(np.zeros(12), u, P)
    assert xdot[8] == pytest.approx(0.2 * G, rel=1e-12)
    np.testing.assert_allclose(np.delete(xdot, 8), 0.0, atol=1e-15)
    # Through the compiled plant: with drag, vz(t) = (F / A)(1 - exp(-A t / m)), F = 0.2 m g.
    states = rollout(plant, np.zeros(12), u, calls=4)
    t = times_of(plant, len(states))
    np.testing.assert_allclose(states[:, 8], 0.2 * M * G / A * (1 - np.exp(-A * t / M)), rtol=0, atol=1e-9)
    assert states[1, 8] / plant.dt == pytest.approx(0.2 * G, rel=1e-2)


def test_roll_torque_rolls_positive_then_moves_toward_minus_y(plant):
    d = 0.02 * P.u_hover
    u = P.hover_input() + np.array([0.0, -d, 0.0, d])  # u4 > u2, same total thrust
    states = rollout(plant, np.zeros(12), u, calls=6)  # 0.3 s
    phi, y, x = states[:, 3], states[:, 1], states[:, 0]
    assert np.all(np.diff(phi) > 0)
    assert 0 < phi[-1] < 1.0
    assert y[-1] < -1e-3
    assert np.all(np.diff(states[1:, 7]) < 0)  # vy keeps decreasing
    np.testing.assert_allclose(x, 0.0, atol=1e-12)
    np.testing.assert_allclose(states[:, 4], 0.0, atol=1e-12)


def test_pitch_torque_pitches_positive_then_moves_toward_plus_x(plant):
    d = 0.02 * P.u_hover
    u = P.hover_input() + np.array([-d, 0.0, d, 0.0])  # u3 > u1, same total thrust
    states = rollout(plant, np.zeros(12), u, calls=6)
    theta, x, y = states[:, 4], states[:, 0], states[:, 1]
    assert np.all(np.diff(theta) > 0)
    assert 0 < theta[-1] < 1.0
    assert x[-1] > 1e-3
    assert np.all(np.diff(states[1:, 6]) > 0)
    np.testing.assert_allclose(y, 0.0, atol=1e-12)
    np.testing.assert_allclose(states[:, 3], 0.0, atol=1e-12)


def test_drag_decays_horizontal_velocity_under_hover(plant):
    x0 = np.zeros(12)
    x0[6:8] = [1.5, -0.7]
    states = rollout(plant, x0, P.hover_input(), calls=100)
    t = times_of(plant, len(states))
    decay = np.exp(-A * t / M)
    np.testing.assert_allclose(states[:, 6], 1.5 * decay, rtol=0, atol=1e-9)
    np.testing.assert_allclose(states[:, 7], -0.7 * decay, rtol=0, atol=1e-9)
    np.testing.assert_allclose(states[:, 0], 1.5 * (M / A) * (1 - decay), rtol=0, atol=1e-9)
    np.testing.assert_allclose(states[:, 2], 0.0, atol=1e-9)


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    x = np.empty((n, 12))
    x[:, 0:3] = rng.uniform(-10, 10, (n, 3))
    x[:, 3:6] = rng.uniform(-1.2, 1.2, (n, 3))
    x[:, 6:9] = rng.uniform(-5, 5, (n, 3))
    x[:, 9:12] = rng.uniform(-3, 3, (n, 3))
    return x


def test_casadi_and_numpy_dynamics_agree():
    rng = np.random.default_rng(0)
    n = 200
    x = random_states(rng, n)
    u = rng.uniform(0, P.u_max, (n, 4))
    f = casadi_dynamics(P)
    for mass_scale, wind in [(1.0, (0.0, 0.0, 0.0)), (1.37, (0.3, -1.2, 0.8))]:
        batch = state_derivative_numpy(x, u, P, mass_scale, wind)
        assert batch.shape == (n, 12)
        for i in range(n):
            expected = np.asarray(f(x[i], u[i], mass_scale, wind)).ravel()
            np.testing.assert_allclose(batch[i], expected, rtol=1e-9, atol=1e-9)
            # the batched path gives the same row as a single evaluation
            np.testing.assert_allclose(state_derivative_numpy(x[i], u[i], P, mass_scale, wind), batch[i],
                                       rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 5])
def test_compiled_plant_matches_numpy_rk4(substeps):
    rng = np.random.default_rng(substeps)
    mass_scale, wind = 0.85, (0.2, -0.1, 0.05)
    plant = Plant(P, dt=0.01, substeps=substeps, mass_scale=mass_scale, wind=wind)
    for x in random_states(rng, 25):
        u = rng.uniform(0, P.u_max, 4)
        got = plant.advance(x, u)
        assert got.shape == (substeps, 12)
        want = numpy_rk4(x, u, P, 0.01, substeps, mass_scale, wind)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_advance_does_not_alias_its_outputs(plant):
    a = plant.advance(np.zeros(12), P.hover_input())
    b = plant.advance(np.ones(12) * 0.1, P.hover_input())
    assert not np.shares_memory(a, b)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)


@pytest.mark.parametrize("mass_scale", [0.5, 1.0, 2.0])
def test_mass_scale_and_wind_follow_f_over_m(mass_scale):
    wind = np.array([0.4, -0.3, 0.2])
    m_true = M * mass_scale
    u = P.hover_input()  # thrust m g of the *nominal* mass
    xdot = state_derivative_numpy(np.zeros(12), u, P, mass_scale, wind)
    expected = np.array([wind[0] / m_true, wind[1] / m_true, (M * G + wind[2]) / m_true - G])
    np.testing.assert_allclose(xdot[6:9], expected, rtol=1e-12, atol=1e-14)
    # The compiled plant sees the same force balance, with drag: v(t) = (F / A)(1 - exp(-A t / m_true)).
    plant = Plant(P, dt=0.01, substeps=5, mass_scale=mass_scale, wind=wind)
    states = rollout(plant, np.zeros(12), u, calls=20)
    t = times_of(plant, len(states))
    force = np.array([wind[0], wind[1], M * G + wind[2] - m_true * G])
    v_exact = (force / A)[None, :] * (1 - np.exp(-A * t / m_true))[:, None]
    np.testing.assert_allclose(states[:, 6:9], v_exact, rtol=0, atol=1e-9)


def test_plant_wind_and_mass_scale_can_be_changed_after_construction():
    plant = Plant(P, dt=0.01, substeps=1)
    plant.mass_scale = 2.0
    plant.wind = np.array([1.0, 0.0, 0.0])
    got = plant.advance(np.zeros(12), P.hover_input())[0]
    want = numpy_rk4(np.zeros(12), P.hover_input(), P, 0.01, 1, 2.0, (1.0, 0.0, 0.0))[0]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------- parameters and validation

POSITIVE_FIELDS = ["g", "mass", "arm_length", "thrust_coeff", "drag_coeff"]
bad_positive = st.one_of(
    st.floats(max_value=0.0, allow_nan=False),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)


@settings(max_examples=40, deadline=None)
@given(field=st.sampled_from(POSITIVE_FIELDS), value=bad_positive)
def test_params_reject_non_positive_scalars(field, value):
    with pytest.raises(ValueError, match=rf"QuadrotorParams\.{field}\b"):
        QuadrotorParams(**{field: value})


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"inertia": (1e-3, 1e-3)}, "inertia"),
        ({"inertia": (1e-3, 0.0, 1e-3)}, "inertia"),
        ({"inertia": (1e-3, math.nan, 1e-3)}, "inertia"),
        ({"linear_drag": (0.1, 0.1, 0.1, 0.1)}, "linear_drag"),
        ({"linear_drag": (0.1, -0.1, 0.1)}, "linear_drag"),
        ({"linear_drag": (0.1, math.inf, 0.1)}, "linear_drag"),
        ({"thrust_to_weight": 1.0}, "thrust_to_weight"),
        ({"thrust_to_weight": math.nan}, "thrust_to_weight"),
        ({"rate_limit": 0.0}, "rate_limit"),
        ({"rate_limit": 5.5}, "rate_limit"),
        ({"rate_limit": math.inf}, "rate_limit"),
    ],
)
def test_params_validation_names_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"QuadrotorParams\.{field}\b"):
        QuadrotorParams(**changes)


def test_zero_linear_drag_is_allowed():
    assert QuadrotorParams(linear_drag=(0.0, 0.0, 0.0)).linear_drag == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("kwargs", "field"), [({"dt": 0.0}, "dt"), ({"dt": 0.02}, "dt"), ({"dt": math.nan}, "dt"),
                                               ({"substeps": 0}, "substeps"), ({"substeps": 2.5}, "substeps")])
def test_plant_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"Plant\.{field}\b"):
        Plant(P, **kwargs)


def test_hover_input_matches_the_paper():
    # The paper (after Luukkonen) hovers at 620.6 rad/s per rotor.
    assert P.u_hover == pytest.approx(620.6**2, rel=1e-3)
    np.testing.assert_allclose(P.hover_input(), np.full(4, P.u_hover))
    assert 4 * P.thrust_coeff * P.u_hover == pytest.approx(M * G, rel=1e-14)
    # Normalised units: u_norm = 5 u / u_max; hover sits at 5 / thrust_to_weight.
    assert 5 * P.u_hover / P.u_max == pytest.approx(5 / P.thrust_to_weight)
    assert P.du_max == pytest.approx(P.u_max / 5)


def test_torque_for_euler_motion_inverts_the_rotational_dynamics():
    rng = np.random.default_rng(7)
    for _ in range(200):
        eta = rng.uniform(-1.2, 1.2, 3)
        deta = rng.uniform(-3, 3, 3)
        ddeta = rng.uniform(-20, 20, 3)
        torques = [float(v) for v in torque_for_euler_motion(list(map(float, eta)), list(map(float, deta)),
                                                            list(map(float, ddeta)), P)]
        u = rotor_inputs(P, M * G, torques)
        x = np.concatenate([np.zeros(3), eta, np.zeros(3), deta])
        got = state_derivative_numpy(x, u, P)[9:12]
        np.testing.assert_allclose(got, ddeta, rtol=0, atol=1e-8)


def test_torque_for_euler_motion_builds_casadi_expressions():
    import casadi as ca

    eta, deta, ddeta = ca.SX.sym("eta", 3), ca.SX.sym("deta", 3), ca.SX.sym("ddeta", 3)
    tau = torque_for_euler_motion([eta[i] for i in range(3)], [deta[i] for i in range(3)],
                                  [ddeta[i] for i in range(3)], P)
    f = ca.Function("tau", [eta, deta, ddeta], [ca.vertcat(*tau)])
    args = ([0.3, -0.2, 1.0], [0.5, -1.0, 2.0], [3.0, 4.0, -5.0])
    want = torque_for_euler_motion(*args, P)
    np.testing.assert_allclose(np.asarray(f(*args)).ravel(), np.asarray(want, float), rtol=1e-12, atol=1e-15)

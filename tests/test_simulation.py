"""The closed-loop runner and the paper's metrics, with small test controllers (no MPC)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import CascadePD, ConstantController, NaNController

from impc_gym.core.plant import QuadrotorParams
from impc_gym.simulation.flight import SimConfig, compute_metrics, run_flight

P = QuadrotorParams()


def point_scenario(position, start=(0.0, 0.0, 0.0), duration=3.0, **extra) -> dict:
    return {"target": {"kind": "point", "position": list(position)}, "start": list(start), "duration": duration,
            **extra}


# ---------------------------------------------------------------- compute_metrics on a hand-made log

# Six samples, 0.1 s apart; the target sits at the origin so the position *is* the error.
TIMES = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
POSITIONS = np.array([
    [0.5, -0.2, 0.1],       # far
    [0.005, 0.02, 0.0],     # y outside
    [0.004, -0.003, 0.009],  # first time all inside  -> flight_time 0.2
    [0.02, 0.0, 0.0],       # x outside again
    [0.001, 0.002, -0.003],  # inside from here on    -> settling_time 0.4
    [0.0, 0.001, 0.0],      # inside
])
TARGETS = np.zeros((6, 3))
CONTROL = [0, 2, 4]  # control steps every other sample


def test_compute_metrics_by_hand():
    m = compute_metrics(TIMES, POSITIONS, TARGETS, CONTROL, tolerance=0.01, duration=0.5)
    assert m["flight_time"] == 0.2
    assert m["reached"] is True
    assert m["settling_time"] == 0.4
    # total error over the control rows 0, 2, 4: |0.5|+|0.004|+|0.001|, |-0.2|+|-0.003|+|0.002|, ...
    np.testing.assert_allclose(m["total_error"], [0.505, 0.205, 0.112], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m["min_error"], [0.001, 0.002, 0.003], rtol=0, atol=1e-15)
    assert m["final_distance"] == pytest.approx(0.001, abs=1e-15)


def test_compute_metrics_target_offset_and_all_rows():
    offset = np.array([1.0, -2.0, 0.5])
    m = compute_metrics(TIMES, POSITIONS + offset, TARGETS + offset, range(6), tolerance=0.01, duration=0.5)
    assert m["flight_time"] == 0.2 and m["settling_time"] == 0.4
    np.testing.assert_allclose(m["total_error"], [0.53, 0.226, 0.112], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m["min_error"], [0.0, 0.0, 0.0], rtol=0, atol=1e-12)


def test_compute_metrics_tolerance_is_strict():
    # with tolerance 0.009 sample 2 (z = 0.009) no longer counts; sample 4 is the first inside
    m = compute_metrics(TIMES, POSITIONS, TARGETS, CONTROL, tolerance=0.009, duration=0.5)
    assert m["flight_time"] == 0.4 and m["settling_time"] == 0.4


def test_compute_metrics_never_reached():
    m = compute_metrics(TIMES, POSITIONS, TARGETS, CONTROL, tolerance=0.0005, duration=0.5)
    assert m["flight_time"] is None and m["reached"] is False and m["settling_time"] is None


def test_compute_metrics_settling_needs_the_end_inside_and_the_full_duration():
    outside_at_end = POSITIONS.copy()
    outside_at_end[-1] = [0.0, 0.05, 0.0]
    m = compute_metrics(TIMES, outside_at_end, TARGETS, CONTROL, tolerance=0.01, duration=0.5)
    assert m["flight_time"] == 0.2 and m["settling_time"] is None
    # a flight cut short (crash, stop at reach) has no settling time
    m = compute_metrics(TIMES, POSITIONS, TARGETS, CONTROL, tolerance=0.01, duration=1.0)
    assert m["flight_time"] == 0.2 and m["settling_time"] is None


def test_compute_metrics_inside_from_the_start():
    m = compute_metrics(TIMES, np.zeros((6, 3)), TARGETS, CONTROL, tolerance=0.01, duration=0.5)
    assert m["flight_time"] == 0.0 and m["settling_time"] == 0.0
    assert m["total_error"] == [0.0, 0.0, 0.0] and m["min_error"] == [0.0, 0.0, 0.0]


# ---------------------------------------------------------------- run_flight

def test_hover_at_the_target_is_reached_at_time_zero():
    start = (1.0, -2.0, 0.5)
    log = run_flight(point_scenario(start, start=start), ConstantController(P, 0.05))
    assert log.flight_time == 0.0 and log.reached
    assert log.metrics["settling_time"] == 0.0
    assert not log.crashed
    np.testing.assert_allclose(log.metrics["total_error"], 0.0, atol=1e-9)
    np.testing.assert_allclose(log.metrics["min_error"], 0.0, atol=1e-12)
    # the full flight is logged: 3 s at 0.01 s, inputs at 0.05 s
    assert log.states.shape == (301, 12) and log.times[-1] == pytest.approx(3.0)
    assert log.inputs.shape == (60, 4) and log.control_times.shape == (60,)
    np.testing.assert_allclose(log.control_times, 0.05 * np.arange(60))
    np.testing.assert_allclose(log.states[:, :3], np.tile(start, (301, 1)), atol=1e-9)
    np.testing.assert_allclose(log.targets, np.tile(start, (301, 1)))
    assert log.summary()["controller"] == "constant" and log.summary()["crashed"] is False


def test_hover_half_a_metre_away_never_reaches():
    log = run_flight(point_scenario((0.0, 0.0, 0.5)), ConstantController(P, 0.05))
    assert log.flight_time is None and not log.reached
    assert log.metrics["settling_time"] is None
    assert not log.crashed
    assert log.metrics["final_distance"] == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(log.metrics["total_error"], [0.0, 0.0, 0.5 * 60], atol=1e-6)


def test_nan_controller_crashes_and_stops_early():
    log = run_flight(point_scenario((0.0, 0.0, 0.0)), NaNController(P, 0.05))
    assert log.crashed
    assert len(log.control_times) == 1  # stopped after the first control step
    assert len(log.states) < 301
    # metrics come from the finite part of the log only
    assert log.flight_time == 0.0
    assert all(math.isfinite(v) for v in log.metrics["total_error"])
    assert math.isfinite(log.metrics["final_distance"])
    assert log.metrics["settling_time"] is None


def test_zero_input_falls_and_crashes_past_crash_distance():
    config = SimConfig(crash_distance=1.0)
    log = run_flight(point_scenario((0.0, 0.0, 0.0), duration=5.0), ConstantController(P, 0.05, u=np.zeros(4)),
                     config)
    assert log.crashed
    t_end = log.times[-1]
    # free fall (slowed a little by drag) covers 1 m after sqrt(2 / g) = 0.45 s; the check runs per control step
    assert math.sqrt(2 / P.g) <= t_end <= math.sqrt(2 / P.g) + 0.1
    assert log.states[-1, 2] < -1.0
    assert np.all(np.diff(log.states[:, 2]) <= 0)
    assert log.flight_time == 0.0  # it started at the target
    assert log.metrics["settling_time"] is None


def test_a_roll_that_passes_ninety_degrees_is_a_crash():
    d = 0.2 * P.u_hover
    u = P.hover_input() + np.array([0.0, -d, 0.0, d])
    log = run_flight(point_scenario((0.0, 0.0, 0.0)), ConstantController(P, 0.05, u=u))
    assert log.crashed
    assert np.max(np.abs(log.states[:, 3])) >= math.pi / 2
    assert log.times[-1] < 1.0


def test_pd_reaches_a_point_and_stop_at_reach_stops_there():
    scenario = point_scenario((0.0, 0.0, 0.5), duration=6.0)
    full = run_flight(scenario, CascadePD(P, 0.02))
    assert full.reached and not full.crashed
    assert 0.5 < full.flight_time < 5.0
    assert full.metrics["settling_time"] is not None
    assert full.times[-1] == pytest.approx(6.0)
    stopped = run_flight(scenario, CascadePD(P, 0.02), SimConfig(stop_at_reach=True))
    assert stopped.flight_time == pytest.approx(full.flight_time, abs=1e-12)
    assert stopped.times[-1] < full.times[-1]
    # the flight ends with the control step in which the reach happened
    assert 0 < stopped.times[-1] - stopped.flight_time <= 0.02 + 1e-12
    np.testing.assert_allclose(stopped.states, full.states[: len(stopped.states)], atol=1e-12)
    assert stopped.metrics["settling_time"] is None


def test_pd_flies_sideways_to_a_point():
    log = run_flight(point_scenario((1.0, -1.0, 1.0), duration=8.0), CascadePD(P, 0.02))
    assert log.reached and not log.crashed
    assert log.metrics["settling_time"] is not None
    assert log.metrics["final_distance"] < 0.01
    u_lo, u_hi = log.inputs.min(), log.inputs.max()
    assert 0.0 <= u_lo and u_hi <= P.u_max


def test_scenario_mass_scale_and_wind_reach_the_plant_and_do_not_leak():
    heavy = run_flight(point_scenario((0.0, 0.0, 0.0), duration=1.0, mass_scale=2.0), ConstantController(P, 0.05))
    assert heavy.states[-1, 2] < -0.5  # hover thrust holds half of a doubled mass
    windy = run_flight(point_scenario((0.0, 0.0, 0.0), duration=1.0, wind=[1.0, 0.0, 0.0]),
                       ConstantController(P, 0.05))
    assert windy.states[-1, 0] > 0.5 and abs(windy.states[-1, 1]) < 1e-9
    calm = run_flight(point_scenario((0.0, 0.0, 0.0), duration=1.0), ConstantController(P, 0.05))
    np.testing.assert_allclose(calm.states[-1, :3], 0.0, atol=1e-9)


def test_control_dt_must_be_a_multiple_of_the_plant_step():
    with pytest.raises(ValueError, match="control_dt"):
        run_flight(point_scenario((0.0, 0.0, 0.0)), ConstantController(P, 0.015))
    with pytest.raises(ValueError, match="control_dt"):
        run_flight(point_scenario((0.0, 0.0, 0.0)), ConstantController(P, 0.004))


def test_run_flight_validates_the_scenario():
    with pytest.raises(ValueError, match="scenario.duration"):
        run_flight({"duration": -1.0}, ConstantController(P, 0.05))


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"plant_dt": 0.0}, "plant_dt"), ({"plant_dt": -0.01}, "plant_dt"), ({"plant_dt": 0.02}, "plant_dt"),
    ({"plant_dt": math.nan}, "plant_dt"), ({"plant_dt": math.inf}, "plant_dt"),
    ({"crash_distance": 0.0}, "crash_distance"), ({"crash_distance": -1.0}, "crash_distance"),
    ({"crash_distance": math.nan}, "crash_distance"), ({"crash_distance": math.inf}, "crash_distance"),
])
def test_sim_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"SimConfig\.{field}\b"):
        SimConfig(**kwargs)


def test_sim_config_defaults():
    config = SimConfig()
    assert config.plant_dt == 0.01 and config.crash_distance == 50.0 and config.stop_at_reach is False


def test_settling_time_when_duration_is_not_a_multiple_of_control_dt():
    # 3.01 s at 0.05 s per control step: the runner flies 61 steps (to 3.05 s), past the duration
    log = run_flight(point_scenario((0.0, 0.0, 0.0), duration=3.01), ConstantController(P, 0.05))
    assert log.times[-1] >= 3.01
    assert log.flight_time == 0.0
    assert log.metrics["settling_time"] == 0.0


def test_crash_distance_is_measured_to_the_target_at_the_end_of_the_control_step():
    # The target runs away at 10 m/s; hovering at its start, the gap is 0.5 m at the end of the first step.
    scenario = {"target": {"kind": "line", "start": [0.0, 0.0, 0.0], "velocity": [10.0, 0.0, 0.0]}, "duration": 1.0}
    log = run_flight(scenario, ConstantController(P, 0.05), SimConfig(crash_distance=0.45))
    assert log.crashed
    assert len(log.control_times) == 1
    assert log.times[-1] == pytest.approx(0.05)


def test_a_start_beyond_the_crash_distance_is_an_error_not_an_instant_crash():
    import pytest

    from impc_gym.controllers import make_controller
    from impc_gym.simulation.flight import SimConfig, run_flight

    scenario = {"target": {"kind": "point", "position": [60.0, 0.0, 1.0]}, "duration": 1.0}
    with pytest.raises(ValueError, match="crash_distance"):
        run_flight(scenario, make_controller("lqr"))
    log = run_flight(scenario, make_controller("lqr"), SimConfig(crash_distance=80.0))
    assert log.times[-1] > 0  # flown, not stopped at the start

"""Batched flights are the single flights, bit for bit: every lane's states, inputs, metrics and
solver counters equal :func:`run_flight`'s, whatever the lanes' scenarios, ``t_o`` and endings."""

from __future__ import annotations

import numpy as np
import pytest

from impc_gym.controllers import make_controller, settings_from
from impc_gym.core.scenarios import Scenario, ScenarioSampler, paper_scenario
from impc_gym.simulation import batch
from impc_gym.simulation.flight import SimConfig, run_flight


def scenarios(count: int, seed: int, sampler: str = "default", duration: float = 4.0) -> list[Scenario]:
    rng = np.random.default_rng(seed)
    drawn = [ScenarioSampler.preset(sampler).sample(rng) for _ in range(count)]
    return [Scenario.from_dict({**s.to_dict(), "duration": duration}) for s in drawn]


def assert_same_flights(singles, batched):
    assert len(singles) == len(batched)
    for single, lane in zip(singles, batched):
        assert np.array_equal(single.states, lane.states, equal_nan=True)
        assert np.array_equal(single.inputs, lane.inputs)
        assert np.array_equal(single.times, lane.times)
        assert single.summary() == lane.summary()
        assert single.crashed == lane.crashed


@pytest.mark.parametrize("stop_at_reach", [False, True])
def test_lanes_fly_as_single_flights(stop_at_reach):
    config = SimConfig(stop_at_reach=stop_at_reach)
    drawn = scenarios(5, seed=11)
    t_os = [0.5, 1.5, 2.4, 4.0, 8.0]
    singles = [run_flight(s, make_controller("impc", t_o), config) for s, t_o in zip(drawn, t_os)]
    controllers = [make_controller("impc", t_o) for t_o in t_os]
    assert_same_flights(singles, batch.fly(drawn, controllers, config, threads=2))
    # The controllers are left as their single flights leave them.
    for controller, t_o in zip(controllers, t_os):
        reference = make_controller("impc", t_o)
        run_flight(drawn[t_os.index(t_o)], reference, config)
        assert np.array_equal(controller.u_prev, reference.u_prev)
        assert controller.stats == reference.stats


@pytest.mark.slow
def test_lanes_of_every_ending_and_weight():
    # A crash distance the wider scenarios exceed ends some lanes early; tuned weights on the shared
    # structure fly in the same batch as the damped ones.
    config = SimConfig(crash_distance=3.0, stop_at_reach=True)
    drawn = [s for s in scenarios(12, seed=5, sampler="wide", duration=3.0)
             if np.linalg.norm(np.subtract(s.start, s.target.position(0.0))) < 3.0][:5]
    settings = [settings_from("damped"), settings_from("tuned"), settings_from("tuned_impc"),
                settings_from("damped", r=0.1, q=2.0), settings_from("tuned", yaw_weight=2.0)][:len(drawn)]
    make = lambda s: make_controller("impc" if s.q_i > 0 else "mpc", settings=s)  # noqa: E731
    singles = [run_flight(sc, make(s), config) for sc, s in zip(drawn, settings)]
    assert any(log.crashed for log in singles) or any(log.reached for log in singles)
    assert_same_flights(singles, batch.fly(drawn, [make(s) for s in settings], config))


def test_flights_the_batch_cannot_share_are_flown_one_by_one():
    # Another family (the LQR), another structure (paper_literal), a measured target.
    drawn = scenarios(2, seed=3, duration=2.0) + [Scenario.from_dict({**paper_scenario().to_dict(), "duration": 2.0,
                                                                    "target_knowledge": "measured"})]
    controllers = [make_controller("lqr"), make_controller("mpc", settings=settings_from("paper_literal")),
                   make_controller("impc", 2.4)]
    assert not batch.batchable([batch.Flight(s, c) for s, c in zip(drawn, controllers)])
    singles = [run_flight(s, make_controller(c.name, c.t_o, settings=c.settings)) for s, c in zip(drawn, controllers)]
    assert_same_flights(singles, batch.fly(drawn, controllers))


def test_a_batch_refuses_mismatched_or_shared_controllers():
    controller = make_controller("mpc")
    with pytest.raises(ValueError, match="controller of its own"):
        batch.fly([None, None], [controller, controller])
    with pytest.raises(ValueError, match="2 scenarios for 1 controllers"):
        batch.fly([None, None], [controller])

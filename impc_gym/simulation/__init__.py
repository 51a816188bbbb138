"""The closed loop: a scenario's plant flown by a controller into a flight log and its metrics
(:mod:`~impc_gym.simulation.flight`), many flights in lock step (:mod:`~impc_gym.simulation.batch`), the
time-optimal lower bound (:mod:`~impc_gym.simulation.bound`) and the store of flights already flown
(:mod:`~impc_gym.simulation.store`)."""

from impc_gym.simulation.flight import Flight, FlightLog, SimConfig, compute_metrics, run_flight

__all__ = ["Flight", "FlightLog", "SimConfig", "compute_metrics", "run_flight"]

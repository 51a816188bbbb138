"""Cost of a measured target: per-flight time of pursuit flights and of their trajectory twins.

Usage::

    python benchmarks/bench_pursuit.py            # human-readable
    python benchmarks/bench_pursuit.py --json     # one JSON object on stdout

The scenarios are the pursuit sampler's (``--sampler pursuit``: manoeuvring targets, known by
measurement, predicted with a constant acceleration, 12-s flights), drawn from ``--seed``; the twin of
each is the same scenario with ``target_knowledge: "trajectory"``
(:func:`~impc_gym.experiments.studies.knowledge_cost.trajectory_twin`). Both are flown whole (no stop at the
reach) by one controller (``--controller``, the cascade ``mpc`` by default), a measured flight and its
twin one after the other, ``--repeats`` times over the scenarios, so that the machine's drift reaches
both alike. A warm-up pair first pays the controller's one-off construction and the filter's gains,
which every later flight on the same control grid and noise shares (:mod:`impc_gym.core.prediction`); its
times are reported apart. ``ratio`` is the median measured flight's time over the median twin's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

try:
    import impc_gym  # noqa: F401
except ModuleNotFoundError:  # run from a checkout that is not pip-installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from impc_gym.controllers import make_controller
from impc_gym.core.scenarios import ScenarioSampler
from impc_gym.experiments.common.scenario_sets import random_scenarios
from impc_gym.experiments.studies.knowledge_cost import trajectory_twin
from impc_gym.simulation.flight import run_flight


def timed_flight(scenario: dict, controller) -> float:
    """Seconds one whole flight of ``scenario`` takes."""
    start = time.perf_counter()
    run_flight(scenario, controller)
    return time.perf_counter() - start


def figures(times: list[float]) -> dict:
    return {"median_s": float(np.median(times)), "p99_s": float(np.percentile(times, 99)), "flights": len(times)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=6, help="pursuit scenarios (default 6)")
    parser.add_argument("--repeats", type=int, default=3, help="flights of each scenario and twin (default 3)")
    parser.add_argument("--controller", default="mpc", help="make_controller name (default mpc)")
    parser.add_argument("--noise", type=float, nargs=2, default=(0.0, 0.0), metavar=("POSITION", "VELOCITY"),
                        help="the sampler's measurement_noise, m and m/s (default 0 0, the pursuit preset's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = parser.parse_args(argv)

    sampler = ScenarioSampler.preset("pursuit", measurement_noise=tuple(args.noise))
    measured = random_scenarios(args.scenarios, args.seed, sampler=sampler)
    twins = [trajectory_twin(scenario) for scenario in measured]
    controller = make_controller(args.controller)
    warmup = {"trajectory_s": timed_flight(twins[0], controller), "measured_s": timed_flight(measured[0], controller)}
    times: dict[str, list[float]] = {"measured": [], "trajectory": []}
    for _ in range(args.repeats):
        for scenario, twin in zip(measured, twins):
            times["measured"].append(timed_flight(scenario, controller))
            times["trajectory"].append(timed_flight(twin, controller))
    result = {"measured": figures(times["measured"]), "trajectory": figures(times["trajectory"]),
              "warmup": warmup, "controller": args.controller, "measurement_noise": list(args.noise),
              "scenarios": args.scenarios, "repeats": args.repeats, "seed": args.seed, "cpu_count": os.cpu_count()}
    result["ratio"] = result["measured"]["median_s"] / result["trajectory"]["median_s"]
    result["ratio_p99"] = result["measured"]["p99_s"] / result["trajectory"]["p99_s"]
    if args.json:
        print(json.dumps(result))
    else:
        m, t = result["measured"], result["trajectory"]
        print(f"{args.scenarios} pursuit scenarios x {args.repeats}, controller {args.controller}, "
              f"noise {list(args.noise)}:")
        print(f"  measured     median {m['median_s'] * 1e3:7.1f} ms  p99 {m['p99_s'] * 1e3:7.1f} ms")
        print(f"  trajectory   median {t['median_s'] * 1e3:7.1f} ms  p99 {t['p99_s'] * 1e3:7.1f} ms")
        print(f"  ratio        {result['ratio']:.2f}x (p99 {result['ratio_p99']:.2f}x); warm-up pair "
              f"{warmup['measured_s'] * 1e3:.0f} / {warmup['trajectory_s'] * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())

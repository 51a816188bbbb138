"""Throughput of ``impc_gym/FlightTime-v0``: steps per second (one step = one whole IMPC flight).

Usage::

    python benchmarks/bench_envs.py            # human-readable
    python benchmarks/bench_envs.py --json     # one JSON object on stdout

Measured on random scenarios (``scenario_sampler=True``) with random ``t_o`` (uniform over the action
range), seeded, so every run flies the same flights:

* ``single``: one environment, ``reset`` + ``step`` per flight;
* ``async``: ``gymnasium.make_vec(..., num_envs=W, vectorization_mode="async")`` with
  ``AutoresetMode.SAME_STEP`` (each vector step flies W flights and resets them), W = ``--workers``;
* ``vector``: the package's native vector env, ``gymnasium.make_vec(..., num_envs=N,
  vectorization_mode="vector_entry_point")`` in this one process (same-step autoreset), N = ``--lanes``
  (default 32); a timed batch is the vector steps that fly at least ``--flights`` flights.

Each figure is the median over ``--repeats`` timed batches of ``--flights`` flights (after a warm-up
that also pays the controllers' one-off construction). Flights stop at the first reach, so the rate
depends on the mix of flight lengths; the JSON also reports the share of flights that reached.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

try:
    import impc_gym  # noqa: F401  (registers the environments)
except ModuleNotFoundError:  # run from a checkout that is not pip-installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import impc_gym  # noqa: F401

ENV_ID = "impc_gym/FlightTime-v0"


def bench_single(flights: int, repeats: int, seed: int) -> dict:
    env = gym.make(ENV_ID, scenario_sampler=True)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    env.reset(seed=seed)
    env.step(rng.uniform(low, high))  # warm-up
    rates, reached, count = [], 0, 0
    for _ in range(repeats):
        actions = rng.uniform(low, high, size=(flights, 1))
        start = time.perf_counter()
        for a in actions:
            env.reset()
            _, _, _, _, info = env.step(a)
            reached += info["reached"]
            count += 1
        rates.append(flights / (time.perf_counter() - start))
    env.close()
    return summary(rates, reached / count)


def bench_async(flights: int, repeats: int, seed: int, workers: int) -> dict:
    envs = gym.make_vec(ENV_ID, num_envs=workers, vectorization_mode="async", scenario_sampler=True,
                        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    rng = np.random.default_rng(seed)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    envs.reset(seed=seed)
    envs.step(rng.uniform(low, high, size=(workers, 1)))  # warm-up
    steps = max(1, flights // workers)
    rates, reached, count = [], 0, 0
    try:
        for _ in range(repeats):
            actions = rng.uniform(low, high, size=(steps, workers, 1))
            start = time.perf_counter()
            for a in actions:
                _, _, _, _, info = envs.step(a)
                reached += int(np.sum(info["final_info"]["reached"]))  # SAME_STEP: the step's info
                count += workers
            rates.append(steps * workers / (time.perf_counter() - start))
    finally:
        envs.close()
    return {**summary(rates, reached / count), "workers": workers}


def bench_vector(flights: int, repeats: int, seed: int, lanes: int) -> dict:
    envs = gym.make_vec(ENV_ID, num_envs=lanes, vectorization_mode="vector_entry_point", scenario_sampler=True)
    rng = np.random.default_rng(seed)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    envs.reset(seed=seed)
    envs.step(rng.uniform(low, high, size=(lanes, 1)))  # warm-up
    steps = max(1, -(-flights // lanes))
    rates, reached, count = [], 0, 0
    try:
        for _ in range(repeats):
            actions = rng.uniform(low, high, size=(steps, lanes, 1))
            start = time.perf_counter()
            for a in actions:
                _, _, _, _, info = envs.step(a)
                reached += int(np.sum(info["final_info"]["reached"]))
                count += lanes
            rates.append(steps * lanes / (time.perf_counter() - start))
    finally:
        envs.close()
    return {**summary(rates, reached / count), "lanes": lanes}


def summary(rates: list[float], reached_share: float) -> dict:
    return {"flights_per_s_median": statistics.median(rates), "flights_per_s_min": min(rates),
            "flights_per_s_max": max(rates), "reached_share": reached_share}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=20, help="flights per timed batch (default 20)")
    parser.add_argument("--repeats", type=int, default=5, help="timed batches (default 5)")
    parser.add_argument("--workers", type=int, default=2, help="async sub-environments (default 2)")
    parser.add_argument("--lanes", type=int, default=32, help="lanes of the native vector env (default 32)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = parser.parse_args(argv)

    single = bench_single(args.flights, args.repeats, args.seed)
    async_ = bench_async(args.flights, args.repeats, args.seed, args.workers)
    vector = bench_vector(args.flights, args.repeats, args.seed, args.lanes)
    result = {"env_id": ENV_ID, "single": single, "async": async_, "vector": vector,
              "async_speedup": async_["flights_per_s_median"] / single["flights_per_s_median"],
              "vector_speedup": vector["flights_per_s_median"] / single["flights_per_s_median"],
              "flights": args.flights, "repeats": args.repeats, "seed": args.seed, "cpu_count": os.cpu_count()}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{ENV_ID}, random scenarios and t_o, median of {args.repeats} batches of {args.flights} flights:")
        print(f"  single env        {single['flights_per_s_median']:7.1f} flights/s "
              f"(min {single['flights_per_s_min']:.1f}, max {single['flights_per_s_max']:.1f}; "
              f"{single['reached_share']:.0%} reached)")
        print(f"  async x{args.workers} workers  {async_['flights_per_s_median']:7.1f} flights/s "
              f"(min {async_['flights_per_s_min']:.1f}, max {async_['flights_per_s_max']:.1f}; "
              f"{async_['reached_share']:.0%} reached)  speedup {result['async_speedup']:.2f}x "
              f"on {os.cpu_count()} CPUs")
        print(f"  vector x{args.lanes} lanes {vector['flights_per_s_median']:7.1f} flights/s "
              f"(min {vector['flights_per_s_min']:.1f}, max {vector['flights_per_s_max']:.1f}; "
              f"{vector['reached_share']:.0%} reached)  speedup {result['vector_speedup']:.2f}x in one process")
    return 0


if __name__ == "__main__":
    sys.exit(main())

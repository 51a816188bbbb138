"""Time a 5 s plant rollout: 100 calls of ``Plant.advance`` (5 RK4 substeps of 0.01 s each).

Usage::

    python benchmarks/bench_plant.py            # human-readable
    python benchmarks/bench_plant.py --json     # one JSON object on stdout

The input is held at 1.05 * hover. The target is a median of at most 5 ms per rollout.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    from impc_gym.core.plant import Plant, QuadrotorParams
except ModuleNotFoundError:  # run from a checkout that is not pip-installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from impc_gym.core.plant import Plant, QuadrotorParams

TARGET_MS = 5.0


def rollout(plant: Plant, u: np.ndarray, calls: int) -> np.ndarray:
    x = np.zeros(12)
    for _ in range(calls):
        x = plant.advance(x, u)[-1]
    return x


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50, help="timed rollouts (default 50)")
    parser.add_argument("--calls", type=int, default=100, help="Plant.advance calls per rollout (default 100 = 5 s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = parser.parse_args(argv)

    params = QuadrotorParams()
    t0 = time.perf_counter()
    plant = Plant(params, dt=0.01, substeps=5)
    build_ms = (time.perf_counter() - t0) * 1e3
    u = 1.05 * params.hover_input()

    x_end = rollout(plant, u, args.calls)  # warm-up (also checks the result is sane)
    if not np.all(np.isfinite(x_end)) or x_end[2] <= 0:
        print(f"unexpected final state {x_end}", file=sys.stderr)
        return 2

    samples = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        rollout(plant, u, args.calls)
        samples.append((time.perf_counter() - start) * 1e3)

    median = statistics.median(samples)
    result = {
        "plant_rollout_ms_median": median,
        "plant_rollout_ms_min": min(samples),
        "plant_rollout_ms_max": max(samples),
        "plant_advance_us_median": median * 1e3 / args.calls,
        "target_ms": TARGET_MS,
        "meets_target": median <= TARGET_MS,
        "repeats": args.repeats,
        "calls": args.calls,
        "substeps": plant.substeps,
        "plant_dt": plant.dt,
        "compiled": plant._advance.compiled,
        "plant_build_ms": build_ms,
        "final_altitude_m": float(x_end[2]),
    }
    if args.json:
        print(json.dumps(result))
    else:
        flight_s = args.calls * plant.substeps * plant.dt
        print(f"plant rollout ({flight_s:g} s, {args.calls} x advance, {plant.substeps} substeps of {plant.dt} s,"
              f" {'compiled C' if result['compiled'] else 'CasADi VM'}), {args.repeats} repeats:")
        print(f"  median {median:.3f} ms   min {result['plant_rollout_ms_min']:.3f} ms   "
              f"max {result['plant_rollout_ms_max']:.3f} ms   ({result['plant_advance_us_median']:.1f} us per call)")
        print(f"  target: median <= {TARGET_MS:g} ms -> {'OK' if result['meets_target'] else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

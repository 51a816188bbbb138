"""Long-run benchmark: many flights through both environments; resident memory must not grow.

    python benchmarks/bench_longrun.py                         # 10,000 flights + 100,000 adaptive steps
    python benchmarks/bench_longrun.py --flights 1000 --steps 10000 --json

Random scenarios and random actions, one process. Resident memory (``VmRSS``) is read after a warm-up
(the first flights compile and fill caches) and at the end; the target is growth below 50 MB.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import impc_gym  # noqa: E402, F401  (registers the environments)


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run(env_id: str, steps: int, warmup: int, seed: int) -> dict:
    env = gym.make(env_id, scenario_sampler=True, normalize_action=True)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    episodes = nonfinite = 0
    start_rss = None
    start = time.perf_counter()
    for i in range(warmup + steps):
        if i == warmup:
            start_rss, start = rss_mb(), time.perf_counter()
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, size=1).astype(np.float32))
        nonfinite += int(not (np.isfinite(reward) and np.isfinite(obs).all()))
        if terminated or truncated:
            episodes += int(i >= warmup)
            obs, _ = env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    end_rss = rss_mb()
    return {"env_id": env_id, "steps": steps, "episodes": episodes, "wall_s": elapsed,
            "steps_per_s": steps / elapsed, "rss_start_mb": start_rss, "rss_end_mb": end_rss,
            "rss_growth_mb": end_rss - start_rss, "nonfinite": nonfinite}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=10_000, help="FlightTime-v0 steps (= flights)")
    parser.add_argument("--steps", type=int, default=100_000, help="FlightTimeAdaptive-v0 steps")
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = {"flight_time": run("impc_gym/FlightTime-v0", args.flights, args.warmup, args.seed),
              "adaptive": run("impc_gym/FlightTimeAdaptive-v0", args.steps, args.warmup, args.seed)}
    result["target_rss_growth_mb"] = 50.0
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for name in ("flight_time", "adaptive"):
            r = result[name]
            print(f"{r['env_id']:32s} {r['steps']:7d} steps {r['episodes']:6d} episodes {r['wall_s']:8.1f} s "
                  f"{r['steps_per_s']:8.1f} steps/s  RSS {r['rss_start_mb']:.1f} -> {r['rss_end_mb']:.1f} MB "
                  f"(+{r['rss_growth_mb']:.1f}; target < 50)  non-finite {r['nonfinite']}")
    return result


if __name__ == "__main__":
    main()

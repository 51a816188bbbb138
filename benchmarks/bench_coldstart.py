"""Cold start: what a new user waits for before the first result, with an empty and with a warm cache.

    python benchmarks/bench_coldstart.py --json            # everything (a cold and a warm paper reproduction)
    python benchmarks/bench_coldstart.py --json --no-reproduction   # the env figures only (a minute)

Figures (one JSON object; every child process gets its own cache folder, so nothing else on the
machine is compiled or reused):

* ``reproduction``: ``python evaluate.py`` with an empty cache (``cold_s``) and then with the cache it
  filled (``warm_s``), their ratio, and what the cache holds: libraries per function name and in all,
  and ``one_per_structure`` (no function compiled twice for the same key);
* ``gym_make``: in fresh processes with a warm cache, ``gym.make("impc_gym/FlightTime-v0")``
  (``make_s``: median and p99 over ``--repeats`` processes; ``import_s``: ``import gymnasium, impc_gym``
  before it), and the first flight against the second (``first_flight_s``, ``next_flight_s``, their
  ratio ``first_over_next``);
* ``cold_make_s``: the same ``gym.make`` and first flight with an empty cache (compiling the env's
  structure).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, time
t0 = time.perf_counter()
import gymnasium as gym, impc_gym
t1 = time.perf_counter()
env = gym.make("impc_gym/FlightTime-v0")
t2 = time.perf_counter()
env.reset(seed=0)
t3 = time.perf_counter()
env.step([2.4])
t4 = time.perf_counter()
env.reset(seed=1)
t5 = time.perf_counter()
env.step([2.4])
t6 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "make_s": t2 - t1, "first_flight_s": t4 - t3, "next_flight_s": t6 - t5}))
"""


def child_env(cache: Path) -> dict:
    return {**os.environ, "IMPC_GYM_CACHE": str(cache), "PYTHONPATH": str(ROOT)}


def env_figures(cache: Path) -> dict:
    run = subprocess.run([sys.executable, "-c", CHILD], env=child_env(cache), capture_output=True, text=True,
                         check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def summary(samples: list[float]) -> dict:
    return {"median": float(np.median(samples)), "p99": float(np.percentile(samples, 99)), "n": len(samples)}


def libraries(cache: Path) -> dict:
    names = collections.Counter(path.name.rsplit("_", 1)[0] for path in cache.glob("*.so"))
    return {"total": sum(names.values()), "by_function": dict(sorted(names.items()))}


def reproduction(cache: Path, out: Path) -> dict:
    def timed(folder: str) -> float:
        start = time.perf_counter()
        subprocess.run([sys.executable, str(ROOT / "evaluate.py"), "--out", str(out / folder), "--no-progress"],
                       env=child_env(cache), capture_output=True, check=True)
        return time.perf_counter() - start

    cold = timed("cold")
    cached = libraries(cache)
    warm = timed("warm")
    keys = collections.Counter(path.name for path in cache.glob("*.so"))
    return {"cold_s": cold, "warm_s": warm, "cold_over_warm": cold / warm, "libraries": cached,
            "one_per_structure": all(count == 1 for count in keys.values()),
            "recompiled_when_warm": libraries(cache)["total"] - cached["total"]}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=7, help="fresh processes timing gym.make (median, p99)")
    parser.add_argument("--no-reproduction", action="store_true", help="skip the cold and warm paper reproduction")
    args = parser.parse_args(argv)
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cold = env_figures(tmp / "env-cache")
        result["cold_make_s"] = {"make_s": cold["make_s"], "first_flight_s": cold["first_flight_s"]}
        warm = [env_figures(tmp / "env-cache") for _ in range(args.repeats)]
        result["gym_make"] = {key: summary([w[key] for w in warm])
                              for key in ("import_s", "make_s", "first_flight_s", "next_flight_s")}
        result["gym_make"]["first_over_next"] = (result["gym_make"]["first_flight_s"]["median"]
                                                 / result["gym_make"]["next_flight_s"]["median"])
        if not args.no_reproduction:
            result["reproduction"] = reproduction(tmp / "reproduction-cache", tmp / "out")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return result


if __name__ == "__main__":
    main()

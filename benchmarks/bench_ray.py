"""Throughput of the Ray backend against the process pool, and the wall time of a large t_o sweep on Ray.

Usage::

    python benchmarks/bench_ray.py                    # 400-flight sweep, both backends, then a 10,000-flight sweep on Ray
    python benchmarks/bench_ray.py --big-flights 0    # the comparison only
    python benchmarks/bench_ray.py --json

The work is evaluate.py's t_o sweep task (:func:`impc_gym.experiments.evaluation.evaluation_flights.fly_evaluation_task`, kind ``tune``: IMPC
flights that stop at the first reach, reward per t_o), run by :func:`impc_gym.utils.parallel.map_tasks`:

* ``sweep``: ``--flights`` flights, each its own task (the finest grain, the hardest case for Ray):
  random scenarios (seed stream TEST of ``--seed``) x the fixed t_o grid. Flown with ``--workers``
  processes (``backend process``: every sweep starts its pool, as every evaluate.py run does) and on
  a local Ray of ``--workers`` CPUs, started once (its start-up time is reported apart) and warmed up
  by one task per CPU (the workers import the package and build their controllers, which the pool
  does inside each timed sweep).
  Flights per second are the median over ``--repeats`` sweeps of each, alternating; the rows of the
  two backends are checked identical. The pool's rate is that of the flights after each worker's
  first one (its processes started; ``pool_with_start`` counts the start too); Ray's is the whole
  sweep's on the warm session. ``ray_unbatched`` is Ray with one task per Ray task.
* ``overhead``: Ray's cost per task: ``--noop`` tasks that do nothing, one per Ray task, on the same
  session; the wall time per task (scheduling, (de)serialising, the driver's loop) and the median
  round trip of a single task.
* ``big``: a landscape sweep of about ``--big-flights`` flights on Ray: random scenarios x the
  oracle grid (0.5..10 s step 0.1 plus the fixed grid, 96 t_o), one scenario per task; its wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import time
from pathlib import Path

try:
    import impc_gym  # noqa: F401
except ModuleNotFoundError:  # run from a checkout that is not pip-installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import impc_gym  # noqa: F401

from impc_gym.core.schedule import DEFAULT_T_O_GRID
from impc_gym.experiments.common import grids, scenario_sets
from impc_gym.experiments.evaluation import evaluation_flights
from impc_gym.utils import parallel


def sweep_tasks(flights: int, seed: int, t_os) -> list[dict]:
    """One-flight tasks: scenarios x ``t_os``, ``flights`` of them in all."""
    scenarios = scenario_sets.random_scenarios(-(-flights // len(t_os)), seed)
    tasks = [{"kind": "tune", "index": k, "scenario": s, "fixed": [t], "controller_settings": {}}
             for k, (s, t) in enumerate((s, t) for s in scenarios for t in t_os)]
    return tasks[:flights]


def timed(tasks: list[dict], backend: parallel.Backend) -> tuple[float, list, list[float]]:
    """Wall time (s), results, and the time after the start at which each result came (in arrival order)."""
    start = time.perf_counter()
    arrivals: list[float] = []
    results = parallel.map_tasks(evaluation_flights.fly_evaluation_task, tasks, backend,
                                 on_result=lambda i, r: arrivals.append(time.perf_counter() - start))
    return time.perf_counter() - start, results, arrivals


def noop(task):
    return task


def note(text: str) -> None:
    """Progress of the benchmark on stderr (the figures go to stdout at the end)."""
    print(f"bench_ray: {text}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def one_task_per_ray_task():
    """Ray batches of one task (the batch size follows ``BATCH_SECONDS``; 0 gives one)."""
    saved, parallel.BATCH_SECONDS = parallel.BATCH_SECONDS, 0.0
    try:
        yield
    finally:
        parallel.BATCH_SECONDS = saved


def compare_backends(tasks: list[dict], pool: parallel.Backend, on_ray: parallel.Backend, workers: int,
                     repeats: int) -> dict:
    """Flights per second of the pool and of Ray, ``repeats`` alternating sweeps each, the rows checked
    identical (module docstring)."""
    out: dict = {}
    rates = {"pool": [], "pool_with_start": [], "ray": [], "ray_unbatched": []}
    walls = {"pool": [], "ray": []}
    reference = None
    for _ in range(repeats):
        for name, backend in (("pool", pool), ("ray", on_ray)):
            wall, results, arrivals = timed(tasks, backend)
            walls[name].append(round(wall, 2))
            reference = reference or results
            if results != reference:
                raise SystemExit(f"bench_ray: the {name} backend's results differ from the first sweep's")
            if name == "pool":  # the flights after each worker's first: the pool once started
                first = arrivals[workers - 1]
                rates["pool"].append((len(tasks) - workers) / (wall - first))
                rates["pool_with_start"].append(len(tasks) / wall)
            else:
                rates["ray"].append(len(tasks) / wall)
    with one_task_per_ray_task():
        rates["ray_unbatched"].append(len(tasks) / timed(tasks, on_ray)[0])
    out["flights_per_s"] = {name: round(statistics.median(r), 1) for name, r in rates.items()}
    note(f"sweeps done: {out['flights_per_s']}")
    out["wall_s"] = walls
    f = out["flights_per_s"]
    out["ratio_ray_over_pool"] = round(f["ray"] / f["pool"], 3)
    out["ratio_unbatched_over_pool"] = round(f["ray_unbatched"] / f["pool"], 3)
    return out


def ray_overhead(ray, on_ray: parallel.Backend, workers: int, noops: int, flights_per_s_pool: float) -> dict:
    """Ray's cost per task: ``noops`` no-op tasks one per Ray task, and the median single round trip."""
    remote = ray.remote(parallel.run_batch)
    ray.get([remote.remote(noop, [i]) for i in range(workers * 4)])
    with one_task_per_ray_task():
        start = time.perf_counter()
        parallel.map_tasks(noop, list(range(noops)), on_ray)
    per_task = (time.perf_counter() - start) / noops
    trips = []
    for i in range(50):
        t0 = time.perf_counter()
        ray.get(remote.remote(noop, [i]))
        trips.append(time.perf_counter() - t0)
    return {"per_task_ms": round(per_task * 1e3, 2), "round_trip_ms_median": round(statistics.median(trips) * 1e3, 2),
            "flight_ms_pool": round(1e3 * workers / flights_per_s_pool, 1)}


def big_sweep(flights: int, seed: int, on_ray: parallel.Backend) -> dict:
    """A landscape sweep of about ``flights`` flights on Ray, one scenario (the oracle grid) per task."""
    grid = grids.oracle_grid(grids.DEFAULT_ORACLE_STEP, DEFAULT_T_O_GRID)
    scenarios = scenario_sets.random_scenarios(-(-flights // len(grid)), seed)
    big = [{"kind": "tune", "index": i, "scenario": s, "fixed": grid, "controller_settings": {}}
           for i, s in enumerate(scenarios)]
    note(f"landscape sweep: {len(big)} scenarios x {len(grid)} t_o ...")
    wall, results, _ = timed(big, on_ray)
    failed = sum(v is None for r in results for v in r["rewards"].values())
    return {"scenarios": len(big), "t_o_values": len(grid), "flights": len(big) * len(grid),
            "wall_s": round(wall, 1), "flights_per_s": round(len(big) * len(grid) / wall, 1), "failed_flights": failed}


def report(out: dict, args: argparse.Namespace) -> None:
    """The figures of ``out`` as text."""
    print(f"{out['flights']}-flight t_o sweep, one flight per task, {args.workers} workers / CPUs, median of "
          f"{args.repeats} sweeps (identical results on both backends)")
    f = out["flights_per_s"]
    print(f"  process pool   : {f['pool']:7.1f} flights/s once started ({f['pool_with_start']} with its start; walls "
          f"{out['wall_s']['pool']} s)")
    print(f"  Ray, batched   : {f['ray']:7.1f} flights/s (walls {out['wall_s']['ray']} s; Ray's start "
          f"{out['ray_init_s']} s and its workers' warm-up {out['ray_warmup_s']} s paid once per session)")
    print(f"  Ray, unbatched : {f['ray_unbatched']:7.1f} flights/s")
    print(f"  ratio Ray / pool: {out['ratio_ray_over_pool']:.3f} (unbatched {out['ratio_unbatched_over_pool']:.3f})")
    o = out["overhead"]
    print(f"Ray overhead: {o['per_task_ms']} ms per task ({args.noop} no-op tasks), round trip {o['round_trip_ms_median']} "
          f"ms (median); a flight takes ~{o['flight_ms_pool']} ms of a CPU")
    if "big" in out:
        b = out["big"]
        print(f"landscape sweep on Ray: {b['scenarios']} scenarios x {b['t_o_values']} t_o = {b['flights']} flights in "
              f"{b['wall_s']} s ({b['flights_per_s']} flights/s, {b['failed_flights']} failed flights)")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--flights", type=int, default=400, help="flights of the compared sweep (one per task)")
    p.add_argument("--workers", type=int, default=2, help="pool processes, and the CPUs of the local Ray")
    p.add_argument("--repeats", type=int, default=3, help="timed sweeps per backend")
    p.add_argument("--noop", type=int, default=2000, help="no-op tasks of the overhead measurement")
    p.add_argument("--big-flights", type=int, default=10000, help="flights of the landscape sweep on Ray (0: skip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    ray = parallel.import_ray()
    tasks = sweep_tasks(args.flights, args.seed, DEFAULT_T_O_GRID)
    pool, on_ray = parallel.Backend("process", args.workers), parallel.Backend("ray", args.workers)
    out: dict = {"flights": len(tasks), "workers": args.workers, "repeats": args.repeats}

    start = time.perf_counter()
    ray.init(address="local", num_cpus=args.workers, include_dashboard=False, logging_level="warning")
    out["ray_init_s"] = round(time.perf_counter() - start, 2)
    try:
        out["ray_warmup_s"] = round(timed(tasks[:args.workers], on_ray)[0], 2)
        out.update(compare_backends(tasks, pool, on_ray, args.workers, args.repeats))
        out["overhead"] = ray_overhead(ray, on_ray, args.workers, args.noop, out["flights_per_s"]["pool"])
        if args.big_flights:
            out["big"] = big_sweep(args.big_flights, args.seed + 1, on_ray)
    finally:
        ray.shutdown()
    if args.json:
        print(json.dumps(out))
        return out
    report(out, args)
    return out


if __name__ == "__main__":
    main()

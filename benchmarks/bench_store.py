"""What the flight store saves: a second ``evaluate.py policies --policy`` with another policy against the first.

Usage::

    python benchmarks/bench_store.py                       # random:10, tuning 10, oracle step 0.5, bound on, 2 workers
    python benchmarks/bench_store.py --scenarios 200 --tuning 50 --oracle-step 0.1   # the issue's evaluation
    python benchmarks/bench_store.py --json

Three commands run one after the other, each a fresh ``python evaluate.py`` process, on the same
``--scenarios random:N --seed S`` and an empty flight store of their own (``$IMPC_GYM_STORE`` set to a
temporary folder; the compiled controllers' cache is the usual one, warmed before timing by a
one-scenario evaluation without the store):

* ``first``: policy P1 with the empty store: every baseline of both protocols, the fixed ``t_o`` grid,
  the oracle sweep, the tuning set, the bound and P1 are flown (and stored);
* ``second``: policy P2 with the store ``first`` filled: only P2's flights are new;
* ``no_store``: P2 again with ``--no-store``: everything flown, the reference for the rows.

P1 and P2 are constant policies (``FILE.py:NAME`` callables written to the temporary folder, whose
action is ``t_o`` itself: 2.875 s and 6.4375 s, on neither the fixed grid nor the oracle's). Printed
figures: each command's wall time (the process, imports included) and the evaluation's own
``wall_time_s``; ``ratio`` = second / first (the target: <= 0.10); the store's statistics of each
run (``flight_store`` in ``results.json``); and whether the second run's rows, summary, protocol
comparison and tuning equal those of ``no_store``, the time-optimal bound's rows apart: a bound solve
has a wall-time cap, so a solve that ran out of time in one command and not in the other (the
machine was busier) differs in its own row whatever the store; those are counted in
``bound_rows_differing`` with the statuses.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICIES = """import numpy as np


def first(observation):
    return np.array([2.875], dtype=np.float32)


def second(observation):
    return np.array([6.4375], dtype=np.float32)
"""


def evaluate(policy: str, out: Path, options: list[str], env: dict, *extra: str) -> tuple[float, dict]:
    """Run one ``evaluate.py`` (its output discarded); its wall time (s) and ``results.json``."""
    command = [sys.executable, str(ROOT / "evaluate.py"), "policies", "--policy", policy, *options, "--out", str(out), *extra]
    start = time.perf_counter()
    subprocess.run(command, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    return wall, json.loads((out / "results.json").read_text())


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=10, help="N of --scenarios random:N")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--tuning", type=int, default=10, help="evaluate.py --tuning")
    parser.add_argument("--oracle-step", type=float, default=0.5, help="evaluate.py --oracle-step")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-bound", action="store_true", help="evaluate.py --no-bound")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    args = parser.parse_args(argv)
    options = ["--scenarios", f"random:{args.scenarios}", "--seed", str(args.seed), "--tuning", str(args.tuning),
               "--oracle-step", str(args.oracle_step), "--workers", str(args.workers), "--no-plots", "--no-progress",
               *(["--no-bound"] if args.no_bound else [])]
    with tempfile.TemporaryDirectory(prefix="bench-store-") as folder:
        tmp = Path(folder)
        (tmp / "constant_policies.py").write_text(POLICIES)
        p1, p2 = f"{tmp / 'constant_policies.py'}:first", f"{tmp / 'constant_policies.py'}:second"
        env = {**os.environ, "IMPC_GYM_STORE": str(tmp / "store")}
        warm = ["--scenarios", "random:1", "--seed", str(args.seed + 1), "--tuning", "1", "--oracle-step", "5",
                "--no-bound", "--no-plots", "--no-progress", "--workers", str(args.workers)]
        evaluate(p1, tmp / "warm", warm, env, "--no-store")  # the compiled controllers' cache, not the store
        first_wall, first = evaluate(p1, tmp / "first", options, env)
        second_wall, second = evaluate(p2, tmp / "second", options, env)
        bare_wall, bare = evaluate(p2, tmp / "no_store", options, env, "--no-store")
    def without_bound(result: dict) -> dict:
        return {"rows": [r for r in result["rows"] if r["method"] != "bound"],
                "summary": {k: v for k, v in result["summary"].items() if k != "bound"},
                "protocols": result["protocols"], "tuning": result["tuning"]}

    same = {key: value == without_bound(bare)[key] for key, value in without_bound(second).items()}
    bounds = [(a, b) for a, b in zip(second["rows"], bare["rows"]) if a["method"] == "bound" and a != b]
    figures = {
        "command": f"python evaluate.py policies --policy P {' '.join(options)} --out DIR",
        "first_s": round(first_wall, 2), "second_s": round(second_wall, 2), "no_store_s": round(bare_wall, 2),
        "ratio": round(second_wall / first_wall, 4),
        "evaluation_wall_time_s": {"first": first["wall_time_s"], "second": second["wall_time_s"],
                                   "no_store": bare["wall_time_s"]},
        "evaluation_ratio": round(second["wall_time_s"] / first["wall_time_s"], 4) if first["wall_time_s"] else None,
        "flight_store": {"first": first["flight_store"], "second": second["flight_store"]},
        "same_as_no_store": same,
        "bound_rows_differing": [{"scenario": a["scenario"], "stored": a["error"] or a["flight_time"],
                                  "no_store": b["error"] or b["flight_time"]} for a, b in bounds],
        "target_ratio": 0.10,
    }
    print(json.dumps(figures, indent=None if args.json else 1))
    return figures


if __name__ == "__main__":
    main()

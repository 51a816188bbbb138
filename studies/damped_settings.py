"""How the ``damped`` preset's free settings were chosen: MPC on 30 tuning scenarios.

    python studies/damped_settings.py            # a table (compiles each structure once: minutes)
    python studies/damped_settings.py --json

The choices the paper leaves open and the damped cascade adds are the control horizon ``N_u`` and the
velocity weight ``q_v``. They were chosen on the standard MPC alone (never on IMPC, never on the
evaluation scenarios): 30 scenarios of the default sampler from the tuning stream
(``SeedSequence(7, spawn_key=(0x7E4E,))``, disjoint from ``evaluate.py --seed 2026``'s), criterion
in this order: no crash, every target reached, smallest mean settling time (the flight stays within
1 cm to its end), then the smaller ``N_u`` (cheaper solves). The paper's circle is printed beside,
not used. Everything else keeps the paper's numbers (``N = 18``, ``Q = P = 1``, ``R = 0.1``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from impc_gym.controllers import make_controller, settings_from  # noqa: E402
from impc_gym.scenarios import ScenarioSampler, paper_scenario  # noqa: E402
from impc_gym.simulation import run_flight  # noqa: E402

CONTROL_HORIZONS = (6, 18)
VELOCITY_WEIGHTS = (0.1, 0.15, 0.2)


def tuning_scenarios(count: int = 30) -> list:
    rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(0x7E4E,)))
    return [ScenarioSampler().sample(rng) for _ in range(count)]


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON list")
    args = parser.parse_args(argv)
    scenarios = tuning_scenarios()
    paper = {**paper_scenario().to_dict(), "duration": 10.0}
    rows = []
    for control_horizon, velocity_weight in itertools.product(CONTROL_HORIZONS, VELOCITY_WEIGHTS):
        controller = make_controller("mpc", settings=settings_from(control_horizon=control_horizon,
                                                                   velocity_weight=velocity_weight))
        logs = [run_flight(s, controller) for s in scenarios]
        settle = [log.metrics["settling_time"] for log in logs]
        first = [log.metrics["flight_time"] for log in logs]
        circle = run_flight(paper, controller).metrics
        rows.append({"control_horizon": control_horizon, "velocity_weight": velocity_weight,
                     "crashed": sum(log.crashed for log in logs), "reached": sum(f is not None for f in first),
                     "mean_first_crossing": float(np.mean([f for f in first if f is not None])),
                     "mean_settling": float(np.mean([s for s in settle if s is not None])),
                     "settled": sum(s is not None for s in settle),
                     "paper_circle": [circle["flight_time"], circle["settling_time"]]})
        if not args.json:
            r = rows[-1]
            print(f"N_u {control_horizon:2d}  q_v {velocity_weight:4.2f}  crashed {r['crashed']}  reached {r['reached']}/30  "
                  f"settled {r['settled']}/30  mean first crossing {r['mean_first_crossing']:.3f} s  "
                  f"mean settling {r['mean_settling']:.3f} s  | paper circle {r['paper_circle']}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()

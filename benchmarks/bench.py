"""Controller benchmark: flight wall time, per-step solve time, speed-up over IPOPT, agreement with IPOPT.

    python benchmarks/bench.py                    # a table
    python benchmarks/bench.py --json             # one JSON object
    python benchmarks/bench.py --protocol tuned   # the tuned presets (impc_gym/tuned_presets.yml)

Figures (all on one core, in this process, medians over ``--repeats``):

* ``impc_flight_ms``, ``mpc_flight_ms``, ``lqr_flight_ms``: one paper-scenario flight of 5 s of the
  ``--protocol``'s baselines (:data:`impc_gym.experiments.evaluation.baselines.PROTOCOLS`: ``shared``, the default, flies the
  ``damped`` settings and IMPC at ``t_o = 2.4``; ``tuned`` the tuned presets, IMPC its best fixed
  ``J_i``); ``paper_literal_impc_flight_ms`` the IMPC flight with the ``paper_literal`` preset, the
  machine's yardstick whatever the protocol;
* ``reference_impc_flight_ms``: the same IMPC flight with every sub-problem solved by IPOPT
  (:class:`~impc_gym.controllers.cascade.ipopt_reference.ReferenceCascadeMPC`, tolerance 1e-12), and
  ``speedup_vs_ipopt`` = reference / fast, both measured here;
* ``max_input_diff``: replaying the IPOPT flight, the fast solver is handed the reference's state
  and memory at every control step; the largest input difference, as a fraction of ``u_max``;
  ``same_flight_time`` compares the two closed-loop flights (8 s scenario);
* ``solve_us``: median, 99th percentile and maximum of one ``compute`` call (all solves of a control
  step) per controller, and of the outer (position and altitude) solves alone (``outer_solve_us``);
* ``horizon_scaling``: IMPC flight time and median step time for N = 10, 18, 40, 80 (``N_u`` as the
  default, capped at N).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from impc_gym.controllers import MPCSettings, flown_settings, make_controller, settings_from  # noqa: E402
from impc_gym.controllers.cascade.ipopt_reference import ReferenceCascadeMPC, max_input_difference  # noqa: E402
from impc_gym.core.scenarios import Scenario, paper_scenario  # noqa: E402
from impc_gym.experiments.evaluation.baselines import PROTOCOLS  # noqa: E402
from impc_gym.simulation.flight import run_flight  # noqa: E402


def five_second_paper() -> Scenario:
    return Scenario.from_dict({**paper_scenario().to_dict(), "duration": 5.0})


def flight_ms(controller, scenario, repeats: int) -> float:
    run_flight(scenario, controller)  # warm-up (compilation is cached on disk)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run_flight(scenario, controller)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def flight_times_ms(controllers: dict, scenario, repeats: int) -> dict:
    """``{"<name>_flight_ms": median flight time}`` of each named controller, in order."""
    return {f"{name}_flight_ms": flight_ms(controller, scenario, repeats) for name, controller in controllers.items()}


def _percentiles(samples: list[float]) -> dict:
    samples = 1e6 * np.asarray(samples)
    return {"median": float(np.median(samples)), "p99": float(np.percentile(samples, 99)), "max": float(samples.max())}


def step_us(controller, scenario, method: str = "compute") -> dict:
    """Median, p99 and max (microseconds) of ``controller.<method>`` over one flight."""
    samples = []
    call = getattr(controller, method)

    def timed(*args):
        start = time.perf_counter()
        out = call(*args)
        samples.append(time.perf_counter() - start)
        return out

    setattr(controller, method, timed)
    try:
        run_flight(scenario, controller)
    finally:
        delattr(controller, method)
    return _percentiles(samples)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=15, help="flights per timing (median)")
    parser.add_argument("--horizons", type=int, nargs="*", default=[10, 18, 40, 80])
    parser.add_argument("--protocol", choices=sorted(PROTOCOLS), default="shared",
                        help="whose baselines fly: the shared weights or the tuned presets")
    args = parser.parse_args(argv)

    scenario = five_second_paper()
    baselines = PROTOCOLS[args.protocol]
    shared_t_o = 2.4 if args.protocol == "shared" else None
    impc_settings = flown_settings("impc", baselines["best_ji"].settings, shared_t_o)
    impc = make_controller("impc", settings=impc_settings)
    mpc, lqr = baselines["mpc"].build(), baselines["lqr"].build()
    literal = make_controller("impc", t_o=2.4, settings=settings_from("paper_literal"))
    reference = ReferenceCascadeMPC(settings=impc_settings)
    result = {
        "protocol": args.protocol,
        "presets": {role: baselines[role].preset for role in ("lqr", "mpc", "best_ji")},
        "impc_t_o": impc_settings.t_o,
        **flight_times_ms({"impc": impc, "mpc": mpc, "lqr": lqr, "paper_literal_impc": literal}, scenario, args.repeats),
        "reference_impc_flight_ms": flight_ms(reference, scenario, 2),
    }
    result["speedup_vs_ipopt"] = result["reference_impc_flight_ms"] / result["impc_flight_ms"]
    full = paper_scenario()
    reference_log = run_flight(full, reference)
    fast_log = run_flight(full, impc)
    result["max_input_diff"] = max_input_difference(impc, reference, reference_log)
    result["closed_loop_max_input_diff"] = float(np.abs(reference_log.inputs - fast_log.inputs).max() / impc.params.u_max)
    result["flight_time_fast"] = fast_log.flight_time
    result["flight_time_ipopt"] = reference_log.flight_time
    result["same_flight_time"] = fast_log.flight_time == reference_log.flight_time
    result["ipopt_failures"] = reference.ipopt_failures
    result["solve_us"] = {name: step_us(c, scenario) for name, c in (("impc", impc), ("mpc", mpc), ("lqr", lqr))}
    result["outer_solve_us"] = step_us(impc, scenario, "solve_outer")
    scaling = {}
    for n in args.horizons:
        settings = MPCSettings(horizon=n, control_horizon=min(n, MPCSettings().control_horizon))
        controller = make_controller("impc", t_o=2.4, settings=settings)
        scaling[str(n)] = {"flight_ms": flight_ms(controller, scenario, max(3, args.repeats // 3)),
                           "step_us_median": step_us(controller, scenario)["median"]}
    result["horizon_scaling"] = scaling

    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{'figure':34s} value")
        for key, value in result.items():
            if isinstance(value, dict):
                for sub, v in value.items():
                    print(f"{key + '.' + sub:34s} {json.dumps(v)}")
            else:
                print(f"{key:34s} {value:.6g}" if isinstance(value, float) else f"{key:34s} {value}")
        print(f"{'impc_flight_ms / paper_literal':34s} {result['impc_flight_ms'] / result['paper_literal_impc_flight_ms']:.3g}")
        print("targets: impc_flight_ms <= 40, speedup_vs_ipopt >= 30, max_input_diff <= 1e-4, same flight time")
    return result


if __name__ == "__main__":
    main()

"""Full-state NMPC benchmark: flight wall time, per-step solve time, speed-up over IPOPT, closed-loop agreement.

    python benchmarks/bench_nmpc.py            # a table
    python benchmarks/bench_nmpc.py --json     # one JSON object
    python benchmarks/bench_nmpc.py --protocol tuned   # the tuned presets (impc_gym/tuned_presets.yml)

Figures (one core, in this process; flight times are medians over ``--repeats``):

* ``nmpc_flight_ms``, ``nmpc_impc_flight_ms``: one paper-scenario flight of 5 s with the real-time
  iteration (:class:`~impc_gym.controllers.NMPC`: more iterations while the steps are
  large) of the ``--protocol``'s baselines (``shared``, the default: the NMPC's defaults, IMPC at
  ``t_o = 2.4``; ``tuned``: the tuned presets, IMPC its best fixed ``J_i``);
  ``paper_literal_impc_flight_ms`` the cascade's ``paper_literal`` IMPC flight, the machine's yardstick;
* ``reference_impc_flight_ms``: the same IMPC flight with every control step's problem solved by IPOPT
  to convergence (:class:`~impc_gym.controllers.nmpc.ipopt_reference.ReferenceNMPC`), and ``speedup_vs_ipopt`` =
  reference / fast;
* ``flight_time_fast``, ``flight_time_ipopt``, ``flight_time_difference``: the two closed loops' first
  crossings on the paper circle (8 s), and ``closed_loop_max_input_diff`` their largest input
  difference as a fraction of ``u_max``;
* ``solve_us``: median, 99th percentile and maximum of one ``compute`` call (observer, setup and its
  Gauss-Newton iterations: model, QP, line search) of the fast IMPC over the 5-s flight; the maximum
  is the first step, whose iterations leave the hover plan.

Targets: flight <= 200 ms, >= 10x IPOPT, flight times within 0.02 s, per-step p99 <= 5 ms.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench import five_second_paper, flight_ms, flight_times_ms, step_us  # noqa: E402

from impc_gym.controllers import flown_settings, make_controller, settings_from  # noqa: E402
from impc_gym.controllers.nmpc.ipopt_reference import ReferenceNMPC  # noqa: E402
from impc_gym.core.scenarios import paper_scenario  # noqa: E402
from impc_gym.experiments.evaluation.baselines import PROTOCOLS  # noqa: E402
from impc_gym.simulation.flight import run_flight  # noqa: E402


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=7, help="flights per timing (median)")
    parser.add_argument("--protocol", choices=sorted(PROTOCOLS), default="shared",
                        help="whose baselines fly: the shared weights or the tuned presets")
    args = parser.parse_args(argv)

    scenario = five_second_paper()
    baselines = PROTOCOLS[args.protocol]
    impc_settings = flown_settings("nmpc-impc", baselines["nmpc_best_ji"].settings,
                                   2.4 if args.protocol == "shared" else None)
    nmpc, impc = baselines["nmpc"].build(), make_controller("nmpc-impc", settings=impc_settings)
    reference = ReferenceNMPC(settings=impc_settings)
    literal = make_controller("impc", t_o=2.4, settings=settings_from("paper_literal"))
    result = {
        "protocol": args.protocol,
        "presets": {role: baselines[role].preset for role in ("nmpc", "nmpc_best_ji")},
        "impc_t_o": impc_settings.t_o,
        **flight_times_ms({"paper_literal_impc": literal, "nmpc": nmpc, "nmpc_impc": impc}, scenario, args.repeats),
        "reference_impc_flight_ms": flight_ms(reference, scenario, 1),
    }
    result["speedup_vs_ipopt"] = result["reference_impc_flight_ms"] / result["nmpc_impc_flight_ms"]
    full = paper_scenario()
    reference_log, fast_log = run_flight(full, reference), run_flight(full, impc)
    result["flight_time_fast"] = fast_log.flight_time
    result["flight_time_ipopt"] = reference_log.flight_time
    if fast_log.flight_time is not None and reference_log.flight_time is not None:
        # Rounded as the flight times are (to 1e-9 s), so that two control steps read 0.02, not 0.02 + 2e-17.
        result["flight_time_difference"] = round(abs(fast_log.flight_time - reference_log.flight_time), 9)
    result["closed_loop_max_input_diff"] = float(np.abs(reference_log.inputs - fast_log.inputs).max() / impc.params.u_max)
    result["ipopt_failures"] = reference.ipopt_failures
    result["solve_us"] = step_us(impc, scenario)

    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{'figure':30s} value")
        for key, value in result.items():
            print(f"{key:30s} {json.dumps(value) if isinstance(value, dict) else f'{value:.6g}' if isinstance(value, float) else value}")
        print(f"{'nmpc_impc_flight_ms / paper_literal':30s} "
              f"{result['nmpc_impc_flight_ms'] / result['paper_literal_impc_flight_ms']:.3g}")
        print("targets: nmpc_impc_flight_ms <= 200, speedup_vs_ipopt >= 10, flight_time_difference <= 0.02, "
              "solve_us.p99 <= 5000")
    return result


if __name__ == "__main__":
    main()

"""Why the cascade MPC takes the paper's circle in 3.3 s, not 3.0: its plan against its flight, and the
settings that would reach 3.0 s, flown.

    python studies/circle_diagnosis.py            # ~4 min here (each setting compiles once)
    python studies/circle_diagnosis.py --json

Three measurements on the paper's circle (10-s flight):

1. **Plan against flight.** At each of a few outer solves of the default MPC, the position MPC's
   predicted distance to the target over its horizon beside the flown one, and how far the predicted
   position is from the flown position. If the plan already holds the overshoot that costs the time,
   the model is not what is wrong.
2. **The settings that reach 3.0 s**, each one change to the ``damped`` preset and each rejected by
   the tuning scenarios (``studies/damped_settings.py``, rounds 5-7): first crossing, settling time,
   the largest tilt, and the largest altitude error after the first second.
3. **The full-state NMPC**, which plans thrust and tilt together: the same figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from impc_gym.controllers import make_controller, settings_from  # noqa: E402
from impc_gym.core.scenarios import Scenario, paper_scenario  # noqa: E402
from impc_gym.simulation.flight import run_flight  # noqa: E402

CANDIDATES: dict[str, dict] = {
    "damped (default)": {},
    "max_tilt 1.0": {"max_tilt": 1.0},
    "max_tilt 1.1": {"max_tilt": 1.1},
    "max_tilt 1.2": {"max_tilt": 1.2},
    "q_v 0.02, R 0.03": {"velocity_weight": 0.02, "r": 0.03},
    "q_v 0.02, R 0.01": {"velocity_weight": 0.02, "r": 0.01},
    "spread blocks, N_u 6": {"move_blocking": "spread"},
}
"""The settings flown in measurement 2 (``MPCSettings`` changes on the ``damped`` preset)."""

PLAN_TIMES = (0.8, 1.2, 1.5)
"""Flight times of the outer solves whose plans are compared with the flight, s."""


def circle() -> Scenario:
    return Scenario.from_dict({**paper_scenario().to_dict(), "duration": 10.0})


def flight_figures(log) -> dict:
    """First crossing, settling time, largest tilt and largest altitude error after 1 s (after the climb)."""
    tilt = np.arccos(np.cos(log.states[:, 3]) * np.cos(log.states[:, 4]))
    altitude_error = np.abs(log.states[100:, 2] - log.targets[100:, 2])
    return {"first_crossing": log.metrics["flight_time"], "settling": log.metrics["settling_time"],
            "max_tilt": float(tilt.max()), "max_altitude_error": float(altitude_error.max())}


def plan_against_flight(times: tuple[float, ...] = PLAN_TIMES) -> list[dict]:
    """The default MPC's position plans at the outer solves nearest ``times`` against its flight."""
    controller = make_controller("mpc")
    solves = []
    solve_outer = controller.solve_outer

    def recording(t, x):
        solve_outer(t, x)
        solves.append((t, controller._outer_z.copy(), controller._warm_outer.copy()))

    controller.solve_outer = recording
    log = run_flight(circle(), controller)
    problems = controller.problems
    n, n_pos = problems.s.horizon, problems.n_dec["position"]
    parameters = ca.SX.sym("p", problems.POSITION_STATE + 8 * n)
    decisions = ca.SX.sym("d", n_pos)
    states, _ = problems.position_rollout(parameters, decisions)
    rollout = ca.Function("rollout", [parameters, decisions], [ca.horzcat(*states)])
    setup = problems.step_functions["position_setup"]
    rows = []
    for wanted in times:
        t, z, plan = min(solves, key=lambda solve: abs(solve[0] - wanted))
        par = setup(z)[0]
        predicted = np.array(rollout(par, plan[:n_pos]))
        reference = np.array(problems._position_parameters(par)["ref"])
        steps = []
        for k in range(n):
            when = t + (k + 1) * problems.s.dt
            if when > log.times[-1]:
                break
            i = int(np.argmin(np.abs(log.times - when)))
            steps.append({"t": round(when, 2),
                          "planned_distance": float(np.linalg.norm(predicted[0:2, k] - reference[0:2, k])),
                          "flown_distance": float(np.linalg.norm(log.states[i, 0:2] - log.targets[i, 0:2])),
                          "plan_to_flight": float(np.linalg.norm(predicted[0:2, k] - log.states[i, 0:2]))})
        rows.append({"solve_time": round(t, 2), "steps": steps})
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    result = {"plans": plan_against_flight(),
              "settings": {name: flight_figures(run_flight(circle(), make_controller("mpc", settings=settings_from(
                  "damped", **changes)))) for name, changes in CANDIDATES.items()},
              "nmpc": flight_figures(run_flight(circle(), make_controller("nmpc")))}
    if args.json:
        print(json.dumps(result, indent=2))
        return result
    for plan in result["plans"]:
        print(f"plan of the solve at t = {plan['solve_time']} s (every third step): t, planned / flown distance to "
              "the target, planned position to flown position (m)")
        for step in plan["steps"][::3]:
            print(f"  {step['t']:5.2f}  {step['planned_distance']:.2f} / {step['flown_distance']:.2f}  "
                  f"{step['plan_to_flight']:.2f}")
    print("setting                 first crossing  settling  max tilt  max altitude error after 1 s")
    for name, row in [*result["settings"].items(), ("full-state NMPC", result["nmpc"])]:
        print(f"{name:22s}  {row['first_crossing']!s:>14}  {row['settling']!s:>8}  {row['max_tilt']:8.2f}  "
              f"{row['max_altitude_error']:.3f}")
    return result


if __name__ == "__main__":
    main()

"""How the ``damped`` preset's free settings were chosen: MPC on 30 tuning scenarios, in rounds.

    python studies/damped_settings.py                 # every round (compiles each structure once: ~30 min)
    python studies/damped_settings.py --round 4       # one round (6 min here; round 5: 4 min; round 6: 21 min; round 7: 8 min)
    python studies/damped_settings.py --json

The choices the paper leaves open and the damped cascade adds are the control horizon ``N_u``, the
velocity weight ``q_v``, the input weight ``R`` (the paper's 0.1 was set for its own planner, which had
no velocity weight and one move) and the position and altitude MPCs' horizon (the attitude MPC keeps
the paper's ``N = 18`` steps of 0.01 s, which set its closed-loop response). They were chosen on the
standard MPC alone (never on IMPC, never on the evaluation scenarios): 30 scenarios of the default
sampler from the tuning stream (``SeedSequence(7, spawn_key=(0x7E4E,))``, disjoint from
``evaluate.py --seed 2026``'s), criterion in this order: no crash, every target reached, smallest mean
settling time (the flight stays within 1 cm to its end), then the cheaper solve. Each round starts
from the previous round's choice. The paper's circle is printed beside, not used.

* Round 1: ``N_u`` in {6, 18} x ``q_v`` in {0.1, 0.15, 0.2}, ``R`` 0.1, ``N`` 18: ``N_u`` 6.
* Round 2: ``q_v`` in {0.02, 0.05, 0.1, 0.15} x ``R`` in {0.1, 0.05, 0.03, 0.02} (position and
  altitude MPCs; the attitude MPC keeps the paper's 0.1, see ``MPCSettings.attitude_r``), ``N_u`` 6.
  The three best (``q_v``/``R`` 0.05/0.02, 0.1/0.02, 0.1/0.03: 2.65-2.67 s) tie on 100 tuning scenarios
  (``--tie``); 0.1/0.03 is the cheapest to solve.
* Round 3: ``N`` in {18, 24, 30} steps of 0.05 s, and 15 steps of 0.1 s, at the round-2 choice; the
  attitude MPC keeps 18 steps. 30 has the smallest mean; against 18 on 100 tuning scenarios it
  settles 0.035 s sooner, CI [0.016, 0.076], not a tie: ``N = 30``.

* Round 4: the attitude MPC's ``attitude_r`` in {0.1, 0.05, 0.03} x ``yaw_weight`` in {0.3, 1, 3}
  at the round-3 choice, with one more criterion: the fast solver's inputs within
  :data:`AGREEMENT_LIMIT` of IPOPT's on the same problems along IPOPT's flights of three tuning
  scenarios (``benchmarks/bench.py`` certifies that on the paper flight alone, and the landed 0.3
  strayed 4.8e-4 ``u_max`` on tuning flights). Only ``yaw_weight`` 1 with ``attitude_r`` 0.1 or 0.05
  pass (7.5e-5, 7.6e-5); on 100 tuning scenarios they tie (+0.0015 s [-0.0014, +0.0042]) with the same
  solve, so the paper's 0.1 stays; against the landed 0.3 the yaw weight 1 settles 0.175 s sooner
  [0.117, 0.263]: ``yaw_weight = 1``.
* Round 5: the tilt cone ``max_tilt`` in {0.9, 1.0, 1.1, 1.2} rad at the round-4 choice (the
  position MPC's input unit is ``2 max_tilt / 4``, so a wider cone also weights the tilt less). The
  paper's circle is first crossed at 2.91 s with 1.2 against 3.36 s with 0.9, but on the tuning
  scenarios the wider cones are slower (mean settling 2.513 / 2.515 / 2.592 / 2.750 s) and only 0.9
  passes the agreement criterion (7.5e-5, then 1.7e-3, 1.9e-4, 4.3e-2 ``u_max``): ``max_tilt`` stays
  0.9. (Holding altitude at a tilt needs ``1 / cos(tilt)`` of the weight in thrust: with
  ``thrust_to_weight = 2.5`` the rotors can hold at most 1.16 rad at the nominal mass and 1.07 at
  mass scale 1.2; on the circle the 1.2 cone tilts to 1.29 rad with the rotors saturated.)

* Round 6: ``q_v`` x ``R`` again, round 2's grid at the round-5 choice (run after diagnostic flights
  of the paper's circle showed its tail shorten with ``q_v``; the choice uses the tuning scenarios
  alone). Best mean settling within the agreement limit: 0.05 / 0.02, 2.421 s (the landed 0.1 / 0.03:
  2.513 s); 0.05 / 0.03 (2.439 s) settles 100 tuning scenarios 0.035 s later [0.020, 0.054], and
  against the landed choice 0.05 / 0.02 settles them 0.135 s sooner [0.080, 0.189]. ``R`` 0.02 is
  the grid's edge, so ``R = 0.01`` was flown too: with ``q_v = 0.05`` it strays 3.8e-4 ``u_max`` from
  IPOPT, with ``q_v = 0.02`` (2.419 s) it ties on 100 tuning scenarios (-0.037 s [-0.080, +0.012])
  at a dearer solve: ``q_v = 0.05``, ``R = 0.02``. The paper's circle: 3.32 s (round 5's choice:
  3.36 s; 0.02 / 0.03 would cross at 2.97 s but settles the 30 tuning scenarios 0.054 s later, and
  100 of them 0.083 s later [0.049, 0.122]).

* Round 7: the move blocking (``MPCSettings.move_blocking``: the paper's one step per move with the
  last held to the horizon's end, or blocks spread over the horizon) x ``N_u`` in {4, 6, 10} at the
  round-6 choice. Spread blocks cross sooner (mean first crossing 2.30 s with ``N_u`` 4 or 6, against
  2.37 s) but leave the 1-cm ball again and settle later (2.563 / 2.555 s, and 2.0e-4 ``u_max`` from
  IPOPT with 6); spread with 10 moves settles in 2.422 s against the front-blocked 6 moves' 2.421 s
  at a dearer solve: ``N_u = 6`` with the paper's blocking stays.

``--tie`` compares candidates on 100 tuning scenarios (paired mean difference to the first, bootstrap
CI): a difference whose CI includes 0 is a tie, and ties go to the cheaper solve (CPU time printed).

    python studies/damped_settings.py --tie '{"velocity_weight": 0.05, "r": 0.02, "attitude_horizon": 18, "yaw_weight": 0.3}' \
        '{"velocity_weight": 0.1, "r": 0.03, "attitude_horizon": 18, "yaw_weight": 0.3}' \
        '{"velocity_weight": 0.1, "r": 0.02, "attitude_horizon": 18, "yaw_weight": 0.3}'
    python studies/damped_settings.py --tie '{"horizon": 18, "yaw_weight": 0.3, "velocity_weight": 0.1, "r": 0.03}' \
        '{"horizon": 30, "yaw_weight": 0.3, "velocity_weight": 0.1, "r": 0.03}'
    python studies/damped_settings.py --tie '{"attitude_r": 0.1, "yaw_weight": 1.0, "velocity_weight": 0.1, "r": 0.03}' \
        '{"attitude_r": 0.05, "yaw_weight": 1.0, "velocity_weight": 0.1, "r": 0.03}' \
        '{"attitude_r": 0.1, "yaw_weight": 0.3, "velocity_weight": 0.1, "r": 0.03}'
    python studies/damped_settings.py --tie '{"velocity_weight": 0.1, "r": 0.03}' '{"velocity_weight": 0.05, "r": 0.02}' \
        '{"velocity_weight": 0.05, "r": 0.03}'
    python studies/damped_settings.py --tie '{"velocity_weight": 0.05, "r": 0.02}' '{"velocity_weight": 0.05, "r": 0.03}'
    python studies/damped_settings.py --tie '{"velocity_weight": 0.05, "r": 0.02}' '{"velocity_weight": 0.02, "r": 0.01}'
    python studies/damped_settings.py --tie '{"velocity_weight": 0.05, "r": 0.02}' '{"velocity_weight": 0.02, "r": 0.03}'
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from impc_gym.controllers import make_controller, settings_from  # noqa: E402
from impc_gym.controllers.cascade.ipopt_reference import ReferenceCascadeMPC, max_input_difference  # noqa: E402
from impc_gym.core.scenarios import Scenario, ScenarioSampler, paper_scenario  # noqa: E402
from impc_gym.simulation.flight import run_flight  # noqa: E402

ATTITUDE_HORIZON = 18
"""The paper's N for the attitude MPC, kept whatever the outer horizon (it sets the inner loop)."""

ROUND_2_CHOICE = {"control_horizon": 6, "velocity_weight": 0.1, "r": 0.03}
ROUND_3_CHOICE = {**ROUND_2_CHOICE, "horizon": 30, "dt": 0.05, "attitude_horizon": ATTITUDE_HORIZON}
ROUND_4_CHOICE = {**ROUND_3_CHOICE, "attitude_r": 0.1, "yaw_weight": 1.0}
ROUND_5_CHOICE = {**ROUND_4_CHOICE, "max_tilt": 0.9}
ROUND_5_FIXED = {k: v for k, v in ROUND_5_CHOICE.items() if k not in ("velocity_weight", "r")}
"""What round 6 holds fixed: round 5's choice without the weights it searches again."""
ROUND_6_CHOICE = {**ROUND_5_CHOICE, "velocity_weight": 0.05, "r": 0.02}
ROUND_6_FIXED = {k: v for k, v in ROUND_6_CHOICE.items() if k != "control_horizon"}
"""What round 7 holds fixed: round 6's choice without the control horizon it searches again."""

AGREEMENT_LIMIT = 1e-4
"""Largest input difference to IPOPT (``u_max``) a candidate's solver may show (round 4): what
``benchmarks/bench.py`` certifies for the default controller."""

LANDED_YAW = {"yaw_weight": 0.3}
"""Rounds 1-3 ran before round 4 chose the yaw weight: their candidates keep the one of their time."""

ROUNDS: dict[int, list[dict]] = {
    1: [{"control_horizon": nu, "velocity_weight": qv, "r": 0.1, "horizon": 18, "attitude_horizon": ATTITUDE_HORIZON,
         **LANDED_YAW} for nu, qv in itertools.product((6, 18), (0.1, 0.15, 0.2))],
    2: [{"control_horizon": 6, "velocity_weight": qv, "r": r, "horizon": 18, "attitude_horizon": ATTITUDE_HORIZON,
         **LANDED_YAW} for qv, r in itertools.product((0.02, 0.05, 0.1, 0.15), (0.1, 0.05, 0.03, 0.02))],
    3: [{**ROUND_2_CHOICE, "horizon": n, "dt": dt, "attitude_horizon": ATTITUDE_HORIZON, **LANDED_YAW}
        for n, dt in ((18, 0.05), (24, 0.05), (30, 0.05), (15, 0.1))],
    4: [{**ROUND_3_CHOICE, "attitude_r": r, "yaw_weight": yaw}
        for r, yaw in itertools.product((0.1, 0.05, 0.03), (0.3, 1.0, 3.0))],
    5: [{**ROUND_4_CHOICE, "max_tilt": tilt} for tilt in (0.9, 1.0, 1.1, 1.2)],
    6: [{**ROUND_5_CHOICE, "velocity_weight": qv, "r": r}
        for qv, r in itertools.product((0.02, 0.05, 0.1, 0.15), (0.1, 0.05, 0.03, 0.02))]
       + [{**ROUND_5_CHOICE, "velocity_weight": qv, "r": 0.01} for qv in (0.02, 0.05)],  # beyond the grid's edge
    7: [{**ROUND_6_CHOICE, "move_blocking": blocking, "control_horizon": nu}
        for blocking, nu in itertools.product(("front", "spread"), (4, 6, 10))],
}
"""The candidates of each round (``MPCSettings`` fields on top of the ``damped`` preset)."""


def tuning_scenarios(count: int = 30) -> list:
    rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(0x7E4E,)))
    return [ScenarioSampler().sample(rng) for _ in range(count)]


def solver_agreement(changes: dict, scenarios: list) -> float:
    """Largest input difference (``u_max``) between the fast solver and IPOPT on the same problems,
    along IPOPT's flights of the first 5 s of ``scenarios``."""
    settings = settings_from("damped", **changes)
    fast, reference = make_controller("mpc", settings=settings), ReferenceCascadeMPC(settings=settings)
    worst = 0.0
    for scenario in scenarios:
        short = Scenario.from_dict({**scenario.to_dict(), "duration": 5.0})
        worst = max(worst, max_input_difference(fast, reference, run_flight(short, reference)))
    return worst


def measure(changes: dict, scenarios: list, paper: dict, agreement: bool = False) -> dict:
    """The tuning-set figures of the MPC with ``changes`` on the ``damped`` preset (with
    ``agreement``, also its :func:`solver_agreement` on the first three tuning scenarios)."""
    controller = make_controller("mpc", settings=settings_from("damped", **changes))
    logs = [run_flight(s, controller) for s in scenarios]
    settle = [log.metrics["settling_time"] for log in logs]
    first = [log.metrics["flight_time"] for log in logs]
    circle = run_flight(paper, controller).metrics
    row = {**changes, "crashed": sum(log.crashed for log in logs), "reached": sum(f is not None for f in first),
           "mean_first_crossing": float(np.mean([f for f in first if f is not None])),
           "mean_settling": float(np.mean([s for s in settle if s is not None])),
           "settled": sum(s is not None for s in settle),
           "paper_circle": [circle["flight_time"], circle["settling_time"]]}
    if agreement:
        row["max_input_difference"] = solver_agreement(changes, scenarios[:3])
    return row


def tie_break(candidates: list[dict], count: int = 100) -> dict:
    """Settling times of ``candidates`` (``MPCSettings`` changes on the ``damped`` preset) on ``count``
    tuning scenarios: each one's mean and CPU time for the set, and each one's paired difference to
    the first (s, mean and 95 % bootstrap CI)."""
    from scipy.stats import bootstrap

    scenarios = tuning_scenarios(count)
    rows = []
    for changes in candidates:
        controller = make_controller("mpc", settings=settings_from("damped", **changes))
        run_flight(scenarios[0], controller)  # compiled before the clock starts
        start = time.process_time()
        logs = [run_flight(s, controller) for s in scenarios]
        cpu = time.process_time() - start
        settling = np.array([np.nan if log.metrics["settling_time"] is None else log.metrics["settling_time"]
                             for log in logs])
        rows.append({**changes, "crashed": sum(log.crashed for log in logs), "settled": int(np.isfinite(settling).sum()),
                     "mean_settling": float(np.nanmean(settling)), "cpu_s": cpu, "settling": settling})
    for row in rows:
        difference = row["settling"] - rows[0]["settling"]
        both = np.isfinite(difference)
        if row is not rows[0]:
            interval = bootstrap((difference[both],), np.mean, n_resamples=5000, random_state=0).confidence_interval
            row["difference_to_first"] = [float(difference[both].mean()), float(interval.low), float(interval.high)]
    for row in rows:
        del row["settling"]
    return {"scenarios": count, "candidates": rows}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--round", type=int, choices=sorted(ROUNDS), nargs="*", default=sorted(ROUNDS),
                        help="rounds to run (default: all)")
    parser.add_argument("--tie", nargs="+", metavar="JSON",
                        help="instead of the rounds: candidates (JSON dicts of MPCSettings changes) compared on 100 "
                             "tuning scenarios, each against the first")
    parser.add_argument("--json", action="store_true", help="print one JSON list")
    args = parser.parse_args(argv)
    if args.tie:
        result = tie_break([json.loads(spec) for spec in args.tie])
        print(json.dumps(result, indent=2))
        return [result]
    scenarios = tuning_scenarios()
    paper = {**paper_scenario().to_dict(), "duration": 10.0}
    rows = []
    for number in args.round:
        for changes in ROUNDS[number]:
            rows.append({"round": number, **measure(changes, scenarios, paper, agreement=number >= 4)})
            if not args.json:
                r = rows[-1]
                shared = ({4: ROUND_3_CHOICE, 5: ROUND_4_CHOICE, 6: ROUND_5_FIXED, 7: ROUND_6_FIXED}.get(number)
                          or {"attitude_horizon": ATTITUDE_HORIZON, **LANDED_YAW})
                setting = "  ".join(f"{k} {v}" for k, v in changes.items() if k not in shared)
                agreement = f"  solver vs IPOPT {r['max_input_difference']:.1e} u_max" if number >= 4 else ""
                print(f"round {number}  {setting}  crashed {r['crashed']}  reached {r['reached']}/30  "
                      f"settled {r['settled']}/30  mean first crossing {r['mean_first_crossing']:.3f} s  "
                      f"mean settling {r['mean_settling']:.3f} s{agreement}  | paper circle {r['paper_circle']}",
                      flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()

"""A first look at pursuit: the same manoeuvring targets flown with the trajectory known and measured.

    python studies/pursuit_smoke.py                  # 20 pursuit scenarios, seed 2026, mpc and nmpc
    python studies/pursuit_smoke.py --n 50 --controllers lqr mpc

The scenarios are those of ``evaluate.py policies --scenarios random:N --seed S --sampler pursuit`` (the test
stream of the seed). Each is flown twice per controller: as drawn (``target_knowledge: measured``) and
with its knowledge fields removed (the trajectory known, as every other scenario). The table gives the
reach rate and the mean first crossing of each, and the paired difference on the scenarios both reach:
what not knowing the target's future costs that controller. A smoke measurement; the study is
``evaluate.py knowledge-cost`` (``docs/pursuit.md``).
"""

from __future__ import annotations

import argparse

import numpy as np

from impc_gym.controllers import make_controller
from impc_gym.core.scenarios import ScenarioSampler
from impc_gym.experiments.common.scenario_sets import random_scenarios
from impc_gym.experiments.studies.knowledge_cost import trajectory_twin
from impc_gym.simulation.flight import run_flight


def first_crossings(name: str, scenarios: list[dict]) -> np.ndarray:
    """First crossing of each scenario flown by controller ``name`` (NaN when never reached).

    Args:
        name: a controller of :func:`~impc_gym.controllers.make_controller`.
        scenarios: scenario dicts.
    """
    controller = make_controller(name)
    times = [run_flight(scenario, controller).flight_time for scenario in scenarios]
    return np.array([np.nan if t is None else t for t in times])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="scenarios drawn (default 20)")
    parser.add_argument("--seed", type=int, default=2026, help="seed of the scenario draw (default 2026)")
    parser.add_argument("--controllers", nargs="+", default=["mpc", "nmpc"], help="default: mpc nmpc")
    args = parser.parse_args(argv)
    measured = random_scenarios(args.n, args.seed, sampler=ScenarioSampler.preset("pursuit"))
    known = [trajectory_twin(scenario) for scenario in measured]
    print(f"pursuit sampler, {args.n} scenarios, seed {args.seed}; first crossing in s (mean over the reached)")
    print(f"{'controller':<11}{'knowledge':<12}{'reached':>9}{'first crossing':>16}{'paired cost':>13}")
    for name in args.controllers:
        with_future, without = first_crossings(name, known), first_crossings(name, measured)
        both = ~np.isnan(with_future) & ~np.isnan(without)
        cost = np.mean(without[both] - with_future[both]) if both.any() else np.nan
        for label, times, paired in (("trajectory", with_future, ""), ("measured", without, f"{cost:+.3f}")):
            reached = ~np.isnan(times)
            mean = np.mean(times[reached]) if reached.any() else np.nan
            print(f"{name:<11}{label:<12}{reached.sum():>5}/{len(times):<3}{mean:>16.3f}{paired:>13}")
    print("paired cost: mean (measured - trajectory) first crossing on the scenarios both reach")


if __name__ == "__main__":
    main()

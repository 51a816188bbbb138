"""Fly one scenario with each controller and plot the distance to the target.

    python examples/fly_controllers.py [--duration 8] [--out flights.png]
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from impc_gym.controllers import CONTROLLERS, make_controller  # noqa: E402
from impc_gym.simulation.flight import run_flight  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--duration", type=float, default=8.0, help="flight duration, s")
parser.add_argument("--out", default="flights.png", help="the figure to write")
args = parser.parse_args()

# a circle of 3 m radius flown in 8 s, started at rest 3 m from its first point
scenario = {"target": {"kind": "circle", "radius": 3.0, "period": 8.0}, "duration": args.duration}
fig, ax = plt.subplots(figsize=(7, 4))
for name in CONTROLLERS:
    log = run_flight(scenario, make_controller(name, t_o=2.0 if name in ("impc", "nmpc-impc") else None))
    distance = np.linalg.norm(log.states[:, :3] - log.targets[:, :3], axis=1)
    ax.semilogy(log.times, np.maximum(distance, 1e-4), label=f"{name}: flight time {log.metrics['flight_time']} s")
    print(name, log.summary())
ax.axhline(0.01, color="k", lw=0.8, ls="--")
ax.set_xlabel("t (s)")
ax.set_ylabel("distance to the target (m)")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(args.out, dpi=110)
print(f"wrote {args.out}")

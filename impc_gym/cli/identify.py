"""The attitude loop's identified response, printed (and plotted) for a preset's settings.

    python -m impc_gym.cli.identify            # the fit for the default settings
    python -m impc_gym.cli.identify --json --plot attitude_steps.png

Re-run it when the inner loop's settings change: the position MPC of the cascade plans on this fit
(:mod:`impc_gym.controllers.cascade.identification`).
"""

from __future__ import annotations

import argparse
import json

from impc_gym.controllers.cascade.identification import STEP_DURATION, identified_response, plot
from impc_gym.controllers.cascade.settings import PRESETS
from impc_gym.core.plant import QuadrotorParams


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description="Identify the attitude loop's closed-loop response and print the fit.")
    parser.add_argument("--preset", default="damped", choices=sorted(PRESETS), help="controller settings preset")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", metavar="PNG", help="write the measured steps against both fits")
    args = parser.parse_args(argv)
    identification = identified_response(QuadrotorParams(), PRESETS[args.preset])
    summary = identification.summary()
    if args.plot:
        plot(identification, args.plot)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        r = identification.response
        print(f"second order: gain {r.gain:.4f}, natural frequency {r.natural_frequency:.3f} rad/s, "
              f"damping {r.damping:.3f}; rms {1e3 * summary['rms']:.2f} mrad, max {1e3 * summary['max_error']:.2f} mrad")
        fo = summary["first_order"]
        print(f"first order:  gain {fo['gain']:.4f}, tau {fo['tau']:.4f} s; rms {1e3 * fo['rms']:.2f} mrad, "
              f"max {1e3 * fo['max_error']:.2f} mrad")
        print(f"steps: {list(identification.amplitudes)} rad on roll and pitch, {STEP_DURATION} s each")
    return summary


if __name__ == "__main__":
    main()

"""The ``impc-plot`` command: learning curves of training runs from their files, without flying anything.

    impc-plot runs/linucb-rand3000 runs/ppo-rand3000 --out curves.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from impc_gym.experiments.training.curves import plot_learning_curves

DESCRIPTION = "Learning curves of ``train.py`` runs from their files, without flying anything (``impc-plot``)."

def cli(argv: list[str] | None = None) -> int:
    """The ``impc-plot`` command."""
    p = argparse.ArgumentParser(prog="impc-plot", description=DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="RUN", help="train.py run directories")
    p.add_argument("--out", default="learning_curves.png", help="the PNG to write (default learning_curves.png)")
    p.add_argument("--window", type=int, default=None,
                   help="episodes of the running mean (default a fifth of each run's, at most 50)")
    args = p.parse_args(argv)
    if args.window is not None and args.window < 1:
        p.error(f"--window must be an integer >= 1, got {args.window}")
    if Path(args.out).suffix.lower() != ".png":
        p.error(f"--out {args.out}: must name a .png file")
    try:
        print(plot_learning_curves(args.runs, args.out, window=args.window))
    except ValueError as e:
        p.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(cli())

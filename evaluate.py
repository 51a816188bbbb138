"""Evaluate controllers. With no arguments: reproduce the paper (Tables I and II, the figures, and a
time-optimal bound) into ``results/paper/``.

    python evaluate.py                      # the paper's experiment, 10-s flights, t_o in {1, 2, 2.4, 5, 10}
    python evaluate.py --quick --out /tmp/r # a 3-s smoke run (t_o in {1, 2.4}, 20 bound intervals)
    python evaluate.py --duration 8 --t-o 1 2 3

The work is done by :func:`impc_gym.reproduction.reproduce_paper`; this file only parses arguments.
Later modes (e.g. evaluating a learned ``t_o`` policy) add their own options; when none of them is
given, the paper reproduction runs.
"""

from __future__ import annotations

import argparse
import sys

QUICK = {"duration": 3.0, "t_os": (1.0, 2.4), "bound_intervals": 20}


def build_parser() -> argparse.ArgumentParser:
    from impc_gym.reproduction import BOUND_INTERVALS, PAPER_DURATION, PAPER_T_OS

    parser = argparse.ArgumentParser(
        description="Reproduce the paper's experiment (default) and write tables and figures.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    paper = parser.add_argument_group("paper reproduction (the default mode)")
    paper.add_argument("--out", default="results/paper", help="output directory")
    paper.add_argument("--duration", type=float, default=None,
                       help=f"flight duration, s (default {PAPER_DURATION:g}; the paper's 8-s scenario is "
                            "lengthened so slower controllers can finish)")
    paper.add_argument("--t-o", dest="t_os", type=float, nargs="+", default=None,
                       help=f"IMPC t_o values (default {' '.join(f'{t:g}' for t in PAPER_T_OS)})")
    paper.add_argument("--bound-intervals", type=int, default=None,
                       help=f"shooting intervals of the time-optimal bound (default {BOUND_INTERVALS})")
    paper.add_argument("--quick", action="store_true",
                       help="short smoke run: duration 3 s, t_o in {1, 2.4}, 20 bound intervals "
                            "(explicit options still win)")
    paper.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def run_paper(args: argparse.Namespace) -> dict:
    from impc_gym.reproduction import BOUND_INTERVALS, PAPER_DURATION, PAPER_T_OS, reproduce_paper

    base = QUICK if args.quick else {"duration": PAPER_DURATION, "t_os": PAPER_T_OS, "bound_intervals": BOUND_INTERVALS}
    return reproduce_paper(
        args.out,
        duration=args.duration if args.duration is not None else base["duration"],
        t_os=args.t_os if args.t_os is not None else base["t_os"],
        bound_intervals=args.bound_intervals if args.bound_intervals is not None else base["bound_intervals"],
        progress=not args.no_progress,
        echo=True,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run_paper(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())

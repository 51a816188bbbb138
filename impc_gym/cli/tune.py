"""``impc-tune``: the controller tuning protocol's command line (:mod:`impc_gym.experiments.tuning.tuning` runs
the study and its docstring says what the protocol is)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from impc_gym.cli.exits import run_command, typed_command
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.tuning import tuning
from impc_gym.experiments.tuning.tuning import (
    DEFAULT_SCENARIOS,
    DEFAULT_TRIALS,
    DEFAULT_VALIDATION,
    SPACES_FILE,
    TuneConfig,
    tune,
)


def build_parser() -> argparse.ArgumentParser:
    """The options of ``impc-tune``."""
    parser = argparse.ArgumentParser(prog="impc-tune", description=tuning.__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--controller", required=True, help="an entry of --spaces: lqr, mpc, impc, nmpc, nmpc-impc")
    parser.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help="complete trials of the study")
    parser.add_argument("--scenarios", default=DEFAULT_SCENARIOS,
                        help="random:N (TUNE seed stream of --seed) or a JSON file of scenario dicts")
    parser.add_argument("--validation", type=int, default=DEFAULT_VALIDATION,
                        help="validation scenarios (VALIDATE seed stream of --seed) the chosen trial must fly, every "
                             "target reached and no crash")
    parser.add_argument("--seed", type=int, default=0, help="seed of the tuning scenarios and of the sampler")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (or a local Ray's CPUs)")
    parser.add_argument("--backend", choices=("process", "ray"), default="process", help="where the flights run")
    parser.add_argument("--address", default=None, help="with --backend ray: a running cluster's address")
    parser.add_argument("--out", default=None, help="the study folder (default runs/tune-<controller>)")
    parser.add_argument("--resume", action="store_true", help="continue the study in --out")
    parser.add_argument("--overwrite", action="store_true", help="move the study in --out aside and start afresh")
    parser.add_argument("--spaces", default=None,
                        help="the search-space file (when not given: the package's controller_spaces.yml)")
    parser.add_argument("--no-progress", action="store_true", help="no line per trial")
    parser.add_argument("--no-store", action="store_true",
                        help="fly every flight, neither reading nor writing the flight store ($IMPC_GYM_STORE, default "
                             "~/.cache/impc_gym/flights): same settings and scenario otherwise give the stored flight")
    return parser


def config_of(args: argparse.Namespace) -> TuneConfig:
    """The study the parsed command line ``args`` asks for."""
    return TuneConfig(controller=args.controller, out=Path(args.out or f"runs/tune-{args.controller}"),
                      trials=args.trials, scenarios=args.scenarios, validation=args.validation, seed=args.seed,
                      spaces=Path(args.spaces) if args.spaces else SPACES_FILE, store=not args.no_store,
                      run=RunOptions(workers=args.workers, backend=args.backend, address=args.address,
                                     progress=not args.no_progress, resume=args.resume, overwrite=args.overwrite))


def after_interrupt(args: argparse.Namespace, argv: list[str]) -> str:
    """What to do after the study of ``args`` (the command line ``argv``) was interrupted: resume it,
    or start it again when its folder holds no study yet."""
    out = Path(args.out or f"runs/tune-{args.controller}")
    if not (out / "study.json").is_file():
        return f"nothing to resume in {out}; start again with {typed_command(argv)}"
    return f"resume with {typed_command(argv, drop=('--overwrite',), add=('--resume',))}"


def cli(argv: list[str] | None = None) -> int:
    """``impc-tune``: ends as :func:`impc_gym.cli.exits.run_command` says (0 done, 2 a usage error in one
    line naming the option or file, 130 / 143 interrupted).

    Args:
        argv: the arguments (``None``: the command line's).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    return run_command("impc-tune", lambda: tune(config_of(args)), lambda: after_interrupt(args, argv))


if __name__ == "__main__":
    sys.exit(cli())

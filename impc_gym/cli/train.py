"""Train an agent to choose the IMPC time parameter ``t_o`` (``impc-train``, or ``python train.py`` in a checkout).

One run (:mod:`impc_gym.experiments.training.training`) in a run folder (:mod:`impc_gym.experiments.common.run_dir`),
or, with ``--seeds`` / ``--tune``, many ordinary runs each in its own folder
(:mod:`impc_gym.experiments.training.sweeps`). The command line becomes a checked
:class:`~impc_gym.experiments.common.run_config.RunConfig` before anything is written; every user error
is one line with exit code 2, an interrupt (Ctrl-C, SIGTERM) one line naming the command that resumes,
exit code 130 / 143 (:mod:`impc_gym.cli.exits`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from agents import AGENT_NAMES
from impc_gym.cli.arguments import folder_argument
from impc_gym.cli.exits import has_option, run_command, typed_command
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.run_config import (
    DEFAULT_ENV,
    DEFAULT_EVAL_EPISODES,
    DEFAULT_LOG_FOLDER,
    DEFAULT_STEPS,
    RunConfig,
    RunRequest,
    new_config,
)
from impc_gym.experiments.common.run_dir import has_checkpoint, held_files
from impc_gym.experiments.training import sweeps, training
from impc_gym.utils.files import check_output

RUN_OPTIONS = tuple(field.name for field in dataclasses.fields(RunRequest))
"""The options of the command line that configure a run (:class:`~impc_gym.experiments.common.run_config.RunRequest`)."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The parsed ``impc-train`` command line ``argv`` (default ``sys.argv[1:]``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", "--algo", choices=AGENT_NAMES, help="agent name (required unless --resume)")
    p.add_argument("--env", default=None, help=f"env id (default {DEFAULT_ENV})")
    p.add_argument("--steps", "-n", "--n-timesteps", type=int, default=None,
                   help=f"total steps = flights on FlightTime-v0 (default: n_timesteps of the hyperparameters, else "
                        f"{DEFAULT_STEPS})")
    p.add_argument("--seed", type=int, default=None, help="seed of agent and env (default 0)")
    p.add_argument("--n-envs", type=int, default=None, help="parallel envs for ppo/sac (SubprocVecEnv; default 1)")
    p.add_argument("--random-scenarios", action="store_true", default=None, help="scenario_sampler=True (default: the paper's scenario)")
    p.add_argument("--env-config", default=None, metavar="FILE",
                   help="YAML env keyword arguments (scenario_sampler, controller_settings), or the name of one of the "
                        "package's env_configs/, e.g. conservative")
    p.add_argument("--config", "-conf", "--conf-file", default=None,
                   help="YAML hyperparameters keyed by env id (default: the package's hyperparams/<agent>.yml)")
    p.add_argument("--out", type=folder_argument, default=None, help="run directory (default <log folder>/<agent>-<seed>)")
    p.add_argument("-f", "--log-folder", type=folder_argument, default=None,
                   help=f"folder of the default run directory <log folder>/<agent>-<seed> (default {DEFAULT_LOG_FOLDER})")
    p.add_argument("--tensorboard", action="store_true", default=None, help="tensorboard logs in <out>/tb (ppo/sac)")
    p.add_argument("-tb", "--tensorboard-log", type=folder_argument, default=None, metavar="DIR", help="tensorboard logs in DIR (ppo/sac)")
    p.add_argument("--eval-every", "--eval-freq", type=int, default=None, metavar="K",
                   help="fly the held-out scenarios at the first checkpoint past every K steps (default 0: never)")
    p.add_argument("--eval-episodes", type=int, default=None, metavar="N",
                   help=f"held-out scenarios of each evaluation (default {DEFAULT_EVAL_EPISODES})")
    p.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints (default 50)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run, after moving that run aside to <out>.old-N")
    p.add_argument("--no-progress-bar", action="store_true", help="no tqdm bar")
    many = p.add_argument_group("many runs (impc_gym.experiments.training.sweeps): a seed study or a hyperparameter search")
    many.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                      help="one run per seed, in <out>/seed-<SEED> (default out <log folder>/<agent>-seeds), and a "
                           "summary of their final evaluations (seeds.json, seeds.md)")
    many.add_argument("--tune", type=int, default=None, metavar="TRIALS",
                      help="an Optuna search of the agent's hyperparameters (impc_gym/search_spaces.yml) over TRIALS "
                           "runs, scored on held-out scenarios; writes trials.csv and best.yml into --out "
                           "(default <log folder>/<agent>-tune); --resume continues the study")
    many.add_argument("--backend", choices=("process", "ray"), default="process",
                      help="where the runs of --seeds / --tune go: a process pool of --workers, or Ray")
    many.add_argument("--workers", type=int, default=1,
                      help="runs at a time (processes, or the CPUs of a local Ray)")
    many.add_argument("--address", default=None, metavar="ADDR",
                      help="with --backend ray: a running Ray cluster's address (default: a local Ray)")
    return p.parse_args(argv)


def run_options(args: argparse.Namespace) -> dict:
    """The fields of :class:`~impc_gym.experiments.common.run_config.RunRequest` of the parsed
    command line ``args``."""
    return {key: getattr(args, key) for key in RUN_OPTIONS}


def run_options_of(args: argparse.Namespace) -> RunOptions:
    """Where the parsed command line ``args`` flies its runs and what it does with their folders."""
    return RunOptions(workers=args.workers, backend=args.backend, address=args.address,
                      progress=not args.no_progress_bar, resume=args.resume, overwrite=args.overwrite)


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """The checked configuration of the new run the parsed command line ``args`` asks for."""
    return new_config(RunRequest(**run_options(args)))


def main(argv: list[str] | None = None) -> dict:
    """One run (or, with ``--seeds`` / ``--tune``, many) of the command line ``argv``; returns the
    run's summary (a study's record)."""
    args = parse_args(argv)
    if args.seeds is not None or args.tune is not None:
        return study(args)
    run = run_options_of(args)
    run.single_process("a single training run (PPO / SAC take --n-envs; --seeds and --tune spread runs over workers)")
    if not args.resume:
        # the command line's own errors first: they need no folder
        return training.train(config_from_args(args), run)
    if args.out is None:
        raise ValueError("--resume needs --out (the run directory)")
    check_output(args.out, [], True, args.overwrite, "the run")
    return training.resume(args.out, args.agent, args.steps, run)


def study(args: argparse.Namespace) -> dict:
    """``--seeds`` or ``--tune`` of the parsed command line ``args``."""
    if args.seeds is not None and args.tune is not None:
        raise ValueError("--seeds and --tune: choose one (a search trains every trial with --seed)")
    options = {key: value for key, value in run_options(args).items() if key not in ("out", "log_folder")}
    where = sweeps.Study(out=args.out, log_folder=args.log_folder)
    if args.seeds is not None:
        return sweeps.seed_study(options, args.seeds, where, run_options_of(args))
    return sweeps.search(options, args.tune, where, run_options_of(args))


def prog() -> str:
    """The command's name as typed (``impc-train``, ``train.py``)."""
    return Path(sys.argv[0]).name or "impc-train"


def after_interrupt(argv: list[str]) -> str:
    """What to do after the command line ``argv`` was interrupted: resume it (``--resume``, the run
    folder named), or start it again when its single run's folder holds no checkpoint yet."""
    try:
        args = parse_args(argv)
        single = args.seeds is None and args.tune is None
        out = Path(args.out if args.out is not None else config_from_args(args).out) if single else None
    except (ValueError, SystemExit):  # interrupted before the command line was checked
        return f"start again with {typed_command(argv)}"
    if single and not has_checkpoint(out):  # what --resume needs; --overwrite moves the rest aside
        again = typed_command(argv, drop=("--resume",), add=("--overwrite",) if held_files(out) else ())
        return f"nothing to resume in {out} (no checkpoint yet); start again with {again}"
    named = argv if has_option(argv, "--out") or not single else [*argv, "--out", str(out)]
    return f"resume with {typed_command(named, drop=('--overwrite',), add=('--resume',))}"


def cli(argv: list[str] | None = None) -> int:
    """The ``impc-train`` command: :func:`main`, ending as :func:`impc_gym.cli.exits.run_command` says.

    Args:
        argv: the arguments (``None``: the command line's).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_command(prog(), lambda: main(argv), lambda: after_interrupt(argv))


if __name__ == "__main__":
    sys.exit(cli())

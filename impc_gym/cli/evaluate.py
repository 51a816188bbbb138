"""``impc-evaluate`` / ``python evaluate.py``: four commands, each with its own options.

* ``paper`` (also with no command): reproduce the paper (Tables I and II, the figures, a time-optimal
  bound) into ``results/paper`` (:func:`impc_gym.experiments.evaluation.reproduction.reproduce_paper`).
* ``policies``: learned ``t_o`` policies against the baselines, the oracle and the bound on a scenario
  set (:func:`impc_gym.experiments.evaluation.policy_eval.evaluate_policies`).
* ``landscape``: every scenario on a fine grid of IMPC settings, the oracle and the full-information
  ceilings (:func:`impc_gym.experiments.studies.landscape.run_landscape`).
* ``knowledge-cost``: every baseline on each scenario as drawn and with the target's trajectory
  known, paired (:func:`impc_gym.experiments.studies.knowledge_cost.run_knowledge_cost`).

This module only parses arguments; ``docs/cli.md`` lists every option and ``docs/evaluation.md`` shows
the commands at work. The old spellings (``--policy`` or ``--scenarios`` without a command,
``--landscape``, ``--knowledge-cost``) are refused with the command that replaces them. Every input
error is a one-line usage error (exit code 2); an interrupt names the command that resumes.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from impc_gym.cli.arguments import bounded, folder_argument
from impc_gym.cli.exits import run_command, typed_command
from impc_gym.core.scenarios import MAX_SCENARIOS, SAMPLER_PRESETS
from impc_gym.core.schedule import DEFAULT_T_O_GRID
from impc_gym.core.seeding import MAX_SEED
from impc_gym.envs.config import load_env_config, resolve_sampler
from impc_gym.experiments.common.grids import DEFAULT_ORACLE_STEP, MAX_GRID_POINTS
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.evaluation.policy_eval import (
    DEFAULT_BOUND_BUDGET,
    DEFAULT_BOUND_INTERVALS,
    DEFAULT_TUNING,
    EvaluationOptions,
    evaluate_policies,
)
from impc_gym.experiments.evaluation.reproduction import (
    BOUND_INTERVALS,
    PAPER_DURATION,
    PAPER_T_OS,
    PaperSetup,
    reproduce_paper,
)
from impc_gym.experiments.studies.knowledge_cost import run_knowledge_cost
from impc_gym.experiments.studies.landscape import LandscapeOptions, run_landscape
from impc_gym.experiments.studies.landscape_flights import ACTIONS, DEFAULT_T_O_STEP
from impc_gym.utils.files import check_writable_dir, output_lock
from impc_gym.utils.parallel import MAX_WORKERS

PAPER_QUICK = PaperSetup(duration=3.0, t_os=(1.0, 2.4), bound_intervals=20, sweep_t_os=(1.0, 5.0))
"""``paper --quick``: a 3-s smoke run."""
POLICY_QUICK = {"scenarios": "random:10", "tuning": 10, "oracle_step": 0.5, "no_bound": True}
"""``policies --quick``: a small scenario and tuning set, a coarse oracle grid, no bound (each where its
option is left at its default)."""
POLICY_FULL = "random:200"
"""The scenario set of the full protocol ``policies --quick`` prints the command of."""
EXAMPLES = {
    "paper": """examples:
  python evaluate.py                      # the paper's experiment, 10-s flights, t_o in {1, 2, 2.4, 5, 10}
  python evaluate.py --quick --out /tmp/r # a 3-s smoke run (t_o in {1, 2.4}, 20 bound intervals)
  python evaluate.py paper --duration 8 --t-o 1 2 3""",
    "policies": """examples:
  python evaluate.py policies --policy runs/linucb --policy runs/ppo --scenarios random:200 --seed 7 --workers 2
  python evaluate.py policies --scenarios paper --out /tmp/p     # baselines, oracle and bound only
  python evaluate.py policies --policy runs/ucb-0 --scenarios my.json  # a JSON list of scenario dicts
  python evaluate.py policies --policy logs/ppo/impc_gym-FlightTime-v0_1 --policy ppo.zip  # rl-zoo3, SB3
  python evaluate.py policies --policy examples/cleanrl_policy.py:CleanRLPolicy  # your code
  python evaluate.py policies --policy runs/linucb --quick --workers 2  # a quick look, then the full command
  python evaluate.py policies --scenarios random:10000 --backend ray --address HEAD:6379  # a Ray cluster""",
    "landscape": """examples:
  python evaluate.py landscape --scenarios random:80 --seed 2026 --workers 2 --out results/landscape
  python evaluate.py landscape --env-config paper_literal --sampler wide --scenarios random:60 --out /tmp/l
  python evaluate.py landscape --action schedule --scenarios random:40 --out /tmp/s
  python evaluate.py landscape --sampler pursuit --switch-at 1.0 --scenarios random:60 --out /tmp/w""",
    "knowledge-cost": """example:
  python evaluate.py knowledge-cost --sampler pursuit --scenarios random:200 --seed 2026 --workers 2""",
}
"""Each command's examples, the end of its ``--help``."""
OLD_SPELLINGS = {"--landscape": "landscape", "--knowledge-cost": "knowledge-cost", "--policy": "policies",
                 "--scenarios": "policies"}
"""Options that chose a mode before the commands existed, and the command each now is."""


# ---------------------------------------------------------------------------------------------- parsers
class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the options' help, the examples kept as written."""


def add_command(commands, name: str, help: str, description: str, parents=()) -> argparse.ArgumentParser:
    """The sub-parser of command ``name``, its examples at the end of its ``--help``."""
    return commands.add_parser(name, parents=list(parents), help=help, description=description,
                               epilog=EXAMPLES[name], formatter_class=HelpFormatter)


def scenario_options(default_scenarios: str) -> argparse.ArgumentParser:
    """The options that choose the scenarios and the env config (a parent parser)."""
    parent = argparse.ArgumentParser(add_help=False)
    group = parent.add_argument_group("scenarios")
    group.add_argument("--scenarios", default=default_scenarios, metavar="SPEC",
                       help="'paper', 'random:N' (ScenarioSampler, seed stream TEST of --seed) or a JSON file "
                            "with a list of scenario dicts")
    group.add_argument("--env-config", default=None, metavar="FILE",
                       help="YAML env kwargs (scenario_sampler, controller, controller_settings) for the scenarios "
                            "and every controller")
    group.add_argument("--sampler", default=None, metavar="NAME",
                       help="ScenarioSampler preset of random:N, one of " + ", ".join(map(repr, SAMPLER_PRESETS))
                            + "; replaces the env config's scenario_sampler")
    group.add_argument("--seed", type=bounded(int, 0, MAX_SEED), default=0, help="seed of random:N and of the tuning set")
    return parent


def run_options() -> argparse.ArgumentParser:
    """The options of :class:`~impc_gym.experiments.common.options.RunOptions` and the flight store (a
    parent parser)."""
    parent = argparse.ArgumentParser(add_help=False)
    group = parent.add_argument_group("running")
    group.add_argument("--workers", type=bounded(int, 1, MAX_WORKERS), default=1,
                       help="parallel processes, or with --backend ray the CPUs of a local Ray (results identical to 1)")
    group.add_argument("--backend", choices=("process", "ray"), default="process",
                       help="where the scenarios fly: a process pool of --workers, or Ray (tasks retried when a worker "
                            "dies; pip install 'impc-gym[ray]')")
    group.add_argument("--address", default=None, metavar="ADDR",
                       help="with --backend ray: the address of a running Ray cluster (e.g. HEAD:6379, or auto); "
                            "default: start a local Ray with --workers CPUs")
    group.add_argument("--resume", action="store_true",
                       help="reuse the scenarios an interrupted run in --out already flew (its tasks.jsonl)")
    group.add_argument("--overwrite", action="store_true",
                       help="move a run already in --out aside (to <out>.old-N) and start afresh")
    group.add_argument("--no-progress", action="store_true", help="no progress bar")
    group.add_argument("--no-store", action="store_true",
                       help="fly every flight, neither reading nor writing the flight store ($IMPC_GYM_STORE, "
                            "default ~/.cache/impc_gym/flights)")
    return parent


def add_out(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument("--out", type=folder_argument, default=default, help="output directory")


def fixed_t_o_options(parser: argparse.ArgumentParser) -> None:
    """The fixed ``t_o`` baselines and the tuning set that picks the best of them."""
    parser.add_argument("--t-o-grid", type=bounded(float, 0.0, 100.0), nargs="+", default=list(DEFAULT_T_O_GRID),
                        help="fixed IMPC t_o baselines, s")
    parser.add_argument("--tuning", type=bounded(int, 1, MAX_SCENARIOS), default=DEFAULT_TUNING,
                        help="size of the tuning set (random:M, seed stream TUNE of --seed) that picks the best fixed "
                             "t_o; for --scenarios paper the paper scenario itself")


def add_paper(commands) -> None:
    parser = add_command(commands, "paper", "reproduce the paper (the default command)",
                         "Reproduce the paper's experiment and write tables and figures.")
    add_out(parser, "results/paper")
    parser.add_argument("--duration", type=bounded(float, 0.0, 120.0, low_open=True), default=None,
                        help=f"flight duration, s (default {PAPER_DURATION:g}; the paper's 8-s scenario is lengthened "
                             "so slower controllers can finish)")
    parser.add_argument("--t-o", dest="t_os", type=bounded(float, 0.0, 100.0), nargs="+", default=None,
                        help=f"IMPC t_o values (default {' '.join(f'{t:g}' for t in PAPER_T_OS)})")
    parser.add_argument("--bound-intervals", type=bounded(int, 2, 1000), default=None,
                        help=f"shooting intervals of the time-optimal bound (default {BOUND_INTERVALS})")
    parser.add_argument("--quick", action="store_true",
                        help="short smoke run: duration 3 s, t_o in {1, 2.4}, 20 bound intervals (explicit options "
                             "still win)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(mode=run_paper, command_parser=parser)


def add_policies(commands) -> None:
    parser = add_command(commands, "policies", "learned t_o policies against the baselines, the oracle and the bound",
                         "Evaluate learned t_o policies (none: the baselines alone) on a scenario set.",
                         [scenario_options(POLICY_FULL), run_options()])
    add_out(parser, "results/policies")
    parser.add_argument("--policy", action="append", default=[], metavar="POLICY",
                        help="a train.py run directory (model.json or model.zip in it), an rl-zoo3 log folder or a "
                             "stable-baselines3 zip (read without unpickling), or module:NAME / FILE.py:NAME, a "
                             "function or class of yours mapping an observation to an action (your code, run because "
                             "you named it); repeatable")
    fixed_t_o_options(parser)
    parser.add_argument("--oracle-step", type=bounded(float, 0.0, 10.0, low_open=True), default=DEFAULT_ORACLE_STEP,
                        help="step of the oracle's t_o grid over 0.5..10 s (the fixed grid is added to it)")
    parser.add_argument("--bound-intervals", type=bounded(int, 2, 1000), default=DEFAULT_BOUND_INTERVALS,
                        help="shooting intervals of the time-optimal bound")
    parser.add_argument("--bound-budget", type=bounded(float, 0.0, 3600.0, low_open=True), default=DEFAULT_BOUND_BUDGET,
                        help="wall-time cap of each bound solve, s")
    parser.add_argument("--no-bound", action="store_true", help="skip the time-optimal bound")
    parser.add_argument("--no-plots", action="store_true", help="no figures")
    parser.add_argument("--quick", action="store_true",
                        help=f"a quick look: --scenarios {POLICY_QUICK['scenarios']} --tuning {POLICY_QUICK['tuning']} "
                             f"--oracle-step {POLICY_QUICK['oracle_step']} --no-bound (explicit options still win), "
                             "and the full protocol's command printed at the end")
    parser.set_defaults(mode=run_policies, command_parser=parser)


def add_landscape(commands) -> None:
    parser = add_command(commands, "landscape", "every scenario on a fine IMPC grid: the oracle and the ceilings",
                         "Fly every scenario on a fine IMPC grid and write curves, plots and the ceiling table.",
                         [scenario_options("random:60"), run_options()])
    add_out(parser, "results/landscape")
    parser.add_argument("--action", choices=ACTIONS, default="t_o",
                        help="the grid: t_o alone, or t_o x alpha x q_i (the extended action)")
    parser.add_argument("--t-o-step", type=bounded(float, 0.0, 10.0, low_open=True), default=DEFAULT_T_O_STEP,
                        help="step of the t_o grid over 0.5..10 s (action t_o)")
    parser.add_argument("--switch-at", type=bounded(float, 0.0, 120.0, low_open=True), default=None, metavar="T",
                        help="fly every arm with the controller settings' t_o until T s, then with its own, and fit the "
                             "ceilings on the adaptive env's observation at T (None: arms and features from t = 0)")
    parser.add_argument("--no-plots", action="store_true", help="no figures")
    parser.set_defaults(mode=run_landscape_command, command_parser=parser)


def add_knowledge_cost(commands) -> None:
    parser = add_command(commands, "knowledge-cost", "the cost of not knowing the target's future, per baseline",
                         "Fly every baseline of both protocols on each scenario as drawn (target measured) and with "
                         "the trajectory known, and write the paired cost per controller.",
                         [scenario_options("random:200"), run_options()])
    add_out(parser, "results/knowledge-cost")
    fixed_t_o_options(parser)
    parser.set_defaults(mode=run_knowledge_cost_command, command_parser=parser)


def build_parser() -> argparse.ArgumentParser:
    """The command line: one sub-parser per command."""
    parser = argparse.ArgumentParser(prog=prog(), description="Evaluate controllers and learned t_o policies.",
                                     epilog="With no command, the paper reproduction: evaluate.py [--quick] [--out DIR] "
                                            "... is evaluate.py paper [--quick] [--out DIR] ...; each command's --help "
                                            "lists its options.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (add_paper, add_policies, add_landscape, add_knowledge_cost):
        add(commands)
    return parser


COMMANDS = ("paper", "policies", "landscape", "knowledge-cost")


def prog() -> str:
    """The command's name as typed (``impc-evaluate``, ``evaluate.py``)."""
    return Path(sys.argv[0]).name or "impc-evaluate"


# ---------------------------------------------------------------------------------------------- commands
def run_of(args: argparse.Namespace) -> RunOptions:
    return RunOptions(workers=args.workers, backend=args.backend, address=args.address,
                      progress=not args.no_progress, resume=args.resume, overwrite=args.overwrite)


def env_kwargs_of(args: argparse.Namespace) -> dict | None:
    """The env kwargs of ``--env-config`` (``None`` without it) with ``--sampler`` in place of its
    ``scenario_sampler``."""
    env_kwargs = None if args.env_config is None else load_env_config(args.env_config)
    if args.sampler is not None:
        resolve_sampler(args.sampler)  # a bad name is a usage error here, naming the presets
        env_kwargs = {**(env_kwargs or {}), "scenario_sampler": args.sampler}
    return env_kwargs


def run_paper(args: argparse.Namespace) -> dict:
    """The paper reproduction of ``args``, its ``--out`` held (:func:`impc_gym.utils.files.output_lock`) and
    checked writable before anything flies; ``--quick``'s values where an option is not given."""
    base = PAPER_QUICK if args.quick else PaperSetup()
    setup = PaperSetup(duration=base.duration if args.duration is None else args.duration,
                       t_os=base.t_os if args.t_os is None else tuple(args.t_os),
                       bound_intervals=base.bound_intervals if args.bound_intervals is None else args.bound_intervals,
                       sweep_t_os=base.sweep_t_os)
    with output_lock(args.out):
        check_writable_dir(args.out)
        return reproduce_paper(args.out, setup, progress=not args.no_progress, echo=True)


def full_protocol_command(args: argparse.Namespace) -> str:
    """The command of the full evaluation that a ``--quick`` look stands in for: the same policies,
    env config, sampler, seed and workers on :data:`POLICY_FULL` (or the ``--scenarios`` given) with
    every other default."""
    words = ["python", "evaluate.py", "policies"]
    for policy in args.policy:
        words += ["--policy", policy]
    words += ["--scenarios", args.full_scenarios, "--seed", str(args.seed)]
    for option, value in (("--env-config", args.env_config), ("--sampler", args.sampler)):
        if value is not None:
            words += [option, value]
    if args.workers > 1:
        words += ["--workers", str(args.workers)]
    words += ["--out", str(args.out) + "-full"]
    return shlex.join(words)


def run_policies(args: argparse.Namespace) -> dict:
    options = EvaluationOptions(
        t_o_grid=tuple(args.t_o_grid), oracle_step=args.oracle_step, tuning=args.tuning, bound=not args.no_bound,
        bound_intervals=args.bound_intervals, bound_budget=args.bound_budget, echo=True, make_plots=not args.no_plots,
        env_kwargs=env_kwargs_of(args), store=not args.no_store)
    result = evaluate_policies(args.policy, args.scenarios, args.seed, args.out, options, run_of(args))
    if args.quick:
        print(f"A quick look ({args.scenarios}, tuning set {args.tuning}, oracle step {args.oracle_step:g} s"
              f"{', no bound' if args.no_bound else ''}). The full protocol:\n  {full_protocol_command(args)}")
    return result


def run_landscape_command(args: argparse.Namespace) -> dict:
    options = LandscapeOptions(action=args.action, t_o_step=args.t_o_step, switch_at=args.switch_at,
                               make_plots=not args.no_plots, echo=True, store=not args.no_store)
    return run_landscape(args.scenarios, args.seed, args.out, env_kwargs_of(args), options, run_of(args))


def run_knowledge_cost_command(args: argparse.Namespace) -> dict:
    options = EvaluationOptions(t_o_grid=tuple(args.t_o_grid), tuning=args.tuning, bound=False, echo=True,
                                make_plots=False, env_kwargs=env_kwargs_of(args), store=not args.no_store)
    return run_knowledge_cost(args.scenarios, args.seed, args.out, options, run_of(args), command=args.command_line)


# ---------------------------------------------------------------------------------------------- dispatch
def after_interrupt(args: argparse.Namespace) -> str:
    """What to do after ``args``' command was interrupted: resume it with ``--resume``, or start the
    paper reproduction (which has no ``--resume``) again."""
    if args.mode is run_paper:
        return f"start again with {typed_command(args.argv)}"
    return f"resume with {typed_command(args.argv, drop=('--overwrite',), add=('--resume',))}"


def refuse_old_spelling(parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """Exit with one line naming the command that replaces an old mode option of ``argv`` (given
    without a command)."""
    for word in argv:
        option = word.split("=", 1)[0]
        if option in OLD_SPELLINGS:
            command = OLD_SPELLINGS[option]
            rest = [w for w in argv if w not in ("--landscape", "--knowledge-cost")]
            new = [command, *("--action" if w == "--landscape-action" else w for w in rest)]
            parser.exit(2, f"{parser.prog}: error: {option} is the command '{command}' now: {typed_command(new)}\n")


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run its command; a code other than 0 as ``SystemExit``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    implicit = not argv or (argv[0] not in COMMANDS and argv[0] not in ("-h", "--help"))
    if implicit:
        refuse_old_spelling(parser, argv)
    args = parser.parse_args(["paper", *argv] if implicit else argv)
    args.argv = argv
    args.command_line = shlex.join(["python", "evaluate.py", *argv])
    for option, values in (("--t-o", getattr(args, "t_os", None)), ("--t-o-grid", getattr(args, "t_o_grid", None))):
        if values is not None and len(values) > MAX_GRID_POINTS:
            args.command_parser.error(f"{option}: {len(values)} values, at most {MAX_GRID_POINTS} are allowed")
    if args.mode is run_policies:
        args.full_scenarios = args.scenarios
        if args.quick:
            for key, value in POLICY_QUICK.items():
                if getattr(args, key) == args.command_parser.get_default(key):
                    setattr(args, key, value)
    code = run_command(parser.prog, lambda: args.mode(args), lambda: after_interrupt(args))
    if code:
        parser.exit(code)
    return 0


if __name__ == "__main__":
    sys.exit(main())

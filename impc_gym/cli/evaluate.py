"""Evaluate controllers. With no arguments: reproduce the paper (Tables I and II, the figures, and a
time-optimal bound) into ``results/paper/``.

    python evaluate.py                      # the paper's experiment, 10-s flights, t_o in {1, 2, 2.4, 5, 10}
    python evaluate.py --quick --out /tmp/r # a 3-s smoke run (t_o in {1, 2.4}, 20 bound intervals)
    python evaluate.py --duration 8 --t-o 1 2 3

The work is done by :func:`impc_gym.experiments.evaluation.reproduction.reproduce_paper`; this file only parses arguments.
Learned ``t_o`` policies (the work is done by :func:`impc_gym.experiments.evaluation.policy_eval.evaluate_policies`,
whose docstring lists the methods, the seed streams and the outputs):

    python evaluate.py --policy runs/linucb-rand --policy runs/ppo-rand --scenarios random:200 --seed 7 \
        --out results/policies --workers 2
    python evaluate.py --scenarios random:1000 --out results/big --backend ray --workers 2  # a local Ray
    python evaluate.py --scenarios random:10000 --out results/big --backend ray --address HEAD:6379  # a cluster
    python evaluate.py --scenarios paper --out /tmp/p           # baselines, oracle and bound only
    python evaluate.py --policy runs/ucb-0 --scenarios my.json  # a JSON list of scenario dicts
    python evaluate.py --policy logs/ppo/impc_gym-FlightTime-v0_1 --policy ppo.zip  # rl-zoo3, plain SB3
    python evaluate.py --policy examples/cleanrl_policy.py:CleanRLPolicy  # your code (agents/foreign.py)
    python evaluate.py --policy "examples/cleanrl_ppo.py:CleanRLActor?path=runs/RUN/actor.pt"  # a checkpoint
    python evaluate.py --policy model.zip   # SB3; a vecnormalize.pkl beside it (or model.zip?vecnormalize=FILE)
    python evaluate.py --policy runs/linucb --quick --workers 2  # a quick look first, then the printed full command

The ``t_o`` landscape (the work is done by :func:`impc_gym.experiments.studies.landscape.run_landscape`, whose docstring
says what is flown and computed):

    python evaluate.py --landscape --scenarios random:80 --seed 2026 --workers 2 --out results/landscape
    python evaluate.py --landscape --env-config paper_literal --sampler wide --scenarios random:60 --out /tmp/l
    python evaluate.py --landscape --landscape-action schedule --scenarios random:40 --out /tmp/s
    python evaluate.py --landscape --scenarios random:250 --backend ray --workers 2 --out /tmp/big  # 10,000 flights on Ray
    python evaluate.py --landscape --sampler pursuit --switch-at 1.0 --scenarios random:60 --out /tmp/w  # re-chosen at 1 s

The cost of not knowing the target's future (the work is done by
:func:`impc_gym.experiments.studies.knowledge_cost.run_knowledge_cost`): every baseline of both protocols flies each
scenario as drawn (measured) and with the trajectory known, paired per scenario:

    python evaluate.py --knowledge-cost --sampler pursuit --scenarios random:200 --seed 2026 --workers 2 \
        --out results/pursuit-knowledge

``--landscape`` and ``--knowledge-cost`` select their modes; otherwise ``--policy`` or ``--scenarios`` selects this mode; when neither is given, the paper reproduction runs.
In this mode ``--out`` is checked writable before anything flies, every finished scenario is appended
to ``<out>/tasks.jsonl`` at once (an interrupted evaluation keeps what it flew; ``--resume`` reuses
it), and an ``--out`` that holds an evaluation is refused unless ``--resume`` or ``--overwrite``
(which moves it aside to ``<out>.old-N`` once every input is checked). Every ``--out`` is held by one
command at a time (a second is refused, naming the first's pid). A scenario set holds at most
100,000 scenarios and a ``t_o`` grid at most 1000 points. Every input error is a one-line usage error
(exit code 2) naming the file, the item and the field; no file is read with pickle.

In every mode but the paper reproduction each flight is flown once: a flight already in the flight
store (:mod:`impc_gym.simulation.store`; ``$IMPC_GYM_STORE``, default ``~/.cache/impc_gym/flights``) with the
same engine, scenario and settings is taken from it, and ``results.json`` says how many
(``flight_store``); ``--no-store`` flies everything.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from impc_gym.cli.exits import run_command, typed_command
from impc_gym.core.scenarios import MAX_SCENARIOS, SAMPLER_PRESETS
from impc_gym.core.schedule import DEFAULT_T_O_GRID
from impc_gym.core.seeding import MAX_SEED
from impc_gym.envs.base import load_env_config, resolve_sampler
from impc_gym.experiments.common.grids import DEFAULT_ORACLE_STEP, MAX_GRID_POINTS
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
    SWEEP_T_OS,
    reproduce_paper,
)
from impc_gym.experiments.studies import knowledge_cost, landscape
from impc_gym.utils.files import check_writable_dir, folder_argument, output_lock
from impc_gym.utils.parallel import MAX_WORKERS

QUICK = {"duration": 3.0, "t_os": (1.0, 2.4), "bound_intervals": 20, "sweep_t_os": (1.0, 5.0)}
POLICY_QUICK = {"scenarios": "random:10", "tuning": 10, "oracle_step": 0.5, "no_bound": True}
"""``--quick`` with ``--policy`` / ``--scenarios``: a small scenario and tuning set, a coarse oracle grid,
no bound (each where its option is left at its default)."""
POLICY_FULL = "random:200"
"""The scenario set of the full protocol ``--quick`` prints the command of."""


def bounded(kind, low, high=None, low_open=False):
    """An argparse type: ``kind`` in ``[low, high]`` (``(low, ...`` with ``low_open``), else a CLI error
    that says what is allowed (argparse adds the option's name)."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        too_low = value <= low if low_open else value < low
        if value != value or too_low or (high is not None and value > high):
            interval = f"{'(' if low_open else '['}{low}, {high if high is not None else 'inf'}{']' if high else ')'}"
            raise argparse.ArgumentTypeError(f"{text} is outside the allowed range {interval}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description="Reproduce the paper's experiment (default) and write tables and figures.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    paper = parser.add_argument_group("paper reproduction (the default mode)")
    parser.add_argument("--out", type=folder_argument, default=None,
                        help="output directory (default results/paper, or results/policies with --policy/--scenarios)")
    paper.add_argument("--duration", type=bounded(float, 0.0, 120.0, low_open=True), default=None,
                       help=f"flight duration, s (default {PAPER_DURATION:g}; the paper's 8-s scenario is "
                            "lengthened so slower controllers can finish)")
    paper.add_argument("--t-o", dest="t_os", type=bounded(float, 0.0, 100.0), nargs="+", default=None,
                       help=f"IMPC t_o values (default {' '.join(f'{t:g}' for t in PAPER_T_OS)})")
    parser.add_argument("--bound-intervals", type=bounded(int, 2, 1000), default=None,
                        help=f"shooting intervals of the time-optimal bound (default {BOUND_INTERVALS}; "
                             f"{DEFAULT_BOUND_INTERVALS} with --policy/--scenarios)")
    paper.add_argument("--quick", action="store_true",
                       help="short smoke run: duration 3 s, t_o in {1, 2.4}, 20 bound intervals; with --policy / "
                            f"--scenarios: --scenarios {POLICY_QUICK['scenarios']} --tuning {POLICY_QUICK['tuning']} "
                            f"--oracle-step {POLICY_QUICK['oracle_step']} --no-bound, and the full protocol's command "
                            "printed at the end (explicit options still win)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    pol = parser.add_argument_group("learned-policy evaluation (with --policy and/or --scenarios)")
    pol.add_argument("--policy", action="append", default=[], metavar="POLICY",
                     help="a train.py run directory (model.json or model.zip in it), an rl-zoo3 log folder or a "
                          "stable-baselines3 zip (read without unpickling), or module:NAME / FILE.py:NAME, a "
                          "function or class of yours mapping an observation to an action (your code, run because "
                          "you named it); repeatable")
    pol.add_argument("--scenarios", default=None, metavar="SPEC",
                     help="'paper', 'random:N' (ScenarioSampler, seed stream TEST of --seed) or a JSON file "
                          "with a list of scenario dicts (default random:200 when --policy is given)")
    pol.add_argument("--env-config", default=None, metavar="FILE",
                     help="YAML env kwargs (scenario_sampler, controller_settings) for the scenarios and every "
                          "controller (default: those the --policy runs were trained with)")
    pol.add_argument("--seed", type=bounded(int, 0, MAX_SEED), default=0, help="seed of random:N and of the tuning set")
    pol.add_argument("--workers", type=bounded(int, 1, MAX_WORKERS), default=1,
                     help="parallel processes, or with --backend ray the CPUs of the local Ray (results identical to 1)")
    pol.add_argument("--backend", choices=("process", "ray"), default="process",
                     help="where the scenarios fly: a process pool of --workers, or Ray (tasks retried when a worker "
                          "dies; pip install 'impc-gym[ray]')")
    pol.add_argument("--address", default=None, metavar="ADDR",
                     help="with --backend ray: the address of a running Ray cluster (e.g. HEAD:6379, or auto); "
                          "default: start a local Ray with --workers CPUs")
    pol.add_argument("--t-o-grid", type=bounded(float, 0.0, 100.0), nargs="+", default=list(DEFAULT_T_O_GRID),
                     help="fixed IMPC t_o baselines, s")
    pol.add_argument("--oracle-step", type=bounded(float, 0.0, 10.0, low_open=True), default=DEFAULT_ORACLE_STEP,
                     help="step of the oracle's t_o grid over 0.5..10 s (the fixed grid is added to it)")
    pol.add_argument("--tuning", type=bounded(int, 1, MAX_SCENARIOS), default=DEFAULT_TUNING,
                     help="size of the tuning set (random:M, seed stream TUNE of --seed) that picks the best fixed "
                          "t_o; for --scenarios paper the paper scenario itself")
    pol.add_argument("--bound-budget", type=bounded(float, 0.0, 3600.0, low_open=True), default=DEFAULT_BOUND_BUDGET,
                     help="wall-time cap of each bound solve, s")
    pol.add_argument("--no-bound", action="store_true", help="skip the time-optimal bound")
    pol.add_argument("--no-plots", action="store_true", help="no figures")
    pol.add_argument("--sampler", default=None, metavar="NAME",
                     help="ScenarioSampler preset of random:N, one of " + ", ".join(map(repr, SAMPLER_PRESETS))
                          + " (impc_gym.core.scenarios.SAMPLER_PRESETS); replaces the env config's scenario_sampler")
    land = parser.add_argument_group("t_o landscape (with --landscape; --scenarios, --env-config, --sampler, --seed, "
                                     "--workers, --out, --resume, --overwrite, --no-plots as above)")
    land.add_argument("--landscape", action="store_true",
                      help="fly every scenario on a fine IMPC grid and write curves, plots and the ceiling table")
    land.add_argument("--landscape-action", choices=("t_o", "schedule"), default="t_o",
                      help="the grid: t_o alone, or t_o x alpha x q_i (the extended action)")
    land.add_argument("--t-o-step", type=bounded(float, 0.0, 10.0, low_open=True), default=0.25,
                      help="step of the t_o grid over 0.5..10 s (action t_o)")
    land.add_argument("--switch-at", type=bounded(float, 0.0, 120.0, low_open=True), default=None, metavar="T",
                      help="fly every arm with the controller settings' t_o until T s, then with its own, and fit the "
                           "ceilings on the adaptive env's observation at T (None: arms and features from t = 0)")
    cost = parser.add_argument_group("cost of not knowing the future (with --knowledge-cost; --scenarios, --env-config, "
                                     "--sampler, --seed, --workers, --backend, --address, --t-o-grid, --tuning, --out, "
                                     "--resume, --overwrite as above)")
    cost.add_argument("--knowledge-cost", action="store_true",
                      help="fly every baseline of both protocols on each scenario as drawn (target_knowledge "
                           "measured) and with the trajectory known, and write the paired cost per controller "
                           "(default --scenarios random:200, --out results/knowledge-cost)")
    pol.add_argument("--resume", action="store_true",
                     help="reuse the scenarios an interrupted evaluation in --out already flew (its tasks.jsonl)")
    pol.add_argument("--overwrite", action="store_true",
                     help="move an evaluation already in --out aside (to <out>.old-N) and start afresh")
    parser.add_argument("--no-store", action="store_true",
                        help="with --policy/--scenarios, --landscape or --knowledge-cost: fly every flight, neither "
                             "reading nor writing the flight store ($IMPC_GYM_STORE, default ~/.cache/impc_gym/flights)")
    return parser


def run_paper(args: argparse.Namespace) -> dict:
    """The paper reproduction of ``args``, its ``--out`` held (:func:`impc_gym.utils.files.output_lock`) and
    checked writable before anything flies."""
    base = QUICK if args.quick else {"duration": PAPER_DURATION, "t_os": PAPER_T_OS, "bound_intervals": BOUND_INTERVALS,
                                     "sweep_t_os": SWEEP_T_OS}
    out = args.out if args.out is not None else "results/paper"
    with output_lock(out):
        check_writable_dir(out)
        return reproduce_paper(
            out,
            duration=args.duration if args.duration is not None else base["duration"],
            t_os=args.t_os if args.t_os is not None else base["t_os"],
            bound_intervals=args.bound_intervals if args.bound_intervals is not None else base["bound_intervals"],
            sweep_t_os=base["sweep_t_os"],
            progress=not args.no_progress,
            echo=True,
        )


def env_kwargs_of(args: argparse.Namespace) -> dict | None:
    """The env kwargs of ``--env-config`` (``None`` without it) with ``--sampler`` in place of its
    ``scenario_sampler``."""
    env_kwargs = None if args.env_config is None else load_env_config(args.env_config)
    if args.sampler is not None:
        resolve_sampler(args.sampler)  # a bad name is a usage error here, naming the presets
        env_kwargs = {**(env_kwargs or {}), "scenario_sampler": args.sampler}
    return env_kwargs


def run_landscape(args: argparse.Namespace) -> dict:
    return landscape.run_landscape(args.scenarios or "random:60", args.seed, args.out or "results/landscape", env_kwargs_of(args),
                     action=args.landscape_action, t_o_step=args.t_o_step, workers=args.workers,
                     progress=not args.no_progress, echo=True, make_plots=not args.no_plots, resume=args.resume,
                     overwrite=args.overwrite, backend=args.backend, address=args.address, switch_at=args.switch_at,
                     store=not args.no_store)


def apply_policy_quick(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Put :data:`POLICY_QUICK` into ``args`` where the option has its default value."""
    for key, value in POLICY_QUICK.items():
        if getattr(args, key) == parser.get_default(key):
            setattr(args, key, value)


def full_protocol_command(args: argparse.Namespace) -> str:
    """The command of the full evaluation that a ``--quick`` look stands in for: the same policies,
    env config, sampler, seed and workers on :data:`POLICY_FULL` with every default."""
    words = ["python", "evaluate.py"]
    for policy in args.policy:
        words += ["--policy", policy]
    full = args.full_scenarios or POLICY_FULL
    words += ["--scenarios", full, "--seed", str(args.seed)]
    for option, value in (("--env-config", args.env_config), ("--sampler", args.sampler)):
        if value is not None:
            words += [option, value]
    if args.workers > 1:
        words += ["--workers", str(args.workers)]
    words += ["--out", str(args.out or "results/policies") + "-full"]
    return shlex.join(words)


def run_policies(args: argparse.Namespace) -> dict:
    options = EvaluationOptions(
        workers=args.workers, t_o_grid=tuple(args.t_o_grid), oracle_step=args.oracle_step, tuning=args.tuning,
        bound=not args.no_bound,
        bound_intervals=args.bound_intervals if args.bound_intervals is not None else DEFAULT_BOUND_INTERVALS,
        bound_budget=args.bound_budget, progress=not args.no_progress, echo=True, make_plots=not args.no_plots,
        env_kwargs=env_kwargs_of(args), resume=args.resume, overwrite=args.overwrite, backend=args.backend,
        address=args.address, store=not args.no_store)
    result = evaluate_policies(args.policy, args.scenarios or "random:200", args.seed,
                               args.out or "results/policies", options)
    if args.quick:
        print(f"A quick look ({args.scenarios}, tuning set {args.tuning}, oracle step {args.oracle_step:g} s"
              f"{', no bound' if args.no_bound else ''}). The full protocol:\n  {full_protocol_command(args)}")
    return result


def run_knowledge_cost(args: argparse.Namespace) -> dict:
    options = EvaluationOptions(
        workers=args.workers, t_o_grid=tuple(args.t_o_grid), tuning=args.tuning, bound=False,
        progress=not args.no_progress, echo=True, make_plots=False, env_kwargs=env_kwargs_of(args),
        resume=args.resume, overwrite=args.overwrite, backend=args.backend, address=args.address,
        store=not args.no_store)
    return knowledge_cost.run_knowledge_cost(args.scenarios or "random:200", args.seed,
                                             args.out or "results/knowledge-cost", options, command=args.command_line)


def run_mode(parser: argparse.ArgumentParser, mode, args: argparse.Namespace) -> int:
    """``mode(args)`` ending as :func:`impc_gym.cli.exits.run_command` says: a user error one line and
    exit code 2, an interrupt one line naming the command that resumes and 130 / 143 (a code other
    than 0 as ``SystemExit``)."""
    code = run_command(parser.prog, lambda: mode(args), lambda: after_interrupt(mode, args))
    if code:
        parser.exit(code)
    return 0


def after_interrupt(mode, args: argparse.Namespace) -> str:
    """What to do after ``mode(args)`` was interrupted: resume it with ``--resume``, or start the
    paper reproduction (which has no ``--resume``) again."""
    if mode is run_paper:
        return f"start again with {typed_command(args.argv)}"
    return f"resume with {typed_command(args.argv, drop=('--overwrite',), add=('--resume',))}"


def refuse_paper_options(parser: argparse.ArgumentParser, args: argparse.Namespace, mode: str) -> None:
    """A usage error when ``args`` hold an option of the paper reproduction alone, naming ``mode``."""
    paper_only = [o for o, v in (("--quick", args.quick), ("--duration", args.duration is not None),
                                 ("--t-o", args.t_os is not None)) if v]
    if paper_only:
        parser.error(f"{', '.join(paper_only)}: options of the paper reproduction, not of {mode}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else list(argv)
    args.command_line = shlex.join(["python", "evaluate.py", *args.argv])
    for option, values in (("--t-o", args.t_os), ("--t-o-grid", args.t_o_grid)):
        if values is not None and len(values) > MAX_GRID_POINTS:
            parser.error(f"{option}: {len(values)} values, at most {MAX_GRID_POINTS} are allowed")
    if args.knowledge_cost:
        if args.policy or args.landscape:
            parser.error("--knowledge-cost: flies the baselines only; --policy and --landscape are other runs")
        refuse_paper_options(parser, args, "--knowledge-cost")
        return run_mode(parser, run_knowledge_cost, args)
    if args.landscape:
        if args.policy:
            parser.error("--policy: evaluate policies and fly a landscape in separate runs")
        return run_mode(parser, run_landscape, args)
    if args.policy or args.scenarios is not None:
        quick, args.quick = args.quick, False
        refuse_paper_options(parser, args, "--policy/--scenarios")
        args.quick, args.full_scenarios = quick, args.scenarios
        if quick:
            apply_policy_quick(parser, args)
        return run_mode(parser, run_policies, args)
    if args.backend != "process" or args.address is not None:
        parser.error("--backend, --address: options of --policy/--scenarios, not of the paper reproduction")
    if args.resume or args.overwrite or args.no_store:
        parser.error("--resume, --overwrite, --no-store: options of --policy/--scenarios, not of the paper reproduction")
    return run_mode(parser, run_paper, args)


if __name__ == "__main__":
    sys.exit(main())

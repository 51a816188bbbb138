"""Many training runs: a seed study (``train.py --seeds``) and a hyperparameter search (``train.py --tune``).

    impc-train --agent linucb --random-scenarios --steps 600 --seeds 0 1 2 3 --backend ray --workers 2 --out runs/linucb-seeds
    impc-train --agent linucb --random-scenarios --steps 600 --tune 20 --backend ray --workers 2 --out runs/linucb-tune
    impc-train --agent linucb --random-scenarios --steps 600 --tune 20 --out runs/linucb-tune --resume  # continue the study

Every run is an ordinary ``train.py`` run (:func:`impc_gym.train.run`) in its own folder, flown as a
task of :func:`impc_gym.utils.parallel.map_tasks` (``--backend process`` with ``--workers`` processes, or
``--backend ray`` on a local Ray or the cluster at ``--address``). Each run is scored by its *final
evaluation*: the last row of its ``eval.csv``, the greedy policy on the run's held-out scenarios
(``--eval-episodes`` of them from the EVAL seed stream, never trained on); ``--eval-every`` defaults
to the run's steps here (one evaluation, at the end).

Seeds: ``<out>/seed-<S>`` per seed; ``<out>/seeds.json`` and ``seeds.md`` hold each run's final
evaluation and, across the seeds, the mean with its 95 % BCa bootstrap interval
(:func:`impc_gym.experiments.stats.bootstrap_mean`) of the mean reward, success rate and flight time. Each
seed draws its own training and held-out scenarios, so the interval covers both sources of spread.

Search: an Optuna study (TPE sampler seeded with ``--seed``; ``<out>/study.db``, SQLite) over the
agent's search space in ``impc_gym/search_spaces.yml`` (:data:`SEARCH_SPACES`); the hyperparameters
not searched keep their values of ``--config`` / ``hyperparams/<agent>.yml``. Every trial trains with
the same ``--seed`` (the same training and held-out scenarios, so trials differ by their
hyperparameters only) in ``<out>/trial-<N>``, from its hyperparameter file ``<out>/trial-<N>.yml``;
its objective is the final evaluation's mean reward. ``--workers`` trials are asked at a time
(Optuna's ask-and-tell) and run in parallel. ``<out>/trials.csv`` (every trial: number, state,
objective, evaluation, hyperparameters) and ``<out>/best.yml`` (the best trial's hyperparameter
file, usable as ``train.py --config``) are rewritten after each round. A trial whose run fails is
recorded as failed with its error and counts towards ``--tune``.

An ``--out`` that holds anything is refused unless ``--resume`` (continue: runs with a checkpoint
resume from it, runs that stopped before one start again after being moved aside, a search asks
for the trials still missing; trials left running by a kill are marked failed) or ``--overwrite``
(move the whole folder aside to ``<out>.old-N``). A run retried on another worker (its worker died)
continues the same way. On a Ray cluster each run writes its folder from the node it trains on:
``--out`` must be on a filesystem every node shares.
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import yaml

from impc_gym.experiments.optuna_space import check_distribution, import_optuna, suggest
from impc_gym.utils.files import atomic_write_text, check_output, output_lock, prepare_output, read_yaml, strict_json

SEARCH_SPACES = Path(__file__).resolve().parent / "search_spaces.yml"
STUDY_NAME = "impc-tune"
SUMMARY_KEYS = ("mean_reward", "success_rate", "mean_flight_time")
MAX_RUNS = 10_000
"""Most runs of one study (``--seeds`` given, ``--tune`` trials)."""


# ---------------------------------------------------------------------------------------------- one run
def final_evaluation(out: Path) -> dict:
    """The last row of the run's ``eval.csv``: its final evaluation on the held-out scenarios."""
    from impc_gym.train import EVAL_COLUMNS, parse_rows

    rows = parse_rows(out / "eval.csv", EVAL_COLUMNS, "increasing")[0]
    if not rows:
        raise ValueError(f"{out / 'eval.csv'}: no evaluation row (the run did not finish)")
    return rows[-1]


def run_one(task: dict) -> dict:
    """A task of :func:`impc_gym.utils.parallel.map_tasks`: the train.py run of ``task["args"]`` (a dict of
    parsed command-line arguments), continued from its checkpoint when its folder holds one (a study
    resumed, or this task retried after its worker died), started again when it holds a run without
    one; returns ``{"summary": train's summary, "final": its final evaluation}``."""
    from impc_gym import train

    args = dict(task["args"])
    out = Path(args["out"])
    if (out / "checkpoint" / "state.json").is_file():
        args.update(resume=True, overwrite=False)
    elif train.holds_run(out):
        args.update(resume=False, overwrite=True)
    summary = train.run(argparse.Namespace(**args))
    return {"summary": summary, "final": final_evaluation(out)}


def run_args(args: argparse.Namespace, out: Path, **changes) -> dict:
    """The arguments of one run of the study: the command line's, in ``out``, with ``changes``; checked
    by train.py's own configuration (``ValueError`` before anything is written)."""
    from impc_gym import train

    one = {**vars(args), "seeds": None, "tune": None, "backend": "process", "address": None, "workers": 1,
           "resume": False, "overwrite": False, "log_folder": None, "out": str(out), "no_progress_bar": True, **changes}
    if one["eval_every"] == 0:
        raise ValueError("--seeds / --tune score each run by its final evaluation: --eval-every must be >= 1 "
                         "(by default the run's steps: one evaluation, at the end)")
    cfg = train.resolve_config(argparse.Namespace(**one))
    if one["eval_every"] is None:
        one["eval_every"] = cfg["steps"]
    return one


def study_dir(args: argparse.Namespace, kind: str) -> Path:
    """``--out`` (default ``<log folder>/<agent>-<kind>``); nothing in it is read here."""
    from impc_gym.train import DEFAULT_LOG_FOLDER

    if args.agent is None:
        raise ValueError("--agent is required with --seeds / --tune")
    if args.out is not None and args.log_folder is not None:
        raise ValueError("--out names the study's folder, -f/--log-folder the folder of the default one: choose one")
    return Path(args.out or Path(args.log_folder or DEFAULT_LOG_FOLDER) / f"{args.agent}-{kind}")


def backend_of(args: argparse.Namespace):
    from impc_gym.utils.parallel import Backend, import_ray

    backend = Backend(args.backend, args.workers, args.address)
    if backend.name == "ray":
        import_ray()
    return backend


def main(args: argparse.Namespace) -> dict:
    """``train.py --seeds`` or ``--tune`` of the parsed command line, its ``--out`` held for the whole
    study (:func:`impc_gym.utils.files.output_lock`); a folder holding anything is refused unless ``--resume``
    or ``--overwrite`` (which moves it aside once every input is checked)."""
    from impc_gym.train import held_files

    if args.seeds is not None and args.tune is not None:
        raise ValueError("--seeds and --tune: choose one (a search trains every trial with --seed)")
    # absolute: the runs' folders inside it stay right when "--out ." is moved aside
    with output_lock(study_dir(args, "seeds" if args.seeds is not None else "tune")) as out:
        held = held_files(out)
        check_output(out, held, args.resume, args.overwrite, "a study")
        return seed_study(args, out, held) if args.seeds is not None else search(args, out, held)


# ---------------------------------------------------------------------------------------------- seeds
def seed_study(args: argparse.Namespace, out: Path, held: list[str]) -> dict:
    """One run per seed of ``args.seeds`` and the summary across seeds (module docstring), in the
    study folder ``out``, which holds ``held`` (:func:`main`)."""
    from impc_gym.experiments.stats import bootstrap_mean
    from impc_gym.utils.parallel import map_tasks
    from impc_gym.utils.progress import progress_bar

    seeds = list(args.seeds)
    if len(set(seeds)) != len(seeds) or min(seeds) < 0 or len(seeds) > MAX_RUNS:
        raise ValueError(f"--seeds must be at most {MAX_RUNS} distinct integers >= 0, got {len(seeds)}: "
                         f"{seeds[:10]}{' ...' if len(seeds) > 10 else ''}")
    backend = backend_of(args)
    tasks = [{"args": run_args(args, out / f"seed-{s}", seed=s)} for s in seeds]
    prepare_output(out, held, args.overwrite, "a study")
    bar = progress_bar(len(tasks), f"{args.agent} seeds", "run", not args.no_progress_bar)
    try:
        results = map_tasks(run_one, tasks, backend, on_result=lambda i, r: bar.update(1),
                            on_failure=lambda i, e: {"error": f"{type(e).__name__}: {e}"})
    finally:
        bar.close()
    runs = [{"seed": s, "out": t["args"]["out"], **({"final": r["final"], "wall_time_s": r["summary"]["wall_time_s"]}
                                                   if "final" in r else {"error": r["error"]})}
            for s, t, r in zip(seeds, tasks, results)]
    done = [r["final"] for r in runs if "final" in r]
    summary = {"agent": args.agent, "seeds": seeds, "backend": backend.describe(), "runs": runs,
               "failed": len(runs) - len(done),
               "across_seeds": {k: bootstrap_mean([d[k] for d in done]) for k in SUMMARY_KEYS}}
    md = seeds_markdown(summary)
    atomic_write_text(out / "seeds.json", strict_json(summary, indent=1))
    atomic_write_text(out / "seeds.md", md)
    print(md, end="")
    return summary


def seeds_markdown(summary: dict) -> str:
    def num(v, fmt="{:.3f}"):
        return "—" if v is None else fmt.format(v)

    lines = [f"# Seed study: {summary['agent']}, seeds {' '.join(map(str, summary['seeds']))} ({summary['backend']})", "",
             "Final evaluation of each run (greedy policy on its held-out scenarios, the last row of its eval.csv).", "",
             "| seed | step | mean reward | success rate | mean flight time (s) | mean t_o (s) | run |",
             "|---|---|---|---|---|---|---|"]
    for r in summary["runs"]:
        if "error" in r:
            lines.append(f"| {r['seed']} | failed: {r['error']} | | | | | `{r['out']}` |")
            continue
        f = r["final"]
        lines.append(f"| {r['seed']} | {f['step']} | {num(f['mean_reward'])} | {num(f['success_rate'], '{:.0%}')} | "
                     f"{num(f['mean_flight_time'])} | {num(f['mean_t_o'])} | `{r['out']}` |")
    lines += ["", "Across seeds, mean [95 % BCa bootstrap interval] (n runs):", ""]
    for key, c in summary["across_seeds"].items():
        text = "—" if c is None else f"{c['mean']:.3f} [{num(c['lo'])}, {num(c['hi'])}] (n = {c['n']})"
        lines.append(f"* {key.replace('_', ' ')}: {text}")
    if summary["failed"]:
        lines += ["", f"{summary['failed']} run(s) failed (above)."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------- search
def search_space(agent: str, path: str | Path = SEARCH_SPACES) -> dict:
    """``{hyperparameter: distribution}`` of ``agent`` in the search-space file, checked: a bad entry is
    a ``ValueError`` naming the file, the agent, the hyperparameter and the field."""
    data = read_yaml(path, "search-space file") or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: must map agent names to search spaces, got {type(data).__name__}")
    if agent not in data:
        raise ValueError(f"{path}: no search space for agent {agent!r}; agents with one: {sorted(data)}")
    space = data[agent]
    if not isinstance(space, dict) or not space:
        raise ValueError(f"{path}: {agent}: must map hyperparameters to distributions")
    for name, spec in space.items():
        check_distribution(f"{path}: {agent}: {name}", spec)
    return space


def search(args: argparse.Namespace, out: Path, held: list[str]) -> dict:
    """The Optuna study of ``args.tune`` trials (module docstring) in the study folder ``out``, which
    holds ``held`` (:func:`main`); returns the best trial's record."""
    from impc_gym import train
    from impc_gym.utils.parallel import map_tasks

    optuna = import_optuna()
    if not 1 <= args.tune <= MAX_RUNS:
        raise ValueError(f"--tune must be an integer in [1, {MAX_RUNS}], got {args.tune}")
    space = search_space(args.agent)
    backend = backend_of(args)
    env_id = train.check_env_id(args.env or train.DEFAULT_ENV, "--env")
    section = train.load_hyperparams(args.config, args.agent, env_id)
    seed = 0 if args.seed is None else args.seed
    if args.resume and not (out / "study.db").is_file():
        raise ValueError(f"--resume: {out / 'study.db'} does not exist (no study in {out})")
    run_args(args, out / "trial-check", seed=seed)  # the command line's errors before the study starts
    prepare_output(out, held, args.overwrite, "a study")
    study = optuna.create_study(study_name=STUDY_NAME, storage=f"sqlite:///{out / 'study.db'}", direction="maximize",
                                sampler=optuna.samplers.TPESampler(seed=seed), load_if_exists=True)
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL)  # left running by a killed session
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
    while (done := len(study.get_trials(deepcopy=False, states=finished))) < args.tune:
        trials = [study.ask() for _ in range(min(args.workers, args.tune - done))]
        tasks = []
        for trial in trials:
            params = suggest(trial, space)
            config = out / f"trial-{trial.number:04d}.yml"
            atomic_write_text(config, yaml.safe_dump({env_id: {**section, **params}}, sort_keys=False))
            trial.set_user_attr("run", str(out / f"trial-{trial.number:04d}"))
            tasks.append({"args": run_args(args, out / f"trial-{trial.number:04d}", seed=seed, config=str(config))})
        results = map_tasks(run_one, tasks, backend, on_failure=lambda i, e: {"error": f"{type(e).__name__}: {e}"})
        for trial, result in zip(trials, results):
            if "error" in result or result["final"]["mean_reward"] is None:
                trial.set_user_attr("error", result.get("error", "no final evaluation"))
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                continue
            for key in SUMMARY_KEYS:
                trial.set_user_attr(key, result["final"][key])
            study.tell(trial, result["final"]["mean_reward"])
        write_search_results(study, out, env_id, section)
    write_search_results(study, out, env_id, section)
    best = best_trial(study)
    record = {"trials": len(study.trials), "best": None if best is None else
              {"number": best.number, "value": best.value, "params": best.params, "config": str(out / "best.yml")}}
    print(strict_json(record))
    return record


def best_trial(study):
    """The completed trial of the highest objective (``None`` when none completed)."""
    complete = [t for t in study.trials if t.value is not None]
    return max(complete, key=lambda t: (t.value, -t.number)) if complete else None


def write_search_results(study, out: Path, env_id: str, section: dict) -> None:
    """``trials.csv`` (every trial) and ``best.yml`` (the best one's hyperparameter file)."""
    names = sorted({name for t in study.trials for name in t.params})
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["number", "state", "objective", *SUMMARY_KEYS, *names, "run", "error"])
    for t in study.trials:
        attrs = t.user_attrs
        writer.writerow([t.number, t.state.name, "" if t.value is None else t.value,
                         *("" if attrs.get(k) is None else attrs[k] for k in SUMMARY_KEYS),
                         *(t.params.get(n, "") for n in names), attrs.get("run", ""), attrs.get("error", "")])
    atomic_write_text(out / "trials.csv", buffer.getvalue())
    best = best_trial(study)
    if best is not None:
        head = (f"# The best of {len(study.trials)} trials of train.py --tune (trial {best.number}, held-out mean reward "
                f"{best.value:.4f}); train with: train.py --agent ... --config {out / 'best.yml'}\n")
        atomic_write_text(out / "best.yml", head + yaml.safe_dump({env_id: {**section, **best.params}}, sort_keys=False))

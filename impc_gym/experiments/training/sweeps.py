"""Many training runs: a seed study (``train.py --seeds``) and a hyperparameter search (``train.py --tune``).

Every run is an ordinary training run (:func:`impc_gym.experiments.training.training.train`) in its own folder,
flown as a task of :func:`impc_gym.utils.parallel.map_tasks` (a process pool, or Ray on this machine or
a cluster). Each run is scored by its *final evaluation*: the last row of its ``eval.csv``, the greedy
policy on the run's held-out scenarios (from the EVAL seed stream, never trained on); ``eval_every``
defaults to the run's steps here (one evaluation, at the end).

Seeds: ``<out>/seed-<S>`` per seed; ``<out>/seeds.json`` and ``seeds.md`` hold each run's final
evaluation and, across the seeds, the mean with its 95 % BCa bootstrap interval
(:func:`impc_gym.experiments.common.stats.bootstrap_mean`) of the mean reward, success rate and flight time.
Each seed draws its own training and held-out scenarios, so the interval covers both sources of spread.

Search: an Optuna study (TPE sampler seeded with the run seed; ``<out>/study.db``, SQLite) over the
agent's search space in ``impc_gym/search_spaces.yml`` (:data:`SEARCH_SPACES`); the hyperparameters
not searched keep their values of the hyperparameter file. Every trial trains with the same seed (the
same training and held-out scenarios, so trials differ by their hyperparameters only) in
``<out>/trial-<N>``, from its hyperparameter file ``<out>/trial-<N>.yml``; its objective is the final
evaluation's mean reward. As many trials as workers are asked at a time (Optuna's ask-and-tell) and
run in parallel. ``<out>/trials.csv`` (every trial: number, state, objective, evaluation,
hyperparameters) and ``<out>/best.yml`` (the best trial's hyperparameter file, usable as
``train.py --config``) are rewritten after each round. A trial whose run fails is recorded as failed
with its error and counts towards the number of trials.

A study folder that holds anything is refused unless the study resumes (runs continue from their
checkpoints, a search asks for the trials still missing, trials left running by a kill are marked
failed) or overwrites (the folder moved aside to ``<out>.old-N``); a run retried on another worker
continues the same way. On a Ray cluster the study folder must be on a filesystem every node shares.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml

from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.common.optuna_space import check_distribution, import_optuna, suggest
from impc_gym.experiments.common.run_config import (
    DEFAULT_ENV,
    DEFAULT_LOG_FOLDER,
    RunConfig,
    RunRequest,
    check_env_id,
    load_hyperparams,
    new_config,
)
from impc_gym.experiments.common.run_dir import final_evaluation, has_checkpoint, held_files, holds_run
from impc_gym.experiments.common.stats import bootstrap_mean
from impc_gym.experiments.training import training
from impc_gym.utils.files import atomic_write_text, check_output, output_lock, prepare_output, read_mapping, strict_json
from impc_gym.utils.parallel import Backend, import_ray, map_tasks
from impc_gym.utils.progress import progress_bar

SEARCH_SPACES = Path(__file__).resolve().parents[2] / "search_spaces.yml"
STUDY_NAME = "impc-tune"
SUMMARY_KEYS = ("mean_reward", "success_rate", "mean_flight_time")
MAX_RUNS = 10_000
"""Most runs of one study (seeds given, search trials)."""


@dataclass(frozen=True)
class Study:
    """Where a study writes (where its runs fly is its :class:`~impc_gym.experiments.common.options.RunOptions`)."""

    out: str | None = None
    """The study folder (default ``<log_folder>/<agent>-<kind>``); not with ``log_folder``."""
    log_folder: str | None = None
    """The folder of the default study folder (default :data:`DEFAULT_LOG_FOLDER`)."""


# ---------------------------------------------------------------------------------------------- one run
def run_one(task: dict) -> dict:
    """A task of :func:`impc_gym.utils.parallel.map_tasks`: the run of ``task["config"]`` (a
    :class:`RunConfig`), continued from its checkpoint when its folder holds one (a study resumed, or
    this task retried after its worker died; ``task["steps"]``, when not ``None``, its new total),
    started again when it holds a run without one; returns ``{"summary": the run's summary, "final":
    its final evaluation}``."""
    cfg = task["config"]
    out = Path(cfg.out)
    if has_checkpoint(out):
        summary = training.resume(cfg.out, cfg.agent, task["steps"], RunOptions(progress=False, resume=True))
    else:
        summary = training.train(cfg, RunOptions(progress=False, overwrite=holds_run(out)))
    return {"summary": summary, "final": final_evaluation(out)}


def study_run_config(options: dict, out: Path, **changes) -> RunConfig:
    """The configuration of one run of the study: ``options`` (the keyword arguments of
    :class:`~impc_gym.experiments.common.run_config.RunRequest` the study was given) in ``out``, with
    ``changes``; checked (``ValueError`` before anything is written)."""
    one = {**options, "log_folder": None, "out": str(out), **changes}
    if one["eval_every"] == 0:
        raise ValueError("--seeds / --tune score each run by its final evaluation: --eval-every must be >= 1 "
                         "(by default the run's steps: one evaluation, at the end)")
    cfg = new_config(RunRequest(**one))
    return dataclasses.replace(cfg, eval_every=cfg.steps) if one["eval_every"] is None else cfg


def run_task(options: dict, out: Path, **changes) -> dict:
    """The task of :func:`run_one` for the run of :func:`study_run_config`."""
    return {"config": study_run_config(options, out, **changes), "steps": options.get("steps")}


def backend_of(run: RunOptions) -> Backend:
    """The study's :class:`~impc_gym.utils.parallel.Backend`, Ray imported when it is asked for."""
    backend = run.parallel()
    if backend.name == "ray":
        import_ray()
    return backend


@contextlib.contextmanager
def study_folder(agent: str | None, kind: str, study: Study, run: RunOptions) -> Iterator[tuple[Path, list[str]]]:
    """The study's folder (absolute: the runs' folders inside it stay right when "--out ." is moved
    aside) and what it holds, held for the whole study (:func:`impc_gym.utils.files.output_lock`); a
    folder holding anything is refused unless the study resumes or overwrites."""
    if agent is None:
        raise ValueError("--agent is required with --seeds / --tune")
    if study.out is not None and study.log_folder is not None:
        raise ValueError("--out names the study's folder, -f/--log-folder the folder of the default one: choose one")
    with output_lock(Path(study.out or Path(study.log_folder or DEFAULT_LOG_FOLDER) / f"{agent}-{kind}")) as out:
        held = held_files(out)
        check_output(out, held, run.resume, run.overwrite, "a study")
        yield out, held


# ---------------------------------------------------------------------------------------------- seeds
def seed_study(options: dict, seeds: list[int], study: Study, run: RunOptions = RunOptions()) -> dict:
    """One run per seed and the summary across seeds (module docstring).

    Args:
        options: the fields of :class:`~impc_gym.experiments.common.run_config.RunRequest` every
            run shares (``seed``, ``out`` and ``log_folder`` are the study's).
        seeds: the runs' seeds, distinct, at most :data:`MAX_RUNS`.
        study: the study's folder.
        run: where the runs fly (``workers`` at a time), the bar of runs, ``resume`` / ``overwrite`` of
            the study's folder.
    """
    with study_folder(options["agent"], "seeds", study, run) as (out, held):
        seeds = list(seeds)
        if len(set(seeds)) != len(seeds) or min(seeds) < 0 or len(seeds) > MAX_RUNS:
            raise ValueError(f"--seeds must be at most {MAX_RUNS} distinct integers >= 0, got {len(seeds)}: "
                             f"{seeds[:10]}{' ...' if len(seeds) > 10 else ''}")
        backend = backend_of(run)
        tasks = [run_task(options, out / f"seed-{s}", seed=s) for s in seeds]
        prepare_output(out, held, run.overwrite, "a study")
        bar = progress_bar(len(tasks), f"{options['agent']} seeds", "run", run.progress)
        try:
            results = map_tasks(run_one, tasks, backend, on_result=lambda i, r: bar.update(1),
                                on_failure=lambda i, e: {"error": f"{type(e).__name__}: {e}"})
        finally:
            bar.close()
        runs = [{"seed": s, "out": t["config"].out,
                 **({"final": r["final"], "wall_time_s": r["summary"]["wall_time_s"]} if "final" in r else {"error": r["error"]})}
                for s, t, r in zip(seeds, tasks, results)]
        done = [r["final"] for r in runs if "final" in r]
        summary = {"agent": options["agent"], "seeds": seeds, "backend": backend.describe(), "runs": runs,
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
    data = read_mapping(path, "search-space file", "agent names to search spaces")
    if agent not in data:
        raise ValueError(f"{path}: no search space for agent {agent!r}; agents with one: {sorted(data)}")
    space = data[agent]
    if not isinstance(space, dict) or not space:
        raise ValueError(f"{path}: {agent}: must map hyperparameters to distributions")
    for name, spec in space.items():
        check_distribution(f"{path}: {agent}: {name}", spec)
    return space


def search(options: dict, trials: int, study: Study, run: RunOptions = RunOptions()) -> dict:
    """The Optuna study of ``trials`` runs (module docstring); returns the best trial's record.

    Args:
        options: the fields of :class:`~impc_gym.experiments.common.run_config.RunRequest` every
            trial shares (its hyperparameter file and ``out`` are the trial's, ``log_folder`` the study's).
        trials: the number of trials, at most :data:`MAX_RUNS`.
        study: the study's folder.
        run: where the trials fly (``workers`` at a time), ``resume`` / ``overwrite`` of the study's folder.
    """
    with study_folder(options["agent"], "tune", study, run) as (out, held):
        optuna = import_optuna()
        if not 1 <= trials <= MAX_RUNS:
            raise ValueError(f"--tune must be an integer in [1, {MAX_RUNS}], got {trials}")
        space = search_space(options["agent"])
        backend = backend_of(run)
        env_id = check_env_id(options["env"] or DEFAULT_ENV, "--env")
        section = load_hyperparams(options["config"], options["agent"], env_id)
        seed = 0 if options["seed"] is None else options["seed"]
        if run.resume and not (out / "study.db").is_file():
            raise ValueError(f"--resume: {out / 'study.db'} does not exist (no study in {out})")
        study_run_config(options, out / "trial-check", seed=seed)  # the command line's errors before the study starts
        prepare_output(out, held, run.overwrite, "a study")
        optuna_study = optuna.create_study(study_name=STUDY_NAME, storage=f"sqlite:///{out / 'study.db'}",
                                           direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed),
                                           load_if_exists=True)
        for trial in optuna_study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            optuna_study.tell(trial.number, state=optuna.trial.TrialState.FAIL)  # left running by a killed session
        finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
        while (done := len(optuna_study.get_trials(deepcopy=False, states=finished))) < trials:
            asked = [optuna_study.ask() for _ in range(min(run.workers, trials - done))]
            tasks = _trial_tasks(asked, options, space, out, env_id, section, seed)
            results = map_tasks(run_one, tasks, backend, on_failure=lambda i, e: {"error": f"{type(e).__name__}: {e}"})
            _tell_results(optuna, optuna_study, asked, results)
            write_search_results(optuna_study, out, env_id, section)
        write_search_results(optuna_study, out, env_id, section)
        best = best_trial(optuna_study)
        record = {"trials": len(optuna_study.trials), "best": None if best is None else
                  {"number": best.number, "value": best.value, "params": best.params, "config": str(out / "best.yml")}}
        print(strict_json(record))
        return record


def _trial_tasks(asked: list, options: dict, space: dict, out: Path, env_id: str, section: dict, seed: int) -> list[dict]:
    """The tasks of :func:`run_one` for the ``asked`` trials: each trial's hyperparameters drawn from
    ``space`` over the hyperparameter ``section`` of ``env_id``, written to its file in ``out``."""
    tasks = []
    for trial in asked:
        params = suggest(trial, space)
        config = out / f"trial-{trial.number:04d}.yml"
        atomic_write_text(config, yaml.safe_dump({env_id: {**section, **params}}, sort_keys=False))
        trial.set_user_attr("run", str(out / f"trial-{trial.number:04d}"))
        tasks.append(run_task(options, out / f"trial-{trial.number:04d}", seed=seed, config=str(config)))
    return tasks


def _tell_results(optuna, optuna_study, asked: list, results: list[dict]) -> None:
    """Tell ``optuna_study`` the ``results`` of :func:`run_one` for the ``asked`` trials: a failed run,
    or one without a final evaluation, is a failed trial."""
    for trial, result in zip(asked, results):
        if "error" in result or result["final"]["mean_reward"] is None:
            trial.set_user_attr("error", result.get("error", "no final evaluation"))
            optuna_study.tell(trial, state=optuna.trial.TrialState.FAIL)
            continue
        for key in SUMMARY_KEYS:
            trial.set_user_attr(key, result["final"][key])
        optuna_study.tell(trial, result["final"]["mean_reward"])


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

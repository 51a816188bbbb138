#!/usr/bin/env python
"""kill -9 during ``train.py`` at random moments, then ``--resume``: the resumed run must write the
same ``progress.csv`` and final model, byte for byte, as an uninterrupted run of the same seed.
``--mode evaluate`` and ``--mode landscape`` do the same to ``evaluate.py`` (a policy-free evaluation,
the ``t_o`` landscape): the resumed results must equal an uninterrupted run's in everything but the
wall time, the landscape's count of scenarios read from the journal and the flight store's statistics.
Each evaluation trial (the killed command and its resume) and the reference fly with a flight store of
their own, empty at the start (``$IMPC_GYM_STORE`` in the work folder): every flight is flown, and the
resume reads what the killed command stored, cut last line included.

    python benchmarks/bench_kill_resume.py                      # 20 trials, linucb on random scenarios
    python benchmarks/bench_kill_resume.py --trials 5 --agent ppo --steps 64 --checkpoint-every 16 --json
    python benchmarks/bench_kill_resume.py --mode evaluate      # 20 trials of evaluate.py policies --scenarios random:4
    python benchmarks/bench_kill_resume.py --mode landscape     # 20 trials of evaluate.py landscape

Each trial starts the command in a fresh directory, waits until its log (``progress.csv``, or the
evaluation's ``tasks.jsonl``) holds a random number of rows (uniform over the run), sleeps a random
part of one row's time and sends SIGKILL; then it resumes (``--resume``, or for training
``--overwrite`` when the kill came before the first checkpoint, which leaves nothing to resume) until
the command is complete, and compares its results with the reference.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULT_FILES = ("progress.csv",)
MODES = ("train", "evaluate", "landscape")
EVALUATE_ARGS = ("--tuning", "2", "--no-bound", "--no-plots", "--t-o-grid", "1", "2", "4", "--oracle-step", "2.5",
                 "--no-progress")
LANDSCAPE_ARGS = ("--t-o-step", "2.5", "--no-plots", "--no-progress")
VOLATILE = ("wall_time_s", "reused_scenarios", "flight_store")
"""Fields of the results that say how the command ran, not what it computed."""


def train_argv(agent: str, steps: int, every: int, seed: int, out: Path, config: Path | None) -> list[str]:
    argv = [sys.executable, str(ROOT / "train.py"), "--agent", agent, "--steps", str(steps), "--checkpoint-every",
            str(every), "--seed", str(seed), "--random-scenarios", "--out", str(out), "--no-progress-bar"]
    return argv + (["--config", str(config)] if config is not None else [])


def model_file(agent: str) -> str:
    return "model.zip" if agent in ("ppo", "sac") else "model.json"


def rows_in(path: Path) -> int:
    try:
        return max(path.read_bytes().count(b"\n") - 1, 0)
    except FileNotFoundError:
        return 0


def journalled(out: Path) -> int:
    """The tasks an evaluation in ``out`` has journalled (complete lines of its ``tasks.jsonl``)."""
    try:
        return (out / "tasks.jsonl").read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def evaluate_argv(mode: str, scenarios: int, seed: int, out: Path) -> list[str]:
    """``evaluate.py`` of ``mode`` (``"evaluate"`` or ``"landscape"``) on ``random:<scenarios>``."""
    extra = EVALUATE_ARGS if mode == "evaluate" else LANDSCAPE_ARGS
    command = "policies" if mode == "evaluate" else "landscape"
    return [sys.executable, str(ROOT / "evaluate.py"), command, "--scenarios", f"random:{scenarios}", "--seed", str(seed),
            "--out", str(out), *extra]


def evaluation_outcome(mode: str, out: Path) -> dict:
    """The results of an evaluation (``results.json``) or a landscape (``landscape.json`` and
    ``summary.json``) without the :data:`VOLATILE` fields."""
    names = ("results.json",) if mode == "evaluate" else ("landscape.json", "summary.json")
    return {name: {k: v for k, v in json.loads((out / name).read_text()).items() if k not in VOLATILE}
            for name in names}


def with_store(store: Path) -> dict:
    """This process's environment with ``store`` as the flight store's folder."""
    return {**os.environ, "IMPC_GYM_STORE": str(store)}


def run(argv: list[str], env: dict | None = None) -> None:
    done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr[-2000:]}")


def kill_after(argv: list[str], count, target: int, rng: np.random.Generator,
               spread: float, env: dict | None = None) -> tuple[subprocess.Popen, bool]:
    """Start ``argv`` (in ``env``, ``None``: this process's) and SIGKILL it a random part of ``spread``
    seconds after ``count()`` (rows or journalled tasks) reaches ``target``, unless it finished first;
    returns the ended process and whether it finished before the kill."""
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    while count() < target and proc.poll() is None:
        time.sleep(0.002)
    time.sleep(float(rng.uniform(0.0, spread)))
    finished_first = proc.poll() is not None
    if not finished_first:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return proc, finished_first


def kill_trial(agent: str, steps: int, every: int, seed: int, out: Path, config: Path | None,
               rng: np.random.Generator, flight_s: float) -> dict:
    """One trial: start, SIGKILL after a random number of rows, resume to the end. Returns where it was killed."""
    target = int(rng.integers(1, steps))
    _, finished_first = kill_after(train_argv(agent, steps, every, seed, out, config),
                                   lambda: rows_in(out / "progress.csv"), target, rng, flight_s)
    killed_rows = rows_in(out / "progress.csv")
    state = out / "checkpoint" / "state.json"
    checkpoint = json.loads(state.read_text())["step"] if state.is_file() else None
    if not (out / model_file(agent)).is_file():
        if checkpoint is None:
            run(train_argv(agent, steps, every, seed, out, config) + ["--overwrite"])
        else:
            run([sys.executable, str(ROOT / "train.py"), "--resume", "--out", str(out), "--no-progress-bar"])
    return {"target_rows": target, "rows_at_kill": killed_rows, "checkpoint_at_kill": checkpoint,
            "finished_before_kill": finished_first}


def timed_reference(argv: list[str], out: Path, env: dict | None = None) -> float:
    """Run the reference evaluation (in ``env``) and return the seconds between its journalled tasks
    (the time a trial's kill is spread over; the start-up and the final analysis are not part of it)."""
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    seen = {}
    while proc.poll() is None:
        seen.setdefault(journalled(out), time.monotonic())
        time.sleep(0.005)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr.read()[-2000:]}")
    counted = sorted(k for k in seen if k > 0)
    if len(counted) < 2:
        return 0.1
    return (seen[counted[-1]] - seen[counted[0]]) / (counted[-1] - counted[0])


def kill_evaluation(mode: str, scenarios: int, seed: int, out: Path, tasks: int, rng: np.random.Generator,
                    task_s: float) -> dict:
    """One trial of an evaluation or a landscape of ``tasks`` tasks: start, SIGKILL a random part of
    ``task_s`` after a random number of tasks was journalled, then ``--resume`` to the end. Returns
    where it was killed."""
    target = int(rng.integers(1, tasks))
    argv = evaluate_argv(mode, scenarios, seed, out)
    env = with_store(out.parent / f"{out.name}-store")
    proc, finished_first = kill_after(argv, lambda: journalled(out), target, rng, task_s, env)
    done = journalled(out)
    if proc.returncode != 0:
        run(argv + ["--resume"], env)
    return {"target_rows": target, "rows_at_kill": done, "checkpoint_at_kill": done, "finished_before_kill": finished_first}


def kill_evaluation_trials(trials: int, mode: str = "evaluate", scenarios: int = 4, seed: int = 3,
                           work: Path | None = None, rng_seed: int = 0) -> dict:
    """:func:`kill_resume_trials` for ``evaluate.py`` (``mode`` ``"evaluate"`` or ``"landscape"``)
    on ``random:<scenarios>``: ``identical`` says whether every resumed result equals the reference."""
    own = work is None
    work = Path(tempfile.mkdtemp(prefix="kill-resume-")) if own else Path(work)
    try:
        ref = work / "reference"
        task_s = timed_reference(evaluate_argv(mode, scenarios, seed, ref), ref, with_store(work / "reference-store"))
        tasks = journalled(ref)
        expected = evaluation_outcome(mode, ref)
        rng = np.random.default_rng(rng_seed)
        results = []
        for i in range(trials):
            out = work / f"trial-{i}"
            info = kill_evaluation(mode, scenarios, seed, out, tasks, rng, task_s)
            outcome = evaluation_outcome(mode, out)
            info["identical"] = {name: outcome[name] == expected[name] for name in expected}
            results.append(info)
        return {"mode": mode, "scenarios": scenarios, "tasks": tasks, "seed": seed, "trials": trials,
                "identical": all(all(r["identical"].values()) for r in results),
                "killed_mid_run": sum(not r["finished_before_kill"] for r in results),
                "killed_before_first_checkpoint": sum(r["rows_at_kill"] == 0 for r in results),
                "results": results}
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)


def kill_resume_trials(trials: int, agent: str = "linucb", steps: int = 150, every: int = 25, seed: int = 4,
                       work: Path | None = None, config: Path | None = None, rng_seed: int = 0) -> dict:
    """Run the reference and ``trials`` kill/resume trials in ``work`` (a temp dir when ``None``);
    ``identical`` says whether every trial matched the reference in every file."""
    own = work is None
    work = Path(tempfile.mkdtemp(prefix="kill-resume-")) if own else Path(work)
    try:
        ref = work / "reference"
        t0 = time.time()
        run(train_argv(agent, steps, every, seed, ref, config))
        flight_s = (time.time() - t0) / steps
        files = (*RESULT_FILES, model_file(agent))
        expected = {f: (ref / f).read_bytes() for f in files}
        rng = np.random.default_rng(rng_seed)
        results = []
        for i in range(trials):
            out = work / f"trial-{i}"
            info = kill_trial(agent, steps, every, seed, out, config, rng, flight_s)
            info["identical"] = {f: (out / f).read_bytes() == expected[f] for f in files}
            results.append(info)
        return {"agent": agent, "steps": steps, "checkpoint_every": every, "seed": seed, "trials": trials,
                "identical": all(all(r["identical"].values()) for r in results),
                "killed_mid_run": sum(not r["finished_before_kill"] for r in results),
                "killed_before_first_checkpoint": sum(r["checkpoint_at_kill"] is None for r in results),
                "results": results}
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--mode", choices=MODES, default="train", help="the command killed and resumed")
    p.add_argument("--scenarios", type=int, default=4, help="random:N of --mode evaluate / landscape")
    p.add_argument("--agent", default="linucb")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--checkpoint-every", type=int, default=25)
    p.add_argument("--seed", type=int, default=4)
    p.add_argument("--config", type=Path, default=None, help="hyperparameter file (default hyperparams/<agent>.yml)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    t0 = time.time()
    if args.mode == "train":
        res = kill_resume_trials(args.trials, args.agent, args.steps, args.checkpoint_every, args.seed, config=args.config)
    else:
        res = kill_evaluation_trials(args.trials, args.mode, args.scenarios, args.seed)
    res["wall_time_s"] = round(time.time() - t0, 1)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        for i, r in enumerate(res["results"]):
            print(f"trial {i:2d}: killed at {r['rows_at_kill']:4d} rows (checkpoint {r['checkpoint_at_kill']}), "
                  f"identical: {r['identical']}")
        print(f"{res['trials']} trials ({res['killed_mid_run']} killed mid-run, "
              f"{res['killed_before_first_checkpoint']} before the first checkpoint): "
              f"{'all identical' if res['identical'] else 'MISMATCH'} to the uninterrupted run; {res['wall_time_s']} s")
    return 0 if res["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())

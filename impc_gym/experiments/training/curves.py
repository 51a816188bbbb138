"""Learning curves of training runs from their files, without flying anything (``impc-plot``).

One PNG of two panels against the flights (episodes) flown in training: the episode reward and the
``t_o`` of ``progress.csv`` (on ``FlightTimeAdaptive-v0``, PPO's and SAC's last decision), each a running mean over
``--window`` episodes of ``progress.csv``, and, where the run has an ``eval.csv`` (``--eval-every``),
the held-out evaluations' mean reward and mean ``t_o`` as markers at the flights trained when they ran.
A malformed file is a ``ValueError`` naming it and the line.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from impc_gym.experiments.common.run_dir import EVAL_COLUMNS, EVAL_FILE, PROGRESS_COLUMNS, PROGRESS_FILE, parse_rows
from impc_gym.utils.progress import save_figure


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of each ``window`` consecutive values (``len(values) - window + 1`` of them)."""
    return np.convolve(values, np.ones(window) / window, mode="valid")


def default_window(n: int) -> int:
    """A fifth of the episodes, at most 50."""
    return max(1, min(50, n // 5))


def read_curves(run_dir: str | os.PathLike) -> dict:
    """A run's ``progress.csv`` and, when present, ``eval.csv`` as arrays against the flights:
    ``{"flights", "reward", "t_o"}`` and ``{"eval_flights", "eval_reward", "eval_t_o"}`` (empty
    without ``eval.csv``). ``ValueError`` naming the file and the line for a malformed one."""
    run = Path(run_dir)
    progress = run / PROGRESS_FILE
    if not progress.is_file():
        raise ValueError(f"{progress}: missing ({run} is no train.py run directory)")
    rows = parse_rows(progress, PROGRESS_COLUMNS, "non-decreasing")[0]
    steps = np.array([r["step"] for r in rows], dtype=float)
    curves = {"flights": np.arange(1, len(rows) + 1, dtype=float),
              "reward": np.array([r["reward"] for r in rows], dtype=float),
              "t_o": np.array([np.nan if r["t_o"] is None else r["t_o"] for r in rows], dtype=float),
              "eval_flights": np.array([]), "eval_reward": np.array([]), "eval_t_o": np.array([])}
    evals = run / EVAL_FILE
    if evals.is_file():
        erows = parse_rows(evals, EVAL_COLUMNS, "increasing")[0]
        # an evaluation at step s ran after the episodes that ended by then
        curves["eval_flights"] = np.array([np.searchsorted(steps, r["step"], side="right") for r in erows], dtype=float)
        curves["eval_reward"] = np.array([r["mean_reward"] for r in erows], dtype=float)
        curves["eval_t_o"] = np.array([r["mean_t_o"] for r in erows], dtype=float)
    return curves


def plot_learning_curves(run_dirs: list[str], out: str | os.PathLike, labels: list[str] | None = None,
                         window: int | None = None) -> Path:
    """Draw the runs' curves (module docstring) into a PNG, written atomically; returns its path.

    Args:
        run_dirs: the run folders.
        out: the PNG to write.
        labels: the runs' names in the legend (default their folders' names).
        window: episodes of the running mean (default :func:`default_window` of each run's).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or [Path(r).name for r in run_dirs]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for run, label, color in zip(run_dirs, labels, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 10):
        c = read_curves(run)
        w = window or default_window(len(c["reward"]))
        if len(c["reward"]) >= w:
            x = c["flights"][w - 1:]
            top.plot(x, running_mean(c["reward"], w), color=color, lw=1.2, label=f"{label} (mean of {w})")
            bottom.plot(x, running_mean(c["t_o"], w), color=color, lw=1.2)
        if c["eval_flights"].size:
            top.plot(c["eval_flights"], c["eval_reward"], "o--", color=color, ms=4, lw=0.8, label=f"{label}, held-out")
            bottom.plot(c["eval_flights"], c["eval_t_o"], "o--", color=color, ms=4, lw=0.8)
    top.set_ylabel("episode reward")
    top.set_title("learning curves (progress.csv; markers: eval.csv)")
    top.legend(fontsize=8)
    bottom.set_ylabel("t_o chosen (s)")
    bottom.set_xlabel("flights in training")
    out = Path(out)
    save_figure(fig, out.parent, out.name)
    return out

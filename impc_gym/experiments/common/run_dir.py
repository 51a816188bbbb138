"""The files of a training run's folder, read and written in one place so that training, sweeps,
evaluation and plotting agree on them.

A run folder holds ``config.yml`` (its :class:`~impc_gym.experiments.common.run_config.RunConfig`),
``progress.csv`` (one row per finished episode), ``eval.csv`` (one row per held-out evaluation),
``checkpoint/`` and the final model (``model.json`` for bandits / policy search, ``model.zip`` for
PPO / SAC: JSON and tensors, nothing that loading would unpickle).

Nothing of a run is lost or half written: rows are appended and fsynced one by one, and a checkpoint
is one unit: the model file of its step and ``checkpoint/state.json``, written last, which names
that file with its SHA-256, the step, the number of ``progress.csv`` rows and their SHA-256, and the
env's random-number state. Reading a run back validates every one of these, so a damaged run is a
``ValueError`` naming the file, the line and what is wrong, and nothing is changed.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from agents import SB3_NAMES, agent_class
from agents.base import check_int
from impc_gym.experiments.common.run_config import CONFIG_FILE, RunConfig
from impc_gym.utils.files import RowAppender, atomic_write_text, os_error_text, read_json

PROGRESS_FILE = "progress.csv"
EVAL_FILE = "eval.csv"
PROGRESS_COLUMNS = ("step", "reward", "flight_time", "t_o")
PROGRESS_HEADER = ",".join(PROGRESS_COLUMNS)
EVAL_COLUMNS = ("step", "mean_reward", "success_rate", "mean_flight_time", "mean_t_o")
EVAL_HEADER = ",".join(EVAL_COLUMNS)
STATE_KEYS = ("step", "model", "model_sha256", "rows", "rows_sha256", "env_rng")


# ---------------------------------------------------------------------------------------------- rows
def _number(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def format_progress_row(rec: dict) -> str:
    """A ``progress.csv`` line of an episode's record ``{"step", "reward", "flight_time", "t_o"}``."""
    return ",".join((str(rec["step"]), f"{rec['reward']:.6g}", _number(rec["flight_time"]), _number(rec["t_o"])))


def format_eval_row(rec: dict) -> str:
    """An ``eval.csv`` line of an evaluation's record (empty fields for none)."""
    return ",".join([str(rec["step"])] + [_number(rec[c]) for c in EVAL_COLUMNS[1:]])


def parse_progress(path: Path, episodic: bool) -> tuple[list[dict], list[int], bool]:
    """The rows of a ``progress.csv`` (``{"step": int, "reward": float, ...}``), the byte offset after
    each row, and whether the last line was cut short (no newline: a kill mid-row). ``ValueError``
    naming the file, the line and what is wrong for a bad header, a malformed row or steps that do
    not follow on (``episodic`` agents: 1, 2, 3, ...; SB3: non-decreasing, the vector env's counter)."""
    return parse_rows(path, PROGRESS_COLUMNS, "contiguous" if episodic else "non-decreasing")


def parse_rows(path: Path, columns: tuple[str, ...], steps: str) -> tuple[list[dict], list[int], bool]:
    """:func:`parse_progress` for any of the run folder's CSV files: ``columns`` (``step`` first, an
    integer; the others numbers, empty for none) whose steps are ``contiguous``, ``non-decreasing`` or
    ``increasing``."""
    header = ",".join(columns)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start})") from None
    lines = text.split("\n")
    cut = lines[-1] != ""
    body = lines if cut else lines[:-1]
    if not body or body[0].rstrip("\r") != header:
        raise ValueError(f"{path}: line 1 must be the header {header!r}, got {body[0][:80] if body else ''!r}")
    rows, ends = [], []
    offset = len(body[0].encode()) + 1
    for number, line in enumerate(body[1:], start=2):
        if number == len(body) and cut:
            break  # kept out of the rows: resuming drops it (it lies after any checkpoint, checked by the caller)
        row = _parse_row(path, number, line, columns)
        previous = rows[-1]["step"] if rows else 0
        expected_ok = {"contiguous": row["step"] == previous + 1, "non-decreasing": row["step"] >= max(previous, 1),
                       "increasing": row["step"] > previous}[steps]
        if not expected_ok:
            raise ValueError(f"{path}: line {number}: step {row['step']} after step {previous} (steps must be {steps})")
        rows.append(row)
        offset += len(line.encode()) + 1
        ends.append(offset)
    return rows, ends, cut


def _parse_row(path: Path, number: int, line: str, columns: tuple[str, ...]) -> dict:
    """Line ``number`` of the CSV file ``path`` as a row of ``columns``, every value finite."""
    fields = line.rstrip("\r").split(",")
    if len(fields) != len(columns):
        raise ValueError(f"{path}: line {number} has {len(fields)} fields, expected {len(columns)} ({','.join(columns)})")
    try:
        row = {"step": int(fields[0]), columns[1]: float(fields[1]),
               **{c: None if f == "" else float(f) for c, f in zip(columns[2:], fields[2:])}}
    except ValueError:
        raise ValueError(f"{path}: line {number}: not numbers: {line[:80]!r}") from None
    if not all(np.isfinite(v) for v in row.values() if v is not None):
        raise ValueError(f"{path}: line {number}: non-finite value in {line[:80]!r}")
    return row


class ProgressWriter:
    """Appends one fsynced row per finished episode to ``progress.csv``."""

    def __init__(self, path: Path):
        self.path = path
        self.rows = RowAppender(path)

    def __call__(self, rec: dict) -> None:
        self.rows.write(format_progress_row(rec))

    def close(self) -> None:
        self.rows.close()


def final_evaluation(out: Path) -> dict:
    """The last row of the run's ``eval.csv``: its final evaluation on the held-out scenarios."""
    rows = parse_rows(out / EVAL_FILE, EVAL_COLUMNS, "increasing")[0]
    if not rows:
        raise ValueError(f"{out / EVAL_FILE}: no evaluation row (the run did not finish)")
    return rows[-1]


# ---------------------------------------------------------------------------------------------- the folder
def held_files(out: Path) -> list[str]:
    """The names of what the folder ``out`` holds (empty when it is empty or absent; a file there is an
    error: it is no run directory)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a run directory")
    try:
        return sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    except OSError as e:
        raise ValueError(f"--out {out}: cannot list it ({os_error_text(e)})") from None


def holds_run(out: Path) -> bool:
    """Whether the folder ``out`` holds anything (see :func:`held_files`)."""
    return bool(held_files(out))


def has_checkpoint(out: Path) -> bool:
    """Whether the folder ``out`` holds a checkpoint a run can resume from."""
    return (out / "checkpoint" / "state.json").is_file()


# ---------------------------------------------------------------------------------------------- checkpoints
def model_name(agent: str) -> str:
    """The final model's file name of ``agent``."""
    return "model.zip" if agent in SB3_NAMES else "model.json"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def save_checkpoint(agent, out: Path, env_rng: dict | None) -> None:
    """Write the checkpoint of ``agent.num_steps`` into the run folder ``out`` as one unit: its own
    model file first, then ``state.json`` naming it with ``env_rng`` (the training env's random-number
    state, ``None`` for SB3; atomic rename: the commit), then the older model files are removed."""
    ck = out / "checkpoint"
    ck.mkdir(exist_ok=True)
    step = agent.num_steps
    name = f"model-{step:09d}{Path(model_name(agent.name)).suffix}"
    agent.save(ck / name)
    progress = (out / PROGRESS_FILE).read_bytes()
    rows = progress.count(b"\n") - 1
    state = {"step": step, "model": name, "model_sha256": sha256((ck / name).read_bytes()), "rows": rows,
             "rows_sha256": sha256(progress), "env_rng": env_rng}
    atomic_write_text(ck / "state.json", json.dumps(state, allow_nan=False))
    for old in ck.iterdir():
        if old.name != name and old.name != "state.json":
            old.unlink()


def _read_state(out: Path) -> tuple[dict, Path, int, int]:
    """The checkpoint's ``state.json`` of the run in ``out``, its fields checked, its model file, its
    step and its number of ``progress.csv`` rows."""
    ck = out / "checkpoint"
    state_path = ck / "state.json"
    if not state_path.is_file():
        raise ValueError(f"{state_path}: missing (the run stopped before its first checkpoint?); start it again "
                         f"with --overwrite")
    state = read_json(state_path, "checkpoint state")
    if not isinstance(state, dict) or sorted(state) != sorted(STATE_KEYS):
        raise ValueError(f"{state_path}: must be an object with the fields {list(STATE_KEYS)}")
    try:
        step, rows = check_int("step", state["step"], 1), check_int("rows", state["rows"])
    except ValueError as e:
        raise ValueError(f"{state_path}: {e}") from None
    name = state["model"]
    if not isinstance(name, str) or Path(name).name != name or not name.startswith("model-"):
        raise ValueError(f"{state_path}: model must name a model-* file in {ck}, got {name!r}")
    model_path = ck / name
    if not model_path.is_file():
        raise ValueError(f"{model_path}: missing (named by {state_path})")
    if sha256(model_path.read_bytes()) != state["model_sha256"]:
        raise ValueError(f"{model_path}: its SHA-256 differs from the one in {state_path} (the file was changed)")
    return state, model_path, step, rows


def load_checkpoint(cfg: RunConfig):
    """Validate the run in ``cfg.out`` for ``--resume`` without changing anything; returns ``(agent,
    state, bytes of progress.csv to keep, bytes of eval.csv to keep or None)``."""
    out = Path(cfg.out)
    state, model_path, step, rows = _read_state(out)
    state_path = out / "checkpoint" / "state.json"
    try:
        agent = agent_class(cfg.agent).load(model_path)
    except ValueError as e:
        raise ValueError(f"{e} (the run's {out / CONFIG_FILE} trains {cfg.agent!r})") from None
    if agent.num_steps != step:
        raise ValueError(f"{model_path}: the model has learned {agent.num_steps} steps, {state_path} says {step}")
    progress = out / PROGRESS_FILE
    if not progress.is_file():
        raise ValueError(f"{progress}: missing")
    parsed, ends, cut = parse_progress(progress, cfg.agent not in SB3_NAMES)
    if len(parsed) < rows:
        line = len(parsed) + 2
        raise ValueError(f"{progress}: {len(parsed)} complete rows, the checkpoint at step {step} ({state_path}) "
                         f"needs {rows}: rows from line {line} on are missing" + (" (cut mid-row)" if cut else ""))
    keep = ends[rows - 1] if rows else len(PROGRESS_HEADER) + 1
    if sha256(progress.read_bytes()[:keep]) != state["rows_sha256"]:
        raise ValueError(f"{progress}: lines 1-{rows + 1} differ from what the checkpoint recorded in {state_path} "
                         f"(edited after the checkpoint)")
    last = parsed[rows - 1]["step"] if rows else 0
    if last > step or (cfg.agent not in SB3_NAMES and last != step):
        raise ValueError(f"{progress}: line {rows + 1} is step {last}, the checkpoint is at step {step}")
    return agent, state, keep, _eval_keep(out, cfg, step)


def _eval_keep(out: Path, cfg: RunConfig, step: int) -> int | None:
    """The bytes of ``eval.csv`` up to the checkpoint at ``step`` (``None`` when the run does not
    evaluate); the later rows are flown again."""
    if not cfg.eval_every:
        return None
    evals = out / EVAL_FILE
    if not evals.is_file():
        raise ValueError(f"{evals}: missing (the run's {out / CONFIG_FILE} evaluates every {cfg.eval_every} steps)")
    erows, eends, _ = parse_rows(evals, EVAL_COLUMNS, "increasing")
    done = sum(r["step"] <= step for r in erows)
    return eends[done - 1] if done else len(EVAL_HEADER) + 1

"""Independent tasks (one scenario each) run on a process pool or Ray, with a journal that makes an
interrupted command resumable.

The runner knows nothing of what a task does: the caller passes its worker (a module-level function,
so that a process pool or Ray can ship it) and, for a task lost with its worker, the result that
stands for it. Results come back in task order whatever the backend, so what a command writes does
not depend on where its tasks ran.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

from impc_gym.experiments.common.options import RunOptions
from impc_gym.simulation.store import FlightStore, stored_worker
from impc_gym.utils.files import RowAppender, parse_json, read_text, strict_json, truncate_to
from impc_gym.utils.parallel import map_tasks
from impc_gym.utils.progress import progress_bar

TASKS_FILE = "tasks.jsonl"

Worker = Callable[[dict], dict]
"""A task's worker: a task dict to its result dict (JSON values only, for the journal)."""


def lost_result(task: dict, error: BaseException) -> dict:
    """The result of a task whose worker died (on Ray: on every retry): its ``kind`` and ``index`` and
    the ``error``."""
    return {"kind": task.get("kind"), "index": task.get("index"), "error": f"{type(error).__name__}: {error}"}


def always(result: dict) -> bool:
    """Every journalled result is reused."""
    return True


class TaskJournal:
    """``tasks.jsonl`` in the output directory: one JSON line per finished task (``{"key": SHA-256 of
    the task, "result": ...}``), appended and fsynced as each finishes, so an interrupted command
    keeps what it flew and ``resume`` reuses the results of tasks with the same key.

    Args:
        out: the output directory.
        resume: read the results already there (else the journal starts empty and is appended to).
        reusable: whether a journalled result is reused; one it refuses is flown again (a failure
            that may have been the machine's: a compile that broke, memory).
    """

    def __init__(self, out: Path, resume: bool, reusable: Callable[[dict], bool] = always):
        self.path = out / TASKS_FILE
        self.reusable = reusable
        self.done: dict[str, dict] = self._read() if resume and self.path.is_file() else {}
        self._rows = RowAppender(self.path)

    def _read(self) -> dict[str, dict]:
        text = read_text(self.path, "task journal")
        lines = text.split("\n")
        done = {}
        for number, line in enumerate(lines, start=1):
            if line == "" or (number == len(lines) and not text.endswith("\n")):
                continue  # the end, or a line cut by a kill: that task is flown again
            entry = parse_json(line, f"{self.path}: line {number}")
            if not (isinstance(entry, dict) and isinstance(entry.get("key"), str) and isinstance(entry.get("result"), dict)):
                raise ValueError(f"{self.path}: line {number}: expected {{\"key\": ..., \"result\": {{...}}}}")
            if self.reusable(entry["result"]):
                done[entry["key"]] = entry["result"]
        if text and not text.endswith("\n"):
            # drop the cut line now, or the next append would continue it
            truncate_to(self.path, len(text.encode()) - len(lines[-1].encode()))
        return done

    @staticmethod
    def key(task: dict) -> str:
        """The SHA-256 of the task's canonical JSON: a changed input is a new task."""
        return hashlib.sha256(json.dumps(task, sort_keys=True).encode()).hexdigest()

    def record(self, task: dict, result: dict) -> None:
        """Append ``task``'s ``result`` (durably, before returning)."""
        self._rows.write(strict_json({"key": self.key(task), "result": result}))

    def close(self) -> None:
        self._rows.close()


def run_tasks(worker: Worker, tasks: list[dict], run: RunOptions, desc: str, journal: TaskJournal | None = None,
              lost: Callable[[dict, BaseException], dict] = lost_result, store: FlightStore | None = None) -> list[dict]:
    """Results of ``worker`` on ``tasks`` in task order, run by :func:`impc_gym.utils.parallel.map_tasks`.

    Args:
        worker: the task's function, module-level (see :data:`Worker`).
        tasks: the task dicts.
        run: where the tasks run (its ``workers``, ``backend``, ``address``) and whether a bar shows
            their progress (its ``resume`` and ``overwrite`` are the caller's, in ``journal``).
        desc: the bar's label.
        journal: each result is recorded there as it comes, and tasks it already holds are not flown;
            a task lost with its worker is ``lost``'s result here but is not recorded (a resume flies it).
        lost: the result standing for a task whose worker died, from the task and the error.
        store: the flight store: each task is shipped with its scenario's stored flights (read here,
            before dispatch), ``worker`` runs in :func:`~impc_gym.simulation.store.stored_worker`, and the
            flights it flew are written here as its result comes (``None``: every flight is flown).
    """
    where = run.parallel()
    bar = progress_bar(len(tasks), desc, "scenario", run.progress)
    results: list[dict | None] = [None] * len(tasks)
    pending = []
    for i, t in enumerate(tasks):
        reused = journal.done.get(TaskJournal.key(t)) if journal is not None else None
        if reused is None:
            pending.append(i)
        else:
            results[i] = reused
            bar.update(1)

    dead: set[int] = set()

    def finish(j: int, result: dict) -> None:
        if store is not None and j not in dead:  # a lost task's result is the runner's, not the worker's
            result = store.keep(result)
        results[pending[j]] = result
        if journal is not None and j not in dead:  # a lost task is flown again by a resume
            journal.record(tasks[pending[j]], result)
        bar.update(1)

    def failed(j: int, e: BaseException) -> dict:
        dead.add(j)
        return lost(tasks[pending[j]], e)

    dispatched = [tasks[i] for i in pending]
    if store is not None:
        worker, dispatched = stored_worker(worker), [store.ship(t) for t in dispatched]
    try:
        map_tasks(worker, dispatched, where, on_result=finish, on_failure=failed)
    finally:
        bar.close()
    return results  # type: ignore[return-value]

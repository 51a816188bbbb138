"""Running independent tasks in parallel: a process pool on this machine, or Ray on one machine or a cluster.

:func:`map_tasks` applies a module-level function to a list of task dicts and returns the results in
task order, whichever backend runs them (:class:`Backend`):

* ``process``: ``workers`` processes of a ``ProcessPoolExecutor`` (``spawn`` context); ``workers=1``
  runs the tasks in this process, one after the other;
* ``ray``: Ray tasks, on a local Ray started here with ``workers`` CPUs when ``address`` is ``None``
  (and shut down at the end), or on the running cluster at ``address`` (``ray start --head`` on the
  head node, ``auto`` for the one this machine belongs to). When Ray is already initialised in this
  process (a caller's ``ray.init``) that session is used and left running.

Ray tasks are batches of tasks: a flight takes ~20-40 ms and a Ray task costs about a millisecond of
scheduling and (de)serialisation on the two busy cores, so one flight per Ray task would lose several
per cent. Each batch's wall time is measured in its worker and the next batch is sized to last about
:data:`BATCH_SECONDS` (at most :data:`MAX_BATCH` tasks, and never more than an even share of what is
left, so that the last batches end together); the first batches hold one task each. The result of a
task does not depend on the batch it ran in: every task is independent of every other.

Faults. A Ray batch whose worker process dies (killed, out of memory, node lost) is run again by Ray
(``max_retries`` = :data:`RAY_RETRIES`; results of a batch only count once it returns, so a retried
batch gives each of its results once). An exception raised by the task function is not retried (it
would raise again): it goes to ``on_failure``, as does a batch that failed all its retries. With the
process pool a dead worker breaks the pool; its unfinished tasks go to ``on_failure``.
``KeyboardInterrupt`` (Ctrl-C) cancels the tasks not yet finished and is raised again; what
``on_result`` received before (a journal, say) is kept.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

BACKENDS = ("process", "ray")
BATCH_SECONDS = 1.0
MAX_BATCH = 256
RAY_RETRIES = 3
RAY_EXTRA = "pip install 'impc-gym[ray]'"
MAX_WORKERS = 64
"""Most processes (or CPUs of a local Ray) of ``--workers``."""


@dataclasses.dataclass(frozen=True)
class Backend:
    """Where tasks run.

    Args:
        name: ``"process"`` or ``"ray"``.
        workers: processes of the pool (1 = this process), or the CPUs of a local Ray (``address``
            ``None``), at most :data:`MAX_WORKERS`; not used for a Ray cluster, whose CPUs are all used.
        address: a Ray cluster's address (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``);
            ``None`` starts a local Ray. Only with ``name="ray"``.
    """

    name: str = "process"
    workers: int = 1
    address: str | None = None

    def __post_init__(self):
        if self.name not in BACKENDS:
            raise ValueError(f"--backend {self.name!r}: expected one of {list(BACKENDS)}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or not 1 <= self.workers <= MAX_WORKERS:
            raise ValueError(f"--workers must be an integer in [1, {MAX_WORKERS}], got {self.workers!r}")
        if self.address is not None and self.name != "ray":
            raise ValueError(f"--address {self.address!r}: a Ray cluster's address, only with --backend ray")

    def describe(self) -> str:
        """The backend in words, for reports."""
        if self.name == "process":
            return "this process" if self.workers == 1 else f"{self.workers} processes"
        return f"Ray at {self.address}" if self.address else f"a local Ray with {self.workers} CPU(s)"


def map_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], backend: Backend = Backend(),
              on_result: Callable[[int, Any], None] | None = None,
              on_failure: Callable[[int, BaseException], Any] | None = None) -> list:
    """``[fn(task) for task in tasks]``, run on ``backend``.

    Args:
        fn: a module-level function (it is pickled by reference for the workers) of one task.
        tasks: the tasks (picklable; for Ray, plain data is best).
        backend: where to run them.
        on_result: called in this process with ``(index, result)`` as each task finishes (in the order
            they finish), e.g. to journal it or to move a progress bar.
        on_failure: ``(index, exception) -> result`` for a task whose function raised or whose worker
            died for good; ``None`` raises the exception instead.

    Returns:
        The results in task order.
    """
    results: list = [None] * len(tasks)

    def finish(i: int, outcome: Any, failed: bool) -> None:
        if failed:
            if on_failure is None:
                raise outcome
            outcome = on_failure(i, outcome)
        results[i] = outcome
        if on_result is not None:
            on_result(i, outcome)

    if not tasks:
        return results
    if backend.name == "ray":
        _ray_map(fn, tasks, backend, finish)
    elif backend.workers <= 1:
        for i, task in enumerate(tasks):
            try:
                outcome, failed = fn(task), False
            except Exception as e:  # the same rows as the parallel backends give
                outcome, failed = e, True
            finish(i, outcome, failed)
    else:
        _pool_map(fn, tasks, backend.workers, finish)
    return results


def _ignore_ctrl_c() -> None:
    """A pool worker's start: Ctrl-C reaches the terminal's whole process group, and the parent, which
    gets it too, cancels the workers' tasks; a worker that raised it as well would only print its traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pool_map(fn, tasks, workers: int, finish) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_ignore_ctrl_c)
    try:
        futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            try:
                outcome, failed = fut.result(), False
            except Exception as e:  # the function raised, or a worker died (BrokenProcessPool)
                outcome, failed = e, True
            finish(futures[fut], outcome, failed)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def import_ray():
    """The ``ray`` module, or an ``ImportError`` that says how to install it."""
    try:
        import ray
    except ImportError as e:
        raise ImportError(f"--backend ray needs Ray: {RAY_EXTRA}") from e
    return ray


def run_batch(fn, batch: list) -> tuple[list[tuple[bool, Any]], float]:
    """A Ray task's body: ``[(True, fn(task)) or (False, exception)]`` for the tasks of ``batch``, and
    its wall time (s), which sizes the next batches."""
    start = time.perf_counter()
    out = []
    for task in batch:
        try:
            out.append((True, fn(task)))
        except Exception as e:  # one failing task must not lose the others of its batch
            out.append((False, e))
    return out, time.perf_counter() - start


def next_batch_size(seconds_per_task: float | None, left: int, cpus: int) -> int:
    """Tasks in the next Ray batch: about :data:`BATCH_SECONDS` of work (1 before any timing), at
    most :data:`MAX_BATCH`, and at most an even share of the ``left`` tasks over ``cpus``."""
    if seconds_per_task is None:
        size = 1
    else:
        size = int(BATCH_SECONDS / max(seconds_per_task, 1e-6))
    return max(1, min(size, MAX_BATCH, math.ceil(left / max(cpus, 1))))


def package_dir() -> str:
    """The directory of the ``impc_gym`` package this process imports (a Ray worker imports this
    module by name, so the answer is the worker's own package)."""
    return str(Path(__file__).resolve().parents[1])


def check_workers_import_this_package(ray) -> None:
    """``ImportError`` unless the workers of a local Ray import the driver's ``impc_gym``: Ray puts the
    driver's current directory first on their ``sys.path``, so a command run from inside another
    checkout would otherwise fly that checkout's code."""
    try:
        theirs = ray.get(ray.remote(package_dir).remote())
    except ray.exceptions.RayError as e:
        theirs = f"nothing importable ({str(e).strip().splitlines()[-1]})"
    if theirs != package_dir():
        raise ImportError(f"--backend ray: the Ray workers import impc_gym from {theirs}, this command from "
                          f"{package_dir()} (Ray puts the current directory {os.getcwd()} first on the workers' "
                          f"path); run it from a directory that holds no other impc_gym")


def _ray_map(fn, tasks, backend: Backend, finish) -> None:
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        if backend.address is None:
            # "local": a new Ray of its own, even when RAY_ADDRESS or a `ray start` on this machine names another
            ray.init(address="local", num_cpus=backend.workers, include_dashboard=False, logging_level="warning")
        else:
            ray.init(address=backend.address, logging_level="warning")
    inflight: dict = {}
    try:
        if started and backend.address is None:
            check_workers_import_this_package(ray)
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        remote = ray.remote(max_retries=RAY_RETRIES, retry_exceptions=False)(run_batch)
        fn_ref = ray.put(fn)
        pending = collections.deque(range(len(tasks)))
        seconds_per_task = None
        while pending or inflight:
            # two batches per CPU in flight: a worker never waits for the next, and Ctrl-C has little to cancel
            while pending and len(inflight) < 2 * cpus:
                size = next_batch_size(seconds_per_task, len(pending), cpus)
                batch = [pending.popleft() for _ in range(min(size, len(pending)))]
                inflight[remote.remote(fn_ref, [tasks[i] for i in batch])] = batch
            done, _ = ray.wait(list(inflight), num_returns=1)
            for ref in done:
                batch = inflight.pop(ref)
                try:
                    outcomes, seconds = ray.get(ref)
                    seconds_per_task = seconds / len(batch)
                except ray.exceptions.RayError as e:  # the worker died on every try, or the cluster went away
                    outcomes = [(False, e)] * len(batch)
                for i, (ok, outcome) in zip(batch, outcomes):
                    finish(i, outcome, not ok)
    except BaseException:
        for ref in inflight:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()

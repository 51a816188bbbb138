"""Compiling the structures a command will fly while it flies: background processes that build the
controllers of those structures (:meth:`~impc_gym.controllers.base.Controller.prepare`) in the order
the command will need them, each compiling what the shared cache does not hold yet.

Why: a cold cache compiles a library per structure (tens of seconds each for the cascade's outer
step), and a command that flies its structures one after another on one core would wait for each in
turn. Processes, not threads: a controller's compiled functions share their buffers within a
process, and CasADi's symbolic layer is not safe to share between threads. Processes that share the
cache wait for each other's compiles instead of repeating them (:func:`impc_gym.core.codegen.compiled`),
so the command, when it reaches a structure still compiling, waits for it and loads it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Iterator, Sequence
from typing import Any

from impc_gym.controllers import make_controller


def _prepare(controllers: list[tuple[str, Any]]) -> None:
    for name, settings in controllers:
        make_controller(name, settings=settings).prepare()


@contextlib.contextmanager
def compiled_ahead(controllers: Sequence[tuple[str, Any]], processes: int = 2) -> Iterator[None]:
    """Within it, ``controllers`` (``(make_controller name, settings)`` pairs, in the order the command
    flies them) are built and prepared by ``processes`` background processes.

    Args:
        controllers: the controllers whose structures the command will fly.
        processes: background processes (each compiles one library at a time); 0 compiles nothing ahead.
    """
    context = multiprocessing.get_context("spawn")  # a fresh interpreter: no state of this one is shared
    workers = [context.Process(target=_prepare, args=(list(controllers[i::processes]),), daemon=True)
               for i in range(min(processes, len(controllers)))]
    for worker in workers:
        worker.start()
    try:
        yield
    finally:
        for worker in workers:
            worker.join()  # a compile it left half-done is the command's to redo: nothing is lost

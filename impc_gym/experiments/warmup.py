"""Compiling the structures a command will fly while it flies: one background thread per core that is
free, each preparing controllers (:meth:`~impc_gym.controllers.base.Controller.prepare`) in the order
the command will need them.

Why: a cold cache compiles a library per structure (tens of seconds each for the cascade's outer
step), and a command that flies its structures one after another on one core would wait for each in
turn. The compiler runs as a separate process, so a thread waiting for it leaves the interpreter to
the flights; processes that share the cache wait for each other's compiles instead of repeating them
(:func:`impc_gym.codegen.compiled`), and so does the command itself when it reaches a structure that
is still compiling.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor

from impc_gym.controllers import Controller


@contextlib.contextmanager
def compiled_ahead(builders: Sequence[Callable[[], Controller]], threads: int = 2) -> Iterator[None]:
    """Within it, ``builders``' controllers are built and prepared on ``threads`` background threads.

    Args:
        builders: callables that build one controller each, in the order the command flies them.
        threads: background threads (each compiles one library at a time).
    """
    pool = ThreadPoolExecutor(max_workers=max(1, threads), thread_name_prefix="impc-compile")
    futures = [pool.submit(lambda build=build: build().prepare()) for build in builders]
    try:
        yield
    finally:
        pool.shutdown(wait=True)
        for future in futures:
            future.result()  # a bug in a build is raised, not lost (a failed compile falls back by itself)

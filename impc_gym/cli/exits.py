"""How every command of the package ends (``impc-train``, ``impc-evaluate``, ``impc-tune``).

* Done: exit code 0.
* A user error (a ``ValueError``, a missing extra, the disk's ``OSError`` naming its file): one line
  ``<prog>: error: ...``, exit code 2.
* Interrupted by SIGINT (Ctrl-C) or SIGTERM: one line ``<prog>: interrupted; resume with <command>``
  naming the command that continues what was written, exit code 130 or 143 (128 + the signal, as a
  shell reports a command killed by it), no traceback, as pip and git end. SIGTERM is raised where
  the command is as Ctrl-C's ``KeyboardInterrupt`` is (:class:`Terminated`), so both unwind the same
  way: locks released, temp files removed, every row written whole, which is what ``--resume`` reads.
"""

from __future__ import annotations

import shlex
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from impc_gym.utils.files import os_error_text

EXIT_USAGE = 2
"""Exit code of a user error (argparse's)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread where the command is (a ``KeyboardInterrupt``, so that every
    handler of Ctrl-C handles it too and no ``except Exception`` swallows it)."""

    signum = signal.SIGTERM


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def typed_command(argv: Sequence[str], drop: Sequence[str] = (), add: Sequence[str] = ()) -> str:
    """The command line as the user runs it (``python train.py ...`` in a checkout, ``impc-train ...``
    installed), for a message: ``argv`` without the options ``drop``, with the arguments ``add`` that
    it lacks appended.

    Args:
        argv: the command's arguments, without the program.
        drop: flags to leave out (``--overwrite``).
        add: arguments to append unless present (``--resume``).
    """
    program = sys.argv[0] if sys.argv and sys.argv[0] else "impc"
    words = ["python", program] if program.endswith(".py") else [Path(program).name]
    kept = [a for a in argv if a not in drop]
    return shlex.join([*words, *kept, *(a for a in add if a not in kept)])


def has_option(argv: Sequence[str], option: str) -> bool:
    """Whether ``argv`` gives ``option`` (``--out DIR`` or ``--out=DIR``)."""
    return any(a == option or a.startswith(f"{option}=") for a in argv)


def run_command(prog: str, body: Callable[[], object], after_interrupt: Callable[[], str]) -> int:
    """Run ``body()`` and end as the module docstring says; returns the exit code.

    Args:
        prog: the command's name, first on every line printed.
        body: the command's work.
        after_interrupt: what the user can do after an interrupt, called then: ``"resume with
            <command>"`` or, when nothing was written that ``--resume`` continues, ``"start again with
            <command>"``.
    """
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if main_thread else None
    try:
        body()
    except (ValueError, ImportError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:  # the disk: permissions, space, a file-size limit
        print(f"{prog}: error: {os_error_text(e)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as e:
        print(f"{prog}: interrupted; {after_interrupt()}", file=sys.stderr)
        return 128 + getattr(e, "signum", signal.SIGINT)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    return 0

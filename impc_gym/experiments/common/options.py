"""The options every long run shares: where its tasks run, whether it shows progress, and what it may
do with an output folder that holds an earlier run. One frozen object, so that an entry point's
signature names what it computes and takes these six as one argument."""

from __future__ import annotations

import dataclasses

from impc_gym.utils.parallel import Backend


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How a long run flies and treats its output folder (checked on construction: ``ValueError``
    naming the option)."""

    workers: int = 1
    """Tasks at a time: processes (1 = this process), or with ``backend="ray"`` the CPUs of a local Ray;
    the results do not depend on it."""
    backend: str = "process"
    """``"process"`` (a pool of ``workers`` processes) or ``"ray"`` (tasks retried when a worker dies)."""
    address: str | None = None
    """With ``backend="ray"``: a running Ray cluster's address (``None``: start a local Ray)."""
    progress: bool = True
    """Draw a progress bar on stderr."""
    resume: bool = False
    """Continue the run its output folder holds, reusing what it finished."""
    overwrite: bool = False
    """Move a run its output folder holds aside (to ``<out>.old-N``) and start afresh."""

    def __post_init__(self) -> None:
        self.parallel()

    def parallel(self) -> Backend:
        """The :class:`~impc_gym.utils.parallel.Backend` of ``backend``, ``workers`` and ``address``."""
        return Backend(self.backend, self.workers, self.address)

    def single_process(self, what: str) -> None:
        """``ValueError`` naming ``what`` unless these options fly in this process alone (for the runs
        that do not spread over workers)."""
        if self.backend != "process" or self.address is not None or self.workers != 1:
            raise ValueError(f"--backend, --address, --workers: {what} runs in one process")

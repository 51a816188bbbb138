"""Every test flies with a flight store of its own session (never the user's ``~/.cache``), so that a
test's flights neither come from nor go to another run's store; ``built_once`` shares a folder that
whole commands fill between the session's xdist workers."""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from impc_gym.simulation.store import STORE_ENV


@pytest.fixture(scope="session", autouse=True)
def session_flight_store(tmp_path_factory):
    before = os.environ.get(STORE_ENV)
    os.environ[STORE_ENV] = str(tmp_path_factory.mktemp("flight-store"))
    yield
    if before is None:
        os.environ.pop(STORE_ENV, None)
    else:
        os.environ[STORE_ENV] = before


@pytest.fixture(scope="session")
def built_once(tmp_path_factory) -> Callable[[str, Callable[[Path], None]], Path]:
    """``built_once(name, build)``: the folder ``name`` after ``build(folder)`` filled it, built once per
    test session whichever of its xdist workers asks first (it takes a lock and builds; the others
    wait and read the same folder). For module fixtures that run whole commands and whose tests only
    read what the commands wrote: each worker building its own flew the same flights twice."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # this session's folder, shared by its workers (each has a subfolder)

    def build_or_wait(name: str, build: Callable[[Path], None]) -> Path:
        folder, done = root / name, root / f"{name}.done"
        with open(root / f"{name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not done.exists():
                shutil.rmtree(folder, ignore_errors=True)  # what a failed build left
                folder.mkdir()
                build(folder)
                done.touch()
        return folder

    return build_or_wait

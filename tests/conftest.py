"""Every test flies with a flight store of its own session (never the user's ``~/.cache``), so that a
test's flights neither come from nor go to another run's store."""

from __future__ import annotations

import os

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

"""Shared fixtures: the default vehicle and seeded random states."""

from __future__ import annotations

import os
from collections.abc import Iterator

# First, before NumPy loads in this process: sdre_tune keeps BLAS to one thread per process
# (why: sdre_tune/__init__.py), as every service and command process already had it, and the
# test workers and every process they start inherit it. Without it the tests' own processes
# ran OpenBLAS's threads beside the service processes they start on the same two cores:
# tests/sim_core/test_lanes.py took 305.6 s against 69.8 s (serial, beside two busy processes).
import sdre_tune  # noqa: F401  (imported for its side effect)

# isort: split
import numpy as np
import pytest

from sim_core import Vehicle
from tests.pg import PgServer, started_server

# Each test worker process (pytest-xdist's gw0, gw1, ...) takes its servers' ports from a
# range of its own, below the system's ephemeral ports (32768 up): two workers never pick
# the same port between choosing and binding it (sdre_tune.local.free_port). Set in every
# worker whatever it inherited: the controller process imports this file too, before it
# starts the workers, which inherit its environment (measured: with the range set only
# when unset, every worker inherited gw0's, and at 3 workers servers lost their ports).
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw"):
    _LO = 20000 + 1000 * (int(_WORKER[2:]) % 12)
    os.environ["SDRE_TUNE_PORTS"] = f"{_LO}-{_LO + 999}"


@pytest.fixture(scope="session")
def vehicle() -> Vehicle:
    """The default Proteo model (dissipative linear damping)."""
    return Vehicle.load("proteo")


def random_state(rng: np.random.Generator) -> np.ndarray:
    """A state of eq. (10) in the model's domain: |pitch| < 80 deg, moderate rates."""
    x = np.empty(12)
    x[0:6:2] = rng.uniform(-10, 10, 3)
    x[1:6:2] = rng.uniform(-2, 2, 3)
    x[6] = rng.uniform(-np.pi, np.pi)
    x[8] = rng.uniform(-np.radians(80), np.radians(80))
    x[10] = rng.uniform(-np.pi, np.pi)
    x[7:12:2] = rng.uniform(-1, 1, 3)
    return x


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    """A PostgreSQL server of the test session (see tests/pg.py)."""
    if os.environ.get("SDRE_TUNE_SKIP_PG") == "1":
        pytest.skip("SDRE_TUNE_SKIP_PG=1")
    server = started_server()
    yield server
    server.destroy()

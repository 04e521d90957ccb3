"""Each test worker takes its servers' ports from a range of its own (tests/conftest.py), and
``free_port`` keeps to the range it is given."""

from __future__ import annotations

import os
import socket

import pytest

from sdre_tune import local


def test_a_worker_has_a_port_range_of_its_own() -> None:
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:
        pytest.skip("not run by a pytest-xdist worker (./test.sh runs them)")
    lo = 20000 + 1000 * (int(worker[2:]) % 12)
    assert os.environ["SDRE_TUNE_PORTS"] == f"{lo}-{lo + 999}"


def test_free_port_keeps_to_its_range_and_skips_a_taken_port(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("SDRE_TUNE_PORTS", "32000-32009")
    monkeypatch.setattr(local, "_NEXT", {})
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 32000))
        got = [local.free_port() for _ in range(12)]
    assert 32000 not in got and all(32001 <= p <= 32009 for p in got)
    assert got[:9] == list(range(32001, 32010))  # in turn, then round again
    monkeypatch.setenv("SDRE_TUNE_PORTS", "9-x")
    with pytest.raises(RuntimeError, match="SDRE_TUNE_PORTS must be LO-HI"):
        local.free_port()

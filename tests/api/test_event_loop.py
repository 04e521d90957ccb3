"""The event loop stays free: a slow request on one route does not hold up the others.

A real uvicorn server (in a thread of this process, so the test can slow Optuna's storage
down) on a real SQLite file; the trajectory request is held inside its database read while
``/healthz`` must still answer.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient

from api.app import create_app
from api.settings import Settings
from sdre_tune.local import free_port
from tests.api.conftest import post_study, run_worker
from tuner import storage as st


@pytest.fixture
def live_app(tmp_path: Path) -> Iterator[tuple[str, int]]:
    """A uvicorn server on a study with finished trials; yields its URL and the study id."""
    db = f"sqlite:///{tmp_path / 'loop.db'}"
    app = create_app(Settings(db_url=db), dashboard=False)
    with TestClient(app) as c:
        sid = post_study(c, "loop", n_trials=3)["id"]
    run_worker(db)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}", sid
    server.should_exit = True
    thread.join(10)


def test_healthz_answers_while_a_trajectory_read_is_held_up(
    live_app: tuple[str, int], monkeypatch: pytest.MonkeyPatch
) -> None:
    url, sid = live_app
    entered, release = threading.Event(), threading.Event()
    original = st.trial_by_number

    def slow_trial_by_number(*args: Any) -> Any:
        # As a read stuck behind SQLite's busy timeout would be (the route reads its trial
        # through ``tuner.storage.trial_by_number``).
        entered.set()
        release.wait(20)
        return original(*args)

    monkeypatch.setattr(st, "trial_by_number", slow_trial_by_number)
    answer: dict[str, Any] = {}

    def fetch() -> None:
        answer["r"] = httpx.get(f"{url}/api/v1/studies/{sid}/trials/1/trajectory", timeout=60)

    slow = threading.Thread(target=fetch)
    slow.start()
    try:
        assert entered.wait(20), "the trajectory request never reached the storage"
        t0 = time.perf_counter()
        health = httpx.get(f"{url}/healthz", timeout=5)
        waited = time.perf_counter() - t0
        assert health.status_code == 200 and health.json()["status"] == "ok"
        assert not release.is_set()  # answered while the trajectory read was still held
    finally:
        release.set()
        slow.join(60)
    assert answer["r"].status_code == 200, answer["r"].text
    assert answer["r"].json()["trial"] == 1
    assert waited < 5

"""The run history keeps finished trials it has served (api.deps.finished_trials): a page read
again is the same page, read without the trials' rows, and a trial that was running when a
page showed it is shown as it ended. The same for one trial (api.deps.frozen_trials: one
trial, ``/best`` and the export), and the study's attributes read in one statement."""

from __future__ import annotations

from typing import Any

import optuna
import sqlalchemy as sa
from fastapi.testclient import TestClient

from api.deps import Kept
from tests.api.conftest import post_study, run_worker

V1 = "/api/v1"


def _statements(client: TestClient) -> list[str]:
    """Every SQL statement the app runs from now on on Optuna's tables: through its Optuna
    storage and through the event loop's engine (the page reads with that one)."""
    seen: list[str] = []
    ctx = client.app.state.ctx  # type: ignore[attr-defined]
    for engine in (ctx.storage._backend.engine, ctx.reads):
        sa.event.listen(engine, "before_cursor_execute", lambda *a: seen.append(a[2]))
    return seen


def _page(client: TestClient, sid: int, **params: Any) -> dict[str, Any]:
    r = client.get(f"{V1}/studies/{sid}/trials", params=params)
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


def test_a_page_read_again_is_the_same_and_reads_no_trial_rows(
    client: TestClient, db_url: str
) -> None:
    s = post_study(client, "cache", n_trials=5)
    run_worker(db_url)
    first = _page(client, s["id"])
    assert len(first["items"]) == 5
    # The same trials as the one-trial route shows them (it has a cache of its own).
    for item in first["items"]:
        assert client.get(f"{V1}/studies/{s['id']}/trials/{item['number']}").json() == item
    seen = _statements(client)
    assert _page(client, s["id"]) == first
    assert seen and not any("trial_params" in q or "trial_user_attributes" in q for q in seen)


def test_a_running_trial_is_read_until_it_ends(client: TestClient, db_url: str) -> None:
    s = post_study(client, "running", n_trials=2)
    run_worker(db_url)
    study = optuna.load_study(study_name="running", storage=db_url)
    trial = study.ask()
    trial.suggest_float("extra", 0.0, 1.0)
    shown = _page(client, s["id"])["items"]
    assert len(shown) == 3 and shown[-1]["state"] == "running"
    study.tell(trial, 7.5)
    again = _page(client, s["id"])["items"]
    assert again[-1]["state"] == "complete" and again[-1]["values"] == [7.5]
    assert again[:-1] == shown[:-1]


def test_the_cache_keeps_only_its_size_dropping_the_least_recently_used() -> None:
    from api.schemas import TrialOut

    def out(n: int) -> TrialOut:
        return TrialOut(
            number=n,
            state="complete",
            values=[float(n)],
            Q=None,
            R=None,
            params={},
            metrics=None,
            normalized=None,
            failure=None,
            paper=False,
            has_trajectory=False,
            started_at=None,
            completed_at=None,
            duration_s=None,
        )

    cache: Kept[int, TrialOut] = Kept(size=3)
    for n in range(3):
        cache.put(n, out(n))
    assert cache.get(0) is not None  # 0 is now the most recently used
    cache.put(3, out(3))
    assert cache.get(1) is None and [cache.get(n) is not None for n in (0, 2, 3)] == [True] * 3


def test_one_trial_running_is_read_until_it_ends_and_then_kept(
    client: TestClient, db_url: str
) -> None:
    s = post_study(client, "one-running", n_trials=2)
    run_worker(db_url)
    study = optuna.load_study(study_name="one-running", storage=db_url)
    trial = study.ask()
    trial.suggest_float("extra", 0.0, 1.0)
    url = f"{V1}/studies/{s['id']}/trials/{trial.number}"
    assert client.get(url).json()["state"] == "running"
    study.tell(trial, 7.5)
    ended = client.get(url).json()
    assert ended["state"] == "complete" and ended["values"] == [7.5]
    seen = _statements(client)
    assert client.get(url).json() == ended
    assert not any("trial_params" in q or "trial_user_attributes" in q for q in seen)


def test_best_and_export_read_no_trial_rows_the_second_time(
    client: TestClient, db_url: str
) -> None:
    s = post_study(client, "best-kept", n_trials=4)
    run_worker(db_url)
    best = client.get(f"{V1}/studies/{s['id']}/best").json()
    export = client.get(f"{V1}/studies/{s['id']}/export.yaml").text
    seen = _statements(client)
    assert client.get(f"{V1}/studies/{s['id']}/best").json() == best
    again = client.get(f"{V1}/studies/{s['id']}/export.yaml").text
    # The same file but for the time of the export.
    assert [x for x in again.splitlines() if "exported_at" not in x] == [
        x for x in export.splitlines() if "exported_at" not in x
    ]
    assert seen and not any("trial_params" in q or "trial_user_attributes" in q for q in seen)


def test_the_study_attributes_read_equal_optunas(client: TestClient, db_url: str) -> None:
    from tuner import storage as st

    post_study(client, "attrs", n_trials=2)
    run_worker(db_url)
    storage = optuna.storages.RDBStorage(db_url)
    sid = storage.get_study_id_from_name("attrs")
    storage.set_study_user_attr(sid, "extra", {"a": [1, 2.5, None], "b": "x"})
    ours = st.study_user_attrs(storage, sid)
    assert ours == storage.get_study_user_attrs(sid) and ours["extra"]["a"] == [1, 2.5, None]
    memory = optuna.storages.InMemoryStorage()
    mid = memory.create_new_study([optuna.study.StudyDirection.MINIMIZE], "m")
    memory.set_study_user_attr(mid, "k", 3)
    assert st.study_user_attrs(memory, mid) == {"k": 3}


def _optuna_dashboard(client: TestClient) -> Any:
    from api.web import OptunaDashboardRouter

    node = client.app.middleware_stack  # type: ignore[attr-defined]
    while node is not None and not isinstance(node, OptunaDashboardRouter):
        node = getattr(node, "app", None)
    assert node is not None, "optuna-dashboard is not installed"
    return node


def test_optuna_dashboard_keeps_no_large_study_in_memory(
    client: TestClient, db_url: str, monkeypatch: Any
) -> None:
    """optuna-dashboard keeps a study's every trial in its cache for good, and so does its
    cached storage; a study above ``OPTUNA_DASHBOARD_KEEPS`` trials is dropped from both
    after each request, and what it read is not in the API's own Optuna cache."""
    from api import web

    s = post_study(client, "od", n_trials=5)
    run_worker(db_url)
    oid = client.get(f"{V1}/studies/{s['id']}").json()["optuna_study_id"]
    od = _optuna_dashboard(client)
    ctx = client.app.state.ctx  # type: ignore[attr-defined]
    cached_before = len(ctx.storage._studies.get(oid).trials) if oid in ctx.storage._studies else 0

    def look() -> None:
        r = client.get(f"/api/studies/{oid}?after=0")
        assert r.status_code == 200 and len(r.json()["trials"]) == 5

    released: list[bool] = []
    monkeypatch.setattr(web, "release_memory", lambda: released.append(True) or True)
    look()  # small: optuna-dashboard keeps it, as it would
    assert len(od._od_cache._trials_cache[oid]) == 5
    assert len(od.storage._studies[oid].trials) == 5
    assert od.storage is not ctx.storage
    assert not released  # nothing dropped, nothing to give back
    monkeypatch.setattr(web, "OPTUNA_DASHBOARD_KEEPS", 4)
    look()  # "large": dropped once the request is answered, and the memory given back
    assert oid not in od._od_cache._trials_cache and oid not in od.storage._studies
    assert released
    cached = len(ctx.storage._studies.get(oid).trials) if oid in ctx.storage._studies else 0
    assert cached == cached_before


def test_release_memory_hands_freed_memory_back_where_glibc_is() -> None:
    """``web.release_memory`` calls glibc's ``malloc_trim``: True on a glibc Linux (this
    suite's machines), and it must not disturb anything still in use."""
    import platform

    from api import web

    keep = [bytes(1000) for _ in range(1000)]
    want = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert web.release_memory() is want
    assert all(len(b) == 1000 for b in keep)

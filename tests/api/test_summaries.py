"""The trial summaries: the pages' best, front, history sample and lines, kept as trials finish.

Checked against Optuna's own view of the same study (its trials, ``best_trials``), so the
summaries can never quietly disagree with the storage they summarize.
"""

from __future__ import annotations

import time
from typing import Any

import optuna
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from api import summaries
from api.app import create_app
from api.db import StudyRow, TrialSummaryRow, make_engine, utcnow
from api.migrate import init_db
from api.schemas import SummaryOut
from api.settings import Settings
from tests.api.conftest import post_study, run_worker
from tuner import storage as st
from tuner.study import chosen_trial


def test_levels_and_sample_levels() -> None:
    assert [summaries.level(n) for n in (0, 1, 2, 3, 4, 6, 8, 12, 1024)] == [
        summaries.TOP_LEVEL,
        0,
        1,
        0,
        2,
        1,
        3,
        2,
        10,
    ]
    assert summaries.sample_level(100, 2000) == 0
    assert summaries.sample_level(2001, 2000) == 1
    assert summaries.sample_level(100_000, 2000) == 6  # 100,000 / 64 = 1,563 points
    # The level's sample is within the budget (plus trial 0) for any study size.
    for n in (1, 999, 5000, 65_537, 100_000):
        lvl = summaries.sample_level(n, 1000)
        assert sum(1 for k in range(n) if summaries.level(k) >= lvl) <= 1000 + 1


def _optuna_trials(db_url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    storage = optuna.storages.RDBStorage(db_url)
    return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)


def _summary(client: TestClient, sid: int, **query: Any) -> dict[str, Any]:
    r = client.get(f"/api/v1/studies/{sid}/summary", params=query)
    assert r.status_code == 200, r.text
    # The body is built without a model per point: it must be exactly the model's JSON.
    assert SummaryOut.model_validate_json(r.content).model_dump_json().encode() == r.content
    body: dict[str, Any] = r.json()
    return body


def test_summary_agrees_with_optunas_trials(client: TestClient, db_url: str) -> None:
    s = post_study(client, n_trials=24)
    assert run_worker(db_url) == 24
    trials = _optuna_trials(db_url, s["name"])
    full = _summary(client, s["id"])
    assert full["seq"] == 24 and full["study"]["n_done"] == 24
    assert not full["history_sample"]["sampled"]
    by_number = {p["number"]: p for p in full["history"]}
    assert set(by_number) == {t.number for t in trials}
    # One worker: the counting order is the number order, so "improved" is the running best.
    best = float("inf")
    for t in sorted(trials, key=lambda t: t.number):
        p = by_number[t.number]
        assert p["state"] == ("fail" if st.is_failure(t) else t.state.name.lower())
        if p["state"] == "complete":
            assert p["values"] == pytest.approx(list(t.values))
            assert p.get("improved", False) == (t.values[0] < best)
            best = min(best, t.values[0])
        assert p.get("paper", False) == st.is_paper(t)
    chosen = chosen_trial(optuna.load_study(study_name=s["name"], storage=db_url))
    assert chosen is not None and full["best_trial"] == chosen.number
    assert full["paper_trial"] == next(t.number for t in trials if st.is_paper(t))
    # The lines carry the weights the trials stored; the top ones are the best by value.
    weights = {
        t.number: t.user_attrs[st.Q] + t.user_attrs[st.R] for t in trials if st.Q in t.user_attrs
    }
    for line in full["lines"] + full["top"]:
        assert line["weights"] == pytest.approx(weights[line["number"]])
    ran = sorted(
        (t for t in trials if t.state.name == "COMPLETE" and not st.is_failure(t)),
        key=lambda t: (t.values[0], t.number),
    )
    assert [p["number"] for p in full["top"]] == [t.number for t in ran[:50]]
    assert client.get(f"/api/v1/studies/{s['id']}/best").json()["trial"] == chosen.number


def test_a_sampled_summary_keeps_every_improvement_and_the_paper(
    client: TestClient, db_url: str
) -> None:
    s = post_study(client, n_trials=24)
    run_worker(db_url)
    full = _summary(client, s["id"])
    small = _summary(client, s["id"], points=10, lines=10)
    info = small["history_sample"]
    assert info["sampled"] and info["level"] == 2 and info["stride"] == 4
    kept = {p["number"] for p in small["history"]}
    marked = {p["number"] for p in full["history"] if p.get("improved") or p.get("paper")}
    assert marked <= kept
    assert kept - marked <= {n for n in range(24) if n % 4 == 0}
    assert {p["number"] for p in small["lines"]} <= {n for n in range(24) if n % 4 == 0}


def test_summary_is_incremental_by_seq(client: TestClient, db_url: str) -> None:
    s = post_study(client, n_trials=6)
    run_worker(db_url)
    first = _summary(client, s["id"])
    assert first["seq"] == 6
    again = _summary(client, s["id"], since=first["seq"])
    assert again["history"] == [] and again["lines"] == []
    assert again["top"] == first["top"]  # the best are always sent
    # More budget: only the new trials come back.
    engine = make_engine(db_url)
    with engine.begin() as c:
        c.execute(sa.update(StudyRow).values(n_trials=10, state="running"))
    run_worker(db_url)
    later = _summary(client, s["id"], since=first["seq"])
    assert later["seq"] == 10
    assert {p["number"] for p in later["history"]} == {6, 7, 8, 9} | {
        p["number"] for p in later["history"] if p.get("improved")
    }
    assert all(p["number"] >= 6 for p in later["history"])


def test_the_multi_objective_front_is_optunas(client: TestClient, db_url: str) -> None:
    s = post_study(client, n_trials=12, objective={"kind": "multi"})
    run_worker(db_url)
    study = optuna.load_study(study_name=s["name"], storage=db_url)
    expected = {t.number for t in study.best_trials if not st.is_failure(t)}
    got = _summary(client, s["id"])
    assert {p["number"] for p in got["front"]} == expected
    assert all(p["front"] for p in got["front"])
    best = client.get(f"/api/v1/studies/{s['id']}/best").json()
    assert {p["trial"] for p in best["pareto_front"]} == expected
    assert best["trial"] == min(got["front"], key=lambda p: p["values"][0])["number"]


def test_front_updates_on_known_values(db_url: str) -> None:
    engine = init_db(db_url)
    with engine.begin() as c:
        sid = c.execute(
            sa.insert(StudyRow).values(
                name="f",
                spec={"objective": {"kind": "multi"}},
                state="running",
                n_trials=9,
                n_claimed=0,
                n_done=0,
                n_complete=0,
                n_pruned=0,
                n_failed=0,
                n_lost=0,
                created_at=utcnow(),
                updated_at=utcnow(),
            )
        ).inserted_primary_key[0]
    points = [(3.0, 1.0), (1.0, 3.0), (2.0, 2.0), (2.5, 2.5), (1.0, 3.0), (0.5, 0.5)]
    fronts = []
    for i, v in enumerate(points):
        with engine.begin() as c:
            c.execute(sa.update(StudyRow).values(n_done=i + 1))
            summaries.record(c, sid, i, counted="complete", values=v, paper=False, weights=None)
            fronts.append(sorted(p.number for p in summaries.front(c, sid)))
    # (2.5, 2.5) is dominated by (2, 2); the repeat of (1, 3) does not join; (0.5, 0.5) beats all.
    assert fronts == [[0], [0, 1], [0, 1, 2], [0, 1, 2], [0, 1, 2], [5]]


def test_studies_counted_before_the_table_are_backfilled(client: TestClient, db_url: str) -> None:
    s = post_study(client, n_trials=8)
    run_worker(db_url)
    before = _summary(client, s["id"])
    engine = make_engine(db_url)
    with engine.begin() as c:
        c.execute(sa.delete(TrialSummaryRow))
        c.execute(sa.update(StudyRow).values(paper_trial=None))
    assert _summary(client, s["id"])["history"] == []
    init_db(db_url)  # a start after the upgrade
    after = _summary(client, s["id"])
    assert after["history"] == before["history"]
    assert after["best_trial"] == before["best_trial"]
    assert after["paper_trial"] == before["paper_trial"]


@pytest.mark.parametrize(
    "query",
    ["since=-1", "since=abc", "points=5", "points=100000", "lines=0", "top=-1", "top=9999"],
)
def test_bad_summary_queries_are_422(client: TestClient, query: str) -> None:
    s = post_study(client)
    r = client.get(f"/api/v1/studies/{s['id']}/summary?{query}")
    assert r.status_code == 422, r.text
    assert query.split("=")[0] in r.text
    assert client.get("/api/v1/studies/999/summary").status_code == 404


def test_a_summary_is_kept_until_the_study_changes(client: TestClient, db_url: str) -> None:
    s = post_study(client, n_trials=6)
    run_worker(db_url)
    first = _summary(client, s["id"])
    seen: list[str] = []
    reads = client.app.state.ctx.reads  # type: ignore[attr-defined]
    sa.event.listen(reads, "before_cursor_execute", lambda *a: seen.append(a[2]))
    assert _summary(client, s["id"]) == first
    assert not any(TrialSummaryRow.__tablename__ in q for q in seen)  # served as kept
    # Another trial counted changes the study's view: the summary is made again.
    engine = make_engine(db_url)
    with engine.begin() as c:
        c.execute(sa.update(StudyRow).values(n_failed=StudyRow.n_failed + 1))
    again = _summary(client, s["id"])
    assert any(TrialSummaryRow.__tablename__ in q for q in seen)
    assert again["study"]["n_failed"] == first["study"]["n_failed"] + 1
    assert again["history"] == first["history"]
    # A poll is kept the same way: asked again, served as kept; the study changes, made again.
    seen.clear()
    poll = _summary(client, s["id"], since=2)
    assert any(TrialSummaryRow.__tablename__ in q for q in seen)
    seen.clear()
    assert _summary(client, s["id"], since=2) == poll
    assert not any(TrialSummaryRow.__tablename__ in q for q in seen)
    with engine.begin() as c:
        c.execute(sa.update(StudyRow).values(n_failed=StudyRow.n_failed + 1))
    assert _summary(client, s["id"], since=2)["study"]["n_failed"] == poll["study"]["n_failed"] + 1
    assert any(TrialSummaryRow.__tablename__ in q for q in seen)


def _running_study(client: TestClient, db_url: str) -> tuple[dict[str, Any], sa.Engine]:
    """A finished 6-trial study marked running again (so that its answers may be served
    late), and an engine on its database to change it with."""
    s = post_study(client, n_trials=6)
    run_worker(db_url)
    engine = make_engine(db_url)
    with engine.begin() as c:
        c.execute(sa.update(StudyRow).values(state="running"))
    return s, engine


def test_a_running_studys_summary_is_served_up_to_its_max_age(db_url: str) -> None:
    """While a study runs it changes with every trial; its summary is served as made for
    ``summary_max_age`` seconds (a page's next poll brings the rest), then made again; an
    ended study is never served late."""
    app = create_app(Settings(db_url=db_url, summary_max_age=0.6))
    with TestClient(app) as client:
        s, engine = _running_study(client, db_url)
        first = _summary(client, s["id"])
        assert first["study"]["state"] == "running"
        seen: list[str] = []
        sa.event.listen(app.state.ctx.reads, "before_cursor_execute", lambda *a: seen.append(a[2]))

        def made() -> bool:
            out = any(TrialSummaryRow.__tablename__ in q for q in seen)
            seen.clear()
            return out

        t0 = time.monotonic()
        with engine.begin() as c:
            c.execute(sa.update(StudyRow).values(n_failed=StudyRow.n_failed + 1))
        late = _summary(client, s["id"])
        assert time.monotonic() - t0 < 0.6  # else this machine is too slow to tell
        assert late == first and not made()  # the study changed, the answer is young
        time.sleep(0.7)
        fresh = _summary(client, s["id"])
        assert made() and fresh["study"]["n_failed"] == first["study"]["n_failed"] + 1
        # A poll that had caught up is not served late: the page would ask it again.
        caught_up = _summary(client, s["id"], since=6)
        assert caught_up["seq"] == 6 and caught_up["history"] == [] and made()
        with engine.begin() as c:
            c.execute(sa.update(StudyRow).values(n_pruned=StudyRow.n_pruned + 1))
        assert _summary(client, s["id"], since=6)["study"]["n_pruned"] == (
            caught_up["study"]["n_pruned"] + 1
        )
        assert made()
        # Ended: the next request sees it at once, however young the kept answer.
        with engine.begin() as c:
            c.execute(sa.update(StudyRow).values(state="completed"))
        assert _summary(client, s["id"])["study"]["state"] == "completed" and made()


def test_a_large_summary_is_sent_gzipped_to_a_client_that_takes_it(
    client: TestClient, db_url: str
) -> None:
    import gzip
    import json

    from api.deps import Summaries

    s = post_study(client, n_trials=6)
    run_worker(db_url)
    ctx = client.app.state.ctx  # type: ignore[attr-defined]
    plain = client.get(f"/api/v1/studies/{s['id']}/summary", headers={"Accept-Encoding": ""})
    assert plain.headers.get("content-encoding") is None
    assert "Accept-Encoding" in plain.headers["vary"]
    small = len(plain.content)
    ctx.summaries = Summaries()
    ctx.summaries.GZIP_FROM = small // 2  # this study's summary counts as large
    raw = client.get(f"/api/v1/studies/{s['id']}/summary", headers={"Accept-Encoding": "gzip"})
    assert raw.headers["content-encoding"] == "gzip"
    # httpx decoded it: the same document as the plain one.
    assert raw.json() == plain.json()
    # And kept gzipped: the next answer is the same compressed bytes.
    key = next(iter(ctx.summaries._items))
    kept = ctx.summaries._items[key]
    body, gz = kept.body, kept.gz
    assert gz is not None and json.loads(gzip.decompress(gz)) == json.loads(body)
    again = client.get(f"/api/v1/studies/{s['id']}/summary", headers={"Accept-Encoding": "gzip"})
    assert again.headers["content-encoding"] == "gzip" and again.json() == plain.json()


def test_the_kept_summaries_are_bounded_in_count_and_bytes() -> None:
    from api.deps import Summaries

    kept = Summaries(size=3, max_bytes=100)
    study: Any = object()  # any view: only compared with itself
    for k in range(3):
        kept.put(k, study, b"x" * 30)
    assert kept.get(0, study) is not None
    kept.put(3, study, b"x" * 30)
    assert kept.get(1, study) is None and kept.bytes == 90
    kept.put(4, study, b"x" * 60)
    assert kept.bytes <= 100 and kept.get(4, study) is not None
    assert kept.get(0, study) is None


def test_a_large_running_studys_aged_summary_is_remade_in_the_background(
    db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From ``REFRESH_FROM`` new trials on, a running study's aged answer is served once
    more while a thread makes its successor; the next requests get the new one. An ended
    study is still never served late."""
    from api.routes import results

    monkeypatch.setattr(results, "REFRESH_FROM", 1)  # this small study counts as large
    app = create_app(Settings(db_url=db_url, summary_max_age=0.2))
    with TestClient(app) as client:
        s, engine = _running_study(client, db_url)
        first = _summary(client, s["id"])
        with engine.begin() as c:
            c.execute(sa.update(StudyRow).values(n_failed=StudyRow.n_failed + 1))
        time.sleep(0.3)  # older than its max age
        assert _summary(client, s["id"]) == first  # served once more, its successor under way
        deadline = time.monotonic() + 10
        while (now := _summary(client, s["id"]))["study"]["n_failed"] == first["study"]["n_failed"]:
            assert time.monotonic() < deadline, "the summary was never made again"
            time.sleep(0.05)
        assert now["study"]["n_failed"] == first["study"]["n_failed"] + 1
        with engine.begin() as c:
            c.execute(sa.update(StudyRow).values(state="completed"))
        assert _summary(client, s["id"])["study"]["state"] == "completed"


def test_one_remake_per_summary_at_a_time_and_a_failed_one_is_not_kept() -> None:
    import asyncio

    from api.deps import Summaries

    class View:  # what ``Summaries`` compares: the state, and the view itself
        def __init__(self, state: str) -> None:
            self.state = state

    running: Any = View("running")
    kept = Summaries(max_age=0.0)
    kept.put("k", running, b"old")
    assert kept.stale("k", running) == (b"old", None)
    completed: Any = View("completed")
    assert kept.stale("k", completed) is None  # an ended study: never late
    kept.put("e", running, b"none new", empty=True)
    assert kept.stale("e", running) is None  # nothing new in it: the page would ask again
    calls: list[int] = []

    def make() -> bytes:
        calls.append(1)
        time.sleep(0.05)
        return b"new"

    def broken() -> bytes:
        raise RuntimeError("the database went away")

    async def go() -> None:
        kept.refresh("k", running, make, empty=False)
        kept.refresh("k", running, make, empty=False)  # under way: not started twice
        await asyncio.gather(*kept._refreshing.values())
        kept.refresh("x", running, broken, empty=False)
        await asyncio.gather(*kept._refreshing.values())

    asyncio.run(go())
    assert calls == [1] and kept.get("k", running) == (b"new", None)
    assert kept.get("x", running) is None and not kept._refreshing

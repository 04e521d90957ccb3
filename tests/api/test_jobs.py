"""Jobs: simulations and certifications off the request path, in chunks any worker takes.

On both backends: the inline budget, the job resources (202 and Location, poll, list,
cancel), a certification's report whatever its split (and equal to the CLI's), the bounds
(429 with Retry-After), the order workers take work in, bad input; and a worker killed with
SIGKILL in the middle of a chunk.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from api import jobs
from api.app import create_app
from api.db import JobChunkRow, JobRow
from api.migrate import init_db
from api.settings import Settings
from api.worker import Worker
from sdre_tune.local import sdre_tune_command
from sim_core import Gains, get_scenario
from tests.api.conftest import post_study, run_worker
from tuner.certify import certify
from tuner.conditions import ConditionsSpec

V1 = "/api/v1"
#: A cheap certification: station keeping cut to 5 s.
CERT: dict[str, Any] = {"scenario": "station", "duration": 5.0, "Q": [2.0] * 12, "R": [0.5] * 6}


def _job(client: TestClient, r: Any) -> dict[str, Any]:
    """The job a 202 names, read back from its Location."""
    assert r.status_code == 202, r.text
    assert r.headers["location"] == r.json()["url"]
    got = client.get(r.headers["location"])
    assert got.status_code == 200, got.text
    body: dict[str, Any] = got.json()
    return body


def _metrics(report: dict[str, Any]) -> dict[str, Any]:
    return {label: g["metrics"] for label, g in report["gains"].items()}


def _close(a: Any, b: Any, tol: float = 1e-9) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _close(a[k], b[k], tol)
    elif a is None or b is None:
        assert a is None and b is None
    else:
        assert abs(a - b) <= tol * max(1.0, abs(a)), (a, b)


def test_a_short_fast_run_is_answered_at_once_and_a_long_one_is_a_job(
    client: TestClient, db_url: str
) -> None:
    body = {"scenario": "station", "duration": 5.0}
    inline = client.post(f"{V1}/simulate", json=body)
    assert inline.status_code == 200, inline.text
    queued = _job(client, client.post(f"{V1}/simulate", json={**body, "job": True}))
    ref = _job(client, client.post(f"{V1}/simulate", json={**body, "engine": "reference"}))
    # Over the budget: 120 s of 10 ms steps on the fast engine.
    long = _job(client, client.post(f"{V1}/simulate", json={"scenario": "spiral", "duration": 120}))
    for j in (queued, ref, long):
        assert j["kind"] == "simulate" and j["state"] == "queued" and j["result"] is None
        assert j["progress"] == {
            "done": 0,
            "total": 1,
            "fraction": 0.0,
            "chunks_done": 0,
            "chunks": 1,
        }
    run_worker(db_url)
    done = client.get(queued["url"]).json()
    assert done["state"] == "completed" and done["progress"]["fraction"] == 1.0
    assert done["result"]["max_error"] == inline.json()["max_error"]  # the same run
    assert done["result"]["trajectory"] == inline.json()["trajectory"]
    assert client.get(ref["url"]).json()["result"]["engine"] == "reference"
    assert client.get(long["url"]).json()["result"]["duration"] == 120.0
    page = client.get(f"{V1}/jobs", params={"kind": "simulate", "limit": 2}).json()
    assert page["total"] == 3 and [j["id"] for j in page["items"]] == [long["id"], ref["id"]]
    assert all(j["result"] is None for j in page["items"])  # the list leaves results out


def test_no_inline_slot_makes_every_run_a_job(db_url: str) -> None:
    app = create_app(Settings(db_url=db_url, inline_runs=0), dashboard=False)
    with TestClient(app) as c:
        r = c.post(f"{V1}/simulate", json={"scenario": "station", "duration": 2.0})
        assert r.status_code == 202 and r.json()["kind"] == "simulate"


def test_a_certification_is_the_same_whatever_its_split_and_the_same_as_the_cli_s(
    client: TestClient, db_url: str
) -> None:
    # 130 conditions: three chunks (48, 40, 42: whole lane groups), taken by two workers.
    r = client.post(f"{V1}/certify", json={**CERT, "conditions": 130, "seed": 7})
    job = _job(client, r)
    assert job["kind"] == "certify" and job["progress"]["chunks"] == 3
    assert job["progress"]["total"] == 130
    a = Worker(db_url, poll=0.1)
    b = Worker(db_url, poll=0.1)
    # Two workers in turn: each takes what is queued when it looks.
    first = jobs.claim_chunk(a.db, a.id)
    assert first is not None
    a._run_chunk(first)
    b.run(exit_when_idle=True)
    done = client.get(job["url"]).json()
    assert done["state"] == "completed", done
    assert done["progress"]["done"] == 130 and done["progress"]["chunks_done"] == 3
    sc = get_scenario("station", duration=5.0)
    local = certify(
        {"baseline": sc.paper_gains, "tuned": Gains(tuple(CERT["Q"]), tuple(CERT["R"]))},
        sc,
        n=130,
        seed=7,
        conditions=ConditionsSpec(),
    ).to_json()
    _close(_metrics(done["result"]), _metrics(local))
    assert done["result"]["conditions"] == 130 and done["result"]["seed"] == 7


def test_a_certification_job_reports_the_worst_case_found_as_the_cli_does(
    client: TestClient, db_url: str
) -> None:
    job = _job(
        client, client.post(f"{V1}/certify", json={**CERT, "conditions": 4, "worst_case": 4})
    )
    Worker(db_url, poll=0.1).run(exit_when_idle=True)
    done = client.get(job["url"]).json()
    assert done["state"] == "completed", done
    sc = get_scenario("station", duration=5.0)
    local = certify(
        {"baseline": sc.paper_gains, "tuned": Gains(tuple(CERT["Q"]), tuple(CERT["R"]))},
        sc,
        n=4,
        seed=CERT.get("seed", 1),
        conditions=ConditionsSpec(),
        worst_case=4,
    ).to_json()
    for label in ("baseline", "tuned"):
        got, want = (
            done["result"]["gains"][label]["worst_case"],
            local["gains"][label]["worst_case"],
        )
        assert got["condition"] == want["condition"] and got["runs"] == 4
        assert got["position"] == pytest.approx(want["position"], rel=1e-9)


def test_a_trial_s_certification_job_is_stored_with_the_trial(
    client: TestClient, db_url: str
) -> None:
    s = post_study(client, n_trials=2)
    run_worker(db_url)
    path = f"{V1}/studies/{s['id']}/trials/0"
    assert client.get(f"{path}/certification").status_code == 404
    job = _job(
        client, client.post(f"{path}/certify", json={"conditions": 12, "spec": {"position": 1}})
    )
    assert job["target"] == {"study": s["id"], "trial": 0}
    run_worker(db_url)
    done = client.get(job["url"]).json()
    assert done["state"] == "completed"
    stored = client.get(f"{path}/certification")
    assert stored.status_code == 200
    cert = stored.json()
    assert cert["conditions"] == 12 and set(cert["gains"]) == {"paper", "trial 0"}
    _close(_metrics(cert), _metrics(done["result"]))
    assert (
        cert["gains"]["trial 0"]["violations"] == done["result"]["gains"]["trial 0"]["violations"]
    )
    best = client.get(f"{V1}/studies/{s['id']}/best", params={"trial": 0}).json()
    assert best["certification"] is not None


def test_the_bounds_answer_429_with_retry_after(db_url: str) -> None:
    app = create_app(Settings(db_url=db_url, max_jobs=2, max_jobs_per_token=2), dashboard=False)
    with TestClient(app) as c:
        body = {"scenario": "station", "duration": 2.0, "job": True}
        assert c.post(f"{V1}/simulate", json=body).status_code == 202
        assert c.post(f"{V1}/certify", json={**CERT, "conditions": 8}).status_code == 202
        full = c.post(f"{V1}/simulate", json=body)
        assert full.status_code == 429
        assert int(full.headers["retry-after"]) >= jobs.RETRY_AFTER_MIN
        assert "at most 2" in full.json()["detail"] and full.json()["retry_after"] >= 1
        # An inline run is not a job: still answered.
        assert c.post(f"{V1}/simulate", json={**body, "job": False}).status_code == 200
        # Once the workers have run them, there is room again.
        run_worker(db_url)
        assert c.post(f"{V1}/simulate", json=body).status_code == 202


def test_the_per_token_bound_leaves_room_for_other_tokens(db_url: str) -> None:
    engine = init_db(db_url)
    with Session(engine) as s:
        for _ in range(2):
            jobs.submit(s, "simulate", {}, 1, owner="a", max_jobs=10, max_per_owner=2)
        with pytest.raises(jobs.QueueFullError, match="this token has 2 jobs"):
            jobs.submit(s, "simulate", {}, 1, owner="a", max_jobs=10, max_per_owner=2)
        jobs.submit(s, "simulate", {}, 1, owner="b", max_jobs=10, max_per_owner=2)
        with pytest.raises(jobs.QueueFullError, match="the service has 3 jobs"):
            jobs.submit(s, "simulate", {}, 1, owner="c", max_jobs=3, max_per_owner=2)
    engine.dispose()
    assert jobs.owner_of("secret") != jobs.owner_of("other") and jobs.owner_of(None) == ""
    assert "secret" not in jobs.owner_of("secret")


class _Recording(Worker):
    """A worker that notes the kind of each piece of work it runs, in order."""

    def __init__(self, url: str) -> None:
        super().__init__(url, poll=0.05)
        self.order: list[str] = []

    def _run_chunk(self, c: jobs.ChunkClaim) -> None:
        self.order.append("job")
        super()._run_chunk(c)

    def _run_claim(self, c: Any) -> None:
        self.order.append("trial")
        super()._run_claim(c)


def test_workers_alternate_between_trials_and_jobs(client: TestClient, db_url: str) -> None:
    # A study with trials to run and a burst of jobs: neither waits for the other to drain.
    post_study(client, n_trials=6)
    for _ in range(4):
        client.post(f"{V1}/simulate", json={"scenario": "station", "duration": 2.0, "job": True})
    w = _Recording(db_url)
    w.run(exit_when_idle=True)
    assert w.order[:8] == ["job", "trial"] * 4, w.order
    assert w.order.count("trial") == 6 and w.order.count("job") == 4


def test_the_higher_priority_job_goes_first(client: TestClient, db_url: str) -> None:
    cert = _job(client, client.post(f"{V1}/certify", json={**CERT, "conditions": 8}))
    sim = _job(client, client.post(f"{V1}/simulate", json={"scenario": "station", "job": True}))
    assert sim["priority"] > cert["priority"]
    w = Worker(db_url)
    c = jobs.claim_chunk(w.db, w.id)
    assert c is not None and c.job_id == sim["id"]  # the newer simulation before the certification


def test_a_cancelled_job_is_not_run_and_an_ended_one_cannot_be_cancelled(
    client: TestClient, db_url: str
) -> None:
    job = _job(client, client.post(f"{V1}/certify", json={**CERT, "conditions": 8}))
    r = client.post(f"{job['url']}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    w = Worker(db_url, poll=0.05)
    w.run(exit_when_idle=True)
    assert w.chunks_run == 0
    again = client.post(f"{job['url']}/cancel")
    assert again.status_code == 409 and "has ended (cancelled)" in again.json()["detail"]


@pytest.mark.parametrize(
    ("method", "path", "body", "status", "needle"),
    [
        ("get", "/jobs/999", None, 404, "no job with id 999"),
        ("post", "/jobs/999/cancel", None, 404, "no job with id 999"),
        ("get", "/jobs/0", None, 422, "job_id"),
        ("get", "/jobs?state=nope", None, 422, "unknown state"),
        ("get", "/jobs?kind=nope", None, 422, "unknown kind"),
        ("post", "/certify", {**CERT, "conditions": 0}, 422, "conditions"),
        ("post", "/certify", {**CERT, "conditions": 10_001}, 422, "conditions"),
        ("post", "/certify", {**CERT, "Q": [1.0] * 11}, 422, "Q needs 12"),
        ("post", "/certify", {**CERT, "groups": {"nope": {}}}, 422, "unknown group 'nope'"),
        ("post", "/certify", {**CERT, "groups": {"filter": {"x": 1}}}, 422, "no entry 'x'"),
        ("post", "/certify", {**CERT, "label": "baseline"}, 422, "baseline"),
        ("post", "/certify", {**CERT, "spec": {"speed": 1}}, 422, "speed"),
        ("post", "/certify", {**CERT, "scenario": "nope"}, 422, "nope"),
        ("post", "/certify", {**CERT, "mission": "m"}, 422, "one of the two"),
        ("post", "/certify", {**CERT, "loop": {"delay": -1}}, 422, "delay"),
        ("post", "/certify", {**CERT, "worst_case": 1}, 422, "worst-case search takes 0"),
    ],
)
def test_bad_job_requests_are_json_errors(
    client: TestClient, method: str, path: str, body: Any, status: int, needle: str
) -> None:
    r = getattr(client, method)(f"{V1}{path}", **({"json": body} if body is not None else {}))
    assert r.status_code == status, r.text
    assert needle in r.json()["detail"], r.json()


def test_a_trial_certification_out_of_bounds_is_422(client: TestClient, db_url: str) -> None:
    s = post_study(client, n_trials=1)
    run_worker(db_url)
    path = f"{V1}/studies/{s['id']}/trials/0/certify"
    for n in (0, 10_001):
        r = client.post(path, json={"conditions": n})
        assert r.status_code == 422 and "conditions" in r.json()["detail"]
    assert client.post(f"{V1}/studies/{s['id']}/trials/99/certify", json={}).status_code in (
        404,
        409,
    )


def _chunk_rows(url: str, job_id: int) -> list[Any]:
    engine = sa.create_engine(url)
    try:
        with engine.connect() as c:
            return list(
                c.execute(
                    sa.select(JobChunkRow)
                    .where(JobChunkRow.job_id == job_id)
                    .order_by(JobChunkRow.index)
                )
            )
    finally:
        engine.dispose()


def test_a_worker_killed_in_a_chunk_loses_only_that_chunk(
    client: TestClient, db_url: str, tmp_path: Path
) -> None:
    # Heavier chunks than the others' (the -real loop over 5 s: seconds each), so that the
    # kill lands in one.
    body = {
        "scenario": "spiral-path-real",
        "duration": 5.0,
        "Q": [2.0] * 12,
        "R": [0.5] * 6,
        "conditions": 96,
        "seed": 3,
    }
    job = _job(client, client.post(f"{V1}/certify", json=body))
    assert job["progress"]["chunks"] == 2
    log = (tmp_path / "victim.log").open("w")
    victim = subprocess.Popen(
        [*sdre_tune_command(), "worker", "--db", db_url, "--lease", "2", "--no-idle"],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while True:  # until it holds a chunk (after one it may already have stored)
            held = [r for r in _chunk_rows(db_url, job["id"]) if r.state == "claimed"]
            if held:
                break
            assert victim.poll() is None and time.monotonic() < deadline, "no chunk taken"
            time.sleep(0.05)
        time.sleep(0.5)  # inside the chunk's closed loops
        os.killpg(victim.pid, signal.SIGKILL)
        victim.wait(30)
    finally:
        if victim.poll() is None:
            os.killpg(victim.pid, signal.SIGKILL)
        log.close()
    lost = held[0].index
    time.sleep(2.5)  # its lease runs out
    Worker(db_url, poll=0.1, lease=2).run(exit_when_idle=True)
    done = client.get(job["url"]).json()
    assert done["state"] == "completed", done
    rows = _chunk_rows(db_url, job["id"])
    assert [r.state for r in rows] == ["done"] * 2
    assert rows[lost].attempts == 2  # taken again after the kill
    assert sum(r.hi - r.lo for r in rows) == 96 == done["progress"]["done"]
    assert done["progress"]["chunks_done"] == 2  # nothing counted twice
    for label in ("baseline", "tuned"):
        assert sum(len(r.result["runs"][label]) for r in rows) == 96
    sc = get_scenario("spiral-path-real", duration=5.0)
    local = certify(
        {"baseline": sc.paper_gains, "tuned": Gains(tuple(body["Q"]), tuple(body["R"]))},
        sc,
        n=96,
        seed=3,
    ).to_json()
    _close(_metrics(done["result"]), _metrics(local))
    assert np.isfinite(done["result"]["gains"]["tuned"]["metrics"]["position"]["p99"])


def test_the_reaper_assembles_a_job_whose_assembler_died(client: TestClient, db_url: str) -> None:
    job = _job(client, client.post(f"{V1}/certify", json={**CERT, "conditions": 8}))
    w = Worker(db_url, lease=1)
    c = jobs.claim_chunk(w.db, w.id)
    assert c is not None
    from api import job_work

    result, units = job_work.run_chunk(c.kind, c.spec, c.lo, c.hi)
    assert jobs.store_chunk(w.db, c, w.id, result, units)  # the last: but no assembly here
    assert client.get(job["url"]).json()["state"] == "running"
    time.sleep(1.2)
    _, orphans = jobs.reap(w.db, 1.0)
    assert orphans == [job["id"]]
    w._assemble(job["id"])
    assert client.get(job["url"]).json()["state"] == "completed"
    with Session(w.db) as s:
        assert s.get(JobRow, job["id"]).result is not None


def test_without_a_token_a_bearer_header_buys_no_share_of_its_own(db_url: str) -> None:
    app = create_app(Settings(db_url=db_url, max_jobs=10, max_jobs_per_token=1), dashboard=False)
    body = {"scenario": "station", "duration": 2.0, "job": True}
    with TestClient(app) as c:
        assert c.post(f"{V1}/simulate", json=body).status_code == 202
        other = c.post(f"{V1}/simulate", json=body, headers={"Authorization": "Bearer made-up"})
        assert other.status_code == 429 and "this token has 1 jobs" in other.json()["detail"]


def _unstored_trial(db_url: str, name: str) -> int:
    """A complete trial whose run was not stored (not a new best when it finished)."""
    import optuna

    from tuner import storage as st

    trials = optuna.load_study(study_name=name, storage=db_url).get_trials()
    numbers = [
        t.number for t in trials if t.state.name == "COMPLETE" and st.TRAJECTORY not in t.user_attrs
    ]
    assert numbers, "every trial's run was stored: give the study more trials"
    return numbers[0]


def test_a_trial_s_run_over_the_budget_is_a_job_with_the_same_answer(db_url: str) -> None:
    # A study of 5 s: a trial's run fits the inline budget (500 steps) and is answered at
    # once; with no inline slot the same GET is a job whose result is that answer.
    with TestClient(create_app(Settings(db_url=db_url), dashboard=False)) as c:
        s = post_study(c, "runs", n_trials=6)
        run_worker(db_url)
        path = f"{V1}/studies/{s['id']}/trials/{_unstored_trial(db_url, 'runs')}/trajectory"
        inline = c.get(path)
        assert inline.status_code == 200, inline.text
    with TestClient(create_app(Settings(db_url=db_url, inline_runs=0), dashboard=False)) as c:
        job = _job(c, c.get(path))
        assert job["kind"] == "simulate"
        run_worker(db_url)
        done = c.get(job["url"]).json()
        assert done["state"] == "completed"
        assert done["result"] == inline.json()


def test_a_long_study_s_trial_run_is_a_job(client: TestClient, db_url: str) -> None:
    s = post_study(client, "long", n_trials=4, scenarios=["spiral"], duration=120.0)
    run_worker(db_url)  # 12,000 steps a run: over the inline budget
    number = _unstored_trial(db_url, "long")
    job = _job(client, client.get(f"{V1}/studies/{s['id']}/trials/{number}/trajectory"))
    run_worker(db_url)
    done = client.get(job["url"]).json()
    assert done["state"] == "completed" and set(done["result"]["scenarios"]) == {"spiral"}
    assert done["result"]["trial"] == number

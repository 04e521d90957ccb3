"""The queue: exact budgets with several worker processes, leases, cancel, recorded failures."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import optuna
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from optuna.trial import TrialState

from api import queue
from api.db import CLAIM_LOST, ClaimRow, StudyRow, make_engine
from api.worker import Worker
from sdre_tune.local import sdre_tune_command
from tests.api.conftest import post_study, run_worker
from tuner.space import ENTRY_NAMES

V1 = "/api/v1"


def _study(db_url: str, name: str) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=db_url)


def _row(db_url: str, sid: int) -> StudyRow:
    with sa.orm.Session(make_engine(db_url)) as s:
        row = s.get(StudyRow, sid)
        assert row is not None
        return row


def _start_workers(
    db_url: str, n: int, tmp_path: Path, *, idle_exit: bool = True, lease: float = 2.0
) -> list[subprocess.Popen[str]]:
    # A 2 s lease lets the kill tests see a lost claim reaped quickly.
    args = ["worker", "--db", db_url, "--lease", f"{lease:g}"]
    args += ["--exit-when-idle"] if idle_exit else []
    # At the test's own priority, not the workers' default niceness of 10: beside busy test
    # processes a niced survivor's heartbeat could be starved past the 2 s lease and its own
    # live trial reaped (seen once with three test workers on the two cores, n_lost 2).
    env = {**os.environ, "SDRE_TUNE_WORKER_NICE": "0"}
    return [
        subprocess.Popen(
            [*sdre_tune_command(), *args],
            stdout=subprocess.DEVNULL,
            stderr=(tmp_path / f"worker{i}.log").open("w"),
            text=True,
            env=env,
        )
        for i in range(n)
    ]


def _wait(procs: list[subprocess.Popen[str]], timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    for p in procs:
        p.wait(max(1.0, deadline - time.monotonic()))


def test_four_worker_processes_keep_the_budget_exact(
    client: TestClient, db_url: str, tmp_path: Path
) -> None:
    # All four running before the study exists, so that each takes part however slowly
    # one of them starts; they stop on SIGTERM once the study is done. No worker dies
    # here, so the lease is long: with 2 s, four workers on two loaded cores sometimes
    # missed a heartbeat and a live trial was reaped (n_lost 1), which is the kill tests'
    # subject, not this one's.
    procs = _start_workers(db_url, 4, tmp_path, idle_exit=False, lease=60.0)
    deadline = time.monotonic() + 120
    while client.get("/healthz").json()["workers"] < 4:
        assert time.monotonic() < deadline, "workers did not start"
        time.sleep(0.2)
    s = post_study(client, "par", n_trials=200, sampler="random", seed=None)
    deadline = time.monotonic() + 240
    while client.get(f"{V1}/studies/{s['id']}").json()["state"] != "completed":
        assert time.monotonic() < deadline
        time.sleep(0.2)
    for p in procs:
        p.send_signal(signal.SIGTERM)
    _wait(procs)
    logs = "".join((tmp_path / f"worker{i}.log").read_text() for i in range(4))
    assert all(p.returncode == 0 for p in procs), logs
    assert "database is locked" not in logs and "Traceback" not in logs

    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "completed" and row["n_done"] == 200 and row["n_lost"] == 0
    trials = _study(db_url, "par").get_trials()
    assert len(trials) == 200, [t.number for t in trials]
    assert sorted(t.number for t in trials) == list(range(200))
    assert all(t.state.is_finished() for t in trials)
    assert sum(bool(t.user_attrs.get("paper")) for t in trials) == 1  # popped once
    params = {tuple(sorted(t.params.items())) for t in trials}
    assert len(params) == 200  # no candidate drawn twice by two workers
    by_state = {st: sum(t.state == st for t in trials) for st in TrialState}
    assert row["n_complete"] == by_state[TrialState.COMPLETE]
    assert row["n_failed"] == by_state[TrialState.FAIL]
    print(
        f"\n4 workers ({db_url.split(':')[0]}): {len(trials)} trials, "
        f"{len(params)} distinct, {row['n_done']}/200 counted"
    )
    # Every worker took part.
    assert all(
        f"study {s['id']} trial" in (tmp_path / f"worker{i}.log").read_text() for i in range(4)
    )


def test_a_killed_workers_trial_is_taken_up_again(
    client: TestClient, db_url: str, tmp_path: Path
) -> None:
    # Spiral trials take ~0.2 s, so a kill lands inside a trial.
    s = post_study(client, "k9", scenarios=["spiral"], n_trials=30, duration=20.0)
    procs = _start_workers(db_url, 2, tmp_path)
    engine = make_engine(db_url)
    by_pid = {p.pid: p for p in procs}

    def active_claims(pid: int | None = None) -> list[str]:
        with sa.orm.Session(engine) as ses:
            workers = ses.scalars(sa.select(ClaimRow.worker).where(ClaimRow.state == "active"))
            return [w for w in workers if pid is None or int(w.split(":")[1]) == pid]

    # Kill a worker that holds a claim (one still starting up would hold none).
    deadline = time.monotonic() + 120
    while True:
        assert time.monotonic() < deadline
        done = client.get(f"{V1}/studies/{s['id']}").json()["n_done"]
        holders = [int(w.split(":")[1]) for w in active_claims()] if done >= 3 else []
        if holders:
            victim = by_pid[holders[0]]
            victim.send_signal(signal.SIGKILL)
            break
        time.sleep(0.05)
    victim.wait()
    held = len(active_claims(victim.pid))  # read before the 2 s lease runs out
    _wait(procs)
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "completed", row
    assert row["n_done"] == 30
    trials = _study(db_url, "k9").get_trials()
    lost = [t for t in trials if t.user_attrs.get("lost")]
    # The claims it held were reaped (almost always one: the kill lands inside a trial, or
    # between a claim and its ask(), when no trial is marked lost, or after its tell, when
    # the told trial is counted instead).
    assert row["n_lost"] <= held and len(lost) <= row["n_lost"]
    assert all(t.state.is_finished() for t in trials)
    assert all(
        t.state == TrialState.FAIL and "worker lost" in t.user_attrs["failure"] for t in lost
    )
    assert sum(t.state.is_finished() and not t.user_attrs.get("lost") for t in trials) == 30
    print(
        f"\nworker kill -9 ({db_url.split(':')[0]}): {row['n_done']}/30, lost and re-run "
        f"{row['n_lost']}"
    )


def test_reaper_returns_the_slot_and_reenqueues_the_paper(client: TestClient, db_url: str) -> None:
    s = post_study(client, "reap", n_trials=3)
    engine = make_engine(db_url)
    storage = optuna.storages.RDBStorage(db_url)
    c = queue.claim(engine, "ghost")
    assert c is not None and c.study_id == s["id"]
    study = _study(db_url, "reap")
    trial = study.ask()  # pops the paper's enqueued trial, then the "worker" dies
    assert trial.number == 0
    queue.set_trial(engine, c.id, trial.number)
    assert _row(db_url, s["id"]).n_claimed == 1
    assert queue.reap(engine, storage, lease=60.0) == 0  # still fresh
    time.sleep(1.1)
    assert queue.reap(engine, storage, lease=1.0) == 1
    assert queue.reap(engine, storage, lease=1.0) == 0  # once only

    row = _row(db_url, s["id"])
    assert (row.n_claimed, row.n_lost, row.n_done) == (0, 1, 0)
    t0 = study.get_trials()[0]
    assert t0.state == TrialState.FAIL and "worker lost" in t0.user_attrs["failure"]
    with sa.orm.Session(engine) as ses:
        assert ses.get(ClaimRow, c.id).state == CLAIM_LOST  # type: ignore[union-attr]
    # A late tell of the reaped claim is not counted.
    assert not queue.finish(
        engine, c, state=TrialState.COMPLETE, values=[1.0], number=0, paper=True
    )

    run_worker(db_url)
    row = _row(db_url, s["id"])
    assert row.state == "completed" and row.n_done == 3
    trials = _study(db_url, "reap").get_trials()
    papers = [t for t in trials if t.user_attrs.get("paper") and t.state == TrialState.COMPLETE]
    assert len(papers) == 1 and row.paper_value == pytest.approx(papers[0].value)


def test_a_warm_start_through_the_service_and_a_lost_start_tried_again(
    client: TestClient, db_url: str
) -> None:
    post_study(client, "src", n_trials=4)
    run_worker(db_url)
    s = post_study(client, "warm", n_trials=4, warm_start="src:2")
    engine = make_engine(db_url)
    storage = optuna.storages.RDBStorage(db_url)
    study = _study(db_url, "warm")
    # A worker takes the baseline and the first start, and dies in them.
    for _ in range(2):
        c = queue.claim(engine, "ghost")
        assert c is not None
        trial = study.ask()
        queue.set_trial(engine, c.id, trial.number)
    first = study.get_trials()[1].user_attrs["start"]
    assert first["kind"] == "warm" and first["study"] == "src"
    time.sleep(1.1)
    assert queue.reap(engine, storage, lease=1.0) == 2
    run_worker(db_url)
    assert _row(db_url, s["id"]).state == "completed"
    trials = _study(db_url, "warm").get_trials()
    again = [
        t for t in trials if t.user_attrs.get("start") == first and not t.user_attrs.get("lost")
    ]
    assert len(again) == 1 and again[0].state.is_finished()  # the lost start ran again
    page = client.get(f"{V1}/studies/{s['id']}/trials").json()["items"]
    carried = [t["trial"] for t in study.user_attrs["sdre_tune_warm_start"]["trials"][:2]]
    assert {t["start"]["trial"] for t in page if t["start"]} == set(carried)
    export = client.get(f"{V1}/studies/{s['id']}/export")
    assert export.status_code == 200 and "warm_start: src:2" in export.text


def test_an_adversarial_study_through_the_service(client: TestClient, db_url: str) -> None:
    adversarial = {"every": 3, "budget": 4, "max_added": 1}
    s = post_study(client, "adv", n_trials=7, conditions={"k": 2, "adversarial": adversarial})
    run_worker(db_url)
    out = client.get(f"{V1}/studies/{s['id']}").json()
    assert out["state"] == "completed"
    (found,) = out["added_conditions"]
    assert found["trial"] == 3 and found["runs"] == 4 and "perturb" in found["condition"]
    trials = {t.number: t for t in _study(db_url, "adv").get_trials()}
    best = trials[out["best_trial"]]
    # The best is among the trials that flew the grown set (3 conditions), the re-scored
    # best of the two before among them.
    assert best.user_attrs["condition_set"] == 3
    grown = [t for t in trials.values() if t.user_attrs.get("condition_set") == 3 and t.values]
    assert out["best_value"] == pytest.approx(min(t.values[0] for t in grown))
    assert any(t.user_attrs.get("start", {}).get("kind") == "re-score" for t in grown)
    plain = client.get(f"{V1}/studies/{post_study(client, 'plain')['id']}").json()
    assert plain["added_conditions"] is None


def test_an_orphaned_running_trial_is_failed(client: TestClient, db_url: str) -> None:
    # A worker that died between ask() and recording the trial on its claim.
    post_study(client, "orph", n_trials=2)
    engine = make_engine(db_url)
    storage = optuna.storages.RDBStorage(db_url)
    c = queue.claim(engine, "ghost")
    assert c is not None
    _study(db_url, "orph").ask()
    time.sleep(1.1)
    assert queue.reap(engine, storage, lease=1.0) == 1
    assert _study(db_url, "orph").get_trials()[0].state == TrialState.FAIL


def test_cancel_stops_at_the_next_trial_boundary(client: TestClient, db_url: str) -> None:
    s = post_study(client, "cx", n_trials=100)
    w = Worker(db_url, poll=0.1)
    orig = w._run_claim
    calls = {"n": 0}

    def run_and_cancel(c: queue.Claim) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            assert client.post(f"{V1}/studies/{s['id']}/cancel").status_code == 200
        orig(c)  # the trial in flight finishes and is counted

    w._run_claim = run_and_cancel  # type: ignore[method-assign]
    assert w.run(exit_when_idle=True) == 3
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "cancelled" and row["n_done"] == 3 and row["n_running"] == 0


def test_diverging_and_riccati_failures_are_recorded(client: TestClient, db_url: str) -> None:
    # Q ~ 1e14, R ~ 1e-6: the Riccati solution cannot be made accurate, every candidate fails.
    fixed: dict[str, Any] = {
        n: (1e14 if n.startswith("q_") else 1e-6) for n in ENTRY_NAMES if n != "q_x"
    }
    space = {"fixed": fixed, "bounds": {"q_x": [1e13, 1e15]}}
    s = post_study(client, "div", n_trials=4, space=space)
    run_worker(db_url)
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "completed" and row["n_failed"] >= 3
    for t in client.get(f"{V1}/studies/{s['id']}/trials").json()["items"]:
        if t["state"] == "fail":
            assert "Riccati" in t["failure"] or "diverged" in t["failure"], t["failure"]
    # Scored with a failure value, they are complete trials for Optuna but failures here.
    s = post_study(client, "div-fv", n_trials=4, space=space, objective={"failure_value": 1e3})
    run_worker(db_url)
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["n_failed"] == 4 and row["n_complete"] == 0 and row["best_value"] is None
    assert client.get(f"{V1}/studies/{s['id']}/best").status_code == 409
    # A mixed space: some candidates fail, the study goes on to its budget.
    s = post_study(client, "mix", n_trials=8, scenarios=["spiral"], space={"scale": [1e-3, 1e9]})
    run_worker(db_url)
    assert client.get(f"{V1}/studies/{s['id']}").json()["n_done"] == 8


def test_an_unexpected_error_in_a_trial_is_recorded(
    client: TestClient, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tuner.study import Tuning

    orig = Tuning.objective_fn

    def flaky(self: Tuning, trial: optuna.Trial) -> Any:
        if trial.number % 2 == 1:
            raise RuntimeError("disk on fire")
        return orig(self, trial)

    monkeypatch.setattr(Tuning, "objective_fn", flaky)
    s = post_study(client, "flaky", n_trials=4)
    assert run_worker(db_url) == 4
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "completed" and row["n_failed"] == 2
    items = client.get(f"{V1}/studies/{s['id']}/trials").json()["items"]
    assert items[1]["failure"] == "internal error: RuntimeError: disk on fire"


def test_a_study_that_cannot_run_fails_with_its_reason(
    client: TestClient, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tuner import study as study_mod
    from tuner.objective import CandidateFailed

    def broken(*_a: Any, **_k: Any) -> Any:
        raise CandidateFailed("the paper's gains diverge on station: test")

    monkeypatch.setattr("api.worker.open_tuning", broken)
    assert study_mod.open_tuning is not broken
    s = post_study(client, "broken", n_trials=3)
    assert run_worker(db_url) == 0
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "failed" and "paper's gains diverge" in row["error"]
    assert row["n_running"] == 0


def test_worker_sigterm_finishes_its_trial(db_url: str, client: TestClient, tmp_path: Path) -> None:
    s = post_study(client, "term", n_trials=200, scenarios=["spiral"], duration=20.0)
    # No worker dies here either: a long lease, so a late heartbeat is not a lost trial.
    (p,) = _start_workers(db_url, 1, tmp_path, lease=60.0)
    deadline = time.monotonic() + 120
    while client.get(f"{V1}/studies/{s['id']}").json()["n_done"] < 2:
        assert time.monotonic() < deadline
        time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    assert p.wait(60) == 0
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["n_running"] == 0 and row["n_lost"] == 0 and row["state"] == "running"
    assert "Traceback" not in (tmp_path / "worker0.log").read_text()
    assert sys.platform != "win32"


def test_a_seeded_hill_study_is_reproducible_with_one_worker(tmp_path: Path) -> None:
    runs = []
    for i in range(2):
        url = f"sqlite:///{tmp_path / f'r{i}.db'}"
        from api.app import create_app
        from api.settings import Settings

        with TestClient(create_app(Settings(db_url=url))) as c:
            post_study(c, "rep", sampler="hill", seed=7, n_trials=6)
        run_worker(url)
        runs.append([t.params for t in _study(url, "rep").get_trials()])
    assert runs[0] == runs[1] and len(runs[0]) == 6


def _claimed_paper_trial(client: TestClient, db_url: str, name: str) -> tuple[Any, ...]:
    """A two-trial study whose first slot a worker claimed and whose paper trial it asked
    for: (study row, claim, Optuna study, trial, storage)."""
    s = post_study(client, name, n_trials=2)
    engine = make_engine(db_url)
    c = queue.claim(engine, "worker")
    assert c is not None
    study = _study(db_url, name)
    trial = study.ask()
    queue.set_trial(engine, c.id, trial.number)
    trial.set_user_attr("paper", True)
    return s, c, study, trial, optuna.storages.RDBStorage(db_url)


def test_a_trial_told_but_not_counted_is_counted_by_the_reaper(
    client: TestClient, db_url: str
) -> None:
    # The worker died between study.tell() and counting the trial in the queue.
    s, _, study, trial, storage = _claimed_paper_trial(client, db_url, "told")
    engine = make_engine(db_url)
    study.tell(trial, 1.5)
    time.sleep(1.1)
    assert queue.reap(engine, storage, lease=1.0) == 0  # nothing lost
    row = _row(db_url, s["id"])
    assert (row.n_done, row.n_claimed, row.n_lost, row.n_complete) == (1, 1, 0, 1)
    assert row.best_value == 1.5 and row.paper_value == 1.5
    run_worker(db_url)
    assert len(_study(db_url, "told").get_trials()) == 2  # the budget, not one more


def test_a_slow_worker_telling_while_it_is_reaped_keeps_its_trial_and_the_budget(
    client: TestClient, db_url: str
) -> None:
    """The race the four-worker test met under load: a claim's lease expires, the reaper
    sees its trial running, and the slow (not dead) worker tells it before the reaper has
    marked it failed. The reaper neither crashes nor takes the slot back: the trial's result
    stands and counts once, and the study runs its budget, not one trial more."""
    s, c, study, trial, storage = _claimed_paper_trial(client, db_url, "race")
    engine = make_engine(db_url)
    time.sleep(1.1)
    write = storage.set_trial_user_attr

    def tell_first(trial_id: int, key: str, value: object) -> None:
        # The slow worker's tell lands between the reaper's look and its first write.
        storage.set_trial_user_attr = write  # type: ignore[method-assign]
        study.tell(trial, 2.5)
        write(trial_id, key, value)

    storage.set_trial_user_attr = tell_first  # type: ignore[method-assign]
    assert queue.reap(engine, storage, lease=1.0) == 0  # no slot taken back
    # The worker's own count comes second and is refused (counted once).
    how = {"state": TrialState.COMPLETE, "values": (2.5,), "number": trial.number,
           "paper": True, "weights": None}  # fmt: skip
    assert not queue.finish(engine, c, **how)  # type: ignore[arg-type]
    row = _row(db_url, s["id"])
    assert (row.n_done, row.n_claimed, row.n_lost, row.n_complete) == (1, 1, 0, 1)
    assert row.best_value == 2.5
    run_worker(db_url)
    trials = _study(db_url, "race").get_trials()
    assert len(trials) == 2 and trials[0].state == TrialState.COMPLETE


def test_a_worker_killed_in_a_20000_trial_study_loses_only_its_trial(
    client: TestClient, db_url: str, tmp_path: Path
) -> None:
    from api.db import TrialSummaryRow
    from tests.bulk import grow_study
    from tuner import storage as st

    # 12 spiral trials run for real (~0.2 s each, so the kill lands inside one), then 20,000
    # added in bulk, then 30 more through two worker processes, one of them killed.
    s = post_study(client, "k20", scenarios=["spiral"], n_trials=12, duration=20.0)
    run_worker(db_url)
    grow_study(db_url, s["id"], 20_000)
    engine = make_engine(db_url)
    with engine.begin() as c:
        c.execute(
            sa.update(StudyRow)
            .where(StudyRow.id == s["id"])
            .values(n_trials=StudyRow.n_trials + 30, state="running")
        )
    procs = _start_workers(db_url, 2, tmp_path)
    by_pid = {p.pid: p for p in procs}

    def active_claims(pid: int | None = None) -> list[str]:
        with sa.orm.Session(engine) as ses:
            workers = ses.scalars(sa.select(ClaimRow.worker).where(ClaimRow.state == "active"))
            return [w for w in workers if pid is None or int(w.split(":")[1]) == pid]

    deadline = time.monotonic() + 180
    while True:
        assert time.monotonic() < deadline
        done = client.get(f"{V1}/studies/{s['id']}").json()["n_done"]
        holders = [int(w.split(":")[1]) for w in active_claims()] if done >= 20_015 else []
        if holders:
            victim = by_pid[holders[0]]
            victim.send_signal(signal.SIGKILL)
            break
        time.sleep(0.05)
    victim.wait()
    held = len(active_claims(victim.pid))
    _wait(procs)
    row = client.get(f"{V1}/studies/{s['id']}").json()
    assert row["state"] == "completed" and row["n_done"] == 20_042, row
    assert row["n_lost"] <= held <= 1  # its own trial at most
    # Read with the service's own reader (Optuna's ORM read of 20,042 trials, twice, was
    # 90 s of this test on a slow machine).
    rdb = optuna.storages.RDBStorage(db_url)
    trials, _ = st.trials_page(rdb, "k20", 0, 10**9)
    lost = [t for t in trials if t.user_attrs.get("lost")]
    assert len(lost) <= row["n_lost"]
    assert all(t.state.is_finished() for t in trials)
    assert sum(not t.user_attrs.get("lost") for t in trials) == 20_042
    # The service's summaries hold every counted trial, and its best is Optuna's.
    with engine.connect() as c:
        n = c.scalar(
            sa.select(sa.func.count())
            .select_from(TrialSummaryRow)
            .where(TrialSummaryRow.study_id == s["id"])
        )
    assert n == 20_042
    # Optuna's best (one query; ``chosen_trial`` reads the whole study for the constraints
    # the study has none of) is a candidate that ran, so it is also ``chosen_trial``'s.
    best = optuna.load_study(study_name="k20", storage=rdb).best_trial
    assert not st.is_failure(best)
    assert client.get(f"{V1}/studies/{s['id']}/best").json()["trial"] == best.number
    print(
        f"\nworker kill -9 in a 20,042-trial study ({db_url.split(':')[0]}): lost {row['n_lost']}"
    )


def test_a_trial_is_three_commits_and_its_claim_and_count_are_in_them(
    client: TestClient, db_url: str
) -> None:
    """One commit claims the slot, one creates the trial with the claim's record of it, one
    writes the final state with the count (``BatchedRDBStorage.on_create``/``on_finish``),
    on both databases; every claim ends done with its trial's number and the counters add
    up."""
    # Candidates within a factor of 2 of the paper's gains, none of which diverges: what is
    # counted here must not depend on which candidates the sampler draws.
    s = post_study(
        client,
        "commits",
        n_trials=8,
        sampler="random",
        seed=3,
        pruner="none",
        space={"factor": 2.0},
    )
    w = Worker(db_url, poll=0.05, lease=600.0)  # no heartbeat during the study
    commits: list[str] = []
    for label, engine in (("queue", w.db), ("optuna", w.storage.engine)):
        sa.event.listen(engine, "commit", lambda _c, label=label: commits.append(label))
    w.run(exit_when_idle=True)
    with w.db.connect() as conn:
        claims = conn.execute(
            sa.select(ClaimRow.state, ClaimRow.trial_number).where(ClaimRow.study_id == s["id"])
        ).all()
    assert sorted(n for _, n in claims) == list(range(8))
    assert {state for state, _ in claims} == {"done"}
    row = _row(db_url, s["id"])
    assert row.n_done == row.n_complete == 8 and row.state == "completed"
    # After the first trial (the paper's, popped from the enqueued trials, and the worker's
    # first reads of the study): the claim, the trial, its end; then the claim that found
    # no slot and the unregistering.
    tail = ["queue", "optuna", "optuna"] * 7 + ["queue", "queue"]
    assert commits[-23:] == tail, " ".join(commits)
    study = _study(db_url, "commits")
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 8


@pytest.mark.parametrize(
    ("pruner", "batched", "kept"),
    [("median", True, False), ("halving", True, True), ("median", False, True)],
)
def test_a_worker_keeps_finished_trials_only_when_its_study_reads_them(
    client: TestClient, db_url: str, pruner: str, batched: bool, kept: bool
) -> None:
    # A random study with the median pruner never reads its history: the worker's Optuna
    # cache lets its finished trials go, so its memory does not grow with them. The
    # halving pruner ranks every trial at each report, and so does the median pruner on
    # Optuna's own storage (no step index): they are kept.
    s = post_study(client, f"mem-{pruner}-{batched}", n_trials=6, pruner=pruner)
    w = Worker(db_url, poll=0.1, batched=batched)
    assert w.run(exit_when_idle=True) == 6
    tuning = w._tunings[s["id"]]
    assert tuning.reads_history is (pruner != "median")
    storage: Any = tuning.study._storage
    sid = tuning.study._study_id
    # The batched storage's own cache, or Optuna's (which wraps its plain storage).
    cached = storage._cache.study(sid).trials if batched else storage._studies[sid].trials
    assert len(cached) == (6 if kept else 0)
    # A cache with holes is never taken for the study: a later read gets every trial.
    trials = tuning.study.get_trials(deepcopy=False)
    assert [t.number for t in trials] == list(range(6))
    assert all(t.state.is_finished() and "Q" in t.user_attrs for t in trials)
    assert client.get(f"{V1}/studies/{s['id']}").json()["n_done"] == 6

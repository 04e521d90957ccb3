"""The batched storage: a held trial's writes reach the database once, with its final state."""

from __future__ import annotations

import multiprocessing
import time
from pathlib import Path
from typing import Any

import optuna
import pytest
import sqlalchemy
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy import event

from tuner.optuna_adapter.batched import BatchedRDBStorage, forget, hold, use_light_reads

optuna.logging.set_verbosity(optuna.logging.ERROR)


def _storages(tmp_path: Path) -> tuple[BatchedRDBStorage, optuna.storages.RDBStorage]:
    url = f"sqlite:///{tmp_path / 'b.db'}"
    return BatchedRDBStorage(url), optuna.storages.RDBStorage(url)


def test_a_held_trial_is_written_in_one_transaction(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="b", storage=mine)
    study.enqueue_trial({"x": 0.5}, user_attrs={"paper": True})
    # What this process sends: write statements and commits, in order.
    log: list[str] = []
    event.listen(mine.engine, "commit", lambda _conn: log.append("commit"))

    def statement(_conn, _cursor, sql: str, *_args: object) -> None:  # type: ignore[no-untyped-def]
        if sql.lstrip().split(" ", 1)[0].upper() in ("INSERT", "UPDATE", "DELETE"):
            log.append("write")

    event.listen(mine.engine, "before_cursor_execute", statement)
    trial = study.ask()
    hold(study, trial)
    n0 = len(log)
    x = trial.suggest_float("x", 0.0, 1.0)
    y = trial.suggest_float("y", 1e-3, 1.0, log=True)
    trial.set_user_attr("Q", [1.0, 2.0])
    trial.report(0.25, 1)
    # Nothing written yet; this process sees its own writes, another does not.
    assert "write" not in log[n0:]
    assert trial.user_attrs == {"paper": True, "Q": [1.0, 2.0]}
    assert study._storage.get_trial(trial._trial_id).intermediate_values == {1: 0.25}
    seen = other.get_trial(trial._trial_id)
    assert seen.params == {} and seen.user_attrs == {"paper": True}
    n1 = len(log)
    study.tell(trial, x + y)
    # Every write of the trial comes before one commit: one transaction.
    seg = log[n1:]
    first = seg.index("write")
    commit = seg.index("commit", first)
    assert "write" not in seg[commit:]
    assert seg[first:commit].count("write") >= 5  # 2 params, 1 attribute, 1 value, the state
    done = other.get_trial(trial._trial_id)
    assert done.state == optuna.trial.TrialState.COMPLETE and done.value == pytest.approx(x + y)
    assert done.params == {"x": 0.5, "y": pytest.approx(y)}
    assert done.user_attrs == {"paper": True, "Q": [1.0, 2.0]}
    assert done.intermediate_values == {1: 0.25}
    assert isinstance(done.distributions["y"], optuna.distributions.FloatDistribution)


def test_a_pruned_held_trial_keeps_its_intermediate_values(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="p", storage=mine)
    trial = study.ask()
    hold(study, trial)
    trial.suggest_float("x", 0.0, 1.0)
    for step, v in enumerate((3.0, 2.0, 1.0)):
        trial.report(v, step)
    study.tell(trial, state=optuna.trial.TrialState.PRUNED)
    t = other.get_trial(trial._trial_id)
    assert t.state == optuna.trial.TrialState.PRUNED and t.intermediate_values == {
        0: 3.0,
        1: 2.0,
        2: 1.0,
    }


def test_a_trial_finished_elsewhere_is_refused_and_forgotten(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="r", storage=mine)
    trial = study.ask()
    hold(study, trial)
    trial.suggest_float("x", 0.0, 1.0)
    # The service's reaper finishes the trial of a worker it thinks is lost.
    other.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
    with pytest.raises((RuntimeError, ValueError)):
        study.tell(trial, 1.0)
    forget(study, trial)  # what the worker does when its tell is refused
    assert mine._get_held(trial._trial_id) is None
    assert other.get_trial(trial._trial_id).params == {}


def test_unheld_trials_write_as_before(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="u", storage=mine)
    trial = study.ask()
    trial.suggest_float("x", 0.0, 1.0)
    assert "x" in other.get_trial(trial._trial_id).params  # at once, as Optuna does
    study.tell(trial, 0.0)


def _pop_all(url: str, batched: bool, start: float, out: multiprocessing.Queue[list[int]]) -> None:
    storage = (BatchedRDBStorage if batched else optuna.storages.RDBStorage)(url)
    study = optuna.load_study(study_name="pop", storage=storage)
    time.sleep(max(0.0, start - time.time()))  # all processes pop at once
    popped = []
    while (tid := study._pop_waiting_trial_id()) is not None:
        popped.append(tid)
    out.put(popped)


def _race(url: str, batched: bool, n: int = 60, procs: int = 4) -> list[int]:
    study = optuna.create_study(study_name="pop", storage=url)
    for i in range(n):
        study.enqueue_trial({"x": i / n})
    ctx = multiprocessing.get_context("spawn")
    out: multiprocessing.Queue[list[int]] = ctx.Queue()
    start = time.time() + 4.0
    ps = [ctx.Process(target=_pop_all, args=(url, batched, start, out)) for _ in range(procs)]
    for p in ps:
        p.start()
    popped = [tid for _ in ps for tid in out.get(timeout=120)]
    for p in ps:
        p.join(30)
    return popped


def test_processes_popping_one_queue_pop_each_trial_once(tmp_path: Path) -> None:
    # Optuna pops a waiting trial by reading its state and then writing it, and SQLite cannot
    # lock the row it read: with Optuna's storage two processes can both pop one trial. The
    # batched storage pops with one guarded UPDATE.
    popped = _race(f"sqlite:///{tmp_path / 'pop.db'}", batched=True)
    assert len(popped) == 60 and len(set(popped)) == 60, sorted(popped)


def test_a_finished_trial_is_not_popped(tmp_path: Path) -> None:
    mine, _ = _storages(tmp_path)
    study = optuna.create_study(study_name="f", storage=mine)
    study.enqueue_trial({"x": 0.5})
    tid = study.trials[0]._trial_id
    assert mine.set_trial_state_values(tid, optuna.trial.TrialState.RUNNING)
    assert not mine.set_trial_state_values(tid, optuna.trial.TrialState.RUNNING)  # running
    mine.set_trial_state_values(tid, optuna.trial.TrialState.FAIL)
    with pytest.raises(optuna.exceptions.UpdateFinishedTrialError):
        mine.set_trial_state_values(tid, optuna.trial.TrialState.RUNNING)


def test_what_tell_hands_back_is_what_the_database_holds(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="t", storage=mine)
    reads: list[str] = []

    def statement(_conn, _cursor, sql: str, *_args: object) -> None:  # type: ignore[no-untyped-def]
        if sql.lstrip().upper().startswith("SELECT"):
            reads.append(sql)

    for i in range(3):
        trial = study.ask()
        hold(study, trial)
        trial.suggest_float("x", 0.0, 1.0)
        trial.set_user_attr("k", i)
        event.listen(mine.engine, "before_cursor_execute", statement)
        reads.clear()
        told = study.tell(trial, float(i))
        event.remove(mine.engine, "before_cursor_execute", statement)
        stored = other.get_trial(trial._trial_id)
        for attr in ("number", "state", "values", "params", "user_attrs", "distributions"):
            assert getattr(told, attr) == getattr(stored, attr), attr
        # Read back from memory: the only read is the final write's own (the trial's row,
        # locked, and its attributes).
        assert len(reads) <= 3, reads


def test_the_light_median_pruner_decides_as_optunas(tmp_path: Path) -> None:
    from tuner.optuna_adapter.batched import use_light_reads
    from tuner.optuna_adapter.pruners import MedianPruner

    mine, _ = _storages(tmp_path)
    ours = MedianPruner(n_startup_trials=5, n_warmup_steps=1)
    theirs = optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1)
    study = optuna.create_study(study_name="p", storage=mine, pruner=ours)
    use_light_reads(study)
    rng = __import__("numpy").random.default_rng(0)
    decisions = []
    # Trials finish out of order (two at a time, the later one first), some pruned or failed,
    # some with NaN checkpoints: the index must see each completed trial exactly once.
    for _ in range(40):
        a, b = study.ask(), study.ask()
        for t in (b, a):
            for step in range(4):
                v = float(rng.lognormal()) if rng.random() > 0.05 else float("nan")
                t.report(v, step)
                frozen = study._storage.get_trial(t._trial_id)
                got, want = ours.prune(study, frozen), theirs.prune(study, frozen)
                decisions.append(got)
                assert got == want, (t.number, step)
            r = rng.random()
            if r < 0.1:
                study.tell(t, state=optuna.trial.TrialState.PRUNED)
            elif r < 0.15:
                study.tell(t, state=optuna.trial.TrialState.FAIL)
            else:
                study.tell(t, float(rng.lognormal()))
    assert any(decisions) and not all(decisions)
    index = mine.completed_steps(study._study_id)
    assert index.n_complete == len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))


def test_the_wilcoxon_pruner_decides_as_optunas_without_copying_the_best(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import copy

    from tuner.optuna_adapter.pruners import WilcoxonPruner

    mine, _ = _storages(tmp_path)
    with pytest.warns(optuna.exceptions.ExperimentalWarning):
        ours = WilcoxonPruner(p_threshold=0.1, n_startup_steps=4)
        theirs = optuna.pruners.WilcoxonPruner(p_threshold=0.1, n_startup_steps=4)
    study = optuna.create_study(study_name="w", storage=mine, pruner=ours)
    rng = __import__("numpy").random.default_rng(1)
    real_deepcopy = copy.deepcopy
    copies = {"ours": 0, "theirs": 0}

    def counted(who: str) -> Any:
        def deepcopy(x: Any, memo: Any = None) -> Any:
            # Copies of trials only: a library imported on the pruner's first use (SciPy's
            # statistics, whose docstrings it deep-copies) is not what this counts.
            if isinstance(x, FrozenTrial | list):
                copies[who] += 1
            return real_deepcopy(x, memo)

        return deepcopy

    decisions = []
    for _ in range(30):
        t = study.ask()
        shift = float(rng.normal(0.0, 0.5))  # some trials worse than the best, some not
        for step in range(8):
            t.report(float(rng.lognormal()) + shift + 0.05 * step, step)
            frozen = study._storage.get_trial(t._trial_id)
            monkeypatch.setattr(copy, "deepcopy", counted("ours"))
            got = ours.prune(study, frozen)
            monkeypatch.setattr(copy, "deepcopy", counted("theirs"))
            want = theirs.prune(study, frozen)
            monkeypatch.setattr(copy, "deepcopy", real_deepcopy)
            decisions.append(got)
            assert got == want, (t.number, step)
        # A best trial heavy as a robust study's (its trajectory and figures).
        t.set_user_attr("trajectory", [[float(v) for v in range(200)] for _ in range(20)])
        study.tell(t, float(rng.lognormal()) + shift)
    assert any(decisions) and not all(decisions)
    assert copies["ours"] == 0 and copies["theirs"] > 0


def test_ask_pops_enqueued_trials_without_reading_the_study(tmp_path: Path) -> None:
    from tuner.optuna_adapter.batched import use_light_reads

    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="q", storage=mine)
    use_light_reads(study)
    study.enqueue_trial({"x": 0.25})
    for _ in range(3):
        study.tell(study.ask(), 1.0)
    reads: list[str] = []

    def statement(_conn, _cursor, sql: str, *_args: object) -> None:  # type: ignore[no-untyped-def]
        reads.append(sql)

    # Enqueued by another process (the service's API), so this one's cache never saw it.
    optuna.load_study(study_name="q", storage=other).enqueue_trial({"x": 0.75})
    event.listen(mine.engine, "before_cursor_execute", statement)
    t = study.ask()
    t2 = study.ask()
    event.remove(mine.engine, "before_cursor_execute", statement)
    # Neither ask listed the study's trials (Optuna's list: every column of ``trials``,
    # ordered by id) to find the waiting one; the enqueued trial was still the one popped.
    listing = [q for q in reads if "trials.number" in q and "ORDER BY trials.trial_id" in q]
    assert listing == [], listing
    assert t.suggest_float("x", 0.0, 1.0) == 0.75  # written through the cache: it knows t
    t.set_user_attr("k", 1)
    study.tell(t, 0.5)
    assert other.get_trial(t._trial_id).params == {"x": 0.75}
    assert t2.number == t.number + 1


def test_the_step_index_knows_the_best_value(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="v", storage=mine)
    theirs = optuna.load_study(study_name="v", storage=other)
    assert mine.completed_steps(study._study_id).best == float("inf")
    for v in (3.0, 1.5, 2.0):
        study.tell(study.ask(), v)
    running = theirs.ask()  # pins the watermark below the next ones
    for v in (0.7, 4.0):
        theirs.tell(theirs.ask(), v)
    assert mine.completed_steps(study._study_id).best == 0.7
    theirs.tell(running, 0.2)  # finishes below the newer trials
    theirs.tell(theirs.ask(), state=optuna.trial.TrialState.PRUNED)
    index = mine.completed_steps(study._study_id)
    assert index.best == study.best_value == 0.2
    assert index.n_complete == 6


def test_known_best_reads_once_then_answers_from_the_last_read(tmp_path: Path) -> None:
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="kb", storage=mine)
    use_light_reads(study)  # as the tuner and the workers open a study
    theirs = optuna.load_study(study_name="kb", storage=other)
    for v in (3.0, 1.5):
        theirs.tell(theirs.ask(), v)
    assert mine.known_best(study._study_id) == 1.5  # never read here: read now
    theirs.tell(theirs.ask(), 0.5)
    assert mine.known_best(study._study_id) == 1.5  # as last read: no query
    study.ask()  # a worker's ask reads the index (its enqueued trials)
    assert mine.known_best(study._study_id) == 0.5


def test_a_reaped_held_trial_is_not_overwritten(tmp_path: Path) -> None:
    """Finishing a held trial that another process failed meanwhile raises Optuna's error
    and writes none of what it held."""
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="reaped", storage=mine)
    t = study.ask()
    hold(study, t)
    t.suggest_float("x", 0.0, 1.0)
    t.set_user_attr("k", 1)
    other.set_trial_state_values(t._trial_id, TrialState.FAIL)
    with pytest.raises(optuna.exceptions.UpdateFinishedTrialError):
        mine.set_trial_state_values(t._trial_id, TrialState.COMPLETE, [0.5])
    seen = other.get_trial(t._trial_id)
    assert seen.state == TrialState.FAIL and seen.params == {} and seen.user_attrs == {}
    assert seen.values is None


def test_the_batched_storages_reads_are_optunas(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Its reads go through its own cache (``optuna_adapter.cache``, read with
    ``tuner.storage.read_trials``: Optuna's ORM read of a large study was most of a worker's
    start): the same trials as Optuna's own, whole, by state and the best, after other
    processes add, finish and prune trials, and each refresh reads in full only the trials that
    are new or changed state."""
    from tuner import storage as st

    batched, plain = _storages(tmp_path)
    study = optuna.create_study(study_name="r", storage=plain)

    def objective(t: optuna.Trial) -> float:
        t.set_user_attr("q", [1.0, 2.0])
        t.report(0.5, step=3)
        if t.number % 4 == 3:
            raise optuna.TrialPruned
        return t.suggest_float("x", 0, 1)

    read: list[list[int]] = []
    real = st.read_trials

    def counted(rdb: Any, ids: Any, engine: Any = None) -> Any:
        read.append(sorted(ids))
        return real(rdb, ids, engine)

    monkeypatch.setattr(st, "read_trials", counted)
    complete = (TrialState.COMPLETE,)
    sid = study._study_id
    study.optimize(objective, n_trials=17)
    running = study.ask()
    running.suggest_float("x", 0, 1)
    changed: set[int] = set()
    for round_ in range(3):
        read.clear()
        assert batched.get_all_trials(sid) == plain.get_all_trials(sid)
        assert batched.get_all_trials(sid, states=complete) == plain.get_all_trials(
            sid, states=complete
        )
        assert batched.get_best_trial(sid) == plain.get_best_trial(sid)
        assert batched.get_n_trials(sid) == plain.get_n_trials(sid)
        if round_ == 0:
            assert sum(map(len, read)) == 18  # the whole study, once
        else:
            # The trials that changed since: the running one finished, two new ones.
            assert read == [sorted(changed)], read
        # Another process moves on: the running trial finishes, one more completes, one runs.
        study.tell(running, 0.001 * round_)
        study.optimize(objective, n_trials=1)
        running = study.ask()
        changed = {t._trial_id for t in study.get_trials()[-3:]}
    with pytest.raises(KeyError):
        batched.get_all_trials(sid + 99)


def test_the_callers_statements_share_the_trials_transactions(tmp_path: Path) -> None:
    """``on_create`` runs in the transaction that creates the trial and ``on_finish`` in the
    one that finishes it: when the caller's statement fails, the trial is neither created
    nor finished (nothing half-written), and a retry writes both."""
    mine, other = _storages(tmp_path)
    study = optuna.create_study(study_name="hooks", storage=mine)
    use_light_reads(study)
    with mine.engine.begin() as c:
        c.exec_driver_sql("CREATE TABLE mark (number INTEGER PRIMARY KEY, what TEXT)")

    def fail(_conn: object, *_args: object) -> None:
        raise sqlalchemy.exc.OperationalError("INSERT", {}, Exception("gone"))

    with mine.on_create(fail), pytest.raises(optuna.exceptions.StorageInternalError):
        study.ask()
    assert other.get_all_trials(study._study_id) == []

    def created(conn: sqlalchemy.Connection, number: int) -> None:
        conn.exec_driver_sql(f"INSERT INTO mark VALUES ({number}, 'created')")

    with mine.on_create(created):
        t = study.ask()
    hold(study, t)
    t.suggest_float("x", 0.0, 1.0)
    mine.on_finish(t._trial_id, fail)
    with pytest.raises(optuna.exceptions.StorageInternalError):
        study.tell(t, 0.5)
    seen = other.get_trial(t._trial_id)
    assert seen.state == TrialState.RUNNING and seen.params == {}

    def finished(conn: sqlalchemy.Connection, state: TrialState) -> None:
        conn.exec_driver_sql(f"UPDATE mark SET what = '{state.name}' WHERE number = 0")

    mine.on_finish(t._trial_id, finished)
    study.tell(t, 0.5)
    done = other.get_trial(t._trial_id)
    assert done.state == TrialState.COMPLETE and done.params == {"x": pytest.approx(t.params["x"])}
    with mine.engine.connect() as c:
        assert c.exec_driver_sql("SELECT number, what FROM mark").all() == [(0, "COMPLETE")]

"""A page of trials is read by number from the RDB storage, not by reading the whole study."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest

from tuner.storage import trials_page

optuna.logging.set_verbosity(optuna.logging.ERROR)


def test_a_page_holds_exactly_its_trials(tmp_path: Path) -> None:
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'p.db'}")
    study = optuna.create_study(study_name="p", storage=storage)
    study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=30)
    page, total = trials_page(storage, "p", 10, 5)
    assert total == 30 and [t.number for t in page] == [10, 11, 12, 13, 14]
    assert all("x" in t.params for t in page)
    assert trials_page(storage, "p", 40, 5) == ([], 30)
    # Through Optuna's cached wrapper (the service's), the same page.
    cached = optuna.storages.get_storage(storage)
    again, _ = trials_page(cached, "p", 10, 5)
    assert [t.number for t in again] == [10, 11, 12, 13, 14]


def test_a_page_reads_only_its_rows(tmp_path: Path) -> None:
    import sqlalchemy as sa

    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'q.db'}")
    study = optuna.create_study(study_name="q", storage=storage)
    study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=60)
    want = {t._trial_id for t in study.trials[20:23]}
    asked: list[set[int]] = []

    def seen(_c, _cur, statement, params, _ctx, _many):  # type: ignore[no-untyped-def]
        if "trial_id IN" in statement:
            asked.append({p for p in params if isinstance(p, int)})

    sa.event.listen(storage.engine, "before_cursor_execute", seen)
    page, _ = trials_page(storage, "q", 20, 3)
    assert [t.number for t in page] == [20, 21, 22]
    assert asked and all(ids == want for ids in asked)  # no other trial is read


def test_a_page_is_read_by_primary_key_and_equals_optunas_trials(tmp_path: Path) -> None:
    """No ``IN (...) OR trial_id > n`` (SQLite scans the study's rows for it), and the page's
    trials are Optuna's own, attribute for attribute."""
    import sqlalchemy as sa

    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'k.db'}")
    study = optuna.create_study(study_name="k", storage=storage)

    def objective(t: optuna.Trial) -> float:
        t.set_user_attr("n", t.number)
        t.report(1.0, step=0)
        return t.suggest_float("x", 1e-3, 1.0, log=True) + t.suggest_int("k", 0, 3)

    study.optimize(objective, n_trials=40)
    seen: list[str] = []
    sa.event.listen(
        storage.engine, "before_cursor_execute", lambda *a: seen.append(str(a[2]).upper())
    )
    page, _ = trials_page(storage, "k", 30, 10)
    assert seen and not any(" OR " in q for q in seen)
    assert page == study.trials[30:40]


def test_a_trial_is_found_by_number_through_our_index(tmp_path: Path) -> None:
    """The tuner's storage (and the service's setup, ``init_db``) index Optuna's trials by
    study and number; SQLite then finds a trial by number without scanning the study."""
    import sqlalchemy as sa

    from api.migrate import init_db
    from tuner.storage import TRIALS_NUMBER_INDEX
    from tuner.study import open_storage

    for url, make in (
        (f"sqlite:///{tmp_path / 'a.db'}", lambda u: open_storage(u).engine),
        (f"sqlite:///{tmp_path / 'b.db'}", lambda u: init_db(u)),
    ):
        make(url)
        # A new process's view (the service's API and workers start after its setup).
        engine = sa.create_engine(url)
        names = {ix["name"] for ix in sa.inspect(engine).get_indexes("trials")}
        assert TRIALS_NUMBER_INDEX in names, url
        with engine.connect() as c:
            plan = " ".join(
                str(r[-1])
                for r in c.exec_driver_sql(
                    "EXPLAIN QUERY PLAN SELECT trial_id FROM trials"
                    " WHERE study_id = 1 AND number = 7"
                )
            )
        assert TRIALS_NUMBER_INDEX in plan, (url, plan)
        engine.dispose()
    open_storage(f"sqlite:///{tmp_path / 'a.db'}")  # a second time: nothing to do, no error


def test_a_trial_by_number_is_optunas_own(tmp_path: Path) -> None:
    """``trial_by_number`` through the service's cached storage and through a plain one: the
    trial Optuna itself reads, running or finished."""
    from tuner.storage import trial_by_number

    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'n.db'}")
    study = optuna.create_study(study_name="n", storage=storage, directions=["minimize"] * 2)

    def objective(t: optuna.Trial) -> tuple[float, float]:
        t.set_user_attr("q", [1.0, 2.0])
        return t.suggest_float("x", 0, 1), t.suggest_categorical("c", ["a", "b"]) == "a"

    study.optimize(objective, n_trials=12)
    running = study.ask()
    running.suggest_float("x", 0, 1)
    for s in (storage, optuna.storages.get_storage(storage)):
        for n in (0, 7, 12):
            got = trial_by_number(s, "n", n)
            assert got == storage.get_trial(got._trial_id) and got.number == n


def test_a_read_in_chunks_equals_optunas(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``read_trials`` splits a long list of ids (a whole study's would pass the databases'
    limits on bound variables at 100,000 trials); the chunks' trials are Optuna's own."""
    import sqlalchemy as sa

    from tuner import storage as st

    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'c.db'}")
    study = optuna.create_study(study_name="c", storage=storage)

    def objective(t: optuna.Trial) -> float:
        t.set_user_attr("n", t.number)
        t.report(float(t.number), step=1)
        return t.suggest_float("x", 0, 1) + t.suggest_int("k", 0, 3)

    study.optimize(objective, n_trials=23)
    monkeypatch.setattr(st, "_READ_CHUNK", 5)
    want = storage.get_all_trials(study._study_id)
    statements: list[str] = []
    sa.event.listen(storage.engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
    assert st.read_trials(storage, reversed([t._trial_id for t in want])) == want
    heads = [q for q in statements if q.lstrip().startswith("SELECT") and "FROM trials " in q]
    assert len(heads) == 5  # 23 ids in chunks of 5


def test_whether_a_study_holds_its_paper_trial(tmp_path: Path) -> None:
    """``has_paper_trial`` (create_study asks it to enqueue the paper's gains once) answers
    from one query on an RDB storage and from the trials on any other, waiting or finished."""
    from tuner import storage as st

    for storage in (
        optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'h.db'}"),
        optuna.storages.InMemoryStorage(),
    ):
        study = optuna.create_study(study_name="h", storage=storage)
        other = optuna.create_study(study_name="other", storage=storage)
        other.enqueue_trial({"x": 0.5}, user_attrs={st.PAPER: True})
        study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=3)
        study.enqueue_trial({"x": 0.5}, user_attrs={st.PAPER: False})
        assert not st.has_paper_trial(storage, study._study_id)  # only the other study's
        study.enqueue_trial({"x": 0.5}, user_attrs={st.PAPER: True})
        assert st.has_paper_trial(storage, study._study_id)  # waiting
        study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=1)
        assert st.has_paper_trial(storage, study._study_id)  # finished

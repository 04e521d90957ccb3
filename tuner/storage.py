"""What sdre-tune keeps in Optuna's storage, and how it is read back.

The one home of the attribute keys the tuner writes on Optuna's studies and trials, of the
lookups every layer needs (the paper trial, a trial by number, a study's stored spec) and of
the storage engine's options. A new stored attribute gets its key here; the tuner, the
service's queue and workers, the REST API and the exporter all read it through this module.
"""

from __future__ import annotations

import datetime as dt
import json
import sqlite3
from collections.abc import Iterable, Mapping
from typing import Any, cast

import optuna
import sqlalchemy as sa
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import make_url

from sim_core import Gains
from tuner.candidate import Candidate
from tuner.optuna_adapter import CachedStorage, backend_of, models

# -- trial user attributes -------------------------------------------------------------------
#: The enqueued trial with the paper's gains (True): the study's baseline.
PAPER = "paper"
#: Where an enqueued start came from ({"kind": "known-good", "groups": [...]} or {"kind":
#: "warm", "study": name, "trial": number}; ``tuner.starts``).
START = "start"
#: Why a candidate failed (diverged, Riccati failure, worker lost, database outage).
FAILURE = "failure"
#: True when the trial was lost with its worker or a database outage and its slot run again.
LOST = "lost"
#: The diagonal weights the trial evaluated (lists of 12 and 6 floats).
Q, R = "Q", "R"
#: The extra parameter groups' values ({group: {entry: value}}, ``tuner.candidate``); absent
#: when the study tunes the gains alone.
GROUPS = "groups"
#: How many conditions a robust trial flew (an adversarial study's set grows: its trials
#: are compared, and its best chosen, among those that flew the largest set).
CONDITION_SET = "condition_set"
#: Compact per-scenario metrics and the objective's normalized terms.
METRICS = "metrics"
#: A robust trial's condition runs flown, in whole horizons (pruned and failed ones too).
CONDITION_RUNS = "condition_runs"
NORMALIZED = "normalized"
#: The run sampled at 2 Hz, stored for the paper trial and each new best.
TRAJECTORY = "trajectory"
#: A trial's latest certification report (``tuner.certify``) lives on its study, under this
#: prefix and the trial's number: Optuna refuses to change a finished trial's attributes.
CERTIFICATION_PREFIX = "sdre_tune_certification_"

# -- study user attributes -------------------------------------------------------------------
#: The study's spec (JSON of ``StudySpec.identity()``), so a resume can refuse a change.
STUDY_SPEC = "sdre_tune_spec"
#: The study's trial budget (a resume may extend it).
STUDY_N_TRIALS = "n_trials"
#: A robust study's conditions, drawn once (``tuner.conditions.Condition.to_json`` each).
STUDY_CONDITIONS = "sdre_tune_conditions"

#: A warm-started study's carried candidates (``tuner.starts.WarmStart.to_json``), stored at
#: its creation so that no later process reads the source study again.
STUDY_WARM_START = "sdre_tune_warm_start"

#: An adversarial study's found conditions, one study attribute per search (this prefix and
#: the search's number, 1, 2, ...; ``tuner.adversary.Found.to_json`` with the trial that ran
#: the search and the trial it was run against).
ADDED_CONDITION_PREFIX = "sdre_tune_added_condition_"


def added_conditions_of(attrs: Mapping[str, Any]) -> list[dict[str, Any]]:
    """An adversarial study's found conditions among its user attributes, in the order
    found (``ADDED_CONDITION_PREFIX``); [] for any other study."""
    found = [
        (int(k[len(ADDED_CONDITION_PREFIX) :]), v)
        for k, v in attrs.items()
        if k.startswith(ADDED_CONDITION_PREFIX)
    ]
    return [v for _, v in sorted(found)]


#: Seconds a SQLite connection waits for a lock before "database is locked".
SQLITE_BUSY_TIMEOUT = 30.0


class SQLiteConnection(sqlite3.Connection):
    """A SQLite connection in ``synchronous = NORMAL``, the setting SQLite recommends with WAL.

    Why: the default (FULL) syncs the disk at every commit, and a trial through the service
    commits three times (claim, the new trial, its end with its count). In WAL mode NORMAL
    never corrupts the database and loses nothing when a process dies (``kill -9``); only an
    operating-system crash or power loss may roll back the last transactions before a
    checkpoint (https://www.sqlite.org/pragma.html#pragma_synchronous). Set per connection,
    and so through ``connect_args`` (every engine on a URL gets it, Optuna's included).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.execute("PRAGMA synchronous = NORMAL")


def engine_options(url: str) -> dict[str, Any]:
    """SQLAlchemy engine options for a storage URL, shared by every engine on that URL.

    SQLite: wait up to ``SQLITE_BUSY_TIMEOUT`` for a lock (several processes write one file),
    ``synchronous = NORMAL`` (``SQLiteConnection``); a server database: check pooled
    connections before use (a restarted server reconnects).
    """
    if make_url(url).get_backend_name() == "sqlite":
        return {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT, "factory": SQLiteConnection}}
    return {"pool_pre_ping": True}


#: The URLs whose schema this process has checked against the installed Optuna.
_CHECKED: set[str] = set()


def rdb_storage(url: str) -> optuna.storages.RDBStorage:
    """Optuna's ``RDBStorage`` on ``url`` with ``engine_options``; the schema's compatibility
    with the installed Optuna is checked the first time a process opens the URL only (the
    check parses Optuna's migration scripts: 0.05-0.1 s a storage, and the service made three
    at each start, a worker one more; a schema does not change under a running process).

    Raises
    ------
    Whatever ``RDBStorage`` raises (an incompatible schema, an unreachable server).
    """
    storage = optuna.storages.RDBStorage(
        url, engine_kwargs=engine_options(url), skip_compatibility_check=url in _CHECKED
    )
    _CHECKED.add(url)
    return storage


#: Our index on Optuna's ``trials`` table: a trial by its study and number (Optuna has only
#: ``study_id``, so each lookup by number scanned the study's rows: a page or one trial of a
#: 100,000-trial study cost a scan of 100,000 index entries).
TRIALS_NUMBER_INDEX = "ix_sdre_trials_study_number"


def index_trials(engine: sa.engine.Engine) -> None:
    """Create ``TRIALS_NUMBER_INDEX`` if it is missing (once per database: the service's
    setup and ``open_storage`` call it). Optuna's migrations neither need nor drop it."""
    with engine.begin() as c:
        c.exec_driver_sql(
            f"CREATE INDEX IF NOT EXISTS {TRIALS_NUMBER_INDEX} ON trials (study_id, number)"
        )


def is_paper(trial: FrozenTrial) -> bool:
    """True for the trial that evaluates the paper's gains."""
    return bool(trial.user_attrs.get(PAPER))


def is_failure(trial: FrozenTrial) -> bool:
    """True when the candidate failed, including one scored with ``failure_value``."""
    return FAILURE in trial.user_attrs


def paper_trial(trials: Iterable[FrozenTrial]) -> FrozenTrial | None:
    """The paper trial among ``trials`` once it has values (complete), else None."""
    return next((t for t in trials if is_paper(t) and t.values is not None), None)


def has_paper_trial(storage: optuna.storages.BaseStorage, study_id: int) -> bool:
    """Whether the study holds a paper trial (any state), without reading the whole study
    from an RDB storage (at 20,042 trials that read was 12 s of a worker's start on the
    README's Intel machine)."""
    rdb = backend_of(storage)
    if not isinstance(rdb, optuna.storages.RDBStorage):
        return any(is_paper(t) for t in storage.get_all_trials(study_id, deepcopy=False))
    t, a = models.TrialModel, models.TrialUserAttributeModel
    with rdb.engine.connect() as c:
        flags = c.execute(
            sa.select(a.value_json)
            .join(t, t.trial_id == a.trial_id)
            .where(t.study_id == study_id, a.key == PAPER)
        ).scalars()
        return any(bool(json.loads(v)) for v in flags)


# The API's reads of a trial or a page, prebuilt once with bound parameters: building a
# ``select`` and its cache key on each request was most of the CPU of these reads (a page's
# two statements and the study-id lookup ~60 % of the route, profiled 2026-12-17).
_T = cast("sa.Table", models.TrialModel.__table__)
_TRIAL_ID = sa.select(_T.c.trial_id).where(
    _T.c.study_id == sa.bindparam("sid"), _T.c.number == sa.bindparam("number")
)
_LAST_NUMBER = sa.select(sa.func.max(_T.c.number)).where(_T.c.study_id == sa.bindparam("sid"))
_PAGE = (
    sa.select(_T.c.trial_id, _T.c.state)
    .where(
        _T.c.study_id == sa.bindparam("sid"),
        _T.c.number >= sa.bindparam("lo"),
        _T.c.number < sa.bindparam("hi"),
    )
    .order_by(_T.c.number)
)


def trial_by_number(
    storage: optuna.storages.BaseStorage,
    study_name: str,
    number: int,
    study_id: int | None = None,
    engine: sa.engine.Engine | None = None,
) -> FrozenTrial:
    """One trial of a study by its number, without reading the whole study (``study_id``:
    the study's Optuna id when the caller knows it, one query fewer; ``engine``: another
    engine on the storage's database to read with, see ``page_heads``).

    Raises
    ------
    KeyError
        No such study or trial.
    """
    sid = storage.get_study_id_from_name(study_name) if study_id is None else study_id
    rdb = _plain_rdb(storage)
    if rdb is None:
        return storage.get_trial(storage.get_trial_id_from_study_id_trial_number(sid, number))
    with (engine or rdb.engine).connect() as c:
        tid = c.execute(_TRIAL_ID, {"sid": sid, "number": number}).scalar()
    if tid is None:
        raise KeyError(f"no trial {number} in study {sid}")
    return read_trials(rdb, [int(tid)], engine)[0]


_STUDY_ATTRS = sa.select(
    models.StudyUserAttributeModel.key, models.StudyUserAttributeModel.value_json
).where(models.StudyUserAttributeModel.study_id == sa.bindparam("sid"))


def study_user_attrs(
    storage: optuna.storages.BaseStorage, study_id: int, engine: sa.engine.Engine | None = None
) -> dict[str, Any]:
    """A study's user attributes (its spec, conditions, certifications), in one prebuilt
    read from an RDB storage (``engine``: as in ``trial_by_number``). Optuna's own read
    through its ORM was a third of ``GET /best``'s CPU at 100,012 trials (2026-12-17)."""
    rdb = _plain_rdb(storage)
    if rdb is None:
        return storage.get_study_user_attrs(study_id)
    with (engine or rdb.engine).connect() as c:
        return {k: json.loads(v) for k, v in c.execute(_STUDY_ATTRS, {"sid": study_id})}


_RUNNING = sa.select(_T.c.number, _T.c.datetime_start).where(
    _T.c.study_id == sa.bindparam("sid"), _T.c.state == TrialState.RUNNING
)


def running_trials(engine: sa.engine.Engine, study_id: int) -> list[tuple[int, dt.datetime | None]]:
    """(number, start) of the study's trials the database holds as running, in one query on
    Optuna's table (``engine``: any engine on the storage's database; the start as Optuna
    stores it, a naive local time). Not the study's history: the reaper asks this of every
    study touched in the last hour, and reading a 20,000-trial study whole to find its one
    running trial was most of a worker's first seconds on it (profiled 2026-12-25)."""
    with engine.connect() as c:
        return [(int(n), start) for n, start in c.execute(_RUNNING, {"sid": study_id})]


def _plain_rdb(storage: optuna.storages.BaseStorage) -> optuna.storages.RDBStorage | None:
    """The plain RDB storage behind ``storage`` (itself or the one Optuna's cache wraps: the
    service's API), which ``read_trials`` may read directly; None for any other, such as the
    workers' batched storage, which holds a running trial's unwritten state."""
    # Itself, or the one Optuna's cache wraps; not the one inside the batched storage.
    inner = storage if type(storage) is optuna.storages.RDBStorage else None
    if isinstance(storage, CachedStorage):
        inner = backend_of(storage)
    return inner if type(inner) is optuna.storages.RDBStorage else None


def trials_page(
    storage: optuna.storages.BaseStorage, study_name: str, offset: int, limit: int
) -> tuple[list[FrozenTrial], int]:
    """Trials ``offset`` to ``offset + limit`` of a study (by number) and how many it has,
    reading only those trials from an RDB storage (Optuna's ``get_all_trials`` reads, and
    its cached storage keeps, every trial of the study).

    Raises
    ------
    KeyError
        No such study.
    """
    heads = page_heads(storage, study_name, offset, limit)
    if heads is None:
        every = storage.get_all_trials(storage.get_study_id_from_name(study_name), deepcopy=False)
        return every[offset : offset + limit], len(every)
    rows, total = heads
    return page_trials(storage, [tid for tid, _ in rows]), total


def page_heads(
    storage: optuna.storages.BaseStorage,
    study_name: str,
    offset: int,
    limit: int,
    study_id: int | None = None,
    engine: sa.engine.Engine | None = None,
) -> tuple[list[tuple[int, TrialState]], int] | None:
    """The trial ids and states of trials ``offset`` to ``offset + limit`` of a study (by
    number), and how many trials it has, from two index reads; None when the storage is not
    a plain RDB storage (``trials_page`` then reads the whole study). ``study_id``: the
    study's Optuna id when the caller knows it (the API caches them), one query fewer.
    ``engine``: another engine on the storage's database to read with (the API's event
    loop reads with its own, ``api.deps.Context.reads``), else the storage's.

    Raises
    ------
    KeyError
        No such study.
    """
    sid = storage.get_study_id_from_name(study_name) if study_id is None else study_id
    rdb = _plain_rdb(storage)
    if rdb is None:
        return None
    with (engine or rdb.engine).connect() as c:
        # A study's trial numbers are 0, 1, ... in creation order, and Optuna never deletes
        # a trial: the count is the largest number + 1, which our (study, number) index
        # answers at once (``count(*)`` walked 100,000 index entries: 9.5 ms).
        last = c.execute(_LAST_NUMBER, {"sid": sid}).scalar()
        rows = c.execute(_PAGE, {"sid": sid, "lo": offset, "hi": offset + limit}).all()
    heads = [
        (int(tid), state if isinstance(state, TrialState) else TrialState[state])
        for tid, state in rows
    ]
    return heads, 0 if last is None else int(last) + 1


def page_trials(
    storage: optuna.storages.BaseStorage,
    trial_ids: list[int],
    engine: sa.engine.Engine | None = None,
) -> list[FrozenTrial]:
    """``read_trials`` of ids that ``page_heads`` gave (the storage is a plain RDB one)."""
    rdb = _plain_rdb(storage)
    assert rdb is not None, "page_trials needs the plain RDB storage page_heads accepted"
    return read_trials(rdb, trial_ids, engine) if trial_ids else []


#: Trial ids per query of ``read_trials``.
_READ_CHUNK = 5_000


def _by_ids(table: Any) -> sa.Select[Any]:
    """Every row of ``table`` whose trial is in the bound list ``ids`` (prebuilt once)."""
    tb = cast("sa.Table", table)
    return sa.select(tb).where(tb.c.trial_id.in_(sa.bindparam("ids", expanding=True)))


_READ_HEADS = _by_ids(models.TrialModel.__table__)
_READS = {
    "values": _by_ids(models.TrialValueModel.__table__),
    "params": _by_ids(models.TrialParamModel.__table__),
    "user": _by_ids(models.TrialUserAttributeModel.__table__),
    "system": _by_ids(models.TrialSystemAttributeModel.__table__),
    "steps": _by_ids(models.TrialIntermediateValueModel.__table__),
}


def read_trials(
    rdb: optuna.storages.RDBStorage,
    trial_ids: Iterable[int],
    engine: sa.engine.Engine | None = None,
) -> list[FrozenTrial]:
    """The trials of these ids, in full (equal to Optuna's own), by number (read with
    ``engine``, an engine on the same database, else the storage's).

    Six primary-key reads with SQLAlchemy Core, each distribution parsed once. Not Optuna's
    ``_get_trials``: it asks for ``trial_id IN (...) OR trial_id > n``, which SQLite answers
    by scanning every trial of the study, and builds ORM objects and parses each parameter's
    distribution twice per trial (a page of 100 trials: 200 ms on the Intel machine of the
    README, three quarters of it in those two)."""
    from optuna.distributions import json_to_distribution

    ids = sorted(set(trial_ids))
    if not ids:
        return []
    heads: list[Any] = []
    rows: dict[str, list[Any]] = {k: [] for k in _READS}
    with (engine or rdb.engine).connect() as c:
        # In chunks: a whole study's ids in one IN would pass SQLite's limit of bound
        # variables (32,766) and PostgreSQL's (65,535) at 100,000 trials.
        for i in range(0, len(ids), _READ_CHUNK):
            chunk = {"ids": ids[i : i + _READ_CHUNK]}
            heads += c.execute(_READ_HEADS, chunk).all()
            for k, stmt in _READS.items():
                rows[k] += c.execute(stmt, chunk).all()
    values: dict[int, dict[int, float]] = {}
    for r in rows["values"]:
        value = models.TrialValueModel.stored_repr_to_value(r.value, r.value_type)
        values.setdefault(r.trial_id, {})[r.objective] = value
    dists: dict[str, Any] = {}
    params: dict[int, list[Any]] = {}
    for r in sorted(rows["params"], key=lambda r: r.param_id):
        if r.distribution_json not in dists:
            dists[r.distribution_json] = json_to_distribution(r.distribution_json)
        params.setdefault(r.trial_id, []).append(r)
    attrs: dict[str, dict[int, dict[str, Any]]] = {"user": {}, "system": {}}
    for kind, per in attrs.items():
        for r in rows[kind]:
            per.setdefault(r.trial_id, {})[r.key] = json.loads(r.value_json)
    steps: dict[int, dict[int, float]] = {}
    for r in rows["steps"]:
        steps.setdefault(r.trial_id, {})[r.step] = (
            models.TrialIntermediateValueModel.stored_repr_to_intermediate_value(
                r.intermediate_value, r.intermediate_value_type
            )
        )
    out = []
    for h in heads:
        v = values.get(h.trial_id)
        ps = params.get(h.trial_id, [])
        out.append(
            FrozenTrial(
                number=h.number,
                state=h.state if isinstance(h.state, TrialState) else TrialState[h.state],
                value=None,
                values=[v[i] for i in range(len(v))] if v else None,
                datetime_start=h.datetime_start,
                datetime_complete=h.datetime_complete,
                params={
                    p.param_name: dists[p.distribution_json].to_external_repr(p.param_value)
                    for p in ps
                },
                distributions={p.param_name: dists[p.distribution_json] for p in ps},
                user_attrs=attrs["user"].get(h.trial_id, {}),
                system_attrs=attrs["system"].get(h.trial_id, {}),
                intermediate_values=steps.get(h.trial_id, {}),
                trial_id=h.trial_id,
            )
        )
    return sorted(out, key=lambda ft: ft.number)


def certification_key(number: int) -> str:
    """The study user attribute holding trial ``number``'s certification."""
    return f"{CERTIFICATION_PREFIX}{number}"


def trial_gains(trial: FrozenTrial) -> Gains:
    """The weights a trial evaluated."""
    return Gains(tuple(trial.user_attrs[Q]), tuple(trial.user_attrs[R]))


def trial_candidate(trial: FrozenTrial) -> Candidate:
    """What a trial flew: its weights and its extra groups' values."""
    return Candidate(trial_gains(trial), trial_groups(trial.user_attrs))


def trial_groups(attrs: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """The extra groups' values in a trial's user attributes ({} for gains alone)."""
    groups = attrs.get(GROUPS)
    return dict(groups) if isinstance(groups, dict) else {}


def trial_values(attrs: Mapping[str, Any]) -> list[float] | None:
    """Every candidate value of a trial in ``tuner.candidate.entry_names`` order (the gains,
    then each extra group's entries), if it has its gains."""
    q, r = attrs.get(Q), attrs.get(R)
    if q is None or r is None:
        return None
    out = [float(x) for x in (*q, *r)]
    for values in trial_groups(attrs).values():
        out.extend(float(v) for v in values.values())
    return out


def stored_spec(attrs: dict[str, Any]) -> dict[str, Any]:
    """A study's stored spec with its current budget, from the study's user attributes.

    Empty when the study was not made by sdre-tune.
    """
    raw = attrs.get(STUDY_SPEC)
    if raw is None:
        return {}
    spec: dict[str, Any] = json.loads(raw)
    spec["n_trials"] = attrs.get(STUDY_N_TRIALS, 1)
    return spec


def finished(trials: Iterable[FrozenTrial]) -> list[FrozenTrial]:
    """Trials that are complete, pruned or failed (they count against the budget)."""
    return [t for t in trials if t.state.is_finished()]


def completed_candidates(study: optuna.Study) -> list[FrozenTrial]:
    """Complete trials whose candidate ran (not scored with ``failure_value``)."""
    return [
        t
        for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        if not is_failure(t)
    ]

"""Trial summaries: what the pages need of a study, kept up to date as trials finish.

A finished trial's count (``queue.finish``) writes one ``sdre_trial_summaries`` row in the
same transaction: its state as counted, its objective value(s), whether it improved the best
(or joined the Pareto front), its weights, and its sampling level. The study's page, ``/best``
and the export then read a few indexed rows instead of every trial of the study through
Optuna's storage, so they answer as fast at 100,000 trials as at 100.

The charts get a bounded sample: every improvement, the paper's trial, and the trials of
level >= L (every 2**L-th trial number), with L the smallest level that keeps the sample
under the page's budget. The sample only thins as the study grows (a trial of level >= L+1
is of level >= L), so a page that holds the points of an earlier poll keeps those still in
the sample and asks only for trials after the last one it has.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import optuna
import sqlalchemy as sa
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import Connection, Engine

from api.db import StudyRow, TrialSummaryRow, utcnow
from tuner import storage as st

#: The table (Core), for the bulk reads and writes below.
T: sa.Table = TrialSummaryRow.__table__  # type: ignore[assignment]

#: The level of trial 0 (it is in every sample); trial numbers stay below 2**31.
TOP_LEVEL = 31


def level(number: int) -> int:
    """The number of trailing zero bits of a trial number (trial 0: ``TOP_LEVEL``)."""
    if number <= 0:
        return TOP_LEVEL
    return min(TOP_LEVEL, (number & -number).bit_length() - 1)


def sample_level(n: int, budget: int) -> int:
    """The smallest L such that the trials of level >= L among ``n`` are at most ``budget``."""
    if n <= budget:
        return 0
    return max(0, math.ceil(math.log2(n / budget)))


def counted_state(state: TrialState, failure: bool) -> str:
    """How a finished trial counts: a failed candidate is ``fail`` even when complete."""
    if failure or state == TrialState.FAIL:
        return "fail"
    return "complete" if state == TrialState.COMPLETE else "pruned"


# Built once: a trial's count runs these (``api.queue`` says why building costs).
_BEST_AND_DONE = sa.select(StudyRow.best_trial, StudyRow.n_done).where(
    StudyRow.id == sa.bindparam("p_sid")
)
_INSERT = sa.insert(T)


def record(
    conn: Connection,
    study_id: int,
    number: int,
    *,
    counted: str,
    values: Sequence[float] | None,
    paper: bool,
    weights: Sequence[float] | None,
    seq: int | None = None,
    study: tuple[int | None, int] | None = None,
) -> None:
    """Write a finished trial's summary (inside the transaction that counts it).

    Single objective: ``improved`` when the study row's best trial is now this one (the
    caller updated the row first). Two objectives (both minimized): the trial joins the front
    unless a front member dominates it, and the members it dominates leave the front. On
    PostgreSQL the caller's update of the study row locks it, so concurrent finishes of one
    study update the front one after another; SQLite has a single writer. ``study``: the
    row's best trial and finished count as that update returned them (read when not given).
    """
    vals = [float(v) for v in values] if values is not None and counted == "complete" else None
    improved = front = False
    best, n_done = (
        study if study is not None else conn.execute(_BEST_AND_DONE, {"p_sid": study_id}).one()
    )
    if seq is None:
        seq = n_done
    if vals is not None and len(vals) == 1:
        improved = best == number
    elif vals is not None and len(vals) >= 2 and all(math.isfinite(v) for v in vals[:2]):
        a, b = vals[0], vals[1]
        members = conn.execute(
            sa.select(T.c.number, T.c.value, T.c.value2).where(
                T.c.study_id == study_id, T.c.front.is_(True)
            )
        ).all()
        dominated = any(
            ((v1 <= a and v2 <= b) and (v1 < a or v2 < b)) or (v1 == a and v2 == b)
            for _, v1, v2 in members
        )
        if not dominated:
            improved = front = True
            beaten = [n for n, v1, v2 in members if a <= v1 and b <= v2 and (a < v1 or b < v2)]
            if beaten:
                conn.execute(
                    sa.update(T)
                    .where(T.c.study_id == study_id, T.c.number.in_(beaten))
                    .values(front=False)
                )
    conn.execute(
        _INSERT,
        {
            "study_id": study_id,
            "number": number,
            "seq": seq,
            "counted": counted,
            "value": vals[0] if vals else None,
            "value2": vals[1] if vals and len(vals) > 1 else None,
            "paper": paper,
            "improved": improved,
            "front": front,
            "level": level(number),
            "weights": [float(w) for w in weights] if weights is not None else None,
            "finished_at": utcnow(),
        },
    )


def weights_of(attrs: dict[str, Any]) -> list[float] | None:
    """A trial's candidate values (the 18 weights, then any extra group's entries, in
    ``tuner.candidate.entry_names`` order) from its user attributes, if it has them."""
    return st.trial_values(attrs)


# -- reads -------------------------------------------------------------------------------
# Not frozen: a frozen dataclass sets each field through object.__setattr__, 3.3 us a point
# against 0.6 us here, and a large study's first summary builds ~1,450 of them.
@dataclass(slots=True)
class Point:
    """One trial as the charts draw it (read from the summaries; nothing changes one)."""

    number: int
    counted: str
    values: list[float] | None
    paper: bool
    improved: bool
    front: bool
    weights: list[float] | None = None

    def as_field(self, *, with_weights: bool = False) -> dict[str, Any]:
        """The point as ``api.schemas.SummaryPoint`` serializes it: every field, in order
        (the summary's body is built from these without making a model of each: 1,450
        models were 40 % of a large study's first load, profiled)."""
        return {
            "number": self.number,
            "state": self.counted,
            "values": self.values,
            "paper": self.paper,
            "improved": self.improved,
            "front": self.front,
            "weights": self.weights if with_weights else None,
        }


def _point(row: Any, *, weights: bool = False) -> Point:
    """A row of ``_COLS`` (and the weights, with ``weights``) as a ``Point``."""
    # Unpacked by position: reading a Row's fields by name was most of a large study's
    # first summary (10.7 ms of 24 for 1,253 points on the README's Intel machine).
    number, counted, value, value2, paper, improved, front = row[:7]
    values = None if value is None else [value] if value2 is None else [value, value2]
    return Point(
        number,
        counted,
        values,
        bool(paper),
        bool(improved),
        bool(front),
        row[7] if weights else None,
    )


_COLS = (T.c.number, T.c.counted, T.c.value, T.c.value2, T.c.paper, T.c.improved, T.c.front)


def history(conn: Connection, row: StudyRow, *, since: int, lvl: int) -> list[Point]:
    """Trials counted after ``since`` (and by the row's ``n_done``) in the sample of level
    ``lvl``, with every improvement and the paper's trial among them, in trial order."""
    window = sa.and_(T.c.study_id == row.id, T.c.seq > since, T.c.seq <= row.n_done)
    # Separate indexed reads rather than one OR (which SQLite would answer by a scan).
    q = sa.select(*_COLS).where(window)
    found = {r.number: r for r in conn.execute(q.where(T.c.level >= lvl))}
    found.update({r.number: r for r in conn.execute(q.where(T.c.improved.is_(True)))})
    if row.paper_trial is not None:
        found.update({r.number: r for r in conn.execute(q.where(T.c.number == row.paper_trial))})
    return [_point(found[n]) for n in sorted(found)]


def lines(
    conn: Connection, row: StudyRow, *, since: int, lvl: int, top: int
) -> tuple[list[Point], list[Point]]:
    """For the parallel coordinates: the sample's completed trials counted after ``since``,
    and the ``top`` best candidates (by the first objective), with their weights."""
    cols = (*_COLS, T.c.weights)
    ok = sa.and_(
        T.c.study_id == row.id,
        T.c.counted == "complete",
        T.c.seq <= row.n_done,
        T.c.weights.is_not(None),
    )
    sample = conn.execute(
        sa.select(*cols).where(ok, T.c.seq > since, T.c.level >= lvl).order_by(T.c.number)
    ).all()
    best = conn.execute(
        sa.select(*cols)
        .where(ok, T.c.value.is_not(None))
        .order_by(T.c.value, T.c.number)
        .limit(top)
    ).all()
    return [_point(r, weights=True) for r in sample], [_point(r, weights=True) for r in best]


def front(conn: Connection, study_id: int) -> list[Point]:
    """The Pareto front of a two-objective study, by the first objective."""
    rows = conn.execute(
        sa.select(*_COLS)
        .where(T.c.study_id == study_id, T.c.front.is_(True))
        .order_by(T.c.value, T.c.number)
    ).all()
    return [_point(r) for r in rows]


def chosen(conn: Connection, row: StudyRow) -> int | None:
    """The trial a study hands out (``tuner.study.chosen_trial`` from the summaries): its best,
    or the front member with the smallest first objective."""
    if row.spec.get("objective", {}).get("kind") == "multi":
        return conn.scalar(
            sa.select(T.c.number)
            .where(T.c.study_id == row.id, T.c.front.is_(True))
            .order_by(T.c.value, T.c.number)
            .limit(1)
        )
    return row.best_trial


# -- studies counted before the summaries existed ------------------------------------------
def backfill(engine: Engine, storage: optuna.storages.BaseStorage) -> int:
    """Write the summaries of studies that have finished trials but none (made before this
    table existed); returns how many studies were filled. Runs once, at set-up."""
    with engine.connect() as conn:
        empty = conn.execute(
            sa.select(StudyRow.id, StudyRow.name).where(
                StudyRow.n_done > 0,
                ~sa.exists().where(T.c.study_id == StudyRow.id),
            )
        ).all()
    for sid, name in empty:
        try:
            oid = storage.get_study_id_from_name(name)
        except KeyError:
            continue
        trials = storage.get_all_trials(oid, deepcopy=False)
        _fill(engine, sid, trials)
    return len(empty)


def _fill(engine: Engine, study_id: int, trials: Iterable[FrozenTrial]) -> None:
    done = [t for t in trials if t.state.is_finished() and not t.user_attrs.get(st.LOST)]
    with engine.begin() as conn:
        for seq, t in enumerate(sorted(done, key=lambda t: t.number), start=1):
            record(
                conn,
                study_id,
                t.number,
                counted=counted_state(t.state, st.is_failure(t)),
                values=t.values,
                paper=st.is_paper(t),
                weights=weights_of(t.user_attrs),
                seq=seq,
            )
        _mark_improvements(conn, study_id)
        paper = conn.scalar(
            sa.select(T.c.number).where(T.c.study_id == study_id, T.c.paper.is_(True)).limit(1)
        )
        conn.execute(sa.update(StudyRow).where(StudyRow.id == study_id).values(paper_trial=paper))


def _mark_improvements(conn: Connection, study_id: int) -> None:
    """Single objective: mark the trials that improved on every earlier one (in number order:
    the order they were counted is no longer known)."""
    rows = conn.execute(
        sa.select(T.c.number, T.c.value, T.c.value2)
        .where(T.c.study_id == study_id, T.c.counted == "complete", T.c.value.is_not(None))
        .order_by(T.c.number)
    ).all()
    if any(r.value2 is not None for r in rows):
        return  # two objectives: ``record`` kept the front
    best = math.inf
    marks = []
    for r in rows:
        if r.value < best:
            best = r.value
            marks.append(r.number)
    if marks:
        conn.execute(
            sa.update(T)
            .where(T.c.study_id == study_id, T.c.number.in_(marks))
            .values(improved=True)
        )

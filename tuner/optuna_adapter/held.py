"""Batched writes: a running trial's parameters, attributes and checkpoints kept in memory
and written with its final state in one transaction (``batched.BatchedRDBStorage``).

Optuna writes every ``suggest_*``, ``set_user_attr`` and ``report`` in its own transaction,
and checks each new parameter's distribution against the study's with one more query: on
SQLite with WAL that is about 2.4 ms a write, and an sdre-tune trial makes some 27 of them
(18 weights, 5 to 6 attributes, its checkpoints), 50-60 ms per trial before anything else.
The statements are built once: building a statement costs SQLAlchemy more than running it
(``api.queue`` has the figures).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Container, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import sqlalchemy as sa
from optuna import distributions
from optuna.trial import FrozenTrial, TrialState

from tuner.optuna_adapter import models

TRIALS = cast("sa.Table", models.TrialModel.__table__)
STEP_VALUES = cast("sa.Table", models.TrialIntermediateValueModel.__table__)
OBJECTIVE = cast("sa.Table", models.TrialValueModel.__table__)


def _upsert_statements(table: sa.Table, key: str, columns: Sequence[str]) -> _Upsert:
    """The statements ``_upsert`` runs on a per-trial table keyed by ``key``."""
    return (
        sa.update(table)
        .where(table.c.trial_id == sa.bindparam("p_tid"), table.c[key] == sa.bindparam("p_key"))
        .values({c: sa.bindparam(f"p_{c}", type_=table.c[c].type) for c in columns}),
        sa.insert(table),
    )


_Upsert = tuple[sa.Update, sa.Insert]


def _upsert(
    conn: sa.Connection,
    update: sa.Update,
    insert: sa.Insert,
    trial_id: int,
    key: str,
    rows: dict[Any, dict[str, Any]],
    existing: Container[Any],
) -> None:
    """Write a trial's rows of one table: update those it has (by ``key``, ``existing``),
    insert the rest."""
    old = [
        {"p_tid": trial_id, "p_key": k, **{f"p_{c}": v for c, v in cols.items()}}
        for k, cols in rows.items()
        if k in existing
    ]
    new = [{"trial_id": trial_id, key: k, **cols} for k, cols in rows.items() if k not in existing]
    if old:
        conn.execute(update, old)
    if new:
        conn.execute(insert, new)


#: The guarded final state: it takes SQLite's writer lock (and the row's lock on PostgreSQL)
#: and says whether the trial is still running, in one statement.
FINISH = (
    sa.update(TRIALS)
    .where(TRIALS.c.trial_id == sa.bindparam("p_tid"), TRIALS.c.state == TrialState.RUNNING)
    .values(
        state=sa.bindparam("p_state", type_=TRIALS.c.state.type),
        datetime_complete=sa.bindparam("p_done", type_=TRIALS.c.datetime_complete.type),
    )
)
_PARAMS = sa.insert(models.TrialParamModel.__table__)
_USER_ATTRS = _upsert_statements(
    cast("sa.Table", models.TrialUserAttributeModel.__table__), "key", ("value_json",)
)
_SYSTEM_ATTRS = _upsert_statements(
    cast("sa.Table", models.TrialSystemAttributeModel.__table__), "key", ("value_json",)
)
_STEPS = _upsert_statements(STEP_VALUES, "step", ("intermediate_value", "intermediate_value_type"))
_VALUES = sa.insert(OBJECTIVE)


@dataclass
class Held:
    """The writes of one held trial, in the order they were made."""

    params: dict[str, tuple[float, distributions.BaseDistribution]] = field(default_factory=dict)
    user_attrs: dict[str, Any] = field(default_factory=dict)
    system_attrs: dict[str, Any] = field(default_factory=dict)
    intermediate: dict[int, float] = field(default_factory=dict)
    #: The trial as it was read when it was held (RUNNING, owned by this process).
    base: FrozenTrial | None = None
    #: The keys of its user and system attributes and its steps in the database when it was
    #: held (Optuna's ``Trial`` changes ``base``'s dicts in place as it writes).
    stored: tuple[frozenset[str], frozenset[str], frozenset[int]] = (
        frozenset(),
        frozenset(),
        frozenset(),
    )
    #: Run in the transaction that finishes the trial (``batched.BatchedRDBStorage.on_finish``).
    on_finish: Callable[[sa.Connection, TrialState], None] | None = None

    def merged(self, trial: FrozenTrial) -> FrozenTrial:
        """``trial`` with this trial's writes on top (new dicts, the values shared: they were
        copied when set, and nothing changes an attribute's value in place)."""
        out = copy.copy(trial)
        out.params = {
            **trial.params,
            **{n: d.to_external_repr(v) for n, (v, d) in self.params.items()},
        }
        out.distributions = {**trial.distributions, **{n: d for n, (_, d) in self.params.items()}}
        out.user_attrs = {**trial.user_attrs, **self.user_attrs}
        out.system_attrs = {**trial.system_attrs, **self.system_attrs}
        out.intermediate_values = {**trial.intermediate_values, **self.intermediate}
        return out


def write_held(
    conn: sa.Connection, trial_id: int, held: Held, values: Sequence[float] | None
) -> None:
    """A held trial's parameters, attributes, checkpoints and values, in the transaction that
    finishes it (``batched.BatchedRDBStorage.set_trial_state_values``)."""
    if held.params:
        conn.execute(
            _PARAMS,
            [
                {
                    "trial_id": trial_id,
                    "param_name": name,
                    "param_value": value,
                    "distribution_json": distributions.distribution_to_json(dist),
                }
                for name, (value, dist) in held.params.items()
            ],
        )
    # What the trial had before it was held (an enqueued trial's attributes) is
    # known from then: nothing else writes a held trial (the reaper's failing it
    # is caught by the guarded state change above).
    user, system, steps = held.stored
    for attrs, (update, insert), before in (
        (held.user_attrs, _USER_ATTRS, user),
        (held.system_attrs, _SYSTEM_ATTRS, system),
    ):
        if attrs:
            # Attributes set before the trial was held (an enqueued trial's) are
            # updated, the rest inserted.
            _upsert(
                conn,
                update,
                insert,
                trial_id,
                "key",
                {k: {"value_json": json.dumps(v)} for k, v in attrs.items()},
                before,
            )
    if held.intermediate:
        stored = models.TrialIntermediateValueModel.intermediate_value_to_stored_repr
        _upsert(
            conn,
            *_STEPS,
            trial_id,
            "step",
            {
                step: dict(
                    zip(
                        ("intermediate_value", "intermediate_value_type"),
                        stored(v),
                        strict=True,
                    )
                )
                for step, v in held.intermediate.items()
            },
            steps,
        )
    if values is not None:
        # Inserted: a running trial has none (Optuna writes values only with a
        # finished state, and the guarded change above saw it running).
        rows = []
        for objective, v in enumerate(values):
            value, kind = models.TrialValueModel.value_to_stored_repr(v)
            rows.append(
                {
                    "trial_id": trial_id,
                    "objective": objective,
                    "value": value,
                    "value_type": kind,
                }
            )
        conn.execute(_VALUES, rows)

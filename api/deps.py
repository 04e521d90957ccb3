"""What the routes depend on, as ``Annotated`` dependencies (FastAPI's template does the same).

A route names what it needs by type: ``Ctx`` (the app's context: settings, our engine,
Optuna's storage), ``Db`` (a session on our tables), ``Study`` (the study row of the path's
``study_id``, or a 404), and ``AUTH`` in its ``dependencies`` when it changes anything. The
helpers below read Optuna's side of a study for the routes, with the errors the handlers of
``api.errors`` turn into 404 and 409 answers.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated, Any

import optuna
from fastapi import Depends, Path, Query, Request
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException as StarletteHTTPException

from api.db import StudyRow
from api.errors import ConflictError, NotFoundError
from api.schemas import MAX_PAGE
from api.settings import Settings
from tuner import storage as st

#: Largest id or trial number a path accepts (beyond it, no row can exist: a 404).
MAX_ID = 2**62


@dataclass
class Context:
    """What the routes share: the settings, our engine, Optuna's (cached) storage."""

    settings: Settings
    engine: Engine
    storage: optuna.storages.BaseStorage
    optuna_ids: dict[str, int] = field(default_factory=dict)

    def optuna_id(self, name: str) -> int | None:
        """The Optuna study id of a study name (ids never change, so they are cached)."""
        if name not in self.optuna_ids:
            try:
                self.optuna_ids[name] = self.storage.get_study_id_from_name(name)
            except KeyError:
                return None
        return self.optuna_ids[name]

    def load_study(self, row: StudyRow) -> optuna.Study:
        """The Optuna study of a study row; 409 if it is gone."""
        try:
            return optuna.load_study(study_name=row.name, storage=self.storage)
        except KeyError:
            raise ConflictError(f"study {row.id} has no Optuna study (deleted?)") from None

    def study_attrs(self, row: StudyRow) -> dict[str, Any]:
        """The Optuna study's user attributes (its spec, conditions, certifications)."""
        oid = self.optuna_id(row.name)
        if oid is None:
            raise ConflictError(f"study {row.id} has no Optuna study (deleted?)")
        return self.storage.get_study_user_attrs(oid)

    def trial(self, row: StudyRow, number: int) -> FrozenTrial:
        """One trial of a study by number, without reading the whole study; 404 if none."""
        if not 0 <= number < MAX_ID:
            raise NotFoundError(f"study {row.id} has no trial {number}")
        try:
            return st.trial_by_number(self.storage, row.name, number)
        except KeyError:
            raise NotFoundError(f"study {row.id} has no trial {number}") from None

    def completed_trial(self, row: StudyRow, number: int) -> FrozenTrial:
        """``trial``, and a 409 unless it has completed."""
        ft = self.trial(row, number)
        if ft.state != TrialState.COMPLETE:
            raise ConflictError(f"trial {number} of study {row.id} is {ft.state.name.lower()}")
        return ft


def get_context(request: Request) -> Context:
    """The app's context (made once by ``create_app``)."""
    ctx: Context = request.app.state.ctx
    return ctx


Ctx = Annotated[Context, Depends(get_context)]


def get_session(ctx: Ctx) -> Iterator[Session]:
    """A session on our tables; rows stay usable after commit (responses are built after)."""
    with Session(ctx.engine, expire_on_commit=False) as s:
        yield s


Db = Annotated[Session, Depends(get_session)]


def get_study_row(s: Db, study_id: Annotated[int, Path()]) -> StudyRow:
    """The study of the path's ``study_id``; 404 if there is none."""
    row = s.get(StudyRow, study_id) if 1 <= study_id < MAX_ID else None
    if row is None:
        raise NotFoundError(f"no study with id {study_id}")
    return row


Study = Annotated[StudyRow, Depends(get_study_row)]


def require_token(request: Request, ctx: Ctx) -> None:
    """With a token configured, a mutating request must carry it as a bearer token."""
    token = ctx.settings.token
    if token is None:
        return
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not secrets.compare_digest(
        given.strip().encode(), token.encode()
    ):
        raise StarletteHTTPException(
            401,
            "missing or wrong token: send 'Authorization: Bearer <SDRE_TUNE_API_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )


#: For the ``dependencies`` of every mutating route.
AUTH = Depends(require_token)

Offset = Annotated[int, Query(ge=0, le=10**9, description="Items to skip.")]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE, description="Page size.")]
TrialQuery = Annotated[int | None, Query(ge=0, le=10**9, description="Trial number.")]

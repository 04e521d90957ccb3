"""Queue, list, show and cancel studies."""

from __future__ import annotations

from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Body, Query
from starlette.concurrency import run_in_threadpool

from api import queue
from api.db import STATES, StudyRow
from api.deps import AUTH, Ctx, Db, Limit, Offset, Study, loop_session
from api.errors import InputError
from api.responses import study_out
from api.schemas import StudyIn, StudyOut, StudyPage
from api.uploads import resolve_study
from tuner import storage as st

router = APIRouter(prefix="/studies", tags=["studies"])


@router.post("", status_code=201, response_model=StudyOut, dependencies=[AUTH])
def create_study(s: Db, ctx: Ctx, body: Annotated[StudyIn, Body()]) -> StudyOut:
    """Queue a tuning study; workers pick it up. The baseline gains (the paper's for its
    scenarios) run as trial 0. Missions and the vehicle may name uploads (``/missions``,
    ``/vehicles``) by hash or name."""
    spec = resolve_study(s, body)
    row = queue.submit(s, ctx.storage, spec)
    return study_out(row, ctx.optuna_id(row.name))


# ``async``: polled, bounded reads, run on the event loop ("Polled reads" in api/deps.py).
@router.get("", response_model=StudyPage)
async def list_studies(
    ctx: Ctx,
    offset: Offset = 0,
    limit: Limit = 50,
    state: Annotated[str | None, Query(pattern=r"^[a-z]{1,16}$")] = None,
) -> StudyPage:
    """Studies, newest first, with their progress and best value."""
    q = sa.select(StudyRow)
    cq = sa.select(sa.func.count()).select_from(StudyRow)
    if state is not None:
        if state not in STATES:
            raise InputError(f"state: unknown state {state!r} (known: {', '.join(STATES)})")
        q = q.where(StudyRow.state == state)
        cq = cq.where(StudyRow.state == state)
    with loop_session(ctx) as s:
        rows = s.scalars(q.order_by(StudyRow.id.desc()).offset(offset).limit(limit)).all()
        total = int(s.scalar(cq) or 0)
    return StudyPage(
        items=[study_out(r, ctx.optuna_id(r.name)) for r in rows],
        total=total,
        offset=offset,
        limit=limit,
    )


@router.get("/{study_id}", response_model=StudyOut)
async def get_study(row: Study, ctx: Ctx) -> StudyOut:
    """One study (an adversarial one with the conditions it has found)."""
    out = study_out(row, ctx.optuna_id(row.name))
    if (row.spec.get("conditions") or {}).get("adversarial") and out.optuna_study_id is not None:
        sid = out.optuna_study_id
        attrs = await run_in_threadpool(ctx.storage.get_study_user_attrs, sid)
        out.added_conditions = st.added_conditions_of(attrs)
    return out


@router.post("/{study_id}/cancel", response_model=StudyOut, dependencies=[AUTH])
def cancel_study(s: Db, ctx: Ctx, row: Study) -> StudyOut:
    """Cancel a queued or running study (running trials finish); 409 once it has ended."""
    queue.cancel(ctx.engine, row.id)
    fresh = s.get(StudyRow, row.id)  # ``row`` came detached (``api.deps.get_study_row``)
    assert fresh is not None  # a study is never deleted
    return study_out(fresh, ctx.optuna_id(fresh.name))

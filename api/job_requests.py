"""What the routes that queue a job share: submitting it for the request's token, and the
``202 Accepted`` answer with its ``Location`` (``api.jobs`` runs it)."""

from __future__ import annotations

from typing import Any

from fastapi import Request
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from api import jobs
from api.db import JobRow
from api.deps import Context
from api.responses import job_out
from api.schemas import JobOut, Problem

#: What a route that queues a job may answer besides its errors, for the OpenAPI document.
QUEUED: dict[int | str, dict[str, Any]] = {
    202: {"model": JobOut, "description": "Queued: poll the job at its Location."},
    429: {"model": Problem, "description": "Too many jobs: retry after Retry-After seconds."},
}


def accepted(row: JobRow) -> JSONResponse:
    """``202 Accepted`` with the job, and its URL in ``Location``."""
    out = job_out(row)
    return JSONResponse(out.model_dump(mode="json"), status_code=202, headers={"Location": out.url})


def submit(
    s: Session, ctx: Context, request: Request, kind: str, spec: dict[str, Any], total: int
) -> JobRow:
    """Queue a job for the request's bearer token (``QueueFullError``, a 429, past the
    bounds). Without a token configured every client is one owner: a bearer header the
    service does not check must not buy another share of the queue."""
    _, _, token = request.headers.get("authorization", "").partition(" ")
    owner = jobs.owner_of(token.strip() or None) if ctx.settings.token is not None else ""
    return jobs.submit(
        s,
        kind,
        spec,
        total,
        owner=owner,
        max_jobs=ctx.settings.max_jobs,
        max_per_owner=ctx.settings.max_jobs_per_token,
    )

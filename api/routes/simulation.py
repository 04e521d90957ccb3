"""Run given gains on a scenario: answered at once within the inline budget, else a job."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from api.db import JOB_SIMULATE
from api.deps import AUTH, Ctx, Db
from api.errors import InputError
from api.job_requests import QUEUED, accepted, submit
from api.job_work import resolve_run, run_scenario, simulate_run
from api.jobs import INLINE_MAX_STEPS
from api.schemas import SimulateIn

router = APIRouter(tags=["simulation"])


# A plain ``def`` (the thread pool): resolving and an inline run take milliseconds of CPU.
@router.post(
    "/simulate",
    dependencies=[AUTH],
    responses={200: {"content": {"application/json": {}}}, **QUEUED},
)
def simulate_route(s: Db, ctx: Ctx, request: Request, body: SimulateIn) -> JSONResponse:
    """Run given gains (default: the baseline, the paper's for its scenarios) on a named
    scenario or an uploaded mission, flown by a bundled or uploaded vehicle; summary and
    trajectory.

    Answered at once (200) when the run is within the inline budget (the fast engine, at
    most 6,000 steps: 60 s of the scenarios' 10 ms step) and an inline slot is free
    (``SDRE_TUNE_INLINE_RUNS``); otherwise, or with ``"job": true``, queued as a job (202,
    ``Location`` the job to poll; its result is this answer).
    """
    if (body.Q is None) != (body.R is None):
        raise InputError("give both Q and R, or neither for the baseline gains")
    if (body.scenario is None) == (body.mission is None):
        raise InputError("give scenario or mission (one of the two)")
    run = resolve_run(s, body)
    sc = run_scenario(run)  # a scenario that cannot be made is a 422 now, not a failed job
    inline = not body.job and body.engine == "fast" and sc.n_steps <= INLINE_MAX_STEPS
    if inline and ctx.take_inline():
        try:
            return JSONResponse(simulate_run(run, sc))
        finally:
            ctx.give_inline()
    return accepted(submit(s, ctx, request, JOB_SIMULATE, run, 1))

"""Jobs: follow, list and cancel the simulations and certifications the workers run, and
submit a certification of given gains (``api.jobs``)."""

from __future__ import annotations

from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import JSONResponse

from api import jobs
from api.db import JOB_CERTIFY, JOB_IDENTIFY, JOB_KINDS, STATES, JobRow
from api.deps import AUTH, MAX_ID, Ctx, Db, Limit, Offset, loop_session
from api.errors import InputError
from api.job_requests import QUEUED, accepted, submit
from api.job_work import candidate_json, resolve_run, run_scenario
from api.responses import job_out
from api.schemas import CertifyRunIn, IdentifyIn, JobOut, JobPage
from api.uploads import resolve_vehicle_ref
from tuner.candidate import CandidateError, candidate_of, group_names, with_defaults
from tuner.certify import CertifyError, check_spec, check_worst_case
from tuner.conditions import ConditionsSpec

router = APIRouter(tags=["jobs"])

JobId = Annotated[int, Path(ge=1, le=MAX_ID, description="The job's id.")]


@router.get("/jobs", response_model=JobPage)
async def list_jobs(
    ctx: Ctx,
    offset: Offset = 0,
    limit: Limit = 50,
    state: Annotated[str | None, Query(pattern=r"^[a-z]{1,16}$")] = None,
    kind: Annotated[str | None, Query(pattern=r"^[a-z]{1,16}$")] = None,
) -> JobPage:
    """Jobs, newest first, with their progress (not their results: GET the job)."""
    q = sa.select(JobRow)
    cq = sa.select(sa.func.count()).select_from(JobRow)
    if state is not None:
        if state not in STATES:
            raise InputError(f"state: unknown state {state!r} (known: {', '.join(STATES)})")
        q, cq = q.where(JobRow.state == state), cq.where(JobRow.state == state)
    if kind is not None:
        if kind not in JOB_KINDS:
            raise InputError(f"kind: unknown kind {kind!r} (known: {', '.join(JOB_KINDS)})")
        q, cq = q.where(JobRow.kind == kind), cq.where(JobRow.kind == kind)
    with loop_session(ctx) as s:
        rows = s.scalars(q.order_by(JobRow.id.desc()).offset(offset).limit(limit)).all()
        total = int(s.scalar(cq) or 0)
    return JobPage(
        items=[job_out(r, with_result=False) for r in rows], total=total, offset=offset, limit=limit
    )


@router.get("/jobs/{job_id}", response_model=JobOut)
async def get_job(ctx: Ctx, job_id: JobId) -> JobOut:
    """A job: its state and progress, and its result once completed."""
    with loop_session(ctx) as s:
        return job_out(jobs.get(s, job_id))


@router.post("/jobs/{job_id}/cancel", response_model=JobOut, dependencies=[AUTH])
def cancel_job(s: Db, ctx: Ctx, job_id: JobId) -> JobOut:
    """Cancel a queued or running job (409 once it has ended)."""
    jobs.cancel(ctx.engine, job_id)
    s.expire_all()
    return job_out(jobs.get(s, job_id))


@router.post("/certify", status_code=202, responses=QUEUED, dependencies=[AUTH])
def certify_gains(s: Db, ctx: Ctx, request: Request, body: CertifyRunIn) -> JSONResponse:
    """Certify given gains beside the scenario's baseline (the paper's for its scenarios)
    on held-out conditions, as a job the workers run in chunks; ``sdre-tune certify
    --server`` submits this and follows it."""
    if (body.scenario is None) == (body.mission is None):
        raise InputError("give scenario or mission (one of the two)")
    if body.label == "baseline":
        raise InputError("label: 'baseline' names the scenario's own gains; choose another")
    unknown = sorted(set(body.groups) - set(group_names()))
    if unknown:
        raise InputError(f"groups: unknown group {unknown[0]!r} (known: see /meta)")
    try:
        check_worst_case(body.worst_case)
        check_spec(body.spec)
        tuned = candidate_of({"Q": body.Q, "R": body.R, **body.groups}, "body")
    except (CertifyError, CandidateError) as exc:
        raise InputError(str(exc)) from None
    run = resolve_run(s, body.run_fields())
    sc = run_scenario(run)  # a scenario that cannot be made is a 422 now, not a failed job
    spec = {
        "source": {"run": run},
        "gains": {
            "baseline": candidate_json(with_defaults(sc.paper_gains, list(tuned.groups))),
            body.label: candidate_json(tuned),
        },
        "n": body.conditions,
        "seed": body.seed,
        "spec": body.spec,
        "worst_case": body.worst_case,
        "conditions": (body.conditions_spec or ConditionsSpec()).model_dump(mode="json"),
        "target": None,
    }
    return accepted(submit(s, ctx, request, JOB_CERTIFY, spec, body.conditions))


@router.post("/identify", status_code=202, responses=QUEUED, dependencies=[AUTH])
def identify(s: Db, ctx: Ctx, request: Request, body: IdentifyIn) -> JSONResponse:
    """Identify a vehicle from an uploaded log, as a job (``sdre-tune identify``'s fit). The
    log's format, the start vehicle, the parameters and each fitted axis's excitation are
    checked now (422, one line); a fit that cannot be made fails the job with its reason."""
    from sim_core.errors import ParameterFileError
    from sim_core.identification import check_excited, fit_names
    from sim_core.identify import IdentificationError
    from sim_core.idlog import actuators_of, check_box, check_wrench, parse_log
    from sim_core.vehicle import load_params, params_from_document

    vehicle = resolve_vehicle_ref(s, body.vehicle)
    try:
        names = fit_names(body.fit)
        log = parse_log(body.log, "log")
        actuators = body.actuators.model_dump() if body.actuators else None
        check_wrench(log, actuators_of(actuators))
        start = (
            load_params(vehicle)
            if isinstance(vehicle, str)
            else params_from_document(vehicle, body.vehicle)
        )
        check_box(log, start.thrusters is not None, start.name)
        cut_at = round(len(log.t) * (1.0 - body.hold_out))
        check_excited(log.part(slice(0, cut_at + 1)), names)
    except (IdentificationError, ParameterFileError) as exc:
        raise InputError(str(exc)) from None
    spec = {
        "log": body.log,
        "log_name": "uploaded log",
        "vehicle": vehicle,
        "names": list(names),
        "hold_out": body.hold_out,
        "name": body.name,
        "max_evaluations": body.max_evaluations,
        "actuators": actuators,
    }
    return accepted(submit(s, ctx, request, JOB_IDENTIFY, spec, 1))

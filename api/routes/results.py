"""A study's results: best gains, run history, trajectories and the YAML export."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import pydantic_core
from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import Connection, Engine
from starlette.concurrency import run_in_threadpool

from api import summaries
from api.db import JOB_CERTIFY, JOB_SIMULATE, StudyRow
from api.deps import AUTH, Context, Ctx, Db, Limit, Offset, Study, TrialQuery
from api.errors import ConflictError, InputError, NotFoundError
from api.job_requests import QUEUED, accepted, submit
from api.job_work import candidate_json, trial_runs
from api.jobs import INLINE_MAX_STEPS
from api.responses import best_out, finite, labels, study_out, trajectory_csv, trial_out
from api.schemas import (
    BestOut,
    CertifyIn,
    SampleInfo,
    StudyOut,
    SummaryOut,
    TrialOut,
    TrialPage,
)
from api.specs import spec_of
from tuner import storage as st
from tuner.candidate import with_defaults
from tuner.certify import CertifyError, check_spec, check_worst_case
from tuner.conditions import ConditionsSpec
from tuner.export import DEFAULT_NODE, FORMATS, ExportError, check_format, provenance_of, render
from tuner.optuna_adapter import trial_id

router = APIRouter(prefix="/studies/{study_id}", tags=["results"])


def choose_trial(
    ctx: Context, row: StudyRow, number: int | None, conn: Connection, engine: Engine | None
) -> FrozenTrial:
    """The trial ``best`` and ``export`` answer with: the one named (it must have completed),
    else the study's choice (``tuner.study.chosen_trial``, read from the summaries: the
    study's best, or the front member with the smallest tracking error); 409 while there is
    none. ``conn`` reads our tables, ``engine`` (or Optuna's own) the trial."""
    if number is None:
        number = summaries.chosen(conn, row)
        if number is None:
            raise ConflictError(f"study {row.id} has no completed trial yet")
    return ctx.completed_trial(row, number, engine)


def paper_trial(ctx: Context, row: StudyRow, engine: Engine | None = None) -> FrozenTrial | None:
    """The study's paper (baseline) trial once it has finished."""
    if row.paper_trial is None:
        return None
    try:
        return ctx.trial(row, row.paper_trial, engine)
    except NotFoundError:
        return None


# ``best``, ``export`` and ``summary`` run on the event loop too ("Polled reads" in
# api/deps.py): each is a few indexed reads and K, cached per gains. Left on the thread
# pool beside the loop's reads, they waited for the GIL and for the loop at each of their
# hops: at 100,012 trials under the 50 clients ``/best`` took 3.1 s p50 (12.7 ms alone).
@router.get("/best", response_model=BestOut)
async def best(row: Study, ctx: Ctx, trial: TrialQuery = None) -> BestOut:
    """The best gains (or, multi-objective, a Pareto trial), their metrics and K.

    Reads the chosen trial, the paper's trial and the front from the service's summaries:
    as fast at 100,000 trials as at 100."""
    with ctx.reads.connect() as conn:
        ft = choose_trial(ctx, row, trial, conn, ctx.reads)
        front = None
        if row.spec.get("objective", {}).get("kind") == "multi":
            front = [(p.number, p.values or []) for p in summaries.front(conn, row.id)]
    cert = ctx.study_attrs(row, ctx.reads).get(st.certification_key(ft.number))
    paper = paper_trial(ctx, row, ctx.reads)
    return best_out(row, ft, front=front, paper=paper, certification=cert)


#: The summary's defaults: a request within them runs on the event loop; a larger one
#: (up to 20,000 points) on the thread pool, so that one client cannot hold the loop.
_SUMMARY_DEFAULTS = (2000, 300, 50)

#: New trials in an answer from which a running study's aged answer is remade in a thread
#: while the kept one is served (``api.deps.Summaries.refresh``); below it a make is a few
#: ms on the loop (a first load at 1,046 trials: 5-10 ms), cheaper than a thread's hop.
REFRESH_FROM = 5000


@router.get("/summary", response_model=SummaryOut)
async def summary(
    request: Request,
    row: Study,
    ctx: Ctx,
    since: Annotated[
        int, Query(ge=0, le=2**31 - 1, description="The `seq` of the client's last summary.")
    ] = 0,
    points: Annotated[
        int, Query(ge=10, le=20_000, description="Bound on the history's sample.")
    ] = _SUMMARY_DEFAULTS[0],
    lines: Annotated[
        int, Query(ge=10, le=5000, description="Bound on the parallel coordinates' sample.")
    ] = _SUMMARY_DEFAULTS[1],
    top: Annotated[
        int, Query(ge=0, le=500, description="Best trials sent with weights.")
    ] = _SUMMARY_DEFAULTS[2],
) -> Response:
    """What the study page draws: a bounded, incremental sample of the finished trials
    (every improvement and the paper's trial always in it), the best trials with their
    weights, the Pareto front, and the counts. Never reads the trials themselves.

    An answer is kept, serialized, until the study changes (``api.deps.Summaries``): every
    page opened on a study asks for the first load (62 ms of CPU at 100,012 trials), and
    every page that has caught up polls with the same ``since``."""
    study = study_out(row, ctx.optuna_id(row.name))
    key = (row.id, row.paper_trial, since, points, lines, top)
    # Kept while the study's own view (counts, best, state, times) is the same: the
    # summaries change in the transaction that counts a trial, and so with ``n_done``
    # (or in ``init_db``'s backfill at a start, which also sets ``paper_trial``).
    kept = ctx.summaries.get(key, study)
    if kept is None:
        args = (row, study, since, points, lines, top)
        empty = row.n_done <= since
        small = all(a <= b for a, b in zip((points, lines, top), _SUMMARY_DEFAULTS, strict=True))
        # A large running study's answer that has aged: served once more, its successor
        # made in a thread (``Summaries.refresh``), so no request waits on the loop for it.
        if row.n_done - since >= REFRESH_FROM:
            kept = ctx.summaries.stale(key, study)
            if kept is not None:
                ctx.summaries.refresh(
                    key, study, lambda: _summary_in_thread(ctx, *args), empty=empty
                )
        if kept is None:
            if small:
                with ctx.reads.connect() as conn:
                    out = _summary(conn, *args)
            else:
                out = await run_in_threadpool(_summary_in_thread, ctx, *args)
            kept = ctx.summaries.put(key, study, out, empty=empty)
    body, gz = kept
    if gz is not None and "gzip" in request.headers.get("accept-encoding", ""):
        return Response(
            gz,
            media_type="application/json",
            headers={"Content-Encoding": "gzip", "Vary": "Accept-Encoding"},
        )
    return Response(body, media_type="application/json", headers={"Vary": "Accept-Encoding"})


def _summary_in_thread(ctx: Context, *args: Any) -> bytes:
    with ctx.engine.connect() as conn:
        return _summary(conn, *args)


def _summary(
    conn: Connection,
    row: StudyRow,
    study: StudyOut,
    since: int,
    points: int,
    lines: int,
    top: int,
) -> bytes:
    """The summary's JSON body (``SummaryOut``)."""
    n = row.n_done
    lh = summaries.sample_level(n, points)
    ll = summaries.sample_level(n, lines)
    hist = summaries.history(conn, row, since=since, lvl=lh)
    sample, best_lines = summaries.lines(conn, row, since=since, lvl=ll, top=top)
    multi = row.spec.get("objective", {}).get("kind") == "multi"
    front = summaries.front(conn, row.id) if multi else None
    chosen = summaries.chosen(conn, row)

    def info(lvl: int) -> SampleInfo:
        return SampleInfo(level=lvl, stride=2**lvl, population=n, sampled=lvl > 0)

    # The small parts through the model (validated), the points as plain fields: the body
    # is what ``SummaryOut.model_dump_json()`` gives (tests/api/test_summaries.py checks).
    head = SummaryOut(
        study=study,
        since=since,
        seq=row.n_done,
        best_trial=chosen,
        paper_trial=row.paper_trial,
        history=[],
        history_sample=info(lh),
        lines=[],
        lines_sample=info(ll),
        top=[],
        front=None if front is None else [],
    ).model_dump(mode="json")
    head["history"] = [p.as_field() for p in hist]
    head["lines"] = [p.as_field(with_weights=True) for p in sample]
    head["top"] = [p.as_field(with_weights=True) for p in best_lines]
    if front is not None:
        head["front"] = [p.as_field() for p in front]
    # Non-finite values as null, as the models serialize them (ser_json_inf_nan).
    return pydantic_core.to_json(head, inf_nan_mode="null")


# ``async``: a polled, bounded read, run on the event loop ("Polled reads" in api/deps.py).
@router.get("/trials", response_model=TrialPage)
async def trials(row: Study, ctx: Ctx, offset: Offset = 0, limit: Limit = 100) -> TrialPage:
    """The run history: every trial's weights, values, metrics, state, duration, failure.

    Reads only the page's trials (a page of a 100,000-trial study costs what a page of a
    small one does)."""
    try:
        heads = st.page_heads(
            ctx.storage, row.name, offset, limit, ctx.optuna_id(row.name), ctx.reads
        )
        if heads is None:
            page, total = st.trials_page(ctx.storage, row.name, offset, limit)
            items = [trial_out(t) for t in page]
        else:
            rows, total = heads
            items = _page_items(ctx, rows)
    except KeyError:
        raise ConflictError(f"study {row.id} has no Optuna study (deleted?)") from None
    return TrialPage(
        items=items,
        total=total,
        offset=offset,
        limit=limit,
        **labels(row.spec),
    )


def _page_items(ctx: Context, rows: list[tuple[int, TrialState]]) -> list[TrialOut]:
    """A page's trials: the finished ones the context has seen from its cache, the others
    read (and kept if they are finished by the time they are read)."""
    kept: dict[int, TrialOut] = {}
    for tid, state in rows:
        seen = ctx.finished_trials.get(tid) if state.is_finished() else None
        if seen is not None:
            kept[tid] = seen
    for t in st.page_trials(ctx.storage, [tid for tid, _ in rows if tid not in kept], ctx.reads):
        tid = trial_id(t)
        kept[tid] = trial_out(t)
        if t.state.is_finished():
            ctx.finished_trials.put(tid, kept[tid])
    return [kept[tid] for tid, _ in rows if tid in kept]


@router.get("/trials/{number}", response_model=TrialOut)
async def one_trial(row: Study, ctx: Ctx, number: int) -> TrialOut:
    """One trial."""
    return trial_out(ctx.trial(row, number, ctx.reads))


# A plain ``def``: FastAPI runs it on its thread pool, so its database reads and (for a trial
# without a stored run) its simulation never hold up the event loop and the other requests.
@router.get(
    "/trials/{number}/trajectory",
    responses={200: {"content": {"application/json": {}, "text/csv": {}}}, **QUEUED},
)
def trajectory(
    row: Study,
    ctx: Ctx,
    s: Db,
    request: Request,
    number: int,
    format: Annotated[str, Query(pattern=r"^(json|csv)$")] = "json",
    scenario: Annotated[str | None, Query(pattern=r"^[a-z0-9-]{1,40}$")] = None,
) -> Response:
    """The trial's run, sampled at 2 Hz: eta, its reference and tau per scenario.

    Stored for each new best trial; any other trial's is simulated: here within the inline
    budget (the study's scenarios at most 6,000 steps in all, an inline slot free), else as
    a job (202, ``Location``; its result is this answer's JSON, every scenario).
    """
    ft = ctx.trial(row, number)
    if st.Q not in ft.user_attrs:
        raise ConflictError(f"trial {number} has no weights yet")
    names = list(row.spec["scenarios"])
    if scenario is not None and scenario not in names:
        raise NotFoundError(
            f"study {row.id} has no scenario {scenario!r} (it has {', '.join(names)})"
        )
    stored: dict[str, Any] | None = ft.user_attrs.get(st.TRAJECTORY)
    if stored is None:
        cand = st.trial_candidate(ft)
        steps = sum(sc.n_steps for sc in spec_of(row.spec).build_scenarios())
        if not (steps <= INLINE_MAX_STEPS and ctx.take_inline()):
            run = {"study_spec": row.spec, "candidate": candidate_json(cand)}
            job = {"trial_run": {**run, "study": row.id, "trial": number}}
            return accepted(submit(s, ctx, request, JOB_SIMULATE, job, 1))
        try:
            stored = trial_runs(row.spec, cand)
        finally:
            ctx.give_inline()
    data = {k: v for k, v in stored.items() if scenario is None or k == scenario}
    if format == "csv":
        return PlainTextResponse(trajectory_csv(data), media_type="text/csv")
    return JSONResponse(finite({"study": row.id, "trial": number, "scenarios": data}))


ExportFormat = Annotated[
    Literal["yaml", "ros2", "json"],
    Query(
        description="yaml: the gains file `simulate --gains` reads; ros2: a ROS 2 parameters "
        "file (`<node>: ros__parameters:`); json: the yaml file's content as JSON."
    ),
]
NodeName = Annotated[
    str,
    Query(
        max_length=200,
        description=f"The ROS 2 node the ros2 file configures (default {DEFAULT_NODE}).",
    ),
]
_EXPORT_CONTENT: dict[int | str, dict[str, Any]] = {
    200: {"content": {t: {} for t, _ in FORMATS.values()}}
}


@router.get("/export", responses=_EXPORT_CONTENT)
async def export_as(
    row: Study,
    ctx: Ctx,
    trial: TrialQuery = None,
    format: ExportFormat = "yaml",
    node: NodeName = DEFAULT_NODE,
) -> Response:
    """The tuned gains (default: the best trial's) with their provenance, as a file in
    ``format`` (see ``tuner.export``). On the event loop, as ``best`` (see there)."""
    try:
        check_format(format, node)
    except ExportError as exc:
        raise InputError(str(exc)) from None
    with ctx.reads.connect() as conn:
        ft = choose_trial(ctx, row, trial, conn, ctx.reads)
    attrs = ctx.study_attrs(row, ctx.reads)
    prov = provenance_of(row.name, row.spec, attrs, ft, paper_trial(ctx, row, ctx.reads))
    text = render(st.trial_candidate(ft), prov, format, node)
    media, suffix = FORMATS[format]
    return Response(
        text,
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{row.name}{suffix}"'},
    )


@router.get("/export.yaml", responses={200: {"content": {"application/yaml": {}}}})
async def export(row: Study, ctx: Ctx, trial: TrialQuery = None) -> Response:
    """The tuned gains as the YAML gains file (``sdre-tune simulate --gains FILE``): ``/export``
    with ``format=yaml``, kept for the clients written before it."""
    return await export_as(row, ctx, trial, "yaml", DEFAULT_NODE)


@router.post("/trials/{number}/certify", status_code=202, dependencies=[AUTH], responses=QUEUED)
def certify_trial(
    row: Study, ctx: Ctx, s: Db, request: Request, number: int, body: CertifyIn
) -> JSONResponse:
    """Certify a completed trial's gains beside the paper's on held-out conditions of the
    study's first scenario, as a job the workers run in chunks of conditions (202: poll the
    job at ``Location``); its report is stored with the trial (``.../certification``, the
    study page, ``/best`` and the export read it)."""
    ft = ctx.completed_trial(row, number)
    spec = spec_of(row.spec)
    held_out = body.seed if body.seed is not None else (spec.seed or 0) + 1
    if spec.conditions is not None and spec.seed is not None and held_out == spec.seed:
        raise InputError(f"seed {held_out} is the study's own: held-out conditions need another")
    try:
        check_worst_case(body.worst_case)
        check_spec(body.spec)
    except CertifyError as exc:
        raise InputError(str(exc)) from None
    job = {
        "source": {"study_spec": row.spec},
        "gains": {
            "paper": candidate_json(
                with_defaults(spec.build_scenarios()[0].paper_gains, spec.groups)
            ),
            f"trial {number}": candidate_json(st.trial_candidate(ft)),
        },
        "n": body.conditions,
        "seed": held_out,
        "spec": body.spec,
        "worst_case": body.worst_case,
        "conditions": (spec.conditions or ConditionsSpec()).model_dump(mode="json"),
        "target": {"study": row.id, "name": row.name, "trial": number},
    }
    return accepted(submit(s, ctx, request, JOB_CERTIFY, job, body.conditions))


@router.get(
    "/trials/{number}/certification", responses={200: {"content": {"application/json": {}}}}
)
def certification(row: Study, ctx: Ctx, number: int) -> JSONResponse:
    """The trial's stored certification; 404 until it has one."""
    ctx.trial(row, number)  # 404 for a trial that does not exist
    sid = ctx.storage.get_study_id_from_name(row.name)
    cert = ctx.storage.get_study_user_attrs(sid).get(st.certification_key(number))
    if cert is None:
        raise NotFoundError(f"trial {number} of study {row.id} has no certification yet")
    return JSONResponse(finite({"study": row.id, "trial": number, **cert}))

"""The REST API (FastAPI) under ``/api/v1``; OpenAPI docs at ``/docs``.

The API never runs a tuning trial itself: ``POST /studies`` validates the study, creates its
Optuna study and queues it; worker processes do the work. It reads run histories straight
from Optuna's storage on the same database, and the queue's counters from our tables.

Errors are JSON ``{"detail": "one line", ...}`` with a 4xx code; an unexpected error is a
500 with a generic message (logged, never a traceback in the response).
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import logging
import math
import os
import secrets
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
import optuna
import sqlalchemy as sa
from fastapi import Body, Depends, FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import Engine
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api import queue
from api.db import (
    DEFAULT_DB,
    STATES,
    StudyRow,
    WorkerRow,
    check_url,
    engine_kwargs,
    init_db,
    utcnow,
)
from api.schemas import (
    MAX_PAGE,
    MAX_SIMULATE_DURATION,
    BestOut,
    Health,
    Meta,
    Problem,
    SimulateIn,
    StudyOut,
    StudyPage,
    TrialOut,
    TrialPage,
)
from sim_core import (
    Gains,
    ModelInputError,
    SDREController,
    Vehicle,
    get_scenario,
    scenario_names,
    simulate,
)
from sim_core.errors import RiccatiError
from tuner.export import _VERSION, export_yaml
from tuner.objective import downsample
from tuner.samplers import sampler_names
from tuner.study import MAX_TRIALS, StudySpec, TunerError, best_of, trial_gains

log = logging.getLogger("sdre_tune.api")

#: Largest request body accepted, bytes (a study spec is well under 10 KiB).
MAX_BODY = 256 * 1024

PREFIX = "/api/v1"


class ApiError(Exception):
    """An error the client caused: status code and a one-line message."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


def _finite(obj: Any) -> Any:
    """Replace NaN and infinities by None, recursively (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


class BodyLimit:
    """ASGI middleware: refuse bodies over ``MAX_BODY`` with a 413, chunked ones included."""

    def __init__(self, app: ASGIApp, limit: int = MAX_BODY) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    too_big = int(v) > self.limit
                except ValueError:
                    too_big = False
                if too_big:
                    await self._reject(scope, receive, send)
                    return
        # Read the (small) body up front, so a chunked body over the limit is refused before
        # any route sees it; then replay it to the app.
        chunks: list[bytes] = []
        seen = 0
        more = True
        while more:
            msg = await receive()
            if msg["type"] != "http.request":
                break
            chunk = msg.get("body", b"")
            seen += len(chunk)
            if seen > self.limit:
                await self._reject(scope, receive, send)
                return
            chunks.append(chunk)
            more = msg.get("more_body", False)
        body = b"".join(chunks)
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _reject(self, scope: Scope, receive: Receive, send: Send) -> None:
        resp = JSONResponse(
            {"detail": f"request body larger than {self.limit} bytes"}, status_code=413
        )
        await resp(scope, receive, send)


@dataclass
class Context:
    """What the routes share: our engine, Optuna's storage, the token."""

    url: str
    engine: Engine
    storage: optuna.storages.BaseStorage
    token: str | None
    lease: float
    optuna_ids: dict[str, int] = field(default_factory=dict)

    def optuna_id(self, name: str) -> int | None:
        """The Optuna study id of a study name (ids never change, so they are cached)."""
        if name not in self.optuna_ids:
            try:
                self.optuna_ids[name] = self.storage.get_study_id_from_name(name)
            except KeyError:
                return None
        return self.optuna_ids[name]


def create_app(
    db_url: str | None = None, *, token: str | None = None, dashboard: bool = True
) -> FastAPI:
    """The FastAPI application on ``db_url`` (default: ``SDRE_TUNE_DB`` or ``DEFAULT_DB``).

    ``token`` (default: ``SDRE_TUNE_API_TOKEN``) protects every mutating request;
    ``dashboard`` serves the web pages and optuna-dashboard beside the API.
    """
    from api.worker import lease_from_env

    url = check_url(db_url or os.environ.get("SDRE_TUNE_DB") or DEFAULT_DB)
    if token is None:
        token = os.environ.get("SDRE_TUNE_API_TOKEN") or None
    engine = init_db(url)
    ctx = Context(
        url=url,
        engine=engine,
        # One cached storage for the process: Optuna's cache keeps finished trials (which
        # never change) between requests, so a page of a long study does not re-read it all.
        storage=optuna.storages.get_storage(
            optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs(url))
        ),
        token=token,
        lease=lease_from_env(),
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        engine.dispose()

    app = FastAPI(
        title="sdre-tune",
        version=_VERSION,
        description=(
            "Tuning service for the SDRE controller of the Proteo ROV: queue studies that "
            "search the diagonal Q/R weights, follow them, and take the tuned gains home."
        ),
        lifespan=lifespan,
        responses={
            400: {"model": Problem},
            401: {"model": Problem},
            404: {"model": Problem},
            409: {"model": Problem},
            413: {"model": Problem},
            422: {"model": Problem},
        },
    )
    app.state.ctx = ctx
    _install_error_handlers(app)
    _install_routes(app, ctx)
    if dashboard:
        from api import web

        web.install(app, ctx.storage, ctx.token)
    app.add_middleware(BodyLimit)  # outermost: every path, optuna-dashboard's too
    return app


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(_r: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"detail": exc.detail}, status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_r: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_r: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {
                "loc": [str(p) for p in e.get("loc", ())],
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
            for e in exc.errors()
        ]
        one = "; ".join(
            f"{'.'.join(x for x in e['loc'] if x != 'body') or 'body'}: {e['msg']}" for e in errors
        )
        return JSONResponse({"detail": one or "invalid request", "errors": errors}, 422)

    @app.exception_handler(OperationalError)
    @app.exception_handler(optuna.exceptions.StorageInternalError)
    async def _db_down(_r: Request, exc: Exception) -> JSONResponse:
        log.warning("database unavailable: %s", str(exc).splitlines()[0])
        return JSONResponse({"detail": "database unavailable; retry shortly"}, 503)

    @app.exception_handler(Exception)
    async def _internal(_r: Request, exc: Exception) -> JSONResponse:
        log.exception("internal error")
        return JSONResponse({"detail": f"internal error ({type(exc).__name__})"}, 500)


def _session(request: Request) -> Iterator[Session]:
    with Session(request.app.state.ctx.engine, expire_on_commit=False) as s:
        yield s


def _require_token(request: Request) -> None:
    """With ``SDRE_TUNE_API_TOKEN`` set, a mutating request must carry it as a bearer token."""
    token: str | None = request.app.state.ctx.token
    if token is None:
        return
    auth = request.headers.get("authorization", "")
    scheme, _, given = auth.partition(" ")
    if scheme.lower() != "bearer" or not secrets.compare_digest(
        given.strip().encode(), token.encode()
    ):
        raise StarletteHTTPException(
            401,
            "missing or wrong token: send 'Authorization: Bearer <SDRE_TUNE_API_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )


# Module-level aliases: FastAPI resolves the (string) annotations in this module's globals.
Db = Annotated[Session, Depends(_session)]
Offset = Annotated[int, Query(ge=0, le=10**9, description="Items to skip.")]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE, description="Page size.")]
TrialQuery = Annotated[int | None, Query(ge=0, le=10**9, description="Trial number.")]
Auth = Depends(_require_token)


def _install_routes(app: FastAPI, ctx: Context) -> None:
    def get_row(s: Session, study_id: int) -> StudyRow:
        if not 1 <= study_id < 2**62:
            raise ApiError(404, f"no study with id {study_id}")
        row = s.get(StudyRow, study_id)
        if row is None:
            raise ApiError(404, f"no study with id {study_id}")
        return row

    def load(row: StudyRow) -> optuna.Study:
        try:
            return optuna.load_study(study_name=row.name, storage=ctx.storage)
        except KeyError:
            raise ApiError(409, f"study {row.id} has no Optuna study (deleted?)") from None

    @app.get(f"{PREFIX}/healthz", response_model=Health, tags=["service"])
    @app.get("/healthz", response_model=Health, tags=["service"], include_in_schema=False)
    def healthz(s: Db) -> Health:
        """Liveness and a summary: database kind, live workers, studies per state."""
        cutoff = utcnow() - dt.timedelta(seconds=2 * ctx.lease)
        workers = s.scalar(
            sa.select(sa.func.count()).select_from(WorkerRow).where(WorkerRow.heartbeat_at > cutoff)
        )
        counts = dict(
            s.execute(sa.select(StudyRow.state, sa.func.count()).group_by(StudyRow.state)).all()
        )
        return Health(
            status="ok",
            database=ctx.engine.dialect.name,
            version=_VERSION,
            workers=int(workers or 0),
            studies={st: int(counts.get(st, 0)) for st in STATES},
        )

    @app.get(f"{PREFIX}/meta", response_model=Meta, tags=["service"])
    def meta() -> Meta:
        """What a study can name: scenarios (with descriptions), samplers, objectives."""
        return Meta(
            scenarios=[
                {"name": n, "description": get_scenario(n).description} for n in scenario_names()
            ],
            samplers=list(sampler_names()),
            objectives=["scalar", "multi"],
            pruners=["median", "halving", "none"],
            token_required=ctx.token is not None,
            max_trials=MAX_TRIALS,
        )

    @app.post(
        f"{PREFIX}/studies",
        status_code=201,
        response_model=StudyOut,
        dependencies=[Auth],
        tags=["studies"],
    )
    def create_study(s: Db, spec: Annotated[StudySpec, Body()]) -> StudyOut:
        """Queue a tuning study; workers pick it up. The paper's gains run as trial 0."""
        try:
            row = queue.submit(s, ctx.storage, spec)
        except TunerError as exc:
            raise ApiError(422, str(exc)) from None
        except queue.ConflictError as exc:
            raise ApiError(409, str(exc)) from None
        return study_out(row)

    @app.get(f"{PREFIX}/studies", response_model=StudyPage, tags=["studies"])
    def list_studies(
        s: Db,
        offset: Offset = 0,
        limit: Limit = 50,
        state: Annotated[str | None, Query(pattern=r"^[a-z]{1,16}$")] = None,
    ) -> StudyPage:
        """Studies, newest first, with their progress and best value."""
        q = sa.select(StudyRow)
        cq = sa.select(sa.func.count()).select_from(StudyRow)
        if state is not None:
            if state not in STATES:
                raise ApiError(422, f"state: unknown state {state!r} (known: {', '.join(STATES)})")
            q = q.where(StudyRow.state == state)
            cq = cq.where(StudyRow.state == state)
        rows = s.scalars(q.order_by(StudyRow.id.desc()).offset(offset).limit(limit)).all()
        return StudyPage(
            items=[study_out(r) for r in rows],
            total=int(s.scalar(cq) or 0),
            offset=offset,
            limit=limit,
        )

    @app.get(f"{PREFIX}/studies/{{study_id}}", response_model=StudyOut, tags=["studies"])
    def get_study(s: Db, study_id: int) -> StudyOut:
        """One study."""
        return study_out(get_row(s, study_id))

    @app.post(
        f"{PREFIX}/studies/{{study_id}}/cancel",
        response_model=StudyOut,
        dependencies=[Auth],
        tags=["studies"],
    )
    def cancel_study(s: Db, study_id: int) -> StudyOut:
        """Cancel a queued or running study (running trials finish); 409 once it has ended."""
        get_row(s, study_id)
        try:
            queue.cancel(ctx.engine, study_id)
        except queue.ConflictError as exc:
            raise ApiError(409, str(exc)) from None
        s.expire_all()
        return study_out(get_row(s, study_id))

    @app.get(f"{PREFIX}/studies/{{study_id}}/best", response_model=BestOut, tags=["results"])
    def best(s: Db, study_id: int, trial: TrialQuery = None) -> BestOut:
        """The best gains (or, multi-objective, a Pareto trial), their metrics and K."""
        row = get_row(s, study_id)
        study = load(row)
        front = _front(study)
        if trial is not None:
            ft = _trial(study, row, trial)
            if ft.state != TrialState.COMPLETE:
                raise ApiError(409, f"trial {trial} of study {row.id} is {ft.state.name.lower()}")
        elif not front:
            raise ApiError(409, f"study {row.id} has no completed trial yet")
        else:
            ft = min(front, key=lambda t: t.values[0])
        return _best_out(row, study, ft, front)

    @app.get(f"{PREFIX}/studies/{{study_id}}/trials", response_model=TrialPage, tags=["results"])
    def trials(s: Db, study_id: int, offset: Offset = 0, limit: Limit = 100) -> TrialPage:
        """The run history: every trial's weights, values, metrics, state, duration, failure."""
        row = get_row(s, study_id)
        study = load(row)
        all_trials = study.get_trials(deepcopy=False)
        page = all_trials[offset : offset + limit]
        return TrialPage(
            items=[trial_out(t) for t in page], total=len(all_trials), offset=offset, limit=limit
        )

    @app.get(
        f"{PREFIX}/studies/{{study_id}}/trials/{{number}}",
        response_model=TrialOut,
        tags=["results"],
    )
    def one_trial(s: Db, study_id: int, number: int) -> TrialOut:
        """One trial."""
        row = get_row(s, study_id)
        return trial_out(_trial(load(row), row, number))

    @app.get(
        f"{PREFIX}/studies/{{study_id}}/trials/{{number}}/trajectory",
        tags=["results"],
        responses={200: {"content": {"application/json": {}, "text/csv": {}}}},
    )
    async def trajectory(
        study_id: int,
        number: int,
        format: Annotated[str, Query(pattern=r"^(json|csv)$")] = "json",
        scenario: Annotated[str | None, Query(pattern=r"^[a-z0-9-]{1,40}$")] = None,
    ) -> Response:
        """The trial's run, sampled at 2 Hz: eta, its reference and tau per scenario.

        Stored for each new best trial; any other trial is simulated on request.
        """
        with Session(ctx.engine) as s:
            row = get_row(s, study_id)
        study = load(row)
        ft = _trial(study, row, number)
        if "Q" not in ft.user_attrs:
            raise ApiError(409, f"trial {number} has no weights yet")
        spec = row.spec
        names = list(spec["scenarios"])
        if scenario is not None and scenario not in names:
            raise ApiError(
                404, f"study {row.id} has no scenario {scenario!r} (it has {', '.join(names)})"
            )
        stored: dict[str, Any] | None = ft.user_attrs.get("trajectory")
        if stored is None:
            stored = await run_in_threadpool(_simulate_trial, spec, ft)
        data = {k: v for k, v in stored.items() if scenario is None or k == scenario}
        if format == "csv":
            return PlainTextResponse(_csv(data), media_type="text/csv")
        return JSONResponse(
            _finite({"study": row.id, "trial": number, "scenarios": data}),
        )

    @app.get(
        f"{PREFIX}/studies/{{study_id}}/export.yaml",
        tags=["results"],
        responses={200: {"content": {"application/yaml": {}}}},
    )
    def export(s: Db, study_id: int, trial: TrialQuery = None) -> Response:
        """The tuned gains as the YAML gains file (``sdre-tune simulate --gains FILE``)."""
        row = get_row(s, study_id)
        study = load(row)
        ft: FrozenTrial | None = None
        if trial is not None:
            ft = _trial(study, row, trial)
            if ft.state != TrialState.COMPLETE:
                raise ApiError(409, f"trial {trial} of study {row.id} is {ft.state.name.lower()}")
        elif len(study.directions) > 1:
            front = _front(study)
            if not front:
                raise ApiError(409, f"study {row.id} has no completed trial yet")
            ft = min(front, key=lambda t: t.values[0])
        try:
            text = export_yaml(study, ft)
        except ValueError as exc:
            raise ApiError(409, str(exc)) from None
        return Response(
            text,
            media_type="application/yaml",
            headers={"Content-Disposition": f'attachment; filename="{row.name}.yaml"'},
        )

    @app.post(f"{PREFIX}/simulate", dependencies=[Auth], tags=["simulation"])
    async def simulate_route(body: SimulateIn) -> JSONResponse:
        """Run given gains (default: the paper's) on a scenario; summary and 2 Hz trajectory."""
        if (body.Q is None) != (body.R is None):
            raise ApiError(422, "give both Q and R, or neither for the paper's gains")
        return JSONResponse(_finite(await run_in_threadpool(_simulate_body, body)))

    def study_out(row: StudyRow) -> StudyOut:
        spec = row.spec
        now = utcnow()
        elapsed = None
        if row.started_at is not None:
            elapsed = ((row.finished_at or now) - row.started_at).total_seconds()
        eta = None
        if row.state == "running" and elapsed and row.n_done > 0:
            eta = elapsed / row.n_done * max(0, row.n_trials - row.n_done)
        improvement = None
        if row.best_value and row.paper_value is not None and row.best_value > 0:
            improvement = row.paper_value / row.best_value
        return StudyOut(
            id=row.id,
            name=row.name,
            state=row.state,  # type: ignore[arg-type]
            sampler=spec.get("sampler", "?"),
            scenarios=list(spec.get("scenarios", [])),
            objective=spec.get("objective", {}).get("kind", "scalar"),
            seed=spec.get("seed"),
            n_trials=row.n_trials,
            n_done=row.n_done,
            n_complete=row.n_complete,
            n_pruned=row.n_pruned,
            n_failed=row.n_failed,
            n_lost=row.n_lost,
            n_running=max(0, row.n_claimed - row.n_done),
            best_value=row.best_value,
            best_trial=row.best_trial,
            paper_value=row.paper_value,
            improvement=improvement,
            error=row.error,
            created_at=row.created_at,
            started_at=row.started_at,
            finished_at=row.finished_at,
            elapsed_s=elapsed,
            eta_s=eta,
            spec=spec,
            optuna_study_id=ctx.optuna_id(row.name),
        )


def _front(study: optuna.Study) -> list[FrozenTrial]:
    return best_of(study)


def _trial(study: optuna.Study, row: StudyRow, number: int) -> FrozenTrial:
    """One trial by number, without reading the whole study."""
    if not 0 <= number < 2**62:
        raise ApiError(404, f"study {row.id} has no trial {number}")
    storage = study._storage  # the study's own (cached) storage
    try:
        sid = storage.get_study_id_from_name(study.study_name)
        tid = storage.get_trial_id_from_study_id_trial_number(sid, number)
        return storage.get_trial(tid)
    except KeyError:
        raise ApiError(404, f"study {row.id} has no trial {number}") from None


def trial_out(t: FrozenTrial) -> TrialOut:
    """A trial as the run history shows it."""
    ua = t.user_attrs
    dur = None
    if t.datetime_start is not None and t.datetime_complete is not None:
        dur = (t.datetime_complete - t.datetime_start).total_seconds()
    return TrialOut(
        number=t.number,
        state=t.state.name.lower(),
        values=_finite(list(t.values)) if t.values is not None else None,
        Q=ua.get("Q"),
        R=ua.get("R"),
        params={k: float(v) for k, v in t.params.items()},
        metrics=_finite(ua.get("metrics")),
        normalized=_finite(ua.get("normalized")),
        failure=ua.get("failure"),
        paper=bool(ua.get("paper")),
        has_trajectory="trajectory" in ua,
        started_at=t.datetime_start.astimezone() if t.datetime_start else None,
        completed_at=t.datetime_complete.astimezone() if t.datetime_complete else None,
        duration_s=dur,
    )


def _best_out(
    row: StudyRow, study: optuna.Study, ft: FrozenTrial, front: list[FrozenTrial]
) -> BestOut:
    gains = trial_gains(ft)
    spec = row.spec
    sc = get_scenario(spec["scenarios"][0])
    x_ref = sc.reference_trajectory(np.zeros(1))[0]
    K: list[list[float]] | None = None
    K_error = None
    try:
        ctrl = SDREController(Vehicle.load(sc.vehicle), gains)
        K = ctrl.gains_at(x_ref).K.tolist()
    except (RiccatiError, ModelInputError) as exc:
        K_error = str(exc)
    paper = next(
        (t for t in study.get_trials(deepcopy=False) if t.user_attrs.get("paper") and t.values),
        None,
    )
    multi = len(study.directions) > 1
    return BestOut(
        study=row.name,
        trial=ft.number,
        value=float(ft.values[0]),
        values=[float(v) for v in ft.values],
        Q=list(gains.q),
        R=list(gains.r),
        metrics=_finite(ft.user_attrs.get("metrics")),
        paper_values=list(paper.values) if paper is not None and paper.values else None,
        K=K,
        K_state=[float(v) for v in x_ref],
        K_error=K_error,
        pareto_front=[{"trial": t.number, "values": list(t.values)} for t in front]
        if multi
        else None,
    )


def _simulate_trial(spec: dict[str, Any], ft: FrozenTrial) -> dict[str, Any]:
    overrides = {"duration": spec["duration"]} if spec.get("duration") else {}
    gains = trial_gains(ft)
    out: dict[str, Any] = {}
    for name in spec["scenarios"]:
        res = simulate(get_scenario(name, **overrides), gains)
        out[name] = downsample(res)
    return out


def _simulate_body(body: SimulateIn) -> dict[str, Any]:
    try:
        overrides = {"duration": body.duration} if body.duration is not None else {}
        sc = get_scenario(body.scenario, **overrides)
        if sc.duration > MAX_SIMULATE_DURATION:  # a scenario whose default horizon is longer
            sc = get_scenario(body.scenario, duration=MAX_SIMULATE_DURATION)
        gains = sc.paper_gains if body.Q is None else Gains(tuple(body.Q), tuple(body.R or ()))
        res = simulate(sc, gains, engine=body.engine)
    except ModelInputError as exc:
        raise ApiError(422, str(exc)) from None
    summary = res.summary()
    summary["trajectory"] = downsample(res, body.trajectory_hz)
    return summary


def _csv(data: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    axes = ("x", "y", "z", "phi", "theta", "psi")
    forces = ("X", "Y", "Z", "K", "M", "N")
    w.writerow(["scenario", "t", *axes, *(f"{a}_ref" for a in axes), *(f"tau_{f}" for f in forces)])
    for name, tr in data.items():
        for i, t in enumerate(tr["t"]):
            w.writerow([name, t, *tr["eta"][i], *tr["eta_ref"][i], *tr["tau"][i]])
    return buf.getvalue()

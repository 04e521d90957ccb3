"""The FastAPI application: ``create_app`` wires the settings, the database, the routers
(``api.routes``), the error handlers (``api.errors``) and the dashboard together.

The API never runs a tuning trial itself: ``POST /studies`` validates the study, creates its
Optuna study and queues it; worker processes do the work. It reads run histories straight
from Optuna's storage on the same database, and the queue's counters from our tables.
Routes are under ``/api/v1``; OpenAPI docs at ``/docs``.
"""

from __future__ import annotations

import gc
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import optuna
from fastapi import FastAPI
from fastapi.responses import JSONResponse
from fastapi_offline import FastAPIOffline
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api import web
from api.db import check_url, make_engine
from api.deps import Context, Summaries
from api.errors import install_handlers
from api.migrate import init_db
from api.routes import ROUTERS
from api.routes.service import healthz
from api.schemas import PREFIX, Health, Problem
from api.settings import Settings
from tuner.export import VERSION
from tuner.storage import rdb_storage

#: Where Swagger UI's and ReDoc's files are served (fastapi-offline's static folder).
DOCS_STATIC = "/static-docs"
#: Largest request body accepted, bytes (a study spec is well under 10 KiB).
MAX_BODY = 256 * 1024


class ServerTiming:
    """ASGI middleware: every response says how long the app took until it started, as a
    ``Server-Timing: app;dur=<ms>`` header (the W3C header browsers' developer tools show).

    Why: a client's latency is the server's time plus the waits before and after it (the
    event loop's queue, the transfer, the client's own loop); ``benchmarks/load.py`` reports
    this figure beside its own, so a slow load generator is not taken for a slow server."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()

        async def timed(msg: Message) -> None:
            if msg["type"] == "http.response.start":
                ms = (time.perf_counter() - t0) * 1e3
                headers = [*msg.get("headers", []), (b"server-timing", b"app;dur=%.1f" % ms)]
                msg = {**msg, "headers": headers}
            await send(msg)

        await self.app(scope, receive, timed)


#: Paths that take larger bodies than ``MAX_BODY``: an identification's log (its own bound,
#: ``api.schemas.MAX_LOG_BYTES``, is checked by its model; this one leaves room for JSON's
#: escapes around it).
LARGE_BODIES = {"/api/v1/identify": 40 * 1024 * 1024}


class BodyLimit:
    """ASGI middleware: refuse bodies over ``MAX_BODY`` (``LARGE_BODIES`` for their paths)
    with a 413, chunked ones included."""

    def __init__(self, app: ASGIApp, limit: int = MAX_BODY) -> None:
        self.app = app
        self.default = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = LARGE_BODIES.get(scope.get("path", ""), self.default)
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    too_big = int(v) > limit
                except ValueError:
                    too_big = False
                if too_big:
                    await self._reject(scope, receive, send, limit)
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
            if seen > limit:
                await self._reject(scope, receive, send, limit)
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

    async def _reject(self, scope: Scope, receive: Receive, send: Send, limit: int) -> None:
        resp = JSONResponse({"detail": f"request body larger than {limit} bytes"}, status_code=413)
        await resp(scope, receive, send)


def create_app(settings: Settings | None = None, *, dashboard: bool = True) -> FastAPI:
    """The FastAPI application (``settings`` default: ``Settings.from_env()``).

    ``settings.token`` protects every mutating request; ``dashboard`` serves the web pages
    and optuna-dashboard beside the API.

    Raises
    ------
    api.settings.SettingsError, api.db.DatabaseError
        A bad setting or an unusable database: one line, before anything is served.
    """
    settings = settings if settings is not None else Settings.from_env()
    url = check_url(settings.db_url)
    engine = init_db(url)
    ctx = Context(
        settings=settings,
        engine=engine,
        reads=make_engine(url, reads=True),
        # One cached storage for the process: Optuna's cache keeps finished trials (which
        # never change) between requests, so a page of a long study does not re-read it all.
        storage=optuna.storages.get_storage(rdb_storage(url)),
        summaries=Summaries(max_age=settings.summary_max_age),
    )
    # optuna-dashboard's own cached storage, so that what it reads can be let go (api/web.py).
    od_storage = optuna.storages.get_storage(rdb_storage(url)) if dashboard else None

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        # What is loaded by now (numpy, scipy, numba, Optuna, SQLAlchemy, the app) stays for
        # the process's life: out of the collector's sight, so that its full collections
        # scan only what requests made. They had taken 100-200 ms each, every few seconds,
        # under benchmarks/load.py at 100,012 trials: the requests waiting for one of them
        # were the p99 (gc callbacks timed, 2026-12-17).
        gc.collect()
        gc.freeze()
        yield
        engine.dispose()
        ctx.reads.dispose()
        if od_storage is not None:
            web.dispose(od_storage)

    # FastAPIOffline: FastAPI's own /docs (Swagger UI) and /redoc pages with their scripts,
    # styles and favicon served from the fastapi-offline package's files, not a CDN: the
    # service is often run on a vehicle's or a lab's network with no internet. No /redoc:
    # ReDoc's bundle (2.x) asks cdn.redoc.ly for its logo on every page, whatever its options
    # (tests/dashboard/test_offline.py caught it); Swagger UI shows the same schema.
    app = FastAPIOffline(
        static_url=DOCS_STATIC,
        redoc_url=None,
        title="sdre-tune",
        version=VERSION,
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
    install_handlers(app)
    for router in ROUTERS:
        app.include_router(router, prefix=PREFIX)
    # The short liveness path load balancers and compose health checks use.
    app.add_api_route(
        "/healthz", healthz, methods=["GET"], response_model=Health, include_in_schema=False
    )
    if dashboard:
        web.install(app, od_storage, settings.token)
    app.add_middleware(BodyLimit)  # every path, optuna-dashboard's too
    app.add_middleware(ServerTiming)  # outermost: the 413s and the dashboard's paths too
    return app

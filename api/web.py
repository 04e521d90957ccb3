"""The dashboard: our pages at ``/`` and ``/studies/{id}``, and optuna-dashboard beside them.

Our pages are static HTML and JavaScript shipped in the package (``api/dashboard/``) that call
the REST API; their charts use Plotly, a bundle of plotly.js with only the traces they draw
(``dashboard/plotly.min.js``, 1.3 MB against the full 4.8 MB; rebuilt by
``scripts/plotly-bundle/build.sh``) served from ``/assets/`` like the rest, so nothing is
fetched from the internet.

optuna-dashboard is a WSGI (bottle) application whose page loads its bundle and API from
absolute paths (``/static/...``, ``/api/...``, ``/dashboard``), so mounting it under a prefix
serves a blank page. ``OptunaDashboardRouter`` instead sends exactly its paths to it, before
FastAPI routes anything: ``/dashboard...``, ``/static/...``, ``/api/...`` except our
``/api/v1/...``, ``/csv/...``, ``/artifacts/...`` and ``/favicon.ico``. With a token set, its
mutating requests need the token like ours.

optuna-dashboard reads every trial of a study for its study request and keeps the list in
its own cache for good, and Optuna's cached storage keeps every finished trial it read: one
look at a 100,000-trial study left ``serve`` at 4.2 GB resident until it was restarted
(measured, ``benchmarks/study_scale.py``). So optuna-dashboard gets a cached storage of its
own (not the API's), and a study of more than ``OPTUNA_DASHBOARD_KEEPS`` trials is dropped
from both caches after each of its requests; a smaller one stays cached, as it would.
What the C allocator then holds free is handed back to the operating system
(``release_memory``); measured, that gives back little (``serve`` resident at 3.0 GB after
one request at 100,000 trials, 3.4 GB without it): most of it stays in Python's own
allocator, whose arenas are returned only once entirely empty.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import secrets
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import FileResponse, RedirectResponse
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from tuner.optuna_adapter import backend_of, drop_large_studies
from tuner.optuna_adapter.dashboard import dashboard_cache, drop_large_dashboard_studies

ASSETS = Path(__file__).resolve().parent / "dashboard"

#: Trials of one study optuna-dashboard may keep in memory between its requests.
OPTUNA_DASHBOARD_KEEPS = 20_000

#: Path prefixes that belong to optuna-dashboard.
OPTUNA_PREFIXES = ("/dashboard", "/static/", "/csv/", "/artifacts/", "/api/")
OUR_API = "/api/v1"


def is_optuna_path(path: str) -> bool:
    """True for the paths optuna-dashboard serves (and not ours)."""
    if path == OUR_API or path.startswith(OUR_API + "/"):
        return False
    return path == "/favicon.ico" or any(path.startswith(p) for p in OPTUNA_PREFIXES)


class OptunaDashboardRouter:
    """ASGI middleware: optuna-dashboard's paths to its WSGI app, the rest to FastAPI."""

    def __init__(self, app: ASGIApp, storage: Any, token: str | None) -> None:
        from a2wsgi import WSGIMiddleware
        from optuna_dashboard import wsgi

        self.app = app
        self.token = token
        self.storage = storage
        od = wsgi(storage)
        # Private to the package (the adapter's; checked against CHECKED_DASHBOARD by the
        # tests, as Optuna's release is): on another release what is not found is left.
        self._od_cache = dashboard_cache(od)
        # a2wsgi types its ASGI side with its own TypedDicts; Starlette's are the same dicts.
        self.optuna: ASGIApp = WSGIMiddleware(od)  # type: ignore[assignment]

    def bound_cache(self) -> None:
        """Drop the studies of more than ``OPTUNA_DASHBOARD_KEEPS`` trials from
        optuna-dashboard's cache (it re-reads a study after 10 s anyway) and from its
        storage's cache (both private to their packages: ``tuner.optuna_adapter``)."""
        dropped = drop_large_dashboard_studies(self._od_cache, OPTUNA_DASHBOARD_KEEPS)
        dropped = drop_large_studies(self.storage, OPTUNA_DASHBOARD_KEEPS) or dropped
        if dropped:
            release_memory()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not is_optuna_path(scope["path"]):
            await self.app(scope, receive, send)
            return
        if self.token is not None and scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            auth = dict(scope.get("headers", [])).get(b"authorization", b"").decode("latin-1")
            scheme, _, given = auth.partition(" ")
            if scheme.lower() != "bearer" or not secrets.compare_digest(
                given.strip().encode(), self.token.encode()
            ):
                resp = JSONResponse(
                    {"detail": "optuna-dashboard is read-only without the API token"},
                    status_code=401,
                    headers={"WWW-Authenticate": "Bearer"},
                )
                await resp(scope, receive, send)
                return
        try:
            await self.optuna(scope, receive, send)
        finally:
            self.bound_cache()


def release_memory() -> bool:
    """Return the C allocator's free memory to the operating system (glibc's
    ``malloc_trim``: its heaps otherwise shrink only from their top); False where there is
    no such call (another libc). Called only after a large drop."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


@functools.cache
def _malloc_trim() -> Any:
    """glibc's ``malloc_trim``, looked up once (``find_library`` runs ``ldconfig``), or
    None."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def dispose(storage: Any) -> None:
    """Close the connections of optuna-dashboard's storage (at the app's shutdown)."""
    engine = getattr(backend_of(storage), "engine", None)
    if engine is not None:
        engine.dispose()


def install(app: FastAPI, storage: Any, token: str | None) -> None:
    """Serve our pages and assets, and route optuna-dashboard's paths to it."""

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(ASSETS / "index.html", media_type="text/html")

    @app.get("/studies/{study_id}", include_in_schema=False)
    def study_page(study_id: int) -> FileResponse:
        # The page asks the API for the study and shows its 404 itself.
        return FileResponse(ASSETS / "study.html", media_type="text/html")

    @app.get("/fits/{job_id}", include_in_schema=False)
    def fit_page(job_id: int) -> FileResponse:
        # An identification job's page; it asks the API for the job (its 404 too).
        return FileResponse(ASSETS / "fit.html", media_type="text/html")

    @app.get("/assets/{name}", include_in_schema=False)
    def asset(name: str) -> FileResponse:
        path = ASSETS / name
        # Only the shipped files, by plain name: no path can climb out of the folder.
        if "/" in name or name.startswith(".") or path.suffix not in (".js", ".css"):
            raise _not_found(name)
        if not path.is_file():
            raise _not_found(name)
        media = "text/javascript" if path.suffix == ".js" else "text/css"
        return FileResponse(path, media_type=media)

    @app.get("/optuna", include_in_schema=False)
    def optuna_home() -> RedirectResponse:
        return RedirectResponse("/dashboard", status_code=307)

    app.add_middleware(OptunaDashboardRouter, storage=storage, token=token)


def _not_found(name: str) -> Exception:
    from starlette.exceptions import HTTPException

    return HTTPException(404, f"no asset {name!r}")

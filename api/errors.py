"""The API's error types and the handlers that turn every error into a JSON answer.

The queue's ``NotFoundError`` (404) and ``ConflictError`` (409: a study that has ended, a
trial that has not completed, a name that is taken), the jobs' ``QueueFullError`` (429 with
``Retry-After``), ``InputError`` (422) and the tuner's and
the model's input errors (422). Routes raise these and never catch them: the handlers that
``install_handlers`` registers give the status code and the one-line ``{"detail": ...}``
body. An unexpected error is a 500 with a generic message (logged, never a traceback in the
response); a database outage is a 503.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

import optuna
from sqlalchemy.exc import OperationalError

from api.jobs import QueueFullError
from api.queue import ConflictError, NotFoundError
from sim_core import ModelInputError
from tuner.study import TunerError

if TYPE_CHECKING:
    # FastAPI only where the handlers are installed: the worker imports ``InputError`` (through
    # the upload resolvers) and has no use for the web framework, a third of a second of
    # every worker's start.
    from fastapi import FastAPI, Request
    from fastapi.responses import JSONResponse

log = logging.getLogger("sdre_tune.api")


__all__ = ["ConflictError", "InputError", "NotFoundError", "install_handlers"]


class InputError(Exception):
    """The request is well-formed but asks for something impossible (HTTP 422)."""


def _detail(status: int) -> Callable[[Request, Exception], Awaitable[JSONResponse]]:
    from fastapi.responses import JSONResponse

    async def handler(_r: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status)

    return handler


def install_handlers(app: FastAPI) -> None:
    """Register the JSON error handlers on ``app``."""
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from starlette.exceptions import HTTPException as StarletteHTTPException

    app.add_exception_handler(NotFoundError, _detail(404))
    app.add_exception_handler(ConflictError, _detail(409))

    @app.exception_handler(QueueFullError)
    async def _full(_r: Request, exc: QueueFullError) -> JSONResponse:
        return JSONResponse(
            {"detail": str(exc), "retry_after": exc.retry_after},
            status_code=429,
            headers={"Retry-After": str(exc.retry_after)},
        )

    # The tuner's and the model's input errors: a study or a run that cannot be made.
    for exc_type in (InputError, TunerError, ModelInputError):
        app.add_exception_handler(exc_type, _detail(422))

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

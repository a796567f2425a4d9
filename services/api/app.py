"""The FastAPI app factory: ``create_app(settings)``. Nothing is built at import time.

``uvicorn --factory services.api.app:app_from_env`` serves it from ``KEYPRINT_`` variables;
``keyprint serve`` and ``keyprint api`` build it from the same settings.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from contextlib import asynccontextmanager

import sqlalchemy.exc
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from services.api.metrics import Metrics, MetricsMiddleware
from services.api.uploads import FORM_SLACK, MB, BodyLimit
from shared.config import Settings, get_settings
from shared.db import Database, open_database
from shared.errors import UserError

log = logging.getLogger(__name__)
MAINTENANCE_INTERVAL_S = 2.0
PRUNE_EVERY = 30  # maintenance rounds between event prunes (~1 min)
UPLOAD_PATHS = ("/api/jobs", "/api/blanks")


def _readable(err: dict) -> str:
    loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path", "header")]
    where = ".".join(loc) or "request"
    return f"{where}: {err.get('msg', 'invalid')}"


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(UserError)
    async def user_error(_request: Request, exc: UserError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status_code)

    @app.exception_handler(sqlalchemy.exc.TimeoutError)
    async def pool_exhausted(_request: Request, _exc: Exception) -> JSONResponse:
        """Every database connection stayed busy for the pool timeout: overload, not a bug."""
        return JSONResponse(
            {"detail": "the server is overloaded (no database connection free); retry shortly"},
            status_code=503,
            headers={"Retry-After": "5"},
        )

    @app.exception_handler(RequestValidationError)
    async def validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        detail = "; ".join(_readable(e) for e in errors[:5]) or "invalid request"
        safe = [{"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")} for e in errors]
        return JSONResponse({"detail": detail, "errors": safe}, status_code=422)


async def _maintenance(app: FastAPI) -> None:
    from services.api.maintenance import run_once

    rounds = 0
    while True:
        try:
            await run_in_threadpool(
                run_once, app.state.db, app.state.celery, app.state.settings,
                prune=rounds % PRUNE_EVERY == 0,
            )
        except Exception:  # a database blip must not kill the loop
            log.exception("maintenance round failed")
        rounds += 1
        await asyncio.sleep(MAINTENANCE_INTERVAL_S)


@asynccontextmanager
async def lifespan(app: FastAPI):
    task = asyncio.create_task(_maintenance(app)) if app.state.maintenance else None
    try:
        yield
    finally:
        app.state.stopping.set()
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        app.state.db.engine.dispose()


def create_app(
    settings: Settings,
    *,
    db: Database | None = None,
    celery=None,  # noqa: ANN001 - a celery.Celery; built from settings when omitted
    maintenance: bool = True,
) -> FastAPI:
    """The API for these settings: opens (and migrates) the database, builds the Celery sender."""
    from services.api.routes import blanks, events, health, jobs, me, printers
    from services.api.web import mount
    from services.worker.celery_app import make_celery

    db = db or open_database(settings)
    app = FastAPI(
        title="Keyprint job service",
        version="0.1.0",
        description="Duplicate a key from one photo: submit, reconstruct, slice, approve, print.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.db = db
    app.state.celery = celery or make_celery(settings)
    app.state.stopping = threading.Event()  # set on shutdown: SSE streams end
    app.state.maintenance = maintenance
    app.state.metrics = Metrics(db)
    install_error_handlers(app)
    for module in (jobs, blanks, printers, events, health, me):
        app.include_router(module.router)
    mount(app)
    app.add_middleware(BodyLimit, limit_bytes=int(settings.max_upload_mb * MB) + FORM_SLACK,
                       paths=UPLOAD_PATHS)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    return app


def app_from_env() -> FastAPI:
    """For ``uvicorn --factory services.api.app:app_from_env``."""
    return create_app(get_settings())

"""``GET /healthz`` (database and broker reachable?) and ``GET /metrics`` (Prometheus text)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sqlalchemy import text

from shared.schemas.job import Health

router = APIRouter(tags=["health"])


def _database_status(request: Request) -> str:
    try:
        with request.app.state.db.session() as s:
            s.execute(text("SELECT 1"))
        return "ok"
    except Exception as e:  # report, don't crash the health check
        return f"unreachable: {type(e).__name__}"


def _broker_status(request: Request) -> str:
    try:
        with request.app.state.celery.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=2)
        return "ok"
    except Exception as e:
        return f"unreachable: {type(e).__name__}"


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}})
def healthz(request: Request) -> JSONResponse:
    db, broker = _database_status(request), _broker_status(request)
    ok = db == "ok" and broker == "ok"
    body = Health(status="ok" if ok else "degraded", database=db, broker=broker)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}}}})
def metrics(request: Request) -> Response:
    return Response(generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST)

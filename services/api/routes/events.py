"""``GET /api/events``: Server-Sent Events of every job and printer change, tailed from the events table.

The table is written in the same transaction as each change, by whichever process made it (API,
worker, daemon via the API), so tailing it is enough to see them all. ``Last-Event-ID`` (header, or
``last_event_id`` query for clients that cannot set headers) resumes after that id; without it the
stream starts with what happens next. A comment line every 15 s keeps proxies from closing an idle
stream; the loop ends when the client goes or the server stops.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from services.api.deps import DatabaseDep, Principal, get_principal
from shared.auth import Role, authenticate
from shared.db import Database
from shared.events import events_after, latest_event_id

router = APIRouter(tags=["events"])

POLL_S = 0.3
KEEPALIVE_S = 15.0


def events_principal(
    request: Request,
    db: DatabaseDep,
    token: Annotated[str | None, Query(description="the API token, for EventSource (no headers)")] = None,
) -> Principal:
    if token and not request.headers.get("authorization"):
        with db.session() as s:
            row = authenticate(s, token)
            if row is None:
                raise HTTPException(401, "invalid or revoked token", headers={"WWW-Authenticate": "Bearer"})
            return Principal(token_id=row.id, name=row.name, role=Role(row.role))
    from fastapi.security import HTTPAuthorizationCredentials

    auth = request.headers.get("authorization", "")
    scheme, _, cred = auth.partition(" ")
    creds = HTTPAuthorizationCredentials(scheme=scheme, credentials=cred.strip()) if auth else None
    return get_principal(db, creds)


def _fetch(db: Database, last_id: int, who: Principal) -> list[tuple[int, str, str]]:
    with db.session() as s:
        rows = events_after(s, last_id)
        out = []
        for r in rows:
            if who.role == Role.submitter and r.kind == "job" and r.data.get("owner") != who.name:
                out.append((r.id, "", ""))  # advance past it, send nothing
                continue
            out.append((r.id, r.kind, json.dumps(r.data, separators=(",", ":"))))
        return out


def _start(db: Database) -> int:
    with db.session() as s:
        return latest_event_id(s)


async def event_stream(request: Request, db: Database, last_id: int | None, who: Principal) -> AsyncIterator[str]:
    stopping = request.app.state.stopping
    if last_id is None:
        last_id = await run_in_threadpool(_start, db)
    yield f"retry: 2000\n: connected at event {last_id}\n\n"
    last_write = time.monotonic()
    while not stopping.is_set():
        batch = await run_in_threadpool(_fetch, db, last_id, who)
        for event_id, kind, data in batch:
            last_id = event_id
            if kind:
                yield f"id: {event_id}\nevent: {kind}\ndata: {data}\n\n"
                last_write = time.monotonic()
        if batch:
            continue  # there may be more right away
        if time.monotonic() - last_write >= KEEPALIVE_S:
            yield ": keep-alive\n\n"
            last_write = time.monotonic()
        await asyncio.sleep(POLL_S)


@router.get(
    "/api/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
    summary="Server-Sent Events: `event: job|printer`, `data: JobPublic|PrinterPublic`",
)
async def events(
    request: Request,
    who: Annotated[Principal, Depends(events_principal)],
    last_event_id: Annotated[int | None, Query(ge=0, le=2**62)] = None,
    last_event_id_header: Annotated[str | None, Header(alias="Last-Event-ID")] = None,
) -> StreamingResponse:
    start = last_event_id
    if last_event_id_header is not None and last_event_id_header.strip():
        try:
            start = int(last_event_id_header.strip())
        except ValueError:
            raise HTTPException(422, "Last-Event-ID must be an integer event id") from None
    db = request.app.state.db
    return StreamingResponse(
        event_stream(request, db, start, who),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )

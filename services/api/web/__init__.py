"""The browser front end (farm view, job view, new job, blanks), served by the API at ``/``.

Plain static files under ``static/``; no separate front-end server and no Node.js for users.
The single-page app routes in the browser (``history.pushState``), so every page path below
answers with the same entry document; the API stays under ``/api``.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel

from services.api.deps import CurrentToken

STATIC = Path(__file__).resolve().parent / "static"
PAGES = ("/", "/new", "/blanks", "/signin", "/jobs/{job_id}")


class Me(BaseModel):
    """Who the bearer token belongs to: the dashboard offers only what this role may do."""

    name: str
    role: str


def _entry() -> FileResponse:
    # no-cache: a new deployment's entry (and the module URLs it names) is picked up at once
    return FileResponse(STATIC / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})


def _has_route(app: FastAPI, path: str) -> bool:
    return any(getattr(r, "path", None) == path for r in app.router.routes)


def mount(app: FastAPI) -> None:
    """Serve ``/static/*``, the app's page paths, and ``GET /api/me`` unless the API has its own."""
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    for path in PAGES:
        app.add_api_route(path, _entry, methods=["GET"], include_in_schema=False)

    if not _has_route(app, "/api/me"):

        @app.get("/api/me", response_model=Me, tags=["auth"], summary="the caller's name and role")
        def me(who: CurrentToken) -> Me:
            return Me(name=who.name, role=who.role.value)

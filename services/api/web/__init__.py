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

STATIC = Path(__file__).resolve().parent / "static"
PAGES = ("/", "/new", "/blanks", "/signin", "/jobs/{job_id}")


def _entry() -> FileResponse:
    # no-cache: a new deployment's entry (and the module URLs it names) is picked up at once
    return FileResponse(STATIC / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})


def mount(app: FastAPI) -> None:
    """Serve ``/static/*`` and the app's page paths (``GET /api/me`` lives in ``routes/me.py``)."""
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    for path in PAGES:
        app.add_api_route(path, _entry, methods=["GET"], include_in_schema=False)

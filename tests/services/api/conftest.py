"""Fixtures for the API tests: an app on SQLite or Postgres, tokens by role, a synthetic photo.

The app runs without its housekeeping loop (tests call the sweeps themselves) and with the
embedded broker in the test's data dir: submitting really sends the pipeline to a broker, but no
worker consumes it here (the worker tests do that).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from services.api.app import create_app
from shared.auth import create_token
from shared.config import Settings
from shared.schemas.blank import BlankSpec

SEED = Path(__file__).resolve().parents[3] / "shared" / "seed" / "blanks.json"


@dataclass
class Api:
    client: TestClient
    settings: Settings
    app: object
    tokens: dict[str, str]  # role (or a name) -> secret

    def h(self, who: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[who]}"}

    @property
    def db(self):  # noqa: ANN201
        return self.app.state.db

    def token(self, role: str, name: str) -> str:
        with self.db.session() as s:
            _, secret = create_token(s, role, name)
        self.tokens[name] = secret
        return secret


def make_api(settings: Settings) -> Api:
    app = create_app(settings, maintenance=False)
    api = Api(client=TestClient(app), settings=settings, app=app, tokens={})
    for role, name in (("submitter", "alice"), ("submitter", "bob"), ("operator", "olga"),
                       ("admin", "ada"), ("printer", "printer-host")):
        api.token(role, name)
    api.tokens["submitter"] = api.tokens["alice"]
    api.tokens["operator"] = api.tokens["olga"]
    api.tokens["printer"] = api.tokens["printer-host"]
    return api


@pytest.fixture
def api(any_settings: Settings):
    a = make_api(any_settings)
    yield a
    a.client.close()
    a.db.engine.dispose()


@pytest.fixture
def sqlite_api(sqlite_settings: Settings):
    a = make_api(sqlite_settings)
    yield a
    a.client.close()
    a.db.engine.dispose()


@pytest.fixture(scope="session")
def blank_trk_a() -> BlankSpec:
    return next(BlankSpec.model_validate(b) for b in json.loads(SEED.read_text()) if b["name"] == "TRK-A")


@pytest.fixture(scope="session")
def synthetic(blank_trk_a: BlankSpec):
    """A rendered photo of a TRK-A key (640 x 480 JPEG) and the clicks a person would make."""
    from services.worker.synth.scene import synthesize

    return synthesize(blank_trk_a, seed=7, size=(640, 480))


def submit(api: Api, synthetic, who: str = "alice", annotations: dict | str | None = None,
           photo: bytes | None = None, filename: str = "key.jpg"):
    ann = synthetic.annotations if annotations is None else annotations
    return api.client.post(
        "/api/jobs",
        headers=api.h(who),
        files={"photo": (filename, synthetic.jpeg if photo is None else photo, "image/jpeg")},
        data={"annotations": ann if isinstance(ann, str) else json.dumps(ann)},
    )


def advance(api: Api, job_id: str, *statuses: str) -> None:
    """Move a job through the worker's states as a worker would (the worker tests run the real ones)."""
    from shared.jobs import get_job, transition
    from shared.schemas.job import JobStatus

    with api.db.session() as s:
        for status in statuses:
            transition(s, get_job(s, job_id), JobStatus(status), actor="worker")


def ready_job(api: Api, synthetic, who: str = "alice") -> str:
    r = submit(api, synthetic, who)
    assert r.status_code == 201, r.text
    job_id = r.json()["id"]
    advance(api, job_id, "reconstructing", "slicing", "ready")
    return job_id


def table_count(api: Api, model) -> int:  # noqa: ANN001
    from sqlalchemy import func, select

    with api.db.session() as s:
        return s.scalar(select(func.count()).select_from(model))

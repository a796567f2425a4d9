"""The migrations build the schema the models describe, and 0004 upgrades a database with jobs in it."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import text

from shared.db import make_engine
from shared.db.migrate import upgrade
from shared.db.models import Base


@pytest.fixture(params=["sqlite", "postgres"])
def engine(request, tmp_path):
    url = f"sqlite:///{tmp_path / 'm.db'}" if request.param == "sqlite" else request.getfixturevalue("pg_url")
    e = make_engine(url)
    yield e
    e.dispose()


def test_the_migrated_schema_is_the_models(engine):
    upgrade(engine)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []


def test_0004_gives_existing_jobs_refinement_on_and_no_confirmation(engine):
    upgrade(engine, "0003")
    with engine.begin() as conn:
        conn.execute(text(
            "INSERT INTO jobs (id, status, blank, owner, annotations, photo, created_at, updated_at, "
            "stages, metrics, artifacts, attempts) VALUES ('j1', 'ready', 'KW1', 'alice', '{}', 'photo.jpg', "
            "CURRENT_TIMESTAMP, CURRENT_TIMESTAMP, '{}', '{}', '[]', 1)"))
    upgrade(engine)
    with engine.connect() as conn:
        row = conn.execute(text("SELECT refine, confirmed, review, suggested FROM jobs WHERE id = 'j1'")).one()
    assert bool(row.refine) is True and bool(row.confirmed) is False
    assert row.review is None and row.suggested is None

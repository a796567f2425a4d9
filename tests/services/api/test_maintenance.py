"""The API's housekeeping: never-sent and stalled jobs are sent again; the embedded broker is pruned."""

from __future__ import annotations

import sqlite3
from datetime import datetime, timedelta

from sqlalchemy import update

from services.api.maintenance import lost_jobs, prune_embedded_broker, run_once
from shared.db.models import Job, utcnow
from tests.services.api.conftest import advance, submit


def age(api, job_id, **columns_seconds_ago):  # noqa: ANN001, ANN003
    values = {k: utcnow() - timedelta(seconds=v) for k, v in columns_seconds_ago.items()}
    with api.db.session() as s:
        s.execute(update(Job).where(Job.id == job_id).values(**values))


def broker_messages(api) -> list[tuple[int, str]]:  # noqa: ANN001
    path = api.settings.data_dir / "broker.db"
    with sqlite3.connect(path) as conn:
        return conn.execute("SELECT visible, payload FROM kombu_message").fetchall()


def test_a_job_the_broker_never_got_is_sent_again(sqlite_api, synthetic):
    api = sqlite_api
    job_id = submit(api, synthetic).json()["id"]
    sent_before = len(broker_messages(api))
    assert sent_before == 1  # the submit itself sent it
    age(api, job_id, updated_at=60)
    with api.db.session() as s:
        s.execute(update(Job).where(Job.id == job_id).values(enqueued_at=None))  # as if the send failed
    assert lost_jobs(api.db, api.settings) == [job_id]
    assert lost_jobs(api.db, api.settings, redelivering_broker=True) == [job_id]
    run_once(api.db, api.app.state.celery, api.settings)
    assert len(broker_messages(api)) == sent_before + 1
    assert job_id in broker_messages(api)[-1][1]
    assert lost_jobs(api.db, api.settings) == []


def test_a_job_confirmed_while_the_broker_was_down_is_sent_again_and_review_never(sqlite_api, synthetic):
    from shared.jobs import confirm_job, get_job, transition
    from shared.schemas.job import JobStatus

    api = sqlite_api
    job_id = submit(api, synthetic).json()["id"]
    advance(api, job_id, "reconstructing")
    with api.db.session() as s:
        transition(s, get_job(s, job_id), JobStatus.review, actor="worker")
    age(api, job_id, updated_at=3600, enqueued_at=3600)
    assert lost_jobs(api.db, api.settings) == []  # a job in review waits for a person, not a worker
    with api.db.session() as s:
        confirm_job(s, job_id, actor="olga")  # ... and the send that follows failed
    age(api, job_id, updated_at=60)
    assert lost_jobs(api.db, api.settings, redelivering_broker=True) == [job_id]
    sent_before = len(broker_messages(api))
    run_once(api.db, api.app.state.celery, api.settings)
    assert len(broker_messages(api)) == sent_before + 1 and job_id in broker_messages(api)[-1][1]
    assert lost_jobs(api.db, api.settings) == []


def test_a_stalled_stage_is_resent_only_on_the_embedded_broker(sqlite_api, synthetic):
    api = sqlite_api
    job_id = submit(api, synthetic).json()["id"]
    advance(api, job_id, "reconstructing")
    age(api, job_id, enqueued_at=30)
    assert lost_jobs(api.db, api.settings) == []  # well inside the time limit
    age(api, job_id, enqueued_at=api.settings.task_time_limit_s + 31)
    assert lost_jobs(api.db, api.settings) == [job_id]
    assert lost_jobs(api.db, api.settings, redelivering_broker=True) == []  # Redis redelivers itself


def test_delivered_messages_are_pruned_after_an_hour(sqlite_api, synthetic):
    api = sqlite_api
    submit(api, synthetic)
    submit(api, synthetic)
    path = api.settings.data_dir / "broker.db"
    old = (datetime.now() - timedelta(hours=2)).strftime("%Y-%m-%d %H:%M:%S.%f")
    with sqlite3.connect(path) as conn:
        first = conn.execute("SELECT min(id) FROM kombu_message").fetchone()[0]
        conn.execute("UPDATE kombu_message SET visible = 0, timestamp = ? WHERE id = ?", (old, first))
    assert prune_embedded_broker(api.settings) == 1
    assert [v for v, _ in broker_messages(api)] == [1]  # the waiting one stays

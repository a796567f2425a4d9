"""The API's housekeeping loop: stale printers, lost pipeline tasks, old events.

Runs every few seconds in every API process; each step is a guarded update, so several replicas
doing it at once is harmless.

- A printer silent for ``printer_stale_s`` goes offline; its job ends interrupted.
- A job the broker never got (the broker was down at submit, or when a person confirmed it after
  review) is sent again.
- A job whose stage started longer ago than the hard time limit (+ a margin) has lost its worker:
  Redis redelivers such a task after its visibility timeout, but the embedded SQLite broker cannot
  (kombu's SQLAlchemy transport hides a delivered message and never shows it again), so we resend
  it. Tasks are idempotent, so a duplicate costs a no-op at worst.
"""

from __future__ import annotations

import logging
from datetime import datetime, timedelta
from pathlib import Path

from celery import Celery
from sqlalchemy import or_, select

from shared.config import Settings
from shared.db import Database
from shared.db.models import Job, utcnow
from shared.events import prune_events
from shared.printer_registry import sweep_stale
from shared.schemas.job import JobStatus

log = logging.getLogger(__name__)
UNSENT_GRACE_S = 5.0  # the submit request itself sends right after committing
LOST_MARGIN_S = 30.0


def lost_jobs(db: Database, settings: Settings, *, redelivering_broker: bool = False) -> list[str]:
    """Jobs whose pipeline task is not (or no longer) in flight.

    With a broker that redelivers by itself (Redis), only never-sent jobs count: resending a job
    that merely waits in a deep queue would double the queue.
    """
    now = utcnow()
    unsent_before = now - timedelta(seconds=UNSENT_GRACE_S)
    lost_before = now - timedelta(seconds=settings.task_time_limit_s + LOST_MARGIN_S)
    with db.session() as s:
        unsent = Job.status.in_([JobStatus.submitted.value, JobStatus.slicing.value]) & (
            Job.enqueued_at.is_(None)) & (Job.updated_at < unsent_before)
        stalled = Job.status.in_([JobStatus.reconstructing.value, JobStatus.slicing.value]) & (
            Job.enqueued_at < lost_before
        )
        rows = s.scalars(
            select(Job.id).where(unsent if redelivering_broker else or_(unsent, stalled)).limit(100)
        )
        return list(rows)


def resend(db: Database, celery: Celery, job_ids: list[str]) -> int:
    from services.worker.celery_app import send_job

    sent = 0
    for job_id in job_ids:
        if not send_job(celery, db, job_id):
            break
        sent += 1
    return sent


def run_once(db: Database, celery: Celery, settings: Settings, *, prune: bool = False) -> None:
    with db.session() as s:
        gone = sweep_stale(s, settings.printer_stale_s)
    if gone:
        log.warning("printers offline (no report for %g s): %s", settings.printer_stale_s, ", ".join(gone))
    lost = lost_jobs(db, settings, redelivering_broker=settings.resolved_broker_url.startswith("redis"))
    if lost:
        log.warning("resending the pipeline of %d job(s): %s", len(lost), ", ".join(lost))
        resend(db, celery, lost)
    if prune:
        with db.session() as s:
            prune_events(s, settings.event_retention_s)
        prune_embedded_broker(settings)


def prune_embedded_broker(settings: Settings, older_than_s: float = 3600.0) -> int:
    """Delete delivered messages from the embedded SQLite broker (kombu never deletes them).

    A delivered message is hidden (``visible = 0``) and stays in ``kombu_message`` for good, acked
    or not; one hidden for an hour belongs to a task that finished, or that the lost-job sweep
    above has already resent.
    """
    import sqlite3

    url = settings.resolved_broker_url
    if not url.startswith("sqla+sqlite:///"):
        return 0
    path = Path(url.removeprefix("sqla+sqlite:///"))
    if not path.is_file():
        return 0
    # kombu stamps the row with naive local time (datetime.now) when it hides it
    cutoff = datetime.now() - timedelta(seconds=older_than_s)
    conn = sqlite3.connect(path, timeout=30)
    try:
        with conn:
            cur = conn.execute(
                "DELETE FROM kombu_message WHERE visible = 0 AND timestamp < ?",
                (cutoff.strftime("%Y-%m-%d %H:%M:%S.%f"),),
            )
            return cur.rowcount
    except sqlite3.OperationalError:  # no such table yet: nothing was ever sent
        return 0
    finally:
        conn.close()

"""Celery tasks: ``keyprint.reconstruct(job_id)`` then ``keyprint.slice(job_id)`` (sent as a chain).

Thin shells over ``services.worker.jobs``. Errors, by kind:
- a ``UserError`` fails the job at once with its message (inside ``services.worker.jobs``);
- a transient error (the database or broker unreachable, a lock timeout) retries with exponential
  backoff and jitter, up to ``MAX_RETRIES``, then fails the job saying so;
- the soft time limit fails the job naming the limit; anything else is our bug: logged with its
  traceback, and the job fails with the exception's type and message (retrying would fail again).
"""

from __future__ import annotations

import logging
import random

from celery import Task, shared_task
from celery.exceptions import SoftTimeLimitExceeded, TimeLimitExceeded
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from services.worker.jobs import (
    Outcome,
    fail_stage,
    get_database,
    job_dir,
    reconstruct_job,
    slice_job,
)
from shared.db.models import utcnow
from shared.schemas.job import JobStatus

log = logging.getLogger(__name__)
MAX_RETRIES = 6
BACKOFF_BASE_S = 1.0
BACKOFF_CAP_S = 60.0


def is_transient(exc: BaseException) -> bool:
    if isinstance(exc, (OperationalError, PoolTimeout, BrokerError, ConnectionError, TimeoutError)):
        return True
    return isinstance(exc, DBAPIError) and exc.connection_invalidated


def backoff_s(retries: int) -> float:
    """Exponential with full jitter: up to min(cap, base * 2**retries) seconds."""
    return random.uniform(0.5, 1.0) * min(BACKOFF_CAP_S, BACKOFF_BASE_S * 2**retries)


def _limits(task) -> tuple[float | None, float | None]:  # noqa: ANN001
    """(hard, soft) seconds as the message carried them (the sender's settings), if it did."""
    limits = getattr(task.request, "timelimit", None) or (None, None)
    return limits[0], limits[1]


def _run(task, stage: JobStatus, job_id: str, body) -> str:  # noqa: ANN001
    settings = task.app.keyprint_settings
    started = utcnow()
    try:
        db = get_database(settings)
        return body(db, settings, job_id).value
    except SoftTimeLimitExceeded:
        soft = _limits(task)[1] or settings.task_soft_time_limit_s
        return fail_stage(get_database(settings), job_id, stage,
                          f"took longer than the {soft:g} s limit",
                          started, job_dir(settings, job_id), outcome="timeout").value
    except Exception as exc:
        if is_transient(exc):
            if task.request.retries < MAX_RETRIES:
                delay = backoff_s(task.request.retries)
                log.warning("job %s %s: transient %s: %s; retry in %.1f s", job_id, stage.value,
                            type(exc).__name__, exc, delay)
                raise task.retry(exc=exc, countdown=delay, max_retries=MAX_RETRIES) from exc
            message = f"gave up after {MAX_RETRIES} retries: {type(exc).__name__}: {exc}"
        else:
            log.exception("job %s %s failed", job_id, stage.value)
            message = f"internal error: {type(exc).__name__}: {exc}"
        try:
            return fail_stage(get_database(settings), job_id, stage, message, started,
                              job_dir(settings, job_id), outcome="error").value
        except Exception:
            log.exception("could not record the failure of job %s", job_id)
            raise exc from None


class StageTask(Task):
    """A stage task; on the hard time limit (the pool child was killed) the job fails saying so.

    Celery calls ``on_failure`` in the worker's main process for a hard timeout, after the
    message is acked (``acks_on_failure_or_timeout``): without this the job would stay in its
    stage forever.
    """

    stage: JobStatus

    def on_failure(self, exc, task_id, args, kwargs, einfo):  # noqa: ANN001
        if isinstance(exc, TimeLimitExceeded) and args:
            settings = self.app.keyprint_settings
            hard = exc.args[0] if exc.args else settings.task_time_limit_s
            try:
                fail_stage(get_database(settings), args[0], self.stage,
                           f"killed at the hard time limit of {hard:g} s",
                           utcnow(), job_dir(settings, args[0]), outcome="timeout")
            except Exception:
                log.exception("could not record the timeout of job %s", args[0])


class ReconstructTask(StageTask):
    stage = JobStatus.reconstructing


class SliceTask(StageTask):
    stage = JobStatus.slicing


@shared_task(bind=True, base=ReconstructTask, name="keyprint.reconstruct", acks_late=True,
             reject_on_worker_lost=True)
def reconstruct(self, job_id: str) -> str:
    """submitted → reconstructing → slicing."""
    return _run(self, JobStatus.reconstructing, job_id, reconstruct_job)


@shared_task(bind=True, base=SliceTask, name="keyprint.slice", acks_late=True,
             reject_on_worker_lost=True)
def slice(self, job_id: str) -> str:  # noqa: A001 - the stage's name
    """slicing → ready."""
    return _run(self, JobStatus.slicing, job_id, slice_job)


__all__ = ["Outcome", "reconstruct", "slice"]

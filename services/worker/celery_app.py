"""The Celery app, configured from ``Settings`` (one broker URL for the API that sends and the workers).

Broker: ``settings.resolved_broker_url`` — Redis on a farm (``KEYPRINT_BROKER_URL=redis://...``), or
the embedded default ``sqla+sqlite:///DATA/broker.db`` (kombu's SQLAlchemy transport; see
docs/architecture.md for why not the filesystem transport). Delivery is at-least-once:
``acks_late`` + ``reject_on_worker_lost`` + prefetch 1, and on Redis a visibility timeout after which
a task whose worker died unacknowledged is delivered again. Tasks are idempotent, so that is safe.
Results are not stored: the database is the record. The time limits travel in each message, so
the *sender's* settings (the API's) decide them.
"""

from __future__ import annotations

import logging
import time

from celery import Celery
from celery.signals import worker_process_init
from kombu import Exchange, Queue

from shared.config import Settings
from shared.errors import UserError

log = logging.getLogger(__name__)

TASK_NAMES = {"reconstruct": "keyprint.reconstruct", "slice": "keyprint.slice"}


def broker_transport_options(settings: Settings) -> dict:
    url = settings.resolved_broker_url
    if url.startswith("redis"):
        vt = settings.broker_visibility_timeout_s
        # kombu scans for overdue unacked messages every interval x throttle seconds (100 s by
        # default, whatever the visibility timeout): scan a few times per timeout instead
        return {
            "visibility_timeout": vt,
            "unacked_restore_interval": max(1, round(vt / 4)),
            "unacked_restore_throttle": 1,
            # one key space per queue: farms (and test runs) sharing a Redis never share the
            # unacked-message bookkeeping or its restore mutex
            "global_keyprefix": f"{settings.celery_queue}:",
            "socket_timeout": 30,
            "socket_connect_timeout": 5,
        }
    if url.startswith("sqla+sqlite"):
        # kombu hands these to create_engine: wait for SQLite's write lock instead of failing
        return {"connect_args": {"timeout": 30, "check_same_thread": False}}
    if url.startswith("filesystem"):
        folder = settings.data_dir / "broker"
        (folder / "processed").mkdir(parents=True, exist_ok=True)
        (folder / "control").mkdir(parents=True, exist_ok=True)
        # control_folder (fanout exchanges) defaults to ./control in the working directory
        return {"data_folder_in": str(folder), "data_folder_out": str(folder),
                "processed_folder": str(folder / "processed"), "store_processed": False,
                "control_folder": str(folder / "control")}
    return {}


def make_celery(settings: Settings) -> Celery:
    """A Celery app for these settings (the API uses it to send, ``keyprint worker`` to consume)."""
    if settings.task_soft_time_limit_s >= settings.task_time_limit_s:
        raise UserError(
            f"task_soft_time_limit_s ({settings.task_soft_time_limit_s:g}) must be below "
            f"task_time_limit_s ({settings.task_time_limit_s:g}): the soft limit fails the job "
            "cleanly, the hard one kills the process"
        )
    settings.ensure_dirs()
    app = Celery("keyprint", broker=settings.resolved_broker_url, set_as_current=False)
    queue = settings.celery_queue
    exchange = Exchange(queue, type="direct")
    app.conf.update(
        task_queues=(Queue(queue, exchange, routing_key=queue),),
        task_default_queue=queue,
        task_default_exchange=queue,
        task_default_routing_key=queue,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        task_acks_on_failure_or_timeout=True,
        worker_prefetch_multiplier=1,
        task_soft_time_limit=settings.task_soft_time_limit_s,
        task_time_limit=settings.task_time_limit_s,
        task_ignore_result=True,
        result_backend=None,
        task_serializer="json",
        accept_content=["json"],
        broker_transport_options=broker_transport_options(settings),
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=5,
        task_publish_retry=True,
        task_publish_retry_policy={"max_retries": 3, "interval_start": 0.2,
                                   "interval_step": 0.5, "interval_max": 2},
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        enable_utc=True,
    )
    app.keyprint_settings = settings  # the worker's tasks read it (see services.worker.jobs)

    def open_database_in_child(**_kwargs) -> None:
        """Connect each pool process before its first task, so a stage's time is the stage's;
        and keep OpenCV to ``worker_threads`` so processes, not threads, share out the cores."""
        import cv2

        from services.worker.jobs import get_database

        cv2.setNumThreads(settings.worker_threads)
        get_database(settings)

    worker_process_init.connect(open_database_in_child, weak=False)
    app.conf.include = ["services.worker.tasks"]
    return app


def prepare_broker(app: Celery, attempts: int = 10) -> None:
    """Make sure the task queue exists on an embedded (SQLAlchemy) broker before workers start.

    kombu's SQLAlchemy transport creates its tables, then a queue's row by read-then-insert,
    under a lock that only spans one process, so a worker and the API starting at once can fail
    ("table kombu_queue already exists", or on the queue's unique name) and the worker exits
    before consuming anything. Declaring it first, retrying those races (the loser finds the
    tables and the row made), leaves nothing to race for. Other brokers need nothing here.
    """
    settings: Settings = app.keyprint_settings
    if not settings.resolved_broker_url.startswith("sqla+"):
        return
    from sqlalchemy.exc import IntegrityError, OperationalError

    for attempt in range(attempts):
        try:
            with app.connection_for_write() as conn:
                conn.default_channel.queue_declare(queue=settings.celery_queue)
            return
        except (IntegrityError, OperationalError):  # another process made the tables or the row meanwhile
            if attempt == attempts - 1:
                raise
            time.sleep(0.05 * (attempt + 1))


def enqueue_pipeline(app: Celery, job_id: str, first: str = "reconstruct") -> None:
    """Send reconstruct → slice for one job (a chain: slice is sent when reconstruct returns).

    ``first="slice"`` sends the slicing stage alone (a job a person confirmed after review).
    """
    from celery import chain

    settings: Settings = app.keyprint_settings
    # the limits ride in the message, so they do not depend on what the sending process imported
    limits = {"soft_time_limit": settings.task_soft_time_limit_s,
              "time_limit": settings.task_time_limit_s}
    stages = list(TASK_NAMES)
    if first not in stages:
        raise ValueError(f"unknown stage {first!r}; stages: {', '.join(stages)}")
    chain(*(
        app.signature(TASK_NAMES[stage], args=(job_id,), options=limits, immutable=True)
        for stage in stages[stages.index(first):]
    )).apply_async()


def send_job(app: Celery, db, job_id: str, first: str = "reconstruct") -> bool:  # noqa: ANN001 - shared.db.Database
    """Send a job's pipeline (from stage ``first``) and stamp ``enqueued_at``; False (the job
    waits, nothing lost) when the broker cannot be reached: the API's housekeeping sends it
    again later."""
    from shared.db.models import Job, utcnow

    try:
        enqueue_pipeline(app, job_id, first)
    except Exception as e:  # broker hiccup: the job is safe in the database
        log.warning("could not send job %s to the broker (%s); will retry", job_id, e)
        return False
    with db.session() as s:
        job = s.get(Job, job_id)
        if job is not None:
            job.enqueued_at = utcnow()
    return True

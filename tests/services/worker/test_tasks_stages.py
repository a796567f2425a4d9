"""The stage functions the tasks call, on SQLite and Postgres: real pipeline, real slicer.

Idempotency: a stage runs only in its own state; a redelivered reconstruct for a job still
reconstructing runs again and replaces the artifacts; one for a job past it does nothing.
"""

from __future__ import annotations

import json

import pytest
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.exc import OperationalError

from services.worker.jobs import Outcome, get_database, reconstruct_job, slice_job
from services.worker.tasks import backoff_s, is_transient
from shared.db.models import AuditEntry, StageRun
from shared.jobs import (
    apply_action,
    confirm_job,
    create_job,
    get_job,
    job_public,
    new_job_id,
    transition,
)
from shared.schemas.annotations import parse_annotations
from shared.schemas.job import JobStatus


@pytest.fixture(scope="module")
def synthetic():
    from services.worker.synth.scene import synthesize
    from shared.schemas.blank import BlankSpec
    from tests.services.api.conftest import SEED

    blank = next(BlankSpec.model_validate(b) for b in json.loads(SEED.read_text()) if b["name"] == "TRK-A")
    return synthesize(blank, seed=11, size=(640, 480))


def new_job(settings, synthetic, annotations=None) -> str:  # noqa: ANN001
    db = get_database(settings)
    job_id = new_job_id()
    d = settings.data_dir / "jobs" / job_id
    d.mkdir(parents=True)
    (d / "photo.jpg").write_bytes(synthetic.jpeg)
    with db.session() as s:
        create_job(s, job_id=job_id, owner="alice",
                   annotations=parse_annotations(annotations or synthetic.annotations), photo="photo.jpg")
    return job_id


def job(settings, job_id):  # noqa: ANN001
    with get_database(settings).session() as s:
        return job_public(get_job(s, job_id))


@pytest.mark.slow
def test_reconstruct_then_slice_records_artifacts_metrics_and_stage_times(any_settings, synthetic):
    db = get_database(any_settings)
    job_id = new_job(any_settings, synthetic)
    assert reconstruct_job(db, any_settings, job_id) == Outcome.done
    j = job(any_settings, job_id)
    # at ~7 px/mm the photo does not confirm these clicks: the job waits for a person (see test_review_stage)
    assert j.status == JobStatus.review and j.attempts == 1
    assert j.review.needs_review and j.review.predicted_max_deviation_mm > 0.1
    assert j.metrics.px_per_mm > 5 and j.metrics.volume_mm3 > 100
    assert set(j.artifacts) == {"key.stl", "points.ply", "curves.json", "rectified.png", "overlay.png",
                                "report.json", "suggested.json"}
    assert slice_job(db, any_settings, job_id) == Outcome.skipped  # the chain's next link waits too
    with db.session() as s:
        confirm_job(s, job_id, actor="olga")
    assert slice_job(db, any_settings, job_id) == Outcome.done
    j = job(any_settings, job_id)
    assert j.status == JobStatus.ready and "key.gcode" in j.artifacts
    assert j.metrics.layers > 5 and j.metrics.print_time_s > 10 and j.metrics.filament_g > 0
    for stage in ("submitted", "reconstructing", "review", "slicing"):
        assert j.stages[stage].started_at <= j.stages[stage].finished_at
    assert j.stages["ready"].started_at is not None
    gcode = (any_settings.data_dir / "jobs" / job_id / "key.gcode").read_text()
    assert gcode.count("\nG1 ") > 100
    report = json.loads((any_settings.data_dir / "jobs" / job_id / "report.json").read_text())
    assert report["slice"]["layers"] == j.metrics.layers
    assert report["vision"]["needs_review"] is True  # the slice step keeps the vision block
    with db.session() as s:
        runs = [(r.stage, r.outcome) for r in s.query(StageRun).filter_by(job_id=job_id).order_by(StageRun.id)]
    assert runs == [("reconstructing", "ok"), ("slicing", "ok")]
    # redelivered tasks for a job past their stage do nothing
    assert reconstruct_job(db, any_settings, job_id) == Outcome.skipped
    assert slice_job(db, any_settings, job_id) == Outcome.skipped
    assert job(any_settings, job_id).status == JobStatus.ready


def test_a_redelivered_reconstruct_runs_again_and_replaces_the_artifacts(sqlite_settings, synthetic):
    db = get_database(sqlite_settings)
    job_id = new_job(sqlite_settings, synthetic)
    with db.session() as s:  # a worker took it and died before finishing
        transition(s, get_job(s, job_id), JobStatus.reconstructing, actor="worker")
    stl = sqlite_settings.data_dir / "jobs" / job_id / "key.stl"
    stl.write_bytes(b"half a file from the dead worker")
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.done
    assert stl.read_bytes()[:5] != b"half " and stl.stat().st_size > 10_000
    with db.session() as s:
        actions = [a.action for a in s.query(AuditEntry).filter_by(job_id=job_id)]
    assert "restart:reconstructing" in actions


def test_a_user_error_fails_the_job_at_once_with_the_message(sqlite_settings, synthetic):
    db = get_database(sqlite_settings)
    ann = json.loads(json.dumps(synthetic.annotations))
    ann["corners"] = {"O": [100, 100], "P": [200, 100], "R": [300, 100], "Q": [400, 100]}  # collinear
    job_id = new_job(sqlite_settings, synthetic, ann)
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.failed
    j = job(sqlite_settings, job_id)
    assert j.status == JobStatus.failed and j.error.startswith("reconstructing: ")
    assert j.attempts == 1 and j.artifacts == []
    assert slice_job(db, sqlite_settings, job_id) == Outcome.skipped  # the chain's next link


def test_a_job_cancelled_while_its_stage_ran_stays_cancelled(sqlite_settings, synthetic, monkeypatch):
    db = get_database(sqlite_settings)
    job_id = new_job(sqlite_settings, synthetic)
    import services.worker.reconstruct.pipeline as pipeline

    real = pipeline.reconstruct_to_dir

    def cancel_midway(*a, **kw):  # noqa: ANN002, ANN003
        with db.session() as s:
            apply_action(s, job_id, "cancel", actor="alice")
        return real(*a, **kw)

    monkeypatch.setattr(pipeline, "reconstruct_to_dir", cancel_midway)
    assert reconstruct_job(db, sqlite_settings, job_id) == Outcome.skipped
    assert job(sqlite_settings, job_id).status == JobStatus.cancelled


@pytest.mark.parametrize(
    ("exc", "transient"),
    [
        (OperationalError("SELECT 1", {}, Exception("server closed the connection")), True),
        (BrokerError("broker connection lost"), True),
        (ConnectionRefusedError(), True),
        (ValueError("a bug"), False),
        (KeyError("k"), False),
    ],
)
def test_transient_errors_are_told_apart(exc, transient):
    assert is_transient(exc) is transient


def test_backoff_grows_and_is_capped():
    assert all(0.5 <= backoff_s(0) <= 1.0 for _ in range(20))
    assert all(backoff_s(10) <= 60 for _ in range(20))
    assert max(backoff_s(3) for _ in range(50)) > max(backoff_s(0) for _ in range(50))


class _Request:
    def __init__(self, retries: int):
        self.retries = retries


class _Retry(Exception):
    pass


class StageTaskDouble:
    """What ``_run`` uses of a bound Celery task: its app's settings, the retry count, ``retry``."""

    def __init__(self, settings, retries: int):  # noqa: ANN001
        self.app = type("App", (), {"keyprint_settings": settings})()
        self.request = _Request(retries)
        self.retried_with: dict | None = None

    def retry(self, **kwargs):  # noqa: ANN003
        self.retried_with = kwargs
        return _Retry()


def test_a_transient_error_retries_with_backoff_then_gives_up(sqlite_settings, synthetic):
    from services.worker.tasks import MAX_RETRIES, _run

    job_id = new_job(sqlite_settings, synthetic)

    def database_went_away(db, settings, job_id):  # noqa: ANN001
        raise OperationalError("UPDATE jobs", {}, Exception("server closed the connection unexpectedly"))

    task = StageTaskDouble(sqlite_settings, retries=2)
    with pytest.raises(_Retry):
        _run(task, JobStatus.reconstructing, job_id, database_went_away)
    assert 0 < task.retried_with["countdown"] <= 4 and task.retried_with["max_retries"] == MAX_RETRIES
    assert job(sqlite_settings, job_id).status == JobStatus.submitted  # nothing failed yet

    task = StageTaskDouble(sqlite_settings, retries=MAX_RETRIES)
    assert _run(task, JobStatus.reconstructing, job_id, database_went_away) == "failed"
    j = job(sqlite_settings, job_id)
    assert j.status == JobStatus.failed
    assert j.error.startswith(f"reconstructing: gave up after {MAX_RETRIES} retries: OperationalError")


def test_a_bug_fails_the_job_with_its_type_instead_of_retrying(sqlite_settings, synthetic):
    from services.worker.tasks import _run

    job_id = new_job(sqlite_settings, synthetic)

    def bug(db, settings, job_id):  # noqa: ANN001
        raise ZeroDivisionError("division by zero")

    task = StageTaskDouble(sqlite_settings, retries=0)
    assert _run(task, JobStatus.reconstructing, job_id, bug) == "failed"
    assert task.retried_with is None
    assert job(sqlite_settings, job_id).error == "reconstructing: internal error: ZeroDivisionError: division by zero"


def test_the_soft_time_limit_fails_the_job_naming_the_limit_the_message_carried(sqlite_settings, synthetic):
    """Celery raises SoftTimeLimitExceeded inside the stage (billiard checks about once a second)."""
    from celery.exceptions import SoftTimeLimitExceeded

    from services.worker.tasks import _run

    job_id = new_job(sqlite_settings, synthetic)

    def slow(db, settings, job_id):  # noqa: ANN001
        raise SoftTimeLimitExceeded()

    task = StageTaskDouble(sqlite_settings, retries=0)
    task.request.timelimit = (110.0, 30.0)
    assert _run(task, JobStatus.reconstructing, job_id, slow) == "failed"
    assert job(sqlite_settings, job_id).error == "reconstructing: took longer than the 30 s limit"

"""The job repository: every change of a job goes through here, with its audit row and event.

State changes are guarded updates (``UPDATE jobs ... WHERE id = :id AND status = :seen``): if
another process moved the job first, the update hits no row and the caller gets ``Conflict``, so
a late worker or a second operator can never overwrite a newer state. The rules themselves live
in the pure ``shared.jobstate``.
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from shared.db.models import AuditEntry, Job, StageRun, utcnow
from shared.errors import Conflict, NotFound
from shared.events import publish
from shared.jobstate import ON_PRINTER, action_target, check_transition
from shared.schemas.annotations import Annotations
from shared.schemas.job import (
    AuditRecord,
    JobMetrics,
    JobPublic,
    JobReview,
    JobStatus,
    PrintProgress,
    StageTimes,
)


def new_job_id() -> str:
    return uuid.uuid4().hex


def _aware(dt: datetime | None) -> datetime | None:
    """SQLite hands back naive datetimes; everything we store is UTC."""
    if dt is not None and dt.tzinfo is None:
        from datetime import UTC

        return dt.replace(tzinfo=UTC)
    return dt


def job_public(job: Job, *, suggestion: bool = False) -> JobPublic:
    """The job as the API shows it. ``suggestion``: include the suggested annotations (only the
    single-job answers carry them, so lists and events stay small)."""
    return JobPublic(
        id=job.id,
        status=JobStatus(job.status),
        blank=job.blank,
        owner=job.owner,
        printer=job.printer,
        created_at=_aware(job.created_at),
        updated_at=_aware(job.updated_at),
        stages={k: StageTimes.model_validate(v) for k, v in (job.stages or {}).items()},
        error=job.error,
        metrics=JobMetrics.model_validate(job.metrics or {}),
        progress=PrintProgress.model_validate(job.progress) if job.progress else None,
        artifacts=list(job.artifacts or []),
        attempts=job.attempts or 0,
        refine=True if job.refine is None else bool(job.refine),
        confirmed=bool(job.confirmed),
        review=JobReview.model_validate(job.review) if job.review else None,
        suggested_annotations=(job.suggested or None) if suggestion else None,
    )


def audit(
    session: Session,
    actor: str,
    action: str,
    *,
    job_id: str | None = None,
    printer: str | None = None,
    detail: str | None = None,
) -> None:
    session.add(AuditEntry(actor=actor, action=action, job_id=job_id, printer=printer, detail=detail))


def publish_job(session: Session, job: Job) -> None:
    publish(session, "job", job_public(job).model_dump(mode="json"))


def create_job(
    session: Session, *, job_id: str, owner: str, annotations: Annotations, photo: str,
    refine: bool = True, confirmed: bool = False,
) -> Job:
    """A submitted job. ``confirmed``: a person vouches for the annotations already (an operator's
    submission), so the job is never held for review."""
    now = utcnow()
    job = Job(
        id=job_id,
        status=JobStatus.submitted.value,
        blank=annotations.blank,
        owner=owner,
        annotations=annotations.model_dump(mode="json", exclude_none=True),
        photo=photo,
        created_at=now,
        updated_at=now,
        stages={JobStatus.submitted.value: {"started_at": now.isoformat(), "finished_at": None}},
        metrics={},
        artifacts=[],
        attempts=0,
        refine=refine,
        confirmed=confirmed,
    )
    session.add(job)
    session.flush()
    audit(session, owner, "submit", job_id=job_id,
          detail=f"blank {annotations.blank}" + ("" if refine else ", refinement off")
          + (", confirmed at submission" if confirmed else ""))
    publish_job(session, job)
    return job


def get_job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"no job {job_id!r}")
    return job


def list_jobs(
    session: Session,
    *,
    owner: str | None = None,
    status: JobStatus | None = None,
    limit: int = 50,
    offset: int = 0,
) -> tuple[list[Job], int]:
    """Newest first; ``owner`` restricts to one token name (submitters see only their own)."""
    q = select(Job)
    if owner is not None:
        q = q.where(Job.owner == owner)
    if status is not None:
        q = q.where(Job.status == status.value)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    rows = session.scalars(q.order_by(Job.created_at.desc(), Job.id).limit(limit).offset(offset))
    return list(rows), total


def _stages_after(stages: dict, current: str, target: str, now: datetime) -> dict:
    """Close the current stage and open the target's (``started_at``/``finished_at`` ISO text)."""
    out = {k: dict(v) for k, v in (stages or {}).items()}
    iso = now.isoformat()
    if current in out and out[current].get("finished_at") is None:
        out[current]["finished_at"] = iso
    if current == JobStatus.paused.value and target == JobStatus.printing.value and target in out:
        out[target]["finished_at"] = None  # resumed: the print started when it first started
        return out
    out[target] = {"started_at": iso, "finished_at": iso if JobStatus(target).terminal else None}
    return out


def transition(
    session: Session,
    job: Job,
    target: JobStatus,
    *,
    actor: str,
    detail: str | None = None,
    changes: dict[str, Any] | None = None,
    action: str | None = None,
) -> Job:
    """Move ``job`` to ``target`` if the state machine allows it and nobody moved it first.

    ``changes`` are extra column values written in the same guarded update. Raises ``Conflict``
    (nothing written) when the move does not fit.
    """
    current = JobStatus(job.status)
    check_transition(current, target)
    now = utcnow()
    values: dict[str, Any] = {
        "status": target.value,
        "updated_at": now,
        "stages": _stages_after(job.stages, current.value, target.value, now),
        **(changes or {}),
    }
    if target == JobStatus.submitted:  # a retry starts the stage record afresh
        values["stages"] = {target.value: {"started_at": now.isoformat(), "finished_at": None}}
    result = session.execute(
        update(Job)
        .where(Job.id == job.id, Job.status == current.value)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:
        session.refresh(job)
        raise Conflict(f"job {job.id} changed meanwhile; it is {job.status} now")
    session.refresh(job)
    audit(
        session,
        actor,
        action or f"status:{current.value}->{target.value}",
        job_id=job.id,
        printer=job.printer,
        detail=detail,
    )
    publish_job(session, job)
    return job


def apply_action(
    session: Session, job_id: str, action: str, *, actor: str, printer: str | None = None
) -> Job:
    """An operator's or owner's ``approve`` | ``cancel`` | ``retry`` (``Conflict`` if it doesn't fit)."""
    from shared.printer_registry import queue_command_for_job

    job = get_job(session, job_id)
    current = JobStatus(job.status)
    target = action_target(action, current)
    changes: dict[str, Any] = {}
    detail = None
    if action == "approve":
        changes = {"printer": printer, "queued_at": utcnow()}
        detail = f"for printer {printer}" if printer else "for any printer"
    elif action == "retry":
        changes = {"error": None, "progress": None, "metrics": {}, "artifacts": [],
                   "printer": None, "queued_at": None, "enqueued_at": None,
                   "review": None, "suggested": None}
    elif action == "cancel":
        changes = {"error": f"cancelled by {actor}"}
    if action == "cancel" and current in ON_PRINTER and job.printer:
        queue_command_for_job(session, job.printer, "cancel", actor=actor)
    return transition(session, job, target, actor=actor, detail=detail, changes=changes, action=action)


def confirm_job(
    session: Session, job_id: str, *, actor: str, annotations: Annotations | None = None
) -> Job:
    """A person's verdict on a job in review (``Conflict`` from any other status).

    Without ``annotations``: the suggestion stands, review → slicing (audit ``confirm``). With
    them (already validated against the blank and the photo): review → submitted with those
    annotations, the whole pipeline again (audit ``correct``). Either way the job is
    ``confirmed`` and never held for review again.
    """
    job = get_job(session, job_id)
    current = JobStatus(job.status)
    if annotations is None:
        target = action_target("confirm", current)
        review = job.review or {}
        detail = f"suggestion confirmed (confidence {review['confidence']:.2f})" if review.get(
            "confidence") is not None else "suggestion confirmed"
        return transition(session, job, target, actor=actor, action="confirm", detail=detail,
                          changes={"confirmed": True, "enqueued_at": None})
    target = action_target("correct", current)
    changes = {"confirmed": True, "blank": annotations.blank,
               "annotations": annotations.model_dump(mode="json", exclude_none=True),
               "error": None, "metrics": {}, "artifacts": [], "review": None, "suggested": None,
               "enqueued_at": None}
    return transition(session, job, target, actor=actor, action="correct",
                      detail="annotations corrected by a person", changes=changes)


def audit_records(session: Session, job_id: str) -> list[AuditRecord]:
    rows = session.scalars(
        select(AuditEntry).where(AuditEntry.job_id == job_id).order_by(AuditEntry.id)
    )
    return [AuditRecord(at=_aware(r.at), actor=r.actor, action=r.action, detail=r.detail) for r in rows]


def record_stage_run(
    session: Session, job_id: str, stage: str, outcome: str, started_at: datetime, finished_at: datetime
) -> None:
    session.add(
        StageRun(
            job_id=job_id,
            stage=stage,
            outcome=outcome,
            started_at=started_at,
            finished_at=finished_at,
            duration_s=(finished_at - started_at).total_seconds(),
        )
    )


def claim_next(session: Session, printer: str) -> Job | None:
    """Atomically take the oldest queued job this printer may print, or None.

    First an UPDATE of the printer's own row: on Postgres it row-locks the printer, on SQLite it
    takes the database's write lock, so two claims for one printer run one after the other and
    "no job already on this printer" stays true. Then the job: ``FOR UPDATE SKIP LOCKED`` on
    Postgres (concurrent claimers for other printers skip each other's candidate), and on both a
    guarded ``UPDATE ... WHERE status = 'queued'``.
    """
    from shared.db.models import Printer

    touched = session.execute(
        update(Printer).where(Printer.name == printer).values(last_seen=utcnow())
        .execution_options(synchronize_session=False)
    )
    if touched.rowcount != 1:
        raise NotFound(f"printer {printer!r} is not registered")
    busy = session.scalar(
        select(Job.id).where(Job.printer == printer, Job.status.in_([s.value for s in ON_PRINTER]))
    )
    if busy is not None:
        raise Conflict(f"printer {printer} is already printing job {busy}")
    for _ in range(5):
        candidate = session.scalar(
            select(Job)
            .where(
                Job.status == JobStatus.queued.value,
                (Job.printer.is_(None)) | (Job.printer == printer),
            )
            .order_by(Job.queued_at, Job.id)
            .limit(1)
            .with_for_update(skip_locked=True)
        )
        if candidate is None:
            return None
        try:
            job = transition(
                session,
                candidate,
                JobStatus.printing,
                actor=printer,
                action="claim",
                detail=f"printing on {printer}",
                changes={"printer": printer, "progress": None},
            )
        except Conflict:
            continue  # someone else took it between our read and our update
        session.execute(
            update(Printer).where(Printer.name == printer).values(job_id=job.id)
            .execution_options(synchronize_session=False)
        )
        return job
    return None

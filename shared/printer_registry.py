"""Printers as their daemons report them, the operator commands waiting for them, and staleness.

A daemon registers, then posts a status report twice a second; the reply carries the operator's
pending commands (each delivered once). A printer silent for ``printer_stale_s`` is offline and a
job printing on it ends ``interrupted``: we never guess that a print we cannot see went on.
Printer events are throttled to one a second per printer unless the state or job changes.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from shared.db.models import Job, Printer, PrinterCommandRow, utcnow
from shared.errors import Conflict, NotFound
from shared.events import publish
from shared.jobs import audit, get_job, publish_job, transition
from shared.jobstate import ON_PRINTER
from shared.schemas.job import (
    JobStatus,
    PrinterCommand,
    PrinterPublic,
    PrinterRegistration,
    PrinterState,
    PrinterStatusReport,
    PrintProgress,
    PrintResult,
    Temperatures,
)

EVENT_INTERVAL_S = 1.0

# Which printer states each operator command fits (emergency stop fits anything but offline).
COMMAND_FITS: dict[PrinterCommand, frozenset[PrinterState]] = {
    PrinterCommand.pause: frozenset({PrinterState.printing}),
    PrinterCommand.resume: frozenset({PrinterState.paused}),
    PrinterCommand.cancel: frozenset({PrinterState.printing, PrinterState.paused}),
    PrinterCommand.emergency_stop: frozenset(s for s in PrinterState if s != PrinterState.offline),
}


def _aware(dt: datetime | None) -> datetime | None:
    return dt.replace(tzinfo=UTC) if dt is not None and dt.tzinfo is None else dt


def printer_public(p: Printer) -> PrinterPublic:
    return PrinterPublic(
        name=p.name,
        state=PrinterState(p.state),
        temperatures=Temperatures.model_validate(p.temperatures or {}),
        job_id=p.job_id,
        progress=PrintProgress.model_validate(p.progress) if p.progress else None,
        firmware=p.firmware,
        port=p.port,
        last_seen=_aware(p.last_seen),
        error=p.error,
    )


def _publish_printer(session: Session, p: Printer) -> None:
    p.last_event_at = utcnow()
    session.flush()
    publish(session, "printer", printer_public(p).model_dump(mode="json"))


def get_printer(session: Session, name: str) -> Printer:
    p = session.scalar(select(Printer).where(Printer.name == name))
    if p is None:
        raise NotFound(f"no printer {name!r}")
    return p


def list_printers(session: Session) -> list[Printer]:
    return list(session.scalars(select(Printer).order_by(Printer.name)))


def _interrupt_jobs_on(session: Session, printer: str, reason: str, actor: str) -> list[str]:
    jobs = session.scalars(
        select(Job).where(Job.printer == printer, Job.status.in_([s.value for s in ON_PRINTER]))
    ).all()
    for job in jobs:
        transition(session, job, JobStatus.interrupted, actor=actor, detail=reason,
                   changes={"error": reason})
    return [j.id for j in jobs]


def register_printer(session: Session, reg: PrinterRegistration, *, actor: str) -> Printer:
    """Create or refresh the printer; a print still recorded on it was cut off by the restart."""
    p = session.scalar(select(Printer).where(Printer.name == reg.name))
    now = utcnow()
    if p is None:
        p = Printer(name=reg.name, state=PrinterState.connecting.value, temperatures={},
                    registered_at=now)
        session.add(p)
    p.port, p.baud, p.firmware = reg.port, reg.baud, reg.firmware
    p.state, p.job_id, p.progress, p.error = PrinterState.connecting.value, None, None, None
    p.registered_at, p.last_seen = now, now
    session.flush()
    _interrupt_jobs_on(session, reg.name, "printer daemon restarted during the print", actor)
    session.execute(  # commands for the previous daemon's print are moot now
        update(PrinterCommandRow)
        .where(PrinterCommandRow.printer == reg.name, PrinterCommandRow.delivered_at.is_(None))
        .values(delivered_at=now)
    )
    audit(session, actor, "register", printer=reg.name, detail=f"port {reg.port} @ {reg.baud}")
    _publish_printer(session, p)
    return p


def report_status(session: Session, name: str, report: PrinterStatusReport) -> list[PrinterCommand]:
    """Store a daemon's report, follow its pause/resume on the job, hand over pending commands."""
    p = get_printer(session, name)
    now = utcnow()
    changed = (p.state != report.state.value or p.job_id != report.job_id
               or p.error != report.error)
    p.state = report.state.value
    p.temperatures = report.temperatures.model_dump(mode="json")
    p.job_id = report.job_id
    p.progress = report.progress.model_dump(mode="json") if report.progress else None
    p.error = report.error
    if report.firmware:
        p.firmware = report.firmware
    p.last_seen = now
    session.flush()

    if report.job_id:
        job = session.get(Job, report.job_id)
        if job is not None and job.printer == name and JobStatus(job.status) in ON_PRINTER:
            status = JobStatus(job.status)
            if report.state == PrinterState.paused and status == JobStatus.printing:
                transition(session, job, JobStatus.paused, actor=name, detail="paused on the printer",
                           changes={"progress": p.progress})
            elif report.state == PrinterState.printing and status == JobStatus.paused:
                transition(session, job, JobStatus.printing, actor=name,
                           detail="resumed on the printer", changes={"progress": p.progress})
            elif report.progress is not None:
                job.progress = p.progress
                session.flush()
                if changed or _due(p.last_event_at, now):
                    publish_job(session, job)

    if changed or _due(p.last_event_at, now):
        _publish_printer(session, p)

    pending = session.scalars(
        select(PrinterCommandRow)
        .where(PrinterCommandRow.printer == name, PrinterCommandRow.delivered_at.is_(None))
        .order_by(PrinterCommandRow.id)
        .with_for_update(skip_locked=True)
    ).all()
    for c in pending:
        c.delivered_at = now
    session.flush()
    return [PrinterCommand(c.command) for c in pending]


def _due(last: datetime | None, now: datetime) -> bool:
    return last is None or (now - _aware(last)).total_seconds() >= EVENT_INTERVAL_S


def queue_command(session: Session, name: str, command: PrinterCommand, *, actor: str) -> None:
    """An operator's pause | resume | cancel | emergency-stop, for the daemon's next report."""
    p = get_printer(session, name)
    state = PrinterState(p.state)
    if state not in COMMAND_FITS[command]:
        raise Conflict(f"printer {name} is {state.value}; {command.value} does not fit")
    queue_command_for_job(session, name, command.value, actor=actor)
    if command in (PrinterCommand.cancel, PrinterCommand.emergency_stop) and p.job_id:
        job = session.get(Job, p.job_id)
        if job is not None and JobStatus(job.status) in ON_PRINTER:
            reason = "cancelled by the operator" if command == PrinterCommand.cancel else "emergency stop"
            target = JobStatus.cancelled if command == PrinterCommand.cancel else JobStatus.failed
            transition(session, job, target, actor=actor, detail=reason,
                       changes={"error": f"{reason} ({actor})"})


def queue_command_for_job(session: Session, name: str, command: str, *, actor: str) -> None:
    session.add(PrinterCommandRow(printer=name, command=command, actor=actor))
    audit(session, actor, f"printer:{command}", printer=name)
    session.flush()


def print_result(session: Session, job_id: str, result: PrintResult, *, actor: str) -> JobStatus:
    """How the daemon says the print ended; a job already ended (cancelled by us) keeps its status."""
    job = get_job(session, job_id)
    status = JobStatus(job.status)
    if status.terminal:
        return status
    if status not in ON_PRINTER:
        raise Conflict(f"job {job_id} is {status.value}, not on a printer")
    target = JobStatus(result.result)
    metrics = dict(job.metrics or {})
    if result.elapsed_s is not None:
        metrics["actual_print_s"] = result.elapsed_s
    transition(session, job, target, actor=actor, detail=result.reason,
               changes={"error": result.reason if target != JobStatus.completed else None,
                        "metrics": metrics})
    return target


def sweep_stale(session: Session, stale_s: float) -> list[str]:
    """Printers silent for ``stale_s`` go offline and their jobs end interrupted; returns the names."""
    cutoff = utcnow() - timedelta(seconds=stale_s)
    stale = session.scalars(
        select(Printer).where(
            Printer.state != PrinterState.offline.value,
            Printer.last_seen < cutoff,
        ).with_for_update(skip_locked=True)
    ).all()
    for p in stale:
        p.state, p.job_id, p.progress = PrinterState.offline.value, None, None
        p.error = "printer daemon stopped reporting"
        session.flush()
        if _interrupt_jobs_on(session, p.name, "printer daemon stopped reporting", "system"):
            # if the daemon was only cut off from us, its printer must not go on with a print we
            # have declared interrupted: it gets a cancel with its next report
            queue_command_for_job(session, p.name, PrinterCommand.cancel.value, actor="system")
        audit(session, "system", "offline", printer=p.name, detail=f"no report for {stale_s:g} s")
        _publish_printer(session, p)
    return [p.name for p in stale]

"""What the Celery tasks do, as plain functions: open a session, load the job, run a stage, store.

The reconstruction stage first improves the annotations from the photo (issue 7,
``services.worker.vision``): refinement of the clicks unless the job turned it off, automatic
curves or corners when the annotations leave them out. When the photo does not confirm the
result well enough (``vision["needs_review"]``) the job waits in ``review`` for a person, unless
a person already confirmed or corrected it.

Idempotent by construction: a stage runs only when the job is in the state that calls for it
(``submitted``/``reconstructing`` for reconstruct, ``slicing`` for slice). A redelivered task for a
job already past its stage, cancelled or failed does nothing; one for a job still in its stage (its
worker died) runs the stage again, and the new artifacts replace the old atomically. Every
state change is a guarded update, so a job cancelled while the stage ran stays cancelled.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from datetime import datetime
from enum import StrEnum
from pathlib import Path

from sqlalchemy import update

from shared.blanks import get_blank
from shared.config import Settings
from shared.db import Database, open_database
from shared.db.models import Job, utcnow
from shared.errors import Conflict
from shared.jobs import audit, publish_job, record_stage_run, transition
from shared.schemas.annotations import parse_annotations
from shared.schemas.job import ARTIFACTS, JobStatus

log = logging.getLogger(__name__)
WORKER = "worker"
RECONSTRUCT_OUTPUTS = ("key.stl", "points.ply", "curves.json", "rectified.png", "overlay.png", "report.json",
                       "suggested.json")


class Outcome(StrEnum):
    done = "done"  # the stage ran and the job moved on
    failed = "failed"  # a user error (or a give-up) failed the job
    skipped = "skipped"  # not this stage's turn: past it, cancelled, gone


_databases: dict[tuple[int, str], Database] = {}


def get_database(settings: Settings) -> Database:
    """One Database per process (an engine must not cross a fork)."""
    key = (os.getpid(), settings.resolved_database_url)
    db = _databases.get(key)
    if db is None:
        db = _databases[key] = open_database(settings)
    return db


def job_dir(settings: Settings, job_id: str) -> Path:
    return settings.data_dir / "jobs" / job_id


def _present(directory: Path) -> list[str]:
    return [name for name in ARTIFACTS if (directory / name).is_file()]


def _begin(db: Database, job_id: str, stage: JobStatus, before: JobStatus | None) -> Job | None:
    """Enter ``stage`` (from ``before``), or restart it after a redelivery; None if it is not its turn."""
    with db.session() as s:
        job = s.get(Job, job_id)
        if job is None:
            log.warning("job %s does not exist; dropping its %s task", job_id, stage.value)
            return None
        status = JobStatus(job.status)
        now = utcnow()
        if before is not None and status == before:
            try:
                extra = {"attempts": (job.attempts or 0) + 1} if stage == JobStatus.reconstructing else {}
                transition(s, job, stage, actor=WORKER, changes={"enqueued_at": now, "error": None, **extra})
            except Conflict:
                return None
        elif status == stage:
            stages = {k: dict(v) for k, v in (job.stages or {}).items()}
            stages[stage.value] = {"started_at": now.isoformat(), "finished_at": None}
            hit = s.execute(
                update(Job).where(Job.id == job_id, Job.status == stage.value)
                .values(stages=stages, enqueued_at=now, updated_at=now)
                .execution_options(synchronize_session=False)
            ).rowcount
            if hit != 1:
                return None
            s.refresh(job)
            if before is not None:  # reconstruct seen again: its first worker is gone
                audit(s, WORKER, f"restart:{stage.value}", job_id=job_id,
                      detail="task delivered again (a worker died or lost the broker)")
            publish_job(s, job)
        else:
            return None
        s.expunge(job)
        return job


def _finish(
    db: Database,
    job_id: str,
    stage: JobStatus,
    target: JobStatus,
    started: datetime,
    *,
    metrics: dict,
    artifacts: list[str],
    outcome: str = "ok",
    error: str | None = None,
    extra: dict | None = None,
) -> Outcome:
    with db.session() as s:
        record_stage_run(s, job_id, stage.value, outcome, started, utcnow())
        job = s.get(Job, job_id)
        allowed = {stage, JobStatus.submitted} if target == JobStatus.failed else {stage}
        if job is None or JobStatus(job.status) not in allowed:
            log.info("job %s left %s while it ran; result dropped", job_id, stage.value)
            return Outcome.skipped
        merged = {**(job.metrics or {}), **{k: v for k, v in metrics.items() if v is not None}}
        changes = {"metrics": merged, "artifacts": artifacts, "enqueued_at": utcnow(), **(extra or {})}
        if error is not None:
            changes["error"] = error
        try:
            transition(s, job, target, actor=WORKER, detail=error, changes=changes)
        except Conflict:
            return Outcome.skipped
    return Outcome.failed if target == JobStatus.failed else Outcome.done


def fail_stage(db: Database, job_id: str, stage: JobStatus, message: str, started: datetime,
               directory: Path, outcome: str = "user_error") -> Outcome:
    """Fail the job (if it is still in ``stage``, or had not even begun it) with ``message``.

    What it produced stays listed.
    """
    return _finish(db, job_id, stage, JobStatus.failed, started, metrics={},
                   artifacts=_present(directory), outcome=outcome, error=f"{stage.value}: {message}")


def review_summary(vision: dict, auto: list[str]) -> dict:
    """The job's ``review`` block (``JobReview``) from the vision report.

    A corner's or curve's confidence is the lowest of what measured it: the refinement's and,
    when it was found without clicks, the automatic proposal's.
    """
    corners = {n: c["confidence"] for n, c in (vision.get("corners") or {}).items()}
    for n, c in ((vision.get("auto_corners") or {}).get("confidence") or {}).items():
        corners[n] = round(min(corners.get(n, 1.0), c), 3)
    curves = {n: c["confidence"] for n, c in (vision.get("curves") or {}).items()}
    for n, a in (vision.get("auto") or {}).items():
        curves[n] = round(min(curves.get(n, 1.0), a["confidence"]), 3)
    codes = [d["code_string"] for d in (vision.get("bitting") or {}).values() if d.get("code_string")]
    return {
        "confidence": vision.get("confidence"),
        "needs_review": bool(vision.get("needs_review")),
        "predicted_max_deviation_mm": vision.get("predicted_max_deviation_mm"),
        "corners": corners,
        "curves": curves,
        "code": " / ".join(codes) if codes else None,
        "auto": auto,
    }


SUGGESTION_TOLERANCE_PX = 0.25


def suggestion(annotations, tolerance_px: float = SUGGESTION_TOLERANCE_PX) -> dict:  # noqa: ANN001 - Annotations
    """The improved annotations as a person would click them: corners to a thousandth of a pixel,
    each curve simplified (Douglas-Peucker) to within ``tolerance_px`` of the refined one.

    The refinement samples a curve every half pixel (thousands of points); a person confirming
    or correcting the suggestion needs its bends, and the reconstruction already used the dense
    curve. A quarter pixel is well under what the photo's edges can tell.
    """
    import cv2
    import numpy as np

    data = annotations.model_dump(mode="json", exclude_none=True)
    for name, p in (data.get("corners") or {}).items():
        data["corners"][name] = [round(v, 3) for v in p]
    for name, pts in (data.get("curves") or {}).items():
        if len(pts) > 2:
            pts = cv2.approxPolyDP(np.asarray(pts, np.float32).reshape(-1, 1, 2), tolerance_px, False)
            pts = pts.reshape(-1, 2).tolist()
        data["curves"][name] = [[round(float(v), 2) for v in p] for p in pts]
    return data


def reconstruct_job(db: Database, settings: Settings, job_id: str) -> Outcome:
    """submitted → reconstructing → review | slicing, into DATA/jobs/<id>/.

    The annotations are improved from the photo first (``improve_annotations``: refinement
    unless the job has ``refine`` off, automatic curves/corners where the annotations leave them
    out), then reconstructed; ``suggested.json`` holds the improved annotations and report.json
    the ``vision`` block. Low confidence (and no person's confirmation yet) → ``review``.
    ``UserError`` (e.g. degenerate corners, a blank the automatic modes cannot serve) fails the
    job with its message; anything else propagates for the task to retry or report.
    """
    from services.worker.reconstruct.photo import load_photo, read_photo_bytes
    from services.worker.reconstruct.pipeline import ReconstructOptions, reconstruct_to_dir
    from services.worker.vision.annotate import auto_modes, improve_annotations
    from shared.errors import UserError
    from shared.files import atomic_write_text

    job = _begin(db, job_id, JobStatus.reconstructing, JobStatus.submitted)
    if job is None:
        return Outcome.skipped
    directory = job_dir(settings, job_id)
    started = utcnow()
    refine = True if job.refine is None else bool(job.refine)
    try:
        with db.session() as s:
            annotations = parse_annotations(job.annotations)
            blank = get_blank(s, job.blank)
        auto_curves, auto_corners = auto_modes(annotations, blank)
        photo = read_photo_bytes(directory / job.photo)
        image = load_photo(photo, settings.max_megapixels)  # decoded once, for both steps
        better, vision = improve_annotations(
            image, annotations, blank, refine=refine, auto_curves=auto_curves, auto_corners=auto_corners)
        report = reconstruct_to_dir(
            photo, better, blank, directory,
            ReconstructOptions(max_megapixels=settings.max_megapixels, threads=settings.worker_threads),
            report_extra={"vision": vision}, image=image,
        )
    except UserError as e:
        return fail_stage(db, job_id, JobStatus.reconstructing, str(e), started, directory)
    suggested = suggestion(better)
    atomic_write_text(directory / "suggested.json", json.dumps(suggested) + "\n")
    auto = ["corners", "curves"] if auto_corners else ["curves"] if auto_curves else []
    review = review_summary(vision, auto)
    metrics = {
        "px_per_mm": report.get("photo_px_per_mm") or report.get("px_per_mm"),
        "volume_mm3": (report.get("mesh") or {}).get("volume_mm3"),
        "confidence": vision.get("confidence"),
    }
    held = review["needs_review"] and not job.confirmed
    artifacts = [a for a in _present(directory) if a != "key.gcode"]
    return _finish(db, job_id, JobStatus.reconstructing, JobStatus.review if held else JobStatus.slicing,
                   started, metrics=metrics, artifacts=artifacts,
                   extra={"review": review, "suggested": suggested})


def slice_job(db: Database, settings: Settings, job_id: str) -> Outcome:
    """slicing → ready: key.stl → key.gcode with the default printer profile.

    The G-code is written to a temporary file beside its final place and renamed over it, so a
    re-run (redelivery) replaces it atomically and a reader never sees half a file.
    """
    try:
        from services.worker.slicer import slice_to_file
    except ImportError:  # the package's export may lag its module
        from services.worker.slicer.files import slice_to_file
    from services.worker.slicer.pipeline import SliceOptions
    from shared.errors import UserError
    from shared.printer_profiles import default_profile

    job = _begin(db, job_id, JobStatus.slicing, None)
    if job is None:
        return Outcome.skipped
    directory = job_dir(settings, job_id)
    started = utcnow()
    stage_dir = Path(tempfile.mkdtemp(dir=directory, prefix=".slice-"))
    try:
        with db.session() as s:
            profile = default_profile(s)
        summary = slice_to_file(directory / "key.stl", stage_dir / "key.gcode", profile,
                                SliceOptions(threads=settings.worker_threads))
        os.replace(stage_dir / "key.gcode", directory / "key.gcode")
    except UserError as e:
        return fail_stage(db, job_id, JobStatus.slicing, str(e), started, directory)
    finally:
        shutil.rmtree(stage_dir, ignore_errors=True)
    _merge_report(directory, summary, profile.name)
    metrics = {
        "print_time_s": summary.time_s,
        "filament_mm": summary.filament_mm,
        "filament_g": summary.filament_g,
        "layers": summary.layers,
    }
    return _finish(db, job_id, JobStatus.slicing, JobStatus.ready, started,
                   metrics=metrics, artifacts=_present(directory))


def _merge_report(directory: Path, summary, profile_name: str) -> None:  # noqa: ANN001
    """Add the slice summary to report.json (rewritten atomically)."""
    from shared.files import atomic_write_text

    path = directory / "report.json"
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        report = {}
    report["slice"] = {"profile": profile_name, **summary.model_dump(mode="json")}
    atomic_write_text(path, json.dumps(report, indent=2) + "\n")

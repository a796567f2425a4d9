"""``/api/jobs``: submit a photo + annotations, read jobs, their artifacts and audit, approve/cancel/retry,
confirm or correct a job in review."""

from __future__ import annotations

import logging
import shutil
from typing import Annotated

from fastapi import APIRouter, Body, File, Form, HTTPException, Query, Request, UploadFile
from fastapi.responses import FileResponse

from services.api.deps import (
    ChangeableJob,
    CurrentToken,
    Operator,
    PrinterToken,
    ReadableJob,
    SessionDep,
    SettingsDep,
    Submitter,
)
from services.api.uploads import MB, check_annotations, check_photo, read_upload_sync
from shared.auth import Role
from shared.files import atomic_write_bytes
from shared.jobs import (
    apply_action,
    audit_records,
    confirm_job,
    create_job,
    job_public,
    list_jobs,
    new_job_id,
)
from shared.printer_registry import get_printer, print_result
from shared.schemas.job import (
    ARTIFACTS,
    ApproveRequest,
    AuditRecord,
    ConfirmRequest,
    JobList,
    JobPublic,
    JobStatus,
    PrintResult,
)

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api/jobs", tags=["jobs"])

MEDIA_TYPES = {
    ".stl": "model/stl",
    ".ply": "application/octet-stream",
    ".json": "application/json",
    ".png": "image/png",
    ".gcode": "text/x-gcode",
    ".jpg": "image/jpeg",
    ".tif": "image/tiff",
    ".bmp": "image/bmp",
    ".webp": "image/webp",
}


def enqueue(request: Request, job_id: str, first: str = "reconstruct") -> None:
    """Send the job's pipeline (from stage ``first``); if the broker is down the job stays unsent
    and the sweeper retries."""
    from services.worker.celery_app import send_job

    send_job(request.app.state.celery, request.app.state.db, job_id, first)


@router.post("", status_code=201, response_model=JobPublic, summary="Submit a photo and its annotations")
def submit_job(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    who: Submitter,
    photo: Annotated[UploadFile, File(description="the key's photo (JPEG, PNG, TIFF, BMP, WebP)")],
    annotations: Annotated[str, Form(description="the annotations JSON: the blank, and the corners and "
                                     "curves, or only the corners (automatic curves), or only the "
                                     "blank (automatic corners and curves) where the blank allows it")],
    refine: Annotated[bool, Form(description="snap the clicks to the photo's edges (false: the "
                                 "paper's method, the clicks as given)")] = True,
    confirmed: Annotated[bool, Form(description="a person has checked these annotations: the job is "
                                    "never held for review (operators and admins only)")] = False,
) -> JobPublic:
    if confirmed and not who.can(Role.operator):
        raise HTTPException(403, "only operators and admins may submit a job as confirmed "
                            "(a confirmed job is never held for review)")
    data = read_upload_sync(photo, int(settings.max_upload_mb * MB), "photo")
    checked = check_photo(data, settings.max_megapixels)
    job_id = new_job_id()
    job_dir = settings.data_dir / "jobs" / job_id
    name = f"photo.{checked.suffix}"
    # The slow parts (decoding above, writing and syncing the file here) come before the first
    # query, so a database connection is held only for the few statements below: under a burst
    # of uploads the pool serves every request instead of timing out behind the disk.
    try:
        atomic_write_bytes(job_dir / name, checked.data)
        parsed, _blank = check_annotations(session, annotations, checked)
        job = create_job(session, job_id=job_id, owner=who.name, annotations=parsed, photo=name,
                         refine=refine, confirmed=confirmed)
        public = job_public(job)
        session.commit()
    except BaseException:
        session.rollback()
        shutil.rmtree(job_dir, ignore_errors=True)
        raise
    session.close()  # the connection goes back to the pool before the broker round trip
    enqueue(request, job_id)
    return public


@router.get("", response_model=JobList, summary="List jobs, newest first (submitters: their own)")
def get_jobs(
    session: SessionDep,
    who: Submitter,
    status: Annotated[JobStatus | None, Query()] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> JobList:
    owner = who.name if who.role == Role.submitter else None
    rows, total = list_jobs(session, owner=owner, status=status, limit=limit, offset=offset)
    return JobList(items=[job_public(j) for j in rows], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", response_model=JobPublic,
            summary="One job, with its suggested annotations (lists and events leave them out)")
def get_job(job: ReadableJob) -> JobPublic:
    return job_public(job, suggestion=True)


@router.get(
    "/{job_id}/artifacts/{name}",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 404: {"description": "not produced yet"}},
    summary="Download an artifact (key.stl, key.gcode, ...) or the uploaded photo",
)
def get_artifact(job: ReadableJob, who: CurrentToken, settings: SettingsDep, name: str) -> FileResponse:
    if name != "photo" and name not in ARTIFACTS:
        raise HTTPException(404, f"no artifact {name!r}; artifacts: photo, {', '.join(ARTIFACTS)}")
    if who.role == Role.printer and name != "key.gcode":
        raise HTTPException(403, "printer tokens may only fetch key.gcode")
    file_name = job.photo if name == "photo" else name
    path = settings.data_dir / "jobs" / job.id / file_name
    if (name != "photo" and name not in (job.artifacts or [])) or not path.is_file():
        raise HTTPException(404, f"job {job.id} has no {name} (status {job.status})")
    return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix, "application/octet-stream"),
                        filename=f"{job.id[:8]}-{file_name}")


@router.get("/{job_id}/audit", response_model=list[AuditRecord])
def get_audit(job: ReadableJob, session: SessionDep, who: Submitter) -> list[AuditRecord]:
    return audit_records(session, job.id)


@router.post("/{job_id}/approve", response_model=JobPublic, summary="ready → queued (operator)")
def approve(
    job: ReadableJob,
    session: SessionDep,
    who: Operator,
    body: Annotated[ApproveRequest | None, Body()] = None,
) -> JobPublic:
    printer = body.printer if body else None
    if printer is not None:
        get_printer(session, printer)  # 404 for a printer nobody registered
    changed = apply_action(session, job.id, "approve", actor=who.name, printer=printer)
    session.commit()
    return job_public(changed)


@router.post("/{job_id}/cancel", response_model=JobPublic, summary="cancel (owner or operator)")
def cancel(job: ChangeableJob, session: SessionDep, who: Submitter) -> JobPublic:
    changed = apply_action(session, job.id, "cancel", actor=who.name)
    session.commit()
    return job_public(changed)


@router.post("/{job_id}/retry", response_model=JobPublic,
             summary="failed | cancelled | interrupted → submitted, runs the pipeline again")
def retry(request: Request, job: ChangeableJob, session: SessionDep, who: Submitter) -> JobPublic:
    changed = apply_action(session, job.id, "retry", actor=who.name)
    session.commit()
    public = job_public(changed)  # what the retry did: a worker may take the job at once
    enqueue(request, job.id)
    return public


@router.post(
    "/{job_id}/confirm", response_model=JobPublic,
    summary="review → slicing (confirm the suggestion) or, with annotations, review → submitted",
)
def confirm(
    request: Request,
    job: ChangeableJob,
    session: SessionDep,
    settings: SettingsDep,
    who: Submitter,
    body: Annotated[ConfirmRequest | None, Body()] = None,
) -> JobPublic:
    """The owner's or an operator's verdict on a job in review.

    No body (or ``{}``): the suggested annotations stand and the job goes on to slicing. With
    ``{"annotations": {...}}`` (validated like an upload, against the job's photo): the job runs
    the whole pipeline again with those annotations. Either way it is never held again.
    """
    from services.api.uploads import CheckedPhoto
    from services.worker.reconstruct.photo import photo_info
    from shared.jobstate import action_target

    corrected = None
    if body is not None and body.annotations is not None:
        action_target("correct", JobStatus(job.status))  # 409 before any validation
        path = settings.data_dir / "jobs" / job.id / job.photo
        info = photo_info(path.read_bytes(), settings.max_megapixels)
        photo = CheckedPhoto(data=b"", suffix=path.suffix.lstrip("."), width=info.width, height=info.height)
        corrected, _blank = check_annotations(session, body.annotations, photo)
    changed = confirm_job(session, job.id, actor=who.name, annotations=corrected)
    session.commit()
    public = job_public(changed, suggestion=True)  # what the verdict did, before a worker moves on
    enqueue(request, job.id, "reconstruct" if corrected is not None else "slice")
    return public


@router.post("/{job_id}/print-result", summary="how the print ended (printer daemon)")
def post_print_result(
    job: ReadableJob, session: SessionDep, who: PrinterToken, body: PrintResult
) -> dict:
    status = print_result(session, job.id, body, actor=who.name)
    session.commit()
    return {"id": job.id, "status": status.value}

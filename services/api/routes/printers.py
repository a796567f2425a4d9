"""``/api/printers``: the farm view, operator control, and the daemon's register/claim/status calls."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from services.api.deps import CurrentToken, Operator, PrinterToken, SessionDep, SettingsDep
from shared.jobs import claim_next, job_public
from shared.printer_registry import (
    get_printer,
    list_printers,
    printer_public,
    queue_command,
    register_printer,
    report_status,
    sweep_stale,
)
from shared.schemas.job import (
    ClaimResponse,
    CommandAccepted,
    PrinterCommand,
    PrinterPublic,
    PrinterRegistration,
    PrinterStatusReply,
    PrinterStatusReport,
)

router = APIRouter(prefix="/api/printers", tags=["printers"])


@router.get("", response_model=list[PrinterPublic])
def get_printers(session: SessionDep, settings: SettingsDep, who: CurrentToken) -> list[PrinterPublic]:
    if sweep_stale(session, settings.printer_stale_s):
        session.commit()
    return [printer_public(p) for p in list_printers(session)]


@router.post("/register", response_model=PrinterPublic, summary="a daemon announces its printer")
def register(body: PrinterRegistration, session: SessionDep, who: PrinterToken) -> PrinterPublic:
    p = register_printer(session, body, actor=who.name)
    session.commit()
    return printer_public(p)


@router.get("/{name}", response_model=PrinterPublic)
def get_one(name: str, session: SessionDep, settings: SettingsDep, who: CurrentToken) -> PrinterPublic:
    if sweep_stale(session, settings.printer_stale_s):
        session.commit()
    return printer_public(get_printer(session, name))


@router.post(
    "/{name}/claim",
    response_model=ClaimResponse,
    responses={204: {"description": "nothing queued for this printer"}},
    summary="take the next queued job (atomic)",
)
def claim(name: str, session: SessionDep, who: PrinterToken) -> ClaimResponse | Response:
    job = claim_next(session, name)
    if job is None:
        session.rollback()
        return Response(status_code=204)
    session.commit()
    return ClaimResponse(job=job_public(job), gcode_url=f"/api/jobs/{job.id}/artifacts/key.gcode")


@router.post("/{name}/status", response_model=PrinterStatusReply, summary="the daemon's 2 Hz report")
def status(name: str, body: PrinterStatusReport, session: SessionDep, who: PrinterToken) -> PrinterStatusReply:
    commands = report_status(session, name, body)
    session.commit()
    return PrinterStatusReply(commands=commands)


@router.post(
    "/{name}/{command}",
    status_code=202,
    response_model=CommandAccepted,
    summary="pause | resume | cancel | emergency-stop (operator); delivered with the next report",
)
def command(name: str, command: PrinterCommand, session: SessionDep, who: Operator) -> JSONResponse:
    queue_command(session, name, command, actor=who.name)
    session.commit()
    return JSONResponse(CommandAccepted(printer=name, command=command).model_dump(mode="json"),
                        status_code=202)

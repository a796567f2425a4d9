"""Request dependencies: the settings, a database session, the caller's token, role checks.

Routes write ``session: SessionDep`` and ``who: Annotated[Principal, require_role(Role.operator)]``;
the ownership rule (submitters see only their own jobs) is one dependency, ``ReadableJob``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from datetime import timedelta
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from shared.auth import Role, authenticate, has_role
from shared.config import Settings
from shared.db import Database
from shared.db.models import Job, utcnow
from shared.jobs import get_job

_bearer = HTTPBearer(auto_error=False, description="an API token: `Authorization: Bearer kp_...`")
LAST_USED_RESOLUTION = timedelta(seconds=60)  # don't write on every request (daemons post at 2 Hz)


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's id, name (the identity jobs are owned by) and role."""

    token_id: int
    name: str
    role: Role

    def can(self, role: Role) -> bool:
        return has_role(self.role, role)


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_database(request: Request) -> Database:
    return request.app.state.db


async def get_session(db: Annotated[Database, Depends(get_database)]) -> AsyncIterator[Session]:
    """A session per request; routes that write call ``session.commit()`` before answering.

    An async generator on purpose: FastAPI runs a sync generator's cleanup through a one-thread
    limiter, so under load (200 concurrent uploads) finished requests could not give their
    connections back while new ones held every pool slot waiting for one. Closing here, on the
    event loop, returns the connection as soon as the route is done (a session without a
    connection costs nothing to create, so the loop is not blocked on I/O to open one).
    """
    session = db.sessions()
    try:
        yield session
    finally:
        session.close()


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
DatabaseDep = Annotated[Database, Depends(get_database)]
SessionDep = Annotated[Session, Depends(get_session)]


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(401, message, headers={"WWW-Authenticate": "Bearer"})


def get_principal(
    db: DatabaseDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    if creds is None or creds.scheme.lower() != "bearer" or not creds.credentials:
        raise _unauthorized("missing bearer token (Authorization: Bearer <token>)")
    with db.session() as s:
        row = authenticate(s, creds.credentials)
        if row is None:
            raise _unauthorized("invalid or revoked token")
        now = utcnow()
        last = row.last_used_at
        if last is not None and last.tzinfo is None:
            last = last.replace(tzinfo=now.tzinfo)
        if last is None or now - last > LAST_USED_RESOLUTION:
            row.last_used_at = now
        return Principal(token_id=row.id, name=row.name, role=Role(row.role))


CurrentToken = Annotated[Principal, Depends(get_principal)]


def require_role(role: Role):
    """A dependency: the caller, if its role includes ``role``; else 403."""

    def check(who: CurrentToken) -> Principal:
        if not who.can(role):
            raise HTTPException(403, f"this needs the {role.value} role; your token is {who.role.value}")
        return who

    check.__name__ = f"require_{role.value}"
    return Depends(check)


Submitter = Annotated[Principal, require_role(Role.submitter)]
Operator = Annotated[Principal, require_role(Role.operator)]
PrinterToken = Annotated[Principal, require_role(Role.printer)]


def readable_job(
    session: SessionDep,
    who: CurrentToken,
    job_id: Annotated[str, Path(min_length=1, max_length=64)],
) -> Job:
    """The job, if the caller may see it: operators all, printers all (read-only), submitters their own.

    Someone else's job answers 404, like a job that does not exist, so ids cannot be probed.
    """
    job = get_job(session, job_id)
    if who.role == Role.submitter and job.owner != who.name:
        raise HTTPException(404, f"no job {job_id!r}")
    return job


ReadableJob = Annotated[Job, Depends(readable_job)]


def owned_or_operator(job: ReadableJob, who: CurrentToken) -> Job:
    """For cancel/retry: the job's owner or an operator (printers may not)."""
    if who.role == Role.printer:
        raise HTTPException(403, "printer tokens cannot change jobs this way")
    return job


ChangeableJob = Annotated[Job, Depends(owned_or_operator)]

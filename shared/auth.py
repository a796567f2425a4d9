"""API tokens and roles.

A token is ``kp_`` + 32 random bytes (url-safe base64). Only its sha256 is stored: the secret has
256 bits of entropy, so a slow password hash would add nothing. Roles are ranked for people
(admin ⊇ operator ⊇ submitter); the printer role is separate and only reaches printer endpoints.
"""

from __future__ import annotations

import hashlib
import secrets
from enum import StrEnum

from sqlalchemy import select
from sqlalchemy.orm import Session

from shared.db.models import ApiToken, utcnow
from shared.errors import NotFound, UserError

TOKEN_PREFIX = "kp_"


class Role(StrEnum):
    submitter = "submitter"
    operator = "operator"
    admin = "admin"
    printer = "printer"


_RANK = {Role.submitter: 1, Role.operator: 2, Role.admin: 3}


def has_role(actual: Role | str, required: Role | str) -> bool:
    """Whether a token of role ``actual`` may do what needs ``required``."""
    actual, required = Role(actual), Role(required)
    if Role.printer in (actual, required):
        return actual == required or (required == Role.printer and actual == Role.admin)
    return _RANK[actual] >= _RANK[required]


def generate_secret() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def parse_role(text: str) -> Role:
    try:
        return Role(text)
    except ValueError:
        raise UserError(
            f"unknown role {text!r}; roles: {', '.join(r.value for r in Role)}"
        ) from None


def create_token(session: Session, role: Role | str, name: str | None = None) -> tuple[ApiToken, str]:
    """Store a new token; returns the row and the secret (shown once, never stored)."""
    role = parse_role(role.value if isinstance(role, Role) else role)
    if name is not None and not (1 <= len(name) <= 64):
        raise UserError("token name must be 1 to 64 characters")
    secret = generate_secret()
    row = ApiToken(name=name or f"{role.value}-{secrets.token_hex(3)}", role=role.value,
                   token_hash=hash_secret(secret))
    session.add(row)
    session.flush()
    return row, secret


def authenticate(session: Session, secret: str) -> ApiToken | None:
    """The live token for ``secret``, or None (unknown or revoked)."""
    if not secret.startswith(TOKEN_PREFIX):
        return None
    row = session.scalar(select(ApiToken).where(ApiToken.token_hash == hash_secret(secret)))
    if row is None or row.revoked_at is not None:
        return None
    return row


def list_tokens(session: Session) -> list[ApiToken]:
    return list(session.scalars(select(ApiToken).order_by(ApiToken.id)))


def revoke_token(session: Session, token_id: int) -> ApiToken:
    row = session.get(ApiToken, token_id)
    if row is None:
        raise NotFound(f"no token with id {token_id}")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.flush()
    return row

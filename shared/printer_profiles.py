"""Printer profiles in the database: look up by name, the default, and validated edits.

The row's ``settings`` column holds a ``PrinterProfile`` as JSON; the row's ``name`` mirrors it.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from shared.db.models import PrinterProfile as ProfileRow
from shared.errors import NotFound, UserError
from shared.schemas.printer_profile import EDITABLE_FIELDS, PrinterProfile


def _to_schema(row: ProfileRow) -> PrinterProfile:
    return PrinterProfile.model_validate({**row.settings, "name": row.name})


def list_profiles(session: Session) -> list[tuple[PrinterProfile, bool]]:
    """Every profile with whether it is the default, by name."""
    rows = session.scalars(select(ProfileRow).order_by(ProfileRow.name)).all()
    return [(_to_schema(r), bool(r.is_default)) for r in rows]


def get_profile(session: Session, name: str | None = None) -> PrinterProfile:
    """The named profile, or the default one when ``name`` is None."""
    if name is None:
        return default_profile(session)
    row = session.scalar(select(ProfileRow).where(ProfileRow.name == name))
    if row is None:
        names = ", ".join(p.name for p, _ in list_profiles(session)) or "none"
        raise NotFound(f"no printer profile named {name!r} (have: {names})")
    return _to_schema(row)


def default_profile(session: Session) -> PrinterProfile:
    row = session.scalar(select(ProfileRow).where(ProfileRow.is_default.is_(True)))
    if row is None:
        row = session.scalar(select(ProfileRow).order_by(ProfileRow.id))
    if row is None:
        raise NotFound("there are no printer profiles in the database")
    return _to_schema(row)


def parse_assignment(text: str) -> tuple[str, Any]:
    """``key=value`` from the command line: the value as JSON when it parses, else a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"{text!r}: expected key=value")
    if key not in EDITABLE_FIELDS:
        raise UserError(f"unknown printer profile setting {key!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw.replace("\\n", "\n")
    return key, value


def update_profile(session: Session, name: str, changes: dict[str, Any]) -> PrinterProfile:
    """Apply validated changes to a stored profile; a changed value stops being an estimate."""
    row = session.scalar(select(ProfileRow).where(ProfileRow.name == name))
    if row is None:
        get_profile(session, name)  # raises NotFound with the list of names
    for key in changes:
        if key not in EDITABLE_FIELDS:
            raise UserError(f"unknown printer profile setting {key!r}")
    data = {**row.settings, "name": row.name, **changes}
    if "estimates" not in changes:
        data["estimates"] = [e for e in data.get("estimates", []) if e not in changes]
    try:
        profile = PrinterProfile.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "profile"
        raise UserError(f"printer profile {name}: {where}: {err['msg']}") from None
    row.settings = profile.model_dump(mode="json")
    session.flush()
    return profile


def add_profile(session: Session, profile: PrinterProfile, *, default: bool = False) -> PrinterProfile:
    """Store a new profile (``Conflict``-free: an existing name is an error)."""
    if session.scalar(select(ProfileRow).where(ProfileRow.name == profile.name)) is not None:
        raise UserError(f"a printer profile named {profile.name!r} already exists")
    if default:
        for r in session.scalars(select(ProfileRow)).all():
            r.is_default = False
    session.add(ProfileRow(name=profile.name, settings=profile.model_dump(mode="json"), is_default=default))
    session.flush()
    return profile


def set_default(session: Session, name: str) -> None:
    get_profile(session, name)
    for r in session.scalars(select(ProfileRow)).all():
        r.is_default = r.name == name
    session.flush()

"""Change events for ``GET /api/events``: rows in the ``events`` table, written with the change.

Workers and printer daemons change state in other processes; the SSE endpoint tails this table, so
an event exists exactly when its change was committed. On Postgres, ids from a sequence can commit
out of order (a reader may see id 7 before id 6 is visible and then skip 6 for good), so ``publish``
takes a transaction-scoped advisory lock first: event-writing transactions commit in id order.
SQLite writers are serialised anyway.
"""

from __future__ import annotations

from datetime import timedelta

from sqlalchemy import delete, select, text
from sqlalchemy.orm import Session

from shared.db.models import EventRow, utcnow

_EVENTS_LOCK = 0x6B6576  # 'kev'


def publish(session: Session, kind: str, data: dict) -> None:
    """Record an event of ``kind`` ("job" | "printer") in the caller's transaction."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _EVENTS_LOCK})
    session.add(EventRow(kind=kind, data=data))
    session.flush()


def events_after(session: Session, last_id: int, limit: int = 500) -> list[EventRow]:
    """Events with id > ``last_id``, oldest first."""
    return list(
        session.scalars(
            select(EventRow).where(EventRow.id > last_id).order_by(EventRow.id).limit(limit)
        )
    )


def latest_event_id(session: Session) -> int:
    return session.scalar(select(EventRow.id).order_by(EventRow.id.desc()).limit(1)) or 0


def prune_events(session: Session, retention_s: float) -> int:
    """Drop events older than the replay window; returns how many went."""
    cutoff = utcnow() - timedelta(seconds=retention_s)
    return session.execute(delete(EventRow).where(EventRow.created_at < cutoff)).rowcount or 0

"""Engines and sessions; opening a database migrates it to the newest schema first."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session, sessionmaker

from shared.config import Settings
from shared.errors import UserError


def make_engine(url: str, *, pool_size: int = 10, max_overflow: int = 40) -> Engine:
    """An engine for any SQLAlchemy URL; SQLite gets WAL and a busy timeout for many processes.

    The pool must cover every thread that may hold a connection at once (FastAPI runs sync routes
    on 40 threads): a smaller pool makes requests queue for connections behind each other.
    """
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise UserError(f"database URL {url!r} is not a valid SQLAlchemy URL") from None
    if parsed.drivername.startswith("postgresql") and parsed.drivername == "postgresql":
        parsed = parsed.set(drivername="postgresql+psycopg")
    if parsed.drivername.startswith("sqlite"):
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            parsed,
            connect_args={"timeout": 30, "check_same_thread": False},
            pool_size=pool_size,
            max_overflow=max_overflow,
        )

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record):  # noqa: ANN001
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        return engine
    return create_engine(parsed, pool_pre_ping=True, pool_size=pool_size, max_overflow=max_overflow)


@dataclass
class Database:
    engine: Engine
    sessions: sessionmaker[Session]

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session that commits on success and rolls back on any error."""
        s = self.sessions()
        try:
            yield s
            s.commit()
        except BaseException:
            s.rollback()
            raise
        finally:
            s.close()

    @property
    def is_postgres(self) -> bool:
        return self.engine.dialect.name == "postgresql"


def open_database(settings: Settings, *, seed: bool = True) -> Database:
    """Connect, apply migrations, and seed the bundled blanks and profiles into an empty database."""
    from shared.db.migrate import upgrade

    settings.ensure_dirs()
    engine = make_engine(
        settings.resolved_database_url,
        pool_size=settings.db_pool_size,
        max_overflow=settings.db_max_overflow,
    )
    upgrade(engine)
    db = Database(engine, sessionmaker(engine, expire_on_commit=False))
    if seed:
        from shared.seed import seed_database

        seed_database(db, settings)
    return db

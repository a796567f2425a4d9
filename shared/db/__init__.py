"""The database: SQLAlchemy 2 models and Alembic migrations, on SQLite or Postgres."""

from shared.db.session import Database, make_engine, open_database

__all__ = ["Database", "make_engine", "open_database"]

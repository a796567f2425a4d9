"""Fixtures that start or connect to real services.

A test that needs Postgres or Redis fails (never skips) when the service is not reachable: the
suite is only green when it really ran against them.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from shared.config import Settings
from tests.harness import fresh_postgres_database

PG_HOST = os.environ.get("KEYPRINT_TEST_PG_HOST", "127.0.0.1")
PG_PORT = int(os.environ.get("KEYPRINT_TEST_PG_PORT", "5432"))
REDIS_URL = os.environ.get("KEYPRINT_TEST_REDIS_URL", "redis://127.0.0.1:6379")
REPO = Path(__file__).resolve().parents[1]


def _reachable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=2):
            return True
    except OSError:
        return False


def require_service(name: str, host: str, port: int) -> None:
    if not _reachable(host, port):
        pytest.fail(f"{name} is not reachable at {host}:{port}; this test needs the real service")


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    d = tmp_path / "data"
    d.mkdir()
    return d


@pytest.fixture
def sqlite_settings(data_dir: Path) -> Settings:
    return Settings(data_dir=data_dir)


@pytest.fixture
def pg_url() -> str:
    """A fresh, empty Postgres database for this test, dropped afterwards."""
    require_service("Postgres", PG_HOST, PG_PORT)
    with fresh_postgres_database(PG_HOST, PG_PORT) as url:
        yield url


@pytest.fixture
def pg_settings(data_dir: Path, pg_url: str) -> Settings:
    return Settings(data_dir=data_dir, database_url=pg_url)


@pytest.fixture(params=["sqlite", "postgres"])
def any_settings(request, data_dir: Path) -> Settings:
    """The same test on SQLite and on Postgres."""
    if request.param == "sqlite":
        return Settings(data_dir=data_dir)
    return Settings(data_dir=data_dir, database_url=request.getfixturevalue("pg_url"))


@pytest.fixture
def redis_url() -> str:
    require_service("Redis", "127.0.0.1", 6379)
    return REDIS_URL


@pytest.fixture
def cli_env(tmp_path: Path) -> dict[str, str]:
    """Environment for running ``keyprint`` as a subprocess against a temporary data dir."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("KEYPRINT_")}
    env["KEYPRINT_DATA_DIR"] = str(tmp_path / "cli-data")
    return env

"""Settings come from KEYPRINT_ environment variables, with embedded defaults."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from shared.config import Settings


def test_defaults_are_embedded(monkeypatch, tmp_path):
    for var in ("KEYPRINT_DATA_DIR", "KEYPRINT_DATABASE_URL", "KEYPRINT_BROKER_URL"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)
    s = Settings()
    assert s.data_dir == (tmp_path / "data").resolve()
    assert s.resolved_database_url == f"sqlite:///{tmp_path.resolve() / 'data' / 'keyprint.db'}"
    assert s.resolved_broker_url.startswith("sqla+sqlite:///")


def test_environment_overrides(monkeypatch, tmp_path):
    monkeypatch.setenv("KEYPRINT_DATA_DIR", str(tmp_path / "elsewhere"))
    monkeypatch.setenv("KEYPRINT_DATABASE_URL", "postgresql://u@h/db")
    monkeypatch.setenv("KEYPRINT_MAX_UPLOAD_MB", "5")
    s = Settings()
    assert s.data_dir == Path(tmp_path / "elsewhere").resolve()
    assert s.resolved_database_url == "postgresql://u@h/db"
    assert s.max_upload_mb == 5


def test_bad_values_are_refused(monkeypatch):
    monkeypatch.setenv("KEYPRINT_MAX_UPLOAD_MB", "-1")
    with pytest.raises(ValidationError, match="max_upload_mb"):
        Settings()

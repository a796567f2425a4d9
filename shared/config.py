"""Settings in one typed place: every knob is a ``KEYPRINT_`` environment variable.

Build them once (``get_settings()``) at a service's edge and pass them in; the pure cores never
read settings.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="KEYPRINT_", extra="ignore")

    data_dir: Path = Field(default=Path("./data"), description="SQLite database and all artifacts")
    database_url: str | None = Field(
        default=None, description="any SQLAlchemy URL; default SQLite in the data dir"
    )
    broker_url: str | None = Field(
        default=None, description="Celery broker; default an embedded SQLite broker in the data dir"
    )
    max_upload_mb: float = Field(default=25.0, gt=0)
    worker_threads: int = Field(
        default=1, ge=1, le=64,
        description="threads one Celery worker process uses for a job (OpenCV and the pipeline's "
        "overlapping stages); 1 lets worker processes scale with the cores instead of contending",
    )
    db_pool_size: int = Field(
        default=10, ge=1, description="connections kept open per process (Postgres)"
    )
    db_max_overflow: int = Field(
        default=40, ge=0,
        description="extra connections under load; pool + overflow should cover the API's 40 threads",
    )
    max_megapixels: float = Field(default=100.0, gt=0)
    # job service (API, workers, daemons)
    broker_visibility_timeout_s: float = Field(
        default=120.0, gt=0, description="Redis: an unacked task is redelivered after this long"
    )
    celery_queue: str = Field(
        default="keyprint", min_length=1, description="the Celery queue (separates farms on one Redis)"
    )
    task_soft_time_limit_s: float = Field(default=90.0, gt=0, description="a stage's soft limit")
    task_time_limit_s: float = Field(default=110.0, gt=0, description="a stage's hard limit")
    printer_stale_s: float = Field(
        default=10.0, gt=0, description="a printer silent this long is offline"
    )
    event_retention_s: float = Field(default=3600.0, gt=0, description="SSE replay window")

    @field_validator("data_dir")
    @classmethod
    def _absolute(cls, v: Path) -> Path:
        return v.expanduser().resolve()

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{self.data_dir / 'keyprint.db'}"

    @property
    def resolved_broker_url(self) -> str:
        return self.broker_url or f"sqla+sqlite:///{self.data_dir / 'broker.db'}"

    def ensure_dirs(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()

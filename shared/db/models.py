"""Tables. Every service imports its models from here, so there is one schema and one migration line.

Add a table here and a migration under ``migrations/versions`` (linear: each ``down_revision`` is the
previous head).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, Boolean, DateTime, Float, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class Blank(Base):
    """A key blank: the paper's database row (dimensions + the reference image's path)."""

    __tablename__ = "blanks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    cut: Mapped[str] = mapped_column(String(16))
    length: Mapped[float] = mapped_column(Float)
    width: Mapped[float] = mapped_column(Float)
    thickness: Mapped[float] = mapped_column(Float)
    rib_thickness: Mapped[float | None] = mapped_column(Float, nullable=True)
    handle_length: Mapped[float] = mapped_column(Float)
    handle_width: Mapped[float] = mapped_column(Float)
    division: Mapped[float | None] = mapped_column(Float, nullable=True)
    profile: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    bitting: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    reference_image: Mapped[str | None] = mapped_column(Text, nullable=True)
    manufacturer: Mapped[str | None] = mapped_column(String(128), nullable=True)
    notes: Mapped[str | None] = mapped_column(Text, nullable=True)
    estimates: Mapped[list[Any]] = mapped_column(JSON, default=list)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class PrinterProfile(Base):
    """A printer's slicing and motion settings (the slicer's ``PrinterProfile`` schema as JSON)."""

    __tablename__ = "printer_profiles"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    settings: Mapped[dict[str, Any]] = mapped_column(JSON)
    is_default: Mapped[bool] = mapped_column(Boolean, default=False)
    updated_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, onupdate=utcnow
    )

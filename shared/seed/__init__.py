"""Bundled seed data: key blanks (seeded by migration 0002) and printer profiles."""

from __future__ import annotations

import json
from pathlib import Path

from sqlalchemy import func, select

from shared.config import Settings

SEED_DIR = Path(__file__).resolve().parent


def seed_database(db, settings: Settings) -> None:  # noqa: ANN001 - Database, avoids an import cycle
    """Give every blank a reference image and, while there are no printer profiles, the bundled ones."""
    from shared.blanks import ensure_all_reference_images
    from shared.db.models import PrinterProfile

    with db.session() as s:
        ensure_all_reference_images(s, settings)
        profiles = SEED_DIR / "printer_profiles.json"
        if profiles.is_file() and not s.scalar(select(func.count()).select_from(PrinterProfile)):
            for i, p in enumerate(json.loads(profiles.read_text())):
                s.add(PrinterProfile(name=p["name"], settings=p, is_default=(i == 0)))

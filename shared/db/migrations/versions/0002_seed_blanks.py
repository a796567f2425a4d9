"""Seed the bundled key blanks (once per database; removing one later is the user's choice).

Revision ID: 0002
Revises: 0001
"""

import json
from datetime import UTC, datetime
from pathlib import Path

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

SEED = Path(__file__).resolve().parents[3] / "seed" / "blanks.json"


def upgrade() -> None:
    from shared.blanks import row_values
    from shared.schemas.blank import BlankSpec

    json_cols = {"profile", "bitting", "estimates"}
    names = (
        "name", "cut", "length", "width", "thickness", "rib_thickness", "handle_length",
        "handle_width", "division", "profile", "bitting", "reference_image", "manufacturer",
        "notes", "estimates", "created_at",
    )
    blanks = sa.table(
        "blanks",
        *(sa.column(c, sa.JSON() if c in json_cols else sa.DateTime(timezone=True) if c == "created_at" else None) for c in names),
    )
    now = datetime.now(UTC)
    rows = [
        {**row_values(BlankSpec.model_validate(b)), "created_at": now}
        for b in json.loads(SEED.read_text())
    ]
    op.bulk_insert(blanks, rows)


def downgrade() -> None:
    names = [b["name"] for b in json.loads(SEED.read_text())]
    op.execute(sa.text("DELETE FROM blanks WHERE name IN :n").bindparams(sa.bindparam("n", expanding=True)).params(n=names))

"""Key blanks and printer profiles.

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "blanks",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("cut", sa.String(16), nullable=False),
        sa.Column("length", sa.Float, nullable=False),
        sa.Column("width", sa.Float, nullable=False),
        sa.Column("thickness", sa.Float, nullable=False),
        sa.Column("rib_thickness", sa.Float, nullable=True),
        sa.Column("handle_length", sa.Float, nullable=False),
        sa.Column("handle_width", sa.Float, nullable=False),
        sa.Column("division", sa.Float, nullable=True),
        sa.Column("profile", sa.JSON, nullable=True),
        sa.Column("bitting", sa.JSON, nullable=True),
        sa.Column("reference_image", sa.Text, nullable=True),
        sa.Column("manufacturer", sa.String(128), nullable=True),
        sa.Column("notes", sa.Text, nullable=True),
        sa.Column("estimates", sa.JSON, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_blanks_name", "blanks", ["name"], unique=True)
    op.create_table(
        "printer_profiles",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("settings", sa.JSON, nullable=False),
        sa.Column("is_default", sa.Boolean, nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_printer_profiles_name", "printer_profiles", ["name"], unique=True)


def downgrade() -> None:
    op.drop_table("printer_profiles")
    op.drop_table("blanks")

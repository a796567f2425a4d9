"""Review of automatic and refined annotations (issue 7): refine, confirmed, review, suggested on jobs.

The new status ``review`` needs no schema change (``jobs.status`` is a plain string).

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("refine", sa.Boolean, nullable=False, server_default=sa.true()))
        batch.add_column(sa.Column("confirmed", sa.Boolean, nullable=False, server_default=sa.false()))
        batch.add_column(sa.Column("review", sa.JSON, nullable=True))
        batch.add_column(sa.Column("suggested", sa.JSON, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        for column in ("suggested", "review", "confirmed", "refine"):
            batch.drop_column(column)

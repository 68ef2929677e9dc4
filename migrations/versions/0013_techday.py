"""The lab's settings: certificate branding, the approval policy and recalibration intervals.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION. Adds a table only.

Revision ID: 0013_techday
Revises: 0012_multiproc
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0013_techday"
down_revision = "0012_multiproc"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "lab_settings",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("lab_name", sa.String(200), nullable=True),
        sa.Column("accreditation", sa.String(200), nullable=True),
        sa.Column("signatory", sa.String(200), nullable=True),
        sa.Column("address", sa.String(400), nullable=True),
        sa.Column("logo", sa.LargeBinary, nullable=True),
        sa.Column("logo_type", sa.String(32), nullable=True),
        sa.Column("four_eyes", sa.Boolean, nullable=True),
        sa.Column("recalibration_days", sa.Integer, nullable=True),
        sa.Column("model_recalibration_days", JSON, nullable=True),
        sa.Column("updated_by", sa.String(120), nullable=True),
        sa.Column("updated_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_lab_settings"),
    )


def downgrade() -> None:
    op.drop_table("lab_settings")

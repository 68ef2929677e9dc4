"""Vehicle writes that undo another (``vehicle_writes.undoes_id``).

Written by hand; names follow imulab.app.db.NAMING_CONVENTION. Adds a nullable column only.

Revision ID: 0017_vehicle_undo
Revises: 0016_certpdf
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op

revision = "0017_vehicle_undo"
down_revision = "0016_certpdf"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("vehicle_writes") as b:
        b.add_column(sa.Column("undoes_id", sa.Integer, nullable=True))
        b.create_foreign_key("fk_vehicle_writes_undoes_id_vehicle_writes", "vehicle_writes", ["undoes_id"], ["id"],
                             ondelete="RESTRICT")
    op.create_index("ix_vehicle_writes_undoes_id", "vehicle_writes", ["undoes_id"])
    op.create_index("ix_vehicle_writes_device", "vehicle_writes", ["device"])


def downgrade() -> None:
    op.drop_index("ix_vehicle_writes_device", table_name="vehicle_writes")
    op.drop_index("ix_vehicle_writes_undoes_id", table_name="vehicle_writes")
    with op.batch_alter_table("vehicle_writes") as b:
        b.drop_constraint("fk_vehicle_writes_undoes_id_vehicle_writes", type_="foreignkey")
        b.drop_column("undoes_id")

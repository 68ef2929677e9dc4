"""The sample blobs are stored out of line as they are, without PostgreSQL's own compression.

``captures.data``, ``recording_chunks.data`` and ``procedure_captures.data`` are
compressed (zlib) or stored raw by the application already: raw where its probe
found compression would save little (float64 noise). PostgreSQL's default
``EXTENDED`` storage then runs pglz over each value before moving it out of line,
and on raw float64 bytes pglz reads the whole value before it gives up.
``EXTERNAL`` moves it out of line at once. A rate-table calibration's 24
captures (48 kB each, stored raw) in one transaction, bench/blob_storage.py,
2026-12-18: backend CPU 8.0 -> 5.5 ms (median of 6 alternated rounds, load
2.6), the same WAL and the same stored bytes.
Only new values are affected; SQLite has no such setting (a no-op there).

Written by hand. Revision ID: 0019_blob_storage
Revises: 0018_audit_head
Create Date: 2026-12-18
"""
from alembic import op

revision = "0019_blob_storage"
down_revision = "0018_audit_head"
branch_labels = None
depends_on = None

TABLES = ("captures", "recording_chunks", "procedure_captures")


def _set(storage: str) -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table in TABLES:
        op.execute(f"ALTER TABLE {table} ALTER COLUMN data SET STORAGE {storage}")


def upgrade() -> None:
    _set("EXTERNAL")


def downgrade() -> None:
    _set("EXTENDED")

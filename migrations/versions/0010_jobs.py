"""The job engine's tables (procrastinate), on PostgreSQL only, in their own schema.

procrastinate's own schema (``procrastinate/sql/schema.sql`` of the pinned
version) is applied into the PostgreSQL schema ``procrastinate``, so the
application's schema (``public``) holds exactly the ORM's tables (the
models-vs-migrations test compares those) and ``downgrade`` drops the engine's
tables, types and functions in one statement. procrastinate's connections set
``search_path`` to that schema (imulab.app.job_engine). SQLite has no job
engine: the server runs its jobs itself, so nothing is created there.

A procrastinate upgrade that changes its schema comes with a new migration
applying its ``sql/migrations`` scripts (the dependency is pinned to one minor
version in pyproject.toml for that reason).

Revision ID: 0010_jobs
Revises: 0009_login_throttle
Create Date: 2026-12-17
"""
from alembic import op

revision = "0010_jobs"
down_revision = "0009_login_throttle"
branch_labels = None
depends_on = None

SCHEMA = "procrastinate"


def upgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql":
        return
    from procrastinate.schema import SchemaManager

    # The driver's own cursor, without parameters: the script has many statements and % signs.
    cur = bind.connection.cursor()
    try:
        cur.execute(f"CREATE SCHEMA {SCHEMA}")
        cur.execute("SELECT current_setting('search_path')")
        previous = cur.fetchone()[0]
        cur.execute(f"SELECT set_config('search_path', '{SCHEMA}', true)")
        cur.execute(SchemaManager.get_schema())
        # Later migrations in this transaction work in the application's schema again.
        cur.execute("SELECT set_config('search_path', %s, true)", (previous,))
    finally:
        cur.close()


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute(f"DROP SCHEMA IF EXISTS {SCHEMA} CASCADE")

"""The hand-written migrations build exactly the ORM's schema, and come back down."""

import sqlalchemy as sa

from imulab.app.db import downgrade, head_revision, make_engine, upgrade
from imulab.app.models import Base


def _tables(url):
    eng = make_engine(url)
    try:
        return set(sa.inspect(eng).get_table_names()) - {"alembic_version"}
    finally:
        eng.dispose()


def test_upgrade_head_then_downgrade_base(fresh_database):
    upgrade(fresh_database)
    assert _tables(fresh_database) == set(Base.metadata.tables)
    downgrade(fresh_database, "base")
    assert _tables(fresh_database) == set()
    upgrade(fresh_database)  # and up again: downgrade left nothing behind
    assert _tables(fresh_database) == set(Base.metadata.tables)


def test_migrations_match_models(fresh_database):
    """No drift between migrations and models (alembic's autogenerate finds nothing to do)."""
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    try:
        with eng.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True})
            diff = compare_metadata(ctx, Base.metadata)
    finally:
        eng.dispose()
    assert diff == [], diff


def test_head_is_current(engine):
    from imulab.app.db import current_revision

    assert current_revision(engine) == head_revision()


def test_constraint_names_follow_convention(fresh_database):
    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    try:
        insp = sa.inspect(eng)
        assert insp.get_pk_constraint("units")["name"] in ("pk_units", None)  # SQLite does not keep PK names
        uqs = {u["name"] for u in insp.get_unique_constraints("units")}
        assert "uq_units_serial" in uqs
        fks = {f["name"] for f in insp.get_foreign_keys("calibrations")}
        assert "fk_calibrations_unit_id_units" in fks
    finally:
        eng.dispose()


def test_sample_blobs_are_stored_out_of_line_uncompressed_on_postgresql(fresh_database):
    """The application compresses the sample blobs itself (0019): PostgreSQL must not run pglz over them again."""
    import pytest

    if not fresh_database.startswith("postgresql"):
        pytest.skip("column storage is PostgreSQL's")
    columns = ("captures", "recording_chunks", "procedure_captures")

    def storage():
        eng = make_engine(fresh_database)
        try:
            with eng.connect() as c:
                rows = c.execute(sa.text(
                    "SELECT c.relname, a.attstorage FROM pg_attribute a JOIN pg_class c ON c.oid = a.attrelid "
                    "WHERE a.attname = 'data' AND c.relname = ANY(:t)"), {"t": list(columns)}).all()
                return dict(rows)
        finally:
            eng.dispose()

    upgrade(fresh_database)
    assert storage() == {t: "e" for t in columns}  # EXTERNAL
    downgrade(fresh_database, "0018_audit_head")
    assert storage() == {t: "x" for t in columns}  # EXTENDED, the default

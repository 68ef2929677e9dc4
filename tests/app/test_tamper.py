"""Records that cannot be rewritten unnoticed (issue 11, "Trust").

Each raw-SQL attack of the issue is performed through the engine, as someone with the database
URL (or the SQLite file) would: it is either refused by the database or found by
``imulab audit verify`` / ``GET /api/audit/verify``, which names the first broken entry.
"""

from __future__ import annotations

import json
import uuid

import numpy as np
import pytest
import sqlalchemy as sa

from imulab.core import sim

from ..conftest import is_postgres

FS, SECONDS = 100.0, 2.0
sqlite_only = pytest.mark.skipif(is_postgres(), reason="SQLite's REPLACE and foreign_keys pragma")
postgres_only = pytest.mark.skipif(not is_postgres(), reason="PostgreSQL's TRUNCATE")


# --------------------------------------------------------------------------- helpers
def _unit(client, h):
    serial = f"TM-{uuid.uuid4().hex[:8]}"
    assert client.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=h).status_code == 201
    return serial


def _calibrate(client, h, serial, seed=3):
    caps = sim.six_face_captures(sim.ImuModel.gx3_25(seed), fs=FS, seconds=SECONDS, rng=np.random.default_rng(seed))
    r = client.post(f"/api/units/{serial}/accel-calibrations",
                    json={"rate_hz": FS, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}},
                    headers=h)
    assert r.status_code == 201, r.text
    return r.json()


def _approve(client, h, cal_id):
    r = client.post(f"/api/calibrations/{cal_id}/approve", headers=h)
    assert r.status_code == 200, r.text
    return r.json()


def _refused(connection, sql, **params) -> str:
    with pytest.raises(sa.exc.IntegrityError) as ei:
        with connection.begin_nested():
            connection.execute(sa.text(sql), params)
    return str(ei.value)


def _verify(client, auth) -> dict:
    r = client.get("/api/audit/verify", headers=auth("supervisor"))
    assert r.status_code == 200, r.text
    return r.json()


def _disable(connection, table: str, trigger: str, pg_trigger: str) -> None:
    """What an attacker with the file (SQLite) or a superuser (PostgreSQL) does first."""
    if is_postgres():
        connection.exec_driver_sql(f"ALTER TABLE {table} DISABLE TRIGGER {pg_trigger}")
    else:
        connection.exec_driver_sql(f"DROP TRIGGER {trigger}")


@pytest.fixture()
def approved(client, auth, unit):
    """An approved calibration (and its unit's draft successor)."""
    cal = _calibrate(client, auth("fixture"), unit)
    _approve(client, auth("supervisor"), cal["id"])
    return cal


def _events(connection, unit_serial=None):
    q = "SELECT id, seq, action, prev_hash, hash FROM audit_events"
    if unit_serial:
        return connection.execute(sa.text(q + " WHERE unit_serial = :u ORDER BY seq"), {"u": unit_serial}).all()
    return connection.execute(sa.text(q + " ORDER BY seq")).all()


def test_trust_triggers_exist_at_head(engine):
    from importlib import util

    from imulab.app.db import MIGRATIONS

    spec = util.spec_from_file_location("m0006", MIGRATIONS / "versions" / "0006_trust.py")
    mig = util.module_from_spec(spec)
    spec.loader.exec_module(mig)
    with engine.connect() as c:
        if engine.dialect.name == "postgresql":
            names = {r[0] for r in c.exec_driver_sql("SELECT tgname FROM pg_trigger WHERE NOT tgisinternal")}
            expected = set(mig.PG_TRIGGERS)
        else:
            names = {r[0] for r in c.exec_driver_sql("SELECT name FROM sqlite_master WHERE type = 'trigger'")}
            expected = set(mig.SQLITE_TRIGGERS) | {"trg_calibrations_approve"}
    assert expected <= names, expected - names


# --------------------------------------------------------------------------- the hashing rule
def test_fast_canonical_form_is_rfc8785():
    """chain.canonical takes json.dumps where that prints RFC 8785's bytes; 3000 random documents agree."""
    from imulab.app.audit.chain import canonical, jsonable
    from imulab.app.signing.service import canonical_json

    rng = np.random.default_rng(11)
    alphabet = ["a", "Z", "0", " ", '"', "\\", "\n", "\t", "\x00", "\x1f", "\x7f", "\u00e9", "\u2028", "\ufeff",
                "\U0001f600", "\ue000", "/"]

    def text():
        return "".join(rng.choice(alphabet) for _ in range(rng.integers(0, 6)))

    def value(depth):
        k = rng.integers(0, 9 if depth < 3 else 6)
        if k == 0:
            return text()
        if k == 1:
            return int(rng.integers(-2**62, 2**62)) if rng.random() < 0.2 else int(rng.integers(-1000, 1000))
        if k == 2:
            return float(rng.choice([0.0, -0.0, 1.0, 21.0, 2.0**53, 1e21, 1e-7, 0.1, -2.5e-300, 123456.789,
                                     float("nan"), float("inf"), rng.normal() * 10.0 ** rng.integers(-12, 25)]))
        if k == 3:
            return [None, True, False][rng.integers(0, 3)]
        if k in (4, 5):
            return None
        if k in (6, 7):
            return {text(): value(depth + 1) for _ in range(rng.integers(0, 4))}
        return [value(depth + 1) for _ in range(rng.integers(0, 4))]

    for _ in range(3000):
        doc = {"detail": value(0), "at": "2026-12-17T04:00:00.000000Z", "seq": int(rng.integers(1, 10**6))}
        assert canonical(doc) == canonical_json(jsonable(doc)), doc


# --------------------------------------------------------------------------- who reads the log
@pytest.mark.parametrize("role,status", [("fixture", 403), ("technician", 403), ("supervisor", 200), ("admin", 200)])
def test_audit_log_is_for_supervisors_and_admins(client, auth, role, status):
    assert client.get("/api/audit", headers=auth(role)).status_code == status
    assert client.get("/api/audit/verify", headers=auth(role)).status_code == status


# --------------------------------------------------------------------------- the untouched trail
def test_untouched_trail_is_intact_and_chained(client, auth, unit, connection):
    first = _calibrate(client, auth("fixture"), unit)
    _approve(client, auth("supervisor"), first["id"])
    second = _calibrate(client, auth("fixture"), unit, seed=4)
    body = _approve(client, auth("admin"), second["id"])  # supersedes the first
    assert body["approval"]["key_id"].startswith("ed25519:")
    client.get(f"/api/calibrations/{second['id']}/export", params={"format": "json"}, headers=auth("fixture"))
    r = _verify(client, auth)
    assert r["intact"] and r["first_broken"] is None and r["problems"] == [], r["problems"]
    assert r["signed"] == r["approvals"] >= 2 and r["checked"] >= r["events"] + 2
    rows = _events(connection)
    assert [s for _, s, *_ in rows] == list(range(1, len(rows) + 1))  # no gap
    assert all(b[3] == a[4] for a, b in zip(rows, rows[1:]))  # each event links to the one before it
    assert r["head"] == {"seq": rows[-1][1], "hash": rows[-1][4]}
    listed = client.get("/api/audit", params={"unit": unit}, headers=auth("supervisor")).json()
    assert {e["action"] for e in listed} >= {"calibration.approve", "calibration.supersede", "calibration.export"}
    assert all(len(e["hash"]) == 64 and e["seq"] for e in listed)


def test_queued_events_go_with_their_transaction(session_factory, connection):
    """An event is chained when its change commits, and dropped when that rolls back."""
    from imulab.app.audit.repository import record
    from imulab.app.auth.service import Principal

    def count():
        return connection.execute(sa.text("SELECT count(*) FROM audit_events")).scalar()

    n = count()
    who = Principal(None, "tester", "admin")
    with session_factory() as s:
        record(s, who, "unit.create", "unit", "GONE")
        s.rollback()
        s.commit()
    assert count() == n
    with session_factory() as s:
        record(s, who, "unit.create", "unit", "KEPT-1")
        record(s, who, "unit.create", "unit", "KEPT-2")
        s.commit()
    rows = _events(connection)[-2:]
    assert count() == n + 2 and rows[1][1] == rows[0][1] + 1 and rows[1][3] == rows[0][4]


AWKWARD = {"ratio": 0.1, "tiny": 5e-324, "big": 2 ** 60, "text": "\u00e9\u2028\U0001f600 \"q\"\\", "seq": 7,
           "prev_hash": "x", "nested": {"\u00e9": [1.5, -0.0, 1e21], "seq": {"prev_hash": None}}}


@pytest.mark.parametrize("collide", [False, True], ids=["in-database", "stand-in-collides"])
def test_events_hashed_where_they_are_inserted_follow_the_rule(session_factory, connection, monkeypatch, collide):
    """On PostgreSQL the insert computes each hash from the canonical bytes with the head spliced in
    (chain._pg_append); the stored hash must be the rule's (chain.event_hash of the row read back) for
    details with non-ASCII keys, fractional floats and keys named like the chain's own fields. When a
    stand-in of the split occurs in the detail too, the event is hashed in Python instead: same rule."""
    from imulab.app.audit import chain
    from imulab.app.audit.models import AuditEvent
    from imulab.app.audit.repository import record
    from imulab.app.auth.service import Principal
    from imulab.app.tools.audit_verify import verify

    detail = dict(AWKWARD)
    if collide:
        monkeypatch.setattr(chain.secrets, "randbelow", lambda n: 123)
        detail["copy"] = {"seq": 123 + 10 ** 15}  # the seq stand-in, printed twice
        assert chain._split(AuditEvent(at=None, detail=detail)) is None
    with session_factory() as s:
        for k in range(3):
            record(s, Principal(None, "t\u00e9ster", "admin"), "unit.annotate", "unit", f"AW-{k}", detail=detail)
        s.commit()
    t = AuditEvent.__table__  # read through the column types, as imulab audit verify reads them
    rows = connection.execute(sa.select(t).order_by(t.c.seq.desc()).limit(3)).mappings().all()
    assert [r["hash"] for r in rows] == [chain.event_hash(dict(r)) for r in rows]
    assert rows[0]["prev_hash"] == rows[1]["hash"] and rows[1]["prev_hash"] == rows[2]["hash"]
    assert verify(connection)["intact"]


def test_a_session_owning_its_transaction_commits_change_and_events_together(fresh_database):
    """An engine-bound session (the app's): on PostgreSQL the append's query ends with the COMMIT (the
    chain's lock held for no round trip); the change and its events are in the database together, the
    events as rows of the session afterwards, the session usable for the next transaction, and a rolled
    back transaction leaves neither."""
    from imulab.app.audit import chain
    from imulab.app.audit.models import AuditEvent
    from imulab.app.audit.repository import record
    from imulab.app.auth.service import Principal
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.tools.audit_verify import verify
    from imulab.app.units.models import Unit

    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    who = Principal(None, "owner", "admin")
    try:
        with make_sessionmaker(eng)() as s:
            for k in range(2):
                s.add(Unit(serial=f"OWN-{k}", model="3DM-GX3-25"))
                evs = [record(s, who, "unit.create", "unit", f"OWN-{k}", detail={"k": k / 3}) for _ in range(2)]
                assert chain._owns_transaction(s)  # on PostgreSQL the append commits
                s.commit()
                assert [e.seq for e in evs] == [2 * k + 1, 2 * k + 2] and s.get(AuditEvent, evs[1].id) is evs[1]
            s.add(Unit(serial="OWN-GONE", model="3DM-GX3-25"))
            record(s, who, "unit.create", "unit", "OWN-GONE")
            s.flush()
            s.rollback()
        with eng.connect() as c:
            units = sorted(c.execute(sa.text("SELECT serial FROM units WHERE serial LIKE 'OWN-%'")).scalars())
            seqs = list(c.execute(sa.text("SELECT seq FROM audit_events ORDER BY seq")).scalars())
            v = verify(c)
    finally:
        eng.dispose()
    assert units == ["OWN-0", "OWN-1"] and seqs == [1, 2, 3, 4] and v["intact"], v["first_broken"]


def test_concurrent_writers_do_not_fork_the_chain(fresh_database):
    """4 threads x 15 audited commits on their own connections: one chain, no gap, intact."""
    import threading

    from imulab.app.audit.repository import record
    from imulab.app.tools.audit_verify import verify
    from imulab.app.auth.service import Principal
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    upgrade(fresh_database)
    eng = make_engine(fresh_database, pool_size=4)
    sm = make_sessionmaker(eng)
    errors = []

    def writer(k):
        try:
            for i in range(15):
                with sm() as s:
                    record(s, Principal(None, f"w{k}", "admin"), "unit.create", "unit", f"{k}-{i}")
                    record(s, Principal(None, f"w{k}", "admin"), "unit.annotate", "unit", f"{k}-{i}")
                    s.commit()
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        assert not errors, errors
        with eng.connect() as c:
            r = verify(c)
            seqs = [s for (s,) in c.execute(sa.text("SELECT seq FROM audit_events ORDER BY seq"))]
    finally:
        eng.dispose()
    assert r["intact"] and r["events"] == 120 and seqs == list(range(1, 121)), r["first_broken"]


# --------------------------------------------------------------------------- refused by the database
@sqlite_only
def test_sqlite_insert_or_replace_is_refused(client, auth, approved, connection):
    i = approved["id"]
    ev = connection.execute(sa.text("SELECT id FROM audit_events WHERE entity_id = :e AND action = "
                                    "'calibration.approve'"), {"e": str(i)}).scalar_one()
    # Rewriting an audit row: REPLACE would delete it without firing the DELETE trigger.
    msg = _refused(connection, "INSERT OR REPLACE INTO audit_events (id, at, actor, role, token_id, user_id, action, "
                               "entity, entity_id, unit_serial, inputs_sha256, detail, seq, prev_hash, hash) "
                               "SELECT id, at, 'mallory', role, token_id, user_id, action, entity, entity_id, "
                               "unit_serial, inputs_sha256, detail, seq, prev_hash, hash FROM audit_events "
                               "WHERE id = :id", id=ev)
    assert "INSERT OR REPLACE" in msg
    _refused(connection, "REPLACE INTO calibration_approvals (id, calibration_id, approved_by, role, approved_at, "
                         "verdict, signature) SELECT id, calibration_id, 'mallory', role, approved_at, verdict, "
                         "signature FROM calibration_approvals WHERE calibration_id = :c", c=i)
    # An approved calibration replaced by a draft with other numbers (same id, or same unit/kind/revision).
    cols = ("unit_id, kind, revision, method, parameters, uncertainty, checks, details, conditions, inputs_sha256, "
            "created_by, created_at")
    for key in ("id, ", ""):
        msg = _refused(connection, f"INSERT OR REPLACE INTO calibrations ({key}status, {cols}) SELECT {key}'draft', "
                                   f"{cols.replace('parameters', ':p')} FROM calibrations WHERE id = :id",
                       id=i, p=json.dumps({"bias": [1, 2, 3]}))
        assert "INSERT OR REPLACE" in msg
    _refused(connection, "INSERT OR REPLACE INTO captures (id, unit_id, calibration_id, seq, label, rate_hz, units, "
                         "n_samples, n_channels, data, sha256, status, created_at) SELECT id, unit_id, NULL, seq, "
                         "label, rate_hz, units, n_samples, n_channels, x'00', sha256, status, created_at "
                         "FROM captures WHERE calibration_id = :c", c=i)
    r = _verify(client, auth)
    assert r["intact"], r["first_broken"]


@sqlite_only
def test_sqlite_foreign_keys_off_cannot_turn_approved_back_into_draft(fresh_database, capsys):
    """PRAGMA foreign_keys works only outside a transaction: a fresh database, a plain sqlite3 connection."""
    import sqlite3

    from imulab.cli import main

    url, cal = _lab(fresh_database)
    db = sqlite3.connect(sa.engine.make_url(url).database, isolation_level=None)
    try:
        db.execute("PRAGMA foreign_keys=OFF")
        assert db.execute("PRAGMA foreign_keys").fetchone()[0] == 0
        cols = ("unit_id, kind, revision, method, uncertainty, checks, details, conditions, inputs_sha256, "
                "created_by, created_at")
        attacks = [
            f"INSERT OR REPLACE INTO calibrations (id, status, parameters, {cols}) SELECT id, 'draft', "
            f"'{{\"bias\": [1, 2, 3]}}', {cols} FROM calibrations WHERE id = {cal}",
            f"UPDATE calibrations SET status = 'draft', approved_by = NULL, approved_at = NULL WHERE id = {cal}",
            f"DELETE FROM calibrations WHERE id = {cal}",
            f"DELETE FROM calibration_approvals WHERE calibration_id = {cal}",
            f"DELETE FROM captures WHERE calibration_id = {cal}",
        ]
        for sql in attacks:
            with pytest.raises(sqlite3.IntegrityError, match="imulab"):
                db.execute(sql)
        assert db.execute(f"SELECT status FROM calibrations WHERE id = {cal}").fetchone()[0] == "approved"
    finally:
        db.close()
    assert main(["audit", "verify", "--database", url]) == 0
    assert capsys.readouterr().out.startswith("intact:")


@postgres_only
def test_postgres_truncate_is_refused(approved, connection):
    for sql in ("TRUNCATE audit_events", "TRUNCATE calibrations CASCADE", "TRUNCATE captures CASCADE",
                "TRUNCATE calibration_approvals", "TRUNCATE units CASCADE", "TRUNCATE users CASCADE"):
        assert "never truncated" in _refused(connection, sql), sql
    assert connection.execute(sa.text("SELECT count(*) FROM calibrations WHERE id = :i"),
                              {"i": approved["id"]}).scalar() == 1


def test_raw_sql_cannot_approve_a_draft_without_a_signed_approval_row(client, auth, unit, connection):
    draft = _calibrate(client, auth("fixture"), unit)
    msg = _refused(connection, "UPDATE calibrations SET status = 'approved', approved_by = 'mallory', "
                               "approved_at = created_at WHERE id = :id", id=draft["id"])
    assert "approval row" in msg
    # An unsigned approval row does not open the door either.
    with connection.begin_nested() as sp:
        connection.execute(sa.text("INSERT INTO calibration_approvals (calibration_id, approved_by, role, approved_at, "
                                   "verdict) SELECT id, 'mallory', 'supervisor', created_at, '{}' FROM calibrations "
                                   "WHERE id = :id"), {"id": draft["id"]})
        _refused(connection, "UPDATE calibrations SET status = 'approved', approved_by = 'mallory', "
                             "approved_at = created_at WHERE id = :id", id=draft["id"])
        r = _verify(client, auth)  # the stray row is itself reported
        assert not r["intact"] and r["first_broken"]["entity"] == "approval"
        assert "draft" in r["first_broken"]["problem"]
        sp.rollback()


def test_the_chain_refuses_an_event_that_does_not_extend_it(client, auth, approved, connection):
    seq, h = connection.execute(sa.text("SELECT seq, hash FROM audit_events ORDER BY seq DESC LIMIT 1")).one()
    sql = ("INSERT INTO audit_events (at, actor, role, action, entity, entity_id, detail, seq, prev_hash, hash) "
           "VALUES (CURRENT_TIMESTAMP, 'mallory', 'admin', 'unit.create', 'unit', 'X', '{}', :s, :p, :h)")
    fake = "f" * 64
    assert "hash chain" in _refused(connection, sql, s=seq + 2, p=h, h=fake)  # a gap
    _refused(connection, sql, s=seq + 1, p=fake, h=fake)  # a fork: wrong predecessor
    _refused(connection, sql, s=None, p=None, h=None)  # outside the chain
    _refused(connection, sql, s=seq, p=h, h=fake)  # a duplicate position
    # A well-linked event with a made-up hash goes in, and verify names it.
    with connection.begin_nested() as sp:
        connection.execute(sa.text(sql), {"s": seq + 1, "p": h, "h": fake})
        r = _verify(client, auth)
        assert not r["intact"] and r["first_broken"]["seq"] == seq + 1
        assert "content" in r["first_broken"]["problem"]
        sp.rollback()


# --------------------------------------------------------------------------- found by verify
def test_a_number_changed_with_the_triggers_off_is_detected(client, auth, approved, connection):
    i = approved["id"]
    assert _verify(client, auth)["intact"]
    with connection.begin_nested() as sp:
        _disable(connection, "calibrations", "trg_calibrations_immutable", "trg_calibrations_guard")
        params = json.loads(connection.execute(sa.text("SELECT parameters FROM calibrations WHERE id = :i"),
                                               {"i": i}).scalar()) if not is_postgres() else \
            connection.execute(sa.text("SELECT parameters FROM calibrations WHERE id = :i"), {"i": i}).scalar()
        params["bias"][0] += 1e-4  # 10 mg: a shipped unit would be off by that
        connection.execute(sa.text("UPDATE calibrations SET parameters = :p WHERE id = :i"),
                           {"p": json.dumps(params), "i": i})
        r = _verify(client, auth)
        assert not r["intact"]
        fb = r["first_broken"]
        assert fb["entity"] == "approval" and fb["calibration_id"] == i and "signature" in fb["problem"], fb
        sp.rollback()


def test_changed_raw_samples_are_detected(client, auth, approved, connection):
    import zlib

    i = approved["id"]
    with connection.begin_nested() as sp:
        _disable(connection, "captures", "trg_captures_frozen_update", "trg_captures_guard")
        cap = connection.execute(sa.text("SELECT id, data FROM captures WHERE calibration_id = :i ORDER BY seq "
                                         "LIMIT 1"), {"i": i}).one()
        raw = bytearray(zlib.decompress(cap.data))
        raw[0] ^= 1
        connection.execute(sa.text("UPDATE captures SET data = :d WHERE id = :c"),
                           {"d": zlib.compress(bytes(raw)), "c": cap.id})
        fb = _verify(client, auth)["first_broken"]
        assert fb["entity"] == "capture" and fb["id"] == cap.id and fb["calibration_id"] == i, fb
        sp.rollback()


def test_a_forged_approval_is_detected(client, auth, unit, connection):
    draft = _calibrate(client, auth("fixture"), unit)
    key_id = client.get("/api/signing-key", headers=auth()).json()["key_id"]
    t = "2026-12-17 04:00:00.000000"
    fake_sig = "A" * 86 + "=="  # base64 of 64 bytes: the shape of an Ed25519 signature
    with connection.begin_nested() as sp:
        connection.execute(sa.text("INSERT INTO calibration_approvals (calibration_id, approved_by, role, approved_at, "
                                   "verdict, key_id, signed_at, signature) VALUES (:c, 'mallory', 'supervisor', :t, "
                                   "'{\"passed\": true}', :k, :t, :s)"),
                           {"c": draft["id"], "t": t, "k": key_id, "s": fake_sig})
        connection.execute(sa.text("UPDATE calibrations SET status = 'approved', approved_by = 'mallory', "
                                   "approved_at = :t WHERE id = :c"), {"c": draft["id"], "t": t})
        r = _verify(client, auth)
        assert not r["intact"]
        fb = r["first_broken"]
        assert fb["entity"] == "approval" and fb["calibration_id"] == draft["id"] and "forged" in fb["problem"], fb
        # ... and the chain holds no approval event for it either.
        assert any("no approval event" in p["problem"] for p in r["problems"])
        sp.rollback()


def test_a_calibration_taken_out_of_force_by_raw_sql_is_detected(client, auth, approved, connection):
    """approved -> superseded is the one change the triggers allow; verify wants its supersede event."""
    with connection.begin_nested() as sp:
        connection.execute(sa.text("UPDATE calibrations SET status = 'superseded' WHERE id = :i"),
                           {"i": approved["id"]})
        fb = _verify(client, auth)["first_broken"]
        assert fb["entity"] == "calibration" and fb["id"] == approved["id"] and "supersede" in fb["problem"], fb
        sp.rollback()


def test_deleting_or_editing_an_audit_row_is_detected(client, auth, approved, connection):
    rows = _events(connection)
    mid = rows[len(rows) // 2]
    with connection.begin_nested() as sp:
        _disable(connection, "audit_events", "trg_audit_events_no_delete", "trg_audit_events_append_only")
        connection.execute(sa.text("DELETE FROM audit_events WHERE id = :i"), {"i": mid.id})
        fb = _verify(client, auth)["first_broken"]
        assert fb["entity"] == "audit_event" and fb["seq"] == mid.seq + 1 and "deleted" in fb["problem"], fb
        sp.rollback()
    from imulab.app.audit import chain

    with connection.begin_nested() as sp:
        _disable(connection, "audit_events", "trg_audit_events_no_update", "trg_audit_events_append_only")
        connection.execute(sa.text("UPDATE audit_events SET actor = 'mallory' WHERE id = :i"), {"i": mid.id})
        fb = _verify(client, auth)["first_broken"]
        assert fb["entity"] == "audit_event" and fb["id"] == mid.id and "content" in fb["problem"], fb
        # Re-hashing the edited event (the rule is public) moves the break to the next link.
        from imulab.app.models import AuditEvent

        row = connection.execute(sa.select(AuditEvent.__table__).where(AuditEvent.id == mid.id)).mappings().one()
        connection.execute(sa.text("UPDATE audit_events SET hash = :h WHERE id = :i"),
                           {"h": chain.event_hash(row), "i": mid.id})
        fb = _verify(client, auth)["first_broken"]
        assert fb["seq"] == mid.seq + 1 and "prev_hash" in fb["problem"], fb
        sp.rollback()
    assert _verify(client, auth)["intact"]


# --------------------------------------------------------------------------- the command, and old databases
def _lab(url):
    """Migrate ``url``, approve one calibration through the API; (url, calibration id)."""
    from fastapi.testclient import TestClient

    from imulab.app.auth.cli import create_token_cli
    from imulab.app.config import Settings
    from imulab.app.db import upgrade
    from imulab.app.main import create_app

    upgrade(url)
    h = {"Authorization": f"Bearer {create_token_cli(url, role='admin', name='lab')}"}
    with TestClient(create_app(Settings(database_url=url, jobs_mode="inline"))) as c:
        cal = _calibrate(c, h, _unit(c, h))
        _approve(c, h, cal["id"])
    return url, cal["id"]


def test_cli_audit_verify_names_the_first_broken_entry(fresh_database, capsys):
    from imulab.app.db import make_engine
    from imulab.cli import main

    url, cal = _lab(fresh_database)
    assert main(["audit", "verify", "--database", url]) == 0
    out = capsys.readouterr().out
    assert out.startswith("intact:") and "1 approvals (1 with a valid signature)" in out
    eng = make_engine(url)
    try:
        with eng.begin() as c:
            if is_postgres():
                c.exec_driver_sql("ALTER TABLE calibrations DISABLE TRIGGER trg_calibrations_guard")
            else:
                c.exec_driver_sql("DROP TRIGGER trg_calibrations_immutable")
            c.exec_driver_sql(f"UPDATE calibrations SET method = 'ellipsoid' WHERE id = {cal}")
    finally:
        eng.dispose()
    assert main(["audit", "verify", "--database", url]) == 1
    out = capsys.readouterr().out
    assert out.startswith("BROKEN: first broken entry: approval ") and f"calibration {cal}" in out
    assert main(["audit", "verify", "--database", url, "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["first_broken"]["calibration_id"] == cal


def test_upgrade_chains_old_events_and_signs_or_flags_old_approvals(fresh_database, capsys):
    from imulab.app.db import downgrade, make_engine, upgrade
    from imulab.cli import main

    url, cal = _lab(fresh_database)
    # Back to the schema before 0006 (no chain, no signatures), then up again: the upgrade chains the
    # events and, the key being there, signs the approval as of the upgrade.
    downgrade(url, "0005")
    upgrade(url)
    assert main(["audit", "verify", "--database", url, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["intact"] and r["signed"] == 1 and r["legacy"]["signed_at_upgrade"] and r["events"] >= 4
    # Without a usable key the old approval stays unsigned, listed as legacy, and verify still passes.
    downgrade(url, "0005")
    eng = make_engine(url)
    try:
        with eng.begin() as c:
            c.exec_driver_sql("DELETE FROM signing_keys")
    finally:
        eng.dispose()
    upgrade(url)
    assert main(["audit", "verify", "--database", url]) == 0
    out = capsys.readouterr().out
    assert "1 approval(s) older than the upgrade" in out
    start = None
    eng = make_engine(url)
    try:
        with eng.connect() as c:
            start = c.exec_driver_sql("SELECT detail FROM audit_events WHERE action = 'audit.chain.start' "
                                      "ORDER BY seq DESC LIMIT 1").scalar()
            approval = c.exec_driver_sql("SELECT id, signature FROM calibration_approvals").one()
    finally:
        eng.dispose()
    start = json.loads(start) if isinstance(start, str) else start
    assert start["legacy_unsigned"] == [approval.id] and approval.signature is None
    assert "no signing key" in start["unsigned_because"]

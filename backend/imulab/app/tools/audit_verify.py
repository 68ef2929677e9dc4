"""``imulab audit verify`` and ``GET /api/audit/verify``: is every record as it was written?

Checks, in this order (the first failure is "the first broken entry"):

1. the audit chain (:mod:`imulab.app.audit.chain`), event by event in ``seq``
   order: no gap in ``seq`` (an event deleted), ``prev_hash`` equal to the
   previous event's ``hash`` (an event inserted, removed or re-hashed before
   it), ``hash`` equal to the hash of its content (the event changed); events
   outside the chain (no ``seq``) are broken too;
2. every approved or superseded calibration, in id order: it has an approval
   row; the approval's Ed25519 signature (:mod:`imulab.app.records.signature`)
   matches the calibration, its captures and the approval as they are now, by
   a key of the workbench; each capture's blob still hashes to its
   ``sha256``; the chain holds its ``calibration.approve`` event (and its
   ``calibration.supersede`` event when superseded);
3. every approval row belongs to an approved or superseded calibration.

Records older than migration 0006 that it could not sign (or that had no
approval row) are listed by the chain's ``audit.chain.start`` event; they are
reported under ``legacy`` and do not count as broken. An unsigned approval not
on that list does.

What this cannot see: events appended by raw SQL that follow the (public) rule
(the chain proves that history up to a noted head is unchanged, not that every
later entry came from the application), and records re-signed by someone who
can read an unencrypted signing key (see :mod:`imulab.app.records.signature`).
"""

from __future__ import annotations

import json
import zlib

import sqlalchemy as sa

from ..audit import chain
from ..audit.models import AuditEvent
from ..calibrations.models import Calibration
from ..captures import blob
from ..captures.models import Capture
from ..db import current_revision, make_engine
from ..records import signature
from ..records.models import CalibrationApproval
from ..signing.models import SigningKey

LOCKED = ("approved", "superseded")
MAX_LISTED = 100
BATCH = 2000


def _problem(entity: str, id_, problem: str, **extra) -> dict:
    return {"entity": entity, "id": id_, **extra, "problem": problem}


def _walk_chain(conn, out: dict) -> dict:
    """Check the chain; returns what later checks need from it."""
    t = AuditEvent.__table__
    seen = {"approve": set(), "supersede": set(), "start": []}
    expected, prev, n = 1, chain.GENESIS, 0
    last = (0, chain.GENESIS)
    result = conn.execute(sa.select(t).where(t.c.seq.is_not(None)).order_by(t.c.seq),
                          execution_options={"yield_per": BATCH})
    for r in result.mappings():
        n += 1
        seq = r["seq"]
        if seq != expected:
            missing = f"event {expected}" if seq == expected + 1 else f"events {expected}..{seq - 1}"
            out.append(_problem("audit_event", r["id"], f"the chain jumps from seq {expected - 1} to {seq}: "
                                f"{missing} deleted", seq=seq))
        if r["prev_hash"] != prev:
            out.append(_problem("audit_event", r["id"], f"prev_hash does not match the hash of event seq {seq - 1}: "
                                "an event before it was changed, inserted or removed and re-hashed", seq=seq))
        if chain.event_hash(r) != r["hash"]:
            out.append(_problem("audit_event", r["id"], "hash does not match the event's content: it was changed "
                                f"after it was written ({r['action']} of {r['entity']} {r['entity_id']})", seq=seq))
        prev, expected, last = r["hash"], seq + 1, (seq, r["hash"])
        if r["entity"] == "calibration" and r["action"] == "calibration.approve":
            seen["approve"].add(r["entity_id"])
        elif r["entity"] == "calibration" and r["action"] == "calibration.supersede":
            seen["supersede"].add(r["entity_id"])
        elif r["action"] == "audit.chain.start" and r["role"] == "system":
            seen["start"].append(r["detail"] or {})
    loose = conn.execute(sa.select(t.c.id, t.c.action).where(t.c.seq.is_(None)).order_by(t.c.id)).all()
    for i, action in loose:
        out.append(_problem("audit_event", i, f"not in the hash chain (no seq): {action} was inserted "
                                              "around the application"))
    seen["events"] = n + len(loose)
    seen["head"] = {"seq": last[0], "hash": last[1]}
    return seen


def _legacy(starts: list[dict]) -> dict[str, set]:
    keys = ("signed_at_upgrade", "legacy_unsigned", "approved_without_approval_row", "superseded_before_chain")
    return {k: {int(i) for d in starts for i in (d.get(k) or [])} for k in keys}


def _check_records(conn, seen: dict, out: list) -> dict:
    legacy = _legacy(seen["start"])
    keys = {k: bytes(p) for k, p in conn.execute(sa.select(SigningKey.key_id, SigningKey.public_key))}
    ct, at, pt = Calibration.__table__, CalibrationApproval.__table__, Capture.__table__
    cals = {r["id"]: r for r in conn.execute(sa.select(ct).where(ct.c.status.in_(LOCKED))).mappings()}
    approvals = {r["calibration_id"]: r for r in conn.execute(sa.select(at).order_by(at.c.id)).mappings()}
    cap_cols = [pt.c[c] for c in signature.CAPTURE_FIELDS] + [pt.c.calibration_id, pt.c.data]
    caps: dict[int, list] = {}
    blobs: dict[int, list] = {}
    ids = sorted(cals)
    for i in range(0, len(ids), 500):
        q = sa.select(*cap_cols).where(pt.c.calibration_id.in_(ids[i:i + 500]))
        for r in conn.execute(q, execution_options={"yield_per": 200}).mappings():
            r = dict(r)
            data = r.pop("data")
            try:
                actual = blob.sha256(data, r["n_samples"], r["n_channels"])
            except (zlib.error, TypeError, ValueError):
                actual = "undecodable"
            caps.setdefault(r["calibration_id"], []).append(r)
            blobs.setdefault(r["calibration_id"], []).append((r["id"], r["sha256"], actual))
    counts = {"approvals": len(approvals), "calibrations": len(cals), "captures": sum(map(len, caps.values())),
              "signed": 0}
    found: list[tuple[int, dict]] = []
    for cid in ids:
        cal = cals[cid]
        a = approvals.get(cid)
        if a is None:
            if cid not in legacy["approved_without_approval_row"]:
                found.append((cid, _problem("calibration", cid, f"calibration {cid} is {cal['status']} but has no "
                                                                "approval record: its status was set around the "
                                                                "application")))
            continue
        if a["signature"] is None:
            if a["id"] not in legacy["legacy_unsigned"]:
                found.append((cid, _problem("approval", a["id"], f"the approval of calibration {cid} carries no "
                                                                 "signature (only approvals older than the upgrade "
                                                                 "may be unsigned)", calibration_id=cid)))
        elif a["key_id"] not in keys:
            found.append((cid, _problem("approval", a["id"], f"the approval of calibration {cid} names key "
                                                             f"{a['key_id']}, which is not a key of this workbench",
                                        calibration_id=cid)))
        elif not signature.check(keys[a["key_id"]], a["signature"], cal, caps.get(cid, []), a):
            found.append((cid, _problem("approval", a["id"], f"the signature of the approval of calibration {cid} "
                                                             "does not match the records as they are now: its "
                                                             "numbers, captures or approval were changed after it "
                                                             "was approved (or the approval is forged)",
                                        calibration_id=cid)))
        else:
            counts["signed"] += 1
        for cap_id, stored, actual in blobs.get(cid, []):
            if stored != actual:
                found.append((cid, _problem("capture", cap_id, f"the raw samples of capture {cap_id} (calibration "
                                                               f"{cid}) do not hash to its stored SHA-256",
                                            calibration_id=cid)))
        old = a["id"] in legacy["signed_at_upgrade"] or a["id"] in legacy["legacy_unsigned"]
        if not old and str(cid) not in seen["approve"]:
            found.append((cid, _problem("calibration", cid, f"calibration {cid} is {cal['status']} but the audit "
                                                            "chain holds no approval event for it")))
        if cal["status"] == "superseded" and str(cid) not in seen["supersede"] \
                and cid not in legacy["superseded_before_chain"]:
            found.append((cid, _problem("calibration", cid, f"calibration {cid} is superseded but the audit chain "
                                                            "holds no supersede event for it (taken out of force "
                                                            "around the application)")))
    for cid, a in approvals.items():
        if cid not in cals:
            status = conn.execute(sa.select(ct.c.status).where(ct.c.id == cid)).scalar()
            found.append((cid, _problem("approval", a["id"], f"approval {a['id']} belongs to calibration {cid}, "
                                                             f"which is {status or 'missing'}", calibration_id=cid)))
    found.sort(key=lambda x: x[0])
    out.extend(p for _, p in found)
    counts["legacy"] = {"unsigned_approvals": sorted(legacy["legacy_unsigned"]),
                        "signed_at_upgrade": sorted(legacy["signed_at_upgrade"]),
                        "approved_without_approval_row": sorted(legacy["approved_without_approval_row"])}
    return counts


def verify(conn) -> dict:
    """Check the audit chain and every approval on ``conn`` (a Connection or Session).

    Returns ``{"intact", "checked", "first_broken", "problems", "problem_count", "events", "head",
    "approvals", "signed", "calibrations", "captures", "legacy"}``; ``checked`` counts events,
    approvals and captures; ``problems`` lists the first 100.
    """
    problems: list[dict] = []
    seen = _walk_chain(conn, problems)
    counts = _check_records(conn, seen, problems)
    return {"intact": not problems, "checked": seen["events"] + counts["approvals"] + counts["captures"],
            "first_broken": problems[0] if problems else None, "problem_count": len(problems),
            "problems": problems[:MAX_LISTED], "events": seen["events"], "head": seen["head"], **counts}


def report_text(r: dict) -> str:
    """What ``imulab audit verify`` prints."""
    lines = []
    leg = r["legacy"]
    head = r["head"]
    summary = (f"{r['events']} audit events (head seq {head['seq']}, hash {head['hash']}), {r['approvals']} "
               f"approvals ({r['signed']} with a valid signature), {r['captures']} captures of "
               f"{r['calibrations']} approved or superseded calibrations")
    if r["intact"]:
        lines.append(f"intact: {summary}")
    else:
        fb = r["first_broken"]
        lines.append(f"BROKEN: first broken entry: {fb['entity'].replace('_', ' ')} {fb['id']}"
                     + (f" (seq {fb['seq']})" if fb.get("seq") else "") + f": {fb['problem']}")
        if r["problem_count"] > 1:
            lines.append(f"{r['problem_count'] - 1} more problem(s):")
            lines += [f"  {p['entity'].replace('_', ' ')} {p['id']}: {p['problem']}" for p in r["problems"][1:]]
        lines.append(f"checked: {summary}")
    if leg["unsigned_approvals"]:
        lines.append(f"legacy: {len(leg['unsigned_approvals'])} approval(s) older than the upgrade to the signed "
                     f"trail were never signed (ids {_ids(leg['unsigned_approvals'])}); the chain vouches only "
                     "that they existed then")
    if leg["signed_at_upgrade"]:
        lines.append(f"legacy: {len(leg['signed_at_upgrade'])} approval(s) were signed at the upgrade, not at "
                     f"approval (ids {_ids(leg['signed_at_upgrade'])})")
    if leg["approved_without_approval_row"]:
        lines.append(f"legacy: calibration(s) {_ids(leg['approved_without_approval_row'])} were approved before "
                     "approvals were recorded")
    lines.append("note the head hash outside the database: any later rewrite of the trail before it is then evident")
    return "\n".join(lines)


def _ids(ids: list[int]) -> str:
    return ", ".join(map(str, ids[:20])) + (f" and {len(ids) - 20} more" if len(ids) > 20 else "")


def run_verify_cli(database: str, *, as_json: bool = False) -> int:
    """``imulab audit verify``: 0 intact, 1 broken, 2 when the database cannot be checked."""
    engine = make_engine(database)
    try:
        insp = sa.inspect(engine)
        if "audit_events" not in insp.get_table_names() or \
                "seq" not in {c["name"] for c in insp.get_columns("audit_events")}:
            print(f"cannot verify {database}: the database is not at the current schema "
                  f"(revision {current_revision(engine)}); run 'imulab db upgrade' first")
            return 2
        with engine.connect() as conn:
            r = verify(conn)
    except sa.exc.SQLAlchemyError as exc:
        print(f"cannot verify {database}: {exc.__class__.__name__}: {exc}".splitlines()[0])
        return 2
    finally:
        engine.dispose()
    print(json.dumps(r, indent=2) if as_json else report_text(r))
    return 0 if r["intact"] else 1

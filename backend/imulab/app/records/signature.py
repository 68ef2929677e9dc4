"""The signature of an approval: what the approver approved, signed with the workbench key.

Signed document (version 1)
    ``{"v": 1, "purpose": "imulab calibration approval", "calibration": {...},
    "captures": [...], "approval": {...}}`` where

    * ``calibration`` holds every column that is frozen at approval (migration
      0003): ``id, unit_id, kind, revision, method, parameters, uncertainty,
      checks, details, conditions, inputs_sha256, created_by, created_at,
      approved_by, approved_at`` (``status`` is left out: approved ->
      superseded is allowed, and verify checks it against the audit log);
    * ``captures`` lists the calibration's raw captures in ``(seq, id)`` order,
      each ``{id, seq, label, rate_hz, units, n_samples, n_channels, sha256}``
      (``sha256`` over the raw samples, which verify recomputes from the blob);
    * ``approval`` is the approval row without its ``id`` and signature:
      ``calibration_id, approved_by, display_name, role, token_id, user_id,
      approved_at, verdict, limits, comment, override_reason, supersedes_id,
      key_id, signed_at``.

    The signature is Ed25519 (RFC 8032) over the RFC 8785 canonical UTF-8
    bytes of that document, with times as ``YYYY-MM-DDTHH:MM:SS.ffffffZ``
    (UTC) and non-finite floats as strings (the rules of
    :mod:`imulab.app.audit.chain`). The key is the one that signs exports
    (:func:`imulab.app.signing.service.get_signer`); ``key_id`` names it.

Because the document is rebuilt from the rows as they are now, a number
changed by raw SQL (triggers disabled), a swapped capture, or a calibration
flipped to approved beside a hand-made approval row all fail the check.

The private key lives in the database's ``signing_keys`` table: whoever can read
it can sign, so the signature stops a forger only when the key is encrypted
(``IMULAB_SIGNING_KEY_PASSPHRASE`` set when it was generated), as it does for
exports.
"""

from __future__ import annotations

import base64

import sqlalchemy as sa

from ..audit.chain import canonical, format_time
from ..signing.service import _check

VERSION = 1
PURPOSE = "imulab calibration approval"
CALIBRATION_FIELDS = ("id", "unit_id", "kind", "revision", "method", "parameters", "uncertainty", "checks", "details",
                      "conditions", "inputs_sha256", "created_by", "created_at", "approved_by", "approved_at")
CAPTURE_FIELDS = ("id", "seq", "label", "rate_hz", "units", "n_samples", "n_channels", "sha256")
APPROVAL_FIELDS = ("calibration_id", "approved_by", "display_name", "role", "token_id", "user_id", "approved_at",
                   "verdict", "limits", "comment", "override_reason", "supersedes_id", "key_id", "signed_at")
TIMES = {"created_at", "approved_at", "signed_at"}


def _pick(row, fields) -> dict:
    get = row.get if isinstance(row, dict) else (lambda k: getattr(row, k))
    return {k: (format_time(get(k)) if k in TIMES else get(k)) for k in fields}


def document(calibration, captures, approval) -> dict:
    """The signed document from the rows (ORM objects or mappings) of one approval."""
    caps = sorted((_pick(c, CAPTURE_FIELDS) for c in captures), key=lambda c: (c["seq"], c["id"]))
    return {"v": VERSION, "purpose": PURPOSE, "calibration": _pick(calibration, CALIBRATION_FIELDS),
            "captures": caps, "approval": _pick(approval, APPROVAL_FIELDS)}


def sign(signer, calibration, captures, approval) -> str:
    """Base64 Ed25519 signature of :func:`document`."""
    return base64.b64encode(signer.sign(canonical(document(calibration, captures, approval)))).decode("ascii")


def check(public_raw: bytes, signature_b64: str, calibration, captures, approval) -> bool:
    try:
        sig = base64.b64decode(signature_b64, validate=True)
    except (ValueError, TypeError):
        return False
    return _check(public_raw, sig, canonical(document(calibration, captures, approval)))


def capture_rows(conn, calibration_id: int) -> list[dict]:
    """The capture columns the signature covers, read with plain SQL (also used by migration 0006)."""
    q = sa.text("SELECT id, seq, label, rate_hz, units, n_samples, n_channels, sha256 FROM captures "
                "WHERE calibration_id = :c ORDER BY seq, id")
    return [dict(r._mapping) for r in conn.execute(q, {"c": calibration_id})]

"""Ed25519 signatures over canonical JSON, and over text files.

Canonical form
    JSON documents are signed over their RFC 8785 (JSON Canonicalization
    Scheme, JCS) serialisation without the top-level ``"signature"`` member:
    object keys sorted by UTF-16 code units, no whitespace, strings escaped as
    ECMAScript's ``JSON.stringify`` does, numbers in ECMAScript's
    ``Number.prototype.toString`` form (shortest round-trip digits; ``1.0`` is
    ``1``, ``1e-7`` is ``1e-7``). Any JCS library (Go, JavaScript, Java, Rust)
    reproduces the bytes, so a file can be checked without imulab.
Text files
    Formats that have comments (PX4 ``.params``, ArduPilot ``.param``, Kalibr
    YAML, the C header) end with one line
    ``<comment> imulab-signature: Ed25519 key_id=<id> value=<base64>``; the
    signature covers every byte before that line.
Keys
    One key pair per workbench, generated on first use and stored in the
    ``signing_keys`` table (see :class:`~imulab.app.signing.models.SigningKey`
    for why the database). ``key_id`` is ``"ed25519:"`` + the first 32 hex
    digits of the SHA-256 of the raw 32-byte public key.

References
----------
A. Rundgren, B. Jordan, S. Erdtman, "JSON Canonicalization Scheme (JCS)", RFC 8785, 2020.
S. Josefsson, I. Liusvaara, "Edwards-Curve Digital Signature Algorithm (EdDSA)", RFC 8032, 2017.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import re
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import sqlalchemy as sa
import yaml
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from ..config import get_settings
from ..errors import Unavailable
from .models import SigningKey

ALGORITHM = "Ed25519"
CANONICALIZATION = "RFC 8785 (JCS) of the document without its top-level \"signature\" member, UTF-8"
PASSPHRASE_ENV = "IMULAB_SIGNING_KEY_PASSPHRASE"  # Settings.signing_key_passphrase (app/config.py)
SIGNATURE_MARK = "imulab-signature:"
_SIG_LINE = re.compile(r"^(?:#|//|;)\s*imulab-signature:\s*Ed25519\s+key_id=(?P<key_id>\S+)\s+value=(?P<value>[A-Za-z0-9+/=_-]+)\s*$")


# --------------------------------------------------------------------------- RFC 8785
def _jcs_number(x) -> str:
    """ECMAScript Number::toString of ``x`` (RFC 8785 section 3.2.2.3)."""
    if isinstance(x, bool):  # pragma: no cover - handled by the caller
        raise TypeError("bool is not a number")
    if isinstance(x, int):
        if abs(x) < 2**53:
            return str(x)
        x = float(x)  # JCS numbers are IEEE-754 doubles
    if not math.isfinite(x):
        raise ValueError(f"{x!r} has no JSON form (NaN and infinities are not allowed in a signed document)")
    if x == 0:
        return "0"  # also -0
    sign = "-" if x < 0 else ""
    # repr gives the shortest digits that round-trip (the same digits ECMAScript picks).
    _, digits, exp = Decimal(repr(abs(x))).as_tuple()
    ds = "".join(map(str, digits)).rstrip("0")
    exp += len(digits) - len(ds)
    k = len(ds)
    n = exp + k  # value = 0.d1d2...dk * 10**n
    if k <= n <= 21:
        out = ds + "0" * (n - k)
    elif 0 < n <= 21:
        out = ds[:n] + "." + ds[n:]
    elif -6 < n <= 0:
        out = "0." + "0" * (-n) + ds
    else:
        e = n - 1
        mant = ds if k == 1 else ds[0] + "." + ds[1:]
        out = f"{mant}e{'+' if e >= 0 else '-'}{abs(e)}"
    return sign + out


_LONE_SURROGATE = re.compile("[\ud800-\udfff]")
_encode_basestring = json.encoder.encode_basestring  # what json.dumps(s, ensure_ascii=False) uses


def _jcs_string(s: str) -> str:
    # JSON without ensure_ascii escapes exactly what ECMAScript's JSON.stringify does
    # (" \\ \b \f \n \r \t, other controls as lower-case \u00xx, nothing else), in C.
    if _LONE_SURROGATE.search(s):
        raise ValueError("a string holds a lone surrogate, which has no UTF-8 form")
    return _encode_basestring(s)


def _jcs(value, out: list[str]) -> None:
    if value is None:
        out.append("null")
    elif value is True:
        out.append("true")
    elif value is False:
        out.append("false")
    elif isinstance(value, (int, float)):
        out.append(_jcs_number(value))
    elif isinstance(value, str):
        out.append(_jcs_string(value))
    elif isinstance(value, (list, tuple)):
        out.append("[")
        for i, v in enumerate(value):
            if i:
                out.append(",")
            _jcs(v, out)
        out.append("]")
    elif isinstance(value, dict):
        out.append("{")
        keys = list(value)
        if any(not isinstance(k, str) for k in keys):
            raise TypeError("JSON object keys must be strings")
        # Sorted by UTF-16 code units, as RFC 8785 section 3.2.3 requires.
        for i, k in enumerate(sorted(keys, key=lambda s: s.encode("utf-16-be"))):
            if i:
                out.append(",")
            out.append(_jcs_string(k))
            out.append(":")
            _jcs(value[k], out)
        out.append("}")
    else:
        raise TypeError(f"{type(value).__name__} is not a JSON value")


def canonical_json(value) -> bytes:
    """The RFC 8785 canonical UTF-8 bytes of a JSON value."""
    out: list[str] = []
    _jcs(value, out)
    return "".join(out).encode("utf-8")


# --------------------------------------------------------------------------- keys
def key_id_for(public_raw: bytes) -> str:
    return "ed25519:" + hashlib.sha256(public_raw).hexdigest()[:32]


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _unb64(text: str) -> bytes:
    text = text.strip()
    pad = "=" * (-len(text) % 4)
    if "-" in text or "_" in text:
        return base64.urlsafe_b64decode(text + pad)
    return base64.b64decode(text + pad, validate=True)


def public_pem(public_raw: bytes) -> str:
    key = Ed25519PublicKey.from_public_bytes(public_raw)
    return key.public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo).decode()


@dataclass(frozen=True)
class Signer:
    """An Ed25519 private key with its id."""

    key_id: str
    public_raw: bytes
    _private: Ed25519PrivateKey

    def sign(self, data: bytes) -> bytes:
        return self._private.sign(data)


class SigningKeyUnavailable(Unavailable):
    """The signing key is locked (no or a wrong passphrase): 503, the message says how to unlock it."""


def _passphrase() -> bytes | None:
    p = get_settings().signing_key_passphrase
    return p.encode() if p else None


def generate_key_row():
    """A new :class:`SigningKey` row (not added to any session)."""
    priv = Ed25519PrivateKey.generate()
    raw = priv.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    pw = _passphrase()
    enc = serialization.BestAvailableEncryption(pw) if pw else serialization.NoEncryption()
    pem = priv.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, enc).decode()
    return SigningKey(key_id=key_id_for(raw), algorithm=ALGORITHM, public_key=raw, private_key_pem=pem,
                      encrypted=pw is not None)


def get_signer(session) -> Signer:
    """The workbench's active key (the oldest one not retired), created on first use."""
    row = session.scalar(sa.select(SigningKey).where(SigningKey.retired_at.is_(None)).order_by(SigningKey.id).limit(1))
    if row is None:
        row = generate_key_row()
        session.add(row)
        session.flush()
    pw = _passphrase() if row.encrypted else None
    if row.encrypted and pw is None:
        raise SigningKeyUnavailable(f"the signing key {row.key_id} is encrypted; start the server with "
                                    f"{PASSPHRASE_ENV} set to its passphrase")
    try:
        priv = serialization.load_pem_private_key(row.private_key_pem.encode(), password=pw)
    except (ValueError, TypeError) as exc:
        raise SigningKeyUnavailable(f"the signing key {row.key_id} cannot be loaded ({exc}); check "
                                    f"{PASSPHRASE_ENV}") from None
    return Signer(key_id=row.key_id, public_raw=bytes(row.public_key), _private=priv)


def signer_or_503(session) -> Signer:
    """The workbench key, or :class:`SigningKeyUnavailable` (503 saying how to unlock it)."""
    return get_signer(session)


def public_keys(session) -> dict[str, bytes]:
    """Every public key the workbench ever used: ``{key_id: raw 32 bytes}``."""
    return {r.key_id: bytes(r.public_key) for r in session.scalars(sa.select(SigningKey))}


def load_public_key(text_or_bytes) -> bytes:
    """A public key from a PEM (SubjectPublicKeyInfo), 64 hex digits, or base64 of the raw 32 bytes."""
    data = text_or_bytes if isinstance(text_or_bytes, bytes) else str(text_or_bytes).encode()
    s = data.strip()
    if s.startswith(b"-----BEGIN"):
        key = serialization.load_pem_public_key(s)
        if not isinstance(key, Ed25519PublicKey):
            raise ValueError("the PEM holds a public key that is not Ed25519")
        return key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    txt = s.decode("ascii", "replace")
    if re.fullmatch(r"[0-9a-fA-F]{64}", txt):
        return bytes.fromhex(txt)
    try:
        raw = _unb64(txt)
    except ValueError:
        raw = b""
    if len(raw) != 32:
        raise ValueError("not an Ed25519 public key: expected a PEM file, 64 hex digits or base64 of 32 bytes "
                         "(GET /api/signing-key?format=pem gives the PEM)")
    return raw


def load_public_key_file(path: str | Path) -> bytes:
    return load_public_key(Path(path).read_bytes())


# --------------------------------------------------------------------------- sign / verify
@dataclass(frozen=True)
class Verification:
    """The outcome of checking one file."""

    valid: bool
    message: str
    key_id: str | None = None
    kind: str | None = None  # "document" (JSON/YAML) or "text"
    document: dict | None = None
    #: "valid", "tampered" (signature does not match), "untrusted" (unknown key) or "unsigned".
    code: str = "unsigned"

    def to_dict(self) -> dict:
        d = {"valid": self.valid, "code": self.code, "message": self.message, "key_id": self.key_id, "kind": self.kind}
        if self.document is not None:
            d["calibration"] = {k: self.document.get(k) for k in ("id", "kind", "revision", "status")}
            d["unit"] = (self.document.get("unit") or {}).get("serial")
        return d


def sign_document(doc: dict, signer: Signer) -> dict:
    """``doc`` plus a ``"signature"`` member over its canonical form."""
    body = {k: v for k, v in doc.items() if k != "signature"}
    sig = signer.sign(canonical_json(body))
    return {**body, "signature": {"algorithm": ALGORITHM, "key_id": signer.key_id,
                                  "public_key": _b64(signer.public_raw), "canonicalization": CANONICALIZATION,
                                  "value": _b64(sig)}}


def _check(public_raw: bytes, sig: bytes, data: bytes) -> bool:
    try:
        Ed25519PublicKey.from_public_bytes(public_raw).verify(sig, data)
        return True
    except (InvalidSignature, ValueError):
        return False


def _trusted(keys: dict[str, bytes], key_id: str) -> tuple[bytes | None, str | None]:
    if key_id in keys:
        return keys[key_id], None
    if len(keys) == 1:
        # A single trusted key given by file: its id need not match (the file may name another key).
        return next(iter(keys.values())), None
    known = ", ".join(sorted(keys)) or "none"
    return None, (f"the file was signed by key {key_id}, which is not among the trusted keys ({known}); "
                  "verify against the workbench that exported it (--database URL or --key its public key)")


def verify_document(doc, keys: dict[str, bytes]) -> Verification:
    if not isinstance(doc, dict) or not isinstance(doc.get("signature"), dict):
        return Verification(False, "the document has no \"signature\" object; it was not exported signed by imulab")
    sig = doc["signature"]
    key_id = sig.get("key_id")
    if sig.get("algorithm") != ALGORITHM or not isinstance(key_id, str) or not isinstance(sig.get("value"), str):
        return Verification(False, f"unsupported signature (algorithm {sig.get('algorithm')!r}); expected Ed25519 "
                                   "with key_id and value", key_id=key_id if isinstance(key_id, str) else None)
    pub, problem = _trusted(keys, key_id)
    if pub is None:
        return Verification(False, problem, key_id=key_id, kind="document", code="untrusted")
    try:
        value = _unb64(sig["value"])
        data = canonical_json({k: v for k, v in doc.items() if k != "signature"})
    except (ValueError, TypeError) as exc:
        return Verification(False, f"the document cannot be canonicalised ({exc}); it was altered", key_id=key_id,
                            kind="document", code="tampered")
    if not _check(pub, value, data):
        return Verification(False, f"signature does NOT match: the file was altered after it was signed by {key_id} "
                                   "(or signed by another key)", key_id=key_id, kind="document", code="tampered")
    return Verification(True, f"signature valid: intact since it was signed by {key_id}", key_id=key_id,
                        kind="document", document=doc, code="valid")


def sign_text(body: bytes, signer: Signer, comment: str = "#") -> bytes:
    """``body`` (ending in a newline) followed by one signature comment line."""
    if not body.endswith(b"\n"):
        body += b"\n"
    sig = signer.sign(body)
    line = f"{comment} {SIGNATURE_MARK} {ALGORITHM} key_id={signer.key_id} value={_b64(sig)}\n"
    return body + line.encode("ascii")


def find_text_signature(data: bytes):
    """(signed bytes, key_id, signature) when the last line is an imulab signature, else None."""
    stripped = data.rstrip(b"\r\n")
    cut = stripped.rfind(b"\n") + 1
    last = stripped[cut:].decode("utf-8", "replace").strip()
    m = _SIG_LINE.match(last)
    if not m:
        return None
    return data[:cut], m.group("key_id"), m.group("value")


def verify_text(data: bytes, keys: dict[str, bytes]) -> Verification:
    found = find_text_signature(data)
    if found is None:
        return Verification(False, "no imulab signature line at the end of the file")
    body, key_id, value = found
    pub, problem = _trusted(keys, key_id)
    if pub is None:
        return Verification(False, problem, key_id=key_id, kind="text", code="untrusted")
    try:
        sig = _unb64(value)
    except ValueError:
        return Verification(False, "the signature line is damaged (not base64)", key_id=key_id, kind="text",
                            code="tampered")
    if not _check(pub, sig, body):
        return Verification(False, f"signature does NOT match: the file was altered after it was signed by {key_id}",
                            key_id=key_id, kind="text", code="tampered")
    return Verification(True, f"signature valid: intact since it was signed by {key_id}", key_id=key_id, kind="text",
                        code="valid")


def verify_bytes(data: bytes, keys: dict[str, bytes]) -> Verification:
    """Check any signed export: JSON, YAML, or a text file with a signature line."""
    if not keys:
        return Verification(False, "no trusted public key: the database holds no signing key yet, or none was given")
    text = None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return Verification(False, "binary file: this export format (e.g. microstrain) carries no signature; "
                                   "compare its SHA-256 with the audit log's export entry instead")
    if find_text_signature(data) is not None:
        return verify_text(data, keys)
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except ValueError:
        doc = None
    if doc is None:
        try:
            doc = yaml.safe_load(text)
        except Exception:
            doc = None
    if isinstance(doc, dict):
        if "signature" not in doc and doc.get("cal_type"):
            return Verification(False, "an imucal file carries no signature (its loader rejects extra keys); "
                                       "compare its SHA-256 with the audit log's export entry instead")
        return verify_document(doc, keys)
    return Verification(False, "not an imulab export: neither a signed JSON/YAML document nor a file ending in an "
                               "imulab-signature line")


def _reject_constant(name):
    raise ValueError(f"{name} is not JSON")

"""``imulab verify FILE [--database URL | --key PUBLIC_KEY_FILE]``.

Exit status: 0 the file is intact and (with a database) its revision is approved
and in force; 3 intact but a draft or a superseded revision (it says which); 1
the signature does not match (the file was altered) or the file was not signed
by this workbench's keys; 2 the file cannot be checked (no signature, unreadable,
no key at all). Every failure prints why on stderr.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sqlalchemy.engine import make_url

from ..config import get_settings
from .. import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from ..db import make_engine, make_sessionmaker
from ..exports.standing import UNKNOWN, standing, standing_from_document
from ..signing import service as signing

OK, TAMPERED, UNCHECKED, NOT_CURRENT = 0, 1, 2, 3


class NoDatabase(Exception):
    pass


def _check_with_database(url: str, data: bytes):
    """(keys, verification, standing) against the database at ``url``."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite" and u.database and u.database != ":memory:" and not Path(u.database).exists():
        raise NoDatabase(f"there is no database at {u.database} (verifying never creates one)")
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            keys = signing.public_keys(session)
            result = signing.verify_bytes(data, keys) if keys else None
            where = standing(session, data, result.document) if result is not None and result.valid else None
            return keys, result, where
    finally:
        engine.dispose()


def run_verify(file, database: str | None = None, key: str | None = None) -> int:
    """Check ``file`` against ``key`` (a public key file) or the keys in ``database``; print the outcome.

    ``database``: the URL (the CLI resolves ``--database``); None reads the settings (``IMULAB_DATABASE_URL``).
    """
    path = Path(file)
    try:
        data = path.read_bytes()
    except OSError as exc:
        print(f"imulab verify: cannot read {file}: {exc.strerror}", file=sys.stderr)
        return UNCHECKED
    try:
        if key:
            keys = {"given": signing.load_public_key_file(key)}
            source = f"key file {key}"
            result = signing.verify_bytes(data, keys)
            where = standing_from_document(result.document) if result.valid else None
        else:
            url = database or get_settings().database_url
            source = f"database {url}"
            keys, result, where = _check_with_database(url, data)
    except NoDatabase as exc:
        print(f"imulab verify: {exc}; pass --database URL of the workbench that exported the file, or --key "
              "PUBLIC_KEY_FILE (GET /api/signing-key?format=pem)", file=sys.stderr)
        return UNCHECKED
    except (OSError, ValueError) as exc:
        print(f"imulab verify: cannot load the public key: {exc}", file=sys.stderr)
        return UNCHECKED
    except Exception as exc:  # database unreachable or not migrated
        print(f"imulab verify: cannot read the signing keys from the database: {exc.__class__.__name__}: {exc}; "
              "pass --key with the workbench's public key (GET /api/signing-key?format=pem) instead", file=sys.stderr)
        return UNCHECKED
    if not keys:
        print(f"imulab verify: {source} holds no signing key (nothing was ever exported from it); "
              "pass --key PUBLIC_KEY_FILE", file=sys.stderr)
        return UNCHECKED
    if not result.valid:
        print(f"{file}: FAILED, {result.message}", file=sys.stderr)
        return TAMPERED if result.code in ("tampered", "untrusted") else UNCHECKED
    if where.verdict == UNKNOWN:
        note = "revision status not checked: give --database to check it" if key else where.message()
        print(f"{file}: OK, {result.message}; {note}")
        return OK
    if not where.usable:
        print(f"{file}: NOT CURRENT, {result.message}, but {where.message()}", file=sys.stderr)
        return NOT_CURRENT
    print(f"{file}: OK, {result.message}; {where.message()}")
    return OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run_verify(sys.argv[1], key=get_settings().verify_key))

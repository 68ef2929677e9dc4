"""``imulab verify FILE [--database URL | --key PUBLIC_KEY_FILE]``.

Exit status: 0 the signature is valid and the file intact; 1 the signature
does not match (the file was altered, or another key signed it); 2 the file
cannot be checked (no signature, unreadable, signed by a key that is not
trusted, no key at all). Every failure prints why on stderr.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from . import signing

OK, TAMPERED, UNCHECKED = 0, 1, 2


class NoDatabase(Exception):
    pass


def _keys_from_database(url: str) -> dict[str, bytes]:
    from sqlalchemy.engine import make_url

    from ..db import make_engine, make_sessionmaker

    u = make_url(url)
    if u.get_backend_name() == "sqlite" and u.database and u.database != ":memory:" and not Path(u.database).exists():
        raise NoDatabase(f"there is no database at {u.database} (verifying never creates one)")
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            return signing.public_keys(session)
    finally:
        engine.dispose()


def run_verify(file, database: str | None = None, key: str | None = None) -> int:
    """Check ``file`` against ``key`` (a public key file) or the keys in ``database``; print the outcome."""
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
        else:
            from ...cli import database_url

            url = database_url(database)
            keys = _keys_from_database(url)
            source = f"database {url}"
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
    result = signing.verify_bytes(data, keys)
    if result.valid:
        doc = result.document or {}
        what = ""
        if doc:
            what = f" ({(doc.get('unit') or {}).get('serial')} {doc.get('kind')} revision {doc.get('revision')}, " \
                   f"status {doc.get('status')})"
        print(f"{file}: OK, {result.message}{what}")
        return OK
    stream = sys.stderr
    print(f"{file}: FAILED, {result.message}", file=stream)
    return TAMPERED if result.code == "tampered" else UNCHECKED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run_verify(sys.argv[1], key=os.environ.get("IMULAB_VERIFY_KEY")))

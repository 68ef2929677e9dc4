"""``Idempotency-Key`` for POSTs that create records, and answers that cannot fail after the commit.

A fixture that lost an answer (a reset, a timeout, a 503) sends the same
request again with the same key; it must get the first answer (same id) and
nothing new may be stored. The rules (README "Retries and Idempotency-Key"),
after the IETF draft *The Idempotency-Key HTTP Header Field*:

* the key is 1-255 visible ASCII characters (a UUID is the usual choice), and
  it is scoped to the caller: the API token, or the logged-in user;
* the same key with the same request (method, path, query and body bytes)
  within :data:`RETENTION` returns the stored answer (status and body, plus
  ``Idempotent-Replayed: true``) and stores nothing;
* the same key with a different request is refused (422 naming the header);
* two requests with the same key at once store exactly one record: the key is
  written in the same transaction as the record, under a unique constraint, so
  the second one waits for the first and then gets its answer;
* only successful creations are kept (a 4xx stored nothing, so a retry may be
  corrected and sent again with the same key); keys are dropped after
  :data:`RETENTION`.

Every create path uses one :class:`Idempotency` (the ``Idem`` dependency of
:mod:`imulab.app.auth.deps` reads the header) with
three calls: :meth:`~Idempotency.lookup` before the computation,
:meth:`~Idempotency.claim` first in the write transaction, and
:meth:`~Idempotency.commit`, which renders the answer, stores it with the key,
commits, and returns it: nothing that can fail runs after the commit.
"""

from __future__ import annotations

import hashlib
import json
import time
import zlib
from datetime import datetime, timedelta
from typing import Any

import sqlalchemy as sa
from fastapi.responses import Response
from pydantic import BaseModel
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Mapped, Session, mapped_column
from starlette.concurrency import run_in_threadpool

from .busy import Busy
from .db import Base, UTCDateTime, read_only, utcnow
from .errors import FieldError
from .strict_json import BIG_BODY

HEADER = "Idempotency-Key"
#: How long a key is remembered (a retrying fixture gives up within minutes).
RETENTION = timedelta(hours=24)
MAX_KEY = 255


class IdempotencyKey(Base):
    """A key a caller used for a creating POST, and the answer it got."""

    __tablename__ = "idempotency_keys"
    __table_args__ = (sa.UniqueConstraint("principal", "key", name="uq_idempotency_keys_principal_key"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    principal: Mapped[str] = mapped_column(sa.String(64))
    key: Mapped[str] = mapped_column(sa.String(MAX_KEY))
    request_sha256: Mapped[str] = mapped_column(sa.String(64))
    status_code: Mapped[int] = mapped_column(sa.Integer)
    #: The answer's JSON body, zlib-compressed.
    response: Mapped[bytes] = mapped_column(sa.LargeBinary)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)


class KeyReused(FieldError):
    """The key was used for a different request (422)."""

    def __init__(self):
        super().__init__(HEADER, f"this {HEADER} was already used for a different request (another body or path) "
                                 f"within the last {RETENTION.total_seconds() / 3600:g} h; send a new key for a new "
                                 "request", type="idempotency_key", loc=["header", HEADER])


class Replay(Exception):
    """Answer with a stored response (the same key and request came before)."""

    def __init__(self, status_code: int, body: bytes):
        self.status_code, self.body = status_code, body


def render(content: Any) -> bytes:
    """The JSON body of an answer, as FastAPI would render it (pydantic models through pydantic)."""
    if isinstance(content, BaseModel):
        return content.model_dump_json().encode()
    if isinstance(content, bytes):  # already rendered (e.g. a replay's arrays by orjson)
        return content
    return json.dumps(content, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()


def principal_scope(principal) -> str:
    user_id = getattr(principal, "user_id", None)
    if user_id is not None:
        return f"user:{user_id}"
    if principal.token_id is not None:
        return f"token:{principal.token_id}"
    return f"name:{principal.name}"


async def request_sha256(method: str, path: str, query: str, body: bytes) -> str:
    """SHA-256 over the request (method, path, query, then the body's bytes): what a replay must match.

    A large body (one the compute gate takes, :data:`~imulab.app.strict_json.BIG_BODY`) is hashed on a
    worker thread: ~2 ms for 3 MB, off the event loop (hashlib releases the GIL while it hashes).
    """
    h = hashlib.sha256(f"{method} {path}?{query}\n".encode())
    if len(body) < BIG_BODY:
        h.update(body)
    else:
        await run_in_threadpool(h.update, body)
    return h.hexdigest()


#: Seconds between two sweeps of a caller's expired keys in one process (a sweep is a DELETE; keys are
#: looked up with their age, so one kept a little longer is never replayed).
SWEEP_S = 60.0
_swept: dict[str, float] = {}


def _drop_expired(session: Session, principal: str) -> None:
    """Expired keys of this caller make room (and keep the table small): at most once a :data:`SWEEP_S`."""
    now = time.monotonic()
    if now - _swept.get(principal, -SWEEP_S) < SWEEP_S:
        return
    _swept[principal] = now
    session.execute(sa.delete(IdempotencyKey).where(IdempotencyKey.principal == principal,
                                                    IdempotencyKey.created_at <= utcnow() - RETENTION))


def _insert_key(session: Session, **values):
    """``INSERT ... ON CONFLICT (principal, key) DO NOTHING RETURNING id`` in the session's dialect (PostgreSQL
    and SQLite >= 3.35 both have it); the id is None when the key was already taken."""
    insert = pg_insert if session.get_bind().dialect.name == "postgresql" else sqlite_insert
    return (insert(IdempotencyKey).values(**values)
            .on_conflict_do_nothing(index_elements=["principal", "key"]).returning(IdempotencyKey.id))


class Idempotency:
    """One request's key (or none) and the three steps of a creating POST."""

    def __init__(self, key: str | None = None, principal: str = "", request_sha256: str = ""):
        self.key, self.principal, self.request_sha256 = key, principal, request_sha256

    def _find(self, session: Session) -> IdempotencyKey | None:
        return session.scalar(sa.select(IdempotencyKey).where(
            IdempotencyKey.principal == self.principal, IdempotencyKey.key == self.key,
            IdempotencyKey.created_at > utcnow() - RETENTION))

    def _replay_or_reject(self, row: IdempotencyKey) -> None:
        if row.request_sha256 != self.request_sha256:
            raise KeyReused()
        raise Replay(row.status_code, zlib.decompress(row.response))

    def lookup(self, session: Session, also=None):
        """Before the work: raise :class:`Replay` (or :class:`KeyReused`) if the key was used; ends the read.

        ``also(session)``: a further read of the caller's, done in the same read transaction (one round trip
        pair less); its value is returned.
        """
        row = found = None
        with read_only():
            if self.key is not None:
                row = self._find(session)
            if also is not None:
                found = also(session)
            session.commit()  # end the read transaction (nothing held during the computation)
        if row is not None:
            self._replay_or_reject(row)
        return found

    def claim(self, session: Session) -> None:
        """First in the write transaction: take the key, or raise :class:`Replay` if another request did.

        One ``INSERT ... ON CONFLICT DO NOTHING RETURNING id`` (no SELECT before it: :meth:`lookup` looked
        before the work). On PostgreSQL a concurrent request with the same key waits in that INSERT, on the
        unique constraint, until the first commits (then no row comes back and it replays the first answer)
        or rolls back (then the row is its own and it goes on).
        """
        if self.key is None:
            return
        _drop_expired(session, self.principal)
        self._id = session.scalar(_insert_key(session, principal=self.principal, key=self.key,
                                              request_sha256=self.request_sha256, status_code=0, response=b"",
                                              created_at=utcnow()))
        if self._id is None:  # the key is taken: the other request's answer, once it is committed
            session.rollback()
            with read_only():
                row = self._find(session)
                session.commit()
            if row is None:  # the other request rolled back and its key with it: let the client retry
                raise Busy(f"another request with the same {HEADER} was under way; retry") from None
            self._replay_or_reject(row)

    def commit(self, session: Session, content: Any, status_code: int = 201) -> Response:
        """Render the answer, store it with the key, commit; return it (nothing can fail after the commit)."""
        body = render(content)
        if self.key is not None:
            session.execute(sa.update(IdempotencyKey).where(IdempotencyKey.id == self._id)
                            .values(status_code=status_code, response=zlib.compress(body, 1)))
        session.commit()
        return Response(content=body, status_code=status_code, media_type="application/json")


def replay_response(exc: Replay) -> Response:
    """The stored answer of the first request with this key (errors.py answers :class:`Replay` with it)."""
    return Response(content=exc.body, status_code=exc.status_code, media_type="application/json",
                    headers={"Idempotent-Replayed": "true"})

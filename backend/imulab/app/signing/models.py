from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, UTCDateTime, utcnow


class SigningKey(Base):
    """The workbench's Ed25519 key pair that signs exported calibration files.

    Generated once, on first use, and kept in the database so it travels with
    the records it signs (one backup, one key for every server process on a
    shared PostgreSQL; ``imulab verify --database URL`` reads the public half
    from here). Retired keys stay so that old files keep verifying.
    ``private_key_pem`` is PKCS#8, encrypted when ``IMULAB_SIGNING_KEY_PASSPHRASE``
    was set at generation time.
    """

    __tablename__ = "signing_keys"

    id: Mapped[int] = mapped_column(primary_key=True)
    key_id: Mapped[str] = mapped_column(sa.String(80), unique=True)
    algorithm: Mapped[str] = mapped_column(sa.String(16), default="Ed25519")
    public_key: Mapped[bytes] = mapped_column(sa.LargeBinary)
    private_key_pem: Mapped[str] = mapped_column(sa.Text)
    encrypted: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    retired_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)

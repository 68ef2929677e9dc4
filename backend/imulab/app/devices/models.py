"""The devices of the stations (table of migration 0010): what API servers in relay mode list."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow


class StationDevice(Base):
    """One device connected on one station (``imulab station``).

    ``info`` is the device as ``GET /api/devices/{id}`` shows it, refreshed with
    ``heartbeat_at`` about every second by the owning station; a row whose
    heartbeat is older than :data:`imulab.app.devices.registry.STALE_S` belongs
    to a station that stopped without saying so (its devices are not listed).
    Ownership itself is the station's advisory lock, not this row.
    """

    __tablename__ = "station_devices"

    device_id: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    station: Mapped[str] = mapped_column(sa.String(120), index=True)
    kind: Mapped[str] = mapped_column(sa.String(16))
    info: Mapped[dict] = mapped_column(JSONType)
    started_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    heartbeat_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

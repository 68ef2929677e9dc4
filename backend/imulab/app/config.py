"""Service settings: every ``IMULAB_*`` variable, in one pydantic-settings object.

:class:`Settings` holds each variable the package reads from the environment,
with its type, default and a description; nothing else in ``imulab`` reads
``os.environ`` for an ``IMULAB_*`` name. Arguments given to the constructor
(``Settings(database_url=...)``, the command line's ``--database``) win over
the environment. The README's table of variables is :func:`markdown_table`
(``python -m imulab.app.config`` prints it; a test keeps the two equal).

A few fields are options of one app that the command line or the tests set
(``simulate``, ``jobs_mode``, ``seed_demos``, ``relay``); they are marked ``env=False``
and never read from the environment.
"""

from __future__ import annotations

import os
from typing import Any, Literal

from pydantic import Field
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, EnvSettingsSource, PydanticBaseSettingsSource, SettingsConfigDict

PREFIX = "IMULAB_"
DEFAULT_DATABASE_URL = "sqlite:///var/imulab.db"
#: Largest request body accepted (bytes). 6 faces x 10 s x 200 Hz is ~0.8 MB of
#: JSON and 24 rate-table cases ~3 MB; an hour of 6-channel 200 Hz data ~90 MB
#: (that goes through a capture upload, not one JSON body).
DEFAULT_MAX_BODY = 32 * 1024 * 1024
#: Files of a replay upload: a 1 h drive at 200 Hz is a 63 MB capture CSV.
DEFAULT_MAX_UPLOAD = 256 * 1024 * 1024
#: Seed of the simulated unit when ``IMULAB_SIMULATE_SEED`` is unset.
DEFAULT_SIMULATE_SEED = 1
#: Longest wait for a lock or a connection, s (``IMULAB_DB_BUSY_TIMEOUT_S``).
DEFAULT_BUSY_TIMEOUT_S = 10.0
#: Where ``make chromium`` / the Debian package put the browser that prints PDF certificates.
DEFAULT_CHROMIUM = "/usr/bin/chromium"

_NOT_FROM_ENV = {"env": False}


class _EnvOnlyDeclared(EnvSettingsSource):
    """The environment, for the fields that are environment variables (not ``env=False`` options)."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        if (field.json_schema_extra or {}).get("env") is False:
            return None, field_name, False
        return super().get_field_value(field, field_name)


class Settings(BaseSettings):
    """Every ``IMULAB_*`` variable (the field name upper-cased after the prefix) and the app's own options."""

    model_config = SettingsConfigDict(env_prefix=PREFIX, env_ignore_empty=True, frozen=True, extra="forbid")

    database_url: str = Field(DEFAULT_DATABASE_URL, description=(
        "SQLAlchemy URL of the database, when `--database` is not given: `sqlite:///PATH` (relative to the "
        "working directory; WAL mode) or `postgresql+psycopg://user@host:5432/db`"))
    db_busy_timeout_s: float = Field(DEFAULT_BUSY_TIMEOUT_S, gt=0, description=(
        "longest wait for a busy database (a lock, a pooled connection), s; then 503 with Retry-After"))
    max_body_bytes: int = Field(DEFAULT_MAX_BODY, gt=0, description=(
        "largest request body accepted, bytes (larger: 413)"))
    compute_slots: int = Field(2, ge=0, description=(
        "large requests (a calibration's or a replay's body of 256 kB or more) computed at once per server "
        "process; the others wait their turn, first come first served, without holding a thread (0: no limit)"))
    max_upload_bytes: int = Field(DEFAULT_MAX_UPLOAD, gt=0, description=(
        "largest file upload accepted (a replay's capture CSV and NMEA log), bytes (larger: 413)"))
    simulate_seed: int | None = Field(DEFAULT_SIMULATE_SEED, description=(
        "seed of the simulated IMU's errors with `--simulate`; fixed by default so `make run` finds the same "
        "simulated unit after a restart (a procedure in progress resumes on the unit it started with)"))
    simulate_chamber_speed: float = Field(1.0, gt=0, description=(
        "thermal seconds per real second of the simulated temperature chamber"))
    demos: bool = Field(True, description=(
        "`imulab serve` queues the study's two demo drives as replays when the database has none; `0` turns "
        "it off"))
    signing_key_passphrase: str | None = Field(None, description=(
        "passphrase that encrypts the workbench signing key when it is first generated (and unlocks it "
        "afterwards); unset: the key is stored unencrypted in the database"))
    chromium: str = Field(DEFAULT_CHROMIUM, description=(
        "Chromium executable that prints PDF certificates (else `chromium` on PATH)"))
    verify_key: str | None = Field(None, description=(
        "public key file for `python -m imulab.app.tools.file_verify FILE` (as `imulab verify --key`)"))

    #: Connect a simulated 3DM-GX3-25, rate table and GPS at start (``imulab serve --simulate``).
    jobs: Literal["auto", "engine", "thread"] = Field("auto", description=(
        "who runs background jobs: `auto`, `imulab worker` processes (the job engine) on PostgreSQL and the "
        "server itself on SQLite; `engine` or `thread` forces one"))
    approval_four_eyes: bool = Field(True, description=(
        "four-eyes approval while an admin has not set it in the lab settings: whoever recorded a calibration "
        "or ran its procedure may not approve it; `0` turns it off"))
    simulate_autopilot: Literal["px4", "ardupilot", "none"] = Field("px4", description=(
        "the simulated flight controller `--simulate` connects: `px4`, `ardupilot` or `none`"))
    simulate_knock: str | None = Field(None, description=(
        "`--simulate`: knock units on the fixture, `imu-2:+y` (comma-separated): the first time imu-2 is turned "
        "+y up it rattles there, so that capture fails its checks (a retake turns it again, still); for "
        "trying the failed-slot path"))
    simulate_vehicle_in_chamber: bool = Field(True, description=(
        "`--simulate` puts the simulated flight controller in the simulated temperature chamber (its IMUs take "
        "a thermal procedure); `0` leaves it outside"))

    simulate: bool = Field(False, json_schema_extra=_NOT_FROM_ENV)
    #: Simulated IMUs ``--simulate`` connects on the one fixture, table and chamber (``--imus N``).
    simulate_imus: int = Field(1, ge=1, le=64, json_schema_extra=_NOT_FROM_ENV)
    #: Who runs this app's jobs, overriding ``jobs``: "engine", "thread", or "inline" (in the request; tests).
    jobs_mode: str | None = Field(None, json_schema_extra=_NOT_FROM_ENV)
    #: Queue the study's two demo drives as replays when the database has none (``imulab serve`` sets it from
    #: ``demos``; an app built by a test does not seed).
    seed_demos: bool = Field(False, json_schema_extra=_NOT_FROM_ENV)
    #: Relay mode (``imulab serve --workers N``, ``--relay``): the devices and the procedures' live side
    #: belong to ``imulab station`` processes; this server relays them (PostgreSQL only).
    relay: bool = Field(False, json_schema_extra=_NOT_FROM_ENV)
    #: One of several processes on one listening socket (``serve --workers N``): large uploads end their
    #: connection, so the next one goes to the least busy process (:mod:`imulab.app.balance`).
    shares_socket: bool = Field(False, json_schema_extra=_NOT_FROM_ENV)

    @property
    def job_runner(self) -> str:
        """The runner of this app's jobs: ``jobs_mode`` when given, else ``jobs``."""
        return self.jobs_mode or self.jobs

    @classmethod
    def settings_customise_sources(cls, settings_cls: type[BaseSettings], init_settings: PydanticBaseSettingsSource,
                                   env_settings: PydanticBaseSettingsSource, dotenv_settings: PydanticBaseSettingsSource,
                                   file_secret_settings: PydanticBaseSettingsSource):
        # Arguments, then the environment; no .env file or secrets directory (a server reads what it is given).
        return init_settings, _EnvOnlyDeclared(settings_cls)


def get_settings(**overrides: Any) -> Settings:
    """The settings as the environment holds them now (read on each call: they are read at start-up and on rare
    paths only, so a test's ``monkeypatch.setenv`` takes effect without a cache to clear)."""
    return Settings(**overrides)


def env_fields() -> dict[str, FieldInfo]:
    """``{variable name: field}`` of every environment variable, in declaration order."""
    return {PREFIX + name.upper(): f for name, f in Settings.model_fields.items()
            if (f.json_schema_extra or {}).get("env") is not False}


def _default_text(f: FieldInfo) -> str:
    d = f.default
    if d is None:
        return "unset"
    if d is True or d is False:
        return "`1`" if d else "`0`"
    if d in (DEFAULT_MAX_BODY, DEFAULT_MAX_UPLOAD):
        return f"`{d}` ({d // 1048576} MiB)"
    return f"`{d}`"


def markdown_table() -> str:
    """The README's table of environment variables (one row per :func:`env_fields` entry)."""
    rows = ["| variable | what | default |", "|---|---|---|"]
    for name, f in env_fields().items():
        rows.append(f"| `{name}` | {f.description} | {_default_text(f)} |")
    return "\n".join(rows)


def pass_to_children(**values: str) -> None:
    """Set ``IMULAB_*`` variables for the processes this one starts (``serve --workers N``'s workers).

    The one place the package writes the environment; ``values`` are field names.
    """
    for name, value in values.items():
        assert name in Settings.model_fields, name
        os.environ[PREFIX + name.upper()] = value


if __name__ == "__main__":  # pragma: no cover
    print(markdown_table())

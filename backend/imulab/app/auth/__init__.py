"""Bearer tokens and roles (fixture, technician, supervisor, admin)."""

from .cli import create_token_cli  # noqa: F401  (imulab token create)

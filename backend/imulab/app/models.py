"""All tables, imported in one place so the metadata is complete."""

from .analyses.models import NoiseAnalysis
from .audit.models import AuditEvent
from .auth.models import ApiToken
from .calibrations.models import Calibration
from .captures.models import Capture
from .db import Base
from .replays.models import Replay
from .units.models import Unit

__all__ = ["AuditEvent", "ApiToken", "Base", "Calibration", "Capture", "NoiseAnalysis", "Replay", "Unit"]

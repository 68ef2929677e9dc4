"""All tables, imported in one place so the metadata is complete."""

from .analyses.models import NoiseAnalysis
from .audit.models import AuditEvent
from .auth.models import ApiToken
from .calibrations.models import Calibration
from .captures.models import Capture
from .db import Base
from .devices.models import StationDevice
from .signing.models import SigningKey
from .idempotency import IdempotencyKey
from .lab.models import LabSettings
from .records.models import CalibrationApproval, CertificatePdf, ModelLimits
from .procedures.models import Procedure, ProcedureCapture, ProcedureEvent
from .recordings.models import Recording, RecordingChunk
from .replays.models import Replay
from .units.models import Unit
from .users.models import LoginFailure, User, UserSession
from .vehicles.models import VehicleWrite

__all__ = ["AuditEvent", "ApiToken", "Base", "Calibration", "CalibrationApproval", "Capture", "CertificatePdf", "IdempotencyKey", "LabSettings", "ModelLimits",
           "NoiseAnalysis", "Procedure", "ProcedureCapture", "ProcedureEvent", "Recording", "RecordingChunk",
           "Replay", "SigningKey", "StationDevice", "Unit", "User", "UserSession", "LoginFailure", "VehicleWrite"]

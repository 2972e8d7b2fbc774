"""Request and response bodies (JSON), one module per resource; shared types in ``common``.  Angles in
degrees, time in seconds; signs: docs/method.md.

The routers import from the resource modules; this package re-exports the names the single
``backend/api/schemas.py`` had, so ``from backend.api.schemas import X`` keeps working."""

from backend.api.schemas.audit import AuditOut
from backend.api.schemas.auth import ClinicOut, LoginIn, PasswordChangeIn, UserOut
from backend.api.schemas.common import Side, Status, Task, WarningOut
from backend.api.schemas.patients import PatientDetail, PatientIn, PatientOut
from backend.api.schemas.recordings import SensorFileOut, SensorPairingOut
from backend.api.schemas.sessions import (
    AnalysisOut,
    AnglesOut,
    BandWidthOut,
    FileOut,
    SessionBrief,
    SessionCreated,
    SessionOut,
    SessionPatch,
)
from backend.api.schemas.warning_kinds import WarningKindOut

__all__ = [
    "AnalysisOut", "AnglesOut", "AuditOut", "BandWidthOut", "ClinicOut", "FileOut", "LoginIn", "PasswordChangeIn",
    "PatientDetail", "PatientIn", "PatientOut", "SensorFileOut", "SensorPairingOut", "SessionBrief",
    "SessionCreated", "SessionOut", "SessionPatch", "Side", "Status", "Task", "UserOut", "WarningKindOut",
    "WarningOut",
]

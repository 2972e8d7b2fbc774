"""The audit log (routers/audit.py)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel


class AuditOut(BaseModel):
    id: int
    at: datetime
    user_id: int | None
    action: str
    patient_id: int | None
    session_id: int | None
    client: str | None
    detail: dict

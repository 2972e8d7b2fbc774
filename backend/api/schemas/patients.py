"""Patients (routers/patients.py)."""

from __future__ import annotations

from datetime import date, datetime

from pydantic import BaseModel, Field

from backend.api.schemas.sessions import SessionBrief
from backend.api.strict_input import MultiLine, SingleLine


class PatientIn(BaseModel):
    display_name: SingleLine = Field(min_length=1, max_length=200, description="name as the clinic writes it")
    external_id: SingleLine | None = Field(None, max_length=100, description="the clinic's record number")
    date_of_birth: date | None = None
    notes: MultiLine = Field("", max_length=5000)


class PatientOut(BaseModel):
    id: int
    display_name: str
    pseudonym: str
    external_id: str | None
    date_of_birth: date | None
    notes: str
    created_at: datetime
    session_count: int
    last_session_at: datetime | None


class PatientDetail(PatientOut):
    sessions: list[SessionBrief]

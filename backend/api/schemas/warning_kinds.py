"""The warning table (routers/warning_kinds.py)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class WarningKindOut(BaseModel):
    """One row of the warning table (estimator/warning_codes.py)."""
    code: str
    title: str = Field(description="a few words a clinician reads first")
    meaning: str = Field(description="what it means for the angles and what to do (may be empty)")

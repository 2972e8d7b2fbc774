"""Types several resources share: the side and task of a recording, an analysis' status, a warning."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

Side = Literal["right", "left"]
Task = Literal["lunge", "squat", "gait", "other"]
Status = Literal["queued", "running", "done", "failed"]


class WarningOut(BaseModel):
    """One warning of a recording or an analysis: look ``code`` up in ``GET /api/warnings`` for the
    clinician's title and meaning; ``text`` is the full message for this recording (numbers included)."""
    code: str = Field(description="a code of GET /api/warnings (an unknown one is shown as a note)")
    text: str = Field(description="the full text for this recording")

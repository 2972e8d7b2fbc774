"""Repetitions / gait cycles of a session (routers/cycles.py)."""

from __future__ import annotations

from pydantic import BaseModel


class ExclusionIn(BaseModel):
    excluded: bool

"""Uploaded recording files before they become a session: which file is which sensor (routers/recordings.py)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class SensorFileOut(BaseModel):
    file: str = Field(description="the file's name as uploaded")
    device_id: str | None
    rate_hz: float
    duration_s: float
    samples: int


class SensorPairingOut(BaseModel):
    """Which uploaded file is the thigh and which the shank, by the command line's rule: device tags that name
    the segments decide; otherwise ``thigh``/``shank`` are null and the user must choose (never file order)."""

    format: str
    sensors: list[SensorFileOut] = Field(description="one per file for per-sensor formats; empty otherwise")
    thigh: int | None = Field(description="index into sensors, when the device tags decide")
    shank: int | None
    decided_by: str | None = Field(description='"device tags", or null: ask the user')

"""Live recording: serial ports, a capture's start, status and the session it becomes (routers/live.py)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from backend.api.deps import MAX_ROW_ID
from backend.api.schemas.common import Side, Task, WarningOut
from backend.api.strict_input import SingleLine
from backend.services.live import MIN_STORE_S


class PortOut(BaseModel):
    port: str
    busy: bool = Field(description="a capture is recording on it")
    capture_id: str | None = Field(None, description="that capture, if it is your clinic's")
    product: str | None = Field(None, description="Xsens USB product, when the port is one")


class PortsOut(BaseModel):
    ports: list[PortOut]
    patterns: list[str] = Field(description="GENULAB_LIVE_PORTS: the globs the ports are taken from")


class LiveStartIn(BaseModel):
    port: SingleLine = Field(min_length=1, max_length=300, description="serial port of the Awinda station/dongle "
                                                                       "or of the first MTi (from GET /api/live/ports)")
    port2: SingleLine | None = Field(None, max_length=300, description="serial port of the second MTi (two MTis)")
    patient_id: int = Field(ge=1, le=MAX_ROW_ID)
    side: Side
    task: Task
    thigh_id: SingleLine = Field(min_length=1, max_length=40, description="device id of the thigh sensor, e.g. "
                                                                          "00B4227B")
    shank_id: SingleLine = Field(min_length=1, max_length=40, description="device id of the shank sensor")
    rate_hz: int = Field(100, ge=1, le=2000, description="output / update rate, Hz")
    kind: Literal["auto", "awinda", "mti"] = "auto"


class LiveSensorOut(BaseModel):
    segment: str
    device_id: str
    port: str
    connected: bool
    rssi_dbm: int | None = None
    samples_received: int
    samples_written: int
    lost_samples: int
    duplicates: int
    late: int
    filled_samples: int | None = None
    bus_id: int | None = None


class LiveCaptureOut(BaseModel):
    id: str
    state: str = Field(description="connecting | recording | stopped | disconnected | stored | interrupted "
                                   "(its API process stopped and what it recorded could not become a session: "
                                   "error says why)")
    kind: str
    port: str
    port2: str | None
    patient_id: int = Field(ge=1, le=2**63 - 1)
    side: Side
    task: Task
    thigh_id: str
    shank_id: str
    rate_hz: int
    started_at: datetime
    started_by: int
    duration_s: float = Field(description="seconds of data both sensors have (rows of the CSV)")
    samples: int
    dropped_packets: int
    skipped_bytes: int
    sensors: list[LiveSensorOut]
    devices: list[dict[str, Any]]
    alignment: dict[str, Any] | None
    warnings: list[WarningOut] = Field(description="the recorder's notes so far")
    error: str | None = Field(description="why the capture ended by itself (e.g. the device was unplugged)")
    stop_reason: str | None
    can_store: bool = Field(description=f"POST …/stop will store it (not stored yet, ≥ {MIN_STORE_S:g} s)")
    session_id: int | None
    raw_files: list[str]
    ws_path: str
    recorder_here: bool = Field(True, description="this API process runs the capture's recorder (the "
                                                  "WebSocket preview's signals stream only from that one)")
    updated_at: datetime | None = Field(None, description="when the recorder's process last wrote this status "
                                                          "(another process' capture)")


class RawFileOut(BaseModel):
    filename: str
    size_bytes: int
    sha256: str


class LiveStoredOut(BaseModel):
    capture_id: str
    id: int = Field(description="the new recording session")
    patient_id: int
    analysis_id: int
    status: Literal["queued"]
    duration_s: float
    samples: int
    warnings: list[WarningOut] = Field(description="the reader's and the recorder's notes; "
                                                   "input_capture_ended_early when it ended by itself")
    raw_files: list[RawFileOut] = Field(description="raw Xbus logs kept on the server (data_dir/live/<capture id>/)")

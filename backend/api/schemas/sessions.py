"""Recording sessions, their analyses and angles (routers/sessions.py; a session is created under a
patient, routers/patients.py).  Angles in degrees, time in seconds; signs: docs/method.md."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from backend.api.schemas.common import Side, Status, Task, WarningOut
from backend.api.strict_input import MultiLine


class AnalysisOut(BaseModel):
    id: int
    status: Status
    stage: str
    progress_pct: float
    estimator_version: str | None
    requested_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    warnings: list[WarningOut]
    error_message: str | None


class FileOut(BaseModel):
    filename: str
    size_bytes: int
    sha256: str


class SessionOut(BaseModel):
    id: int
    patient_id: int
    format: str
    side: Side
    task: Task
    thigh_id: str | None
    shank_id: str | None
    sampling_rate_hz: float
    duration_s: float
    n_samples: int
    recorded_at: datetime | None
    uploaded_at: datetime
    source: str
    parse_warnings: list[WarningOut] = Field(description="notes from reading the files")
    files: list[FileOut]
    status: Status = Field(description="status of the newest analysis")
    progress_pct: float
    analysis: AnalysisOut = Field(description="the newest analysis (may be a re-run in progress)")
    result: AnalysisOut | None = Field(description="the analysis whose angles are served (newest done one)")
    warnings: list[WarningOut] = Field(description="warnings of the served result (the reader's and the "
                                                   "estimator's)")
    quality: dict | None = None
    clinician_note: str = ""


class SessionPatch(BaseModel):
    clinician_note: MultiLine | None = Field(None, max_length=5000, description="free text printed on the report")


class SessionBrief(BaseModel):
    id: int
    side: Side
    task: Task
    format: str
    recorded_at: datetime | None
    uploaded_at: datetime
    duration_s: float
    status: Status
    progress_pct: float
    # so that two sessions of one day can be told apart in the list (issue 14.14)
    file_names: list[str] = []
    warning_count: int = 0          # warnings of the result shown (none until an analysis has finished)


class SessionCreated(BaseModel):
    id: int
    patient_id: int
    analysis_id: int
    status: Status
    warnings: list[WarningOut] = Field(description="notes from reading the files")


class BandWidthOut(BaseModel):
    median: float = Field(description="median ±2·sd half-width, degrees")
    widest: float = Field(description="largest ±2·sd half-width, degrees")


class AnglesOut(BaseModel):
    model_config = ConfigDict(json_schema_extra={"description": "one value per input sample; degrees"})
    session_id: int
    analysis_id: int
    estimator_version: str | None
    side: Side
    step: int = Field(1, description="every step-th sample is returned (see max_points); 1 = all")
    time_s: list[float]
    flexion_deg: list[float]
    flexion_sd_deg: list[float]
    varus_deg: list[float]
    varus_sd_deg: list[float]
    internal_rotation_deg: list[float]
    internal_rotation_sd_deg: list[float]
    band_meaning: str = Field(description="what the ±2·sd band contains, one plain sentence "
                                          "(estimator.uncertainty.BAND_MEANING)")
    band_width_deg: dict[str, BandWidthOut | None] = Field(
        default_factory=dict, description="per angle (flexion, varus, internal_rotation): the median and widest "
                                          "half-width of its ±2·sd band over every sample, also when the series "
                                          "are decimated (estimator.uncertainty.band_half_width)")

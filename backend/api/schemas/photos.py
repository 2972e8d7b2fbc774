"""Standing photos of a session and its photo alignment (routers/photos.py).  Marker coordinates are
pixels of the upright (EXIF-turned) image, x to the right, y down."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

View = Literal["side", "front"]
Landmark = Literal["hip", "knee", "ankle"]


class MarkerOut(BaseModel):
    x: float
    y: float
    confidence: float
    manual: bool
    sd_px: float | None = None
    colour: str | None = None


class CandidateOut(BaseModel):
    x: float
    y: float
    radius_px: float
    roundness: float


class TiltOut(BaseModel):
    tilt_deg: float = Field(description="side photo: sagittal tilt (distal end anterior +); front photo: frontal "
                                        "tilt (distal end medial +)")
    sd_deg: float


class PlausibilityOut(BaseModel):
    checked: bool = Field(description="false until all three markers are placed")
    looks_like_view: str | None = Field(description="'side', 'front', or null: could not tell")
    looks_like_leg: str | None = None
    foot_points_to: str | None = Field(None, description="side-looking photo: the image edge the foot points to")
    confidence: float = Field(description="0–1 that the photo is the view and leg it was given as")
    refused: bool = False
    note: str | None = Field(None, description="plain words when the check was unsure or saw a contradiction")
    evidence: dict = Field(default_factory=dict, description="the measurements, in shank lengths")


class PhotoOut(BaseModel):
    id: int
    view: View
    filename: str
    size_bytes: int
    width: int = Field(description="of the upright image, px")
    height: int
    exif_orientation: int
    roll_deg: float | None = Field(description="camera roll corrected (true down's angle from the image's "
                                               "down, counter-clockwise on screen); null: none assumed")
    facing: str | None = Field(description="side photo: the image edge the patient faces")
    uploaded_at: datetime
    updated_at: datetime
    ok: bool = Field(description="all three markers placed and the tilts computed")
    markers: dict[str, MarkerOut]
    candidates: dict[str, list[CandidateOut]]
    problems: list[str]
    tilts: dict[str, TiltOut] | None
    plausibility: PlausibilityOut | None = Field(None, description=(
        "is it the view and leg it was given as (docs/photos.md); a photo that clearly is not is refused at "
        "upload (422); otherwise a note says what was unclear"))
    image_url: str
    annotated_url: str


class AlignmentOut(BaseModel):
    id: int
    created_at: datetime
    side_photo_id: int | None
    front_photo_id: int | None
    standing_angles_deg: dict[str, float]
    document: dict
    used_by_current_result: bool


class PhotosOut(BaseModel):
    session_id: int
    side: PhotoOut | None
    front: PhotoOut | None
    alignment: AlignmentOut | None
    calibration: str = Field(description="of the session's current result: 'photo' or 'standing' (or null)")


class MarkerIn(BaseModel):
    x: float = Field(ge=-0.5)
    y: float = Field(ge=-0.5)


class PhotoPatch(BaseModel):
    markers: dict[Landmark, MarkerIn | None] = Field(
        default_factory=dict, description="landmark → new position (placed by hand), or null: back to the "
                                          "detected marker")
    roll_deg: float | None = Field(None, ge=-30, le=30)
    facing: Literal["right", "left"] | None = None


class AlignmentSaved(BaseModel):
    alignment: AlignmentOut | None
    analysis_id: int
    status: str

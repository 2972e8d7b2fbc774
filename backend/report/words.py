"""The clinician's words for what the report prints: tasks, formats, metrics, estimator warnings.

The warning rules are those of the dashboard (frontend/js/words.js), so screen and paper say the same;
the estimator's full text is printed below each plain-word title.
"""

from __future__ import annotations

import re

TASK_WORDS = {"lunge": "Lunge", "squat": "Squat", "gait": "Walking", "other": "Other"}
SIDE_WORDS = {"right": "Right knee", "left": "Left knee"}
FORMAT_WORDS = {"csv": "open CSV session", "xsens-txt": "Xsens MT Manager text exports",
                "xsens-dot": "Xsens DOT CSV exports", "mtb": "Xsens Awinda .mtb log", "live": "live recording"}

# (metric key, column heading, unit, decimals) — the order of the table, as on screen
METRIC_COLUMNS = (
    ("peak_flexion_deg", "Peak flexion", "°", 1),
    ("flexion_rom_deg", "Flexion ROM", "°", 1),
    ("varus_rom_deg", "Varus/valgus ROM", "°", 1),
    ("internal_rotation_rom_deg", "Rotation ROM", "°", 1),
    ("varus_at_peak_flexion_deg", "Varus at peak flexion", "°", 1),
    ("internal_rotation_at_peak_flexion_deg", "Rotation at peak flexion", "°", 1),
    ("duration_s", "Duration", "s", 2),
)

_RULES = (
    (r"photo alignment was not used", "Photo alignment not used",
     "The angles are relative to the standing pose, not to the photos."),
    (r"no quiet standing", "No quiet standing at the start",
     "Angles are relative to the quietest moment, not to upright standing."),
    (r"do not move like the two sides of a knee", "Sensors may be misplaced",
     "Check that one sensor is on the thigh and one on the shank of the same leg and that neither slipped. "
     "The angles are not reliable."),
    (r"knee axis was vertical", "Not a standing knee", "Only the flexion angle is meaningful in this recording."),
    (r"bent only", "Little knee bending",
     "Varus/valgus and rotation are less reliable when the knee hardly bends."),
    (r"saturated", "Sensor out of range",
     "During the fastest movements a sensor hit its limit; angles there may be wrong."),
    (r"interpolated|time gap", "Dropped samples filled in", "A few short gaps in the recording were bridged."),
)


def clinician_warning(text: str) -> dict:
    """{"title", "meaning", "detail"} for one estimator or reader warning."""
    for pattern, title, meaning in _RULES:
        if re.search(pattern, text, flags=re.IGNORECASE):
            return {"title": title, "meaning": meaning, "detail": text}
    return {"title": "Note", "meaning": "", "detail": text}


def number(value: float | None, decimals: int = 1) -> str:
    """A table number: fixed decimals, a true minus sign, no "−0.0"; "–" for a missing value."""
    if value is None:
        return "–"
    text = f"{float(value):.{decimals}f}"
    if text.startswith("-"):
        text = text[1:] if float(text) == 0.0 else "−" + text[1:]
    return text

"""The clinician's words for what the report prints: tasks, formats, metrics, estimator warnings.

A warning's title and meaning come from its code in estimator.warning_codes.WARNING_KINDS — the table the
API serves the dashboard (``GET /api/warnings``), so screen and paper say the same; the full text is
printed below each plain-word title.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from estimator.warning_codes import WARNING_KINDS, AnalysisWarning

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


def warning_pair(value: Any, where: str = "warning") -> tuple[str, str]:
    """``(code, text)`` of an :class:`~estimator.warning_codes.AnalysisWarning` or a ``{"code", "text"}``
    dict; ``ValueError`` naming ``where`` for anything else."""
    if isinstance(value, AnalysisWarning):
        return value.code, value.text
    if isinstance(value, Mapping) and isinstance(value.get("code"), str) and isinstance(value.get("text"), str):
        return value["code"], value["text"]
    raise ValueError(f"{where}: expected an AnalysisWarning or a {{code, text}} dict, got {type(value).__name__}")


def clinician_warning(code: str, text: str) -> dict:
    """{"title", "meaning", "detail"} for one warning: the title and meaning of ``code`` in
    :data:`estimator.warning_codes.WARNING_KINDS`, the full ``text`` as detail.  An unknown code (written
    by a newer version) takes the general reader's remark (``input_note``) when it is a reader's
    (``input_*``), else the general remark (``note``) — a real title either way."""
    kind = WARNING_KINDS.get(code) or WARNING_KINDS["input_note" if code.startswith("input_") else "note"]
    return {"title": kind.title, "meaning": kind.meaning, "detail": sentence_start(text)}


def sentence_start(text: str) -> str:
    """A detail written as a clause ("the two sensors do not move …") starts as a sentence (issue 14.12)."""
    return text[:1].upper() + text[1:] if text[:1].islower() else text


def number(value: float | None, decimals: int = 1) -> str:
    """A table number: fixed decimals, a true minus sign, no "−0.0"; "–" for a missing value."""
    if value is None:
        return "–"
    text = f"{float(value):.{decimals}f}"
    if text.startswith("-"):
        text = text[1:] if float(text) == 0.0 else "−" + text[1:]
    return text

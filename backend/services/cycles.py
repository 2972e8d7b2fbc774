"""Repetitions and gait cycles of a session, as the dashboard and the report show them.

The numbers come from estimator.repetitions (computed once, here, for every consumer); this module only
loads the stored result and shapes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import date, datetime

import numpy as np
from sqlalchemy import select

from backend.db.models import Analysis, Patient, RecordingSession
from backend.services.results import decode_result
from estimator.repetitions import ANGLES, METRICS, NORMALISED_POINTS, Cycle, cycle_statistics, symmetry_index

# magnitudes (positive by nature), for which the symmetry index is defined
SYMMETRY_METRICS = ("peak_flexion_deg", "flexion_rom_deg", "varus_rom_deg", "internal_rotation_rom_deg", "duration_s")
# numbers measured from the calibration's zero: two legs calibrated differently (one by photo alignment, one
# by the standing pose) have different zeros, so these are not compared; ranges and durations do not
# depend on the zero and still are
ZERO_DEPENDENT_METRICS = ("peak_flexion_deg", "varus_at_peak_flexion_deg", "internal_rotation_at_peak_flexion_deg")
CALIBRATION_WORDS = {"photo": "photo alignment", "standing": "the standing pose"}

METHOD = {
    # shown to the clinician as a sentence (issue 14.12): no file names, a capital letter
    "repetition": "Repetitions: each bend of the knee away from the standing position and back",
    "stride": "Strides: heel strike to heel strike, found from the shank's forward rotation speed (Aminian "
              "2002, Salarian 2004)",
}


def _list(a: np.ndarray) -> list:
    """Numbers rounded to 4 decimals for JSON, None for NaN/±inf; a 2-D array gives a list of lists.  Rounded
    by numpy in one go: a 2 h walk's 6500 strides × 3 angles × 101 points took 13 s one float at a time
    (issue 15.6); numpy may differ from Python's round() in the last digit of a halfway case."""
    a = np.round(np.asarray(a, dtype=float), 4)
    finite = np.isfinite(a)
    if finite.all():
        return a.tolist()
    return np.where(finite, a, None).tolist()


def angles_of(analysis: Analysis, arrays: dict[str, np.ndarray] | None = None
              ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time_s, {angle: degrees}) of an analysis; ``arrays`` = its already decoded result, if at hand."""
    if arrays is None:
        arrays = decode_result(analysis.result_npz)
    return arrays["time_s"], {k: arrays[f"{k}_deg"] for k in ANGLES}


def age_at(date_of_birth: str | date | None, when: datetime | date | None) -> float | None:
    """Age in years (fractional) at ``when``; None when either is unknown or unreadable."""
    if date_of_birth is None or when is None:
        return None
    try:
        born = date.fromisoformat(date_of_birth) if isinstance(date_of_birth, str) else date_of_birth
    except ValueError:
        return None
    day = when.date() if isinstance(when, datetime) else when
    return (day - born).days / 365.2425


def patient_age_for(db, sess: RecordingSession) -> float | None:
    """The patient's age at the session (recorded, else uploaded)."""
    patient = db.get(Patient, sess.patient_id) if sess.patient_id is not None else None
    return age_at(patient.date_of_birth if patient else None, sess.recorded_at or sess.uploaded_at)


def cycles_view(sess: RecordingSession, analysis: Analysis, *, with_curves: bool = True,
                arrays: dict[str, np.ndarray] | None = None, age_years: float | None = None) -> dict:
    """Repetitions or strides of one analysis, their numbers and curves.  ``age_years`` (the patient's age at
    the recording, None: unknown) picks the normative band of a walk: none rather than a wrong population."""
    cycles = [Cycle.from_dict(c) for c in (analysis.cycles or [])]
    excluded = list(analysis.excluded_cycles or [])
    time_s, angles = angles_of(analysis, arrays)
    stats = cycle_statistics(time_s, angles, cycles, excluded)
    kind = cycles[0].kind if cycles else ("stride" if sess.task == "gait" else
                                          "repetition" if sess.task in ("lunge", "squat") else None)
    out = {
        "session_id": sess.id, "analysis_id": analysis.id, "task": sess.task, "side": sess.side, "kind": kind,
        "method": METHOD.get(kind or "", "no cycles for this task"),
        "metrics": list(METRICS), "rows": [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}
                                           for r in stats.rows],
        "mean": {k: (None if v is None else round(v, 4)) for k, v in stats.mean.items()},
        "sd": {k: (None if v is None else round(v, 4)) for k, v in stats.sd.items()},
        "included": stats.included, "excluded": sorted(excluded),
        # what the angles' zero is: the photo alignment the analysis used, or the standing pose
        "calibration": "photo" if analysis.alignment_id is not None else "standing",
    }
    if with_curves:
        out["curves"] = {
            "percent": list(np.linspace(0.0, 100.0, NORMALISED_POINTS)),
            "cycles": {k: _list(stats.curves[k]) for k in ANGLES},
            "mean": {k: _list(stats.curve_mean[k]) for k in ANGLES},
            "sd": {k: _list(stats.curve_sd[k]) for k in ANGLES},
        }
        out["normative"] = None
        out["normative_note"] = ""
        if sess.task == "gait":
            from estimator.normative import knee_flexion_band_for_age
            band, out["normative_note"] = knee_flexion_band_for_age(age_years, NORMALISED_POINTS)
            if band is not None:
                out["normative"] = {"angle": "flexion", "percent": _list(band["percent"]),
                                    "mean_deg": _list(band["mean_deg"]), "sd_deg": _list(band["sd_deg"]),
                                    "citation": band["citation"], "population": band["population"]}
    return out


def set_excluded(analysis: Analysis, number: int, excluded: bool) -> None:
    numbers = {c["number"] for c in (analysis.cycles or [])}
    if number not in numbers:
        raise KeyError(number)
    current = set(analysis.excluded_cycles or [])
    (current.add if excluded else current.discard)(number)
    analysis.excluded_cycles = sorted(current)      # a new list, so the JSON column is marked changed


def latest_done_session(db, clinic_id: int, patient_id: int, task: str, side: str):
    rows = db.execute(select(RecordingSession, Analysis)
                      .join(Analysis, Analysis.id == RecordingSession.current_analysis_id)
                      .where(RecordingSession.clinic_id == clinic_id, RecordingSession.patient_id == patient_id,
                             RecordingSession.task == task, RecordingSession.side == side,
                             RecordingSession.deleted_at.is_(None))
                      .order_by(RecordingSession.recorded_at.desc().nulls_last(),
                                RecordingSession.uploaded_at.desc()).limit(1)).first()
    return rows if rows else None


def comparison_view(db, clinic_id: int, patient_id: int, task: str, *, known: Sequence[dict] = ()) -> dict:
    """Left vs right for one task: each side's newest analysed session, and the symmetry index per metric.
    ``known``: views from :func:`cycles_view` already made (the report's own session), used instead of making them
    again (seconds for a long walk, issue 15.6)."""
    made = {v["analysis_id"]: v for v in known}
    sides = {}
    for side in ("right", "left"):
        found = latest_done_session(db, clinic_id, patient_id, task, side)
        if found and found[1].id in made:
            sides[side] = made[found[1].id]
        else:
            sides[side] = cycles_view(*found, age_years=patient_age_for(db, found[0])) if found else None
    symmetry, difference = {}, {}
    calibration_note = None
    differ = bool(sides["right"] and sides["left"]
                  and sides["right"]["calibration"] != sides["left"]["calibration"])
    if differ:
        calibration_note = (
            f"The right knee is calibrated by {CALIBRATION_WORDS[sides['right']['calibration']]}, the left by "
            f"{CALIBRATION_WORDS[sides['left']['calibration']]}: their angles start from different zeros, so "
            "peak flexion and the angles at peak flexion are not compared (ranges and durations are). Use the "
            "same calibration on both legs to compare them all.")
    if sides["right"] and sides["left"]:
        for m in METRICS:
            if differ and m in ZERO_DEPENDENT_METRICS:
                difference[m] = None
                continue
            right, left = sides["right"]["mean"].get(m), sides["left"]["mean"].get(m)
            difference[m] = None if right is None or left is None else round(right - left, 3)
            # the index divides by the mean of both sides: meaningful for magnitudes only, not for signed
            # angles near zero (varus/rotation at peak flexion), which get the difference alone
            if m in SYMMETRY_METRICS:
                si = symmetry_index(right, left)
                symmetry[m] = None if si is None else round(si, 2)
    return {"task": task, "right": sides["right"], "left": sides["left"], "symmetry_index_pct": symmetry,
            "difference_right_minus_left": difference,
            "calibrations_differ": differ, "calibration_note": calibration_note,
            "symmetry_definition": "100·(right − left)/(½·(right + left)), Robinson et al. 1987; 0 = symmetric"}

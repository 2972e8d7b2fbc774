"""The session's PDF report: ``GET /api/sessions/{id}/report.pdf?pseudonymise=false``.

Access-controlled like every session endpoint (another clinic's session is a 404), audited as
``report_generated``.  The numbers are those of ``GET /api/sessions/{id}/cycles`` and
``GET /api/patients/{id}/comparison`` — the same functions (backend/services/cycles.py) feed both.

Reports are made ``GENULAB_REPORT_CONCURRENCY`` (1) at a time per process (:class:`ReportSlots`), so a few
report requests cannot take every core and starve the API (issue 15.6: three concurrent reports of a long
recording kept /health waiting 9 s).  A request waits up to ``GENULAB_REPORT_WAIT_S`` for its turn, then
gets 503 with ``Retry-After``; while more than 4 × the concurrency wait already, at once.
"""

from __future__ import annotations

import logging
import re
import threading
from contextlib import contextmanager
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response
from sqlalchemy import select

from backend.api.deps import CurrentUser, DbDep, RowId, SettingsDep, client_address
from backend.api.routers.sessions import get_session_or_404, served_analysis_or_409
from backend.db.models import Analysis, Patient, RecordingSession
from backend.services import audit
from backend.services.cycles import comparison_view, cycles_view, patient_age_for
from backend.services.results import decode_result
from backend.services.uploads import warning_dicts
from estimator.repetitions import GAIT_TASKS, REPETITION_TASKS

router = APIRouter(tags=["report"])
log = logging.getLogger("genulab.api")

RETRY_AFTER_S = 5            # about one report's time (bench/report.py)
WAITING_PER_SLOT = 4         # requests that may wait for a turn, per concurrent report


class ReportBusy(Exception):
    """No turn to make a report within the wait (or too many waiting already)."""


class ReportSlots:
    """At most ``concurrency`` reports at once; up to ``WAITING_PER_SLOT × concurrency`` more wait up to
    ``wait_s`` for a turn (each waiting request holds one of the API's threads, but no database
    connection: the login's read ended before the route, backend/api/deps.py)."""

    def __init__(self, concurrency: int, wait_s: float) -> None:
        self.concurrency, self.wait_s = concurrency, wait_s
        self._running = threading.BoundedSemaphore(concurrency)
        self._admitted = threading.BoundedSemaphore(concurrency * (1 + WAITING_PER_SLOT))

    @contextmanager
    def turn(self):
        if not self._admitted.acquire(blocking=False):
            raise ReportBusy(f"{self.concurrency * WAITING_PER_SLOT} report requests are waiting already")
        try:
            if not self._running.acquire(timeout=self.wait_s):
                raise ReportBusy(f"no turn within {self.wait_s:g} s")
            try:
                yield
            finally:
                self._running.release()
        finally:
            self._admitted.release()


_SLOTS_LOCK = threading.Lock()


def report_slots(request: Request, settings) -> ReportSlots:
    """The app's :class:`ReportSlots`, made on the first report request."""
    slots = getattr(request.app.state, "report_slots", None)
    if slots is None:
        with _SLOTS_LOCK:
            slots = getattr(request.app.state, "report_slots", None)
            if slots is None:
                slots = request.app.state.report_slots = ReportSlots(settings.report_concurrency,
                                                                     settings.report_wait_s)
    return slots


def session_calibration(db, sess: RecordingSession, analysis: Analysis) -> dict[str, Any] | None:
    """What the report prints under "Calibration".

    None → the report takes the method from the analysis' quality summary (``quality["calibration"]``:
    "standing" by default, "photo" when the analysis used a photo alignment) and describes it in words.
    The photo-alignment feature returns here ``{"method": "photo", "photos": [{"image": PNG bytes or a
    data:image/png URI, "caption": "thigh, sagittal"}, …], "details": [("thigh tilt", "4.1° ± 0.8°"), …]}``
    for a session that has one; the template prints the photos as thumbnails.
    """
    from backend.db.models import SessionAlignment, SessionPhoto

    if not analysis.alignment_id:
        return None
    alignment = db.get(SessionAlignment, analysis.alignment_id)
    if alignment is None:
        return None
    photos, details = [], []
    for photo_id, view in ((alignment.side_photo_id, "side"), (alignment.front_photo_id, "front")):
        photo = db.get(SessionPhoto, photo_id) if photo_id else None
        if photo is None or photo.session_id != sess.id:
            continue
        plane = "sagittal" if view == "side" else "frontal"
        if photo.annotated:
            photos.append({"image": photo.annotated, "caption": f"{view} photo ({plane} tilts), {photo.filename}"})
        for seg, tilt in (photo.tilts or {}).items():
            details.append((f"{seg} {plane} tilt", f"{tilt['tilt_deg']:.1f}° ± {tilt['sd_deg']:.1f}°"))
    return {"method": "photo", "photos": photos, "details": details}


def _comparison(db, user, sess: RecordingSession, view: dict) -> tuple[dict | None, dict, str]:
    if sess.task not in REPETITION_TASKS + GAIT_TASKS:
        return None, {}, ""
    cmp = comparison_view(db, user.clinic_id, sess.patient_id, sess.task, known=[view])
    other = "left" if sess.side == "right" else "right"
    if not (cmp["right"] and cmp["left"]):
        return None, {}, (f"No analysed {sess.task if sess.task != 'gait' else 'walking'} session of the "
                          f"{other} knee for this patient yet, so no left vs right comparison.")
    ids = [cmp["right"]["session_id"], cmp["left"]["session_id"]]
    rows = db.execute(select(RecordingSession.id, RecordingSession.recorded_at, RecordingSession.uploaded_at)
                      .where(RecordingSession.id.in_(ids))).all()
    when = {r.id: r.recorded_at or r.uploaded_at for r in rows}
    return cmp, {side: when.get(cmp[side]["session_id"]) for side in ("right", "left")}, ""


def _filename(sess: RecordingSession, label: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9_-]+", "-", label).strip("-")[:40] or "patient"
    return f"genulab-report-{safe}-session-{sess.id}-{sess.side}-{sess.task}.pdf"


@router.get("/sessions/{session_id}/report.pdf", response_class=Response,
            responses={200: {"content": {"application/pdf": {}}}, 409: {"description": "no finished analysis yet"},
                       503: {"description": "the server is making other reports (retry after Retry-After "
                                            "seconds), or the PDF renderer's system libraries are missing"}})
def get_report(session_id: RowId, request: Request, user: CurrentUser, db: DbDep, settings: SettingsDep,
               pseudonymise: Annotated[bool, Query(description="leave the patient's name, date of birth and "
                                                               "record number out")] = False) -> Response:
    """The knee kinematics report of a session as an A4 PDF: patient, session, the three angle curves with
    their ±2·sd bands, the repetitions/strides at 0–100 % with the per-cycle table and mean ± SD (the
    clinician's exclusions applied), left vs right when both legs have a session, the normative band for
    walking, warnings, method, the clinician's note and a signature line."""
    try:
        with report_slots(request, settings).turn():
            try:
                return _report(session_id, request, user, db, pseudonymise)
            finally:                # the arrays, figures and layout are dropped now: give the memory back
                from backend.memory import release_memory

                release_memory()
    except ReportBusy as exc:
        log.warning("report of session %s refused: %s", session_id, exc)
        raise HTTPException(503, f"the server is busy making other reports ({exc}); send the request again "
                                 f"in {RETRY_AFTER_S} s",
                            headers={"Retry-After": str(RETRY_AFTER_S)}) from None


def _report(session_id: int, request: Request, user, db, pseudonymise: bool) -> Response:
    from backend.report.render import ReportError, ReportInput, ReportUnavailable, render_report

    sess = get_session_or_404(db, user, session_id)
    analysis = served_analysis_or_409(db, sess)
    arrays = decode_result(analysis.result_npz)
    patient = db.get(Patient, sess.patient_id)
    view = cycles_view(sess, analysis, arrays=arrays, age_years=patient_age_for(db, sess))
    cmp, cmp_dates, cmp_missing = _comparison(db, user, sess, view)
    inp = ReportInput(
        clinic_name=user.clinic.name, patient_name=patient.display_name, pseudonym=patient.pseudonym,
        date_of_birth=patient.date_of_birth, external_id=patient.external_id, task=sess.task, side=sess.side,
        angles=arrays, cycles=view, sampling_rate_hz=sess.sampling_rate_hz, duration_s=sess.duration_s,
        n_samples=sess.n_samples, estimator_version=analysis.estimator_version or "", session_id=sess.id,
        analysis_id=analysis.id, recorded_at=sess.recorded_at, uploaded_at=sess.uploaded_at,
        format=sess.format, thigh_id=sess.thigh_id,
        shank_id=sess.shank_id, warnings=warning_dicts(analysis.warnings), quality=analysis.quality,
        calibration=session_calibration(db, sess, analysis), comparison=cmp, comparison_dates=cmp_dates,
        comparison_unavailable=cmp_missing, clinician_note=sess.clinician_note or "",
        clinician_name=user.full_name or "", pseudonymise=pseudonymise)
    try:
        pdf = render_report(inp)
    except ReportUnavailable as exc:
        log.error("report of session %s: %s", sess.id, exc)
        raise HTTPException(503, f"PDF reports are not available on this server: {exc}") from None
    except ReportError as exc:
        raise HTTPException(422, f"the report cannot be made: {exc}") from None
    audit.record(db, user, "report_generated", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request), analysis_id=analysis.id, pseudonymised=pseudonymise)
    db.commit()
    label = patient.pseudonym if pseudonymise else patient.display_name
    return Response(pdf, media_type="application/pdf",
                    headers={"Content-Disposition": f'attachment; filename="{_filename(sess, label)}"',
                             "Cache-Control": "no-store"})

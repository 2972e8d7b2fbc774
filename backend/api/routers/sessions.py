"""One recording session: metadata and analysis status, angles (JSON, CSV), soft delete, re-analysis, and
swapping thigh and shank when the analysis says they were mixed up."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, Response
from sqlalchemy import select

from backend.api.deps import CurrentUser, DbDep, RowId, SettingsDep, client_address
from backend.api.schemas.sessions import AnalysisOut, AnglesOut, FileOut, SessionCreated, SessionOut, SessionPatch
from backend.db.models import Analysis, RecordingSession, utcnow
from backend.formats.angles_csv import ANGLE_COLUMNS, write_angles_csv
from backend.services import audit
from backend.services.results import decode_result
from backend.services.series import decimated_indices, decimation_step
from backend.services.uploads import request_reanalysis, warning_dicts
from estimator.uncertainty import BAND_MEANING, band_half_width

router = APIRouter(tags=["sessions"])
log = logging.getLogger("genulab.api")


def get_session_or_404(db, user, session_id: int) -> RecordingSession:
    sess = db.scalar(select(RecordingSession).where(RecordingSession.id == session_id,
                                                    RecordingSession.clinic_id == user.clinic_id,
                                                    RecordingSession.deleted_at.is_(None)))
    if sess is None:
        raise HTTPException(404, f"no session {session_id}")
    return sess


def analysis_out(a: Analysis) -> AnalysisOut:
    return AnalysisOut(id=a.id, status=a.status, stage=a.stage, progress_pct=a.progress_pct,
                       estimator_version=a.estimator_version, requested_at=a.requested_at,
                       started_at=a.started_at, finished_at=a.finished_at, attempts=a.attempts,
                       warnings=warning_dicts(a.warnings), error_message=a.error_message)


def session_out(db, sess: RecordingSession) -> SessionOut:
    newest = db.scalar(select(Analysis).where(Analysis.session_id == sess.id).order_by(Analysis.id.desc())
                       .limit(1))
    # re-read the session *after* the analysis: a worker commits "done" and current_analysis_id together,
    # so reading in this order never shows a done analysis without its result (each statement may see a
    # newer snapshot than the one before)
    db.refresh(sess, attribute_names=["current_analysis_id"])
    result = db.get(Analysis, sess.current_analysis_id) if sess.current_analysis_id else None
    return SessionOut(
        id=sess.id, patient_id=sess.patient_id, format=sess.format, side=sess.side, task=sess.task,
        thigh_id=sess.thigh_id, shank_id=sess.shank_id, sampling_rate_hz=sess.sampling_rate_hz,
        duration_s=sess.duration_s, n_samples=sess.n_samples, recorded_at=sess.recorded_at,
        uploaded_at=sess.uploaded_at, source=sess.source, parse_warnings=warning_dicts(sess.parse_warnings),
        files=[FileOut(filename=f.filename, size_bytes=f.size_bytes, sha256=f.sha256) for f in sess.files],
        status=newest.status, progress_pct=newest.progress_pct, analysis=analysis_out(newest),
        result=analysis_out(result) if result else None,
        warnings=warning_dicts(result.warnings) if result else [],
        quality=result.quality if result else None, clinician_note=sess.clinician_note or "")


def served_analysis_or_409(db, sess: RecordingSession) -> Analysis:
    """The analysis whose result the session serves (newest done one); 409 while there is none."""
    if not sess.current_analysis_id:
        newest = db.scalar(select(Analysis).where(Analysis.session_id == sess.id).order_by(Analysis.id.desc())
                           .limit(1))
        if newest is not None and newest.status == "failed":
            raise HTTPException(409, f"the analysis failed: {newest.error_message}")
        raise HTTPException(409, "the analysis is not done yet")
    return db.get(Analysis, sess.current_analysis_id)


@router.get("/sessions/{session_id}", response_model=SessionOut)
def get_session(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> SessionOut:
    sess = get_session_or_404(db, user, session_id)
    out = session_out(db, sess)
    audit.record(db, user, "session_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    return out


@router.patch("/sessions/{session_id}", response_model=SessionOut)
def patch_session(session_id: RowId, body: SessionPatch, request: Request, user: CurrentUser, db: DbDep) -> SessionOut:
    """Change what the clinician may change after the upload: the free-text note (printed on the report)."""
    sess = get_session_or_404(db, user, session_id)
    if body.clinician_note is not None:
        sess.clinician_note = body.clinician_note
        audit.record(db, user, "session_note_changed", patient_id=sess.patient_id, session_id=sess.id,
                     client=client_address(request))
    db.commit()
    return session_out(db, sess)


@router.get("/sessions/{session_id}/angles", response_model=AnglesOut,
            responses={409: {"description": "no finished analysis yet"}})
def get_angles(session_id: RowId, request: Request, user: CurrentUser, db: DbDep,
               max_points: Annotated[int | None, Query(ge=100, le=10_000_000, description=(
                   "return every k-th sample (k = ceil(n / max_points)) and the last one; default: all"))] = None,
               ) -> AnglesOut:
    sess = get_session_or_404(db, user, session_id)
    a = served_analysis_or_409(db, sess)
    arrays = decode_result(a.result_npz)
    n = arrays["time_s"].shape[0]
    # from every sample, before the series are thinned, so the page and the PDF state the same band width
    band_width = {angle: (None if (w := band_half_width(arrays[f"{angle}_sd_deg"])) is None else
                          {"median": w[0], "widest": w[1]}) for angle in ("flexion", "varus", "internal_rotation")}
    step = decimation_step(n, max_points)       # the report's figures thin by the same rule (issue 15.6)
    if step > 1:
        idx = decimated_indices(n, max_points)
        arrays = {c: v[idx] for c, v in arrays.items()}
    audit.record(db, user, "angles_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    return AnglesOut(session_id=sess.id, analysis_id=a.id, estimator_version=a.estimator_version,
                     side=sess.side, step=step, band_meaning=BAND_MEANING, band_width_deg=band_width,
                     **{c: arrays[c].tolist() for c in ANGLE_COLUMNS})


@router.get("/sessions/{session_id}/angles.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}}, 409: {"description": "no finished analysis yet"}})
def get_angles_csv(session_id: RowId, request: Request, user: CurrentUser, db: DbDep,
                   settings: SettingsDep) -> Response:
    sess = get_session_or_404(db, user, session_id)
    a = served_analysis_or_409(db, sess)
    arrays = decode_result(a.result_npz)
    # the CLI's writer, so the file is byte-identical to `genulab analyze --out`
    with tempfile.TemporaryDirectory(dir=settings.ensure_data_dir() / "tmp") as d:
        path = Path(d) / "angles.csv"
        write_angles_csv(path, arrays)
        body = path.read_bytes()
    audit.record(db, user, "angles_downloaded", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    filename = f"session-{sess.id}-{sess.side}-{sess.task}-angles.csv"
    return Response(body, media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@router.delete("/sessions/{session_id}", status_code=204)
def delete_session(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> Response:
    sess = get_session_or_404(db, user, session_id)
    sess.deleted_at, sess.deleted_by = utcnow(), user.id   # soft: the raw bytes and results stay
    audit.record(db, user, "session_deleted", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    return Response(status_code=204)


@router.post("/sessions/{session_id}/reanalyze", response_model=SessionCreated, status_code=202)
def reanalyze(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> SessionCreated:
    """Analyse again (e.g. after an estimator upgrade); the current result is served until the new one is done."""
    sess = get_session_or_404(db, user, session_id)
    busy = _analysis_in_progress(db, sess.id)
    if busy is not None:
        raise HTTPException(409, f"an analysis of this session is already {busy.status}")
    a = request_reanalysis(db, sess.id)
    audit.record(db, user, "reanalysis_requested", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    _enqueue(request, a.id)
    return SessionCreated(id=sess.id, patient_id=sess.patient_id, analysis_id=a.id, status="queued", warnings=[])


@router.post("/sessions/{session_id}/swap-sensors", response_model=SessionCreated, status_code=202,
             responses={409: {"description": "the session names no sensors, or an analysis is still running"}})
def swap_sensors(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> SessionCreated:
    """Swap which sensor is the thigh and which the shank, and analyse again (issue 14.1: one click when the
    analysis says the sensors look swapped).  The files are not changed; the current result is served until
    the new one is done."""
    sess = get_session_or_404(db, user, session_id)
    if not (sess.thigh_id and sess.shank_id):
        # an open CSV names the segments in its columns: there is nothing to swap here
        raise HTTPException(409, "this session's file names the thigh and shank columns itself; swap them in "
                                 "the file and upload it again")
    busy = _analysis_in_progress(db, sess.id)
    if busy is not None:
        raise HTTPException(409, f"an analysis of this session is already {busy.status}; swap the sensors "
                                 f"when it has finished")
    sess.thigh_id, sess.shank_id = sess.shank_id, sess.thigh_id
    a = request_reanalysis(db, sess.id)
    audit.record(db, user, "sensors_swapped_by_user", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    _enqueue(request, a.id)             # after the commit: the job reads the swapped ids
    return SessionCreated(id=sess.id, patient_id=sess.patient_id, analysis_id=a.id, status="queued", warnings=[])


def _analysis_in_progress(db, session_id: int) -> Analysis | None:
    """A queued or running analysis of the session, if any (a second one is refused while it lasts)."""
    return db.scalar(select(Analysis).where(Analysis.session_id == session_id,
                                            Analysis.status.in_(("queued", "running"))).limit(1))


def _enqueue(request: Request, analysis_id: int) -> None:
    """Enqueue after the commit; a queue that is down only delays it (the recovery loop enqueues it again)."""
    try:
        request.app.state.queue.enqueue_analysis(analysis_id)
    except Exception:
        log.warning("could not enqueue analysis %s", analysis_id, exc_info=True)

"""Patients of the user's clinic, and uploading a recording session for one."""

from __future__ import annotations

import logging
import secrets
from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, File, Form, HTTPException, Query, Request, UploadFile
from sqlalchemy import func, or_, select

from backend.api.deps import CurrentUser, DbDep, RowId, SettingsDep, client_address
from backend.api.schemas.common import Side, Task
from backend.api.schemas.patients import PatientDetail, PatientIn, PatientOut
from backend.api.schemas.sessions import SessionBrief, SessionCreated
from backend.api.strict_input import SingleLine
from backend.db.models import Analysis, Patient, RecordingSession
from backend.services import audit
from backend.services.staging import Staging, write_staged
from backend.services.uploads import UploadRejected, create_session, parse_staged, warning_dicts

router = APIRouter(tags=["patients"])
log = logging.getLogger("genulab.api")

_PSEUDONYM_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"


def new_pseudonym() -> str:
    return "P-" + "".join(secrets.choice(_PSEUDONYM_ALPHABET) for _ in range(6))


def get_patient_or_404(db, user, patient_id: int) -> Patient:
    patient = db.scalar(select(Patient).where(Patient.id == patient_id, Patient.clinic_id == user.clinic_id))
    if patient is None:
        raise HTTPException(404, f"no patient {patient_id}")
    return patient


def _session_stats(db, patient_ids: list[int]) -> dict[int, tuple[int, datetime | None]]:
    if not patient_ids:
        return {}
    rows = db.execute(select(RecordingSession.patient_id, func.count(), func.max(RecordingSession.uploaded_at))
                      .where(RecordingSession.patient_id.in_(patient_ids), RecordingSession.deleted_at.is_(None))
                      .group_by(RecordingSession.patient_id)).all()
    return {pid: (n, last) for pid, n, last in rows}


def patient_out(p: Patient, stats) -> PatientOut:
    n, last = stats.get(p.id, (0, None))
    return PatientOut(id=p.id, display_name=p.display_name, pseudonym=p.pseudonym, external_id=p.external_id,
                      date_of_birth=p.date_of_birth, notes=p.notes, created_at=p.created_at, session_count=n,
                      last_session_at=last)


def newest_analyses(db, session_ids: list[int]) -> dict[int, Analysis]:
    if not session_ids:
        return {}
    newest = (select(Analysis.session_id, func.max(Analysis.id).label("aid"))
              .where(Analysis.session_id.in_(session_ids)).group_by(Analysis.session_id).subquery())
    rows = db.scalars(select(Analysis).join(newest, Analysis.id == newest.c.aid)).all()
    return {a.session_id: a for a in rows}


@router.get("/patients", response_model=list[PatientOut])
def list_patients(user: CurrentUser, db: DbDep,
                  q: Annotated[SingleLine | None, Query(max_length=200, description="search name, record "
                                                                                     "number or pseudonym")] = None
                  ) -> list[PatientOut]:
    stmt = select(Patient).where(Patient.clinic_id == user.clinic_id).order_by(Patient.display_name, Patient.id)
    if q and q.strip():
        like = f"%{q.strip()}%"
        stmt = stmt.where(or_(Patient.display_name.ilike(like), Patient.external_id.ilike(like),
                              Patient.pseudonym.ilike(like)))
    patients = db.scalars(stmt).all()
    stats = _session_stats(db, [p.id for p in patients])
    return [patient_out(p, stats) for p in patients]


@router.post("/patients", response_model=PatientOut, status_code=201)
def create_patient(body: PatientIn, request: Request, user: CurrentUser, db: DbDep) -> PatientOut:
    p = Patient(clinic_id=user.clinic_id, display_name=body.display_name.strip(), pseudonym=new_pseudonym(),
                external_id=(body.external_id or None), notes=body.notes, created_by=user.id,
                date_of_birth=body.date_of_birth.isoformat() if body.date_of_birth else None)
    if not p.display_name:
        raise HTTPException(422, "display_name: a name (or any label) is required")
    db.add(p)
    db.flush()
    audit.record(db, user, "patient_created", patient_id=p.id, client=client_address(request))
    db.commit()
    return patient_out(p, {})


@router.get("/patients/{patient_id}", response_model=PatientDetail)
def get_patient(patient_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> PatientDetail:
    p = get_patient_or_404(db, user, patient_id)
    sessions = db.scalars(select(RecordingSession).where(RecordingSession.patient_id == p.id,
                                                         RecordingSession.deleted_at.is_(None))
                          .order_by(RecordingSession.uploaded_at.desc(), RecordingSession.id.desc())).all()
    newest = newest_analyses(db, [s.id for s in sessions])
    served_ids = [s.current_analysis_id for s in sessions if s.current_analysis_id]
    warnings_of = dict(db.execute(select(Analysis.id, Analysis.warnings).where(Analysis.id.in_(served_ids))).all()
                       ) if served_ids else {}
    briefs = [SessionBrief(id=s.id, side=s.side, task=s.task, format=s.format, recorded_at=s.recorded_at,
                           uploaded_at=s.uploaded_at, duration_s=s.duration_s, status=newest[s.id].status,
                           progress_pct=newest[s.id].progress_pct, file_names=[f.filename for f in s.files],
                           warning_count=len(warnings_of.get(s.current_analysis_id) or []))
              for s in sessions]
    audit.record(db, user, "patient_viewed", patient_id=p.id, client=client_address(request))
    db.commit()
    base = patient_out(p, _session_stats(db, [p.id]))
    return PatientDetail(**base.model_dump(), sessions=briefs)


@router.post("/patients/{patient_id}/sessions", response_model=SessionCreated, status_code=201,
             responses={413: {"description": "upload too large"},
                        422: {"description": "the files are not a readable session (the message says why)"}})
def upload_session(
    patient_id: RowId, request: Request, user: CurrentUser, db: DbDep, settings: SettingsDep,
    files: Annotated[list[UploadFile], File(description="one open-CSV file, the Xsens .txt files of the "
                                                        "thigh and shank sensors, or one .mtb log")],
    side: Annotated[Side, Form()],
    task: Annotated[Task, Form()],
    thigh_id: Annotated[SingleLine | None, Form(max_length=40)] = None,
    shank_id: Annotated[SingleLine | None, Form(max_length=40)] = None,
    recorded_at: Annotated[datetime | None, Form(description="when it was recorded (ISO 8601)")] = None,
) -> SessionCreated:
    patient = get_patient_or_404(db, user, patient_id)
    if len(files) > 8:
        raise HTTPException(422, f"files: at most 8 files per session, got {len(files)}")
    db.commit()       # no connection held while the files are parsed (seconds for a long recording)
    # locked while in use; left by a killed process, the next start-up's sweep removes it (issue 15.8)
    staging = Staging(settings.ensure_data_dir() / "tmp", "upload-")
    try:
        staged = write_staged(staging.path, [(up.filename, up.file) for up in files])
        try:
            fmt, recording = parse_staged(staged, thigh_id=thigh_id, shank_id=shank_id)
        except UploadRejected as exc:
            raise HTTPException(422, str(exc)) from None
        analysis = create_session(db, clinic_id=user.clinic_id, patient_id=patient.id, user_id=user.id, fmt=fmt,
                                  recording=recording, side=side, task=task, files=staged,
                                  thigh_id=thigh_id or None, shank_id=shank_id or None, recorded_at=recorded_at)
        audit.record(db, user, "session_uploaded", patient_id=patient.id, session_id=analysis.session_id,
                     client=client_address(request), files=[s.filename for s in staged])
        db.commit()
    finally:
        staging.cleanup()
    # only now, after the commit, may a worker see the job
    try:
        request.app.state.queue.enqueue_analysis(analysis.id)
    except Exception:      # queue unreachable: the session is stored; the recovery loop enqueues it later
        log.warning("could not enqueue analysis %s", analysis.id, exc_info=True)
    return SessionCreated(id=analysis.session_id, patient_id=patient.id, analysis_id=analysis.id,
                          status="queued", warnings=warning_dicts(recording.warnings))

"""Repetitions / gait cycles of a session (with the clinician's exclusions) and left-vs-right comparison."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, Request

from backend.api.deps import CurrentUser, DbDep, RowId, client_address
from backend.api.routers.patients import get_patient_or_404
from backend.api.routers.sessions import get_session_or_404, served_analysis_or_409
from backend.api.schemas.common import Task
from backend.api.schemas.cycles import ExclusionIn
from backend.services import audit
from backend.services.cycles import comparison_view, cycles_view, patient_age_for, set_excluded

router = APIRouter(tags=["cycles"])


@router.get("/sessions/{session_id}/cycles", responses={409: {"description": "no finished analysis yet"}})
def get_cycles(session_id: RowId, request: Request, user: CurrentUser, db: DbDep) -> dict:
    """Repetitions (lunge, squat) or strides (gait): per-cycle rows (peak flexion, ROM per angle, varus and
    rotation at peak flexion, duration; degrees and seconds), mean ± SD over the included cycles, the
    0–100 % curves and, for gait, the normative flexion band with its citation."""
    sess = get_session_or_404(db, user, session_id)
    analysis = served_analysis_or_409(db, sess)
    audit.record(db, user, "cycles_viewed", patient_id=sess.patient_id, session_id=sess.id,
                 client=client_address(request))
    db.commit()
    return cycles_view(sess, analysis, age_years=patient_age_for(db, sess))


@router.put("/sessions/{session_id}/cycles/{number}", responses={404: {"description": "no such cycle"}})
def put_cycle(session_id: RowId, number: Annotated[int, Path(ge=1, le=100000)], body: ExclusionIn,
              request: Request, user: CurrentUser, db: DbDep) -> dict:
    """Exclude a repetition or stride from the statistics (or include it again); returns the updated view."""
    sess = get_session_or_404(db, user, session_id)
    analysis = served_analysis_or_409(db, sess)
    try:
        set_excluded(analysis, number, body.excluded)
    except KeyError:
        raise HTTPException(404, f"session {session_id} has no cycle {number}") from None
    audit.record(db, user, "cycle_excluded" if body.excluded else "cycle_included", patient_id=sess.patient_id,
                 session_id=sess.id, client=client_address(request), cycle=number)
    db.commit()
    return cycles_view(sess, analysis, age_years=patient_age_for(db, sess))


@router.get("/patients/{patient_id}/comparison")
def get_comparison(patient_id: RowId, task: Annotated[Task, Query()], request: Request, user: CurrentUser,
                   db: DbDep) -> dict:
    """Left vs right: the newest analysed session of each leg for ``task``, and a symmetry index per metric."""
    p = get_patient_or_404(db, user, patient_id)
    out = comparison_view(db, user.clinic_id, p.id, task)
    audit.record(db, user, "comparison_viewed", patient_id=p.id, client=client_address(request), task=task)
    db.commit()
    return out


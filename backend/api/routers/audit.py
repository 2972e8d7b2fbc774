"""The clinic's audit trail (administrators only)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy import select

from backend.api.deps import MAX_ROW_ID, AdminUser, DbDep
from backend.api.schemas.audit import AuditOut
from backend.db.models import AuditEvent

router = APIRouter(tags=["audit"])


@router.get("/audit", response_model=list[AuditOut])
def list_audit(user: AdminUser, db: DbDep,
               patient_id: Annotated[int | None, Query(ge=1, le=MAX_ROW_ID)] = None,
               limit: Annotated[int, Query(ge=1, le=1000)] = 200) -> list[AuditOut]:
    stmt = select(AuditEvent).where(AuditEvent.clinic_id == user.clinic_id)
    if patient_id is not None:
        stmt = stmt.where(AuditEvent.patient_id == patient_id)
    rows = db.scalars(stmt.order_by(AuditEvent.id.desc()).limit(limit)).all()
    return [AuditOut(id=e.id, at=e.at, user_id=e.user_id, action=e.action, patient_id=e.patient_id,
                     session_id=e.session_id, client=e.client, detail=e.detail or {}) for e in rows]

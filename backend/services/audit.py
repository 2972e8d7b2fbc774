"""Audit events: who saw or changed which patient's data, when."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from backend.db.models import AuditEvent, User


def record(db: Session, user: User | None, action: str, *, patient_id: int | None = None,
           session_id: int | None = None, client: str | None = None, clinic_id: int | None = None,
           **detail: Any) -> None:
    """Add an audit event to the current transaction (it commits with the change it describes)."""
    db.add(AuditEvent(user_id=user.id if user else None,
                      clinic_id=clinic_id if clinic_id is not None else (user.clinic_id if user else None),
                      action=action, patient_id=patient_id, session_id=session_id, client=client,
                      detail=detail))

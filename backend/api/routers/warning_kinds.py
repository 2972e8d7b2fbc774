"""The table of warning codes: what each warning means, in a clinician's words.

Public (no login), like ``/api/health``: it is the same product text for every clinic and holds no patient
or clinic data (it is estimator/warning_codes.py, also readable in the source and the OpenAPI schema).
The dashboard fetches it once per page load; the PDF report reads the same table in-process.
"""

from __future__ import annotations

from fastapi import APIRouter

from backend.api.schemas.warning_kinds import WarningKindOut
from estimator.warning_codes import warning_table

router = APIRouter(tags=["warnings"])


@router.get("/warnings", response_model=list[WarningKindOut])
def list_warning_kinds() -> list[WarningKindOut]:
    """Every warning code with its title and meaning, in a stable order.  Look up the ``code`` of each
    ``{code, text}`` warning of a session, an analysis, an upload or a live capture here; a code not in
    the table is shown as a note with its text."""
    return [WarningKindOut(**row) for row in warning_table()]

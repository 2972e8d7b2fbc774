"""System packages some tests need (installed by .ci/run): missing → fail under CI, skip with the reason
elsewhere, so a developer's fresh machine runs everything else and CI cannot go green without them."""

from __future__ import annotations

import os
import shutil

import pytest


def _missing(msg: str) -> None:
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI: {msg}", pytrace=False)
    pytest.skip(msg)


def pango_problem() -> str | None:
    """None when WeasyPrint can load pango, else the reason."""
    try:
        import weasyprint  # noqa: F401  (loads pango through cffi at import)
    except OSError as exc:
        return f"WeasyPrint cannot load pango ({exc}); apt-get install libpango-1.0-0 libpangoft2-1.0-0"
    return None


def require_pdf_tools() -> None:
    problem = pango_problem()
    if problem:
        _missing(problem)
    if shutil.which("pdftoppm") is None:
        _missing("pdftoppm not found; apt-get install poppler-utils")

"""Serving the dashboard: frontend/ as static files at /, plotly.js from the installed plotly wheel (no CDN:
clinics work offline)."""

from __future__ import annotations

import os
from pathlib import Path

from fastapi import FastAPI, HTTPException
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

FRONTEND_DIR = Path(__file__).resolve().parents[2] / "frontend"


def plotly_js_path() -> Path | None:
    try:
        import plotly
    except ImportError:
        return None
    p = Path(os.path.dirname(plotly.__file__)) / "package_data" / "plotly.min.js"
    return p if p.exists() else None


def mount_frontend(app: FastAPI) -> None:
    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly_js() -> FileResponse:
        p = plotly_js_path()
        if p is None:
            raise HTTPException(404, "plotly.js is not installed (pip install plotly)")
        return FileResponse(p, media_type="text/javascript", headers={"Cache-Control": "public, max-age=86400"})

    if (FRONTEND_DIR / "index.html").exists():
        # no-cache: a new genulab version's scripts are picked up on the next page load
        class _Static(StaticFiles):
            async def get_response(self, path, scope):
                response = await super().get_response(path, scope)
                response.headers.setdefault("Cache-Control", "no-cache")
                return response

        app.mount("/", _Static(directory=FRONTEND_DIR, html=True), name="frontend")

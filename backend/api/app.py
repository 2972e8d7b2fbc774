"""The app factory: ``create_app(settings, queue)`` → FastAPI app with every router under ``/api``."""

from __future__ import annotations

import json
import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from backend.api.ratelimit import LoginLimiter
from backend.api.routers import audit, auth, cycles, live, patients, photos, recordings, report, sessions, warning_kinds
from backend.api.strict_input import StrictJsonBodies, validation_reply
from backend.db.engine import overload_reason, session_factory
from backend.settings import Settings

log = logging.getLogger("genulab.api")

# seconds a client is asked to wait after a 503 for an overloaded database
OVERLOAD_RETRY_AFTER_S = 5


class _BodyTooLarge(Exception):
    pass


class UploadLimit:
    """ASGI middleware: refuse request bodies over the limit with 413 — up front from Content-Length, or
    while streaming (chunked uploads) — before they fill the disk."""

    def __init__(self, app, limit_bytes: int) -> None:
        self.app, self.limit = app, limit_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.limit:
            return await self._refuse(send)
        seen, started, over, refused = 0, False, False, False

        async def limited_receive():
            nonlocal seen, over
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    over = True
                    raise _BodyTooLarge
            return message

        async def tracking_send(message):
            # FastAPI turns any exception while it parses a form into 400 "There was an error parsing the
            # body" (issue 15.7): once the body went over the limit, whatever the app answers becomes the 413
            nonlocal started, refused
            if over and not started:
                if not refused:
                    refused = True
                    await self._refuse(send)
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _BodyTooLarge:
            pass
        if over and not started and not refused:
            await self._refuse(send)

    async def _refuse(self, send):
        mb = self.limit / (1024 * 1024)
        body = json.dumps({"detail": f"upload too large: the limit is {mb:g} MB (GENULAB_UPLOAD_LIMIT_MB)"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings, queue) -> FastAPI:
    from estimator import __version__

    app = FastAPI(title="genulab", version=__version__, docs_url="/docs", redoc_url=None,
                  openapi_url="/openapi.json",
                  description="Knee kinematics from two IMUs. Angles in degrees, time in seconds; flexion +, "
                              "varus +, internal rotation + on both legs (Grood & Suntay).")
    app.state.settings = settings
    # the API's own engine and pool: the analyses have another (JobQueue), so a burst of requests cannot
    # starve a running analysis of connections (issue 15.4)
    app.state.db_factory = session_factory(settings.resolved_database_url, "api", settings.api_pool)
    app.state.queue = queue
    redis_url = settings.queue_url if settings.queue_url and settings.queue_url.startswith("redis") else None
    app.state.login_limiter = LoginLimiter(settings.login_failures_per_minute, redis_url)

    for module in (auth, patients, recordings, sessions, cycles, report, audit, live, photos, warning_kinds):
        app.include_router(module.router, prefix="/api")

    @app.get("/api/health", tags=["health"])
    def health() -> dict:
        return {"status": "ok", "version": __version__}

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        # one readable line naming the field, plus the structured list for programs; never the rejected
        # input itself, which may be NaN or a lone surrogate that no reply can encode (issue 15.1)
        return JSONResponse(status_code=422, content=validation_reply(exc.errors()))

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        log.exception("internal error on %s %s", request.method, request.url.path)
        return JSONResponse(status_code=500, content={"detail": "internal error; it has been logged"})

    @app.exception_handler(PoolTimeout)
    @app.exception_handler(OperationalError)
    async def _overloaded(request: Request, exc: Exception):
        # overload is no fault: one log line, 503 and when to try again; the transaction was rolled back
        reason = overload_reason(exc)
        if reason is None:
            return await _internal(request, exc)
        log.warning("503 on %s %s: %s", request.method, request.url.path, reason)
        return JSONResponse(status_code=503, headers={"Retry-After": str(OVERLOAD_RETRY_AFTER_S)},
                            content={"detail": f"the service is busy ({reason}); the request was not carried "
                                               f"out, send it again in {OVERLOAD_RETRY_AFTER_S} s"})

    from backend.api.frontend import mount_frontend
    mount_frontend(app)           # last: the static mount at / must not shadow the API

    app.add_middleware(StrictJsonBodies)      # innermost: non-finite numbers, invalid Unicode → 422 (issue 15.1)
    app.add_middleware(UploadLimit, limit_bytes=settings.upload_limit_bytes)
    from backend.api.security_headers import SecurityHeaders
    app.add_middleware(SecurityHeaders)       # outermost: the 413 gets the headers too (issue 15.12)
    return app

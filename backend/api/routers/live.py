"""Live recording: start/stop a capture on a serial port of the server, its status, a WebSocket preview;
a stopped capture becomes a recording session like an upload.  See docs/api.md.

Several API processes: the capture's recorder runs in the process that started it; the others answer
from its database row and hand stop and discard over to that process (backend/services/live_shared.py).
The preview's signals stream only from that process; a WebSocket opened on another one gets the status
(state, duration, samples, sensors) from the database, without rows or flexion preview."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import APIRouter, Depends, HTTPException, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from backend.api.deps import SESSION_COOKIE, CurrentUser, DbDep, SettingsDep, client_address
from backend.api.login_sockets import CLOSE_LOGGED_OUT, login_sockets
from backend.api.routers.patients import get_patient_or_404
from backend.api.schemas.live import LiveCaptureOut, LiveStartIn, LiveStoredOut, PortOut, PortsOut, RawFileOut
from backend.db.engine import session_factory
from backend.db.models import User, utcnow
from backend.services import audit
from backend.services.accounts import user_for_token
from backend.services.live import (
    STORED_KEPT_S,
    CaptureRequest,
    LiveCapture,
    LiveError,
    LiveRegistry,
    available_ports,
    forget_stored_csv,
    port_patterns,
    store_capture,
    usb_products,
)
from backend.services.live_shared import CLOSED, SharedCaptures, take_owner_lock
from backend.services.uploads import warning_dicts


@contextlib.asynccontextmanager
async def _lifespan(app):
    # at start-up: the captures a stopped or killed process left are stored (or marked interrupted) at
    # once, and this process' captures are published and reachable from the others
    if getattr(app.state, "db_factory", None) is not None:
        try:
            _registry(app)
        except Exception:
            log.warning("live captures: could not start their supervision", exc_info=True)
    try:
        yield
    finally:
        reg = getattr(app.state, "live", None)
        if reg is not None:
            if reg.shared is not None:
                reg.shared.stop()
                await run_in_threadpool(reg.shared.close_at_shutdown, reg)
            reg.stop_all()


router = APIRouter(tags=["live"], lifespan=_lifespan)
log = logging.getLogger("genulab.api")

PUSH_INTERVAL_S = 0.25          # WebSocket messages per second: 4
RECHECK_LOGIN_S = 30.0          # a WebSocket re-checks its login this often (logout / expiry ends it)
_STATUS = {"not_found": 404, "busy": 409, "conflict": 409, "invalid": 422}
_registry_lock = threading.Lock()


def get_registry(request: Request) -> LiveRegistry:
    return _registry(request.app)


def _registry(app) -> LiveRegistry:
    reg = getattr(app.state, "live", None)
    if reg is None:
        with _registry_lock:
            reg = getattr(app.state, "live", None)
            if reg is None:
                settings = app.state.settings
                data = settings.ensure_data_dir()
                # the supervision's own small pool: it never takes a connection a request waits for
                url = settings.resolved_database_url
                db_factory = (app.state.db_factory if url in ("sqlite://", "sqlite:///:memory:") else
                              session_factory(url, "live", (2, 6, settings.db_pool_timeout_s)))
                shared = SharedCaptures(db_factory, tmp_root=data / "tmp", stale_after_s=settings.job_stale_after_s,
                                        enqueue=lambda aid: app.state.queue.enqueue_analysis(aid))
                reg = LiveRegistry(data / "live", shared)
                shared.handler = lambda cap, req: _serve_request(app, cap, req)
                shared.start(reg)
                app.state.live = reg
    return reg


RegistryDep = Annotated[LiveRegistry, Depends(get_registry)]


def _http(exc: LiveError) -> HTTPException:
    return HTTPException(_STATUS.get(exc.kind, 422), str(exc))


def _out(cap: LiveCapture) -> LiveCaptureOut:
    return LiveCaptureOut(**cap.status())


def _row_out(row, stale_after_s: float = 30.0) -> LiveCaptureOut:
    """A capture of another process (or a closed one) as its database row has it."""
    st = dict(row.status or {})
    st.update(id=row.id, state=row.state, session_id=row.session_id, recorder_here=False,
              updated_at=row.heartbeat_at)
    if row.state in CLOSED:
        st["can_store"] = False
    if row.state == "interrupted":
        st["error"] = row.error
    elif (row.state not in CLOSED and row.heartbeat_at is not None
          and (utcnow() - row.heartbeat_at).total_seconds() > stale_after_s):
        st["error"] = (f"the API process running this capture ({row.owner}) has not been heard from since "
                       f"{row.heartbeat_at:%Y-%m-%d %H:%M:%S} UTC; the capture is stored from its files when "
                       f"an API process on the data dir of its folder (live/{row.id}/ on {row.host}) starts")
    return LiveCaptureOut(**st)


def _find(registry: LiveRegistry, capture_id: str, clinic_id: int):
    """(this process' capture, None) or (None, its row); :class:`LiveError` "not_found"."""
    try:
        return registry.get(capture_id, clinic_id), None
    except LiveError:
        if registry.local(capture_id) is not None and registry.local(capture_id).clinic_id == clinic_id:
            raise
    row = registry.shared.row(capture_id, clinic_id) if registry.shared is not None else None
    if row is None:
        raise LiveError("not_found", f"no live capture {capture_id}")
    return None, row


def _answer(status: int, body: dict):
    if status >= 400:
        raise HTTPException(status, body.get("detail", "error"))
    return body


# ---- HTTP --------------------------------------------------------------------------------------------

@router.get("/live/ports", response_model=PortsOut)
def list_ports(user: CurrentUser, settings: SettingsDep, registry: RegistryDep) -> PortsOut:
    """Serial ports of the server machine offered for live recording (``GENULAB_LIVE_PORTS``)."""
    busy = {p: (c.id, c.clinic_id) for p, c in registry.busy_ports().items()}
    if registry.shared is not None:             # the other processes' recorders on this machine
        busy = {**registry.shared.busy_ports(), **busy}
    products = usb_products()
    ports = []
    for p in available_ports(settings.live_ports):
        held = busy.get(p)
        ports.append(PortOut(port=p, busy=held is not None,
                             capture_id=held[0] if held is not None and held[1] == user.clinic_id else None,
                             product=products.get(p)))
    return PortsOut(ports=ports, patterns=port_patterns(settings.live_ports))


@router.get("/live", response_model=list[LiveCaptureOut])
def list_captures(user: CurrentUser, settings: SettingsDep, registry: RegistryDep) -> list[LiveCaptureOut]:
    local = {c.id: c for c in registry.of_clinic(user.clinic_id)}
    if registry.shared is None:
        return [_out(c) for c in local.values()]
    out = []
    for row in registry.shared.rows_of_clinic(user.clinic_id, STORED_KEPT_S):
        cap = local.pop(row.id, None)
        out.append(_out(cap) if cap is not None else _row_out(row, settings.job_stale_after_s))
    return out + [_out(c) for c in local.values()]


@router.post("/live", response_model=LiveCaptureOut, status_code=201,
             responses={404: {"description": "no such patient in your clinic"},
                        409: {"description": "a capture is already recording on that port"},
                        422: {"description": "port not offered, bad ids or rate, or the device did not answer "
                                             "(the message says which)"}})
def start_capture(body: LiveStartIn, request: Request, user: CurrentUser, db: DbDep, settings: SettingsDep,
                  registry: RegistryDep) -> LiveCaptureOut:
    """Connect to the device(s) and start recording (blocks while the device is configured, ≤ ~15 s)."""
    patient_id = get_patient_or_404(db, user, body.patient_id).id
    user_id, clinic_id = user.id, user.clinic_id
    db.rollback()                       # no transaction held open while the device is configured
    req = CaptureRequest(port=body.port, port2=body.port2 or None, patient_id=patient_id, side=body.side,
                         task=body.task, thigh_id=body.thigh_id.strip(), shank_id=body.shank_id.strip(),
                         rate_hz=body.rate_hz, kind=body.kind)
    try:
        cap = registry.start(req, clinic_id=clinic_id, user_id=user_id,
                             offered=available_ports(settings.live_ports))
    except LiveError as exc:
        raise _http(exc) from None
    audit.record(db, user, "live_capture_started", patient_id=patient_id, client=client_address(request),
                 capture_id=cap.id, ports=cap.ports, thigh_id=req.thigh_id, shank_id=req.shank_id,
                 rate_hz=req.rate_hz)
    db.commit()
    return _out(cap)


@router.get("/live/{capture_id}", response_model=LiveCaptureOut)
def get_capture(capture_id: str, user: CurrentUser, settings: SettingsDep, registry: RegistryDep) -> LiveCaptureOut:
    try:
        cap, row = _find(registry, capture_id, user.clinic_id)
    except LiveError as exc:
        raise _http(exc) from None
    return _out(cap) if cap is not None else _row_out(row, settings.job_stale_after_s)


@router.post("/live/{capture_id}/stop", response_model=LiveStoredOut, status_code=201,
             responses={404: {"description": "no such capture in your clinic"},
                        409: {"description": "already stored"},
                        422: {"description": "too short (or unreadable) to become a session; discard it"},
                        504: {"description": "the API process running the capture did not answer"}})
def stop_capture(capture_id: str, request: Request, user: CurrentUser, db: DbDep, settings: SettingsDep,
                 registry: RegistryDep) -> LiveStoredOut:
    """Stop recording and store the open CSV, verbatim, as a session of the capture's patient; its
    analysis is queued after the commit, as for an upload.  Sent to another API process than the one
    running the capture, it is handed over to that one and its answer returned."""
    try:
        cap, row = _find(registry, capture_id, user.clinic_id)
    except LiveError as exc:
        raise _http(exc) from None
    user_id, client = user.id, client_address(request)
    db.rollback()                       # nothing held open while the capture is stored or the owner asked
    if cap is not None:
        status, body = _stop_here(request.app, cap, user_id, client)
    else:
        status, body = registry.shared.ask_owner(row, "stop", user_id=user_id, client=client)
    return LiveStoredOut(**_answer(status, body))


def _stop_here(app, cap: LiveCapture, user_id: int, client: str | None) -> tuple[int, dict]:
    """Stop and store one of this process' captures (for its own route, or asked by another process):
    (HTTP status, body)."""
    registry = _registry(app)
    settings = app.state.settings
    with app.state.db_factory() as db:
        user = db.get(User, user_id)
        if user is None:
            return 404, {"detail": f"no live capture {cap.id}"}
        with cap.store_lock:
            try:
                get_patient_or_404(db, user, cap.request.patient_id)
                analysis, warnings, raw = store_capture(db, cap, user=user, tmp_root=settings.ensure_data_dir() / "tmp",
                                                        client=client)
            except HTTPException as exc:
                db.rollback()
                return exc.status_code, {"detail": exc.detail}
            except LiveError as exc:
                db.rollback()
                if registry.shared is not None:         # stopped all the same: its row says so, its ports are free
                    registry.shared.publish(cap)
                    if cap.recorder is not None and cap.finished:
                        registry.shared.release_ports(cap.id)
                return _STATUS.get(exc.kind, 422), {"detail": str(exc)}
            st = cap.status()
            body = LiveStoredOut(capture_id=cap.id, id=analysis.session_id, patient_id=cap.request.patient_id,
                                 analysis_id=analysis.id, status="queued", duration_s=st["duration_s"],
                                 samples=st["samples"], warnings=warning_dicts(warnings),
                                 raw_files=[RawFileOut(filename=r.filename, size_bytes=r.size_bytes, sha256=r.sha256)
                                            for r in raw]).model_dump(mode="json")
            if registry.shared is not None:     # the row says "stored" in the transaction that stores it
                registry.shared.mark_stored(db, cap, analysis.session_id, analysis.id)
            db.commit()
            registry.mark_stored(cap, analysis.session_id, analysis.id)
    forget_stored_csv(cap)
    try:                        # only now, after the commit, may a worker see the job
        app.state.queue.enqueue_analysis(analysis.id)
    except Exception:           # the session is stored; the recovery loop enqueues it later
        log.warning("could not enqueue analysis %s", analysis.id, exc_info=True)
    return 201, body


def _discard_here(app, cap: LiveCapture, user_id: int, client: str | None) -> tuple[int, dict]:
    registry = _registry(app)
    with cap.store_lock:
        stored = cap.session_id
        registry.discard(cap)
    if stored is None:
        with app.state.db_factory() as db:
            audit.record(db, db.get(User, user_id), "live_capture_discarded", patient_id=cap.request.patient_id,
                         client=client, capture_id=cap.id)
            db.commit()
    return 204, {}


def _serve_request(app, cap: LiveCapture, req: dict) -> tuple[int, dict]:
    """A stop or discard of one of this process' captures, asked by another API process."""
    action = {"stop": _stop_here, "discard": _discard_here}.get(req.get("action"))
    if action is None:
        return 422, {"detail": f"unknown live capture request {req.get('action')!r}"}
    return action(app, cap, int(req["user_id"]), req.get("client"))


def _discard_closed(app, row, user_id: int, client: str | None) -> tuple[int, dict]:
    """DELETE of a capture no process runs: stored ones are unlisted; an interrupted one's files go."""
    registry = _registry(app)
    if row.state == "interrupted":
        directory = Path(row.directory)
        lock = take_owner_lock(directory)
        if lock is None and directory.exists():
            return 409, {"detail": f"live capture {row.id} is being recovered right now; try again in a few seconds"}
        if lock is None:
            return 409, {"detail": f"the files of live capture {row.id} are on another machine ({row.host}): "
                                   f"discard it through the API there"}
        try:
            shutil.rmtree(directory, ignore_errors=True)
        finally:
            lock.close()
    with app.state.db_factory() as db:
        registry.shared.mark_discarded(row.id, db)
        if row.session_id is None:
            audit.record(db, db.get(User, user_id), "live_capture_discarded", patient_id=row.patient_id,
                         client=client, capture_id=row.id)
        db.commit()
    return 204, {}


@router.delete("/live/{capture_id}", status_code=204)
def discard_capture(capture_id: str, request: Request, user: CurrentUser, db: DbDep,
                    registry: RegistryDep) -> Response:
    """Stop and forget a capture.  Not stored yet: its files are deleted.  Stored: it is only unlisted."""
    try:
        cap, row = _find(registry, capture_id, user.clinic_id)
    except LiveError as exc:
        raise _http(exc) from None
    user_id, client = user.id, client_address(request)
    db.rollback()
    if cap is not None:
        status, body = _discard_here(request.app, cap, user_id, client)
    elif row.state in CLOSED:
        status, body = _discard_closed(request.app, row, user_id, client)
    else:
        status, body = registry.shared.ask_owner(row, "discard", user_id=user_id, client=client)
    _answer(status, body)
    return Response(status_code=204)


# ---- WebSocket ---------------------------------------------------------------------------------------

_DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def _split_host(host: str) -> tuple[str, int | None]:
    host = host.strip().lower()
    if host.startswith("["):                      # [::1]:8000
        end = host.find("]")
        name, rest = host[1:end], host[end + 1:]
        return name, int(rest[1:]) if rest.startswith(":") and rest[1:].isdigit() else None
    name, _, port = host.partition(":")
    return name, int(port) if port.isdigit() else None


def origin_problem(origin: str | None, host: str | None) -> str | None:
    """Why a WebSocket handshake's ``Origin`` does not match its ``Host`` (None if it does).

    Browsers send cookies with a cross-site WebSocket handshake and no CSRF header can be added, so the
    Origin is the only proof that our own page opened it.  A missing Origin is refused too (browsers
    always send one; a script can set it)."""
    if not host:
        return "the handshake has no Host header"
    if not origin or origin == "null":
        return "the handshake has no Origin header (send Origin: http://<host>)"
    parts = urlsplit(origin)
    if parts.scheme not in _DEFAULT_PORTS or not parts.hostname:
        return f"Origin {origin!r} is not an http(s) origin"
    try:
        o_port = parts.port or _DEFAULT_PORTS[parts.scheme]
    except ValueError:
        return f"Origin {origin!r} has an invalid port"
    h_name, h_port = _split_host(host)
    if parts.hostname.lower() != h_name or o_port != (h_port or _DEFAULT_PORTS[parts.scheme]):
        return f"Origin {origin} does not match the server {host}: cross-site WebSockets are refused"
    return None


_ROW_SIGNALS_NOTE = ("this API process does not run the capture's recorder: the preview's signals and flexion "
                     "stream only from the one that does; this shows its status from the database")


def _row_preview_message(row) -> dict:
    st = row.status or {}
    return {"type": "preview", "capture_id": row.id, "state": row.state, "duration_s": st.get("duration_s", 0.0),
            "samples": st.get("samples", 0), "dropped_packets": st.get("dropped_packets", 0),
            "error": st.get("error"),
            "sensors": [{k: s.get(k) for k in ("segment", "device_id", "connected", "rssi_dbm", "lost_samples")}
                        for s in st.get("sensors", [])],
            "rate_hz": None, "time_s": [], "thigh_acc": [], "thigh_gyr": [], "shank_acc": [], "shank_gyr": [],
            "flexion_preview": None, "recorder_here": False, "note": _ROW_SIGNALS_NOTE}


def _row_end_message(capture_id: str, row) -> dict:
    if row is None:
        return {"type": "end", "capture_id": capture_id, "state": "discarded", "duration_s": None,
                "samples": None, "error": None, "stop_reason": None, "can_store": False, "session_id": None}
    st = row.status or {}
    return {"type": "end", "capture_id": row.id, "state": row.state, "duration_s": st.get("duration_s"),
            "samples": st.get("samples"), "error": row.error if row.state == "interrupted" else st.get("error"),
            "stop_reason": st.get("stop_reason"), "can_store": False, "session_id": row.session_id}


def _login_of(app, token: str | None) -> tuple[int, int] | None:
    with app.state.db_factory() as db:
        user = user_for_token(db, token)
        return (user.id, user.clinic_id) if user is not None else None


async def _deny(websocket: WebSocket, status: int, detail: str) -> None:
    """Refuse the handshake with an HTTP status and a JSON ``detail`` (or a bare 403 if the server
    cannot send a denial response)."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(JSONResponse({"detail": detail}, status_code=status))
    else:
        await websocket.close(code=1008, reason=detail[:120])


@dataclass
class _Admitted:
    """A live WebSocket past its checks: the capture (None: another process runs it), the login and its
    entry in the logout registry."""

    cap: LiveCapture | None
    token: str | None
    clinic_id: int
    entry: object


async def _admit(websocket: WebSocket, capture_id: str) -> _Admitted | None:
    """Check the Origin, the login and the capture, register the socket for logout and accept it; None when
    the handshake was refused (already answered)."""
    problem = origin_problem(websocket.headers.get("origin"), websocket.headers.get("host"))
    if problem:
        await _deny(websocket, 403, problem)
        return None
    token = websocket.cookies.get(SESSION_COOKIE)
    login = await run_in_threadpool(_login_of, websocket.app, token)
    if login is None:
        await _deny(websocket, 401, "not logged in (or the login has expired)")
        return None
    try:
        cap, _row = await run_in_threadpool(_find, _registry(websocket.app), capture_id, login[1])
    except LiveError as exc:
        await _deny(websocket, 404, str(exc))
        return None
    # logout (or a password change) in this process closes the socket at once: registered before the
    # login is checked once more, so that a logout in between is not missed
    sockets = login_sockets(websocket.app)
    entry = sockets.opened(token, login[0])
    if await run_in_threadpool(_login_of, websocket.app, token) is None:
        sockets.closed(entry)
        await _deny(websocket, 401, "not logged in (or the login has expired)")
        return None
    try:
        await websocket.accept()
    except BaseException:
        sockets.closed(entry)
        raise
    return _Admitted(cap, token, login[1], entry)


async def _push(websocket: WebSocket, capture_id: str, who: _Admitted, cursor: int) -> tuple[int, bool]:
    """Send one preview message (and the end message when the capture is over); returns the new cursor
    and whether the socket was closed."""
    cap = who.cap
    if cap is None:                  # another process runs it: its status from the database
        row = await run_in_threadpool(_registry(websocket.app).shared.row, capture_id, who.clinic_id)
        if row is None or row.state in CLOSED:
            await websocket.send_text(json.dumps(_row_end_message(capture_id, row), default=str))
            await websocket.close(code=1000)
            return cursor, True
        await websocket.send_text(json.dumps(_row_preview_message(row), allow_nan=False, default=str))
        return cursor, False
    drained = cap.drained(cursor) or cap.discarded
    msg, cursor = await run_in_threadpool(cap.preview_message, cursor)
    await websocket.send_text(json.dumps(msg, allow_nan=False))
    if drained:
        await websocket.send_text(json.dumps(cap.end_message(), default=str))
        await websocket.close(code=1000)
        return cursor, True
    return cursor, False


@router.websocket("/live/{capture_id}/ws")
async def live_ws(websocket: WebSocket, capture_id: str) -> None:
    """Pushes ``{"type": "preview", …}`` about 4 times a second (the decimated raw rows since the last
    message, the flexion preview of the last 10 s, a compact status), then ``{"type": "end", …}`` and
    closes (1000) when the capture has ended and everything was sent.  Authenticated by the session
    cookie; the Origin must match the Host."""
    who = await _admit(websocket, capture_id)
    if who is None:
        return
    gone = asyncio.Event()

    async def watch_client() -> None:
        try:
            while True:
                if (await websocket.receive())["type"] == "websocket.disconnect":
                    return
        except Exception:
            return
        finally:
            gone.set()

    reader = asyncio.create_task(watch_client())
    cursor = who.cap.buffer.cursor_for_window(10.0) if who.cap is not None else 0
    next_check = time.monotonic() + RECHECK_LOGIN_S
    try:
        while not gone.is_set():
            if who.entry.ended.is_set():
                await websocket.close(code=CLOSE_LOGGED_OUT, reason="logged out")
                return
            cursor, closed = await _push(websocket, capture_id, who, cursor)
            if closed:
                return
            if time.monotonic() >= next_check:
                next_check = time.monotonic() + RECHECK_LOGIN_S
                if await run_in_threadpool(_login_of, websocket.app, who.token) is None:
                    await websocket.close(code=CLOSE_LOGGED_OUT, reason="not logged in (or the login has expired)")
                    return
            try:
                await asyncio.wait_for(gone.wait(), PUSH_INTERVAL_S)
            except TimeoutError:
                pass
    except (WebSocketDisconnect, OSError, RuntimeError):     # the client went away mid-send
        pass
    except Exception:
        log.exception("live WebSocket of capture %s failed", capture_id)
        try:
            await websocket.close(code=1011)
        except Exception:
            pass
    finally:
        login_sockets(websocket.app).closed(who.entry)
        reader.cancel()
